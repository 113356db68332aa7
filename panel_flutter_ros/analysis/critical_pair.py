"""The critical mode and its partner across lambda, and their orientation angles (issue 10, item 5).

"The two lowest modes" are the right pair only when the two lowest modes are the ones that
merge (the undamped open-loop panel). In general the pair that matters is

* the **critical mode** — the one whose eigenvalue crosses the stability boundary (largest growth
  just past it), followed from the boundary down to lambda = 0 by eigenvector correlation, and
* its **coalescence partner** — the mode whose shape comes closest to the critical mode's along
  that path (the smallest orientation angle on the track: for coalescence flutter, the mode it
  merges with), followed the same way.

The **pair angle** is the orientation angle (:func:`~.orientation.orientation_angle`) of their
displacement parts. It reaches 0 only where the two eigenvectors actually coincide, i.e. at an
exceptional point (coalescence). Measured on the default panel (docs/control_study.md §11): 0 at
the undamped coalescence 508.6 (also with the piston-theory aerodynamic damping, which is exactly
proportional to the mass matrix and so leaves the eigenvectors of the undamped problem unchanged),
15.4 deg at the damped boundary 545.45 that lies past it; in the closed loop of the default LQR
the critical mode crosses alone (no other mode within 34 deg of its shape at the boundary), so no
pair of physical eigenvectors can give a vanishing angle there.

The **mirror angle** is what does vanish at every stability crossing: the orientation of the
critical mode against its own time-reversed (adjoint) image, the eigenvector of the doubled
operator ``[[A, k I], [0, -A*]]`` (continuous; ``A*`` the adjoint in the state metric ``P``,
``k = |s|``; the discrete analogue pairs ``mu`` with ``1/conj(mu)``). The two coalesce exactly when
``Re s = 0`` (the Lyapunov operator ``X -> A X + X A*`` becomes singular: the Gramian diverges).
Near the boundary, to first order in the growth rate, ``tan(theta) = 2 zeta / kappa`` with
``zeta`` the critical damping ratio and ``kappa >= 1`` the eigenvalue's condition number in ``P``;
farther away the response of the other modes enters and it is not a function of ``zeta`` alone
(it jumps where another mode's eigenvalue passes close to the critical one). It is small for any
lightly damped critical mode — the open loop at small lambda, where the undamped modes have
zeta ~ 0 — which the pair angle is not. Report both; they answer different questions.

:class:`CriticalPairTracker` precomputes the track once (per design); per lambda its
:meth:`~CriticalPairTracker.evaluate` costs one eigen-decomposition, a correlation with the
stored vectors and (mirror angle) two linear solves.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import scipy.optimize as so
import scipy.sparse as sp

from .orientation import orientation_angle

Weight = np.ndarray | sp.spmatrix | None


def state_modes(A: np.ndarray, sample_time: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eigenpairs of a state matrix (``sample_time`` None) or a transition matrix over ``sample_time`` [s].

    Returns ``(s, mu, V)``: continuous(-equivalent) eigenvalues ``s`` [1/s] (``log(mu)/T`` for a
    transition), the raw eigenvalues ``mu`` and right eigenvectors V (columns); one of each complex
    pair (Im s >= 0). For a transition, multipliers ``|mu| < 1e-300`` (deadbeat) are dropped.
    """
    s, mu, V, keep = _eig(A, sample_time)
    return s[keep], mu[keep], V[:, keep]


def _eig(A: np.ndarray, sample_time: float | None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """All eigenpairs (s, mu, V) and the mask of the ones :func:`state_modes` keeps."""
    mu, V = np.linalg.eig(A)
    mu = mu.astype(complex)
    if sample_time is None:
        s = mu
        keep = s.imag >= 0
    else:
        live = np.abs(mu) > 1e-300
        s = np.where(live, np.log(np.where(live, mu, 1.0)) / sample_time, -np.inf)
        keep = live & (s.imag >= 0)
    return s, mu, V, keep


def growth(s: np.ndarray, sample_time: float | None) -> np.ndarray:
    """Growth measure: ``Re s / |s|`` (continuous, as the stability scans) or ``Re s T = log|mu|`` (discrete)."""
    if sample_time is None:
        return s.real / np.maximum(np.abs(s), 1e-300)
    return s.real * sample_time


def _weighted(W: np.ndarray, weight: Weight) -> np.ndarray:
    """The weight (as in orientation_angle: matrix, 0/1 mask or None) applied to the columns of W."""
    if weight is None:
        return W
    if np.ndim(weight) == 1:
        return np.asarray(weight, float)[:, None] * W
    return weight @ W


def _normalized(W: np.ndarray, weight: Weight) -> np.ndarray:
    """Columns scaled to unit norm in the displacement metric."""
    nrm = np.sqrt(np.abs(np.einsum("ij,ij->j", W.conj(), _weighted(W, weight))))
    return W / np.where(nrm > 0, nrm, 1.0)


def _inner(ref: np.ndarray, W: np.ndarray, weight: Weight) -> np.ndarray:
    """<ref_i, W_j> in the displacement metric (rows: refs (n, r) columns, columns: W (n, k))."""
    return ref.conj().T @ _weighted(W, weight)


def _correlation(ref: np.ndarray, W: np.ndarray, weight: Weight) -> np.ndarray:
    """|<ref_i, W_j>| (unit vectors: 1 for the same shape up to phase)."""
    return np.abs(_inner(ref, W, weight))


@dataclass(frozen=True)
class PairState:
    """The critical pair at one lambda.

    ``s`` (2,) continuous(-equivalent) eigenvalues [1/s] of (critical, partner); ``pair_angle_deg``
    the orientation angle of their displacement shapes; ``mirror_angle_deg`` the critical mode
    against its adjoint image (None without a state metric); ``correlation`` (2,) with the stored
    track (how sure the identification is; near 1).
    """

    lam: float
    s: np.ndarray
    pair_angle_deg: float
    mirror_angle_deg: float | None
    correlation: np.ndarray

    @property
    def frequencies_hz(self) -> np.ndarray:
        return np.abs(self.s.imag) / (2 * np.pi)

    @property
    def damping_ratios(self) -> np.ndarray:
        return -self.s.real / np.maximum(np.abs(self.s), 1e-300)


@dataclass
class CriticalPairTracker:
    """The critical mode and its partner tracked on a lambda grid; :meth:`evaluate` identifies them at any lambda.

    ``lam`` (g,) ascending grid; ``critical``/``partner`` (n, g) displacement shapes (unit norm in
    ``weight``); ``boundary`` the lambda the critical mode was taken at; ``partner_lam`` where the
    pair angle is smallest on the grid and ``min_pair_angle_deg`` that angle. ``n`` the number of
    displacement entries at the top of every eigenvector (the state is ``[W; W'; ...]``).
    """

    lam: np.ndarray
    critical: np.ndarray
    partner: np.ndarray
    boundary: float
    partner_lam: float
    min_pair_angle_deg: float
    n: int
    weight: Weight
    sample_time: float | None
    state_metric: np.ndarray | None = None

    def references(self, lam: float) -> tuple[np.ndarray, np.ndarray]:
        """Stored (critical, partner) shapes at the grid point nearest ``lam``."""
        i = int(np.argmin(np.abs(self.lam - lam)))
        return self.critical[:, i], self.partner[:, i]

    def evaluate(self, lam: float, A: np.ndarray) -> PairState:
        """The pair in ``A`` (the state or transition matrix at ``lam``): one eigen-decomposition, a
        correlation and (mirror angle) two LU solves."""
        s_all, mu_all, V_all, keep = _eig(A, self.sample_time)
        idx = np.flatnonzero(keep)
        W = _normalized(V_all[: self.n, idx], self.weight)
        c_ref, p_ref = self.references(lam)
        C = _correlation(np.column_stack([c_ref, p_ref]), W, self.weight)
        rows, cols = so.linear_sum_assignment(-C)
        ic, ip = int(cols[list(rows).index(0)]), int(cols[list(rows).index(1)])
        pair = orientation_angle(W[:, ic], W[:, ip], self.weight)
        mirror = None if self.state_metric is None else mirror_angle(A, mu_all, V_all, int(idx[ic]),
                                                                     self.state_metric, self.sample_time)
        return PairState(lam=float(lam), s=s_all[idx[[ic, ip]]], pair_angle_deg=pair, mirror_angle_deg=mirror,
                         correlation=np.array([C[0, ic], C[1, ip]]))

    def curve(self, lams: Sequence[float], matrix: Callable[[float], np.ndarray]) -> dict[str, np.ndarray]:
        """``evaluate`` over ``lams``: ``lam``, ``pair_angle_deg``, ``mirror_angle_deg`` (NaN without a
        metric), ``frequencies_hz`` (n, 2), ``damping_ratio`` (n, 2), ``correlation`` (n, 2)."""
        out = [self.evaluate(x, matrix(x)) for x in lams]
        return {"lam": np.asarray(lams, float),
                "pair_angle_deg": np.array([p.pair_angle_deg for p in out]),
                "mirror_angle_deg": np.array([math.nan if p.mirror_angle_deg is None else p.mirror_angle_deg
                                              for p in out]),
                "frequencies_hz": np.array([p.frequencies_hz for p in out]),
                "damping_ratio": np.array([p.damping_ratios for p in out]),
                "correlation": np.array([p.correlation for p in out])}


def mirror_angle(A: np.ndarray, mu: np.ndarray, V: np.ndarray, i: int, P: np.ndarray,
                 sample_time: float | None) -> float:
    """Angle [deg] between mode ``i`` of ``A`` and its adjoint (time-reversed) image in the doubled operator.

    ``mu``, ``V``: all eigenvalues and right eigenvectors of ``A`` (square V: the left eigenvector is
    row i of V^-1).

    Continuous (``sample_time`` None): eigenvalue ``s``; the adjoint ``A* = P^-1 A^H P`` has the mode
    ``(-conj(s), u)``, ``u = P^-1 w`` (w the left eigenvector); in ``[[A, k I], [0, -A*]]`` (``k = |s|``)
    its eigenvector is ``[y; u]`` with ``(A + conj(s) I) y = -k u``; the angle is between ``[v; 0]``
    and ``[y; u]`` in ``blkdiag(P, P)``. Discrete (transition over T): ``mu`` is paired with
    ``1/conj(mu)``, ``(A - I/conj(mu)) y = -k u``, ``k = |log mu|``. Zero exactly when the mode is on the
    stability boundary (the shifted matrix is singular and ``y`` is parallel to ``v``).
    """
    v = V[:, i]
    nz = A.shape[0]
    e = np.zeros(len(mu), complex)
    e[i] = 1.0
    w = np.linalg.solve(V.conj().T, e)  # left eigenvector: w^H A = mu_i w^H
    u = np.linalg.solve(P, w)
    if sample_time is None:
        shift, k = -np.conj(mu[i]), abs(mu[i])
    else:
        shift, k = 1.0 / np.conj(mu[i]), abs(np.log(complex(mu[i])))
    M = A - shift * np.eye(nz)
    with np.errstate(all="ignore"):
        try:
            y = np.linalg.solve(M, -k * u)
        except np.linalg.LinAlgError:
            return 0.0  # exactly on the boundary
    if not np.all(np.isfinite(y)):
        return 0.0
    Pv, Py, Pu = P @ v, P @ y, P @ u
    num = abs(np.vdot(v, Py))
    den = math.sqrt(abs(np.vdot(v, Pv))) * math.sqrt(abs(np.vdot(y, Py)) + abs(np.vdot(u, Pu)))
    return float(np.degrees(np.arccos(min(1.0, num / den)))) if den > 0 else 0.0


def track_critical_pair(matrix: Callable[[float], np.ndarray], boundary: float, n: int, weight: Weight = None, *,
                        sample_time: float | None = None, lam_min: float = 0.0, points: int = 60,
                        above: float = 0.05, state_metric: np.ndarray | None = None,
                        min_correlation: float = 0.9, max_refine: int = 6) -> CriticalPairTracker:
    """Track the critical mode and its coalescence partner of ``matrix(lam)`` (see the module docstring).

    ``matrix``: state matrix (``sample_time`` None) or transition over ``sample_time`` [s] at lambda;
    ``boundary``: its stability boundary (the critical mode is the fastest-growing one at
    ``boundary (1 + 1e-6)``); ``n``: displacement entries at the top of each eigenvector; ``weight``
    the displacement metric (:func:`~.orientation.metric_weight`). The grid has ``points`` steps from
    ``lam_min`` to the boundary and continues ``above`` (fraction) past it; between grid points the
    step is halved (up to ``max_refine`` times) while the best correlation with the previous shape is
    below ``min_correlation``. ``state_metric`` (square, size of the state) enables the mirror angle.
    """
    if not (math.isfinite(boundary) and boundary > lam_min):
        raise ValueError(f"boundary must be a finite lambda above lam_min = {lam_min:g}, got {boundary!r}")
    if points < 4:
        raise ValueError(f"points must be >= 4, got {points}")
    lam_b = boundary * (1 + 1e-6)
    s, _, V = state_modes(matrix(lam_b), sample_time)
    W = _normalized(V[:n], weight)
    ic = int(np.argmax(growth(s, sample_time)))
    h = (lam_b - lam_min) / points
    # pass 1: the critical mode from the boundary down; its closest approach in shape names the partner
    down = _follow_critical(matrix, lam_b, lam_min, h, W[:, ic], n, weight, sample_time)
    # partner: the mode closest in shape to the critical one along the track
    best = (math.inf, 0, 0)
    for k, (_, c_vec, Wk) in enumerate(down):
        corr = _correlation(c_vec[:, None], Wk, weight)[0]
        ang = np.degrees(np.arccos(np.minimum(1.0, corr)))
        ang[int(np.argmax(corr))] = np.inf  # the critical mode itself
        j = int(np.argmin(ang))
        if ang[j] < best[0]:
            best = (float(ang[j]), k, j)
    min_angle, k_star, j_star = best
    lam_star, c_star, W_star = down[k_star]
    pair0 = np.column_stack([c_star, W_star[:, j_star]])
    track = {x: v for x, v in _march(matrix, lam_star, lam_min, h, pair0, n, weight, sample_time, min_correlation,
                                     max_refine)}
    track |= {x: v for x, v in _march(matrix, lam_star, lam_b * (1 + above), h, pair0, n, weight, sample_time,
                                      min_correlation, max_refine)}
    grid = np.array(sorted(track))
    pairs = np.stack([track[x] for x in grid], axis=2)  # (n, 2, g)
    # through a coalescence the two labels may swap: column 0 must be the mode that grows at the boundary
    ib = int(np.argmin(np.abs(grid - lam_b)))
    s_b, _, V_b = state_modes(matrix(float(grid[ib])), sample_time)
    W_b = _normalized(V_b[:n], weight)
    owner = np.argmax(_correlation(pairs[:, :, ib], W_b, weight), axis=1)
    g_b = growth(s_b, sample_time)
    if g_b[owner[1]] > g_b[owner[0]]:
        pairs = pairs[:, ::-1, :]
    return CriticalPairTracker(lam=grid, critical=pairs[:, 0, :], partner=pairs[:, 1, :], boundary=float(boundary),
                               partner_lam=float(lam_star), min_pair_angle_deg=min_angle, n=n, weight=weight,
                               sample_time=sample_time, state_metric=state_metric)


def _follow_critical(matrix: Callable[[float], np.ndarray], lam0: float, lam1: float, h: float, vec: np.ndarray,
                     n: int, weight: Weight, sample_time: float | None
                     ) -> list[tuple[float, np.ndarray, np.ndarray]]:
    """One mode from lam0 down to lam1 on steps of h: [(lam, shape, all shapes at lam)] (partner search)."""
    out = []
    x = lam0
    while True:
        _, _, V = state_modes(matrix(x), sample_time)
        W = _normalized(V[:n], weight)
        j = int(np.argmax(_correlation(vec[:, None], W, weight)[0]))
        vec = W[:, j]
        out.append((x, vec, W))
        if x <= lam1 + 1e-12 * max(abs(lam1), 1.0):
            return out
        x = max(x - h, lam1)


def _march(matrix: Callable[[float], np.ndarray], lam0: float, lam1: float, h: float, pair: np.ndarray, n: int,
           weight: Weight, sample_time: float | None, min_corr: float,
           max_refine: int) -> list[tuple[float, np.ndarray]]:
    """Follow two modes jointly from lam0 to lam1 (either direction): [(lam, shapes (n, 2))], lam0 included.

    At each step the two are assigned to two different modes (maximum total correlation with the
    previous shapes, Hungarian); the step is halved while either correlation is below ``min_corr``.
    """
    direction = 1.0 if lam1 > lam0 else -1.0
    out = [(lam0, pair)]
    x = lam0
    while direction * (lam1 - x) > 1e-12 * max(abs(lam1), 1.0):
        step = min(h, abs(lam1 - x))
        for _ in range(max_refine + 1):
            xn = x + direction * step
            _, _, Vn = state_modes(matrix(xn), sample_time)
            Wn = _normalized(Vn[:n], weight)
            C = _correlation(pair, Wn, weight)
            rows, cols = so.linear_sum_assignment(-C)
            if C[rows, cols].min() >= min_corr:
                break
            step /= 2
        new = Wn[:, cols[np.argsort(rows)]]
        phase = np.angle(np.einsum("ij,ij->j", pair.conj(), _weighted(new, weight)))
        pair = new * np.exp(-1j * phase)[None, :]  # keep each phase continuous
        x = xn
        out.append((x, pair))
    return out


__all__ = ["CriticalPairTracker", "PairState", "growth", "mirror_angle", "state_modes", "track_critical_pair"]
