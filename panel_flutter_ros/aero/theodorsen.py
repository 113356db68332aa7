"""Theodorsen's unsteady thin-airfoil theory: the 2-D oscillating flat plate (strip theory).

Theodorsen, T., "General theory of aerodynamic instability and the mechanism of flutter",
NACA Report 496 (1935). Incompressible potential flow, harmonic motion ``e^{i omega t}``,
reduced frequency ``k = omega b / U`` (``b`` the semichord).

Conventions (the same as the doublet-lattice module): plunge ``h`` positive **up** (+z), pitch
``theta`` positive **nose up** about the elastic axis at ``x = b a`` from mid-chord (``a = -1``
leading edge, ``+1`` trailing edge); lift ``L`` positive up, moment ``M`` positive nose up. With
these signs (Theodorsen's ``h`` points down) the loads per unit span are::

    L = pi rho b^2 (-h'' + U theta' - b a theta'') + 2 pi rho U b C(k) (-h' + U theta + b (1/2 - a) theta')
    M = pi rho b^2 (-b a h'' - U b (1/2 - a) theta' - b^2 (1/8 + a^2) theta'')
        + 2 pi rho U b^2 (a + 1/2) C(k) (-h' + U theta + b (1/2 - a) theta')
"""

from __future__ import annotations

import numpy as np
import scipy.special as ss


def theodorsen_function(k: float | np.ndarray) -> np.ndarray:
    """``C(k) = H1(k) / (H1(k) + i H0(k))`` (Hankel functions of the second kind); ``C(0) = 1``."""
    k = np.asarray(k, dtype=float)
    if np.any(k < 0):
        raise ValueError("reduced frequency k must be >= 0")
    out = np.ones(k.shape, dtype=complex)
    pos = k > 1e-12
    h1 = ss.hankel2(1, k[pos])
    h0 = ss.hankel2(0, k[pos])
    out[pos] = h1 / (h1 + 1j * h0)
    return out if out.ndim else out[()]


def section_coefficients(k: float, b: float, a: float) -> np.ndarray:
    """Harmonic loads per unit span and per unit dynamic pressure ``q = rho U^2 / 2``.

    Returns the complex 2x2 matrix ``A`` with ``[L; M] / q = A [h; theta]`` for ``h = h0 e^{i omega t}``,
    ``theta = theta0 e^{i omega t}``, at reduced frequency ``k = omega b / U`` (``b`` [m], ``a`` the
    elastic-axis position in semichords from mid-chord). ``A`` depends on ``k`` only (not on U or rho).
    """
    if b <= 0:
        raise ValueError(f"semichord b must be > 0, got {b!r}")
    c = complex(theodorsen_function(k))
    w = k / b  # omega / U [1/m]
    iw = 1j * w
    # L / q and M / q with U = 1, rho = 1 (q = 1/2): every term scales as rho U^2 at fixed k.
    circ_h = -iw  # (-h' + U theta + b (1/2 - a) theta') / U for h = 1
    circ_t = 1.0 + b * (0.5 - a) * iw  # same for theta = 1
    L_h = np.pi * b**2 * w**2 + 2 * np.pi * b * c * circ_h
    L_t = np.pi * b**2 * (iw + b * a * w**2) + 2 * np.pi * b * c * circ_t
    M_h = np.pi * b**2 * (b * a * w**2) + 2 * np.pi * b**2 * (a + 0.5) * c * circ_h
    M_t = (np.pi * b**2 * (-b * (0.5 - a) * iw + b**2 * (0.125 + a**2) * w**2)
           + 2 * np.pi * b**2 * (a + 0.5) * c * circ_t)
    return 2.0 * np.array([[L_h, L_t], [M_h, M_t]])


def strip_generalized_forces(k: float, b: float, a: float, h: np.ndarray, theta: np.ndarray,
                             weights: np.ndarray) -> np.ndarray:
    """Strip-theory generalized forces (N, N) per unit q of a straight wing at reduced frequency ``k``.

    ``h``, ``theta`` (P, N): plunge [m] and twist [rad] of N modes at P spanwise quadrature points
    with ``weights`` (P,) [m]; each strip carries the 2-D loads of :func:`section_coefficients`::

        Q_ij = ∫ [h_i (L_h h_j + L_theta theta_j) + theta_i (M_h h_j + M_theta theta_j)] dy
    """
    A = section_coefficients(k, b, a)
    w = np.asarray(weights, float)[:, None]
    Lj = A[0, 0] * h + A[0, 1] * theta  # (P, N) lift per unit span and q for mode j
    Mj = A[1, 0] * h + A[1, 1] * theta
    return h.T @ (w * Lj) + theta.T @ (w * Mj)
