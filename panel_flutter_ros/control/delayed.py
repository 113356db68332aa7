"""Delay-aware sampled-data LQR: a controller slower than the plant and late by whole periods.

Timing (what the plant implements; all times are simulation time)
-----------------------------------------------------------------
* The plant publishes its state every ``Ts`` (``state_period``, 0.5 ms = 1/publish_rate) at
  stamps ``t = j Ts`` and keeps integrating at its own internal step.
* The controller runs every ``N`` states (``controller_period_samples``): period ``Tc = N Ts``.
  Its samples are the states whose stamp is a multiple of ``Tc`` (phase anchored at t = 0):
  ``t_k = k Tc``; states in between are not used.
* **Command slot.** The command ``u_k`` computed from the state stamped ``t_k`` is applied by the
  plant over ``[t_k + d Tc, t_k + (d + 1) Tc)`` (``d = delay_samples``, whole controller periods)
  and held (zero-order hold) until the next slot starts. So ``d Tc`` is the **latency budget**:
  the command must reach the plant at most ``d Tc`` after the state's stamp (simulation time).
  ``d = 0`` is the lock-step loop (the command answering ``x_k`` acts from ``t_k``: only possible
  when the plant waits for it), the loop every existing design assumes.
* **A late command** (arrival after its slot start) misses its slot: at every slot start the plant
  applies the newest command (by slot) that has arrived and whose slot has begun, so the previous
  one is held over the missed slot and a late command is used in the next slot only if that
  slot's own command is late too. A command answering a state that is not a controller sample, or
  arriving before the stamp it answers (a stamp from the future), is rejected. Commands are aged by
  their arrival time: one held longer than the plant's command timeout is replaced by 0 V.
  :class:`CommandSchedule` is this rule, ROS-free; the loop simulation here uses it.

Model and design
----------------
Over one controller period the plant is exactly ``x_{k+1} = Ad x_k + Bd v_k`` (ZOH over ``Tc`` of
the full or the modal model), with ``v_k = u_{k-d}`` the command applied in that period. The
augmented state ``z_k = [x_k; u_{k-1}; ...; u_{k-d}]`` (the commands in flight) gives a delay-free
system ``z_{k+1} = Az z_k + Bz u_k`` (:func:`delay_augmented`). The design is the discrete LQR of
that system with the **exact sampled-data cost** of :func:`~.lqr.sampled_cost` counted for the
interval in which each command acts: ``[x_{k+d}; u_k]^T W_d [x_{k+d}; u_k]`` with
``x_{k+d} = P z_k`` (:func:`prediction_map`). Summed over k this is the continuous cost
``∫ (z^T Q z + u^T R u) dt`` from ``t_d`` on (the part before ``t_d`` does not depend on any
command still to be chosen), so the weights keep their meaning for every ``d`` and ``N``, and
``d = 0`` is exactly :func:`~.lqr.design_lqr` with ``sample_time = Tc``. The optimum is the
delay-free gain acting on the predicted state, ``K_z = K_0 P`` (a test checks it); the DARE of the
augmented problem is solved anyway (python-control ``dlqr``) and checked like every design here.
The control law on the physical state is

    u_k = -(G_x x_k + G_u [u_{k-1}; ...; u_{k-d}])        G_x: (m, 2 n_dof), G_u: (m, m d)

Its closed loop on the full finite-element model at ``lambda`` is the transition matrix of
:func:`delayed_closed_loop_matrix` (stable iff its spectral radius < 1), and the boundary comes
from :func:`~.lqr.sampled_stability_boundary` (:func:`delayed_closed_loop_boundary`).

Units: times [s] (stamps [ns] where integers), voltages [V], lambda [-].
"""

from __future__ import annotations

import math
import time
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..analysis.critical_pair import CriticalPairTracker, track_critical_pair
from ..analysis.flutter import StabilityBoundary, damping_description, first_crossing, open_loop_stability_boundary
from ..analysis.orientation import metric_weight
from ..analysis.statespace import discretize, state_matrices
from ..interfaces.command import CommandError
from ..model.panel import PanelModel
from .actuators import ActuatorLayout
from .lqr import (
    RESIDUAL_TOL,
    SAMPLED_GROWTH_TOL,
    STABILIZING_TOL,
    ControllerDesign,
    Impulse,
    LqrError,
    _continuous_equivalent,
    dare_residual,
    default_scan,
    design_lqr,
    modal_projection,
    modal_state_matrices,
    sampled_cost,
    sampled_stability_boundary,
    spectral_radius,
    weight_matrix,
)

# The controller node's default design (measured in docs/control_study.md §10): 8 modes, q = 3e7 at
# lambda_d = 0.8 x the coalescence boundary, rounded to 2 significant digits (410 on ss_square).
DEFAULT_DESIGN_MODES = 8
DEFAULT_DESIGN_Q = 3.0e7
DEFAULT_DESIGN_FRACTION = 0.8
MAX_DELAY_SAMPLES = 256  # beyond this the augmented model (m d extra states) is unreasonable
MAX_CONTROLLER_PERIOD_SAMPLES = 10_000


def default_lambda_design(lambda_coalescence: float) -> float:
    """The node's default design point: ``DEFAULT_DESIGN_FRACTION`` x coalescence, 2 significant digits."""
    x = DEFAULT_DESIGN_FRACTION * float(lambda_coalescence)
    if not (math.isfinite(x) and x > 0):
        return 0.0
    return float(round(x, 1 - math.floor(math.log10(x))))


# ---------------------------------------------------------------------------------- timing


@dataclass(frozen=True)
class LoopTiming:
    """Sampling and delay of the digital loop (see the module docstring for the exact timing).

    ``state_period`` Ts [s] (the plant's 1/publish_rate), ``controller_period_samples`` N >= 1
    (controller period ``Tc = N Ts``), ``delay_samples`` d >= 0 (controller periods between a
    state's stamp and the start of its command's slot).
    """

    state_period: float = 5e-4
    controller_period_samples: int = 1
    delay_samples: int = 0

    def __post_init__(self) -> None:
        ts = self.state_period
        if isinstance(ts, bool) or not isinstance(ts, (int, float)) or not math.isfinite(ts) or ts <= 0:
            raise ValueError(f"state_period must be a finite number of seconds > 0, got {ts!r}")
        if round(ts * 1e9) < 1:
            raise ValueError(f"state_period must be at least 1 ns, got {ts!r}")
        for name, v, lo, hi in (("controller_period_samples", self.controller_period_samples, 1,
                                 MAX_CONTROLLER_PERIOD_SAMPLES),
                                ("delay_samples", self.delay_samples, 0, MAX_DELAY_SAMPLES)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not lo <= v <= hi:
                raise ValueError(f"{name} must be an integer in {lo}..{hi}, got {v!r}")
        object.__setattr__(self, "state_period", float(ts))
        object.__setattr__(self, "controller_period_samples", int(self.controller_period_samples))
        object.__setattr__(self, "delay_samples", int(self.delay_samples))

    @property
    def controller_period(self) -> float:
        """Tc = N Ts [s]."""
        return self.controller_period_samples * self.state_period

    @property
    def state_period_ns(self) -> int:
        return round(self.state_period * 1e9)

    @property
    def controller_period_ns(self) -> int:
        return self.controller_period_samples * self.state_period_ns

    @property
    def latency_budget(self) -> float:
        """Largest state-stamp -> command-arrival latency [s] that still meets the slot: d Tc."""
        return self.delay_samples * self.controller_period

    def sample_index(self, stamp_ns: int) -> int | None:
        """k for a controller sample (stamp a multiple of Tc), None for a state the controller skips."""
        tc = self.controller_period_ns
        return int(stamp_ns) // tc if int(stamp_ns) % tc == 0 else None

    def slot_start_ns(self, stamp_ns: int) -> int:
        """Start of the slot of the command answering the state stamped ``stamp_ns``: t_k + d Tc."""
        return int(stamp_ns) + self.delay_samples * self.controller_period_ns

    def describe(self) -> str:
        return (f"controller every {self.controller_period_samples} state(s) "
                f"(Tc = {self.controller_period * 1e3:g} ms), "
                f"command applied {self.delay_samples} period(s) after its state "
                f"(latency budget {self.latency_budget * 1e3:g} ms)")

    def to_json(self) -> dict[str, Any]:
        return {"state_period_s": self.state_period, "controller_period_samples": self.controller_period_samples,
                "controller_period_s": self.controller_period, "delay_samples": self.delay_samples,
                "latency_budget_s": self.latency_budget}


# ---------------------------------------------------------------------------------- augmented model


def delay_augmented(Ad: np.ndarray, Bd: np.ndarray, d: int) -> tuple[np.ndarray, np.ndarray]:
    """``(Az, Bz)`` of ``z_{k+1} = Az z_k + Bz u_k`` for ``x_{k+1} = Ad x_k + Bd u_{k-d}``.

    ``z_k = [x_k; u_{k-1}; ...; u_{k-d}]`` (n + m d,); ``d = 0`` returns ``(Ad, Bd)``.
    """
    n, m = Bd.shape
    if d == 0:
        return Ad, Bd
    nz = n + m * d
    Az = np.zeros((nz, nz))
    Az[:n, :n] = Ad
    Az[:n, n + m * (d - 1):] = Bd  # u_{k-d} acts now
    for j in range(1, d):  # u_{k-j} moves one place down
        Az[n + m * j:n + m * (j + 1), n + m * (j - 1):n + m * j] = np.eye(m)
    Bz = np.zeros((nz, m))
    Bz[n:n + m] = np.eye(m)
    return Az, Bz


def prediction_map(Ad: np.ndarray, Bd: np.ndarray, d: int) -> np.ndarray:
    """``P`` (n, n + m d) with ``x_{k+d} = P z_k``: the state when the command chosen now starts acting.

    ``x_{k+d} = Ad^d x_k + sum_{i=1..d} Ad^(i-1) Bd u_{k-i}``.
    """
    n, m = Bd.shape
    P = np.zeros((n, n + m * d))
    Ai = np.eye(n)
    for i in range(1, d + 1):  # Ai = Ad^(i-1)
        P[:, n + m * (i - 1):n + m * i] = Ai @ Bd
        Ai = Ai @ Ad
    P[:, :n] = Ai
    return P


def delayed_loop_matrix(Ad: np.ndarray, Bd: np.ndarray, Gx: np.ndarray, Gu: np.ndarray) -> np.ndarray:
    """Closed-loop transition of ``z = [x; u_{k-1}; ...; u_{k-d}]`` under ``u_k = -(Gx x_k + Gu [u_{k-1}..u_{k-d}])``.

    ``d = Gu.shape[1] / m``; ``d = 0`` gives ``Ad - Bd Gx``.
    """
    m = Bd.shape[1]
    d = Gu.shape[1] // m if m else 0
    if d == 0:
        return Ad - Bd @ Gx
    Az, Bz = delay_augmented(Ad, Bd, d)
    return Az - Bz @ np.hstack([Gx, Gu])


# ---------------------------------------------------------------------------------- the gain


@dataclass
class DelayedGain:
    """A feedback law for the delayed loop of ``timing`` on the physical state.

    ``u_k = -(gain_x x_k + gain_u [u_{k-1}; ...; u_{k-d}])`` [V]; ``x = [W; W']`` in
    ``base.dof_labels`` order, ``gain_x`` (m, 2 n_dof), ``gain_u`` (m, m d) (empty for d = 0).
    ``compensated``: designed for this delay (False: a delay-free gain applied ``d`` periods late,
    ``gain_u = 0``). ``base`` is the delay-free design at ``Tc`` (its modal basis and checks);
    ``modal_gain`` (m, 2 N_m + m d) acts on ``[eta; eta'; u_{k-1}; ...]``.
    """

    timing: LoopTiming
    base: ControllerDesign
    gain_x: np.ndarray
    gain_u: np.ndarray
    compensated: bool
    modal_gain: np.ndarray | None = None
    riccati_residual: float = math.nan
    design_time_s: float = 0.0
    predicted_lambda_cr: float | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def layout(self) -> ActuatorLayout:
        return self.base.layout

    @property
    def n_patches(self) -> int:
        return self.gain_x.shape[0]

    @property
    def delay_samples(self) -> int:
        return self.timing.delay_samples

    def describe(self) -> str:
        b = self.base
        kind = "delay-compensated" if self.compensated else "delay-free gain applied late"
        return (f"LQR ({b.layout.name}, q={b.q:g}, lambda_d={b.lambda_design:g}, {b.modes} modes, {kind}), "
                f"{self.timing.describe()}")

    def summary(self) -> dict[str, Any]:
        """JSON-serializable description (for the controller's latched design topic)."""
        return {**self.base.summary(), **self.timing.to_json(), "compensated": self.compensated,
                "delayed_riccati_residual": None if not math.isfinite(self.riccati_residual)
                else self.riccati_residual, "predicted_lambda_cr": self.predicted_lambda_cr}


def uncompensated_gain(design: ControllerDesign, timing: LoopTiming) -> DelayedGain:
    """``design``'s delay-free gain run in the loop of ``timing`` (commands ``d`` periods late, no compensation)."""
    design.require()
    m = design.gain.shape[0]
    return DelayedGain(timing=timing, base=design, gain_x=design.gain, gain_u=np.zeros((m, m * timing.delay_samples)),
                       compensated=False, design_time_s=design.design_time_s)


def design_delayed_lqr(model: PanelModel, actuators: Any = None, lambda_design: float = 0.0, q: float = 1.0,
                       r: float = 1.0, n_modes: int | None = None, weighting: str = "identity",
                       method: str = "scipy", timing: LoopTiming | None = None) -> DelayedGain:
    """Discrete LQR for the delayed loop of ``timing`` on the modal model at ``lambda_design``.

    Arguments as :func:`~.lqr.design_lqr` (modal basis only); ``timing`` default
    ``LoopTiming()`` (0.5 ms, N = 1, d = 0, which is ``design_lqr(..., sample_time=5e-4)``).
    Raises :class:`~.lqr.LqrError` with the reason when the delay-free design at ``Tc`` or the
    augmented Riccati problem fails its checks (finite, symmetric PSD solution, relative DARE
    residual <= ``RESIDUAL_TOL``, every closed-loop multiplier of the augmented design model inside
    the unit circle); invalid arguments raise ValueError.
    """
    import control

    timing = LoopTiming() if timing is None else timing
    t0 = time.perf_counter()
    Tc = timing.controller_period
    base = design_lqr(model, actuators, lambda_design, q, r, n_modes=n_modes, weighting=weighting, method=method,
                      sample_time=Tc)
    base.require()
    d = timing.delay_samples
    m = base.layout.n_patches
    if d == 0:
        return DelayedGain(timing=timing, base=base, gain_x=base.gain, gain_u=np.zeros((m, 0)), compensated=True,
                           modal_gain=base.modal_gain, riccati_residual=base.riccati_residual,
                           design_time_s=time.perf_counter() - t0)
    A, B = modal_state_matrices(model, base.lambda_design, base.layout.E, base.Phi)
    Ad, Bd, Qd, Rd, Nd = sampled_cost(A, B, weight_matrix(weighting, base.q, base.omega), base.r * np.eye(m), Tc)
    Az, Bz = delay_augmented(Ad, Bd, d)
    P = prediction_map(Ad, Bd, d)
    Qz = P.T @ Qd @ P
    Qz = 0.5 * (Qz + Qz.T)
    Nz = P.T @ Nd
    what = f"delay-augmented discrete Riccati (DARE, d = {d}, Tc = {Tc:g} s, {method})"
    try:
        K, X, _ = control.dlqr(Az, Bz, Qz, Rd, Nz, method=method)
    except Exception as exc:  # the solver's reason is the report
        raise LqrError(f"{what} failed: {type(exc).__name__}: {' '.join(str(exc).split())}") from None
    K = np.asarray(K, float)
    X = np.asarray(X, float)
    problems = []
    residual = math.nan
    if not (np.all(np.isfinite(K)) and np.all(np.isfinite(X))):
        problems.append("solution is not finite")
    else:
        residual = dare_residual(Az, Bz, Qz, Rd, X, Nz)
        if residual > RESIDUAL_TOL:
            problems.append(f"relative residual {residual:.2e} > {RESIDUAL_TOL:g}")
        ev = np.linalg.eigvalsh(0.5 * (X + X.T))
        if ev.min() < -1e-8 * max(abs(ev).max(), 1e-300):
            problems.append(f"solution X is not positive semi-definite (eigenvalue {ev.min():.3e})")
        s = _continuous_equivalent(np.linalg.eigvals(Az - Bz @ K), Tc)
        rel = s.real / np.maximum(np.abs(s), 1e-300)
        if not np.max(rel) < -STABILIZING_TOL:
            problems.append("solution does not stabilize the augmented design model")
    if problems:
        raise LqrError(f"{what} rejected: " + "; ".join(problems))
    n2 = 2 * base.modes
    return DelayedGain(timing=timing, base=base, gain_x=K[:, :n2] @ modal_projection(model, base.Phi),
                       gain_u=K[:, n2:], compensated=True, modal_gain=K, riccati_residual=residual,
                       design_time_s=time.perf_counter() - t0)


# ---------------------------------------------------------------------------------- full-model loop


class SampledPlant:
    """Exact ZOH discretization ``(Ad, Bd)`` of the full model over ``period`` [s], cached per lambda.

    The boundary scans of several gains with the same controller period share it.
    """

    def __init__(self, model: PanelModel, E: np.ndarray, period: float, cache_size: int = 256):
        self.model, self.E, self.period = model, E, float(period)
        self._cache: OrderedDict[float, tuple[np.ndarray, np.ndarray]] = OrderedDict()
        self._size = cache_size

    def __call__(self, lam: float) -> tuple[np.ndarray, np.ndarray]:
        lam = float(lam)
        hit = self._cache.get(lam)
        if hit is not None:
            self._cache.move_to_end(lam)
            return hit
        S, B = state_matrices(self.model, lam, self.E)
        AB = discretize(S, B, self.period)
        self._cache[lam] = AB
        if len(self._cache) > self._size:
            self._cache.popitem(last=False)
        return AB


def _check_model(model: PanelModel, gain: DelayedGain) -> None:
    if gain.gain_x.shape[1] != 2 * model.n_dof:
        raise ValueError(f"gain is for {gain.gain_x.shape[1] // 2} DOFs, the model has {model.n_dof}")


def _plant_for(model: PanelModel, gain: DelayedGain, plant: SampledPlant | None) -> SampledPlant:
    _check_model(model, gain)
    if plant is None:
        return SampledPlant(model, gain.layout.E, gain.timing.controller_period)
    if abs(plant.period - gain.timing.controller_period) > 1e-12 * plant.period:
        raise ValueError(f"plant discretized over {plant.period:g} s, the loop runs every "
                         f"{gain.timing.controller_period:g} s")
    return plant


def delayed_closed_loop_matrix(model: PanelModel, gain: DelayedGain, lam: float,
                               plant: SampledPlant | None = None) -> np.ndarray:
    """Transition over one controller period of the full delayed loop at ``lam`` (2 n_dof + m d square)."""
    Ad, Bd = _plant_for(model, gain, plant)(lam)
    return delayed_loop_matrix(Ad, Bd, gain.gain_x, gain.gain_u)


def _description(model: PanelModel, gain: DelayedGain) -> str:
    return f"{damping_description(model)} + {gain.describe()}, sampled-data loop"


def delayed_closed_loop_boundary(model: PanelModel, gain: DelayedGain, *, lam_lo: float = 0.0,
                                 lam_max: float | None = None, steps: int = 40, rtol: float = 1e-8,
                                 plant: SampledPlant | None = None,
                                 progress: Callable[[float], None] | None = None) -> StabilityBoundary | None:
    """Smallest lambda >= lam_lo where the delayed loop's spectral radius reaches 1 (full model, gain fixed).

    :func:`~.lqr.sampled_stability_boundary` on :func:`delayed_closed_loop_matrix` with the scan of
    every other closed-loop boundary (step = two-mode estimate / ``steps``, up to ``lam_max``,
    default 10x the estimate). None: stable to ``lam_max``; ``unstable_at_start``: unstable at lam_lo.
    """
    sp = _plant_for(model, gain, plant)
    guess, lmax = default_scan(model, lam_max)
    return sampled_stability_boundary(lambda x: delayed_closed_loop_matrix(model, gain, x, sp),
                                      gain.timing.controller_period, guess, lam_lo=lam_lo, lam_max=lmax, rtol=rtol,
                                      steps=steps, damping=_description(model, gain), flight=model.flight,
                                      parameter_name=model.aero.parameter_name, progress=progress)


@dataclass(frozen=True)
class StabilityRange:
    """Where a delayed loop is stable on a lambda scan from 0: ``[lo, hi)``.

    ``lo`` 0 when stable from lambda = 0; ``hi`` the boundary (None: stable to ``lam_max``);
    ``stable`` False when it is never stable up to ``lam_max`` (lo, hi None then).
    ``boundary`` is the :class:`StabilityBoundary` at ``hi``.
    """

    lo: float | None
    hi: float | None
    lam_max: float
    boundary: StabilityBoundary | None = None

    @property
    def stable(self) -> bool:
        return self.lo is not None

    @property
    def from_zero(self) -> bool:
        return self.lo == 0.0

    def describe(self, fmt: str = ".6g") -> str:
        if not self.stable:
            return f"never stable up to {self.lam_max:{fmt}}"
        hi = f">{self.lam_max:{fmt}}" if self.hi is None else format(self.hi, fmt)
        return hi if self.from_zero else f"0 (stable {self.lo:.4g}-{hi})"


def delayed_stability_range(model: PanelModel, gain: DelayedGain, *, lam_max: float | None = None,
                            steps: int = 40, rtol: float = 1e-8, plant: SampledPlant | None = None) -> StabilityRange:
    """The first lambda interval of stability of the delayed loop: the boundary, or the window when
    the loop is unstable at lambda = 0 (the restabilization point by :func:`~..analysis.flutter.first_crossing`
    on ``-log rho``, then the boundary from there)."""
    sp = _plant_for(model, gain, plant)
    guess, lmax = default_scan(model, lam_max)
    b = delayed_closed_loop_boundary(model, gain, lam_max=lmax, steps=steps, rtol=rtol, plant=sp)
    if b is None:
        return StabilityRange(0.0, None, lmax)
    if not b.unstable_at_start:
        return StabilityRange(0.0, b.lam, lmax, b)

    def stability(x: float) -> float:  # > 0 where stable
        return -math.log(spectral_radius(delayed_closed_loop_matrix(model, gain, x, sp)))

    found = first_crossing(stability, guess, lam_max=lmax, rtol=rtol, steps=steps, tol=SAMPLED_GROWTH_TOL)
    if found is None:
        return StabilityRange(None, None, lmax)
    lo = found[0]
    b = delayed_closed_loop_boundary(model, gain, lam_lo=lo * (1 + 1e-4) + 1e-9, lam_max=lmax, steps=steps,
                                     rtol=rtol, plant=sp)
    return StabilityRange(lo, None if b is None else b.lam, lmax, b)


def predict_delayed_boundary(model: PanelModel, gain: DelayedGain, **kw: Any) -> StabilityRange:
    """:func:`delayed_stability_range`, stored in ``gain.predicted_lambda_cr`` (0 when unstable at lambda = 0)."""
    rng = delayed_stability_range(model, gain, **kw)
    gain.predicted_lambda_cr = (0.0 if not rng.from_zero else rng.hi)
    return rng


# ---------------------------------------------------------------------------------- controller side


class DelayedController:
    """Controller-side law of a :class:`DelayedGain`: ``step(x_k) -> u_k`` [V], keeping the commands in flight.

    Per call: ``u = -(gain_x x + gain_u past)``; the product is guarded (a state that is not finite,
    or a product that would not be finite, gives 0 V and counts in ``guarded``; a finite state so
    large that ``gain_x x`` overflows is evaluated scaled, so its direction survives and saturates);
    then saturation at ``v_max`` (counted in ``saturations``, per patch in ``patch_saturations``).
    The saturated command is what the plant applies, so that is what enters ``past``.

    ``sample`` (optional, the controller sample index k = stamp / Tc): a jump of more than one means
    samples were skipped, for which no command was sent; the plant holds the previous command over
    their slots, so the previous command is entered for each skipped sample. The same ``sample``
    again (a re-sent state) returns the command already computed without advancing; an older one
    raises ValueError.
    """

    def __init__(self, gain: DelayedGain, v_max: float | None = None):
        vm = gain.layout.v_max if v_max is None else float(v_max)
        if not vm > 0:  # also rejects NaN; inf (no saturation) is for linear-loop studies
            raise ValueError(f"v_max must be a voltage > 0, got {v_max!r}")
        self.gain = gain
        self.v_max = vm
        self.m = gain.n_patches
        self.d = gain.delay_samples
        self.n_state = gain.gain_x.shape[1]
        self.reset()

    def reset(self) -> None:
        """Forget the commands in flight (all zero) and the counters."""
        self.past = np.zeros((self.d, self.m))  # row j: u_{k-1-j}
        self.last = np.zeros(self.m)
        self.last_sample: int | None = None
        self.commands = 0
        self.saturations = 0
        self.patch_saturations = np.zeros(self.m, dtype=int)
        self.guarded = 0
        self.skipped = 0
        self.guard_reason = ""

    def _raw(self, x: np.ndarray) -> np.ndarray | None:
        with np.errstate(over="ignore", invalid="ignore"):
            u = -(self.gain.gain_x @ x)
            if self.d:
                u -= self.gain.gain_u @ self.past.ravel()
        if np.all(np.isfinite(u)):
            return u
        scale = float(np.max(np.abs(x)))  # finite x: evaluate on x / scale, then scale back (may be +-inf)
        with np.errstate(over="ignore", invalid="ignore"):
            u = -(self.gain.gain_x @ (x / scale)) * scale
            if self.d:
                u -= self.gain.gain_u @ self.past.ravel()
        return None if np.any(np.isnan(u)) else u

    def step(self, x: np.ndarray, sample: int | None = None) -> np.ndarray:
        """Command [V] (m,) answering the state ``x = [W; W']`` (2 n_dof,); never NaN, |u| <= v_max."""
        x = np.asarray(x, dtype=float)
        if x.shape != (self.n_state,):
            raise ValueError(f"state must have shape ({self.n_state},), got {x.shape}")
        if sample is not None:
            sample = int(sample)
            if self.last_sample is not None:
                if sample == self.last_sample:
                    return self.last.copy()
                if sample < self.last_sample:
                    raise ValueError(f"controller sample {sample} is older than the last one ({self.last_sample})")
                for _ in range(min(sample - self.last_sample - 1, self.d)):  # skipped: the plant holds
                    self._push(self.last)
                self.skipped += sample - self.last_sample - 1
            self.last_sample = sample
        u = self._raw(x) if np.all(np.isfinite(x)) else None
        if u is None:
            self.guarded += 1
            self.guard_reason = ("state not finite" if not np.all(np.isfinite(x)) else
                                 "gain product not finite") + ": 0 V"
            u = np.zeros(self.m)
        sat = np.abs(u) > self.v_max
        if sat.any():
            self.saturations += 1
            self.patch_saturations += sat
            u = np.clip(u, -self.v_max, self.v_max)
        self._push(u)
        self.last = u
        self.commands += 1
        return u.copy()

    def rescale(self, factor: float) -> None:
        """Scale the commands in flight (linear-loop growth estimates renormalize the whole loop)."""
        self.past *= factor
        self.last = self.last * factor

    def _push(self, u: np.ndarray) -> None:
        if self.d:
            self.past[1:] = self.past[:-1]
            self.past[0] = u


# ---------------------------------------------------------------------------------- plant side


@dataclass(frozen=True, eq=False)
class ScheduledCommand:
    u: np.ndarray  # [V] (m,)
    state_stamp_ns: int
    slot_ns: int  # start of its slot: state stamp + d Tc
    arrival_ns: int


class CommandSchedule:
    """Plant side of the slot rule (module docstring): which command acts over each controller slot.

    ``submit(stamp_ns, u, arrival_ns)`` records a command answering the state ``stamp_ns``
    (raises :class:`CommandError` for a stamp that is not a controller sample or lies in the
    future of its arrival). ``advance(slot_ns)`` is called at every slot start (multiples of Tc)
    and returns the command to hold over ``[slot_ns, slot_ns + Tc)``: the newest arrived command
    whose slot has begun; ``None`` (0 V) before any command, and when the held command arrived more
    than ``timeout_ns`` before ``slot_ns`` (age by arrival, never by the echoed stamp).
    ``on_time``, ``late`` (slots whose own command had not arrived) and ``timed_out`` count slots.
    Call ``advance`` at every slot start, in order. At most ``max_pending`` commands wait for their
    slot (a flood drops the oldest, counted in ``dropped``).
    """

    def __init__(self, timing: LoopTiming, timeout_ns: int | None = None, max_pending: int | None = None):
        self.timing = timing
        self.timeout_ns = timeout_ns
        self.max_pending = 4 * (timing.delay_samples + 1) + 16 if max_pending is None else int(max_pending)
        self.dropped = 0
        self._pending: list[ScheduledCommand] = []
        self.current: ScheduledCommand | None = None
        self.on_time = 0
        self.late = 0
        self.timed_out = 0
        self.superseded = 0  # commands replaced before their slot was used (arrived after a newer one)

    def submit(self, state_stamp_ns: int, u: np.ndarray, arrival_ns: int) -> ScheduledCommand:
        k = self.timing.sample_index(state_stamp_ns)
        if k is None:
            raise CommandError(f"command answers the state at {state_stamp_ns} ns, which is not a controller "
                               f"sample (every {self.timing.controller_period_ns} ns)")
        if state_stamp_ns > arrival_ns:
            raise CommandError(f"command answers a state stamped {state_stamp_ns} ns, after its arrival at "
                               f"{arrival_ns} ns (a stamp from the future)")
        c = ScheduledCommand(np.asarray(u, float).copy(), int(state_stamp_ns),
                             self.timing.slot_start_ns(state_stamp_ns), int(arrival_ns))
        self._pending.append(c)
        if len(self._pending) > self.max_pending:
            self._pending.sort(key=lambda p: (p.slot_ns, p.arrival_ns))
            self.dropped += len(self._pending) - self.max_pending
            del self._pending[: len(self._pending) - self.max_pending]
        return c

    def ready(self, slot_ns: int) -> bool:
        """True when the command whose slot starts at ``slot_ns`` has arrived (lock-step: the plant waits
        for this before stepping over the slot, which makes a delayed loop deterministic too)."""
        return any(c.slot_ns == slot_ns for c in self._pending) or (
            self.current is not None and self.current.slot_ns == slot_ns)

    def rescale(self, factor: float) -> None:
        """Scale every pending and the held command (linear-loop growth estimates)."""
        for c in self._pending:
            c.u[:] *= factor
        if self.current is not None:
            self.current.u[:] *= factor

    def advance(self, slot_ns: int) -> ScheduledCommand | None:
        ready = [c for c in self._pending if c.arrival_ns <= slot_ns and c.slot_ns <= slot_ns]
        if ready:
            newest = max(ready, key=lambda c: (c.slot_ns, c.arrival_ns))
            if self.current is None or newest.slot_ns >= self.current.slot_ns:
                self.current = newest
            self.superseded += len(ready) - 1
            used = {id(c) for c in ready}
            self._pending = [c for c in self._pending if id(c) not in used]
        cur = self.current
        if cur is not None and cur.slot_ns == slot_ns:
            self.on_time += 1
        else:
            self.late += 1
        if cur is not None and self.timeout_ns is not None and slot_ns - cur.arrival_ns > self.timeout_ns:
            self.timed_out += 1
            return None
        return cur


# ---------------------------------------------------------------------------------- latency model


@dataclass(frozen=True)
class LognormalLatency:
    """State-stamp -> command-arrival latency [s], log-normal through a median and a 99th percentile."""

    p50: float
    p99: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.p50) and math.isfinite(self.p99) and 0 < self.p50 < self.p99):
            raise ValueError(f"latency needs 0 < p50 < p99 (finite, seconds), got p50={self.p50!r}, p99={self.p99!r}")

    @property
    def sigma(self) -> float:
        return math.log(self.p99 / self.p50) / 2.3263478740408408  # z of the 99th percentile

    def miss_probability(self, budget: float) -> float:
        """P(latency > budget): the fraction of commands that miss their slot."""
        if budget <= 0:
            return 1.0
        return 0.5 * math.erfc(math.log(budget / self.p50) / (self.sigma * math.sqrt(2.0)))

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return self.p50 * np.exp(self.sigma * rng.standard_normal(n))


# ---------------------------------------------------------------------------------- direct simulation


@dataclass
class DelayedRun:
    """A simulated delayed loop: per controller sample ``t`` [s], the energy norm of the state
    (``sqrt(W^T K W + W'^T M W')``, sqrt(J)) and the command sent ``u`` [V]; slot statistics."""

    t: np.ndarray
    energy: np.ndarray
    u: np.ndarray
    on_time: int
    late: int
    guarded: int
    saturations: int

    def growth_rate(self, tail: float = 0.5) -> float:
        """Least-squares slope of log(energy) over the last ``tail`` of the run [1/s]."""
        i0 = int(len(self.t) * (1 - tail))
        e = self.energy[i0:]
        ok = (e > 0) & np.isfinite(e)
        return float(np.polyfit(self.t[i0:][ok], np.log(e[ok]), 1)[0])


def _run_loop(Ad: np.ndarray, Bd: np.ndarray, reps: int, gain: DelayedGain, x: np.ndarray, n_samples: int,
              latencies: np.ndarray, v_max: float, record: Callable[[int, np.ndarray, np.ndarray], None] | None,
              renormalize: bool) -> tuple[DelayedController, CommandSchedule, float]:
    """The loop of :func:`simulate_delayed_loop` / :func:`late_command_growth` (plant steps ``Ad, Bd``
    ``reps`` times per controller period). With ``renormalize`` every vector of the loop (state,
    commands in flight, pending and held commands) is divided by the state norm after each period and
    the sum of log norms over the second half is returned (the loop must be linear: v_max = inf)."""
    tm = gain.timing
    ctl = DelayedController(gain, v_max=v_max)
    sched = CommandSchedule(tm)
    tc_ns = tm.controller_period_ns
    zero = np.zeros(gain.n_patches)
    log_sum = 0.0
    for k in range(n_samples):
        stamp = k * tc_ns
        u = ctl.step(x, sample=k)
        if record is not None:
            record(k, x, u)
        sched.submit(stamp, u, stamp + round(float(latencies[k]) * 1e9))
        held = sched.advance(stamp)
        Bv = Bd @ (zero if held is None else held.u)
        for _ in range(reps):
            x = Ad @ x + Bv
        if renormalize:
            norm = float(np.linalg.norm(x))
            if not (math.isfinite(norm) and norm > 0):
                return ctl, sched, (math.inf if not math.isfinite(norm) else -math.inf)
            x = x / norm
            ctl.rescale(1.0 / norm)
            sched.rescale(1.0 / norm)
            if k >= n_samples // 2:
                log_sum += math.log(norm)
    return ctl, sched, log_sum


def simulate_delayed_loop(model: PanelModel, gain: DelayedGain, lam: float, n_samples: int, *,
                          x0: np.ndarray | None = None, latencies: Sequence[float] | None = None,
                          v_max: float = math.inf, plant_substeps: bool = True) -> DelayedRun:
    """Run plant + :class:`DelayedController` + :class:`CommandSchedule` for ``n_samples`` controller periods.

    The plant steps at its own state period ``Ts`` (``plant_substeps``; else once per ``Tc``, the same
    map exactly), the controller answers every ``N``-th state, the command answering the state
    stamped ``t_k`` arrives at ``t_k + latencies[k]`` [s] (default 0: every command meets its slot,
    as in lock-step for d = 0) and the schedule picks the command of each slot. ``v_max`` [V]
    (default infinite: the linear loop). ``x0`` (2 n_dof,) default: the state just after the
    reference :class:`~.lqr.Impulse`.
    """
    tm = gain.timing
    n = model.n_dof
    _check_model(model, gain)
    S, B = state_matrices(model, float(lam), gain.layout.E)
    Ad, Bd = discretize(S, B, tm.state_period if plant_substeps else tm.controller_period)
    if x0 is None:
        f, _ = Impulse().load(model)
        x = np.zeros(2 * n)
        x[n:] = np.linalg.solve(model.matrices(float(lam))[0], f)
    else:
        x = np.asarray(x0, float).copy()
    lat = np.zeros(n_samples) if latencies is None else np.asarray(latencies, float)
    if lat.shape[0] < n_samples:
        raise ValueError(f"need {n_samples} latencies, got {lat.shape[0]}")
    Ks, Ms = model.K, model.M
    energy = np.empty(n_samples)
    U = np.empty((n_samples, gain.n_patches))

    def record(k: int, xk: np.ndarray, u: np.ndarray) -> None:
        W, V = xk[:n], xk[n:]
        with np.errstate(over="ignore", invalid="ignore"):
            e = float(W @ Ks @ W + V @ Ms @ V)
        energy[k] = math.sqrt(e) if e >= 0 else (math.inf if math.isnan(e) else 0.0)
        U[k] = u

    ctl, sched, _ = _run_loop(Ad, Bd, tm.controller_period_samples if plant_substeps else 1, gain, x, n_samples,
                              lat, v_max, record, renormalize=False)
    return DelayedRun(t=np.arange(n_samples) * tm.controller_period, energy=energy, u=U, on_time=sched.on_time,
                      late=sched.late, guarded=ctl.guarded, saturations=ctl.saturations)


def late_command_growth(model: PanelModel, gain: DelayedGain, lam: float, latency: LognormalLatency, *,
                        n_samples: int = 20000, seed: int = 1, plant: SampledPlant | None = None) -> float:
    """Largest Lyapunov exponent [1/s] of the linear delayed loop when commands arrive with random
    latency (i.i.d. from ``latency``) and late ones are handled by the slot rule (:class:`CommandSchedule`).

    The controller (:class:`DelayedController`) assumes every command meets its slot, as a real one
    must. Renormalized simulation over ``n_samples`` controller periods (exact for the linear loop),
    growth averaged over the second half. The same ``seed`` gives the same latency sequence for
    every lambda (common random numbers), so the result varies smoothly with lambda.
    """
    sp = _plant_for(model, gain, plant)
    Ad, Bd = sp(lam)
    lat = latency.sample(np.random.default_rng(seed), n_samples)
    x = np.ones(Ad.shape[0]) / math.sqrt(Ad.shape[0])
    _, _, log_sum = _run_loop(Ad, Bd, 1, gain, x, n_samples, lat, math.inf, None, renormalize=True)
    return log_sum / ((n_samples - n_samples // 2) * gain.timing.controller_period)


def late_command_boundary(model: PanelModel, gain: DelayedGain, latency: LognormalLatency, stable: StabilityRange,
                          *, n_samples: int = 10000, seed: int = 1, steps: int = 16, rtol: float = 1e-3,
                          plant: SampledPlant | None = None) -> tuple[float, bool] | None:
    """Boundary of the delayed loop when commands arrive with random ``latency`` (late ones held over).

    Scans the largest Lyapunov exponent of :func:`late_command_growth` (per controller period) with
    :func:`~..analysis.flutter.first_crossing` over the loop's deterministic stable range ``stable``
    (from 2 % inside its lower end, ``steps`` steps across it, up to 1.02 x its upper end; a growth
    below 1e-5 per period counts as zero: the Monte Carlo estimate is not more precise). Returns
    ``(lambda, unstable_at_start)`` — ``(scan start, True)`` when it is unstable there already — or
    None when ``stable`` is empty or the loop stays stable up to the scan end.
    """
    if not stable.stable:
        return None
    hi = stable.hi if stable.hi is not None else stable.lam_max
    lo = stable.lo + 0.02 * (hi - stable.lo)
    sp = _plant_for(model, gain, plant)
    tc = gain.timing.controller_period

    def g(x: float) -> float:
        return late_command_growth(model, gain, x, latency, n_samples=n_samples, seed=seed, plant=sp) * tc

    return first_crossing(g, hi - lo, lam_lo=lo, lam_max=1.02 * hi, rtol=rtol, steps=steps, tol=1e-5)


@dataclass
class DelayStudyRow:
    """One design in one loop timing: the delay-free gain applied late and the delay-compensated redesign.

    ``uncompensated``/``compensated`` are :class:`StabilityRange` (None when the design failed, with
    the reason in ``error``/``compensated_error``); ``miss_probability`` the fraction of commands
    later than the budget under ``latency``; ``late_boundary`` the compensated loop's boundary with
    those late commands (None: not computed or no stable range); ``peak_voltage`` the largest
    command [V] of the compensated loop after the reference impulse at lambda_d (50 ms, linear),
    ``rho_at_design`` its spectral radius there. ``late_unstable`` True: unstable with late commands
    already at the start of that scan (``late_boundary``).
    """

    timing: LoopTiming
    layout: str
    modes: int | None
    lambda_design: float
    q: float
    uncompensated: StabilityRange | None = None
    compensated: StabilityRange | None = None
    error: str | None = None
    compensated_error: str | None = None
    miss_probability: float | None = None
    late_boundary: float | None = None
    late_unstable: bool = False
    rho_at_design: float | None = None
    peak_voltage: float | None = None
    v_max: float | None = None
    seconds: float = 0.0

    def to_json(self) -> dict[str, Any]:
        def rng(r: StabilityRange | None) -> dict[str, Any] | None:
            if r is None:
                return None
            return {"stable_from": r.lo, "boundary": r.hi, "lambda_scan_max": r.lam_max,
                    "frequency_hz": None if r.boundary is None else r.boundary.frequency_hz}
        return {**self.timing.to_json(), "actuators": self.layout, "modes": self.modes,
                "lambda_design": self.lambda_design, "q": self.q, "uncompensated": rng(self.uncompensated),
                "compensated": rng(self.compensated), "error": self.error, "compensated_error": self.compensated_error,
                "miss_probability": self.miss_probability, "late_boundary": self.late_boundary,
                "late_unstable_at_scan_start": self.late_unstable,
                "rho_at_design": self.rho_at_design, "peak_voltage_v": self.peak_voltage, "v_max": self.v_max,
                "seconds": round(self.seconds, 3)}


def delay_study(model: PanelModel, designs: Sequence[dict[str, Any]], controller_periods: Sequence[int],
                delays: Sequence[int], *, state_period: float = 5e-4, r: float = 1.0, weighting: str = "identity",
                latency: LognormalLatency | None = None, late_commands: bool = False, lam_max: float | None = None,
                steps: int = 40, impulse_duration: float = 0.05,
                progress: Callable[[int, int, DelayStudyRow], None] | None = None) -> list[DelayStudyRow]:
    """Closed-loop boundary versus loop delay and controller rate (one row per design x N x d).

    ``designs``: dicts with ``actuators``, ``n_modes``, ``lambda_design``, ``q``. For each controller
    period ``N`` (x ``state_period``) the delay-free discrete design at ``Tc`` is evaluated with its
    commands ``d`` periods late (``uncompensated``; for N = 1 the node's default gain) and the
    delay-compensated redesign (:func:`design_delayed_lqr`) is evaluated in the same loop; both on
    the full model with :func:`delayed_stability_range`. ``latency`` adds the miss probability and,
    with ``late_commands``, the compensated boundary with late commands (:func:`late_command_boundary`,
    tens of seconds per row).
    """
    grid = [(spec, N, d) for spec in designs for N in controller_periods for d in delays]
    rows: list[DelayStudyRow] = []
    plants: dict[int, SampledPlant] = {}
    bases: dict[tuple[int, int], ControllerDesign] = {}
    for i, (spec, N, d) in enumerate(grid):
        t0 = time.perf_counter()
        tm = LoopTiming(state_period, int(N), int(d))
        row = DelayStudyRow(timing=tm, layout=str(spec.get("actuators")), modes=spec.get("n_modes"),
                            lambda_design=float(spec["lambda_design"]), q=float(spec["q"]))
        key = (designs.index(spec), int(N))
        if key not in bases:
            bases[key] = design_lqr(model, spec.get("actuators"), spec["lambda_design"], spec["q"], r,
                                    n_modes=spec.get("n_modes"), weighting=weighting, sample_time=tm.controller_period)
        base = bases[key]
        if not base.ok:
            row.error = base.error
        else:
            row.layout, row.modes, row.v_max = base.layout.name, base.modes, base.v_max
            sp = plants.setdefault(int(N), SampledPlant(model, base.layout.E, tm.controller_period))
            row.uncompensated = delayed_stability_range(model, uncompensated_gain(base, tm), lam_max=lam_max,
                                                        steps=steps, plant=sp)
            comp = None
            if d == 0:
                comp = uncompensated_gain(base, tm)
                comp.compensated = True
                row.compensated = row.uncompensated
            else:
                try:
                    comp = design_delayed_lqr(model, base.layout, base.lambda_design, base.q, r, n_modes=base.modes,
                                              weighting=weighting, timing=tm)
                    row.compensated = delayed_stability_range(model, comp, lam_max=lam_max, steps=steps, plant=sp)
                except LqrError as exc:
                    row.compensated_error = str(exc)
            if comp is not None:
                row.rho_at_design = spectral_radius(delayed_closed_loop_matrix(model, comp, base.lambda_design, sp))
                if row.rho_at_design < 1:
                    n_imp = max(1, round(impulse_duration / tm.controller_period))
                    run = simulate_delayed_loop(model, comp, base.lambda_design, n_imp, plant_substeps=False)
                    row.peak_voltage = float(np.max(np.abs(run.u)))
                if latency is not None:
                    row.miss_probability = latency.miss_probability(tm.latency_budget)
                    if late_commands and row.compensated is not None:
                        found = late_command_boundary(model, comp, latency, row.compensated, plant=sp)
                        if found is not None:
                            row.late_boundary, row.late_unstable = found
        row.seconds = time.perf_counter() - t0
        rows.append(row)
        if progress:
            progress(i + 1, len(grid), row)
    return rows


# ---------------------------------------------------------------------------------- critical pair


def loop_state_metric(model: PanelModel, gain: DelayedGain | None, lam: float | None = None) -> np.ndarray:
    """Energy metric of the loop state: ``blkdiag(K, M)`` on ``[W; W']`` (twice the mechanical energy)
    and, per command in flight, ``Bd^T blkdiag(K, M) Bd`` (the energy of the state change that a held
    command produces over one period; ``Bd`` at ``lam``, default lambda_d). ``gain=None``: the open loop."""
    Px = np.zeros((2 * model.n_dof, 2 * model.n_dof))
    Px[:model.n_dof, :model.n_dof] = model.K
    Px[model.n_dof:, model.n_dof:] = model.M
    if gain is None or gain.delay_samples == 0:
        return Px
    lam = gain.base.lambda_design if lam is None else float(lam)
    _, Bd = SampledPlant(model, gain.layout.E, gain.timing.controller_period)(lam)
    Pu = Bd.T @ Px @ Bd
    Pu = 0.5 * (Pu + Pu.T)
    return np.block([[Px, np.zeros((Px.shape[0], Pu.shape[0] * gain.delay_samples))],
                     [np.zeros((Pu.shape[0] * gain.delay_samples, Px.shape[0])),
                      np.kron(np.eye(gain.delay_samples), Pu)]])


def critical_pair_tracker(model: PanelModel, gain: DelayedGain | None = None, *, boundary: float | None = None,
                          metric: str = "mass", points: int = 60, plant: SampledPlant | None = None
                          ) -> tuple[CriticalPairTracker, Callable[[float], np.ndarray]]:
    """Track the critical pair of the delayed loop (``gain``) or of the damped open loop (``gain=None``).

    Returns ``(tracker, matrix)``: ``matrix(lam)`` the loop's transition over Tc (closed loop, with
    the delay states) or the continuous state matrix ``S(lam)`` (open loop), which the tracker's
    ``evaluate(lam, matrix(lam))`` expects. ``boundary`` default: computed (the delayed loop's
    boundary from 0, or the open-loop stability boundary); ``metric`` the displacement metric of the
    pair angle (:func:`~..analysis.orientation.metric_weight`); the mirror angle uses
    :func:`loop_state_metric`. Raises ValueError when the loop has no boundary in the scan range.
    """
    weight = metric_weight(model, metric)
    if gain is None:
        def matrix(x: float) -> np.ndarray:
            return state_matrices(model, x)[0]
        sample_time = None
        if boundary is None:
            ob = open_loop_stability_boundary(model)
            if ob is None:
                raise ValueError("the open loop has no stability boundary in the scanned range")
            boundary = ob.lam
    else:
        sp = _plant_for(model, gain, plant)

        def matrix(x: float) -> np.ndarray:
            return delayed_closed_loop_matrix(model, gain, x, sp)
        sample_time = gain.timing.controller_period
        if boundary is None:
            b = delayed_closed_loop_boundary(model, gain, plant=sp)
            if b is None or b.unstable_at_start:
                raise ValueError("the loop has no boundary above a stable range starting at lambda = 0 "
                                 "(pass boundary=... for a loop that is stable only in a window)")
            boundary = b.lam
    tracker = track_critical_pair(matrix, boundary, model.n_dof, weight, sample_time=sample_time, points=points,
                                  state_metric=loop_state_metric(model, gain))
    return tracker, matrix


__all__ = [
    "DEFAULT_DESIGN_FRACTION", "DEFAULT_DESIGN_MODES", "DEFAULT_DESIGN_Q", "MAX_DELAY_SAMPLES", "CommandError",
    "CommandSchedule", "DelayStudyRow", "DelayedController", "DelayedGain", "DelayedRun", "LognormalLatency",
    "LoopTiming", "SampledPlant", "ScheduledCommand", "StabilityRange", "critical_pair_tracker",
    "default_lambda_design", "delay_augmented", "delay_study", "delayed_closed_loop_boundary",
    "delayed_closed_loop_matrix", "delayed_loop_matrix", "delayed_stability_range", "design_delayed_lqr",
    "late_command_boundary", "late_command_growth", "loop_state_metric", "predict_delayed_boundary", "prediction_map",
    "simulate_delayed_loop", "uncompensated_gain",
]
