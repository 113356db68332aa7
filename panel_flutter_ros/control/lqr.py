"""LQR flutter suppression through piezo patches (DESIGN §1.6).

The design model is the modal form of the panel on its first ``N_m`` mass-normalized
in-vacuo modes ``W = Phi eta`` (``Phi^T M Phi = I``) at the design dynamic pressure
``lambda_d``; state ``z = [eta; eta']`` (2 N_m,), input ``u`` the patch voltages [V]::

    z' = S_m(lambda_d) z + B_m u,   G_m = lqr(S_m, B_m, Q, R)    (python-control)

with ``Q = q I`` (``identity``) or ``Q = q blkdiag(Omega^2, I)`` (``energy``: twice the modal
strain + kinetic energy, Omega the in-vacuo frequencies [rad/s]) and ``R = r I``.
The feedback on the physical state ``x = [W; W']`` (free DOFs, ``PanelModel.labels`` order) is

    u = -G x,   G = G_m blkdiag(Phi^T M, Phi^T M)            (n_patches, 2 n_dof)

The gain is fixed while the flight condition changes; every design is evaluated on the **full**
finite-element model ``S(lambda) - B(lambda) G`` (spillover into unmodelled modes shows up there)
and, for comparison, on the reduced model it was designed on.

Riccati failures are reported in :attr:`ControllerDesign.error`, with the solver's own message
or the check that failed, never hidden: after the solver returns, the solution must be finite,
symmetric positive semi-definite, satisfy the Riccati equation to a small relative residual and
stabilize the design model (every closed-loop eigenvalue with ``Re s < -1e-10 |s|``).

A direct LQR on the raw nodal state (``basis="nodal"``, ``Q = q I`` on ``[W; W']`` whose entries
are metres, radians and 1/m) is available to demonstrate why the modal design exists: for the
undamped panel no stabilizing solution exists (some modes get no force from any uniform-moment
patch, and they sit on the imaginary axis) and the solver reports failure.

**Sampled-data (discrete-time) designs** (``sample_time = dt`` given): the controller is a
digital loop that samples ``x[k]`` every ``dt`` and holds ``u[k] = -G x[k]`` (zero-order hold)
until the next sample, as the ROS plant applies it. The design model is then the exact ZOH
discretization of the modal model at ``lambda_d`` and the gain solves the discrete-time LQR
(python-control ``dlqr``, the discrete algebraic Riccati equation, DARE) with the **exact
sampled-data cost**: the continuous integral ``∫ (z^T Q z + u^T R u) dt`` evaluated over one hold
interval (Van Loan 1978, :func:`sampled_cost`)::

    J = sum_k [z_k; u_k]^T [[Q_d, N_d], [N_d^T, R_d]] [z_k; u_k],   Q_d ≈ Q dt, R_d ≈ R dt (dt -> 0)

so q and r keep their continuous meaning and the discrete gain tends to the continuous one as
``dt -> 0``. The same checks apply (finite, symmetric PSD, relative DARE residual, every closed-loop
multiplier ``mu`` of the design model with ``log|mu| < -1e-10 |log mu|``). The physical gain
mapping is unchanged. Such a design is evaluated as a sampled-data loop: stable iff the spectral
radius of ``Ad(lambda) - Bd(lambda) G`` is below 1 (``Ad, Bd`` the exact ZOH discretization of the
full model), see :func:`closed_loop_boundary` (``sample_time``) and :func:`sampled_stability_boundary`.

Units: lambda [-]; the cost is ``∫ (z^T Q z + u^T R u) dt`` with z in modal units (eta in
sqrt(kg) m) and u in volts, so q and r carry those units; voltages [V], times [s], real parts [1/s].
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg as sla
import scipy.optimize as so

from ..analysis.flutter import (
    GROWTH_TOL,
    SCAN_RANGE_FACTOR,
    StabilityBoundary,
    damping_description,
    first_crossing,
    max_relative_growth,
    modal_aero_estimate,
    open_loop_stability_boundary,
    stability_boundary,
    state_sweep,
)
from ..analysis.grid_search import GridBoundary, grid_boundary, state_growth
from ..analysis.orientation import metric_weight
from ..analysis.search import SearchError, bounded_scan, positive_steps
from ..analysis.statespace import discretize, second_order_to_state, state_matrices
from ..model.panel import PanelModel
from .actuators import ActuatorLayout, actuator_layout
from .scaling import UNITS, scaled_system, state_scaling

WEIGHTINGS = ("identity", "energy")
METHODS = ("scipy", "slycot")
BASES = ("modal", "nodal")

RESIDUAL_TOL = 1e-6  # relative Riccati residual above which a solution is rejected
STABILIZING_TOL = 1e-10  # closed-loop design poles need Re(s) < -STABILIZING_TOL |s|
# Sampled-data loop: log of the spectral radius (growth per sample) treated as round-off. Undamped
# modes (lambda = 0, zeta_s = 0, no patch force) have |mu| = 1 to ~1e-13 after the exact ZOH
# discretization of the full model; the analogue of flutter.GROWTH_TOL for a discrete loop.
SAMPLED_GROWTH_TOL = 1e-9


class LqrError(RuntimeError):
    """Raised by :meth:`ControllerDesign.require` when a design failed."""


# ---------------------------------------------------------------------------------- modal model


DEGENERATE_RTOL = 1e-6  # in-vacuo frequencies closer than this (relative) form one degenerate group


def modal_basis(model: PanelModel, n_modes: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """First ``n_modes`` in-vacuo modes (default: all): omega [rad/s] (N,), Phi (n_dof, N), ``Phi^T M Phi = I``.

    Raises ValueError when ``n_modes`` would cut a group of degenerate modes (equal frequencies, e.g.
    the (1,2)/(2,1) pair of a square panel): the retained subspace would then be an arbitrary,
    solver-dependent part of the eigenspace and the design not reproducible.
    """
    n = model.n_dof if n_modes is None else _check_modes(n_modes, model.n_dof)
    if n < model.n_dof:
        omega, Phi = model.lowest_modes(n + 1)
        if abs(omega[n] - omega[n - 1]) <= DEGENERATE_RTOL * omega[n]:
            allowed = _admissible_counts(model.in_vacuo_modes[0], n)
            raise ValueError(f"{n} retained modes would split the degenerate modes {n} and {n + 1} "
                             f"({omega[n] / (2 * np.pi):.1f} Hz); retain {' or '.join(map(str, allowed))} instead")
    else:
        omega, Phi = model.in_vacuo_modes
    return np.asarray(omega[:n], dtype=float), np.asarray(Phi[:, :n], dtype=float)


def admissible_mode_count(model: PanelModel, n: int) -> int:
    """``n`` if retaining ``n`` modes keeps degenerate groups whole, else the next count that does."""
    omega = model.in_vacuo_modes[0]
    n = _check_modes(n, model.n_dof)
    if n == model.n_dof or abs(omega[n] - omega[n - 1]) > DEGENERATE_RTOL * omega[n]:
        return n
    return _admissible_counts(omega, n)[-1]


def _admissible_counts(omega: np.ndarray, n: int) -> list[int]:
    """Nearest mode counts below and above ``n`` that do not split a degenerate group."""
    split = np.abs(np.diff(omega)) <= DEGENERATE_RTOL * omega[1:]  # split[i]: modes i+1, i+2 equal
    ok = [k for k in range(1, len(omega) + 1) if k == len(omega) or not split[k - 1]]
    below = [k for k in ok if k < n]
    above = [k for k in ok if k > n]
    return ([below[-1]] if below else []) + ([above[0]] if above else [])


def modal_state_matrices(model: PanelModel, lam: float, E: np.ndarray,
                         Phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Modal ``(S_m, B_m)`` at ``lam`` for state ``z = [eta; eta']`` (2N, 2N), (2N, n_patches).

    Galerkin projection of the full equations on ``Phi`` (so aerodynamic added mass, if the
    theory has one, enters as ``Phi^T M(lam) Phi``).
    """
    M, C, K = model.matrices(lam)
    return second_order_to_state(Phi.T @ M @ Phi, Phi.T @ C @ Phi, Phi.T @ K @ Phi, Phi.T @ E)


def modal_projection(model: PanelModel, Phi: np.ndarray) -> np.ndarray:
    """``T = blkdiag(Phi^T M, Phi^T M)`` (2N, 2 n_dof): modal state ``z = T x`` of a nodal state ``x``."""
    N, n = Phi.shape[1], model.n_dof
    PtM = Phi.T @ model.M
    T = np.zeros((2 * N, 2 * n))
    T[:N, :n] = PtM
    T[N:, n:] = PtM
    return T


def weight_matrix(weighting: str, q: float, omega: np.ndarray) -> np.ndarray:
    """State weight ``Q`` (2N, 2N): ``identity`` -> ``q I``; ``energy`` -> ``q blkdiag(Omega^2, I)``."""
    N = len(omega)
    if weighting == "identity":
        return q * np.eye(2 * N)
    if weighting == "energy":
        return q * np.diag(np.concatenate([np.asarray(omega, float) ** 2, np.ones(N)]))
    raise ValueError(f"unknown weighting {weighting!r}; choose one of {', '.join(WEIGHTINGS)}")


def riccati_residual(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, X: np.ndarray) -> float:
    """Relative residual of ``A^T X + X A - X B R^-1 B^T X + Q = 0`` (Frobenius, term-normalized)."""
    BtX = B.T @ X
    terms = [A.T @ X, X @ A, BtX.T @ np.linalg.solve(R, BtX), Q]
    res = terms[0] + terms[1] - terms[2] + terms[3]
    scale = sum(np.linalg.norm(t) for t in terms)
    return float(np.linalg.norm(res) / scale) if scale > 0 else 0.0


def dare_residual(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, X: np.ndarray,
                  N: np.ndarray | None = None) -> float:
    """Relative residual of the DARE with cross weight ``N`` (Frobenius, term-normalized)::

        A^T X A - X - (A^T X B + N) (R + B^T X B)^-1 (B^T X A + N^T) + Q = 0
    """
    N = np.zeros(B.shape) if N is None else N
    L = A.T @ X @ B + N
    terms = [A.T @ X @ A, X, L @ np.linalg.solve(R + B.T @ X @ B, L.T), Q]
    res = terms[0] - terms[1] - terms[2] + terms[3]
    scale = sum(np.linalg.norm(t) for t in terms)
    return float(np.linalg.norm(res) / scale) if scale > 0 else 0.0


def sampled_cost(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray,
                 dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Exact ZOH discretization and sampled-data cost over one hold interval ``dt`` [s] (Van Loan).

    With ``xi = [z; u]``, ``F = [[A, B], [0, 0]]`` and ``W = blkdiag(Q, R)``, the one-step cost of the
    continuous integral with ``u`` held constant is ``xi_k^T W_d xi_k``,
    ``W_d = ∫_0^dt exp(F^T t) W exp(F t) dt``, read from one matrix exponential::

        expm([[-F^T, W], [0, F]] dt) = [[., E12], [0, E22]],   E22 = exp(F dt),   W_d = E22^T E12

    Returns ``(Ad, Bd, Q_d, R_d, N_d)``: ``Ad, Bd`` as :func:`~..analysis.statespace.discretize`,
    ``W_d = [[Q_d, N_d], [N_d^T, R_d]]`` (symmetrized).

    The exponential is taken in coordinates balanced by a diagonal power-of-two similarity
    ``F~ = D^-1 F D`` (LAPACK ``gebal`` via ``scipy.linalg.matrix_balance``; exact in floating point),
    ``W~ = D W D``, and mapped back (``exp(F dt) = D exp(F~ dt) D^-1``, ``W_d = D^-1 W~_d D^-1``):
    on the raw nodal state (entries from 1 to 1e12) the unbalanced Van Loan matrix loses ~3 digits
    in ``Ad`` (|mu| off by 2.5e-3); balanced it agrees with ``discretize`` to ~1e-11.
    """
    n, m = B.shape
    k = n + m
    F = np.zeros((k, k))
    F[:n, :n] = A
    F[:n, n:] = B
    _, (d, _) = sla.matrix_balance(F, permute=False, separate=True)
    Fb = F / d[:, None] * d[None, :]
    Wb = sla.block_diag(Q, R) * d[:, None] * d[None, :]
    H = np.zeros((2 * k, 2 * k))
    H[:k, :k] = -Fb.T
    H[:k, k:] = Wb
    H[k:, k:] = Fb
    E = sla.expm(H * dt)
    E22 = E[k:, k:]
    Wd = (E22.T @ E[:k, k:]) / d[:, None] / d[None, :]
    Wd = 0.5 * (Wd + Wd.T)
    Fd = E22 * d[:, None] / d[None, :]
    return Fd[:n, :n], Fd[:n, n:], Wd[:n, :n], Wd[n:, n:], Wd[:n, n:]


# ---------------------------------------------------------------------------------- the design


@dataclass(frozen=True)
class RiccatiProblem:
    """The matrices handed to the solver and its solution (design coordinates)."""

    A: np.ndarray  # (n_z, n_z) design-model state matrix at lambda_d
    B: np.ndarray  # (n_z, n_patches)
    Q: np.ndarray  # (n_z, n_z)
    R: np.ndarray  # (n_patches, n_patches)
    X: np.ndarray | None  # (n_z, n_z) Riccati solution, None when the solver raised
    # Sampled designs (DARE): A, B, Q, R are the discrete Ad, Bd, Q_d, R_d of :func:`sampled_cost`,
    # N the cross weight N_d; sample_time None for the continuous-time ARE.
    N: np.ndarray | None = None
    sample_time: float | None = None


@dataclass
class ControllerDesign:
    """One LQR design. Plain numpy in and out; check :attr:`error` (or call :meth:`require`) first.

    Control law on the free nodal state ``x = [W; W']`` (2 n_dof,), ordered as ``dof_labels``
    (W in m, rad or 1/m per DOF kind; W' the same per second)::

        u = -gain @ x        u: patch voltages [V] (n_patches,), columns of ``layout.E``

    ``gain`` (n_patches, 2 n_dof) is None when the design failed. ``modal_gain`` (n_patches, 2 N)
    acts on ``z = [eta; eta']`` of the ``modes`` retained modes ``Phi`` (n_dof, N).
    ``predicted_lambda_cr`` is the closed-loop stability boundary on the full model, filled by
    :func:`predict_boundary` / :func:`evaluate_design` (None: not computed, or stable up to
    ``lambda_scan_max``).

    ``sample_time`` [s]: None for a continuous-time design; otherwise the gain is a discrete-time
    (sampled-data, ZOH) design for a controller sampling every ``sample_time`` s, and
    ``design_poles`` are the continuous equivalents ``log(mu) / sample_time`` of the closed-loop
    multipliers ``mu`` of the discretized design model.
    """

    layout: ActuatorLayout
    lambda_design: float
    q: float
    r: float
    modes: int
    weighting: str
    method: str
    basis: str
    dof_labels: list[str]
    sample_time: float | None = None
    units: str = "si"  # units of the design state that Q = q I weights (see .scaling)
    gain: np.ndarray | None = None
    modal_gain: np.ndarray | None = None
    Phi: np.ndarray | None = None
    omega: np.ndarray | None = None
    riccati: RiccatiProblem | None = None
    riccati_residual: float = math.nan
    design_poles: np.ndarray | None = None  # closed-loop eigenvalues of the design model [1/s]
    error: str | None = None
    design_time_s: float = 0.0
    predicted_lambda_cr: float | None = None
    lambda_scan_max: float | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.error is None and self.gain is not None

    @property
    def v_max(self) -> float:
        return self.layout.v_max

    def require(self) -> ControllerDesign:
        """Return self, or raise :class:`LqrError` with the failure reason."""
        if not self.ok:
            raise LqrError(self.error or "design has no gain")
        return self

    def voltages(self, W: np.ndarray, Wdot: np.ndarray) -> np.ndarray:
        """Unsaturated command ``u = -gain [W; W']`` [V] for W, W' (n_dof,) or (n_dof, k)."""
        self.require()
        x = np.concatenate([np.asarray(W, float), np.asarray(Wdot, float)], axis=0)
        return -self.gain @ x

    def command(self, W: np.ndarray, Wdot: np.ndarray,
                v_max: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Saturated command: (u clipped to +-v_max [V], boolean mask of saturated patches)."""
        u = self.voltages(W, Wdot)
        vm = self.v_max if v_max is None else float(v_max)
        return np.clip(u, -vm, vm), np.abs(u) > vm

    @property
    def sampled(self) -> bool:
        """True for a discrete-time (sampled-data) design."""
        return self.sample_time is not None

    def summary(self) -> dict[str, Any]:
        """JSON-serializable description (for logs and the controller's latched design topic)."""
        return {
            "actuators": self.layout.name, "elements": [int(e) for e in self.layout.elements],
            "lambda_design": self.lambda_design, "q": self.q, "r": self.r, "modes": self.modes,
            "weighting": self.weighting, "method": self.method, "basis": self.basis,
            "sample_time": self.sample_time, "units": self.units,
            "v_max": self.v_max, "riccati_residual": _finite_or_none(self.riccati_residual),
            "predicted_lambda_cr": self.predicted_lambda_cr, "error": self.error,
            "design_time_s": self.design_time_s,
        }


def _check_modes(n_modes: Any, n_dof: int) -> int:
    if isinstance(n_modes, bool) or not isinstance(n_modes, (int, np.integer)) or not 1 <= n_modes <= n_dof:
        raise ValueError(f"retained modes must be an integer in 1..{n_dof} (the model's DOFs), got {n_modes!r}")
    return int(n_modes)


def _check_positive(v: Any, name: str, allow_zero: bool = False) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {v!r}") from None
    if not math.isfinite(f) or f < 0 or (f == 0 and not allow_zero):
        raise ValueError(f"{name} must be a finite number {'>=' if allow_zero else '>'} 0, got {v!r}")
    return f


def _check_sample_time(v: Any) -> float | None:
    """None or 0 -> None (continuous time); else a finite positive period [s]."""
    if v is None:
        return None
    f = _check_positive(v, "sample_time", allow_zero=True)
    return None if f == 0 else f


def design_lqr(model: PanelModel, actuators: Any = None, lambda_design: float = 0.0, q: float = 1.0,
               r: float = 1.0, n_modes: int | None = None, weighting: str = "identity",
               method: str = "scipy", basis: str = "modal",
               sample_time: float | None = None, units: str = "si") -> ControllerDesign:
    """Design an LQR gain for ``model`` at ``lambda_design``.

    ``actuators``: layout (``all``/``end``/``interior``/element numbers; default the config's);
    ``q``, ``r`` > 0 weights; ``n_modes`` retained modes (default all); ``weighting`` ``identity`` or
    ``energy``; ``method`` python-control's Riccati back end (``scipy`` — default, accurate here —
    or ``slycot``); ``basis`` ``modal`` (the design of DESIGN §1.6) or ``nodal`` (direct LQR on the
    raw nodal state with ``Q = q I``; ``n_modes`` and ``weighting`` do not apply).
    ``sample_time`` [s] (None or 0: continuous time): design a discrete-time LQR for a digital
    loop sampling every ``sample_time`` with a zero-order hold (exact ZOH model and sampled-data
    cost of :func:`sampled_cost`, python-control ``dlqr``); see the module docstring.
    ``units``: ``si`` (default) or ``nondimensional`` — the units of the design state that ``Q = q I``
    weights (:mod:`.scaling`); the returned gain always acts on the SI state.

    Invalid arguments raise ValueError. A Riccati failure does not raise: the returned design has
    ``error`` set to the reason and ``gain = None``.
    """
    import control

    t0 = time.perf_counter()
    layout = actuators if isinstance(actuators, ActuatorLayout) else actuator_layout(model, actuators)
    lam = _check_positive(lambda_design, "lambda_design", allow_zero=True)
    q = _check_positive(q, "q")
    r = _check_positive(r, "r")
    dt = _check_sample_time(sample_time)
    if weighting not in WEIGHTINGS:
        raise ValueError(f"unknown weighting {weighting!r}; choose one of {', '.join(WEIGHTINGS)}")
    if method not in METHODS:
        raise ValueError(f"unknown Riccati method {method!r}; choose one of {', '.join(METHODS)}")
    if basis not in BASES:
        raise ValueError(f"unknown design basis {basis!r}; choose one of {', '.join(BASES)}")
    if units not in UNITS:
        raise ValueError(f"unknown design units {units!r}; choose one of {', '.join(UNITS)}")
    m = layout.n_patches

    if basis == "modal":
        omega, Phi = modal_basis(model, n_modes)
        A, B = modal_state_matrices(model, lam, layout.E, Phi)
        Q = weight_matrix(weighting, q, omega)
        n_keep = Phi.shape[1]
    else:
        if n_modes not in (None, model.n_dof):
            raise ValueError("the nodal design uses the full model; n_modes does not apply")
        if weighting != "identity":
            raise ValueError("the nodal design supports only the identity weighting (Q = q I)")
        omega, Phi = None, None
        A, B = state_matrices(model, lam, layout.E)
        Q = q * np.eye(A.shape[0])
        n_keep = model.n_dof
    R = r * np.eye(m)
    # Design coordinates z_bar = T z, time tau = omega_t t (identity for SI units); see .scaling
    T, omega_t, v_u = state_scaling(model, units, basis, A.shape[0])
    if units != "si":
        A, B = scaled_system(A, B, T, omega_t, v_u)
    dt_d = None if dt is None else dt * omega_t  # the sample time in design time units

    design = ControllerDesign(layout=layout, lambda_design=lam, q=q, r=r, modes=n_keep, weighting=weighting,
                              method=method, basis=basis, dof_labels=list(model.labels), Phi=Phi, omega=omega,
                              sample_time=dt, units=units)
    if dt is None:
        solver, Ar, Br, Qr, Rr, Nr = "Riccati", A, B, Q, R, None
    else:
        solver = "discrete Riccati (DARE)"
        Ar, Br, Qr, Rr, Nr = sampled_cost(A, B, Q, R, dt_d)
    try:
        if dt is None:
            G, X, poles = control.lqr(A, B, Q, R, method=method)
        else:
            G, X, poles = control.dlqr(Ar, Br, Qr, Rr, Nr, method=method)
    except Exception as exc:  # the solver's reason is the report
        design.riccati = RiccatiProblem(Ar, Br, Qr, Rr, None, Nr, dt_d)
        reason = " ".join(str(exc).split()).rstrip(";.")
        design.error = f"{solver} solver ({method}) failed: {type(exc).__name__}: {reason}"
        design.error += _controllability_note(*_pbh_matrices(model, A, B, lam, layout, basis))
        design.design_time_s = time.perf_counter() - t0
        return design
    G = np.asarray(G, dtype=float)
    X = np.asarray(X, dtype=float)
    design.riccati = RiccatiProblem(Ar, Br, Qr, Rr, X, Nr, dt_d)
    problems = []
    if not (np.all(np.isfinite(G)) and np.all(np.isfinite(X))):
        problems.append("solution is not finite")
        design.design_poles = np.asarray(poles) if dt is None else _continuous_equivalent(np.asarray(poles), dt_d)
    else:
        if dt is None:
            design.riccati_residual = riccati_residual(A, B, Q, R, X)
            s = np.linalg.eigvals(A - B @ G)
        else:
            design.riccati_residual = dare_residual(Ar, Br, Qr, Rr, X, Nr)
            s = _continuous_equivalent(np.linalg.eigvals(Ar - Br @ G), dt_d)
        design.design_poles = np.asarray(poles) if dt is None else s
        if design.riccati_residual > RESIDUAL_TOL:
            problems.append(f"relative {solver} residual {design.riccati_residual:.2e} > {RESIDUAL_TOL:g}")
        Xs = 0.5 * (X + X.T)
        ev = np.linalg.eigvalsh(Xs)
        if ev.min() < -1e-8 * max(abs(ev).max(), 1e-300):
            problems.append(f"solution X is not positive semi-definite (eigenvalue {ev.min():.3e})")
        rel = s.real / np.maximum(np.abs(s), 1e-300)
        worst = int(np.argmax(rel))
        if not rel[worst] < -STABILIZING_TOL:  # also catches NaN
            what = "pole" if dt is None else f"pole (continuous equivalent log(mu)/dt, dt = {dt:g} s)"
            problems.append(f"solution does not stabilize the design model (closed-loop {what} "
                            f"{s[worst].real:.3e}{s[worst].imag:+.3e}j, Re/|s| = {rel[worst]:.2e})")
    if problems:
        design.error = f"{solver} solution ({method}) rejected: " + "; ".join(problems)
        design.error += _controllability_note(*_pbh_matrices(model, A, B, lam, layout, basis))
    else:
        G = v_u * G * T[None, :]  # u = -V_u G_bar z_bar = -(V_u G_bar T) z: volts from the SI design state
        design.modal_gain = G if basis == "modal" else None
        design.gain = G @ modal_projection(model, Phi) if basis == "modal" else G
    if design.design_poles is not None:
        design.design_poles = np.asarray(design.design_poles) * omega_t  # 1/tau -> 1/s
    design.design_time_s = time.perf_counter() - t0
    return design


def _continuous_equivalent(mu: np.ndarray, dt: float) -> np.ndarray:
    """``log(mu) / dt`` [1/s] of discrete multipliers (principal log: frequencies aliased to Nyquist).

    ``mu = 0`` (a deadbeat direction) maps to a very stable real value instead of -inf.
    """
    mu = np.asarray(mu, dtype=complex)
    tiny = np.abs(mu) < 1e-300
    return np.where(tiny, -745.0 / dt, np.log(np.where(tiny, 1.0, mu)) / dt)


def uncontrollable_marginal_modes(A: np.ndarray, B: np.ndarray, rel_tol: float = 1e-8) -> list[complex]:
    """Eigenvalues ``s`` of ``A`` with ``Re s >= -STABILIZING_TOL |s|`` that ``B`` cannot move (PBH test).

    Eigenvalues closer than ``1e-7 |s|`` are grouped; a group of multiplicity ``k`` whose left
    eigenvectors ``W`` give ``rank(W^H B) < k`` (singular values below ``rel_tol`` of the largest
    entry of the group's ``|W^H B|`` scale) has an uncontrollable direction. Such modes make
    ``(A, B)`` non-stabilizable, so no stabilizing Riccati solution exists. One entry per
    uncontrollable direction (Im s >= 0 listed).
    """
    s, WL = sla.eig(A, left=True, right=False)
    scale = np.linalg.norm(B) * max(np.linalg.norm(A), 1.0)
    out: list[complex] = []
    done = np.zeros(len(s), bool)
    for i in np.argsort(np.abs(s)):
        if done[i] or s[i].imag < 0:
            continue
        grp = np.flatnonzero(np.abs(s - s[i]) <= 1e-7 * max(abs(s[i]), 1e-300))
        done[grp] = True
        if s[i].real < -STABILIZING_TOL * abs(s[i]):
            continue
        W = WL[:, grp]
        W = W / np.linalg.norm(W, axis=0)
        sv = np.linalg.svd(W.conj().T @ B, compute_uv=False)
        sv = np.concatenate([sv, np.zeros(len(grp) - len(sv))]) if len(sv) < len(grp) else sv
        thresh = rel_tol * max(scale / max(np.linalg.norm(A), 1.0), 1e-300)
        out.extend([complex(s[i])] * int(np.sum(sv[: len(grp)] < thresh)))
    return out


def _pbh_matrices(model: PanelModel, A: np.ndarray, B: np.ndarray, lam: float, layout: ActuatorLayout,
                  basis: str) -> tuple[np.ndarray, np.ndarray]:
    """Design matrices in well-scaled (modal) coordinates for the controllability diagnosis."""
    if basis == "modal":
        return A, B
    return modal_state_matrices(model, lam, layout.E, model.in_vacuo_modes[1])  # nodal: same system, modal basis


def _controllability_note(A: np.ndarray, B: np.ndarray) -> str:
    """Why a Riccati problem may have no stabilizing solution: marginal modes no patch can move."""
    try:
        bad = uncontrollable_marginal_modes(A, B)
    except (np.linalg.LinAlgError, ValueError):  # diagnostics must not mask the original failure
        return ""
    if not bad:
        return ""
    f = sorted({round(abs(z.imag) / (2 * np.pi), 1) for z in bad})
    shown = ", ".join(f"{v:g}" for v in f[:10]) + (" ..." if len(f) > 10 else "")
    return (f". (A, B) is not stabilizable: {len(bad)} undamped mode direction(s) cannot be moved by these "
            f"patches (PBH test; frequencies [Hz] {shown})")


def _finite_or_none(v: float | None) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


# ---------------------------------------------------------------------------------- closed loop


def feedback_matrix(model: PanelModel, E: np.ndarray, G: np.ndarray, lam: float) -> np.ndarray:
    """Closed-loop state matrix ``S(lam) - B(lam) G`` of the full model with patch loads ``E`` (n_dof, m)
    and the nodal-state gain ``G`` (m, 2 n_dof) [1/s]: the one definition every caller uses."""
    if G.shape != (E.shape[1], 2 * model.n_dof):
        raise ValueError(f"gain has shape {G.shape}; expected ({E.shape[1]}, {2 * model.n_dof}) for this panel "
                         "and layout")
    S, B = state_matrices(model, lam, E)
    return S - B @ G


def sampled_feedback_transition(model: PanelModel, E: np.ndarray, G: np.ndarray, lam: float,
                                sample_time: float) -> np.ndarray:
    """One-sample transition ``Ad(lam) - Bd(lam) G`` of the sampled-data loop (ZOH every ``sample_time`` s)."""
    if G.shape != (E.shape[1], 2 * model.n_dof):
        raise ValueError(f"gain has shape {G.shape}; expected ({E.shape[1]}, {2 * model.n_dof}) for this panel "
                         "and layout")
    S, B = state_matrices(model, lam, E)
    Ad, Bd = discretize(S, B, sample_time)
    return Ad - Bd @ G


def closed_loop_matrix(model: PanelModel, design: ControllerDesign, lam: float) -> np.ndarray:
    """Full-model closed-loop state matrix ``S(lam) - B(lam) G`` (2 n_dof, 2 n_dof) [1/s]."""
    design.require()
    return feedback_matrix(model, design.layout.E, design.gain, lam)


def reduced_closed_loop_matrix(model: PanelModel, design: ControllerDesign, lam: float) -> np.ndarray:
    """Closed loop on the design's own reduced (modal) model ``S_m(lam) - B_m(lam) G_m`` (2N, 2N)."""
    design.require()
    if design.basis == "nodal":
        return closed_loop_matrix(model, design, lam)
    S, B = modal_state_matrices(model, lam, design.layout.E, design.Phi)
    return S - B @ design.modal_gain


def open_loop_matrix(model: PanelModel, lam: float) -> np.ndarray:
    return state_matrices(model, lam)[0]


def evaluation_sample_time(design: ControllerDesign | None, sample_time: float | None = None) -> float | None:
    """Sample time [s] a closed loop is evaluated at: ``sample_time`` None -> the design's own
    (None, i.e. continuous time, for a continuous design or the open loop); 0 -> continuous time;
    > 0 -> a sampled-data loop with that period (e.g. a continuous design run by a digital controller)."""
    if sample_time is None:
        return None if design is None else design.sample_time
    return _check_sample_time(sample_time)


def sampled_closed_loop_matrix(model: PanelModel, design: ControllerDesign | None, lam: float,
                               sample_time: float | None = None, *, reduced: bool = False) -> np.ndarray:
    """One-sample transition matrix of the sampled-data loop ``Ad(lam) - Bd(lam) G`` (dimensionless).

    ``(Ad, Bd)`` the exact ZOH discretization of the full model (``reduced=True``: of the design's
    modal model, with the modal gain) over ``sample_time`` [s] (default the design's own);
    ``design=None``: the open loop ``Ad(lam)``. The loop is stable iff every eigenvalue has ``|mu| < 1``.
    """
    dt = evaluation_sample_time(design, sample_time)
    if dt is None:
        raise ValueError("a sampled-data loop needs a sample_time > 0 (the design is continuous-time)")
    if design is None:
        S = open_loop_matrix(model, lam)
        return discretize(S, np.zeros((S.shape[0], 0)), dt)[0]
    design.require()
    if reduced and design.basis == "modal":
        S, B = modal_state_matrices(model, lam, design.layout.E, design.Phi)
        G = design.modal_gain
    else:
        return sampled_feedback_transition(model, design.layout.E, design.gain, lam, dt)
    Ad, Bd = discretize(S, B, dt)
    return Ad - Bd @ G


def spectral_radius(Phi_d: np.ndarray) -> float:
    """Largest ``|mu|`` over all eigenvalues of a transition matrix (dense: every mode is seen)."""
    return float(np.max(np.abs(np.linalg.eigvals(Phi_d))))


def sampled_stability_boundary(transition: Callable[[float], np.ndarray], sample_time: float, lam_guess: float, *,
                               lam_lo: float = 0.0, lam_max: float | None = None, rtol: float = 1e-8,
                               steps: int = 40, damping: str = "", flight: Callable[[float], object] | None = None,
                               parameter_name: str = "lambda",
                               progress: Callable[[float], None] | None = None,
                               tol: float = SAMPLED_GROWTH_TOL) -> StabilityBoundary | None:
    """Smallest lam >= lam_lo where the spectral radius of ``transition(lam)`` reaches 1 (sampled-data loop).

    The discrete counterpart of :func:`~..analysis.flutter.stability_boundary` (same scan and
    result): ``g(lam) = log rho(lam)`` (the largest growth per sample, ``= max Re(s) dt`` of the
    continuous equivalents ``s = log(mu)/dt``) from dense eigenvalues of every scan point, coarse
    scan with step ``lam_guess / steps`` up to ``lam_max`` (default ``4 lam_guess``), Brent's method
    on ``g = 0`` to ``rtol``. Growth up to ``SAMPLED_GROWTH_TOL`` per sample is round-off (undamped
    modes); when the loop sits at that level below the crossing, ``g = SAMPLED_GROWTH_TOL`` is solved.
    ``frequency_hz`` is ``|arg mu| / (2 pi dt)`` of the critical multiplier just past the crossing:
    the frequency as the sampled loop sees it (aliased into ``[0, 1/(2 dt)]``).
    """
    dt = float(sample_time)
    evals = 0

    def g(x: float) -> float:
        nonlocal evals
        evals += 1
        return math.log(spectral_radius(transition(x)))

    found = first_crossing(g, lam_guess, lam_lo=lam_lo, lam_max=lam_max, rtol=rtol, steps=steps,
                           tol=tol, progress=progress)
    if found is None:
        return None
    root, at_start = found
    mu = np.linalg.eigvals(transition(root + 1e-6 * max(root, lam_guess)))
    crit = mu[np.argmax(np.abs(mu))]
    fc = flight(root) if flight else None
    return StabilityBoundary(lam=root, frequency_hz=float(abs(np.angle(crit)) / (2 * np.pi * dt)), damping=damping,
                             q_pa=getattr(fc, "q", float("nan")), velocity_m_s=getattr(fc, "velocity", float("nan")),
                             parameter_name=parameter_name, evaluations=evals, unstable_at_start=at_start)


def default_scan(model: PanelModel, lam_max: float | None = None) -> tuple[float, float]:
    """(lam_guess, lam_max) for boundary scans: the two-mode coalescence estimate and 10x it.

    Raises SearchError (RigidBodyModesError for an unrestrained panel) when no scan can be scaled,
    or when ``lam_max`` is not a finite number > 0."""
    est = modal_aero_estimate(model)
    if lam_max is None:
        return est, SCAN_RANGE_FACTOR * est
    valid = isinstance(lam_max, (int, float)) and not isinstance(lam_max, bool) and math.isfinite(lam_max)
    if not (valid and lam_max > 0):
        raise SearchError(f"lam_max (upper end of the boundary scan) must be a finite number > 0, got {lam_max!r}")
    return est, float(lam_max)


def closed_loop_boundary(model: PanelModel, design: ControllerDesign | None, *, reduced: bool = False,
                         lam_guess: float | None = None, lam_max: float | None = None, steps: int = 40,
                         lam_lo: float = 0.0,
                         rtol: float = 1e-8,
                         progress: Callable[[float], None] | None = None,
                         sample_time: float | None = None,
                         growth_tol: float | None = None) -> StabilityBoundary | None:
    """Closed-loop stability boundary (exact, DESIGN §1.4) with the gain fixed.

    ``design=None`` gives the open loop. ``reduced=True`` evaluates the design model instead of
    the full one. Scans from 0 with step ``lam_guess / steps`` to ``lam_max`` (default 10x the
    two-mode estimate), then Brent to ``rtol``. Returns None when stable up to ``lam_max``; a
    boundary at ``lam_lo`` (default 0) means the closed loop is already unstable there (see
    :func:`restabilization_point` for where it becomes stable again).

    ``sample_time`` (see :func:`evaluation_sample_time`; default: the design's own, so a sampled
    design is evaluated as what it is): > 0 evaluates the **sampled-data loop** (ZOH every
    ``sample_time`` s), stable iff the spectral radius of ``Ad(lam) - Bd(lam) G`` is < 1, with
    :func:`sampled_stability_boundary` (dense eigenvalues, every mode seen); 0 forces the
    continuous loop ``S - B G``.

    ``growth_tol``: stability tolerance, the growth counted as round-off (default
    :data:`~..analysis.flutter.GROWTH_TOL` on ``max Re(s)/|s|``, :data:`SAMPLED_GROWTH_TOL` on ``log rho``
    of a sampled loop); a larger value ignores slow growth such as spillover of a truncated design.
    """
    guess, lmax = default_scan(model, lam_max)
    guess = guess if lam_guess is None else lam_guess
    dt = evaluation_sample_time(design, sample_time)
    if dt is not None:
        fn = lambda x: sampled_closed_loop_matrix(model, design, x, dt, reduced=reduced)  # noqa: E731
        desc = damping_description(model) if design is None else (
            f"{damping_description(model)} + LQR ({design.layout.name}, q={design.q:g}, "
            f"lambda_d={design.lambda_design:g}, {design.modes} modes{', reduced model' if reduced else ''}"
            f"{'' if design.sampled else ', continuous-time design'})")
        desc += f", sampled-data loop (ZOH every {dt:g} s)"
        return sampled_stability_boundary(fn, dt, guess, lam_lo=lam_lo, lam_max=lmax, rtol=rtol, steps=steps,
                                          damping=desc, flight=model.flight,
                                          parameter_name=model.aero.parameter_name, progress=progress,
                                          tol=SAMPLED_GROWTH_TOL if growth_tol is None else growth_tol)
    if design is None:
        fn = lambda x: open_loop_matrix(model, x)  # noqa: E731
        desc = damping_description(model)
    else:
        fn = ((lambda x: reduced_closed_loop_matrix(model, design, x)) if reduced
              else (lambda x: closed_loop_matrix(model, design, x)))
        desc = f"{damping_description(model)} + LQR ({design.layout.name}, q={design.q:g}, " \
               f"lambda_d={design.lambda_design:g}, {design.modes} modes{', reduced model' if reduced else ''})"
    return stability_boundary(fn, guess, lam_lo=lam_lo, lam_max=lmax, rtol=rtol, steps=steps, damping=desc,
                              flight=model.flight, parameter_name=model.aero.parameter_name, progress=progress,
                              tol=GROWTH_TOL if growth_tol is None else growth_tol)


def restabilization_point(model: PanelModel, design: ControllerDesign, *, reduced: bool = False,
                          lam_max: float | None = None, steps: int = 40, rtol: float = 1e-8,
                          sample_time: float | None = None) -> float | None:
    """For a closed loop already unstable at lambda = 0: the smallest lambda above which it is stable.

    Scans with the boundary's step and solves ``max Re(s)/|s| = 0`` (Brent) where it turns negative
    (sampled-data loop, ``sample_time`` as in :func:`closed_loop_boundary`: ``log rho = 0``).
    None if it never becomes stable up to ``lam_max``. The upper end of that stable interval is
    ``closed_loop_boundary(..., lam_lo=restabilization_point(...))``.
    """
    guess, lmax = default_scan(model, lam_max)
    scan = bounded_scan(0.0, lmax, guess / positive_steps(steps), what="restabilization scan")
    dt = evaluation_sample_time(design, sample_time)
    fn = ((lambda x: reduced_closed_loop_matrix(model, design, x)) if reduced
          else (lambda x: closed_loop_matrix(model, design, x)))

    def f(x: float) -> float:
        if dt is not None:
            return math.log(spectral_radius(sampled_closed_loop_matrix(model, design, x, dt, reduced=reduced)))
        return max_relative_growth(fn(x))

    tol = GROWTH_TOL if dt is None else SAMPLED_GROWTH_TOL
    x_prev, f_prev = 0.0, f(0.0)
    for x in scan.points():
        fx = f(x)
        if fx <= tol:
            if f_prev > 0 > fx:
                return float(so.brentq(f, x_prev, x, xtol=rtol * x, rtol=4 * np.finfo(float).eps))
            return float(x)
        x_prev, f_prev = x, fx
    return None


def closed_loop_grid_boundary(model: PanelModel, design: ControllerDesign | None, step: float, *,
                              reduced: bool = False, lam_max: float | None = None,
                              growth_tol: float | None = None) -> GridBoundary:
    """The closed loop's boundary by a fixed-step lambda grid (the reference paper's method, ``step`` = 40).

    Same stability test as :func:`closed_loop_boundary` (continuous loop, ``max Re(s)/|s| > growth_tol``,
    default :data:`~..analysis.flutter.GROWTH_TOL`) on the grid ``0, step, 2 step, ...`` up to ``lam_max``
    (default 10x the two-mode estimate); ``design=None`` is the open loop, ``reduced`` the design model.
    """
    _, lmax = default_scan(model, lam_max)
    if design is None:
        fn = lambda x: open_loop_matrix(model, x)  # noqa: E731
    else:
        fn = ((lambda x: reduced_closed_loop_matrix(model, design, x)) if reduced
              else (lambda x: closed_loop_matrix(model, design, x)))
    return grid_boundary(state_growth(fn), step, lmax, tol=GROWTH_TOL if growth_tol is None else growth_tol)


def predict_boundary(model: PanelModel, design: ControllerDesign, **kw: Any) -> StabilityBoundary | None:
    """Full-model closed-loop boundary; stores it in ``design.predicted_lambda_cr``.

    Keywords as :func:`closed_loop_boundary` (a sampled design: the sampled-data loop)."""
    b = closed_loop_boundary(model, design, **kw)
    design.predicted_lambda_cr = None if b is None else b.lam
    design.lambda_scan_max = default_scan(model, kw.get("lam_max"))[1]
    return b


def max_real_part(S: np.ndarray) -> float:
    """Largest real part of the eigenvalues of ``S`` [1/s]."""
    return float(np.max(np.linalg.eigvals(S).real))


def closed_loop_sweep(model: PanelModel, design: ControllerDesign | None, lams: Sequence[float],
                      metric: str = "mass") -> dict[str, np.ndarray]:
    """Versus lambda: orientation angle [deg] of the two lowest closed-loop modes, their frequencies
    [Hz] and damping ratios, and the largest real part [1/s] (``design=None``: open loop).

    Returns ``state_sweep``'s dict: ``lam``, ``angle_deg``, ``frequencies_hz`` (n, 2),
    ``damping_ratio`` (n, 2), ``max_real``.
    """
    weight = metric_weight(model, metric)
    if design is None:
        fn = lambda x: open_loop_matrix(model, x)  # noqa: E731
    else:
        fn = lambda x: closed_loop_matrix(model, design, x)  # noqa: E731
    return state_sweep(fn, lams, weight)


# ---------------------------------------------------------------------------------- impulse response


@dataclass(frozen=True)
class Impulse:
    """Impulsive transverse point force: ``impulse`` [N s] on the ``w`` DOF of the free node nearest
    the point at fractions (``x``, ``y``) of the panel's bounding box (x along the flow).

    The response starts from ``W(0+) = 0``, ``W'(0+) = M^-1 f`` with ``f`` the impulse on that DOF.
    Default: 0.01 N s at (a/4, b/4), which on the 4x4 square panel is a mesh node and excites
    both symmetric and antisymmetric modes (on the uncontrolled square panel at lambda = 0 the
    peak deflection over 50 ms is 0.099 mm, 3.9 % of the thickness). Voltages scale linearly with it.
    """

    impulse: float = 0.01
    x: float = 0.25
    y: float = 0.25

    def load(self, model: PanelModel) -> tuple[np.ndarray, str]:
        """(impulse vector (n_dof,) [N s], DOF label)."""
        if not (math.isfinite(self.impulse) and 0 <= self.x <= 1 and 0 <= self.y <= 1):
            raise ValueError(f"impulse needs a finite magnitude and x, y fractions in [0, 1], got {self}")
        nodes = model.mesh.nodes
        lo, hi = nodes.min(axis=0), nodes.max(axis=0)
        target = lo + np.array([self.x, self.y]) * (hi - lo)
        w = np.flatnonzero(model.translation_mask)
        d = np.linalg.norm(nodes[model.dof_node[w]] - target, axis=1)
        j = int(w[np.argmin(d)])
        f = np.zeros(model.n_dof)
        f[j] = self.impulse
        return f, model.labels[j]


@dataclass
class ImpulseResponse:
    """Closed-loop response to an :class:`Impulse` on the full model at ``lam``.

    ``t`` (n_t,) [s]; ``voltages`` (n_t, n_patches) [V], unsaturated ``-G x``; ``w_max`` (n_t,) the
    largest |w| over the nodes [m]; ``peak_voltage`` max |u| [V]; ``saturated`` iff
    ``peak_voltage > v_max``; ``decayed`` whether the mass-weighted state norm at the end is below
    its initial value.
    """

    t: np.ndarray
    voltages: np.ndarray
    w_max: np.ndarray
    peak_voltage: float
    peak_time: float
    v_max: float
    saturated: bool
    decayed: bool
    lam: float
    dof: str
    impulse: Impulse


def saturation_flag(peak_voltage: float, v_max: float) -> bool:
    """True when and only when the peak exceeds the limit (a peak equal to ``v_max`` is not saturated)."""
    return bool(peak_voltage > v_max)


def impulse_response(model: PanelModel, design: ControllerDesign, lam: float | None = None,
                     impulse: Impulse | None = None, dt: float = 2e-5, duration: float = 0.05,
                     sampled: bool = False) -> ImpulseResponse:
    """Impulse response of the full closed loop at ``lam`` (default ``design.lambda_design``).

    Exact discretization with :func:`~panel_flutter_ros.analysis.statespace.discretize`:
    ``sampled=False`` propagates the continuous closed loop ``x' = (S - B G) x`` exactly (its
    samples every ``dt``); ``sampled=True`` models a digital controller as the plant simulator
    does — zero-order hold on ``u = -G x[k]`` over each step, ``x[k+1] = (Ad - Bd G) x[k]``.
    ``dt`` [s], ``duration`` [s]. The peak voltage is taken over the samples (``dt`` default 20 us,
    fine enough to resolve the lowest ~50 modes of the 4x4 panel).
    """
    design.require()
    imp = Impulse() if impulse is None else impulse
    lam = design.lambda_design if lam is None else float(lam)
    if dt <= 0 or duration <= 0:
        raise ValueError("dt and duration must be > 0")
    f, label = imp.load(model)
    M, _, _ = model.matrices(lam)
    n = model.n_dof
    x = np.zeros(2 * n)
    x[n:] = np.linalg.solve(M, f)
    S, B = state_matrices(model, lam, design.layout.E)
    G = design.gain
    if sampled:
        Ad, Bd = discretize(S, B, dt)
        Phi_d = Ad - Bd @ G
    else:
        Phi_d, _ = discretize(S - B @ G, np.zeros((2 * n, 0)), dt)
    steps = max(1, round(duration / dt))
    X = np.empty((steps + 1, 2 * n))
    X[0] = x
    for k in range(steps):
        X[k + 1] = Phi_d @ X[k]
    U = -(X @ G.T)
    wmask = model.translation_mask
    w_max = np.abs(X[:, :n][:, wmask]).max(axis=1)
    peak_idx = np.unravel_index(np.argmax(np.abs(U)), U.shape)
    peak = float(np.abs(U[peak_idx]))
    Ms = model.M

    def energy_norm(xk: np.ndarray) -> float:
        return float(xk[n:] @ Ms @ xk[n:] + xk[:n] @ model.K @ xk[:n])

    t = np.arange(steps + 1) * dt
    return ImpulseResponse(t=t, voltages=U, w_max=w_max, peak_voltage=peak, peak_time=float(t[peak_idx[0]]),
                           v_max=design.v_max, saturated=saturation_flag(peak, design.v_max),
                           decayed=energy_norm(X[-1]) < energy_norm(X[0]), lam=lam, dof=label, impulse=imp)


def sampled_spectral_radius(model: PanelModel, design: ControllerDesign, dt: float,
                            lam: float | None = None) -> float:
    """Spectral radius of the sampled-data loop ``Ad - Bd G`` (ZOH on ``u = -G x[k]`` every ``dt`` [s]).

    A digital controller running at ``1/dt`` with the plant's zero-order hold is stable iff this
    is < 1 (at ``lam``, default ``lambda_d``) — for a continuous-time gain as for a sampled design
    (whose own ``sample_time`` should then be ``dt``).
    """
    design.require()
    lam = design.lambda_design if lam is None else float(lam)
    if not dt > 0:
        raise ValueError(f"dt must be > 0, got {dt!r}")
    return spectral_radius(sampled_closed_loop_matrix(model, design, lam, dt))


# ---------------------------------------------------------------------------------- evaluation


@dataclass
class DesignEvaluation:
    """Everything the control study reports about one design (JSON keys as in issue 4)."""

    design: ControllerDesign
    lambda_cr_open: float | None
    lambda_cr_closed: float | None = None
    frequency_closed_hz: float | None = None
    lambda_cr_closed_reduced: float | None = None
    max_real_at_design: float | None = None  # largest Re(s) of the full closed loop at lambda_d [1/s]
    # (sampled-data evaluation: of the continuous equivalents log(mu)/dt, i.e. log(rho)/dt)
    sample_time: float | None = None  # the evaluation's: None = continuous loop, else sampled-data loop [s]
    spectral_radius_at_design: float | None = None  # sampled-data evaluation only
    peak_voltage_v: float | None = None
    saturated: bool | None = None
    lambda_scan_max: float | None = None
    # When the full closed loop is unstable already at lambda = 0 (lambda_cr_closed == 0): the
    # interval [lo, hi] of lambda where it is stable (hi None: stable to the scan limit), or None
    # if it is never stable up to the scan limit.
    stable_window: tuple[float, float | None] | None = None
    timings_s: dict[str, float] = field(default_factory=dict)

    @property
    def error(self) -> str | None:
        return self.design.error

    @property
    def change_percent(self) -> float | None:
        if self.lambda_cr_closed is None or not self.lambda_cr_open:
            return None
        return 100.0 * (self.lambda_cr_closed / self.lambda_cr_open - 1.0)

    def to_json(self) -> dict[str, Any]:
        d = self.design
        return {
            "actuators": d.layout.name if d.layout.name != "explicit" else [int(e) for e in d.layout.elements],
            "elements": [int(e) for e in d.layout.elements],
            "lambda_design": d.lambda_design, "q": d.q, "r": d.r, "modes": d.modes,
            "weighting": d.weighting, "basis": d.basis, "method": d.method,
            "design_sample_time": d.sample_time, "evaluation_sample_time": self.sample_time,
            "lambda_cr_closed": self.lambda_cr_closed,
            "frequency_closed_hz": self.frequency_closed_hz,
            "lambda_cr_closed_reduced": self.lambda_cr_closed_reduced,
            "change_percent": self.change_percent,
            "max_real_at_design": self.max_real_at_design,
            "spectral_radius_at_design": self.spectral_radius_at_design,
            "peak_voltage_v": self.peak_voltage_v, "v_max": d.v_max, "saturated": self.saturated,
            "lambda_scan_max": self.lambda_scan_max,
            "stable_window": None if self.stable_window is None else list(self.stable_window),
            "riccati_residual": _finite_or_none(d.riccati_residual),
            "error": d.error,
            "timings_s": {k: round(v, 4) for k, v in self.timings_s.items()},
        }


def evaluate_design(model: PanelModel, design: ControllerDesign, lambda_cr_open: float | None, *,
                    impulse: Impulse | None = None, lam_max: float | None = None, steps: int = 40,
                    reduced: bool = True, dt: float = 2e-5, duration: float = 0.05,
                    sample_time: float | None = None) -> DesignEvaluation:
    """Closed-loop boundary (full and reduced model), max real part at lambda_d and impulse peak voltage.

    A failed design (``design.error``) is returned with every number None. ``sample_time`` as in
    :func:`closed_loop_boundary` (default: the design's own). For a sampled-data evaluation every
    number is of the sampled loop: boundaries from the spectral radius, ``max_real_at_design`` =
    ``log(rho)/dt``, and the impulse response with the ZOH command updated every ``sample_time``
    (``dt`` is then ignored; the peak over the samples is the exact peak of the held command).
    """
    ts = evaluation_sample_time(design, sample_time) if design.ok else None
    ev = DesignEvaluation(design=design, lambda_cr_open=lambda_cr_open, sample_time=ts)
    ev.timings_s["design"] = design.design_time_s
    if not design.ok:
        return ev
    _, ev.lambda_scan_max = default_scan(model, lam_max)
    skw = {"sample_time": 0.0 if ts is None else ts}
    t0 = time.perf_counter()
    b = predict_boundary(model, design, lam_max=lam_max, steps=steps, **skw)
    ev.timings_s["boundary_full"] = time.perf_counter() - t0
    if b is not None:
        ev.lambda_cr_closed, ev.frequency_closed_hz = b.lam, b.frequency_hz
        if b.lam == 0.0:
            lo = restabilization_point(model, design, lam_max=lam_max, steps=steps, **skw)
            if lo is not None:
                hi = closed_loop_boundary(model, design, lam_max=lam_max, steps=steps, lam_lo=lo * (1 + 1e-6), **skw)
                ev.stable_window = (lo, None if hi is None else hi.lam)
    if reduced:
        t0 = time.perf_counter()
        br = closed_loop_boundary(model, design, reduced=True, lam_max=lam_max, steps=steps, **skw)
        ev.timings_s["boundary_reduced"] = time.perf_counter() - t0
        ev.lambda_cr_closed_reduced = None if br is None else br.lam
    if ts is None:
        ev.max_real_at_design = max_real_part(closed_loop_matrix(model, design, design.lambda_design))
    else:
        rho = spectral_radius(sampled_closed_loop_matrix(model, design, design.lambda_design, ts))
        ev.spectral_radius_at_design = rho
        ev.max_real_at_design = math.log(rho) / ts
    t0 = time.perf_counter()
    if ts is None:
        resp = impulse_response(model, design, impulse=impulse, dt=dt, duration=duration)
    else:
        resp = impulse_response(model, design, impulse=impulse, dt=ts, duration=duration, sampled=True)
    ev.timings_s["impulse"] = time.perf_counter() - t0
    ev.peak_voltage_v, ev.saturated = resp.peak_voltage, resp.saturated
    return ev


__all__ = [
    "BASES",
    "METHODS",
    "SAMPLED_GROWTH_TOL",
    "WEIGHTINGS",
    "ControllerDesign",
    "DesignEvaluation",
    "Impulse",
    "ImpulseResponse",
    "LqrError",
    "RiccatiProblem",
    "admissible_mode_count",
    "closed_loop_boundary",
    "closed_loop_grid_boundary",
    "closed_loop_matrix",
    "closed_loop_sweep",
    "dare_residual",
    "design_lqr",
    "evaluate_design",
    "evaluation_sample_time",
    "feedback_matrix",
    "impulse_response",
    "max_real_part",
    "modal_basis",
    "modal_projection",
    "modal_state_matrices",
    "open_loop_stability_boundary",
    "predict_boundary",
    "reduced_closed_loop_matrix",
    "restabilization_point",
    "riccati_residual",
    "sampled_closed_loop_matrix",
    "sampled_cost",
    "sampled_feedback_transition",
    "sampled_spectral_radius",
    "sampled_stability_boundary",
    "saturation_flag",
    "spectral_radius",
    "uncontrollable_marginal_modes",
    "weight_matrix",
]
