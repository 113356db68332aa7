"""Sensors in the suite's loop, without ROS (issue 12): the plant's virtual sensors, the monitor's
output-only ``sensors`` estimator through :class:`MonitorPipeline`, the LQG controller on the sensor
channels in the lock-step :class:`OfflineSuite`.

* the ``sensors`` message format: the description's JSON and its checks; the reader rejects wrong
  lengths, NaN and unknown channel names, reorders known ones;
* a sensor sample is the exact output ``C_x x + D_u u + D_f d`` with the inputs held over the step
  ending at the sample (noise off), relative noise calibrates on the RMS response and is then fixed;
* the LQG in the plant's loop (analog anti-alias filter simulated with the plant, one period of loop
  delay, the plant's command slots) gives exactly the commands of the analysed closed loop, and its
  full-plant boundary is confirmed by the sim-time run (decays 3 % below, diverges 3 % above);
* a monitor without the state (a test article) warns from the sensors alone, its sensors angle
  follows the model's; the results do not depend on batching; an LQG design is reported unverified.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from panel_flutter_ros.analysis.flutter import coalescence_boundary
from panel_flutter_ros.control.feedback import controller_settings
from panel_flutter_ros.control.lqg import lqg_stable_window, lqg_transition
from panel_flutter_ros.control.output_feedback import (
    OutputFeedbackLaw,
    lqg_problem,
    lqg_settings,
    output_feedback_from_settings,
    summarize_lqg,
)
from panel_flutter_ros.interfaces.design import DesignSummary
from panel_flutter_ros.interfaces.levels import Level
from panel_flutter_ros.interfaces.sensors import SensorDescription, SensorDescriptionError, SensorReader
from panel_flutter_ros.model.factory import build_model
from panel_flutter_ros.monitoring.pipeline import MonitorPipeline
from panel_flutter_ros.settings import check_values
from panel_flutter_ros.sim.plant import PlantSimulator, plant_settings
from panel_flutter_ros.sim.sensors import sensor_output
from panel_flutter_ros.sim.turbulence import disturbance_matrix
from panel_flutter_ros.suite import OfflineSuite

BOUNDARY = 545.453258  # open loop, ss_square


@pytest.fixture(scope="module")
def model():
    return build_model("ss_square")


def lqg_values(model, **kw):
    p = {**check_values(controller_settings(model, coalescence_boundary(model).lam), {}),
         **check_values(lqg_settings(model), {})}
    p.update(kw)
    return p


@pytest.fixture(scope="module")
def fixed_lqg(model):
    """The default LQG (acc9, 400 Hz 4th-order filter, 24 modes, one period of delay) with its filter fixed
    at lambda_design (the scheduled default is the slow test below)."""
    return output_feedback_from_settings(model, lqg_values(model, **{"lqg.schedule": False}),
                                         disturbance_matrix(model, 4))


class Msg:
    """A JointState-like message."""

    class _H:
        class _S:
            def __init__(self, ns):
                self.sec, self.nanosec = divmod(ns, 1_000_000_000)

        def __init__(self, ns):
            self.stamp = self._S(ns)

    def __init__(self, names, values, t_ns):
        self.name, self.position, self.velocity, self.effort = list(names), list(values), [], []
        self.header = self._H(t_ns)


# ------------------------------------------------------------------------------------------- format
def test_description_round_trip_and_checks(model):
    sim = PlantSimulator(model, check_values(plant_settings(model), {}))
    d = sim.sensors.description("ss_square", 3)
    back = SensorDescription.from_json(d.to_json())
    assert back == d and back.channel_names == [f"a{i}" for i in range(1, 10)] and back.units == ["m/s^2"] * 9
    assert back.rate_hz == 2000.0 and back.noise_kind == "relative" and not back.calibrated
    for bad, word in (("{", "not JSON"), ('{"panel": "x"}', "missing field 'layout'"),
                      (d.to_json().replace('"rate_hz": 2000.0', '"rate_hz": -1'), "rate_hz"),
                      (d.to_json().replace('"noise_kind": "relative"', '"noise_kind": "loud"'), "noise_kind"),
                      (d.to_json().replace('"name": "a2"', '"name": "a1"'), "unique")):
        with pytest.raises(SensorDescriptionError, match=word):
            SensorDescription.from_json(bad)


def test_reader_rejects_bad_samples_and_reorders_names():
    r = SensorReader(["a1", "a2", "a3"])
    s = r.parse(Msg(["a3", "a1", "a2"], [3.0, 1.0, 2.0], 10))
    assert s is not None and list(s.y) == [1.0, 2.0, 3.0]
    for msg, kind in ((Msg(["a1", "a2"], [1.0, 2.0], 20), "length"),
                      (Msg(["a1", "a2", "a3"], [1.0, 2.0], 20), "length"),
                      (Msg(["a1", "a2", "zz"], [1.0, 2.0, 3.0], 20), "names"),
                      (Msg(["a1", "a2", "a3"], [1.0, math.nan, 3.0], 20), "nonfinite"),
                      (Msg(["a1", "a2", "a3"], [1.0, 2.0, 3.0], 5), "stamp")):
        assert r.parse(msg) is None and r.error_kind == kind, (kind, r.error)
    assert r.rejected == 5 and r.rejected_by_kind["length"] == 2
    assert r.parse(Msg(["a1", "a2", "a3"], [1.0, 2.0, 3.0], 10)).duplicate


# ------------------------------------------------------------------------------------------- plant chain
def test_sample_is_the_exact_output_with_the_inputs_held_before_it(model):
    p = check_values(plant_settings(model), {"lambda": 300.0, "sensors.noise": 0.0})
    sim = PlantSimulator(model, p)
    rng = np.random.default_rng(1)
    ch = sim.sensors
    for _ in range(60):
        t = sim.t_ns
        y = sim.sensor_sample()
        out = sensor_output(model, ch.sensors, sim.lam_used, sim.layout.E, sim.struct.F_d)
        expect = out(sim.x[None], sim.u_held[None], sim.d_held[None])[0]
        np.testing.assert_allclose(y, expect, rtol=0, atol=1e-12 * max(1.0, np.abs(expect).max()))
        sim.commands.published(t)
        sim.commands.submit(rng.normal(0.0, 20.0, sim.layout.n_patches), t, t)
        sim.advance()
    assert np.any(sim.u_held) and np.any(sim.d_held)  # the accelerometers saw the held command and turbulence
    # a rate divisor samples at multiples of 2 state periods only
    sim2 = PlantSimulator(model, check_values(plant_settings(model), {"sensors.rate_divisor": 2}))
    taken = []
    for _ in range(6):
        taken.append(sim2.sensor_sample() is not None)
        sim2.advance()
    assert taken == [True, False] * 3


def test_relative_noise_calibrates_on_the_response_then_stays_fixed(model):
    p = check_values(plant_settings(model), {"lambda": 300.0, "sensors.calibration_time": 0.2, "sensors.seed": 4})

    def run(n):
        sim = PlantSimulator(model, p)
        Y, clean = [], []
        for _ in range(n):
            ch = sim.sensors
            out = ch.output(sim.lam_used)
            clean.append(out(sim.x[None], sim.u_held[None], sim.d_held[None])[0])
            Y.append(sim.sensor_sample())
            sim.advance()
        return sim, np.asarray(Y), np.asarray(clean)

    sim, Y, clean = run(1000)
    ch = sim.sensors
    assert ch.calibrated
    rms = np.sqrt(np.mean(clean[:400] ** 2, axis=0))  # the first 0.2 s
    np.testing.assert_allclose(ch.noise_std, 0.05 * rms, rtol=1e-6)
    noise = (Y - clean)[400:]
    np.testing.assert_allclose(noise.std(axis=0), ch.noise_std, rtol=0.15)
    _, Y2, _ = run(1000)
    np.testing.assert_array_equal(Y, Y2)  # seeded


# ------------------------------------------------------------------------------------------- LQG in the loop
def test_lqg_settings_are_checked_with_reasons(model):
    assert lqg_problem(model, lqg_values(model)) is None
    assert "anti-alias" in lqg_problem(model, lqg_values(model, **{"lqg.antialias_hz": 0.0}))
    assert "not found" in lqg_problem(model, lqg_values(model, **{"lqg.sensors": "acc99"}))
    assert "sampled loop" in lqg_problem(model, lqg_values(model, sample_time=0.0, delay_samples=0))
    assert lqg_problem(model, lqg_values(model, **{"lqg.sensors": "strain9", "lqg.antialias_hz": 0.0})) is None


def test_lqg_in_the_plant_loop_is_the_analysed_closed_loop(model, fixed_lqg):
    """OfflineSuite (plant with its analog filter, sampling, command slots; the law) against lqg_transition."""
    lam = 350.0
    suite = OfflineSuite(model, plant={"lambda": lam, "turbulence_intensity": 0.0, "sensors.noise": 0.0,
                                       "sensors.antialias_hz": 400.0}, lqg=fixed_lqg)
    suite.sim.impulse()
    x0 = suite.sim.x.copy()
    suite.run(0.1)
    U = np.array([u for _, u in suite.commands])
    T, Gu = lqg_transition(model, fixed_lqg.base, lam)
    xi = np.zeros(T.shape[0])
    xi[: x0.size] = x0
    V = []
    for _ in range(len(U)):
        V.append(Gu @ xi)
        xi = T @ xi
    V = np.asarray(V)
    assert len(U) == 200 and np.abs(V).max() > 1.0
    np.testing.assert_allclose(U, V, rtol=0, atol=1e-8 * np.abs(V).max())
    assert suite.output_law.gaps == 0 and suite.output_law.saturations == 0


def _confirm(model, fb, window) -> dict[float, float]:
    growth = {}
    for f in (0.97, 1.03):
        lam = f * window.hi
        # a small impulse: the linear regime (far from the 200 V saturation the linear boundary excludes)
        suite = OfflineSuite(model, plant={"lambda": lam, "turbulence_intensity": 0.0, "sensors.noise": 0.0,
                                           "sensors.antialias_hz": 400.0, "impulse_magnitude": 1e-5}, lqg=fb)
        suite.sim.impulse()
        rec = suite.run(1.0)
        assert f > 1 or suite.output_law.saturations == 0
        _, _, w = rec.arrays()
        growth[f] = np.inf if rec.held_at is not None else w[-200:].max() / w[100:300].max()
    return growth


def test_lqg_boundary_is_confirmed_in_the_lock_step_suite(model, fixed_lqg):
    w = lqg_stable_window(model, fixed_lqg.schedule(), lam_max=2000.0)
    assert w.stable and w.hi is not None and w.hi > BOUNDARY  # raises the open-loop boundary
    growth = _confirm(model, fixed_lqg, w)
    assert growth[0.97] < 0.1 and growth[1.03] > 10.0, growth


@pytest.mark.slow
def test_scheduled_default_lqg_boundary_is_confirmed(model):
    fb = output_feedback_from_settings(model, lqg_values(model), disturbance_matrix(model, 4))
    w = lqg_stable_window(model, fb.schedule(), lam_max=2000.0)
    assert w.hi is not None and 1.8 * BOUNDARY < w.hi < 2.5 * BOUNDARY  # 1148.8 (docs/sensors.md)
    growth = _confirm(model, fb, w)
    assert growth[0.97] < 0.1 and growth[1.03] > 10.0, growth


def test_output_feedback_law_steps_once_per_sample_and_restarts_after_a_gap(model, fixed_lqg):
    law = OutputFeedbackLaw(fixed_lqg)
    y = np.full(9, 0.1)
    tc = fixed_lqg.timing.controller_period_ns
    assert law.command(y, tc // 2 if tc > 1 else 1) is None or tc == 1  # not a controller sample
    u0 = law.command(y, 0)
    u1 = law.command(y, tc)
    assert u0.shape == (16,) and np.all(np.isfinite(u1)) and law.gaps == 0
    law.command(y, 3 * tc)  # sample 2 missing
    assert law.gaps == 1
    law.command(y, tc)  # an older sample: a restarted plant
    assert law.restarts == 1
    with pytest.raises(ValueError, match="finite"):
        law.command(np.full(9, np.nan), 2 * tc)
    law.swap(enabled=False)
    assert not np.any(law.command(y, 2 * tc))


def test_lqg_summary_and_the_monitor_treats_it_as_unverified(model, fixed_lqg):
    s = summarize_lqg(model, fixed_lqg, enabled=True, v_max=200.0, generation=1)
    back = DesignSummary.from_json(s.to_json())
    assert back.feedback == "lqg" and not back.state_feedback and back.sensor_channels[0] == "a1"
    assert back.delay_gain is None and back.delay_samples == 1 and "acc9" in back.design_kind
    pipe = MonitorPipeline(model, {})
    pipe.set_design(back)
    out = pipe.process()
    assert pipe.loop is pipe.model_estimator.open_loop
    assert any("output feedback" in n and "not verified" in n for n in out.loops)


# ------------------------------------------------------------------------------------------- monitor
def test_monitor_from_sensors_only_follows_the_model_and_warns_on_a_ramp(model):
    """No state to the monitor (a test article): the model estimator runs on the sensor clock; at steady
    lambda the sensors angle follows the model's; on a ramp the sensors estimator (default 1 s window)
    raises WARN and ERROR before the boundary."""
    steady = OfflineSuite(model, plant={"lambda": 0.75 * BOUNDARY}, monitor={}, monitor_states=False)
    ups = steady.run(2.0, block=400).output.updates
    sens = [u.estimate.angle_deg for u in ups if u.estimator == "sensors"]
    mod = [u.estimate.angle_deg for u in ups if u.estimator == "model"]
    assert not [u for u in ups if u.estimator == "data"] and all(u.stream == "sensors" for u in ups)
    assert len(sens) >= 8 and abs(np.median(sens) - mod[-1]) < 3.0, (sens, mod[-1])
    lam0, rate = 460.0, 20.0
    suite = OfflineSuite(model, plant={"lambda": lam0, "lambda_rate": rate, "lambda_max": 600.0},
                         monitor={"warning_source": "measured"}, monitor_states=False)
    rec = suite.run((BOUNDARY - lam0) / rate, block=400)
    first = {}
    for w in rec.output.warnings:
        first.setdefault(w.level, w)
    assert first[Level.WARN].source == "sensors" and first[Level.ERROR].source == "sensors", first
    assert lam0 + rate * first[Level.ERROR].stamp < BOUNDARY
    assert all(math.isfinite(u.estimate.angle_deg) for u in rec.output.updates)


def test_sensor_results_do_not_depend_on_batching(model):
    def run(block: int):
        suite = OfflineSuite(model, plant={"lambda": 400.0, "turbulence_seed": 3},
                             monitor={"data.window": 0.2, "sensors.window": 0.2})
        return suite.run(0.7, block=block)

    a, b = run(70), run(1400)
    ua = [(u.estimator, u.stamp, u.estimate.angle_deg) for u in a.output.updates]
    ub = [(u.estimator, u.stamp, u.estimate.angle_deg) for u in b.output.updates]
    assert any(e == "sensors" for e, _, _ in ua)
    assert [(e, t) for e, t, _ in ua] == [(e, t) for e, t, _ in ub]
    np.testing.assert_allclose([x for _, _, x in ua], [x for _, _, x in ub], rtol=0, atol=1e-9)
