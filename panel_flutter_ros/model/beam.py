"""Uniform cantilever bending–torsion beam: the structure of classical wing-flutter benchmarks.

A straight wing along ``y`` (root clamped at ``y = 0``), chord along ``x`` with the leading edge
on ``x = 0``; plunge ``h(y)`` (+z, up) of the elastic axis at ``x = x_ea`` and twist ``theta(y)``
(nose up). The surface deflection is ``w(x, y) = h(y) - (x - x_ea) theta(y)``, so
``dw/dx = -theta``. Euler–Bernoulli bending (cubic Hermite elements, DOFs ``h, h'``) and
St-Venant torsion (linear elements, DOF ``theta``), consistent mass with the inertial coupling
of a centre of gravity ``x_cg`` behind the elastic axis::

    T = 1/2 ∫ (m h'^2 - 2 S h' theta' + I_a theta'^2) dy,   S = m (x_cg - x_ea),
    U = 1/2 ∫ (EI h''^2 + GJ theta'^2) dy.

Used for the Goland wing (Goland 1945) as a p-k / doublet-lattice benchmark; not a plate model.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.linalg as sla

from .elements import gauss_legendre_01, hermite_1d


@dataclass(frozen=True)
class BendingTorsionBeam:
    """``span``, ``chord``, ``x_ea``, ``x_cg`` [m] (from the leading edge); ``EI`` [N m^2], ``GJ``
    [N m^2]; ``mass`` per length [kg/m]; ``inertia`` torsional inertia per length about the elastic
    axis [kg m]; ``n_elements`` along the span."""

    span: float
    chord: float
    x_ea: float
    x_cg: float
    EI: float
    GJ: float
    mass: float
    inertia: float
    n_elements: int = 16

    def __post_init__(self) -> None:
        for name in ("span", "chord", "EI", "GJ", "mass", "inertia"):
            if not getattr(self, name) > 0:
                raise ValueError(f"beam '{name}' must be > 0, got {getattr(self, name)!r}")
        if self.n_elements < 1:
            raise ValueError("the beam needs at least one element")

    @property
    def static_moment(self) -> float:
        """``S = m (x_cg - x_ea)`` [kg] (positive: centre of gravity behind the elastic axis)."""
        return self.mass * (self.x_cg - self.x_ea)

    @cached_property
    def _matrices(self) -> tuple[np.ndarray, np.ndarray]:
        ne = self.n_elements
        L = self.span / ne
        n_all = 3 * (ne + 1)  # per node: h, h', theta
        M = np.zeros((n_all, n_all))
        K = np.zeros((n_all, n_all))
        s, w = gauss_legendre_01(4)
        H, _, d2H = (a[0] for a in hermite_1d(s, np.array([L])))  # (n_pts, 4)
        T = np.column_stack([1 - s, s])  # linear torsion
        dT = np.array([-1.0, 1.0]) / L
        Mhh = L * np.einsum("p,pi,pj->ij", w, H, H)
        Khh = L * np.einsum("p,pi,pj->ij", w, d2H, d2H)
        Mtt = L * np.einsum("p,pi,pj->ij", w, T, T)
        Ktt = L * np.outer(dT, dT)
        Mht = L * np.einsum("p,pi,pj->ij", w, H, T)
        for e in range(ne):
            hd = np.array([3 * e, 3 * e + 1, 3 * e + 3, 3 * e + 4])
            td = np.array([3 * e + 2, 3 * e + 5])
            M[np.ix_(hd, hd)] += self.mass * Mhh
            K[np.ix_(hd, hd)] += self.EI * Khh
            M[np.ix_(td, td)] += self.inertia * Mtt
            K[np.ix_(td, td)] += self.GJ * Ktt
            M[np.ix_(hd, td)] -= self.static_moment * Mht
            M[np.ix_(td, hd)] -= self.static_moment * Mht.T
        return M[3:, 3:], K[3:, 3:]  # root node clamped

    @property
    def M(self) -> np.ndarray:
        return self._matrices[0]

    @property
    def K(self) -> np.ndarray:
        return self._matrices[1]

    def modes(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Lowest ``n`` modes: omega [rad/s] (n,), mass-normalized shapes (n_dof, n)."""
        w2, V = sla.eigh(self.K, self.M)
        return np.sqrt(np.clip(w2[:n], 0.0, None)), V[:, :n]

    def _span_shapes(self, y: np.ndarray, Phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``h(y)``, ``theta(y)`` (P, N) of mode shapes ``Phi`` (n_dof, N)."""
        y = np.asarray(y, float)
        if np.any(y < -1e-12) or np.any(y > self.span * (1 + 1e-12)):
            raise ValueError("beam points must lie on 0 <= y <= span")
        ne = self.n_elements
        L = self.span / ne
        full = np.vstack([np.zeros((3, Phi.shape[1])), Phi])
        e = np.minimum((y / L).astype(int), ne - 1)
        xi = y / L - e
        h = np.zeros((len(y), Phi.shape[1]))
        th = np.zeros_like(h)
        for p in range(len(y)):
            Hp = hermite_1d(np.array([xi[p]]), np.array([L]))[0][0, 0]
            i = 3 * e[p]
            h[p] = Hp @ full[[i, i + 1, i + 3, i + 4]]
            th[p] = (1 - xi[p]) * full[i + 2] + xi[p] * full[i + 5]
        return h, th

    def sample(self, Phi: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``w`` and ``dw/dx`` (P, N) of modes ``Phi`` at surface points (P, 2) ``(x, y)`` [m]."""
        pts = np.asarray(points, float)
        h, th = self._span_shapes(pts[:, 1], Phi)
        return h - (pts[:, 0:1] - self.x_ea) * th, -th

    def span_shapes(self, y: np.ndarray, Phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Plunge ``h(y)`` and twist ``theta(y)`` (P, N) of the elastic axis (for strip theory)."""
        return self._span_shapes(y, Phi)


def goland_wing(n_elements: int = 16) -> BendingTorsionBeam:
    """The Goland wing (Goland, J. Appl. Mech. 12 (1945) A197; SI values as in Patil, Hodges & Cesnik,
    J. Aircraft 37 (2000) 753): semi-span 6.096 m, chord 1.8288 m, elastic axis at 33 % and centre
    of gravity at 43 % chord, EI = 9.77e6 N m^2, GJ = 0.99e6 N m^2, 35.71 kg/m, 8.64 kg m about
    the elastic axis."""
    c = 1.8288
    return BendingTorsionBeam(span=6.096, chord=c, x_ea=0.33 * c, x_cg=0.43 * c, EI=9.77e6, GJ=0.99e6,
                              mass=35.71, inertia=8.64, n_elements=n_elements)
