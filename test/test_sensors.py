"""Virtual sensors: exact shape-function evaluation, layouts and their validation, measurement chain (no ROS)."""

import numpy as np
import pytest

from panel_flutter_ros.config import load_panel
from panel_flutter_ros.model.panel import PanelModel
from panel_flutter_ros.model.sensors import (
    Sensor,
    SensorLayout,
    SensorLayoutError,
    embedded_layouts,
    load_layout,
    parse_layout,
    reference_modes,
    sensor_matrices,
)
from panel_flutter_ros.sim.sensors import VirtualSensors, measure, sensor_output

A = 0.254


@pytest.fixture(scope="module")
def fine() -> PanelModel:
    return PanelModel.from_file("ss_square", mesh=(12, 12))


@pytest.fixture(scope="module")
def coarse() -> PanelModel:
    return PanelModel.from_file("ss_square")


def _nodal_vector(model: PanelModel, w, wx, wy, wxy) -> np.ndarray:
    """Free-DOF vector interpolating a field given by its value and derivative functions at the nodes."""
    X, Y = model.mesh.nodes[model.dof_node, 0], model.mesh.nodes[model.dof_node, 1]
    k = model.dof_kind
    return np.select([k == "w", k == "wx", k == "wy", k == "wxy"], [w(X, Y), wx(X, Y), wy(X, Y), wxy(X, Y)])


POINTS = np.array([[0.031, 0.077], [0.2, 0.11], [0.127, 0.127], [0.0635, 0.19], [0.2413, 0.0127]])


def _layout(points: np.ndarray, direction: float = 30.0) -> SensorLayout:
    s = [Sensor(f"d{i}", "displacement", *p) for i, p in enumerate(points)]
    s += [Sensor(f"g{i}", "strain", *p, direction_deg=direction) for i, p in enumerate(points)]
    s += [Sensor(f"b{i}", "strain", *p, direction_deg=direction, surface="bottom") for i, p in enumerate(points)]
    return SensorLayout("test", tuple(s))


def test_bicubic_field_is_evaluated_exactly_between_nodes(coarse):
    # BFS spans bicubics: w = x^3 y^2 - 2 x y^3 + x y is reproduced exactly, curvatures included
    w = lambda x, y: x**3 * y**2 - 2 * x * y**3 + x * y  # noqa: E731
    W = _nodal_vector(coarse, w, lambda x, y: 3 * x**2 * y**2 - 2 * y**3 + y,
                      lambda x, y: 2 * x**3 * y - 6 * x * y**2 + x, lambda x, y: 6 * x**2 * y - 6 * y**2 + 1)
    # the constrained DOFs of the simply supported edges are not this field's, so use an unconstrained panel
    cfg = load_panel("ss_square")
    free = PanelModel.from_config(type(cfg)(**{**cfg.__dict__, "boundary": dict.fromkeys(cfg.boundary, "free")}))
    W = _nodal_vector(free, w, lambda x, y: 3 * x**2 * y**2 - 2 * y**3 + y,
                      lambda x, y: 2 * x**3 * y - 6 * x * y**2 + x, lambda x, y: 6 * x**2 * y - 6 * y**2 + 1)
    sm = sensor_matrices(free, _layout(POINTS))
    y = sm.rows @ W
    x_, y_ = POINTS[:, 0], POINTS[:, 1]
    h = free.config.thickness
    c, s = np.cos(np.radians(30)), np.sin(np.radians(30))
    kxx, kyy, kxy = 6 * x_ * y_**2, 2 * x_**3 - 12 * x_ * y_, 6 * x_**2 * y_ - 6 * y_**2 + 1
    strain = -(h / 2) * (kxx * c * c + kyy * s * s + 2 * kxy * c * s)
    np.testing.assert_allclose(y[:5], w(x_, y_), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(y[5:10], strain, rtol=1e-10, atol=1e-16)
    np.testing.assert_allclose(y[10:], -strain, rtol=1e-10, atol=1e-16)


@pytest.mark.parametrize("m, n", [(1, 1), (2, 1), (1, 3)])
def test_sensors_match_analytic_ss_modes_on_a_refined_mesh(fine, m, n):
    # FE mode shape vs sin(m pi x/a) sin(n pi y/b): displacement to 0.1 %, surface strain to 2 %
    _, shapes = reference_modes(fine, 8)
    p, q = m * np.pi / A, n * np.pi / A
    W = _nodal_vector(fine, lambda x, y: np.sin(p * x) * np.sin(q * y),
                      lambda x, y: p * np.cos(p * x) * np.sin(q * y), lambda x, y: q * np.sin(p * x) * np.cos(q * y),
                      lambda x, y: p * q * np.cos(p * x) * np.cos(q * y))
    # pick the FE mode most like the analytic one (mass-weighted correlation), scale it onto it
    M = fine.M
    corr = np.abs(shapes.T @ M @ W) / np.sqrt(np.einsum("ij,ij->j", shapes, M @ shapes) * (W @ M @ W))
    j = int(np.argmax(corr))
    assert corr[j] > 0.999
    phi = shapes[:, j] * (shapes[:, j] @ M @ W) / (shapes[:, j] @ M @ shapes[:, j])
    sm = sensor_matrices(fine, _layout(POINTS[:4]))
    x_, y_ = POINTS[:4, 0], POINTS[:4, 1]
    w_exact = np.sin(p * x_) * np.sin(q * y_)
    h = fine.config.thickness
    c, s = np.cos(np.radians(30)), np.sin(np.radians(30))
    kxx, kyy = -p * p * w_exact, -q * q * w_exact
    kxy = p * q * np.cos(p * x_) * np.cos(q * y_)
    strain = -(h / 2) * (kxx * c * c + kyy * s * s + 2 * kxy * c * s)
    y = sm.rows @ phi
    np.testing.assert_allclose(y[:4], w_exact, atol=1e-3)
    peak = (h / 2) * (p * p + q * q)
    np.testing.assert_allclose(y[4:8], strain, atol=0.02 * peak)


def test_triangles_reproduce_constant_curvature_at_any_point():
    m = PanelModel.from_file("swept_cantilever")
    # quadratic field: Specht's triangle represents it exactly (patch test); root is clamped, so use the rows
    # on all DOFs through the assembler: evaluate on a free-edged copy
    cfg = m.config
    free = PanelModel.from_config(type(cfg)(**{**cfg.__dict__, "boundary": dict.fromkeys(cfg.boundary, "free")}))
    W = _nodal_vector(free, lambda x, y: x * x + 3 * x * y - 2 * y * y, lambda x, y: 2 * x + 3 * y,
                      lambda x, y: 3 * x - 4 * y, lambda x, y: 0 * x)
    pts = np.array([[0.15, 0.1], [0.33, 0.3], [0.3, 0.37]])
    lay = SensorLayout("t", tuple([Sensor(f"d{i}", "displacement", *p) for i, p in enumerate(pts)]
                                  + [Sensor(f"g{i}", "strain", *p, direction_deg=60.0) for i, p in enumerate(pts)]))
    y = sensor_matrices(free, lay).rows @ W
    h = cfg.thickness
    c, s = np.cos(np.radians(60)), np.sin(np.radians(60))
    np.testing.assert_allclose(y[:3], pts[:, 0] ** 2 + 3 * pts[:, 0] * pts[:, 1] - 2 * pts[:, 1] ** 2, rtol=1e-10)
    np.testing.assert_allclose(y[3:], -(h / 2) * (2 * c * c - 4 * s * s + 2 * 3 * c * s), rtol=1e-9)


def test_accelerometer_reads_minus_omega_squared_times_the_mode(coarse):
    sm = sensor_matrices(coarse, "acc9")
    omega, Phi = coarse.lowest_modes(4)
    out = sensor_output(coarse, sm, 0.0)
    for j in (0, 3):  # (1,1) and (2,2): not degenerate
        x = np.concatenate([Phi[:, j], np.zeros(coarse.n_dof)])
        expect = -omega[j] ** 2 * (sm.rows @ Phi[:, j])
        np.testing.assert_allclose(out(x[None])[0], expect, rtol=1e-9, atol=1e-9 * np.abs(expect).max())
    assert sm.units == ["m/s^2"] * 9 and sm.channel_names == [f"a{i}" for i in range(1, 10)]


def test_embedded_layouts_load_by_name_and_pass_their_nodal_check(coarse):
    names = embedded_layouts()
    assert {"acc4", "acc9", "acc16", "strain9"} <= set(names)
    for name, n in (("acc4", 4), ("acc9", 9), ("acc16", 16), ("strain9", 9)):
        lay = load_layout(name)
        assert lay.n_channels == n and lay.avoid_nodal_lines == 6
        sm = sensor_matrices(coarse, lay)  # raises if a sensor sat on a nodal line
        assert sm.rows.shape == (n, coarse.n_dof)


def _raw(*sensors, **top):
    return {"name": "bad", "sensors": [dict(s) for s in sensors], **top}


@pytest.mark.parametrize("raw, match", [
    (_raw({"name": "a", "kind": "accelerometer", "x": 0.3, "y": 0.1}), "'a' at .* lies outside the panel"),
    (_raw({"name": "a", "kind": "accelerometer", "x": 0.1, "y": 0.1},
          {"name": "b", "kind": "accelerometer", "x": 0.1, "y": 0.1}), "'a' and 'b' are duplicated"),
    (_raw({"name": "a", "kind": "accelerometer", "x": 0.1, "y": 0.1},
          {"name": "a", "kind": "strain", "x": 0.2, "y": 0.1}), "name 'a' is used twice"),
    (_raw({"name": "a", "kind": "accelerometer", "x": 0.127, "y": 0.08}, avoid_nodal_lines=4),
     "'a' .* lies on a nodal line of mode"),
    (_raw({"name": "a", "kind": "accelerometer", "x": 0.0, "y": 0.08}), "'a' .* measures nothing"),
    (_raw({"name": "a", "kind": "laser", "x": 0.1, "y": 0.1}), "kind 'laser' is unknown"),
    (_raw({"name": "a", "kind": "accelerometer", "x": "left", "y": 0.1}), "'x' \\[m\\] must be a number"),
    (_raw({"name": "a", "kind": "accelerometer", "x": 0.1, "y": 0.1, "direction_deg": 90}), "strain gauges only"),
    ({"name": "empty", "sensors": []}, "non-empty list"),
])
def test_bad_layouts_give_clear_errors(coarse, raw, match):
    with pytest.raises(SensorLayoutError, match=match):
        sensor_matrices(coarse, parse_layout(raw, "bad.yaml"))


def test_gauges_at_one_point_in_different_directions_are_not_duplicates(coarse):
    lay = parse_layout(_raw({"name": "g1", "kind": "strain", "x": 0.1, "y": 0.08},
                            {"name": "g2", "kind": "strain", "x": 0.1, "y": 0.08, "direction_deg": 90},
                            {"name": "a1", "kind": "accelerometer", "x": 0.1, "y": 0.08}))
    assert sensor_matrices(coarse, lay).n_channels == 3
    with pytest.raises(SensorLayoutError, match="duplicated"):
        parse_layout(_raw({"name": "g1", "kind": "strain", "x": 0.1, "y": 0.08},
                          {"name": "g2", "kind": "strain", "x": 0.1, "y": 0.08, "direction_deg": 180}))


def test_unknown_layout_name_lists_the_embedded_ones():
    with pytest.raises(SensorLayoutError, match=r"embedded layouts: .*acc9"):
        load_layout("acc99")


# ------------------------------------------------------------------------------------ measurement chain


def _signal(n: int = 4000) -> tuple[np.ndarray, object, object]:
    model = PanelModel.from_file("ss_square")
    sm = sensor_matrices(model, "acc4")
    out = sensor_output(model, sm, 0.0)
    omega, Phi = model.lowest_modes(1)
    t = np.arange(n) / 10000.0
    X = np.hstack([np.cos(omega[0] * t)[:, None] * Phi[:, 0], -omega[0] * np.sin(omega[0] * t)[:, None] * Phi[:, 0]])
    return X, sm, out


def test_sampling_noise_and_seed():
    X, sm, out = _signal()
    m1 = measure(sm, out, X, 10000.0, rate_divisor=5, noise_fraction=0.05, seed=3)
    m2 = measure(sm, out, X, 10000.0, rate_divisor=5, noise_fraction=0.05, seed=3)
    assert len(m1.t) == 800 and np.isclose(m1.rate_hz, 2000.0)
    np.testing.assert_array_equal(m1.y, m2.y)
    np.testing.assert_allclose(m1.clean, out(X)[::5])
    rms = np.sqrt(np.mean(m1.clean**2, axis=0))
    np.testing.assert_allclose(m1.noise_std, 0.05 * rms)
    np.testing.assert_allclose(np.std(m1.y - m1.clean, axis=0), 0.05 * rms, rtol=0.15)
    with pytest.raises(ValueError, match="integer >= 1"):
        VirtualSensors(sm, out, 10000.0, rate_divisor=2.5)
    with pytest.raises(ValueError, match="calibrate"):
        VirtualSensors(sm, out, 10000.0, noise_fraction=0.1).process(X[:10])


def test_streaming_in_chunks_equals_one_block_and_antialias_attenuates():
    X, sm, out = _signal()
    a = VirtualSensors(sm, out, 10000.0, rate_divisor=5, noise_std=1.0, antialias_hz=1000.0, seed=1)
    b = VirtualSensors(sm, out, 10000.0, rate_divisor=5, noise_std=1.0, antialias_hz=1000.0, seed=1)
    i1, y1 = a.process(X)
    parts = [b.process(X[:1234]), b.process(X[1234:3001]), b.process(X[3001:])]
    np.testing.assert_array_equal(i1, np.concatenate([p[0] for p in parts]))
    np.testing.assert_allclose(y1, np.vstack([p[1] for p in parts]), rtol=1e-12, atol=1e-9)
    # a 4th-order low-pass at 1 kHz passes the 187 Hz mode and cuts 4 kHz
    t = np.arange(4000) / 10000.0
    hi = VirtualSensors(sm, out, 10000.0, antialias_hz=1000.0)
    Xh = X * np.cos(2 * np.pi * 4000 * t)[:, None]
    assert np.abs(hi.filtered(Xh)[2000:]).max() < 0.01 * np.abs(out(Xh)).max()
    lo = VirtualSensors(sm, out, 10000.0, antialias_hz=1000.0)
    assert np.abs(lo.filtered(X)[2000:]).max() > 0.9 * np.abs(out(X)).max()
