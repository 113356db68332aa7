"""Delay-aware sampled-data LQR (issue 10, items 1-2): timing, design, full-model boundary, controller, plant slots."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from panel_flutter_ros.control.delayed import (
    CommandError,
    CommandSchedule,
    DelayedController,
    DelayedGain,
    LognormalLatency,
    LoopTiming,
    SampledPlant,
    delay_augmented,
    delayed_closed_loop_boundary,
    delayed_closed_loop_matrix,
    delayed_loop_matrix,
    delayed_stability_range,
    design_delayed_lqr,
    prediction_map,
    simulate_delayed_loop,
    uncompensated_gain,
)
from panel_flutter_ros.control.lqr import (
    LqrError,
    closed_loop_boundary,
    design_lqr,
    modal_state_matrices,
    sampled_closed_loop_matrix,
    sampled_cost,
    spectral_radius,
    weight_matrix,
)
from panel_flutter_ros.model.panel import PanelModel

TS = 5e-4


@pytest.fixture(scope="module")
def model() -> PanelModel:
    return PanelModel.from_file("ss_square")


@pytest.fixture(scope="module")
def default_design(model):
    """The controller node's default: all patches, 8 modes, q = 3e7, lambda_d = 410, discrete at 0.5 ms."""
    return design_lqr(model, "all", 410.0, 3e7, n_modes=8, sample_time=TS).require()


@pytest.fixture(scope="module")
def light(model):
    """A cheaper design (4 modes, q = 1e6) redesigned for d = 0, 1, 2 at N = 1 (all stable from lambda = 0)."""
    return {d: design_delayed_lqr(model, "all", 410.0, 1e6, n_modes=4, timing=LoopTiming(TS, 1, d)) for d in (0, 1, 2)}


@pytest.fixture(scope="module")
def light_ranges(model, light):
    sp = SampledPlant(model, light[0].layout.E, TS)
    return {d: delayed_stability_range(model, g, lam_max=1500.0, plant=sp) for d, g in light.items()}


# ------------------------------------------------------------------------------------ timing


def test_loop_timing_semantics():
    tm = LoopTiming(5e-4, 4, 3)
    assert tm.controller_period == pytest.approx(2e-3)
    assert tm.controller_period_ns == 2_000_000 and tm.state_period_ns == 500_000
    assert tm.latency_budget == pytest.approx(6e-3)
    assert tm.sample_index(4_000_000) == 2 and tm.sample_index(4_500_000) is None
    assert tm.slot_start_ns(4_000_000) == 10_000_000  # t_k + d Tc
    assert LoopTiming().latency_budget == 0.0  # d = 0: lock-step


@pytest.mark.parametrize("kwargs, message", [
    ({"state_period": 0.0}, "state_period"), ({"state_period": math.nan}, "state_period"),
    ({"controller_period_samples": 0}, "controller_period_samples"),
    ({"controller_period_samples": 1.5}, "controller_period_samples"),
    ({"delay_samples": -1}, "delay_samples"), ({"delay_samples": True}, "delay_samples"),
])
def test_loop_timing_rejects_bad_values(kwargs, message):
    with pytest.raises(ValueError, match=message):
        LoopTiming(**kwargs)


# ------------------------------------------------------------------------------------ augmented model


def test_augmentation_and_prediction_map_reproduce_a_delayed_recursion():
    rng = np.random.default_rng(3)
    n, m, d = 5, 2, 3
    Ad, Bd = 0.3 * rng.standard_normal((n, n)), rng.standard_normal((n, m))
    u = rng.standard_normal((20, m))
    x = [rng.standard_normal(n)]
    for k in range(19):  # x_{k+1} = Ad x_k + Bd u_{k-d}, u_j = 0 for j < 0
        x.append(Ad @ x[k] + Bd @ (u[k - d] if k >= d else np.zeros(m)))
    Az, Bz = delay_augmented(Ad, Bd, d)
    P = prediction_map(Ad, Bd, d)
    z = np.concatenate([x[0], np.zeros(m * d)])
    for k in range(15):
        np.testing.assert_allclose(z[:n], x[k], atol=1e-12)
        np.testing.assert_allclose(P @ z, x[k + d], atol=1e-12)
        z = Az @ z + Bz @ u[k]
    assert delay_augmented(Ad, Bd, 0)[0] is Ad


def test_delay_zero_reproduces_the_sampled_design_exactly(model, default_design):
    g = design_delayed_lqr(model, "all", 410.0, 3e7, n_modes=8, timing=LoopTiming(TS, 1, 0))
    assert np.array_equal(g.gain_x, default_design.gain) and g.gain_u.shape == (16, 0)
    for lam in (0.0, 600.0, 1229.0):
        assert np.array_equal(delayed_closed_loop_matrix(model, g, lam),
                              sampled_closed_loop_matrix(model, default_design, lam, TS))
    b = delayed_closed_loop_boundary(model, g, lam_max=1500.0)
    ref = closed_loop_boundary(model, default_design, lam_max=1500.0)
    assert b.lam == pytest.approx(ref.lam, rel=1e-12) and b.lam == pytest.approx(1229.53, abs=0.01)
    assert b.frequency_hz == pytest.approx(ref.frequency_hz, rel=1e-9)


def test_compensated_gain_is_the_delay_free_gain_on_the_predicted_state(model):
    """The DARE of the augmented problem solved independently equals K_0 P (optimal control of a delayed system)."""
    tm = LoopTiming(TS, 2, 2)
    g = design_delayed_lqr(model, "all", 410.0, 1e6, n_modes=4, timing=tm)
    b = g.base
    A, B = modal_state_matrices(model, 410.0, b.layout.E, b.Phi)
    Ad, Bd, _, _, _ = sampled_cost(A, B, weight_matrix("identity", 1e6, b.omega), np.eye(16), tm.controller_period)
    K0P = b.modal_gain @ prediction_map(Ad, Bd, 2)
    np.testing.assert_allclose(g.modal_gain, K0P, rtol=0, atol=1e-7 * np.abs(K0P).max())
    assert g.riccati_residual < 1e-10 and g.gain_u.shape == (16, 32)


def test_failures_are_reported(model):
    with pytest.raises(LqrError, match="Riccati"):  # lambda_d = 0, all modes: not stabilizable
        design_delayed_lqr(model, "all", 0.0, 1e6, timing=LoopTiming(TS, 1, 1))
    g = design_delayed_lqr(model, "all", 410.0, 1e6, n_modes=4, timing=LoopTiming(TS, 1, 1))
    coarse = PanelModel.from_file("ss_square", mesh=(2, 2))
    with pytest.raises(ValueError, match="DOFs"):
        delayed_closed_loop_matrix(coarse, g, 100.0)


# ------------------------------------------------------------------------------------ boundary vs delay


def test_boundary_decreases_with_delay(light_ranges):
    b = [light_ranges[d] for d in (0, 1, 2)]
    assert all(r.from_zero for r in b)
    assert b[0].hi == pytest.approx(1160.79, abs=0.01)  # docs/control_study.md §10 (4 modes, q = 1e6, discrete)
    assert b[0].hi > b[1].hi > b[2].hi > 545.46  # still above the open loop 545.45
    assert b[1].hi == pytest.approx(955.57, abs=0.01) and b[2].hi == pytest.approx(773.35, abs=0.01)


def test_delay_free_default_gain_is_unstable_one_sample_late(model, default_design):
    """Today's default applied one 0.5 ms period late: unstable everywhere (rho ~1.5 at the 1 kHz Nyquist mode)."""
    late = uncompensated_gain(default_design, LoopTiming(TS, 1, 1))
    for lam in (0.0, 410.0, 800.0):
        assert spectral_radius(delayed_closed_loop_matrix(model, late, lam)) > 1.3


@pytest.mark.parametrize("N, d", [(1, 1), (2, 1)])
def test_boundary_matches_a_direct_simulation_either_side(model, N, d, light, light_ranges):
    """Plant stepping at its own 0.5 ms period, controller object every N states, command slots by the schedule."""
    if N == 1:
        g, lam_cr = light[d], light_ranges[d].hi
    else:
        g = design_delayed_lqr(model, "all", 410.0, 1e7, n_modes=8, timing=LoopTiming(TS, N, d))
        lam_cr = delayed_closed_loop_boundary(model, g, lam_max=1500.0).lam
    tc = g.timing.controller_period
    for f, sign in ((0.99, -1.0), (1.01, 1.0)):
        lam = f * lam_cr
        rate = math.log(spectral_radius(delayed_closed_loop_matrix(model, g, lam))) / tc
        run = simulate_delayed_loop(model, g, lam, 6000, plant_substeps=True)
        assert run.on_time == 6000 - d and run.late == d and run.guarded == 0  # the first d slots: no command yet
        assert np.sign(run.growth_rate()) == sign == np.sign(rate)
        assert run.growth_rate() == pytest.approx(rate, rel=0.1)


def test_one_slot_late_commands_behave_as_one_more_delay(model, light):
    """Every command arriving within the slot after its own: the plant holds the previous one, i.e. the loop is
    the d + 1 loop whose controller still assumes d; the simulated growth is that matrix's."""
    g = light[1]
    tc = g.timing.controller_period
    lam = 300.0  # on time: decays at 152 1/s; one slot late: grows at 67 1/s
    Ad, Bd = SampledPlant(model, g.layout.E, tc)(lam)
    late_matrix = delayed_loop_matrix(Ad, Bd, g.gain_x, np.hstack([g.gain_u, np.zeros((16, 16))]))
    rate = math.log(spectral_radius(late_matrix)) / tc
    run = simulate_delayed_loop(model, g, lam, 2000, latencies=np.full(2000, 1.5 * tc), plant_substeps=False)
    assert run.late == 2000 and run.on_time == 0
    assert run.growth_rate() == pytest.approx(rate, rel=0.05)
    assert rate > math.log(spectral_radius(delayed_closed_loop_matrix(model, g, lam))) / tc


# ------------------------------------------------------------------------------------ controller side


def _toy_gain(d: int, m: int = 2, n_dof: int = 2) -> DelayedGain:
    class _Layout:
        v_max = 10.0
        n_patches = m

    class _Base:
        layout = _Layout()

    rng = np.random.default_rng(0)
    return DelayedGain(timing=LoopTiming(TS, 1, d), base=_Base(), gain_x=rng.standard_normal((m, 2 * n_dof)),
                       gain_u=rng.standard_normal((m, m * d)), compensated=True)


def test_step_has_the_delayed_semantics():
    g = _toy_gain(2)
    ctl = DelayedController(g, v_max=1e9)
    rng = np.random.default_rng(1)
    past = [np.zeros(2), np.zeros(2)]  # u_{k-1}, u_{k-2}
    for k in range(6):
        x = rng.standard_normal(4)
        u = ctl.step(x, sample=k)
        np.testing.assert_allclose(u, -(g.gain_x @ x + g.gain_u @ np.concatenate(past)), rtol=1e-13)
        past = [u, past[0]]
    assert ctl.commands == 6 and ctl.saturations == 0
    # a re-sent state (same sample): same answer, nothing advances
    np.testing.assert_array_equal(ctl.step(np.zeros(4), sample=5), past[0])
    # samples 6 and 7 skipped: the plant held u_5 over their slots, so both entries of the buffer are u_5
    x = rng.standard_normal(4)
    u8 = ctl.step(x, sample=8)
    np.testing.assert_allclose(u8, -(g.gain_x @ x + g.gain_u @ np.concatenate([past[0], past[0]])), rtol=1e-13)
    assert ctl.skipped == 2
    with pytest.raises(ValueError, match="older"):
        ctl.step(x, sample=3)
    with pytest.raises(ValueError, match="shape"):
        ctl.step(np.zeros(5))


def test_saturated_command_is_what_enters_the_buffer():
    g = _toy_gain(1)
    ctl = DelayedController(g, v_max=0.5)
    x = np.array([10.0, -7.0, 3.0, 1.0])
    u0 = ctl.step(x)
    assert np.all(np.abs(u0) <= 0.5) and ctl.saturations == 1 and ctl.patch_saturations.sum() >= 1
    u1 = ctl.step(np.zeros(4))
    np.testing.assert_allclose(u1, np.clip(-(g.gain_u @ u0), -0.5, 0.5))


@pytest.mark.parametrize("value", [1e308, -1e308, math.inf, math.nan])
def test_step_never_returns_nan(model, default_design, value):
    """Issue 11 item 5: states of +-1e308 gave NaN commands. Guard first, then saturate."""
    for d in (0, 2):
        ctl = DelayedController(uncompensated_gain(default_design, LoopTiming(TS, 1, d)))
        x = np.full(2 * model.n_dof, value)
        x[::3] *= -1.0
        u = ctl.step(x)
        assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= default_design.v_max)
        if math.isfinite(value):
            assert ctl.guarded == 0 and ctl.saturations == 1 and np.any(np.abs(u) == default_design.v_max)
        else:
            assert ctl.guarded == 1 and np.all(u == 0.0) and "not finite" in ctl.guard_reason
        u2 = ctl.step(np.zeros(2 * model.n_dof))  # the buffer holds the applied (finite) command
        assert np.all(np.isfinite(u2))


# ------------------------------------------------------------------------------------ plant side


def test_command_schedule_slots_late_commands_and_timeout():
    tm = LoopTiming(TS, 2, 1)  # Tc = 1 ms, slot = stamp + 1 ms
    ms = 1_000_000
    s = CommandSchedule(tm, timeout_ns=3 * ms)
    u = [np.full(1, float(k)) for k in range(10)]
    assert not s.ready(1 * ms)
    s.submit(0, u[0], arrival_ns=int(0.4 * ms))          # on time for slot 1 ms
    assert s.ready(1 * ms) and not s.ready(0)            # lock-step would wait for these
    assert s.advance(0) is None                          # nothing for slot 0 yet
    assert s.advance(1 * ms).u[0] == 0.0
    s.submit(1 * ms, u[1], arrival_ns=int(2.3 * ms))     # late for slot 2 ms
    assert s.advance(2 * ms).u[0] == 0.0                 # previous command held
    s.submit(2 * ms, u[2], arrival_ns=int(2.9 * ms))     # on time for slot 3 ms
    assert s.advance(3 * ms).u[0] == 2.0                 # the newer one wins; the late one is never applied
    s.submit(3 * ms, u[3], arrival_ns=int(4.5 * ms))     # late
    s.submit(4 * ms, u[4], arrival_ns=int(5.5 * ms))     # late
    assert s.advance(4 * ms).u[0] == 2.0
    assert s.advance(5 * ms).u[0] == 3.0                 # late one used in the next slot (its own is late too)
    assert s.advance(6 * ms).u[0] == 4.0
    assert (s.on_time, s.late) == (2, 5)  # own command applied in slots 1 and 3 only
    assert s.advance(9 * ms + 1) is None and s.timed_out == 1  # held 3.5 ms after its arrival: 0 V
    with pytest.raises(CommandError, match="not a controller sample"):
        s.submit(500_000, u[0], arrival_ns=ms)
    with pytest.raises(CommandError, match="future"):
        s.submit(8 * ms, u[0], arrival_ns=7 * ms)
    flood = CommandSchedule(tm, max_pending=3)
    for k in range(10):
        flood.submit(k * ms, u[k], arrival_ns=k * ms)
    assert flood.dropped == 7 and flood.advance(10 * ms).u[0] == 9.0  # the newest survive


def test_lognormal_latency_quantiles():
    lat = LognormalLatency(2.4e-3, 11e-3)
    assert lat.miss_probability(2.4e-3) == pytest.approx(0.5)
    assert lat.miss_probability(11e-3) == pytest.approx(0.01)
    assert lat.miss_probability(0.0) == 1.0
    x = lat.sample(np.random.default_rng(0), 200_000)
    assert np.quantile(x, [0.5, 0.99]) == pytest.approx([2.4e-3, 11e-3], rel=0.03)
    with pytest.raises(ValueError):
        LognormalLatency(3e-3, 1e-3)


# ------------------------------------------------------------------------------------ CLI


def test_control_study_delay_cli(capsys):
    from panel_flutter_ros.cli.main import main

    rc = main(["control-study", "ss_square", "--actuators", "all", "--modes", "4", "--q", "1e6", "--lambda-design",
               "410", "--delay-samples", "0", "1", "--latency", "0.2e-3", "1e-3", "--lambda-max", "1500",
               "--scan-steps", "20", "--json",
               "--quiet"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    rows = out["rows"]
    assert [r["delay_samples"] for r in rows] == [0, 1]
    assert rows[0]["compensated"]["boundary"] == pytest.approx(1160.79, abs=0.01)
    assert rows[0]["uncompensated"] == rows[0]["compensated"]
    assert rows[1]["compensated"]["boundary"] == pytest.approx(955.57, abs=0.01)
    assert rows[1]["latency_budget_s"] == pytest.approx(5e-4)
    assert rows[1]["miss_probability"] == pytest.approx(LognormalLatency(0.2e-3, 1e-3).miss_probability(5e-4))
    assert rows[0]["miss_probability"] == 1.0  # d = 0 needs lock-step
    assert main(["control-study", "ss_square", "--delay-samples", "1", "--late-commands", "--quiet"]) == 2


def test_late_command_growth_equals_the_deterministic_rate_when_nothing_is_late(model, light):
    from panel_flutter_ros.control.delayed import late_command_growth

    g = light[1]
    for lam in (300.0, 1000.0):  # stable, unstable
        rate = math.log(spectral_radius(delayed_closed_loop_matrix(model, g, lam))) / TS
        est = late_command_growth(model, g, lam, LognormalLatency(1e-6, 2e-6), n_samples=4000)
        assert est == pytest.approx(rate, rel=0.03)
