"""Flutter boundaries located exactly, and lambda sweeps (DESIGN §1.4).

Two boundaries, always reported by name:

* ``coalescence`` — damping set to zero, the lowest two real eigenvalues ``omega^2`` of
  ``(K + K_a(lam)) phi = omega^2 (M + M_a(lam)) phi`` merge. Located by a coarse scan and
  Brent's method on the discriminant ``Re[(mu_p - mu_p+1)^2]`` of the coalescing pair, which
  changes sign linearly at the merge (a predicate "is complex" would only allow bisection).
* ``stability`` — with the configured damping (or a closed loop): the smallest ``lam`` at
  which ``max Re(s) / |s|`` over the eigenvalues ``s`` of the state matrix crosses zero. The
  normalization makes the threshold relative to ``|s|`` so undamped high modes, whose real
  parts are pure round-off, never count as unstable.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla
import scipy.optimize as so
import scipy.sparse.linalg as spla

from ..model.panel import PanelModel
from .orientation import lowest_state_modes, metric_weight, orientation_angle
from .search import NoBoundaryError, RigidBodyModesError, SearchError, bounded_scan, positive_steps
from .statespace import state_matrices

DENSE_LIMIT = 160  # DOFs above which the coalescence problem uses shift-invert Arnoldi
# States above which stability checks only the 24 eigenvalues nearest 0 (shift-invert Arnoldi):
# exact for the low-frequency flutter modes, but it would not see a high-mode (spillover)
# instability. 1200 keeps every mesh up to 12x12 BFS dense (all eigenvalues).
STATE_DENSE_LIMIT = 1200
GROWTH_TOL = 1e-7  # relative growth Re(s)/|s| treated as round-off
COUPLING_RTOL = 1e-10  # modal aerodynamic couplings below this fraction of the largest are round-off
MIN_SEARCH_DOFS = 8  # the searches track the 6-8 lowest modes (pencil_eigs k = min(k, n_dof - 2))
#: boundary scans without an explicit end go up to this multiple of the two-mode estimate
SCAN_RANGE_FACTOR = 10.0
#: flight-condition limit used when a panel has no two-mode estimate (no aerodynamic coupling)
FALLBACK_LAMBDA_MAX = 1.0e6


# ------------------------------------------------------------------------------ eigen-solvers


def pencil_eigs(model: PanelModel, lam: float, k: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Lowest ``k`` eigenpairs (by real part) of the undamped aeroelastic pencil at ``lam``.

    Returns mu = omega^2 [rad^2/s^2] (k,) complex and eigenvectors (n_dof, k), each scaled
    to unit mass norm ``|v^H M v| = 1``.
    """
    n = model.n_dof
    k = min(k, n - 2)
    if n <= DENSE_LIMIT:
        M, _, K = model.matrices(lam, damping=False)
        mu, V = sla.eig(K, M)
    else:
        # Shift-invert about 0: the largest eigenvalues of K^-1 M are 1 / (lowest omega^2).
        Ms, Ks = model.sparse_matrices(lam)
        lu = spla.splu(Ks.tocsc())
        op = spla.LinearOperator(Ks.shape, matvec=lambda x: lu.solve(Ms @ x), dtype=float)
        nu, V = spla.eigs(op, k=k + 4, which="LM", tol=1e-13, v0=_start_vector(n))
        mu = 1.0 / nu
        M = None
    order = np.lexsort((mu.imag, mu.real))[:k]
    mu, V = mu[order], V[:, order]
    Mv = (model.M_s @ V) if M is None else M @ V
    V = V / np.sqrt(np.abs(np.einsum("ij,ij->j", V.conj(), Mv)))
    return mu, V


def _start_vector(n: int) -> np.ndarray:
    """Fixed Arnoldi start vector: ARPACK's random default makes results differ run to run."""
    return np.cos(np.arange(n) * 0.7071) + 1.0


def growth_rates(S: np.ndarray, k: int = 24) -> np.ndarray:
    """Eigenvalues of a state matrix: all of them when small, the ``k`` nearest 0 otherwise."""
    if S.shape[0] <= STATE_DENSE_LIMIT:
        return np.linalg.eigvals(S)
    try:
        return spla.eigs(S, k=min(k, S.shape[0] - 2), sigma=0.0, which="LM", return_eigenvectors=False,
                         tol=1e-10, ncv=min(S.shape[0] - 1, 4 * k), v0=_start_vector(S.shape[0]))
    except (spla.ArpackNoConvergence, spla.ArpackError):
        return np.linalg.eigvals(S)  # slow but exact


def max_relative_growth(S: np.ndarray) -> float:
    """``max Re(s) / |s|`` over eigenvalues ``s`` of ``S`` (rigid/zero modes skipped)."""
    s = growth_rates(S)
    s = s[np.abs(s) > 0]
    return float(np.max(s.real / np.abs(s)))


# ------------------------------------------------------------------------------ results


@dataclass(frozen=True)
class CoalescenceBoundary:
    kind = "coalescence"
    lam: float  # critical dynamic-pressure parameter
    frequency_hz: float  # flutter frequency at the merge
    modes: tuple[int, int]  # in-vacuo mode numbers (1-based) that coalesce
    q_pa: float
    velocity_m_s: float
    parameter_name: str = "lambda"
    evaluations: int = 0
    oscillatory: bool = True  # False: the pair merges with Re(omega^2) < 0 (no flutter frequency)
    after_divergence: bool = False  # the lowest omega^2 had already crossed zero (static divergence)


@dataclass(frozen=True)
class DivergenceBoundary:
    kind = "divergence"
    lam: float  # smallest parameter with a singular aeroelastic stiffness K + K_a(lam)
    q_pa: float
    velocity_m_s: float
    parameter_name: str = "lambda"


@dataclass(frozen=True)
class StabilityBoundary:
    kind = "stability"
    lam: float
    frequency_hz: float  # frequency of the mode that becomes unstable
    damping: str  # description of the damping in the state matrix (e.g. "zeta_s=0.00 + aero")
    q_pa: float = float("nan")
    velocity_m_s: float = float("nan")
    parameter_name: str = "lambda"
    evaluations: int = 0
    unstable_at_start: bool = False  # already unstable at lam_lo (reported frequency: just above it)


# ------------------------------------------------------------------------------ tracking


def _mac_assignment(V_prev: np.ndarray, V: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Permutation p so V[:, p[i]] continues V_prev[:, i], by mass-weighted correlation."""
    C = np.abs(V_prev.conj().T @ (M @ V))
    _, cols = so.linear_sum_assignment(-C)
    return cols


def modal_aero_estimate(model: PanelModel, n_modes: int = 6) -> float:
    """Two-mode estimate of the coalescence parameter, a scale for the coarse scan.

    For modes i, j with modal aerodynamic couplings a_ij, a_ji (per unit parameter),
    ``(w_j^2 - w_i^2)^2 + 4 lam^2 a_ij a_ji = 0`` gives ``lam = |w_j^2 - w_i^2| / (2 sqrt(-a_ij a_ji))``.
    Couplings at round-off level (below ``COUPLING_RTOL`` of the largest, e.g. between the
    degenerate (1,2)/(2,1) modes of a square panel) do not count: their ratio is noise.

    Raises RigidBodyModesError for a panel its boundary conditions do not restrain, and
    SearchError for fewer than MIN_SEARCH_DOFS free DOFs or when no finite positive estimate
    exists (every search scales its steps by it).
    """
    if model.n_dof < MIN_SEARCH_DOFS:
        raise SearchError(f"panel '{model.config.name}' has {model.n_dof} free DOF(s) on its "
                          f"{model.config.mesh.nx}x{model.config.mesh.ny} mesh; the flutter searches need at least "
                          f"MIN_SEARCH_DOFS = {MIN_SEARCH_DOFS} (refine the mesh)")
    if n_rigid := model.rigid_body_modes:
        edges = ", ".join(f"{k}={v}" for k, v in model.config.boundary.items())
        raise RigidBodyModesError(
            f"panel '{model.config.name}' has {n_rigid} rigid-body mode(s) (zero frequency): the boundary "
            f"conditions ({edges}) do not restrain it, so it has no flutter boundary; support or clamp an edge")
    omega, Phi = model.lowest_modes(n_modes)
    P = model.aero_patterns.get("stiffness")
    if P is None:
        raise SearchError("the panel has no aerodynamic stiffness: it cannot flutter by coalescence")
    k1 = model.aero.coefficients(1.0)["stiffness"]
    m = min(n_modes, len(omega))
    with np.errstate(over="ignore", invalid="ignore"):
        A = k1 * (Phi[:, :m].T @ P @ Phi[:, :m])
        w2 = omega[:m] ** 2
        # the coalescence discriminant squares omega^2 differences: omega^4 must stay finite
        finite = np.all(np.isfinite(A)) and np.isfinite(w2[-1] ** 2 * 16.0)
    if not (finite and w2[0] > 0):
        raise SearchError(f"panel '{model.config.name}': the modal aerodynamic coupling or the in-vacuo "
                          "frequencies are not finite (material or geometry values overflow)")
    floor = COUPLING_RTOL * float(np.abs(A).max())
    best = np.inf
    for i in range(m):
        for j in range(i + 1, m):
            if abs(A[i, j]) <= floor or abs(A[j, i]) <= floor:
                continue
            prod = (A[i, j] / floor) * (A[j, i] / floor)  # scaled: the raw product may overflow
            if prod < 0:
                best = min(best, abs(w2[j] - w2[i]) / (2.0 * floor * np.sqrt(-prod)))
    if not np.isfinite(best):
        raise SearchError("no pair of the lowest modes is coupled by the flow")
    if not best > 0:
        raise SearchError(f"panel '{model.config.name}': the two-mode coalescence estimate is 0 (coupled "
                          "modes of equal frequency); it cannot scale a scan")
    return float(best)


def default_lambda_max(model: PanelModel) -> float:
    """Default upper limit of the flight condition a node accepts: the end of the suite's boundary
    scans (:data:`SCAN_RANGE_FACTOR` x the two-mode estimate), rounded up to two significant digits.

    ss_square 4x4: 5500 (lambda_cr = 508.6); swept_cantilever: 14000 N/m (coalescence 5975). A value
    beyond it is no flight condition any analysis of the panel covers. A panel without an estimate
    (unrestrained, no aerodynamic coupling) gets :data:`FALLBACK_LAMBDA_MAX`.
    """
    try:
        est = modal_aero_estimate(model)
    except SearchError:
        return FALLBACK_LAMBDA_MAX
    x = SCAN_RANGE_FACTOR * est
    scale = 10.0 ** (np.floor(np.log10(x)) - 1)
    return float(np.ceil(x / scale) * scale)


# ------------------------------------------------------------------------------ coalescence


def coalescence_boundary(model: PanelModel, *, rtol: float = 1e-10, k: int = 8, steps_per_scale: int = 20,
                         max_scales: float = 20.0,
                         progress: Callable[[float], None] | None = None) -> CoalescenceBoundary:
    """Smallest parameter at which two eigenvalues omega^2 of the undamped problem merge.

    Scans from 0 with step ``estimate / steps_per_scale`` (tracking modes by mass-weighted
    eigenvector correlation), then solves the discriminant of the merging pair with Brent's
    method to ``rtol`` (relative, on lambda). Raises NoBoundaryError if nothing merges below
    ``max_scales * estimate``, SearchError (or RigidBodyModesError) if the scan cannot run.
    """
    steps_per_scale = positive_steps(steps_per_scale, "steps_per_scale")
    est = modal_aero_estimate(model)
    h = est / steps_per_scale
    M = model.M
    # Start a little above 0: the flow splits degenerate in-vacuo pairs (at second order in
    # lambda, so the split must be well above round-off), and mode numbers are then the sort
    # order of the weakly loaded panel, independent of the eigen-solver's basis.
    lam0 = 1e-2 * est
    scan = bounded_scan(lam0, max_scales * est, h, what="coalescence scan")
    mu0, V0 = pencil_eigs(model, lam0, k)
    labels = np.arange(1, len(mu0) + 1)
    lam_prev, V_prev, labels_prev = lam0, V0, labels
    evals = 1
    diverged = False
    p = None
    for lam in scan.points():
        mu, V = pencil_eigs(model, lam, k)
        evals += 1
        if progress:
            progress(min(1.0, lam / (1.5 * est)))
        p = _first_complex(mu)
        if p is not None:
            break
        diverged = diverged or bool(mu[0].real < 0)
        perm = _mac_assignment(V_prev, V, M)
        labels_now = np.empty_like(labels_prev)
        labels_now[perm] = labels_prev
        # sort order is by real part; labels follow the vectors
        lam_prev, V_prev, labels_prev = lam, V, labels_now
    if p is None:
        raise NoBoundaryError(f"no coalescence found up to {model.aero.parameter_name} = {lam_prev:.6g} "
                              f"({max_scales:g} x the two-mode estimate {est:.6g})")

    def disc(x: float) -> float:
        mu_x, _ = pencil_eigs(model, x, k)
        return float(((mu_x[p] - mu_x[p + 1]) ** 2).real)

    lo, hi = lam_prev, lam
    g_lo = disc(lo)
    if g_lo <= 0:  # the pair at the previous point must be real and distinct
        raise SearchError("coalescence bracket lost the merging pair; refine steps_per_scale")
    root, info = so.brentq(disc, lo, hi, xtol=rtol * hi, rtol=4 * np.finfo(float).eps, full_output=True)
    evals += 2 + info.function_calls
    mu_c, _ = pencil_eigs(model, root, k)
    re_mu = float(0.5 * (mu_c[p] + mu_c[p + 1]).real)
    freq = float(np.sqrt(max(re_mu, 0.0)) / (2 * np.pi))
    pair = tuple(sorted((int(labels_prev[p]), int(labels_prev[p + 1]))))
    fc = model.flight(root)
    return CoalescenceBoundary(lam=float(root), frequency_hz=freq, modes=pair, q_pa=fc.q,
                               velocity_m_s=fc.velocity, parameter_name=model.aero.parameter_name,
                               evaluations=evals, oscillatory=re_mu > 0, after_divergence=diverged)


def _first_complex(mu: np.ndarray, tol: float = 1e-7) -> int | None:
    """Sort position of the lowest complex-conjugate pair, or None if all are real."""
    cplx = np.abs(mu.imag) > tol * np.abs(mu)
    idx = np.flatnonzero(cplx)
    if len(idx) == 0:
        return None
    p = int(idx[0])
    return p if p + 1 < len(mu) else None


# ------------------------------------------------------------------------------ divergence


def divergence_boundary(model: PanelModel) -> DivergenceBoundary | None:
    """Smallest positive parameter at which ``K + K_a(lam)`` is singular (static divergence).

    The aerodynamic stiffness is linear in the parameter, ``K_a = lam k1 P``, so the critical
    values are the real positive eigenvalues of ``K phi = lam (-k1 P) phi``. Piston theory on
    a simply supported panel has none (its ``P`` is skew); low-speed flow over a cantilever does.
    """
    P = model.aero_patterns.get("stiffness")
    if P is None:
        return None
    k1 = model.aero.coefficients(1.0)["stiffness"]
    ev = None
    if model.n_dof > 1500:  # dense QZ beyond this is slow; the operator K^-1 (-k1 P) is cheap
        lu = spla.splu(model.K_s.tocsc())
        Pk = (-k1 * P).tocsr()
        op = spla.LinearOperator(P.shape, matvec=lambda x: lu.solve(Pk @ x), dtype=float)
        try:
            inv = spla.eigs(op, k=min(12, model.n_dof - 2), which="LR", return_eigenvectors=False, tol=1e-12,
                            v0=_start_vector(model.n_dof))
            with np.errstate(divide="ignore"):
                ev = 1.0 / inv
        except (spla.ArpackNoConvergence, spla.ArpackError):
            ev = None  # e.g. piston theory: K^-1 P has only imaginary eigenvalues; go dense
    if ev is None:
        ev = sla.eigvals(model.K, -k1 * P.toarray())
    ok = np.isfinite(ev) & (np.abs(ev.imag) <= 1e-8 * np.abs(ev)) & (ev.real > 0)
    if not np.any(ok):
        return None
    lam = float(np.min(ev.real[ok]))
    fc = model.flight(lam)
    return DivergenceBoundary(lam=lam, q_pa=fc.q, velocity_m_s=fc.velocity, parameter_name=model.aero.parameter_name)


# ------------------------------------------------------------------------------ stability


def first_crossing(growth: Callable[[float], float], lam_guess: float, *, lam_lo: float = 0.0,
                   lam_max: float | None = None, rtol: float = 1e-8, steps: int = 40, tol: float = GROWTH_TOL,
                   progress: Callable[[float], None] | None = None) -> tuple[float, bool] | None:
    """Smallest lam >= lam_lo where ``growth(lam)`` exceeds ``tol``: ``(lam, unstable_at_start)`` or None.

    Coarse scan with step ``lam_guess / steps`` up to ``lam_max`` (default ``4 lam_guess``), then
    Brent's method to ``rtol``. A genuinely damped system crosses zero linearly, so ``growth = 0``
    is solved; one that sits at round-off (|growth| <= tol) below the crossing and jumps after it
    (an undamped merge) is solved for ``growth = tol``. ``lam_max <= lam_lo`` checks ``lam_lo`` only.

    The scan is bounded (:func:`~.search.bounded_scan`): SearchError when ``steps < 1``,
    ``lam_guess`` is not finite and > 0, or the scan would exceed ``MAX_SCAN_STEPS`` steps.
    """
    steps = positive_steps(steps)
    if not (isinstance(lam_guess, (int, float, np.floating)) and np.isfinite(lam_guess) and lam_guess > 0):
        raise SearchError(f"stability scan: the scale estimate lam_guess must be finite and > 0, got {lam_guess!r}")
    if not np.isfinite(lam_lo):
        raise SearchError(f"stability scan: the start lam_lo must be finite, got {lam_lo!r}")
    lam_max = 4.0 * lam_guess if lam_max is None else lam_max
    h = lam_guess / steps
    x_prev = lam_lo
    g_prev = growth(x_prev)
    if g_prev > tol:
        return lam_lo, True
    if lam_max <= lam_lo:
        return None
    scan = bounded_scan(lam_lo, lam_max, h, what="stability scan")
    for x in scan.points():
        gx = growth(x)
        if progress:
            progress(min(1.0, (x - lam_lo) / max(lam_guess - lam_lo, h)))
        if gx > tol:
            break
        x_prev, g_prev = x, gx
    else:
        return None
    offset = 0.0 if g_prev < -10 * tol else tol
    root = float(so.brentq(lambda y: growth(y) - offset, x_prev, x, xtol=rtol * x, rtol=4 * np.finfo(float).eps))
    return root, root <= lam_lo + 1e-6 * lam_guess


def stability_boundary(state_matrix: Callable[[float], np.ndarray], lam_guess: float, *, lam_lo: float = 0.0,
                       lam_max: float | None = None, rtol: float = 1e-8, steps: int = 40,
                       damping: str = "", flight: Callable[[float], object] | None = None,
                       parameter_name: str = "lambda",
                       progress: Callable[[float], None] | None = None,
                       tol: float = GROWTH_TOL) -> StabilityBoundary | None:
    """Smallest lam >= lam_lo where ``max Re(s)/|s|`` of ``state_matrix(lam)`` exceeds ``tol``.

    ``tol`` (default :data:`GROWTH_TOL`) is the stability tolerance: relative growth up to it counts
    as round-off; a larger value deliberately ignores slow growth (e.g. spillover of a truncated design).

    Located by :func:`first_crossing`. If ``S(lam_lo)`` is already unstable, returns ``lam_lo``
    with ``unstable_at_start``. ``frequency_hz`` is that of the mode that is unstable just past
    the crossing (at the crossing itself, and at a flow-free lam_lo, several roots may grow
    equally). Returns None when stable up to ``lam_max``.
    """
    evals = 0

    def f(x: float) -> float:
        nonlocal evals
        evals += 1
        return max_relative_growth(state_matrix(x))

    found = first_crossing(f, lam_guess, lam_lo=lam_lo, lam_max=lam_max, rtol=rtol, steps=steps, tol=tol,
                           progress=progress)
    if found is None:
        return None
    root, at_start = found
    probe = _stability_result(state_matrix, root + 1e-6 * max(root, lam_guess), damping, flight, parameter_name,
                              evals)
    fc = flight(root) if flight else None
    return dataclasses.replace(probe, lam=root, q_pa=getattr(fc, "q", np.nan),
                               velocity_m_s=getattr(fc, "velocity", np.nan), unstable_at_start=at_start)


def _stability_result(state_matrix: Callable[[float], np.ndarray], lam: float, damping: str,
                      flight: Callable[[float], object] | None, parameter_name: str,
                      evals: int) -> StabilityBoundary:
    s = growth_rates(state_matrix(lam))
    s = s[np.abs(s) > 0]
    crit = s[np.argmax(s.real / np.abs(s))]
    fc = flight(lam) if flight else None
    return StabilityBoundary(lam=lam, frequency_hz=float(abs(crit.imag) / (2 * np.pi)), damping=damping,
                             q_pa=getattr(fc, "q", float("nan")), velocity_m_s=getattr(fc, "velocity", float("nan")),
                             parameter_name=parameter_name, evaluations=evals)


def damping_description(model: PanelModel) -> str:
    aero = "aerodynamic damping" if model.pattern("damping") is not None else "no aerodynamic damping"
    return f"structural zeta_s = {model.config.structural_damping:g} + {aero}"


def open_loop_stability_boundary(model: PanelModel, *, rtol: float = 1e-8,
                                 progress: Callable[[float], None] | None = None) -> StabilityBoundary | None:
    """Damped open-loop stability boundary of the full model with its configured damping."""
    est = modal_aero_estimate(model)
    # 16 scan steps per estimate: the open-loop damped boundary lies near the estimate and
    # no narrow unstable window opens below it (checked on both example panels at 40 steps).
    return stability_boundary(lambda x: state_matrices(model, x)[0], est, rtol=rtol, lam_max=20 * est, steps=16,
                              damping=damping_description(model), flight=model.flight,
                              parameter_name=model.aero.parameter_name, progress=progress)


# ------------------------------------------------------------------------------ sweeps


@dataclass
class Sweep:
    """Curves versus the dynamic-pressure parameter.

    ``frequencies_hz`` (n_lam, k) tracked by eigenvector correlation (column j follows in-vacuo
    mode j+1); ``growth`` (n_lam, k) the imaginary part of omega^2 relative to |omega^2| (non-zero
    once a pair has merged); ``angle_deg`` (n_lam,) between the two lowest modes.
    """

    lam: np.ndarray
    frequencies_hz: np.ndarray
    growth: np.ndarray
    angle_deg: np.ndarray
    metric: str
    shapes: dict[str, np.ndarray] = field(default_factory=dict)


def angle_at(model: PanelModel, lam: float, metric: str = "mass") -> float:
    """Orientation angle of the two lowest modes of the undamped problem at ``lam`` [deg]."""
    _, V = pencil_eigs(model, lam, 4)
    return orientation_angle(V[:, 0], V[:, 1], metric_weight(model, metric, lam))


def coalescence_sweep(model: PanelModel, lams: Iterable[float], metric: str = "mass", k: int = 6,
                      progress: Callable[[float], None] | None = None) -> Sweep:
    """Frequencies (tracked), growth and orientation angle of the undamped problem."""
    lams = np.asarray(list(lams), dtype=float)
    M = model.M
    freqs = np.zeros((len(lams), k))
    growth = np.zeros((len(lams), k))
    angle = np.zeros(len(lams))
    V_prev = None
    for i, lam in enumerate(lams):
        mu, V = pencil_eigs(model, lam, k)
        angle[i] = orientation_angle(V[:, 0], V[:, 1], metric_weight(model, metric, lam))
        if V_prev is not None:
            perm = _mac_assignment(V_prev, V, M)
            mu, V = mu[perm], V[:, perm]
        V_prev = V
        freqs[i] = np.sqrt(np.abs(mu.real)) / (2 * np.pi)
        growth[i] = mu.imag / np.abs(mu)
        if progress:
            progress((i + 1) / len(lams))
    return Sweep(lam=lams, frequencies_hz=freqs, growth=growth, angle_deg=angle, metric=metric)


def state_sweep(state_matrix: Callable[[float], np.ndarray], lams: Iterable[float],
                weight: np.ndarray | None, n_modes: int = 2) -> dict[str, np.ndarray]:
    """Lowest oscillatory modes of ``state_matrix(lam)``: frequency [Hz], damping ratio, angle [deg]."""
    lams = np.asarray(list(lams), dtype=float)
    out = {"lam": lams, "frequencies_hz": np.zeros((len(lams), n_modes)),
           "damping_ratio": np.zeros((len(lams), n_modes)), "angle_deg": np.zeros(len(lams)),
           "max_real": np.zeros(len(lams))}
    for i, lam in enumerate(lams):
        S = state_matrix(lam)
        pair = lowest_state_modes(S, n_modes)
        out["frequencies_hz"][i] = pair.frequencies_hz
        out["damping_ratio"][i] = pair.damping_ratios
        out["angle_deg"][i] = orientation_angle(pair.shapes[:, 0], pair.shapes[:, 1], weight)
        out["max_real"][i] = float(np.max(growth_rates(S).real))
    return out
