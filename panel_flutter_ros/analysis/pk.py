"""The p-k flutter method for frequency-dependent aerodynamics, with mode tracking.

Modal equations of motion with generalized aerodynamic forces ``Q(k)`` per unit dynamic pressure
``q = rho U^2 / 2`` (tabulated at reduced frequencies ``k = omega b / U``)::

    M eta'' + C eta' + K eta = q Q(k) eta

The p-k method (Hassig, J. Aircraft 8 (1971) 885–889; MSC Nastran's PK): at each speed ``U`` and
for each mode branch, find ``p`` (the root, [1/s]) of

    [p^2 M + p (C - q (b / U) Q_I(k) / k) + K - q Q_R(k)] eta = 0,     k = |Im p| b / U,

``Q = Q_R + i Q_I``: the aerodynamic damping ``i Q_I`` of harmonic motion is written as
``(Q_I / k)(b / U) p``, exact when ``Re p = 0`` (at the flutter point the p-k, k and g methods
agree) and a first-order "true damping" estimate elsewhere. Each branch is solved by fixed-point
iteration on ``k``: eigenvalues of the state matrix of the bracket, the one nearest the current
estimate (and continuing the branch's eigenvector) chosen, until ``k`` no longer changes.

Branches are tracked across speeds from the previous speed's roots (linear extrapolation) and, when
two branches would land on the same root, reassigned by eigenvector correlation. Flutter is a
sign change of ``Re p`` from - to + on an oscillatory branch; divergence the same on a
non-oscillatory root (``Im p = 0``). Both are located by Brent's method on ``U``.

Damping in the V-g plot: ``g = 2 Re p / |Im p|`` (positive = unstable; ``g ≈ -2 zeta``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import scipy.optimize as so

from .orientation import orientation_angle


class PkError(RuntimeError):
    """The p-k iteration failed (no convergence, aerodynamics out of range)."""


class Aerodynamics(Protocol):
    """Generalized aerodynamic forces per unit q at reduced frequency ``k``: real part and Im/k."""

    def real(self, k: float) -> np.ndarray: ...

    def imag_over_k(self, k: float) -> np.ndarray: ...


@dataclass(frozen=True)
class FunctionAerodynamics:
    """Adapter for a callable ``Q(k)`` (e.g. Theodorsen strip theory): ``Im Q / k`` at ``k >= k_floor``."""

    Q: Callable[[float], np.ndarray]
    k_floor: float = 1e-6

    def real(self, k: float) -> np.ndarray:
        return np.asarray(self.Q(max(k, self.k_floor))).real

    def imag_over_k(self, k: float) -> np.ndarray:
        kk = max(k, self.k_floor)
        return np.asarray(self.Q(kk)).imag / kk


@dataclass
class AeroelasticSystem:
    """``M eta'' + C eta' + K eta = q Q(k) eta`` in modal coordinates.

    ``M``, ``C``, ``K`` (N, N) real (mass-normalized modes: ``M = I``, ``K = diag(omega^2)``);
    ``aero`` provides ``Q(k)``; ``b_ref`` the reference semichord [m] of ``k = omega b_ref / U``;
    ``rho`` the air density [kg/m^3]; ``labels`` names of the structural modes.
    """

    M: np.ndarray
    C: np.ndarray
    K: np.ndarray
    aero: Aerodynamics
    b_ref: float
    rho: float
    labels: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        n = self.M.shape[0]
        for name in ("M", "C", "K"):
            A = getattr(self, name)
            if A.shape != (n, n) or not np.all(np.isfinite(A)):
                raise PkError(f"{name} must be a finite {n}x{n} matrix, got shape {A.shape}")
        if not (self.b_ref > 0 and self.rho > 0):
            raise PkError(f"reference semichord and air density must be > 0, got {self.b_ref!r}, {self.rho!r}")
        self._Minv = np.linalg.inv(self.M)
        if not self.labels:
            self.labels = [f"mode {i + 1}" for i in range(n)]

    @property
    def n(self) -> int:
        return self.M.shape[0]

    def natural_roots(self) -> np.ndarray:
        """In-vacuo roots ``i omega`` of the structure alone (N,), ascending frequency."""
        s = np.linalg.eigvals(self.state_matrix(0.0, 1.0, 0.0))
        s = s[s.imag >= -1e-12 * np.abs(s)]
        return s[np.argsort(np.abs(s.imag))][: self.n]

    def state_matrix(self, k: float, U: float, q: float | None = None) -> np.ndarray:
        """First-order matrix of the p-k bracket at reduced frequency ``k`` and speed ``U`` [m/s]."""
        n = self.n
        q = 0.5 * self.rho * U**2 if q is None else q
        Keff = self.K - q * self.aero.real(k) if q else self.K
        Ceff = self.C - q * (self.b_ref / U) * self.aero.imag_over_k(k) if q else self.C
        A = np.zeros((2 * n, 2 * n), dtype=complex if np.iscomplexobj(Keff) or np.iscomplexobj(Ceff) else float)
        A[:n, n:] = np.eye(n)
        A[n:, :n] = -self._Minv @ Keff
        A[n:, n:] = -self._Minv @ Ceff
        return A


# ------------------------------------------------------------------------------ one root


@dataclass(frozen=True)
class Root:
    p: complex  # [1/s]
    vector: np.ndarray  # modal displacement part (N,), unit 2-norm
    k: float  # reduced frequency at convergence
    iterations: int


def _select(s: np.ndarray, V: np.ndarray, p: complex, v_prev: np.ndarray | None, n: int) -> int:
    """Index of the eigenvalue continuing the branch: nearest ``p`` in the upper half plane, ties (within
    20 % of the distance) broken by eigenvector correlation with the branch's previous vector."""
    up = np.flatnonzero(s.imag >= -1e-9 * np.maximum(np.abs(s), 1.0))
    d = np.abs(s[up] - p)
    if v_prev is None or len(up) == 1:
        return int(up[np.argmin(d)])
    near = up[d <= 1.2 * d.min() + 1e-12]
    if len(near) == 1:
        return int(near[0])
    X = V[:n, near]
    corr = np.abs(v_prev.conj() @ X) / np.maximum(np.linalg.norm(X, axis=0), 1e-300)
    return int(near[np.argmax(corr)])


def pk_root(sys: AeroelasticSystem, U: float, p0: complex, v0: np.ndarray | None = None, *, tol: float = 1e-8,
            max_iter: int = 60) -> Root:
    """The p-k root near ``p0`` at speed ``U`` [m/s].

    Solves ``g(k) = |Im p(k)| b / U - k = 0`` for the branch's root ``p(k)`` (the state-matrix
    eigenvalue that continues the branch): secant steps, safeguarded by the bracket ``g(lo) >= 0 >
    g(hi)`` once known (bisection when a step leaves it). ``g(0) >= 0`` always, so a branch with
    ``g < 0`` down to ``k = 0`` ends on a real (non-oscillatory) root there. At most ``max_iter``
    eigen-solutions, to ``|g| <= tol max(k, 1e-9)``; raises PkError otherwise.
    """
    if not (math.isfinite(U) and U > 0):
        raise PkError(f"speed must be > 0, got {U!r}")
    n = sys.n
    c = sys.b_ref / U

    def solve(k: float, near: complex, v_near: np.ndarray | None) -> tuple[float, complex, np.ndarray]:
        s, V = np.linalg.eig(sys.state_matrix(k, U))
        j = _select(s, V, near, v_near, n)
        z = complex(s[j])
        z = z.conjugate() if z.imag < 0 else z
        return abs(z.imag) * c - k, z, V[:n, j] / np.linalg.norm(V[:n, j])

    lo, hi = 0.0, math.inf  # g(lo) >= 0 (g(0) >= 0 by definition), g(hi) < 0
    k_prev, g_prev = None, None
    k = abs(complex(p0).imag) * c
    p, v = complex(p0), v0
    for it in range(1, max_iter + 1):
        g, p, v = solve(k, p, v)
        if abs(g) <= tol * max(k, 1e-9):
            return Root(p, v, k, it)
        if g >= 0:
            lo = max(lo, k)
        else:
            hi = min(hi, k)
        if k_prev is not None and g != g_prev:
            k_new = k - g * (k - k_prev) / (g - g_prev)
        else:
            k_new = k + g  # fixed-point step
        if not (lo < k_new < hi) or not math.isfinite(k_new):
            k_new = 0.5 * (lo + hi) if math.isfinite(hi) else max(k + g, 0.5 * (lo + k))
        if hi - lo <= tol * max(hi, 1e-9) and math.isfinite(hi):
            k_new = lo  # bracket collapsed onto a jump of g: take the side where the root continues
            if lo == 0.0:
                _, p0_, v0_ = solve(0.0, p, v)
                return Root(p0_, v0_, 0.0, it + 1)
        k_prev, g_prev, k = k, g, k_new
    raise PkError(f"p-k iteration at U = {U:.6g} m/s did not converge in {max_iter} eigen-solutions "
                  f"(k = {k:.6g}, residual {g:.3g}, p = {p:.6g} 1/s)")


# ------------------------------------------------------------------------------ the sweep


@dataclass(frozen=True)
class InstabilityPoint:
    """Where a branch's damping crosses zero: ``kind`` ``flutter`` (oscillatory) or ``divergence``."""

    kind: str
    speed: float  # [m/s]
    frequency_hz: float
    branch: int  # 0-based branch (structural mode it started from)
    reduced_frequency: float
    partner: int | None  # the branch it coalesces with (largest eigenvector correlation at the point)
    vector: np.ndarray  # modal flutter vector (N,)
    dynamic_pressure: float  # [Pa]


@dataclass
class PkResult:
    """Roots versus speed: ``p`` (n_U, n_branches) [1/s], ``vectors`` (n_U, N, n_branches), ``k`` (n_U, n_b)."""

    speeds: np.ndarray
    p: np.ndarray
    vectors: np.ndarray
    k: np.ndarray
    labels: list[str]
    points: list[InstabilityPoint]
    rho: float
    b_ref: float

    @property
    def unstable_at_start(self) -> list[int]:
        """Branches already unstable (``Re p > 0``) at the lowest speed: an instability below the range."""
        return [j for j in range(self.p.shape[1]) if self.p[0, j].real > 0]

    @property
    def frequency_hz(self) -> np.ndarray:
        return np.abs(self.p.imag) / (2 * np.pi)

    @property
    def damping_g(self) -> np.ndarray:
        """``g = 2 Re p / |Im p|`` (NaN for non-oscillatory roots)."""
        with np.errstate(divide="ignore", invalid="ignore"):
            g = 2.0 * self.p.real / np.abs(self.p.imag)
        return np.where(np.abs(self.p.imag) > 1e-9 * np.maximum(np.abs(self.p), 1.0), g, np.nan)

    def first(self, kind: str | None = None) -> InstabilityPoint | None:
        pts = [pt for pt in self.points if kind is None or pt.kind == kind]
        return min(pts, key=lambda pt: pt.speed) if pts else None

    def orientation_angle(self, a: int, b: int) -> np.ndarray:
        """Angle [deg] between the eigenvectors of branches ``a`` and ``b`` at every speed (mass metric in
        mass-normalized modal coordinates, Hermitian, phase invariant: 90 = orthogonal, 0 = parallel)."""
        return np.array([orientation_angle(self.vectors[i, :, a], self.vectors[i, :, b])
                         for i in range(len(self.speeds))])


def pk_sweep(sys: AeroelasticSystem, speeds: Sequence[float], *, branches: Sequence[int] | None = None,
             tol: float = 1e-8, max_iter: int = 60, locate: bool = True,
             progress: Callable[[float], None] | None = None) -> PkResult:
    """p-k roots of ``branches`` (default: every structural mode) at increasing ``speeds`` [m/s].

    Flutter and divergence points between speeds are located by Brent's method (``locate``).
    """
    U = np.asarray(speeds, dtype=float)
    if U.ndim != 1 or len(U) < 2 or np.any(U <= 0) or np.any(np.diff(U) <= 0):
        raise PkError("speeds must be at least two increasing values > 0 [m/s]")
    br = list(range(sys.n)) if branches is None else [int(b) for b in branches]
    nb = len(br)
    p0 = sys.natural_roots()
    P = np.zeros((len(U), nb), complex)
    Vs = np.zeros((len(U), sys.n, nb), complex)
    Ks = np.zeros((len(U), nb))
    for i, u in enumerate(U):
        for j, b in enumerate(br):
            if i == 0:
                guess, v = p0[b], np.eye(sys.n)[:, b].astype(complex)
            elif i == 1:
                guess, v = P[0, j], Vs[0, :, j]
            else:  # linear extrapolation along the branch
                guess = P[i - 1, j] + (P[i - 1, j] - P[i - 2, j]) * (u - U[i - 1]) / (U[i - 1] - U[i - 2])
                v = Vs[i - 1, :, j]
            r = pk_root(sys, u, guess, v, tol=tol, max_iter=max_iter)
            P[i, j], Vs[i, :, j], Ks[i, j] = r.p, r.vector, r.k
        if i == 0:
            prev_p, prev_v = p0[br], np.eye(sys.n)[:, br].astype(complex)
        else:
            prev_p, prev_v = P[i - 1], Vs[i - 1]
        _untangle(sys, u, P, Vs, Ks, i, prev_p, prev_v, tol, max_iter)
        if progress:
            progress((i + 1) / len(U))
    res = PkResult(U, P, Vs, Ks, [sys.labels[b] for b in br], [], sys.rho, sys.b_ref)
    if locate:
        res.points = _instabilities(sys, res, tol, max_iter)
    return res


def _untangle(sys: AeroelasticSystem, u: float, P: np.ndarray, Vs: np.ndarray, Ks: np.ndarray, i: int,
              prev_p: np.ndarray, prev_v: np.ndarray, tol: float, max_iter: int) -> None:
    """Two branches on one root at speed index ``i``: the root stays with the branch whose previous
    vector (``prev_v``; the in-vacuo mode at the first speed) correlates best, the other branch is
    re-solved from the nearest other eigenvalue of the bracket at its previous root ``prev_p``."""
    nb = P.shape[1]
    for a in range(nb):
        for b in range(a + 1, nb):
            if abs(P[i, a] - P[i, b]) > 1e-6 * max(abs(P[i, a]), 1.0):
                continue
            ca = abs(np.vdot(prev_v[:, a], Vs[i, :, a]))
            cb = abs(np.vdot(prev_v[:, b], Vs[i, :, a]))
            lose = b if ca >= cb else a
            others = [P[i, j] for j in range(nb) if j != lose]
            s, _ = np.linalg.eig(sys.state_matrix(abs(prev_p[lose].imag) * sys.b_ref / u, u))
            s = s[s.imag >= 0]
            cand = [z for z in s if min(abs(z - o) for o in others) > 1e-6 * max(abs(z), 1.0)]
            if not cand:
                continue
            z = min(cand, key=lambda z: abs(z - prev_p[lose]))
            r = pk_root(sys, u, z, prev_v[:, lose], tol=tol, max_iter=max_iter)
            P[i, lose], Vs[i, :, lose], Ks[i, lose] = r.p, r.vector, r.k


def _instabilities(sys: AeroelasticSystem, res: PkResult, tol: float, max_iter: int) -> list[InstabilityPoint]:
    pts = []
    re = res.p.real
    for j in range(res.p.shape[1]):
        for i in range(len(res.speeds) - 1):
            if not (re[i, j] <= 0.0 < re[i + 1, j]):
                continue
            u0, u1 = res.speeds[i], res.speeds[i + 1]
            p0, p1 = res.p[i, j], res.p[i + 1, j]
            v0 = res.vectors[i, :, j]

            def root_at(u: float, p0=p0, p1=p1, u0=u0, u1=u1, v0=v0) -> Root:
                guess = p0 + (p1 - p0) * (u - u0) / (u1 - u0)
                return pk_root(sys, u, guess, v0, tol=tol, max_iter=max_iter)

            try:
                uc = so.brentq(lambda u: root_at(u).p.real, u0, u1, xtol=1e-10 * u1, rtol=1e-12)
            except (ValueError, PkError):
                uc = u0 + (u1 - u0) * (-re[i, j]) / (re[i + 1, j] - re[i, j])  # bracket lost: interpolate
            r = root_at(uc)
            oscill = abs(r.p.imag) > 1e-6 * max(abs(r.p), 1e-3) and abs(r.p.imag) > 1e-3
            partner = _partner(res, i, j)
            pts.append(InstabilityPoint("flutter" if oscill else "divergence", float(uc),
                                        float(abs(r.p.imag) / (2 * np.pi)), j, float(r.k),
                                        partner, r.vector, 0.5 * sys.rho * uc**2))
    return sorted(pts, key=lambda pt: pt.speed)


def _partner(res: PkResult, i: int, j: int) -> int | None:
    """The branch whose eigenvector is most parallel to branch ``j``'s at speed index ``i + 1``."""
    if res.p.shape[1] < 2:
        return None
    best, arg = -1.0, None
    v = res.vectors[i + 1, :, j]
    for b in range(res.p.shape[1]):
        if b == j:
            continue
        c = abs(np.vdot(v, res.vectors[i + 1, :, b]))
        if c > best:
            best, arg = c, b
    return arg
