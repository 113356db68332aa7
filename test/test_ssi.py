"""Streaming covariance-driven SSI: synthetic systems, running sums, angles from sensors (no ROS)."""

import numpy as np
import pytest

from panel_flutter_ros.analysis.orientation import lowest_state_modes, orientation_angle
from panel_flutter_ros.analysis.statespace import discretize, state_matrices
from panel_flutter_ros.model.panel import PanelModel
from panel_flutter_ros.model.sensors import sensor_matrices
from panel_flutter_ros.monitoring.ssi import (
    ModalProjection,
    NotReady,
    StreamingSSI,
    batch_ssi,
    model_sensor_angle,
)
from panel_flutter_ros.sim.sensors import measure, sensor_output, simulate

FREQ = np.array([50.0, 120.0, 131.0])
ZETA = np.array([0.01, 0.02, 0.015])
DT = 1e-3


def synthetic(n: int = 20000, noise: float = 0.05, seed: int = 1) -> np.ndarray:
    """Five channels of three modes (two of them close) driven by white noise, plus 5 % sensor noise."""
    rng = np.random.default_rng(seed)
    w = 2 * np.pi * FREQ
    A = np.zeros((6, 6))
    A[:3, 3:] = np.eye(3)
    A[3:, :3] = -np.diag(w**2)
    A[3:, 3:] = -np.diag(2 * ZETA * w)
    B = np.zeros((6, 3))
    B[3:] = np.eye(3)
    Ad, Bd = discretize(A, B, DT)
    x, X = np.zeros(6), np.empty((n, 6))
    for k in range(n):
        X[k] = x
        x = Ad @ x + Bd @ rng.standard_normal(3)
    Y = X[:, :3] @ rng.standard_normal((5, 3)).T
    return Y + noise * Y.std(axis=0) * rng.standard_normal(Y.shape)


def test_recovers_frequencies_and_damping_of_a_known_system():
    res = batch_ssi(synthetic()[:10000], DT)
    assert len(res.modes) >= 3
    f = res.frequencies_hz
    for fk, zk in zip(FREQ, ZETA, strict=True):
        j = int(np.argmin(np.abs(f - fk)))
        m = res.modes[j]
        assert abs(m.frequency_hz / fk - 1) < 0.005, (fk, m)
        assert abs(m.damping_ratio - zk) < 0.006, (zk, m)
        assert m.frequency_std_hz < 0.01 * fk and m.count >= 5
    # no spurious lightly damped mode between and around the true ones
    assert all(np.min(np.abs(FREQ - mm.frequency_hz)) < 2.0 for mm in res.modes)


def test_running_sums_equal_the_batch_correlations():
    Y = synthetic(6000)
    a = StreamingSSI(DT, 5, window=3000)
    for y in Y[:4500]:
        a.push(y)
    b = StreamingSSI(DT, 5, window=3000)
    b.extend(Y[:1000])
    b.extend(Y[1000:2999])
    b.extend(Y[2999:4500])
    ref = StreamingSSI(DT, 5, window=3000)
    ref.extend(Y[1500:4500])
    scale = np.abs(ref.correlations()).max()
    for est in (a, b):
        assert est.n_samples == 3000
        assert np.abs(est.correlations() - ref.correlations()).max() < 1e-12 * scale
    ra, rr = a.identify(), ref.identify()
    np.testing.assert_allclose(ra.frequencies_hz, rr.frequencies_hz, rtol=1e-9)


def test_pushed_samples_count_and_enter_the_sums_between_extends_reads_and_resets():
    # push() gathers samples into blocks; every reader must see them, in time order with extend().
    Y = synthetic(3000)
    est = StreamingSSI(DT, 5, window=1000)
    k = 0
    for n_push, n_ext in ((37, 100), (200, 0), (1, 450), (700, 3), (64, 0), (5, 1)):
        for y in Y[k : k + n_push]:
            est.push(y)
        if n_ext:
            est.extend(Y[k + n_push : k + n_push + n_ext])
        k += n_push + n_ext
        assert est.n_samples == min(k, 1000)
        ref = StreamingSSI(DT, 5, window=1000)
        ref.extend(Y[max(0, k - 1000) : k])
        scale = np.abs(ref.correlations()).max()
        assert np.abs(est.correlations() - ref.correlations()).max() < 1e-12 * scale
    for y in Y[k : k + 10]:
        est.push(y)
    est.recompute()  # the drift guard with samples pending
    ref = StreamingSSI(DT, 5, window=1000)
    ref.extend(Y[k + 10 - 1000 : k + 10])
    assert np.abs(est.correlations() - ref.correlations()).max() < 1e-12 * np.abs(ref.correlations()).max()
    est.push(Y[0])
    est.reset()
    assert est.n_samples == 0
    with pytest.raises(NotReady, match="0 of 1000"):
        est.identify()


def test_not_ready_and_bad_input():
    est = StreamingSSI(DT, 5, window=1000)
    with pytest.raises(NotReady, match="0 of 1000"):
        est.identify()
    with pytest.raises(ValueError, match="shape"):
        est.push(np.zeros(4))
    with pytest.raises(ValueError, match="NaN"):
        est.push(np.array([0, 0, np.nan, 0, 0]))
    assert est.n_samples == 0
    with pytest.raises(ValueError, match="window"):
        StreamingSSI(DT, 5, window=20, block_rows=8)
    with pytest.raises(ValueError, match="orders"):
        StreamingSSI(DT, 2, window=1000, block_rows=8, orders=[4, 40])


# ------------------------------------------------------------------------------------ the panel


@pytest.fixture(scope="module")
def panel():
    model = PanelModel.from_file("ss_square")
    sm = sensor_matrices(model, "acc9")
    _, Phi = model.lowest_modes(6)
    return model, sm, ModalProjection(sm, Phi)


# Documented bound (README, "Sensors and output-only monitoring"): with the default 9-accelerometer
# layout at 5 % noise, 1 s windows at 2 kHz, the SEREP angle is within 3 deg of the model's
# mass-metric angle and the sensor-metric angle within 5 deg of the model's modes seen by the same
# sensors, up to 75 % of the boundary (bench/sensors.py measures the whole range).
SEREP_BOUND_DEG = 3.0
SENSOR_BOUND_DEG = 5.0


@pytest.mark.parametrize("lam", [0.0, 250.0, 400.0])
def test_angle_from_sensors_matches_the_model(panel, lam):
    model, sm, proj = panel
    rng = np.random.default_rng(7)
    n = model.n_dof
    F_d = model.M @ model.lowest_modes(4)[1] * 0.5  # modal loads on the first 4 modes
    rec = simulate(model, lam, np.zeros((n, 0)), F_d, lambda k: rng.standard_normal((k, 4)), 6000, 5e-4, 5)
    out = sensor_output(model, sm, lam, F_d=F_d)
    meas = measure(sm, out, rec.x, 2000.0, D=rec.d, noise_fraction=0.05, seed=1)
    est = StreamingSSI(5e-4, sm.n_channels, window=2000)
    est.extend(meas.y[-2000:])
    res = est.identify()
    pair = lowest_state_modes(state_matrices(model, lam)[0])
    truth = orientation_angle(pair.shapes[:, 0], pair.shapes[:, 1], model.M)
    m1, m2 = res.lowest_pair()
    np.testing.assert_allclose([m1.frequency_hz, m2.frequency_hz], pair.frequencies_hz, rtol=0.03)
    serep, residual = proj.angle(m1, m2)
    assert abs(serep - truth) < SEREP_BOUND_DEG, (serep, truth)
    assert residual < 0.05
    assert abs(res.angle_deg - model_sensor_angle(sm, pair.s, pair.shapes)) < SENSOR_BOUND_DEG


def test_select_pair_takes_the_coupled_partner_of_a_near_degenerate_pair(panel):
    from panel_flutter_ros.monitoring.ssi import IdentifiedMode, SSIResult, select_pair

    def mode(f, shape):
        v = np.asarray(shape, complex)
        return IdentifiedMode(f, 0.02, 0.1, 0.001, v / np.linalg.norm(v), complex(-0.02 * f, f), 10)

    a, b, c = mode(200.0, [1, 0, 0]), mode(460.0, [0, 1, 0]), mode(470.0, [1, 1, 0])
    res = SSIResult([a, b, c], np.arange(4), [], np.ones(3), 100, 1e-3, None)
    p = select_pair(res)
    assert p.second is c and np.isclose(p.angle_sensor_deg, 45.0)
    assert select_pair(SSIResult([a], np.arange(4), [], np.ones(3), 100, 1e-3, None)) is None


def test_pair_tracker_gives_none_when_a_window_misses_a_mode_of_the_pair():
    from panel_flutter_ros.monitoring.ssi import IdentifiedMode, PairTracker, SSIResult

    def mode(f, shape):
        v = np.asarray(shape, complex)
        return IdentifiedMode(f, 0.05, 0.1, 0.001, v / np.linalg.norm(v), complex(-0.05 * f, f), 10)

    def res(*modes):
        return SSIResult(list(modes), np.arange(4), [], np.ones(3), 100, 1e-3, None)

    m11, m21, m12 = mode(262.0, [1, 1, 0.2]), mode(460.0, [1, -1, 0]), mode(480.0, [0, 0.2, 1])
    tr = PairTracker()
    first = tr.update(res(m11, m21, m12))
    assert (first.first, first.second) == (m11, m21)
    # the heavily damped first mode is missed: no estimate, not the (2,1)/(1,2) neighbours as a "coalescence"
    assert tr.update(res(m21, m12)) is None and tr.misses == 1
    drifted = mode(265.0, [1, 1, 0.25])
    again = tr.update(res(drifted, m21, m12))
    assert again.first is drifted and again.second is m21 and tr.misses == 0
