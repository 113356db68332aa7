"""ROS-free pieces of issue 11's safety work: exact loss counting, physical state bounds, flight
condition range, the default flight-condition limit, which settings are read-only, the
non-finite guard of the message builders. No DDS traffic (message objects are only built)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from panel_flutter_ros.analysis.flutter import FALLBACK_LAMBDA_MAX, default_lambda_max
from panel_flutter_ros.control.feedback import controller_settings
from panel_flutter_ros.interfaces.state import LossCounter, StateReader
from panel_flutter_ros.model.bounds import state_bounds
from panel_flutter_ros.model.factory import build_model
from panel_flutter_ros.monitoring.inputs import flight_problem
from panel_flutter_ros.monitoring.offline import state_losses
from panel_flutter_ros.monitoring.pipeline import MonitorPipeline
from panel_flutter_ros.monitoring.settings import MONITOR_SETTINGS, PROTECTIONS
from panel_flutter_ros.settings import defaults
from panel_flutter_ros.sim.plant import PlantSimulator, plant_settings

T = 500_000  # the plant's state period [ns]


@pytest.fixture(scope="module")
def model():
    return build_model("ss_square")


# ----------------------------------------------------------------------------------- loss counting
def test_loss_counter_is_exact_with_losses_duplicates_and_restarts():
    rng = np.random.default_rng(3)
    t = np.arange(20_000) * T
    lost = np.sort(rng.choice(np.arange(1, 19_999), size=777, replace=False))
    keep = np.ones(len(t), bool)
    keep[lost] = False
    s = list(t[keep])
    for i in sorted(rng.choice(len(s), size=40, replace=False), reverse=True):
        s.insert(i, s[i])  # lock-step re-sends: duplicates, not steps
    restart = list(np.arange(3000) * T)  # a restarted plant: time goes back to 0
    del restart[100:110]  # 10 more missing after the restart
    c = LossCounter()
    c.add_many(s + restart)
    assert c.missing == 777 + 10
    assert c.duplicates == 40 and c.restarts == 1
    assert c.period_ns == T
    assert c.received == len(t) - 777 + 3000 - 10
    assert c.expected == c.received + c.missing
    assert state_losses(np.asarray(s + restart)) == c.as_dict()  # evaluate counts the same way


def test_loss_counter_reports_each_gap_online_and_bounded_memory():
    c = LossCounter(max_steps=8)
    got = [c.add(x * T) for x in (0, 1, 2, 5, 6, 10)]
    assert got == [0, 0, 0, 2, 0, 3]
    assert c.missing == 5 and c.gaps == 2
    jitter = LossCounter(max_steps=16)
    jitter.add_many(np.cumsum(np.full(5000, T) + np.random.default_rng(0).integers(-1000, 1000, 5000)))
    assert len(jitter._steps) <= 16  # wall-clock-like stamps do not grow the tally without bound
    assert "received" in jitter.describe()


# ----------------------------------------------------------------------------------- input ranges
def test_state_bounds_reject_absurd_states_and_pass_real_ones(model):
    b = state_bounds(model)
    reader = StateReader(model.labels, bounds=b)
    n = model.n_dof

    def Msg(x: np.ndarray, t_ns: int = 0) -> SimpleNamespace:
        sec, nsec = divmod(t_ns, 1_000_000_000)
        return SimpleNamespace(name=model.labels, position=list(x[:n]), velocity=list(x[n:]),
                               header=SimpleNamespace(stamp=SimpleNamespace(sec=sec, nanosec=nsec)))

    # a real, strongly excited state: impulse far above the reference, then 2000 periods
    p = defaults(plant_settings(model))
    p.update(impulse_magnitude=1.0, divergence_limit=1.0)
    sim = PlantSimulator(model, p)
    sim.impulse()
    peak = 0.0
    for k in range(200):
        sim.advance()
        assert reader.parse(Msg(sim.x, (k + 1) * T)) is not None, reader.error
        peak = max(peak, float(np.abs(sim.x).max()))
    assert peak > 0
    # displacement of the whole state at the bound scale passes, beyond it does not
    for bad in (1e30, 1e308, -1e308):
        x = sim.x.copy()
        x[n + 3] = bad  # a velocity
        assert reader.parse(Msg(x, 10**9)) is None and reader.error_kind == "range", bad
        assert "beyond the physical bound" in reader.error and "_dot" in reader.error
    x = np.zeros(2 * n)
    x[np.flatnonzero(model.translation_mask)[0]] = 0.5  # 0.5 m of a 0.254 m panel
    assert reader.parse(Msg(x, 2 * 10**9)) is None and reader.error_kind == "range"
    assert "m is beyond" in reader.error


def test_flight_condition_range(model):
    lam_max = default_lambda_max(model)
    assert lam_max == 5500.0  # 10 x the two-mode estimate 546.2, rounded up to 2 digits
    assert default_lambda_max(build_model("swept_cantilever")) == 14000.0
    assert FALLBACK_LAMBDA_MAX > lam_max
    q = lambda lam: model.flight(lam).q  # noqa: E731
    assert flight_problem(model, q(300.0), lam_max) is None
    assert flight_problem(model, q(lam_max), lam_max) is None
    assert "negative" in flight_problem(model, -1.0, lam_max)
    assert "not finite" in flight_problem(model, math.nan, lam_max)
    assert "above lambda_max" in flight_problem(model, q(1e300), lam_max)
    assert "above lambda_max" in flight_problem(model, q(1e5), lam_max)


# ----------------------------------------------------------------------------------- authority
def test_protections_are_read_only(model):
    plant = plant_settings(model)
    for k in ("command_timeout", "divergence_limit", "lambda_max", "actuators", "dt", "publish_rate",
              "controller_period_samples", "delay_samples"):
        assert plant[k].read_only, k
    for k in ("lambda", "lambda_rate", "mach", "turbulence_intensity"):
        assert not plant[k].read_only, k  # the experiment itself stays settable, bounded by lambda_max
    assert plant["lambda_max"].default == default_lambda_max(model)
    ctl = controller_settings(model, 508.6)
    for k in ("v_max", "state_timeout", "actuators", "max_displacement", "controller_period_samples",
              "delay_samples"):
        assert ctl[k].read_only, k
    for k in ("q", "r", "lambda_design", "modes", "enabled"):
        assert not ctl[k].read_only, k
    for k in ("warn_angle", "error_angle", "warn_damping", "error_damping", "coalescence_separation", "warn_margin",
              "error_margin", "model.enabled", "data.enabled", "sensors.enabled", "warning_source", "lambda_max",
              "sensors.update_rate", "data.persistence", "sensors.persistence", "frozen_samples", "follow_controller",
              "closed_loop.window", "closed_loop.min_similarity", "closed_loop.max_lag", "closed_loop.hold"):
        assert k in PROTECTIONS and MONITOR_SETTINGS[k].read_only, k


def test_pipeline_counts_missing_states(model):
    pipe = MonitorPipeline(model)
    t = np.arange(400) * T
    keep = np.ones(400, bool)
    keep[[50, 51, 52, 300]] = False
    X = np.zeros((int(keep.sum()), 2 * model.n_dof))
    pipe.feed(t[keep], X)
    out = pipe.process(final=True)
    assert pipe.losses.missing == 4 and pipe.losses.gaps == 2
    assert [k for _, k in out.losses] == [3, 1]


def test_message_builders_refuse_non_finite():
    pytest.importorskip("rclpy")
    from panel_flutter_ros.interfaces.command import PiezoCommand
    from panel_flutter_ros.interfaces.flight import FlightSample
    from panel_flutter_ros.ros.messages import NonFiniteError, StateMessage, command_msg, flight_msg, float_msg

    with pytest.raises(NonFiniteError):
        command_msg(PiezoCommand(np.array([1.0, np.nan])))
    with pytest.raises(NonFiniteError):
        flight_msg(FlightSample(0, math.inf))
    with pytest.raises(NonFiniteError):
        float_msg(math.nan, "angle")
    sm = StateMessage(["n1.w"])
    ok = sm.fill(5, np.array([1.0]), np.array([2.0]))
    with pytest.raises(NonFiniteError):
        sm.fill(10, np.array([np.inf]), np.array([0.0]))
    assert list(ok.position) == [1.0] and ok.header.stamp.nanosec == 5  # the last good message is unchanged
    assert float_msg(1.5).data == 1.5
