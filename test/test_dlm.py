"""Doublet-lattice aerodynamics, splining, the p-k method and the Goland benchmark (issue 14, part B)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.optimize as so
from scipy.special import hankel2

from panel_flutter_ros.aero.dlm import (
    AeroGrid,
    DlmError,
    DoubletLattice,
    GafTable,
    SampledModes,
    gaf_table,
    generalized_forces,
    planform_grid,
)
from panel_flutter_ros.aero.theodorsen import section_coefficients, strip_generalized_forces, theodorsen_function
from panel_flutter_ros.analysis.pk import AeroelasticSystem, FunctionAerodynamics, PkError, pk_root, pk_sweep
from panel_flutter_ros.model import PanelModel
from panel_flutter_ros.model.beam import goland_wing
from panel_flutter_ros.model.elements import gauss_legendre_01
from panel_flutter_ros.model.spline import shape_matrices

# ------------------------------------------------------------------------------ DLM and VLM


def test_dlm_steady_limit_equals_vlm_on_the_swept_planform():
    d = DoubletLattice(planform_grid(0.2, 0.4, 30.0, 4, 8), mach=0.05)
    steady = d.steady_matrix()
    for k in (1e-4, 1e-3):  # k = omega / U [1/m]; b = 0.1 m, so reduced frequencies 1e-5, 1e-4
        Q = d.pressure_matrix(k)
        assert np.max(np.abs(Q.real - steady)) <= 1e-4 * np.max(np.abs(steady))
        assert np.max(np.abs(Q.imag)) <= 5e-3 * np.max(np.abs(steady))
        assert abs(d.lift_slope(Q).real / d.lift_slope().real - 1) < 1e-5
    # the lift slope decreases towards its converged value as the grid is refined, stays plausible
    assert 3.40 < d.lift_slope().real < 3.60


def test_vlm_reproduces_the_textbook_swept_wing():
    """Bertin & Smith, Aerodynamics for Engineers, example 7.2 (horseshoe-vortex VLM, 4 vortices per
    semi-span): 45-degree swept wing, aspect ratio 5, taper 1 -> C_L = 0.0601 alpha [deg] = 3.443 /rad."""
    semi_span, chord = 0.5, 0.2
    d = DoubletLattice(planform_grid(chord, semi_span, 45.0, 1, 4), mach=0.0)
    assert d.lift_slope().real == pytest.approx(0.0601 * 180 / np.pi, rel=2e-3)
    # without the image wing the same boxes lift less (a free root: tip-like loss at y = 0)
    free = DoubletLattice(planform_grid(chord, semi_span, 45.0, 1, 4), mach=0.0, reflection=False)
    assert free.lift_slope().real < 0.85 * d.lift_slope().real


def test_dlm_strip_of_a_long_wing_matches_theodorsen():
    """Mid-span loads of an aspect-ratio-20 rectangular wing (image at the root) in plunge and in pitch
    about mid-chord against Theodorsen's 2-D theory, written out here by hand."""
    b = 0.5
    g = planform_grid(2 * b, 10.0, 0.0, 4, 40)
    d = DoubletLattice(g, 0.0)
    root = g.force_points[:, 1] < 0.25 + 1e-9  # the strip next to the image plane = mid-span of the full wing
    x = g.downwash_points[:, 0]
    for kr in (0.1, 0.4):
        k = kr / b
        C = hankel2(1, kr) / (hankel2(1, kr) + 1j * hankel2(0, kr))
        for name, h, hx, expected in (
            # L/q per unit span: plunge h = 1 up: 2 pi b^2 k^2 - 4 pi b C i k
            ("plunge", np.ones(g.n), np.zeros(g.n), 2 * np.pi * b**2 * k**2 - 4j * np.pi * b * C * k),
            # pitch theta = 1 nose up about mid-chord: 2 [pi b^2 i k + 2 pi b C (1 + i k b / 2)]
            ("pitch", -(x - b), -np.ones(g.n), 2 * (1j * np.pi * b**2 * k + 2 * np.pi * b * C * (1 + 0.5j * k * b))),
        ):
            cp = d.pressure_matrix(k) @ (-(hx + 1j * k * h))
            lift = np.sum(cp[root] * g.area[root]) / 0.25
            assert abs(lift / expected) == pytest.approx(1.0, abs=0.02), (name, kr)
            assert abs(np.degrees(np.angle(lift / expected))) < 2.0, (name, kr)


def test_theodorsen_function_values():
    # tabulated values (e.g. Bisplinghoff, Ashley & Halfman, table 5-1): C(0.1) = 0.8319 - 0.1723 i
    assert theodorsen_function(0.0) == 1.0
    assert theodorsen_function(0.1) == pytest.approx(0.8319 - 0.1723j, abs=2e-4)
    assert theodorsen_function(1.0) == pytest.approx(0.5394 - 0.1003j, abs=2e-4)


def test_bad_grids_and_conditions_are_rejected():
    with pytest.raises(DlmError, match="positive integer"):
        planform_grid(0.2, 0.4, 30.0, 0, 4)
    with pytest.raises(DlmError, match="subsonic"):
        DoubletLattice(planform_grid(0.2, 0.4, 30.0, 2, 2), mach=1.2)
    with pytest.raises(DlmError, match="corners"):
        AeroGrid(np.zeros((2, 3, 3)))
    with pytest.raises(DlmError, match="y >= 0"):
        DoubletLattice(planform_grid(0.2, 0.4, 0.0, 2, 2).mirrored(), mach=0.0)


# ------------------------------------------------------------------------------ splining


def test_spline_reproduces_fe_fields_and_slopes():
    m = PanelModel.from_file("swept_cantilever")
    _, Phi = m.lowest_modes(3)
    w = np.flatnonzero(m.translation_mask)
    Nw, _ = shape_matrices(m, m.mesh.nodes[m.dof_node[w]])
    assert np.max(np.abs(Nw @ Phi - Phi[w])) < 1e-12 * np.max(np.abs(Phi))
    rng = np.random.default_rng(3)
    y = rng.uniform(0.01, 0.39, 20)
    pts = np.column_stack([y * np.tan(np.radians(30)) + rng.uniform(0.01, 0.19, 20), y])
    _, Nx = shape_matrices(m, pts)
    dx = np.array([1e-6, 0.0])
    fd = ((shape_matrices(m, pts + dx)[0] - shape_matrices(m, pts - dx)[0]) @ Phi) / (2 * dx[0])
    assert np.max(np.abs(Nx @ Phi - fd)) < 1e-6 * np.max(np.abs(fd))
    with pytest.raises(ValueError, match="outside the plate"):
        shape_matrices(m, np.array([[0.0, 0.39]]))  # ahead of the swept leading edge


# ------------------------------------------------------------------------------ p-k


def _typical_section():
    """Hodges & Pierce's typical section: mu = 20, a = -1/5, e = -1/10 (x_theta = 0.1), r^2 = 6/25,
    sigma = omega_h / omega_theta = 2/5; b = 1 m, omega_theta = 1 rad/s, rho = 1 kg/m^3."""
    mu, a, xt, r2, sigma = 20.0, -0.2, 0.1, 0.24, 0.4
    m = mu * np.pi
    M = np.array([[m, -m * xt], [-m * xt, m * r2]])  # h up, theta nose up: CG behind the axis
    K = np.diag([m * sigma**2, m * r2])
    aero = FunctionAerodynamics(lambda k: section_coefficients(k, 1.0, a))
    return AeroelasticSystem(M, np.zeros((2, 2)), K, aero, 1.0, 1.0), (mu, a, xt, r2, sigma)


def _k_method_flutter(mu: float, a: float, xa: float, r2: float, sigma: float) -> tuple[float, float]:
    """Independent hand calculation: the classical 2x2 flutter determinant (Theodorsen; Bisplinghoff,
    Ashley & Halfman ch. 9) with L_h = 1 - 2iC/k, L_a = 1/2 - i(1+2C)/k - 2C/k^2, M_h = 1/2,
    M_a = 3/8 - i/k, a quadratic in Omega = (omega_a/omega)^2 (1 + i g); flutter where g = 0."""
    def omega_sq(k: float) -> complex:
        C = hankel2(1, k) / (hankel2(1, k) + 1j * hankel2(0, k))
        Lh, La, Mh, Ma = 1 - 2j * C / k, 0.5 - 1j * (1 + 2 * C) / k - 2 * C / k**2, 0.5, 0.375 - 1j / k
        A1 = mu + Lh
        B = mu * xa + La - Lh * (0.5 + a)
        Cc = mu * xa + Mh - Lh * (0.5 + a)
        D1 = mu * r2 + Ma - (La + Mh) * (0.5 + a) + Lh * (0.5 + a) ** 2
        r = np.roots([mu**2 * sigma**2 * r2, -mu * (sigma**2 * D1 + r2 * A1), A1 * D1 - B * Cc])
        return min(r, key=lambda z: z.real)  # the branch that flutters (the lower Re Omega = higher frequency)

    ks = np.geomspace(0.05, 2.0, 200)
    g = [omega_sq(k).imag / omega_sq(k).real for k in ks]
    i = next(i for i in range(len(ks) - 1) if np.sign(g[i]) != np.sign(g[i + 1]))
    kf = so.brentq(lambda k: omega_sq(k).imag / omega_sq(k).real, ks[i], ks[i + 1], xtol=1e-14)
    Om = omega_sq(kf).real
    return 1.0 / (kf * np.sqrt(Om)), 1.0 / np.sqrt(Om)  # U_F / (b omega_theta), omega_F / omega_theta


def test_pk_typical_section_matches_independent_k_method():
    sysm, params = _typical_section()
    res = pk_sweep(sysm, np.linspace(0.05, 3.0, 60))
    f = res.first("flutter")
    u_k, w_k = _k_method_flutter(*params)
    assert f.speed == pytest.approx(u_k, rel=1e-6)
    assert 2 * np.pi * f.frequency_hz == pytest.approx(w_k, rel=1e-6)
    assert f.branch == 1 and f.partner == 0  # the pitch branch flutters, coupling with plunge
    assert 2.1 < f.speed < 2.25  # Hodges & Pierce, fig. 5.21 (p-k): U_F / (b omega_theta) ≈ 2.17
    # static divergence of the typical section: U_D^2 / (b omega_theta)^2 = mu r^2 / (2 (a + 1/2)) = 8
    d = res.first("divergence")
    assert d.speed == pytest.approx(np.sqrt(8.0), rel=1e-5)
    # below flutter every branch is damped; the damping g changes sign at the flutter speed
    below = res.speeds < f.speed
    assert np.all(res.p.real[below] < 0)
    i = int(np.searchsorted(res.speeds, f.speed))
    assert res.damping_g[i - 1, 1] < 0 < res.damping_g[i, 1]
    # the orientation angle of the two branches starts near 90 deg and falls as flutter approaches
    ang = res.orientation_angle(0, 1)
    assert ang[0] > 85 and ang[i] < ang[0] - 20
    # a sweep that starts above the flutter speed says so instead of reporting no flutter
    late = pk_sweep(sysm, np.linspace(2.25, 2.6, 8))
    assert late.first("flutter") is None and 1 in late.unstable_at_start


def test_pk_root_reports_failures():
    sysm, _ = _typical_section()
    with pytest.raises(PkError, match="speed"):
        pk_root(sysm, 0.0, 1j)
    with pytest.raises(PkError, match="increasing"):
        pk_sweep(sysm, [1.0, 0.5])


def test_gaf_table_interpolates_the_dlm():
    """Interpolated GAFs between table points agree with direct DLM evaluations (swept plate, 3 modes)."""
    m = PanelModel.from_file("swept_cantilever")
    from panel_flutter_ros.analysis.dlm_flutter import sample_modes

    g = planform_grid(0.2, 0.4, 30.0, 4, 6)
    d = DoubletLattice(g, 0.05)
    _, Phi = m.lowest_modes(3)
    modes = sample_modes(m, g, Phi)
    tab = gaf_table(d, modes, 0.1, np.geomspace(1e-3, 2.0, 20))
    for kr in (0.05, 0.37, 1.3):
        direct = generalized_forces(d, modes, kr / 0.1)
        assert np.max(np.abs(tab(kr) - direct)) < 1e-3 * np.max(np.abs(direct))
    with pytest.raises(DlmError, match="outside the GAF table"):
        tab(5.0)
    with pytest.raises(DlmError, match="ascending"):
        GafTable(np.array([0.1, 0.05, 0.2, 0.3]), np.zeros((4, 3, 3)), 0.1)
    assert isinstance(modes, SampledModes) and modes.n_modes == 3


# ------------------------------------------------------------------------------ Goland wing


def _goland_strip(rho: float) -> tuple[float, float]:
    beam = goland_wing(20)
    omega, Phi = beam.modes(4)
    b = beam.chord / 2
    a = beam.x_ea / b - 1
    s, w = gauss_legendre_01(40)
    h, th = beam.span_shapes(s * beam.span, Phi)
    aero = FunctionAerodynamics(lambda k: strip_generalized_forces(k, b, a, h, th, w * beam.span))
    sysm = AeroelasticSystem(np.eye(4), np.zeros((4, 4)), np.diag(omega**2), aero, b, rho)
    f = pk_sweep(sysm, np.linspace(60, 250, 40)).first("flutter")
    return f.speed, 2 * np.pi * f.frequency_hz


def test_goland_wing_strip_theory_matches_goland():
    """Goland (J. Appl. Mech. 12, 1945): flutter at 450 ft/s = 137.2 m/s, 70.7 rad/s (sea level,
    exact Theodorsen strip theory)."""
    u, w = _goland_strip(1.225)
    assert u == pytest.approx(137.2, rel=5e-3)
    assert w == pytest.approx(70.7, rel=2e-2)


def test_goland_wing_doublet_lattice_matches_3d_reference():
    """3-D aerodynamics: the SHARPy UVLM regression test (TestGolandFlutter, rho = 1.02 kg/m^3) expects
    166 m/s; the DLM with the image wing gives the same within 1 %, well above strip theory."""
    beam = goland_wing(20)
    omega, Phi = beam.modes(4)
    b = beam.chord / 2
    g = planform_grid(beam.chord, beam.span, 0.0, 6, 16)
    d = DoubletLattice(g, 0.0)
    wj, wxj = beam.sample(Phi, g.downwash_points[:, :2])
    wl, _ = beam.sample(Phi, g.force_points[:, :2])
    tab = gaf_table(d, SampledModes(wj, wxj, wl), b, np.geomspace(1e-3, omega[-1] * b / 60 * 1.05, 16))
    sysm = AeroelasticSystem(np.eye(4), np.zeros((4, 4)), np.diag(omega**2), tab, b, 1.02)
    f = pk_sweep(sysm, np.linspace(60, 250, 60)).first("flutter")
    assert f.speed == pytest.approx(166.0, rel=1e-2)
    assert f.speed > 1.08 * _goland_strip(1.02)[0]
