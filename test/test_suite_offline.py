"""The suite without ROS, in sim time (deterministic): the monitor grounded in what it measures (issue 10).

* the closed-loop model is used only while the plant's applied commands show the loop closed:
  a dead or disabled controller puts the monitor back on the open loop (and so in ERROR past the
  open-loop boundary), never OK;
* a plant held after divergence (frozen state, large amplitude) is ERROR, never OK;
* the closed-loop angle (critical mode against its mirror image) is below 5 deg within 1 % of the
  closed-loop boundary of the default design;
* results do not depend on how the input was batched (online and offline give the same numbers, to the
  round-off of the data estimator's streaming sums).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from panel_flutter_ros.analysis.flutter import coalescence_boundary
from panel_flutter_ros.control.feedback import controller_settings, design_from_settings, summarize
from panel_flutter_ros.interfaces.levels import Level
from panel_flutter_ros.model.factory import build_model
from panel_flutter_ros.monitoring.model_estimator import ModelEstimator
from panel_flutter_ros.settings import check_values
from panel_flutter_ros.suite import OfflineSuite


@pytest.fixture(scope="module")
def model():
    return build_model("ss_square")


@pytest.fixture(scope="module")
def gain(model):
    """The controller node's default design (one period of loop delay, compensated)."""
    return design_from_settings(model, check_values(controller_settings(model, coalescence_boundary(model).lam), {}))


@pytest.fixture(scope="module")
def closed_loop(model, gain):
    est = ModelEstimator(model)
    return est, est.closed_loop(summarize(model, gain, enabled=True, v_max=200.0, generation=0))


def test_closed_loop_angle_vanishes_at_the_closed_loop_boundary(closed_loop):
    est, loop = closed_loop
    assert loop.lambda_cr == pytest.approx(994.44, abs=0.1)  # docs/control_study.md section 11
    est.set_loop(loop)
    far = est.estimate(0.6 * loop.lambda_cr, 0.0)
    near = est.estimate(0.99 * loop.lambda_cr, 0.1)
    assert far.angle_deg > 30.0 and near.loop == "closed"
    assert near.angle_deg < 5.0, near.angle_deg
    assert near.margin_fraction == pytest.approx(0.01, abs=1e-9)


def _levels(rec, after: float) -> list[Level]:
    return [w.level for w in rec.output.warnings if w.stamp >= after]


def test_dead_or_disabled_controller_puts_the_monitor_back_on_the_open_loop(model, gain):
    lam = 700.0  # open loop unstable (boundary 545.45), closed loop stable (994.4)
    for how in ("disabled", "dead"):
        suite = OfflineSuite(model, plant={"lambda": lam, "turbulence_seed": 4}, gain=gain, monitor={})
        rec = suite.run(0.4)
        pipe = suite.pipeline
        assert pipe.verdict.state == "closed" and pipe.model_estimator.loop.loop == "closed"
        assert pipe.logic["model"].level == Level.OK
        if how == "disabled":
            suite.law.swap(enabled=False)  # the controller answers 0 V
        else:
            suite.law = None  # no commands at all: the plant's command times out
        t_off = rec.t[-1]
        rec = suite.run(0.3, record=rec)
        assert pipe.verdict.state == "open", (how, pipe.verdict)
        assert pipe.model_estimator.loop.loop == "open"
        after = [w for w in rec.output.warnings if w.stamp > t_off]
        assert after and after[0].level == Level.ERROR, (how, after)
        assert after[0].stamp - t_off < 0.25  # verdict window 0.1 s + the plant's 0.05 s command timeout
        assert Level.OK not in _levels(rec, after[0].stamp), how  # never OK while the loop is open


def test_held_diverged_plant_is_error_never_ok(model):
    suite = OfflineSuite(model, plant={"lambda": 600.0, "turbulence_seed": 5, "divergence_limit": 2e-5,
                                       "turbulence_intensity": 50.0}, monitor={})
    rec = suite.run(1.5)
    assert rec.held_at is not None, "the plant did not diverge"
    last = suite.pipeline.last["model"]
    assert last.frozen and suite.pipeline.level == Level.ERROR
    assert Level.OK not in _levels(rec, rec.held_at)
    assert "frozen" in suite.pipeline.logic["model"].reason


def test_results_do_not_depend_on_batching(model, gain):
    def run(block: int):
        suite = OfflineSuite(model, plant={"lambda": 650.0, "turbulence_seed": 6}, gain=gain,
                             monitor={"data.window": 0.2})
        return suite.run(0.6, block=block)

    a, b = run(60), run(1200)  # one block longer than the loop check's history (a monitor catching up)
    ua = [(u.estimator, u.stamp, u.estimate.angle_deg) for u in a.output.updates]
    ub = [(u.estimator, u.stamp, u.estimate.angle_deg) for u in b.output.updates]
    # the same updates at the same instants; values to round-off (streaming sums add in another order)
    assert len(ua) >= 12 and any(e == "data" for e, _, _ in ua)
    assert [(e, t) for e, t, _ in ua] == [(e, t) for e, t, _ in ub]
    np.testing.assert_allclose([x for _, _, x in ua], [x for _, _, x in ub], rtol=0, atol=1e-9)
    assert [(w.stamp, w.level) for w in a.output.warnings] == [(w.stamp, w.level) for w in b.output.warnings]
    assert a.output.loops == b.output.loops
    assert all(math.isfinite(x) for _, _, x in ua)
    assert np.array_equal(a.arrays()[2], b.arrays()[2])
