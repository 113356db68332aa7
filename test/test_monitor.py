"""Pure monitoring logic (no ROS): model estimator, data estimator, warnings, lead time."""

from __future__ import annotations

import math

import numpy as np
import pytest
from monitor_sim import PanelSim
from threadpoolctl import threadpool_limits

from panel_flutter_ros import control
from panel_flutter_ros.analysis.flutter import angle_at, open_loop_stability_boundary
from panel_flutter_ros.analysis.orientation import lowest_state_modes, state_orientation_angle
from panel_flutter_ros.analysis.statespace import state_matrices
from panel_flutter_ros.control.delayed import LoopTiming
from panel_flutter_ros.control.feedback import summarize, uncompensated_gain
from panel_flutter_ros.interfaces.levels import Level
from panel_flutter_ros.model.panel import PanelModel
from panel_flutter_ros.monitoring.data_estimator import DataEstimator
from panel_flutter_ros.monitoring.estimates import LambdaTrend, ModalEstimate, fit_line
from panel_flutter_ros.monitoring.model_estimator import ModelEstimator
from panel_flutter_ros.monitoring.warnings import Thresholds, WarningLogic

threadpool_limits(1)  # small matrices: threaded BLAS only contends (10x slower on a busy 2-core box)


@pytest.fixture(scope="module")
def model() -> PanelModel:
    return PanelModel.from_file("ss_square")


@pytest.fixture(scope="module")
def estimator(model) -> ModelEstimator:
    return ModelEstimator(model)


# ------------------------------------------------------------------------------------- model


def test_open_loop_boundary_is_the_analysis_boundary(model, estimator):
    ref = open_loop_stability_boundary(model)
    assert estimator.open_loop.lambda_cr == pytest.approx(ref.lam, rel=1e-7)
    assert estimator.open_loop.loop == "open"
    assert 500 < estimator.coalescence < estimator.open_loop.lambda_cr


@pytest.mark.parametrize("fraction", [0.0, 0.25, 0.5, 0.75, 0.9, 0.97, 1.05])
def test_model_angle_equals_analysis_angle(model, estimator, fraction):
    lam = fraction * estimator.open_loop.lambda_cr
    est = estimator.estimate(lam, stamp=1.0)
    S, _ = state_matrices(model, lam)
    assert est.angle_deg == pytest.approx(state_orientation_angle(S, model.M), abs=1e-9)
    pair = lowest_state_modes(S)
    np.testing.assert_allclose(est.frequencies_hz, pair.frequencies_hz, rtol=1e-12)
    np.testing.assert_allclose(est.damping_ratios, pair.damping_ratios, atol=1e-12)
    assert est.lam == lam and est.loop == "open"
    assert est.margin == pytest.approx(estimator.open_loop.lambda_cr - lam)
    if lam < estimator.coalescence:
        # piston damping is mass-proportional here: the damped angle is the undamped pencil's
        assert est.angle_deg == pytest.approx(angle_at(model, lam), abs=1e-6)


def test_model_cache_within_lambda_tolerance(model):
    est = ModelEstimator(model, lambda_tolerance=0.5)
    a = est.estimate(300.0, 0.0).angle_deg
    n = est.evaluations
    assert est.estimate(300.4, 0.1).angle_deg == a
    assert est.evaluations == n
    b = est.estimate(301.0, 0.2).angle_deg
    assert est.evaluations == n + 1 and b != a


def test_closed_loop_angle_and_boundary(model, estimator):
    d = control.design_lqr(model, "all", lambda_design=400.0, q=1e5, n_modes=4).require()
    design = summarize(model, uncompensated_gain(d, LoopTiming()), enabled=True, v_max=200.0, generation=0,
                       lambda_cr_closed=777.0)
    loop = estimator.closed_loop(design)
    ref = control.closed_loop_boundary(model, d)
    # the monitor locates the boundary from the gain itself; the controller's claim (777) is not used
    assert loop.loop == "closed" and loop.lambda_cr == pytest.approx(ref.lam, rel=1e-6)
    assert loop.lambda_cr > 1.2 * estimator.open_loop.lambda_cr
    est = ModelEstimator.__new__(ModelEstimator)  # share the open-loop work of the fixture
    est.__dict__.update(estimator.__dict__)
    est.set_loop(loop)
    lam = 500.0
    e = est.estimate(lam, 0.0)
    S_cl = control.closed_loop_matrix(model, d, lam)
    assert e.angle_deg == pytest.approx(state_orientation_angle(S_cl, model.M), abs=1e-9)
    assert e.loop == "closed" and e.lambda_cr == loop.lambda_cr


def test_sampled_design_boundary_is_the_sampled_loop(model, estimator):
    d = control.design_lqr(model, "all", lambda_design=410.0, q=3e7, n_modes=8, sample_time=5e-4).require()
    loop = estimator.closed_loop(summarize(model, uncompensated_gain(d, LoopTiming(5e-4, 1, 0)), enabled=True,
                                           v_max=200.0, generation=0))
    ref = control.closed_loop_boundary(model, d)
    assert "sampled" in loop.boundary and loop.lambda_cr == pytest.approx(ref.lam, rel=1e-6)


@pytest.mark.parametrize("change, match", [
    ({"state_labels": ["x"] * 128}, "state_labels"),
    ({"elements": [1, 2], "patch_labels": ["a", "b"]}, "gain"),
    ({"elements": [99] * 16}, "element"),
])
def test_bad_designs_rejected_with_reason(model, estimator, change, match):
    from panel_flutter_ros.interfaces.design import DesignSummary

    d = control.design_lqr(model, "all", lambda_design=400.0, q=1e5, n_modes=4).require()
    base = summarize(model, uncompensated_gain(d, LoopTiming()), enabled=True, v_max=200.0, generation=0).to_dict()
    base.update({k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in change.items()})
    with pytest.raises(ValueError, match=match):
        estimator.closed_loop(DesignSummary.from_dict(base))


def test_design_summary_validation():
    from panel_flutter_ros.interfaces.design import DesignError, DesignSummary

    model = PanelModel.from_file("ss_square")
    d = control.design_lqr(model, "all", lambda_design=400.0, q=1e5, n_modes=4).require()
    good = summarize(model, uncompensated_gain(d, LoopTiming()), enabled=True, v_max=200.0, generation=3)
    back = DesignSummary.from_json(good.to_json())
    assert np.array_equal(back.gain, good.gain) and back.elements == good.elements and back.generation == 3
    for change, match in (({"gain": [[1.0, 2.0]]}, "gain"), ({"gain": [[math.nan] * 128] * 16}, "NaN|JSON"),
                          ({"enabled": "yes"}, "enabled"), ({"prediction": "maybe"}, "prediction")):
        bad = {**good.to_dict(), **change}
        with pytest.raises(DesignError, match=match):
            DesignSummary.from_dict(bad)
    legacy = good.to_dict()
    legacy["actuators"] = legacy.pop("elements")
    assert DesignSummary.from_dict(legacy).elements == good.elements  # bags before the typed summary


# ------------------------------------------------------------------------------------- lead time


def test_fit_line_and_trend():
    t = np.linspace(0, 2, 21)
    assert fit_line(t, 3 + 2 * t) == pytest.approx((3.0, 2.0))
    assert fit_line([1.0], [2.0]) is None
    tr = LambdaTrend(window_s=1.0)
    assert math.isnan(tr.time_to(500.0))  # no history
    for ti in t:
        tr.add(ti, 300.0 + 10.0 * ti)
    assert len(tr) == 11  # only the last second is kept
    assert tr.rate == pytest.approx(10.0)
    assert tr.time_to(500.0) == pytest.approx((500.0 - 320.0) / 10.0)
    assert tr.time_to(100.0) == math.inf  # moving away
    steady = LambdaTrend(window_s=1.0)
    for ti in t:
        steady.add(ti, 300.0)
    assert steady.time_to(500.0) == math.inf


def test_model_lead_time_from_the_lambda_trend(estimator):
    est = ModelEstimator.__new__(ModelEstimator)
    est.__dict__.update(estimator.__dict__)
    est.trend = LambdaTrend(2.0)
    est._cache = None
    lam_cr = est.open_loop.lambda_cr
    rate = 12.5
    e = None
    for k in range(41):
        t = 0.05 * k
        lam = 400.0 + rate * t
        est.observe_lambda(t, lam)
        e = est.estimate(lam, t)
    assert e.lambda_rate == pytest.approx(rate)
    assert e.lead_time_s == pytest.approx((lam_cr - e.lam) / rate, rel=1e-9)
    # at/past the boundary the lead time is 0
    est.observe_lambda(2.1, lam_cr + 1.0)
    assert est.estimate(lam_cr + 1.0, 2.1).lead_time_s == 0.0


# ------------------------------------------------------------------------------------- warnings


def _est(angle, lam=300.0, zeta=(0.05, 0.05), f=(250.0, 450.0), lam_cr=545.0, estimator="model"):
    return ModalEstimate(estimator, 0.0, angle, f, zeta, lam=lam, lambda_cr=lam_cr, boundary="open-loop stability",
                         margin=lam_cr - lam, margin_fraction=(lam_cr - lam) / lam_cr)


def test_thresholds_validated():
    Thresholds()
    for kw in ({"warn_angle": 10.0, "error_angle": 12.0}, {"error_angle": -1.0}, {"warn_angle": 95.0},
               {"angle_hysteresis": -1.0}, {"error_margin": 0.3}, {"coalescence_separation": 1.5},
               {"warn_damping": 0.01, "error_damping": 0.05}, {"warn_angle": math.nan}):
        with pytest.raises(ValueError):
            Thresholds(**kw)


def test_warning_hysteresis_angle():
    w = WarningLogic("model")
    seq = [(40, 300, None), (29.9, 400, Level.WARN), (31, 395, None), (32.9, 390, None), (33.1, 385, Level.OK),
           (29.0, 400, Level.WARN), (11.9, 490, Level.ERROR), (13.0, 485, None), (14.9, 482, None),
           (15.1, 480, Level.WARN), (33.5, 380, Level.OK)]
    for angle, lam, expect in seq:
        ch = w.update(_est(angle, lam, f=(250.0, 450.0)))
        if expect is None:
            assert ch is None, (angle, lam, ch and ch.reason)
        else:
            assert ch is not None and ch.new == expect, (angle, lam)
            assert ch.reason.startswith(expect.name)
    assert w.changes == 6


def test_warning_reasons_in_words():
    w = WarningLogic("model", use_margin=True)
    ch = w.update(_est(29.0, 402.0, lam_cr=545.45))
    assert ch.new == Level.WARN
    assert "angle 29.0 deg below the WARN threshold 30 deg" in ch.reason
    assert "lambda 402.0 = 73.7 % of the open-loop stability boundary 545.45" in ch.reason
    ch = w.update(_est(11.0, 490.0, lam_cr=545.45))
    assert ch.new == Level.ERROR and "ERROR (raised from WARN)" in ch.reason and "ERROR threshold 12" in ch.reason
    ch = w.update(_est(60.0, 200.0, lam_cr=545.45))
    assert ch.new == Level.OK and "lowered from ERROR" in ch.reason and "all criteria clear" in ch.reason


def test_branch_hold_past_the_angle_minimum():
    """Past coalescence the angle rises again while lambda increases: not a recovery."""
    w = WarningLogic("model")
    w.update(_est(29.0, 402.0, f=(330.0, 450.0)))
    assert w.level == Level.WARN
    for angle, lam in [(11, 490), (3, 508), (8, 518), (15.5, 545), (20.0, 570)]:
        w.update(_est(angle, lam, f=(400.0, 440.0)))
        assert w.level == Level.ERROR, (angle, lam)
    assert "post-coalescence branch" in w.reason
    # lambda back below the minimum's: the rising angle is a real recovery
    w.update(_est(20.0, 450.0, f=(330.0, 450.0)))
    assert w.level == Level.WARN
    w.update(_est(40.0, 330.0, f=(260.0, 460.0)))
    assert w.level == Level.OK


def test_damping_and_coalescence_criteria():
    w = WarningLogic("data")
    assert w.update(_est(60.0, zeta=(-0.02, 0.05))).new == Level.ERROR
    assert "a mode is growing" in w.reason
    assert w.update(_est(60.0, zeta=(-0.007, 0.05))) is None  # hysteresis: clears above -0.005
    assert w.update(_est(60.0, zeta=(0.0, 0.05))).new == Level.OK
    assert w.update(_est(40.0, f=(410.0, 415.0))).new == Level.ERROR
    assert "coalesced" in w.reason
    # an undamped panel at lambda = 0 (zeta = 0) is not an error
    w2 = WarningLogic("data")
    assert w2.update(_est(90.0, lam=0.0, zeta=(0.0, 0.0))) is None


def test_pair_criteria_off_in_a_verified_closed_loop():
    """Under feedback close frequencies and a small two-lowest-mode angle are no flutter sign (measured: two
    well-damped closed-loop modes 0.5 % apart); damping and amplitude still decide."""
    w = WarningLogic("sensors")
    w.use_pair_criteria = False
    close = _est(5.0, f=(249.2, 250.5), zeta=(0.07, 0.10), estimator="sensors")
    assert w.update(close) is None and w.level == Level.OK
    assert w.update(_est(5.0, f=(249.2, 250.5), zeta=(-0.02, 0.1), estimator="sensors")).new == Level.ERROR
    assert "a mode is growing" in w.reason and "coalesced" not in w.reason and "angle" not in w.reason
    w.use_pair_criteria = True
    w2 = WarningLogic("sensors")
    assert w2.update(close).new == Level.ERROR and "coalesced" in w2.reason


def test_margin_criterion_only_with_use_margin():
    th = Thresholds(warn_margin=0.25, error_margin=0.10)
    w_model = WarningLogic("model", th, use_margin=True)
    w_data = WarningLogic("data", th, use_margin=False)
    e = _est(40.0, lam=450.0, lam_cr=545.0)  # 17 % margin, angle fine
    assert w_model.update(e).new == Level.WARN and "margin" in w_model.reason
    assert w_data.update(e) is None
    assert w_model.update(_est(40.0, lam=500.0, lam_cr=545.0)).new == Level.ERROR
    inf = ModalEstimate("model", 0.0, 40.0, (250.0, 450.0), (0.05, 0.05), lam=450.0, lambda_cr=math.inf,
                        margin=math.inf, margin_fraction=1.0)
    assert WarningLogic("model", th, use_margin=True).update(inf) is None


# ------------------------------------------------------------------------------------- data


@pytest.fixture(scope="module")
def omega1(model) -> float:
    return float(model.lowest_modes(1)[0][0])


@pytest.mark.parametrize("fraction", [0.5, 0.8])
def test_data_angle_agrees_with_model_angle(model, estimator, omega1, fraction):
    """Plant-like excitation (4 modes, 400 Hz turbulence), 1 s window, rank 12, lag 2: within 3 deg."""
    lam = fraction * estimator.open_loop.lambda_cr
    sim = PanelSim(model, cutoff_hz=400.0, seed=11)
    de = DataEstimator(model.M, omega1)
    T, _, X = sim.run(2010, lam)
    de.add(T, X)
    ref = estimator.estimate(lam, 0.0)
    errs, ferr = [], []
    for _ in range(8):
        T, _, X = sim.run(200, lam)
        de.add(T, X)
        e, why = de.estimate(float(T[-1]), lam)
        assert e is not None, why
        errs.append(e.angle_deg - ref.angle_deg)
        ferr.append(np.max(np.abs(np.array(e.frequencies_hz) / np.array(ref.frequencies_hz) - 1)))
    assert abs(np.median(errs)) < 3.0, errs
    assert np.max(np.abs(errs)) < 5.0, errs
    assert np.max(ferr) < 0.05
    assert de.dt == pytest.approx(5e-4)
    assert e.loop == "measured" and e.info["window_pairs"] == 2000


def test_data_estimator_gaps_bridged_or_restart(model, omega1):
    sim = PanelSim(model, seed=2)
    T, _, X = sim.run(400, 272.0)
    de = DataEstimator(model.M, omega1, window_s=0.1)
    de.add(T[:100], X[:100])
    assert de.dt == pytest.approx(5e-4)
    keep = np.ones(300, bool)
    keep[[10, 50, 51, 52]] = False  # 1 and 3 dropped samples: bridged
    de.add(T[100:][keep], X[100:][keep])
    assert de.bridged == 4 and de.gaps == 0 and not de.notes
    T2, _, X2 = sim.run(300, 272.0)
    de.add(T2[20:], X2[20:])  # 20 missing: the window restarts
    assert de.gaps == 1 and "restarted" in de.notes[-1]
    assert de.dmd.n_pairs < 300
    est, why = DataEstimator(model.M, omega1).estimate(0.0)
    assert est is None and "sample period" in why
