"""Critical mode, its coalescence partner and their angles, open and closed loop (issue 10, item 5)."""

from __future__ import annotations

import numpy as np
import pytest

from panel_flutter_ros.analysis.critical_pair import state_modes, track_critical_pair
from panel_flutter_ros.analysis.flutter import coalescence_boundary
from panel_flutter_ros.analysis.orientation import metric_weight
from panel_flutter_ros.analysis.statespace import state_matrices
from panel_flutter_ros.control.delayed import (
    LoopTiming,
    critical_pair_tracker,
    delayed_closed_loop_boundary,
    design_delayed_lqr,
)
from panel_flutter_ros.model.panel import PanelModel

OPEN_BOUNDARY = 545.453258  # damped (aerodynamic damping) open-loop boundary of ss_square, README
COALESCENCE = 508.608679


@pytest.fixture(scope="module")
def model() -> PanelModel:
    return PanelModel.from_file("ss_square")


@pytest.fixture(scope="module")
def open_loop(model):
    return critical_pair_tracker(model, None, boundary=OPEN_BOUNDARY, points=40)


@pytest.fixture(scope="module")
def default_loop(model):
    g = design_delayed_lqr(model, "all", 410.0, 3e7, n_modes=8, timing=LoopTiming(5e-4, 1, 0))
    b = delayed_closed_loop_boundary(model, g, lam_max=1500.0).lam
    tracker, matrix = critical_pair_tracker(model, g, boundary=b, points=40)
    return tracker, matrix, b


def test_aerodynamic_damping_is_mass_proportional(model):
    """Why the damped open loop has the undamped eigenvectors: piston-theory damping C_a = c M exactly."""
    M, C, _ = model.matrices(400.0)
    c = C[0, 0] / M[0, 0]
    assert np.linalg.norm(C - c * M) <= 1e-12 * np.linalg.norm(C)


def test_open_loop_pair_is_modes_one_and_two_and_meets_at_the_exceptional_point(model, open_loop):
    tracker, matrix = open_loop
    at0 = tracker.evaluate(0.0, matrix(0.0))
    assert sorted(np.round(at0.frequencies_hz, 1)) == [186.8, 468.2]  # in-vacuo modes 1 and 2
    assert at0.pair_angle_deg == pytest.approx(90.0, abs=1e-6)
    ep = tracker.evaluate(COALESCENCE, matrix(COALESCENCE))
    assert ep.pair_angle_deg < 1.0  # the exceptional point: the two eigenvectors coincide
    assert COALESCENCE * 0.99 < tracker.partner_lam < COALESCENCE * 1.01
    # the damped boundary lies past it: there the pair has split again (the limitation, pinned)
    at_b = tracker.evaluate(OPEN_BOUNDARY, matrix(OPEN_BOUNDARY))
    assert 14.0 < at_b.pair_angle_deg < 17.0
    assert abs(at_b.s[0].real) < 1e-3 * abs(at_b.s[0])  # column 0 is the critical mode: on the axis
    # the mirror angle vanishes at the damped boundary
    for f in (0.99, 1.0, 1.01):
        lam = f * OPEN_BOUNDARY
        st = tracker.evaluate(lam, matrix(lam))
        assert st.mirror_angle_deg < 5.0 and min(st.correlation) > 0.95
    assert tracker.evaluate(OPEN_BOUNDARY, matrix(OPEN_BOUNDARY)).mirror_angle_deg < 0.05


def test_undamped_pair_angle_goes_to_zero_at_coalescence(model):
    """Without damping the boundary is the coalescence, and the tracked pair angle goes to 0 there."""
    lam_c = coalescence_boundary(model).lam

    def matrix(x):
        return state_matrices(model, x, damping=False)[0]

    tr = track_critical_pair(matrix, lam_c, model.n_dof, metric_weight(model, "mass"), points=30)
    angles = [tr.evaluate(f * lam_c, matrix(f * lam_c)).pair_angle_deg for f in (0.9, 0.99, 0.999, 0.99999)]
    assert angles == sorted(angles, reverse=True) and angles[-1] < 0.5 and angles[2] < 2.0


def test_closed_loop_critical_mode_crosses_alone(default_loop):
    """Default design: the critical mode (631.5 Hz at 1229.5) has no partner within 30 deg: no pair angle can vanish."""
    tracker, matrix, b = default_loop
    assert b == pytest.approx(1229.53, abs=0.01)
    st = tracker.evaluate(b, matrix(b))
    assert st.frequencies_hz[0] == pytest.approx(631.5, abs=0.5)
    assert st.pair_angle_deg > 30.0 and tracker.min_pair_angle_deg > 30.0
    s, _, _ = state_modes(matrix(b * (1 + 1e-6)), 5e-4)
    assert st.s[0].real == pytest.approx(s.real.max(), abs=1.0)  # the tracked mode is the one that crosses


def test_closed_loop_angle_below_5_degrees_within_1_percent_of_the_boundary(default_loop):
    tracker, matrix, b = default_loop
    for f in (0.99, 0.995, 1.0, 1.005, 1.01):
        st = tracker.evaluate(f * b, matrix(f * b))
        assert st.mirror_angle_deg < 5.0, f
        assert min(st.correlation) > 0.95
    far = tracker.evaluate(0.5 * b, matrix(0.5 * b))
    assert far.mirror_angle_deg > 45.0 and far.pair_angle_deg > 45.0


def test_tracker_with_delay_states(model):
    """The delayed loop (d = 1): the state carries the command in flight; the same construction works."""
    g = design_delayed_lqr(model, "all", 410.0, 1e6, n_modes=4, timing=LoopTiming(5e-4, 1, 1))
    b = delayed_closed_loop_boundary(model, g, lam_max=1500.0).lam
    tracker, matrix = critical_pair_tracker(model, g, boundary=b, points=30)
    assert matrix(b).shape == (2 * model.n_dof + 16,) * 2
    st = tracker.evaluate(0.995 * b, matrix(0.995 * b))
    assert st.mirror_angle_deg < 5.0 and min(st.correlation) > 0.95
    with pytest.raises(ValueError, match="boundary"):
        track_critical_pair(matrix, -1.0, model.n_dof)
