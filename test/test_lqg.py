"""LQG output feedback: Kalman design, controller recursion, full-plant boundary confirmed by simulation (no ROS)."""

import numpy as np
import pytest

from panel_flutter_ros.control.lqg import (
    LqgController,
    LqgError,
    design_lqg,
    lqg_boundary,
    lqg_impulse_response,
    lqg_transition,
)
from panel_flutter_ros.control.lqr import Impulse, design_lqr
from panel_flutter_ros.model.panel import PanelModel
from panel_flutter_ros.model.sensors import sensor_matrices
from panel_flutter_ros.sim.sensors import sensor_output, simulate

DT = 5e-4


@pytest.fixture(scope="module")
def setup():
    # 1 % structural damping, strain gauges, 24 modelled modes (bench/sensors.py: the configurations
    # that are stable from lambda = 0); F_d = modal loads on the first 4 modes per unit intensity
    model = PanelModel.from_file("ss_square", structural_damping=0.01)
    sm = sensor_matrices(model, "strain9")
    lqr = design_lqr(model, "all", 410.0, 3e7, n_modes=24, sample_time=DT)
    F_d = model.M @ model.lowest_modes(4)[1] * 0.5
    return model, sm, lqr, F_d


def test_design_checks_and_summary(setup):
    model, sm, lqr, F_d = setup
    d = design_lqg(model, sm, lqr=lqr, turbulence_loads=F_d)
    assert d.estimator_radius < 1 and d.residual < 1e-6
    assert d.L.shape == (48, 9) and d.C.shape == (9, 48) and np.all(d.noise_std > 0)
    s = d.summary()
    assert s["controller"] == "lqg" and s["sensors"] == "strain9" and s["delay_samples"] == 0
    with pytest.raises(ValueError, match="whole number of samples"):
        design_lqg(model, sm, lqr=lqr, delay=-1)
    with pytest.raises(ValueError, match="noiseless channel"):
        design_lqg(model, sm, lqr=lqr, noise_std=0.0)
    with pytest.raises(LqgError, match="LQR design failed"):
        design_lqg(PanelModel.from_file("ss_square"), sensor_matrices(PanelModel.from_file("ss_square"), "acc4"),
                   sample_time=DT, actuators="all", lambda_design=0.0, q=1e6)


@pytest.mark.parametrize("delay", [0, 2])
def test_controller_recursion_is_the_analysed_closed_loop(setup, delay):
    model, sm, lqr, F_d = setup
    lam = 350.0
    d = design_lqg(model, sm, lqr=lqr, turbulence_loads=F_d, delay=delay)
    ctrl = LqgController(d)
    out = sensor_output(model, sm, lam, lqr.layout.E)
    f, _ = Impulse().load(model)
    x0 = np.concatenate([np.zeros(model.n_dof), np.linalg.solve(model.matrices(lam)[0], f)])
    rec = simulate(model, lam, lqr.layout.E, np.zeros((model.n_dof, 0)), lambda k: np.zeros((k, 0)), 300, DT,
                   x0=x0, controller=ctrl.step, measure_fn=lambda x, u, _: out(x[None], u[None])[0], delay=delay)
    T, Gu = lqg_transition(model, d, lam)
    xi = np.zeros(T.shape[0])
    xi[: 2 * model.n_dof] = x0
    U = []
    for _ in range(300):
        U.append(Gu @ xi)
        xi = T @ xi
    U = np.array(U)
    np.testing.assert_allclose(rec.command, U, atol=1e-9 * np.abs(U).max())
    assert ctrl.saturations == 0


def test_lqg_boundary_is_confirmed_by_simulation(setup):
    model, sm, lqr, F_d = setup
    d = design_lqg(model, sm, lqr=lqr, turbulence_loads=F_d)
    b = lqg_boundary(model, d)
    assert b is not None and not b.unstable_at_start
    assert 545.0 < b.lam < 700.0  # above the open-loop boundary, far below full-state LQR (bench/sensors.py)
    f, _ = Impulse().load(model)
    growth = {}
    for lam in (0.97 * b.lam, 1.03 * b.lam):
        ctrl = LqgController(d)
        out = sensor_output(model, sm, lam, lqr.layout.E)
        x0 = np.concatenate([np.zeros(model.n_dof), np.linalg.solve(model.matrices(lam)[0], f)])
        rec = simulate(model, lam, lqr.layout.E, np.zeros((model.n_dof, 0)), lambda k: np.zeros((k, 0)), 4000, DT,
                       x0=x0, controller=ctrl.step, measure_fn=lambda x, u, _, o=out: o(x[None], u[None])[0])
        w = np.abs(rec.x[:, : model.n_dof][:, model.translation_mask]).max(axis=1)
        growth[lam] = w[-500:].max() / w[1500:2000].max()
    lo, hi = sorted(growth)
    assert growth[lo] < 0.5 and growth[hi] > 2.0, growth


def test_impulse_peak_voltage(setup):
    model, sm, lqr, F_d = setup
    r = lqg_impulse_response(model, design_lqg(model, sm, lqr=lqr, turbulence_loads=F_d), lam=400.0)
    assert 0 < r.peak_voltage < 1e4 and r.voltages.shape == (100, 16)


@pytest.mark.parametrize("order", [1, 2, 3, 4])
def test_antialias_realization_is_the_butterworth_filter(order):
    import scipy.signal as ss

    from panel_flutter_ros.control.lqg import AntiAlias

    A, B, C = AntiAlias(400.0, order, 1).single()
    w = 2 * np.pi * np.array([50.0, 400.0, 3000.0])
    H = [(C @ np.linalg.solve(1j * wk * np.eye(order) - A, B))[0, 0] for wk in w]
    _, ref = ss.freqs(*ss.butter(order, 2 * np.pi * 400.0, analog=True), w)
    np.testing.assert_allclose(H, ref, rtol=1e-12, atol=1e-15)
    with pytest.raises(ValueError, match="order"):
        AntiAlias(400.0, 0, 1)


def test_antialias_filter_makes_the_accelerometer_loop_work():
    # without the filter, aliased high modes seen by accelerometers destabilize the 8-mode LQG at every
    # lambda; a 4th-order 400 Hz analog filter in the loop (and in the design model) fixes it near lambda_d
    model = PanelModel.from_file("ss_square")
    sm = sensor_matrices(model, "acc9")
    lqr = design_lqr(model, "all", 410.0, 3e7, n_modes=8, sample_time=DT)
    F_d = model.M @ model.lowest_modes(4)[1] * 0.5
    rho = {}
    for fc in (None, 400.0):
        d = design_lqg(model, sm, lqr=lqr, turbulence_loads=F_d, antialias_hz=fc, antialias_order=4)
        rho[fc] = max(abs(np.linalg.eigvals(lqg_transition(model, d, lam)[0])).max() for lam in (410.0, 600.0))
    assert rho[None] > 2.0 and rho[400.0] < 1.0, rho
