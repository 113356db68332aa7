"""Output-feedback flutter suppression: steady-state Kalman filter + discrete LQR (LQG), with a loop delay.

The controller sees only the sensor channels (``model.sensors``: accelerometers, strain gauges...)
sampled every ``dt`` and drives the piezo patches with a zero-order hold.

**Design model** — the modal model of :mod:`.lqr` on the first ``N`` in-vacuo modes at the design
point ``lambda_d``, discretized exactly (ZOH) over ``dt``: ``z_{k+1} = A z_k + B u_k + w_k``. Its
sensor output follows the sensors' convention (:mod:`panel_flutter_ros.sim.sensors`: a sample at
``t_k`` sees the command held over the step that ends at ``t_k``)::

    y_k = C z_k + D u_held,k + v_k,   C = [C_d Phi, C_v Phi] + C_a Phi S_m[N:],  D = C_a Phi B_m[N:]

(``S_m``, ``B_m`` the continuous modal matrices: modal accelerations from the modal equations).

**Regulator** — the sampled-data LQR of :func:`~.lqr.design_lqr` (``sample_time = dt``, exact
ZOH cost), gain ``G`` on ``z``.

**Kalman filter** — steady state, current-estimator (measurement-update) form, from the DARE
``P = A P A^T - A P C^T (C P C^T + V)^-1 C P A^T + Q`` (``scipy.linalg.solve_discrete_are``, with
the same checks as the LQR: finite, symmetric PSD, relative residual, stable error dynamics)::

    z_k|k = z_k|k-1 + L (y_k - C z_k|k-1 - D u_held,k),   L = P C^T (C P C^T + V)^-1

Noise model: ``Q = sigma_t^2 B_f B_f^T + epsilon (tr/n) I`` — the turbulence load (``B_f`` the ZOH
input matrix of the modal turbulence load per Pa, ``sigma_t`` its RMS pressure [Pa]) plus a small
``model_noise`` share ``epsilon`` spread over every modal state (model error: the gain is fixed
while ``lambda`` changes); ``V = diag(sigma_y^2) + sigma_t^2 D_f D_f^T`` — sensor noise plus the
turbulence that reaches accelerometers directly. ``sigma_y`` is given per channel [SI] or as a
fraction of the channels' RMS response predicted by the design model at ``lambda_d`` (discrete
Lyapunov equation with the turbulence).

**Loop delay** of ``d`` samples (the command computed from ``y_k`` is applied from ``t_{k+d}``):
the optimal LQ law for a known input delay is the undelayed gain applied to the state predicted
``d`` samples ahead with the commands already issued (equivalently, LQR on the delay-augmented
state; e.g. Anderson & Moore, *Optimal Control*)::

    z_{k+d|k} = A^d z_k|k + sum_{j<d} A^(d-1-j) B u_{k-d+j},   u_k = -G z_{k+d|k}

:class:`LqgController` implements this recursion (``step(y_k) -> u_k``, saturating at ``v_max``
and propagating the saturated command). :func:`lqg_transition` builds the closed loop of the
**full** finite-element plant (every mode; exact ZOH) with this controller as one linear
transition matrix on ``[x; z_k|k-1; u_{k-1-d} .. u_{k-1}]``: stable iff its spectral radius is
below 1; :func:`lqg_boundary` finds where that fails, exactly (scan + Brent, as the sampled LQR).
Control spillover (patches exciting unmodelled modes) and observation spillover (sensors seeing
unmodelled modes) can be switched off one at a time (projections on the modelled modes) to show
what each costs.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import scipy.linalg as sla

from ..analysis.flutter import StabilityBoundary, first_crossing
from ..analysis.statespace import discretize, state_matrices
from ..model.panel import PanelModel
from ..model.sensors import SensorModel
from .delayed import StabilityRange, prediction_map
from .lqr import (
    SAMPLED_GROWTH_TOL,
    ControllerDesign,
    Impulse,
    LqrError,
    default_scan,
    design_lqr,
    modal_state_matrices,
    sampled_stability_boundary,
    spectral_radius,
)

RESIDUAL_TOL = 1e-5  # relative DARE residual above which a filter is rejected


class LqgError(LqrError):
    """An LQG design that failed (Kalman DARE or the underlying LQR); the message gives the reason."""


@dataclass(frozen=True)
class AntiAlias:
    """Analog Butterworth low-pass (``order``, cutoff ``cutoff_hz``) on each of ``n_channels`` channels.

    State space per channel from ``scipy.signal.butter(analog=True)``; the filtered channel is the
    filter output (no feedthrough), so with the filter in the loop the sample at ``t_k`` has no
    direct dependence on the held command.
    """

    cutoff_hz: float
    order: int
    n_channels: int

    def __post_init__(self) -> None:
        if not (math.isfinite(self.cutoff_hz) and self.cutoff_hz > 0):
            raise ValueError(f"anti-alias cutoff must be > 0 [Hz], got {self.cutoff_hz!r}")
        if isinstance(self.order, bool) or int(self.order) != self.order or not 1 <= self.order <= 8:
            raise ValueError(f"anti-alias order must be an integer in 1..8, got {self.order!r}")

    def single(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One channel's ``(A, B, C)``: a cascade of 2nd-order sections ``wc^2 / (s^2 + 2 z wc s + wc^2)``
        (``z = sin((2k - 1) pi / 2n)``, Butterworth) and, for odd orders, ``wc / (s + wc)``; each
        section's states are its output and output rate / wc, so every state is in channel units
        (a well-scaled realization, unlike the companion form)."""
        n, wc = int(self.order), 2 * np.pi * self.cutoff_hz
        blocks = []
        for k in range(1, n // 2 + 1):
            z = math.sin((2 * k - 1) * math.pi / (2 * n))
            blocks.append((np.array([[0.0, wc], [-wc, -2 * z * wc]]), np.array([0.0, wc]), np.array([1.0, 0.0])))
        if n % 2:
            blocks.append((np.array([[-wc]]), np.array([wc]), np.array([1.0])))
        A = np.zeros((n, n))
        B = np.zeros((n, 1))
        C = np.zeros((1, n))
        i = 0
        prev_out: np.ndarray | None = None  # row selecting the previous section's output
        for Ab, Bb, Cb in blocks:
            k = len(Bb)
            A[i : i + k, i : i + k] = Ab
            if prev_out is None:
                B[i : i + k, 0] = Bb
            else:
                A[i : i + k] += np.outer(Bb, prev_out)
            prev_out = np.zeros(n)
            prev_out[i : i + k] = Cb
            i += k
        C[0] = prev_out
        return A, B, C

    @property
    def n_states(self) -> int:
        return int(self.order) * self.n_channels

    def matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Block-diagonal ``(A_F, B_F, C_F)`` over the channels."""
        A, B, C = self.single()
        eye = np.eye(self.n_channels)
        return np.kron(eye, A), np.kron(eye, B), np.kron(eye, C)

    def augment(self, S: np.ndarray, B: np.ndarray, Cy: np.ndarray, Dy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Continuous ``[x; f]' = [[S, 0], [B_F Cy, A_F]] [x; f] + [[B], [B_F Dy]] w`` for channels ``Cy x + Dy w``."""
        AF, BF, _ = self.matrices()
        n, k = S.shape[0], self.n_states
        Sa = np.zeros((n + k, n + k))
        Sa[:n, :n] = S
        Sa[n:, :n] = BF @ Cy
        Sa[n:, n:] = AF
        return Sa, np.vstack([B, BF @ Dy])

    def output(self, n_total: int) -> np.ndarray:
        """Sampled channels ``[0, C_F]`` (l, n_total) of an augmented state."""
        _, _, CF = self.matrices()
        out = np.zeros((self.n_channels, n_total))
        out[:, n_total - self.n_states :] = CF
        return out


@dataclass
class LqgDesign:
    """A sampled-data LQG controller on sensor channels (see the module docstring).

    ``A, B`` (2N, 2N), (2N, m) modal ZOH model at ``lambda_d``; ``C, D`` (l, 2N), (l, m) its sensor
    output; ``G`` (m, 2N) the LQR gain; ``L`` (2N, l) the Kalman measurement-update gain; ``Q``,
    ``V`` the noise covariances; ``delay`` d [samples]; ``dt`` [s].
    """

    lqr: ControllerDesign
    sensors: SensorModel
    dt: float
    delay: int
    lambda_model: float  # flight condition of the filter's model
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    G: np.ndarray
    L: np.ndarray
    P: np.ndarray
    Q: np.ndarray
    V: np.ndarray
    noise_std: np.ndarray  # (l,) sensor noise assumed by the filter [SI]
    B_f: np.ndarray  # (2N, n_f) modal turbulence input per Pa (ZOH)
    F_d: np.ndarray  # (n_dof, n_f) turbulence loads per Pa
    turbulence_intensity: float
    antialias: AntiAlias | None = None
    residual: float = math.nan
    estimator_radius: float = math.nan  # spectral radius of the error dynamics (A - A L C)
    design_time_s: float = 0.0
    notes: list[str] = field(default_factory=list)

    @property
    def n_states(self) -> int:
        return self.A.shape[0]

    @property
    def v_max(self) -> float:
        return self.lqr.v_max

    @property
    def lambda_design(self) -> float:
        return self.lqr.lambda_design

    def summary(self) -> dict[str, Any]:
        s = self.lqr.summary()
        s.update({"controller": "lqg", "sensors": self.sensors.layout.name, "channels": self.sensors.channel_names,
                  "delay_samples": self.delay, "kalman_residual": self.residual,
                  "estimator_spectral_radius": self.estimator_radius,
                  "noise_std": [float(v) for v in self.noise_std],
                  "turbulence_intensity": self.turbulence_intensity, "design_time_s": self.design_time_s})
        return s


def modal_sensor_output(model: PanelModel, sensors: SensorModel, lam: float, E: np.ndarray, Phi: np.ndarray,
                        F: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(C, D_u, D_f)`` of the modal model at ``lam``: channels from ``z = [eta; eta']`` and held inputs."""
    N = Phi.shape[1]
    F = np.zeros((model.n_dof, 0)) if F is None else F
    Sm, Bm = modal_state_matrices(model, lam, np.hstack([E, F]), Phi)
    Cd, Cv, Ca = sensors.C_d @ Phi, sensors.C_v @ Phi, sensors.C_a @ Phi
    C = np.hstack([Cd, Cv]) + Ca @ Sm[N:]
    Dall = Ca @ Bm[N:]
    m = E.shape[1]
    return C, Dall[:, :m], Dall[:, m:]


def _check_delay(delay: Any) -> int:
    if isinstance(delay, bool) or not isinstance(delay, (int, np.integer)) or delay < 0:
        raise ValueError(f"delay must be a whole number of samples >= 0, got {delay!r}")
    return int(delay)


def design_lqg(model: PanelModel, sensors: SensorModel, *, sample_time: float = 5e-4, delay: int = 0,
               lqr: ControllerDesign | None = None, turbulence_loads: np.ndarray | None = None,
               turbulence_intensity: float = 5.0, noise_std: np.ndarray | None = None, noise_fraction: float = 0.05,
               model_noise: float = 1e-3, lambda_model: float | None = None,
               antialias_hz: float | None = None, antialias_order: int = 2, **lqr_kw: Any) -> LqgDesign:
    """Design an LQG controller for ``sensors`` on ``model``.

    ``lqr``: a sampled modal design with ``sample_time`` (default: :func:`~.lqr.design_lqr` with
    ``lqr_kw``, e.g. ``actuators``, ``lambda_design``, ``q``, ``n_modes``). ``turbulence_loads``
    F_d (n_dof, n_f) per Pa RMS (the plant's disturbance matrix; default: none, only
    ``model_noise``), ``turbulence_intensity`` [Pa]. Sensor noise: ``noise_std`` (l,) [SI] or
    ``noise_fraction`` of the predicted RMS response at ``lambda_d``. ``model_noise`` (> 0): share
    of the process noise spread over every modal state. Raises :class:`LqgError` when a Riccati
    solution fails or is rejected.
    """
    t0 = time.perf_counter()
    d = _check_delay(delay)
    dt = float(sample_time)
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"sample_time must be > 0 [s], got {sample_time!r}")
    if not model_noise > 0:
        raise ValueError(f"model_noise must be > 0 (the filter must correct every modal state), got {model_noise}")
    if lqr is None:
        lqr = design_lqr(model, sample_time=dt, **lqr_kw)
    elif lqr_kw:
        raise ValueError(f"give either an LQR design or its arguments, not both ({', '.join(lqr_kw)})")
    if not lqr.ok:
        raise LqgError(f"LQR design failed: {lqr.error}")
    if lqr.basis != "modal" or lqr.sample_time is None or not math.isclose(lqr.sample_time, dt):
        raise ValueError(f"the LQG needs a sampled modal LQR with sample_time = {dt:g} s")
    if sensors.n_dof != model.n_dof:
        raise ValueError("the sensor model belongs to a different panel model (DOF count differs)")
    Phi, E = lqr.Phi, lqr.layout.E
    lam = lqr.lambda_design if lambda_model is None else float(lambda_model)
    F = np.zeros((model.n_dof, 0)) if turbulence_loads is None else np.asarray(turbulence_loads, float)
    Sm, Bm = modal_state_matrices(model, lam, np.hstack([E, F]), Phi)
    m = E.shape[1]
    C, Du, Df = modal_sensor_output(model, sensors, lam, E, Phi, F)
    sig_t = float(turbulence_intensity)
    if noise_std is None:
        if not noise_fraction > 0:
            raise ValueError("give noise_std per channel or a noise_fraction > 0")
        # relative to the channels' response to the turbulence alone (before any anti-alias filter;
        # the model-error share must not scale V with it)
        A0, B0 = discretize(Sm, Bm, dt)
        Bf0 = B0[:, m:]
        Q0 = sig_t**2 * (Bf0 @ Bf0.T) if F.shape[1] else B0[:, :m] @ B0[:, :m].T
        sig_y = noise_fraction * predicted_rms(A0, C, Q0, Df, sig_t)
    aa = None if antialias_hz is None else AntiAlias(antialias_hz, antialias_order, sensors.n_channels)
    if aa is not None:  # filter states driven by the continuous channels; the samples are the filter outputs
        Sm, Bm = aa.augment(Sm, Bm, C, np.hstack([Du, Df]))
        C, Du, Df = aa.output(Sm.shape[0]), np.zeros_like(Du), np.zeros_like(Df)
    Ad, Bd_all = discretize(Sm, Bm, dt)
    Bd, Bf = Bd_all[:, :m], Bd_all[:, m:]
    Qt = sig_t**2 * (Bf @ Bf.T)
    nz = Ad.shape[0]
    # model-error share over every modal state, scaled by the turbulence term (or by B B^T without it)
    ref = np.trace(Qt) if np.trace(Qt) > 0 else np.trace(Bd @ Bd.T)
    n_modal = 2 * Phi.shape[1]  # the filter's own states are known exactly: no model-error noise there
    Q = Qt + model_noise * ref / n_modal * sla.block_diag(np.eye(n_modal), np.zeros((nz - n_modal, nz - n_modal)))
    if noise_std is not None:
        sig_y = np.broadcast_to(np.asarray(noise_std, float), (sensors.n_channels,)).copy()
        if np.any(sig_y <= 0) or not np.all(np.isfinite(sig_y)):
            raise ValueError("noise_std must be finite and > 0 per channel (a noiseless channel makes V singular)")
    if np.any(sig_y <= 0):
        raise LqgError("a channel's predicted response is zero: give noise_std explicitly")
    V = np.diag(sig_y**2) + sig_t**2 * (Df @ Df.T)
    try:
        P = sla.solve_discrete_are(Ad.T, C.T, Q, V)
    except (np.linalg.LinAlgError, ValueError) as exc:
        # the Schur reordering of the symplectic pencil fails on some of these widely scaled problems (seen
        # at isolated lambdas of a schedule: modal states and filter states decades apart); diagonally
        # scaled coordinates solve them (the residual check below still applies)
        try:
            P = _scaled_filter_dare(Ad, C, Q, V)
        except (np.linalg.LinAlgError, ValueError):
            raise LqgError(f"Kalman DARE failed: {type(exc).__name__}: {' '.join(str(exc).split())}") from None
    P = 0.5 * (P + P.T)
    S = C @ P @ C.T + V
    Lc = np.linalg.solve(S, C @ P).T  # P C^T S^-1
    res = _dare_filter_residual(Ad, C, Q, V, P)
    problems = []
    if not np.all(np.isfinite(P)):
        problems.append("solution is not finite")
    if res > RESIDUAL_TOL:
        problems.append(f"relative residual {res:.2e} > {RESIDUAL_TOL:g}")
    ev = np.linalg.eigvalsh(P)
    if ev.min() < -1e-8 * max(abs(ev).max(), 1e-300):
        problems.append(f"covariance not positive semi-definite (eigenvalue {ev.min():.3e})")
    rho = spectral_radius(Ad - Ad @ Lc @ C)
    if not rho < 1:
        problems.append(f"error dynamics not stable (spectral radius {rho:.6f})")
    if problems:
        raise LqgError("Kalman DARE solution rejected: " + "; ".join(problems))
    G = lqr.modal_gain if aa is None else np.hstack([lqr.modal_gain, np.zeros((m, aa.n_states))])
    return LqgDesign(lqr=lqr, sensors=sensors, dt=dt, delay=d, lambda_model=lam, A=Ad, B=Bd, C=C, D=Du,
                     G=G, L=Lc, antialias=aa, P=P, Q=Q, V=V, noise_std=sig_y, B_f=Bf, F_d=F,
                     turbulence_intensity=sig_t, residual=res, estimator_radius=rho,
                     design_time_s=time.perf_counter() - t0)


def _scaled_filter_dare(A: np.ndarray, C: np.ndarray, Q: np.ndarray, V: np.ndarray) -> np.ndarray:
    """The filter DARE in coordinates scaled by ``D = diag(Q)^1/2`` (``z = D z~``), mapped back: the same
    solution, for problems whose state scales differ by many decades."""
    D = np.sqrt(np.maximum(np.diag(Q), np.finfo(float).tiny))
    Di = 1.0 / D
    Ps = sla.solve_discrete_are((Di[:, None] * A * D[None, :]).T, (C * D[None, :]).T, Di[:, None] * Q * Di[None, :], V)
    return D[:, None] * Ps * D[None, :]


def predicted_rms(A: np.ndarray, C: np.ndarray, Q: np.ndarray, Df: np.ndarray, sigma_t: float) -> np.ndarray:
    """Stationary RMS (l,) of ``y = C z + D_f d`` for ``z+ = A z + w``, ``cov w = Q`` (discrete Lyapunov)."""
    if spectral_radius(A) >= 1:
        raise ValueError("the design model is unstable at lambda_d: give noise_std explicitly")
    X = sla.solve_discrete_lyapunov(A, Q)
    var = np.einsum("ij,jk,ik->i", C, X, C) + sigma_t**2 * np.einsum("ij,ij->i", Df, Df)
    return np.sqrt(np.maximum(var, 0.0))


def _dare_filter_residual(A: np.ndarray, C: np.ndarray, Q: np.ndarray, V: np.ndarray, P: np.ndarray) -> float:
    APC = A @ P @ C.T
    terms = [A @ P @ A.T, P, APC @ np.linalg.solve(C @ P @ C.T + V, APC.T), Q]
    r = terms[0] - terms[1] - terms[2] + terms[3]
    scale = sum(np.linalg.norm(t) for t in terms)
    return float(np.linalg.norm(r) / scale) if scale > 0 else 0.0


class LqgController:
    """The running controller: ``step(y_k) -> u_k`` [V] once per sample (see the module docstring).

    ``y_k`` (l,) the sensor channels at ``t_k`` [SI], sampled with the command held before ``t_k``;
    ``u_k`` (m,) the saturated patch voltages, applied by the plant from ``t_{k+d}``. The controller
    keeps the commands in flight itself, so it must be stepped once per sample, in order
    (:meth:`reset` after a gap). Non-finite or wrongly sized input raises ValueError (state unchanged).
    """

    def __init__(self, design: LqgDesign):
        self.design = design
        self.v_max = design.v_max  # saturation [V] (a node may set a lower limit)
        self.saturations = 0
        self.steps = 0
        self._P = prediction_map(design.A, design.B, design.delay)  # z_{k+d} from [z_k|k; u_{k-1}..u_{k-d}]
        self.reset()

    def reset(self) -> None:
        """Zero estimate and zero commands in flight."""
        d = self.design
        self.z = np.zeros(d.n_states)  # prior estimate z_k|k-1
        self.z_post = np.zeros(d.n_states)
        self._U = [np.zeros(d.B.shape[1]) for _ in range(d.delay + 1)]  # u_{k-1-d} .. u_{k-1}

    def set_design(self, design: LqgDesign) -> None:
        """Continue with another design of the same structure (a filter scheduled on lambda): the estimate
        and the commands in flight are kept — the modal coordinates, channels and delay are the same."""
        old = self.design
        if (design.n_states != old.n_states or design.B.shape != old.B.shape or design.C.shape != old.C.shape
                or design.delay != old.delay):
            raise ValueError("set_design needs a design of the same structure (states, patches, channels, delay)")
        if design is old:
            return
        self.design = design
        self._P = prediction_map(design.A, design.B, design.delay)

    def step(self, y: np.ndarray) -> np.ndarray:
        d = self.design
        y = np.asarray(y, dtype=float)
        if y.shape != (d.C.shape[0],):
            raise ValueError(f"sensor sample must have shape ({d.C.shape[0]},), got {y.shape}")
        if not np.isfinite(y).all():
            raise ValueError("sensor sample contains NaN or inf")
        U = self._U
        zc = self.z + d.L @ (y - d.C @ self.z - d.D @ U[0])
        zp = self._P @ np.concatenate([zc, *U[:0:-1]]) if d.delay else zc
        u = -d.G @ zp
        vm = self.v_max
        if np.any(np.abs(u) > vm):
            self.saturations += 1
            u = np.clip(u, -vm, vm)
        applied = U[1] if d.delay else u
        self.z = d.A @ zc + d.B @ applied
        self.z_post = zc
        self._U = [*U[1:], u]
        self.steps += 1
        return u


# --------------------------------------------------------------------------------------- closed loop


def lqg_transition(model: PanelModel, design: LqgDesign, lam: float, *, control_spillover: bool = True,
                   observation_spillover: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """One-sample transition of the full FE plant with the LQG, and the command map.

    Closed-loop state ``xi_k = [x_k; z_k|k-1; u_{k-1-d}; ...; u_{k-1}]`` (2 n_dof + 2N + (d+1) m;
    with an anti-alias filter ``x`` and ``z`` carry its states too);
    returns ``T`` with ``xi_{k+1} = T xi_k`` and ``Gu`` with ``u_k = Gu xi_k`` (unsaturated).
    ``control_spillover=False`` keeps only the patch loads' part on the modelled modes
    (``M Phi Phi^T E``); ``observation_spillover=False`` lets the sensors see only the modelled
    modes: every channel row ``c`` becomes ``c Phi Phi^T M`` (the measured field's content in the
    modelled modes; for accelerometers applied to the true ``W''``).
    """
    d = design
    E = d.lqr.layout.E
    Phi = d.lqr.Phi
    M, Cmat, K = model.matrices(lam)
    E_plant = E if control_spillover else model.M @ Phi @ (Phi.T @ E)
    S, Bp = state_matrices(model, lam, E_plant)
    sensors = d.sensors
    if not observation_spillover:  # the measured fields restricted to their content in the modelled modes
        sensors = replace(sensors, rows=sensors.rows @ Phi @ (Phi.T @ model.M))
    Cy, Dy = sensors.state_output(M, Cmat, K, E_plant)
    if d.antialias is not None:  # the plant's channels pass the same analog filter
        Sa, Ba = d.antialias.augment(S, Bp, Cy, Dy)
        Af, Bf = discretize(Sa, Ba, d.dt)
        Cy, Dy = d.antialias.output(Sa.shape[0]), np.zeros_like(Dy)
    else:
        Af, Bf = discretize(S, Bp, d.dt)
    nx, nz, m, dl = Af.shape[0], d.n_states, E.shape[1], d.delay
    N = nx + nz + (dl + 1) * m
    X = np.zeros((nx, N))
    X[:, :nx] = np.eye(nx)
    Z = np.zeros((nz, N))
    Z[:, nx : nx + nz] = np.eye(nz)

    def Ub(j: int) -> np.ndarray:
        out = np.zeros((m, N))
        out[:, nx + nz + j * m : nx + nz + (j + 1) * m] = np.eye(m)
        return out

    y = Cy @ X + Dy @ Ub(0)
    zc = Z + d.L @ (y - d.C @ Z - d.D @ Ub(0))
    zp = prediction_map(d.A, d.B, dl) @ np.vstack([zc, *(Ub(j) for j in range(dl, 0, -1))]) if dl else zc
    u = -d.G @ zp
    applied = Ub(1) if dl else u
    rows = [Af @ X + Bf @ applied, d.A @ zc + d.B @ applied]
    rows += [Ub(j + 1) for j in range(dl)]
    rows.append(u)
    return np.vstack(rows), u


def _design_at(design: LqgDesign | Callable[[float], LqgDesign], lam: float) -> LqgDesign:
    return design(lam) if callable(design) else design


def lqg_transition_at(model: PanelModel, design: LqgDesign | Callable[[float], LqgDesign], lam: float,
                      **kw: Any) -> np.ndarray:
    """:func:`lqg_transition` of a fixed design, or of ``design(lam)`` for a scheduled one."""
    return lqg_transition(model, _design_at(design, lam), lam, **kw)[0]


def lqg_boundary(model: PanelModel, design: LqgDesign | Callable[[float], LqgDesign], *,
                 lam_lo: float = 0.0, lam_max: float | None = None, steps: int = 40, rtol: float = 1e-8,
                 control_spillover: bool = True, observation_spillover: bool = True,
                 progress: Callable[[float], None] | None = None) -> StabilityBoundary | None:
    """Smallest ``lambda >= lam_lo`` where the full plant + LQG loop loses stability (spectral radius reaches 1).

    ``design`` a fixed :class:`LqgDesign` or a callable ``lam -> LqgDesign`` (a filter scheduled on
    the measured lambda). Scan with step (two-mode estimate)/``steps`` up to ``lam_max`` (default
    10x that estimate), Brent to ``rtol``; None if stable up to ``lam_max``; ``unstable_at_start``
    when already unstable at ``lam_lo`` (see :func:`lqg_stable_window`).
    """
    guess, lmax = default_scan(model, lam_max)
    d0 = _design_at(design, max(lam_lo, 0.0))
    desc = (f"LQG ({d0.sensors.layout.name}, {d0.lqr.layout.name}, q={d0.lqr.q:g}, "
            f"lambda_d={d0.lambda_design:g}, {d0.lqr.modes} modes, delay {d0.delay}, "
            f"{'filter scheduled on lambda' if callable(design) else f'filter at lambda {d0.lambda_model:g}'})"
            f"{'' if control_spillover else ', no control spillover'}"
            f"{'' if observation_spillover else ', no observation spillover'}")
    kw = {"control_spillover": control_spillover, "observation_spillover": observation_spillover}
    return sampled_stability_boundary(lambda x: lqg_transition_at(model, design, x, **kw), d0.dt, guess,
                                      lam_lo=lam_lo, lam_max=lmax, rtol=rtol, steps=steps, damping=desc,
                                      flight=model.flight, parameter_name=model.aero.parameter_name,
                                      progress=progress)


def lqg_stable_window(model: PanelModel, design: LqgDesign | Callable[[float], LqgDesign], *,
                      lam_max: float | None = None, steps: int = 40, rtol: float = 1e-8,
                      **kw: Any) -> StabilityRange:
    """The first interval of lambda where the full plant + LQG loop is stable (as
    :func:`~.delayed.delayed_stability_range`): the boundary when stable from lambda = 0, else the
    restabilization point (:func:`~..analysis.flutter.first_crossing` on ``-log rho``) and the
    boundary from there. Marginal multipliers (``log rho`` within ``SAMPLED_GROWTH_TOL``: undamped
    modes no patch moves) count as stable, as for the LQR.
    """
    guess, lmax = default_scan(model, lam_max)
    b = lqg_boundary(model, design, lam_max=lmax, steps=steps, rtol=rtol, **kw)
    if b is None:
        return StabilityRange(0.0, None, lmax)
    if not b.unstable_at_start:
        return StabilityRange(0.0, b.lam, lmax, b)

    def stability(x: float) -> float:  # > 0 where stable
        return -math.log(spectral_radius(lqg_transition_at(model, design, x, **kw)))

    found = first_crossing(stability, guess, lam_max=lmax, rtol=rtol, steps=steps, tol=SAMPLED_GROWTH_TOL)
    if found is None:
        return StabilityRange(None, None, lmax)
    lo = found[0]
    b = lqg_boundary(model, design, lam_lo=lo * (1 + 1e-4) + 1e-9, lam_max=lmax, steps=steps, rtol=rtol, **kw)
    return StabilityRange(lo, None if b is None else b.lam, lmax, b)


@dataclass
class LqgImpulseResponse:
    """Impulse response of the full plant with the LQG at ``lam``: commands (k, m) [V], their peak, w peak [m]."""

    t: np.ndarray
    voltages: np.ndarray
    peak_voltage: float
    saturated: bool
    w_max: np.ndarray
    lam: float


def lqg_impulse_response(model: PanelModel, design: LqgDesign, lam: float | None = None,
                         impulse: Impulse | None = None, duration: float = 0.05) -> LqgImpulseResponse:
    """Linear (unsaturated) closed-loop response to an :class:`~.lqr.Impulse` (the LQR study's voltage scale).

    The impulse gives ``W'(0+) = M^-1 f``; the filter starts from zero (it does not know about
    the impulse). Peak over the samples of the held command.
    """
    lam = design.lambda_design if lam is None else float(lam)
    imp = Impulse() if impulse is None else impulse
    f, _ = imp.load(model)
    T, Gu = lqg_transition(model, design, lam)
    n = model.n_dof
    xi = np.zeros(T.shape[0])
    M = model.matrices(lam)[0]
    xi[n : 2 * n] = np.linalg.solve(M, f)
    steps = max(1, round(duration / design.dt))
    U = np.empty((steps, Gu.shape[0]))
    wmax = np.empty(steps)
    wmask = model.translation_mask
    for k in range(steps):
        U[k] = Gu @ xi
        wmax[k] = np.abs(xi[:n][wmask]).max()
        xi = T @ xi
    peak = float(np.abs(U).max())
    return LqgImpulseResponse(np.arange(steps) * design.dt, U, peak, peak > design.v_max, wmax, lam)


__all__ = ["AntiAlias", "LqgController", "LqgDesign", "LqgError", "LqgImpulseResponse", "design_lqg", "lqg_boundary",
           "lqg_impulse_response", "lqg_stable_window", "lqg_transition", "lqg_transition_at", "modal_sensor_output",
           "predicted_rms"]
