"""The controller's run-time side, ROS-free: its settings, designs from settings, the feedback law with
its guards, the :class:`~panel_flutter_ros.interfaces.design.DesignSummary` it publishes, and the
reverse (a summary -> the gain, for the monitor).

A design is a :class:`~.delayed.DelayedGain` for the loop timing of the settings (state period
``sample_time``, controller every ``controller_period_samples`` states, command applied
``delay_samples`` controller periods after its state — :mod:`.delayed` defines the timing the plant
implements). ``delay_samples = 0`` with one state per period is the lock-step loop of
:func:`~.lqr.design_lqr`. The ``controller`` node (:mod:`panel_flutter_ros.ros.controller`) only
wires these to topics.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..interfaces.design import DesignSummary
from ..model.bounds import MAX_DISPLACEMENT
from ..model.panel import PanelModel
from ..settings import Setting
from .actuators import actuator_layout, parse_layout
from .delayed import (
    DEFAULT_DESIGN_MODES,
    DelayedController,
    DelayedGain,
    LoopTiming,
    default_lambda_design,
    design_delayed_lqr,
    uncompensated_gain,
)
from .lqr import ControllerDesign, admissible_mode_count, design_lqr, modal_basis

__all__ = ["DESIGN_SETTINGS", "FeedbackLaw", "controller_settings", "design_from_settings", "design_problem",
           "gain_from_summary", "loop_timing", "summarize"]

# Defaults: the deployment the launch file uses — plant and controller in one process, command
# applied one 0.5 ms period after its state (docs/control_study.md §11: 8 modes, q = 3e6 at
# lambda_d = 410 on ss_square raise the delayed loop's boundary from 545.45 to 994.4, +82 %).
# Lock-step runs (config/params/lockstep.yaml) use delay_samples 0 and q = 3e7: boundary 1229.5.
DEFAULT_Q = 3.0e6
DEFAULT_DELAY_SAMPLES = 1
DEFAULT_SAMPLE_TIME = 5.0e-4  # the plant's default state period (publish_rate 2000 Hz)

#: settings whose change needs a new design
DESIGN_SETTINGS = ("q", "r", "lambda_design", "actuators", "weighting", "modes", "sample_time",
                   "controller_period_samples", "delay_samples")


def controller_settings(model: PanelModel, lambda_coalescence: float | None) -> dict[str, Setting]:
    """The controller's settings; defaults from the panel (design point 0.8 x the coalescence boundary).

    Read-only (a peer cannot change them at run time): the fail-safes ``v_max``, ``state_timeout``
    and ``max_displacement`` (states beyond that scale are rejected), the patch layout (hardware; a
    layout the plant does not have would make it reject every command) and the loop timing the
    plant fixes at start (``controller_period_samples``, ``delay_samples``: a design for another
    delay than the plant applies can destabilize the loop). The design's tuning (``q``, ``r``,
    ``lambda_design``, ``modes``, ``weighting``, ``sample_time``) and ``enabled`` stay settable:
    every change is designed and published (controller/design).
    """
    cfg = model.config
    acts = cfg.piezo.actuators
    acts = acts if isinstance(acts, str) else ",".join(str(int(e)) for e in acts)
    unit = model.aero.parameter_unit
    lam_d = default_lambda_design(lambda_coalescence) if lambda_coalescence else 0.0
    return {
        "enabled": Setting(True, "apply the feedback (false: zero volts)"),
        "q": Setting(DEFAULT_Q, "LQR state weight (Q = q I or q blkdiag(Omega^2, I), modal units)", lo=0.0,
                     lo_open=True),
        "r": Setting(1.0, "LQR input weight (R = r I)", "1/V^2", lo=0.0, lo_open=True),
        "lambda_design": Setting(lam_d, "design dynamic-pressure parameter (default: 0.8 x the coalescence "
                                 "boundary)", unit, lo=0.0),
        "modes": Setting(admissible_mode_count(model, min(DEFAULT_DESIGN_MODES, model.n_dof)),
                         "in-vacuo modes retained in the design model (a count that keeps degenerate pairs whole)",
                         lo=1, hi=model.n_dof),
        "sample_time": Setting(DEFAULT_SAMPLE_TIME, "the plant's state period 1/publish_rate, the loop's time base "
                               "(discrete-time design on the exact ZOH model); 0 = continuous-time design "
                               "(analysis only: no delay, every state answered)", "s", lo=0.0),
        "controller_period_samples": Setting(1, "the controller acts on every N-th state (stamps multiple of N "
                                             "sample_time); must match the plant (read-only there): set at start",
                                             lo=1, hi=10_000, read_only=True),
        "delay_samples": Setting(DEFAULT_DELAY_SAMPLES, "controller periods between a state and the slot where the "
                                 "plant applies its command (the latency budget); the design compensates it; must "
                                 "match the plant (read-only there): set at start", lo=0, hi=256, read_only=True),
        "weighting": Setting("identity", "state weighting", choices=("identity", "energy")),
        "actuators": Setting(acts, "piezo patch layout: all, end, interior or element numbers such as '1,2,13' "
                             "or '1-4 13-16' (must match the plant; hardware: set at start)", read_only=True),
        "v_max": Setting(float(cfg.piezo.v_max), "saturation voltage (at most the panel's piezo.v_max); set at "
                         "start", "V", lo=0.0, lo_open=True, hi=float(cfg.piezo.v_max), read_only=True),
        "state_timeout": Setting(0.05, "state older than this (wall clock): zero volts (fail-safe); set at start",
                                 "s", lo=0.0, lo_open=True, read_only=True),
        "max_displacement": MAX_DISPLACEMENT,
        "predict_boundary": Setting(True, "compute the closed-loop stability boundary of each design "
                                    "(background, seconds)"),
    }


def parse_actuators(text: str) -> str | list[int]:
    """The ``actuators`` setting -> layout (``'all'`` ..., or 1-based element numbers); raises ValueError."""
    return parse_layout(str(text).strip().strip("[]()"))


def loop_timing(p: Mapping[str, Any]) -> LoopTiming:
    """The loop timing of the settings (a continuous design: the plant's default state period, no delay)."""
    dt = float(p["sample_time"])
    return LoopTiming(dt if dt > 0 else DEFAULT_SAMPLE_TIME, int(p["controller_period_samples"]),
                      int(p["delay_samples"]))


def design_problem(model: PanelModel, p: Mapping[str, Any]) -> str | None:
    """Why the settings cannot give a design, found without solving a Riccati equation (the checks
    :func:`design_lqr` makes first: layout, retained modes, timing), or None. Cheap: for a parameter callback."""
    try:
        actuator_layout(model, parse_actuators(p["actuators"]))
        modal_basis(model, int(p["modes"]))
        loop_timing(p)
    except ValueError as exc:
        return str(exc)
    if float(p["sample_time"]) == 0 and (int(p["delay_samples"]) or int(p["controller_period_samples"]) != 1):
        return "a continuous-time design (sample_time = 0) has no loop delay: delay_samples 0, controller period 1"
    return None


def design_from_settings(model: PanelModel, p: Mapping[str, Any]) -> DelayedGain:
    """The design the settings ask for; raises LqrError (a Riccati failure, with the reason) or ValueError."""
    kw = dict(actuators=parse_actuators(p["actuators"]), lambda_design=float(p["lambda_design"]), q=float(p["q"]),
              r=float(p["r"]), n_modes=int(p["modes"]), weighting=str(p["weighting"]))
    timing = loop_timing(p)
    if float(p["sample_time"]) == 0:
        return uncompensated_gain(design_lqr(model, **kw).require(), timing)
    return design_delayed_lqr(model, timing=timing, **kw)


def design_kind(gain: DelayedGain) -> str:
    b = gain.base
    if not b.sampled:
        return "continuous-time"
    t = gain.timing
    return (f"discrete-time (ZOH, {t.controller_period:g} s, delay {t.delay_samples} period(s)"
            f"{', compensated' if gain.compensated else ''})")


def summarize(model: PanelModel, gain: DelayedGain, *, enabled: bool, v_max: float, generation: int,
              **extra: Any) -> DesignSummary:
    """The DesignSummary of a design (``extra``: prediction, lambda_cr_*, counters ...)."""
    b, t = gain.base, gain.timing
    lay = b.layout
    boundary_kind = (f"stability of the sampled-data loop (spectral radius = 1 on the full model, ZOH every "
                     f"{t.controller_period:g} s, command {t.delay_samples} period(s) late, gain fixed)" if b.sampled
                     else "stability (max Re(s)/|s| = 0 on the full model, gain fixed)")
    labels = list(model.labels)
    return DesignSummary(
        panel=model.config.name, enabled=bool(enabled), lambda_design=b.lambda_design, q=b.q, r=b.r,
        weighting=b.weighting, modes=b.modes, sample_time=t.state_period if b.sampled else 0.0,
        layout=lay.name, elements=[int(e) for e in lay.elements], patch_labels=list(lay.labels), v_max=float(v_max),
        state_labels=labels + [f"{s}_dot" for s in labels], gain=gain.gain_x, delay_samples=t.delay_samples,
        controller_period=t.controller_period_samples, delay_gain=gain.gain_u if t.delay_samples else None,
        design_kind=design_kind(gain), parameter_name=model.aero.parameter_name, generation=generation,
        boundary_kind=boundary_kind,
        riccati_residual=None if not math.isfinite(gain.riccati_residual) else float(gain.riccati_residual),
        design_time_s=gain.design_time_s, **extra)


def gain_from_summary(model: PanelModel, design: DesignSummary) -> DelayedGain:
    """The feedback law a design summary describes, on ``model`` (for the monitor's closed-loop model).

    Raises ValueError when the summary does not fit the panel (DOF labels, elements, gain rows).
    """
    n = model.n_dof
    if design.n_dof != n or design.dof_labels != list(model.labels):
        raise ValueError("design state_labels do not match this panel's DOF labels "
                         f"(expected [W; W'] over {n} DOFs such as {model.labels[0]!r})")
    layout = actuator_layout(model, list(design.elements))
    m = layout.n_patches
    if m != design.gain.shape[0]:
        raise ValueError(f"design gain has {design.gain.shape[0]} rows but the layout has {m} patches")
    sampled = design.sample_time > 0
    timing = LoopTiming(design.sample_time if sampled else DEFAULT_SAMPLE_TIME, design.controller_period,
                        design.delay_samples)
    base = ControllerDesign(layout=layout, lambda_design=design.lambda_design, q=design.q, r=design.r,
                            modes=design.modes, weighting=design.weighting, method="summary", basis="modal",
                            dof_labels=list(model.labels), sample_time=timing.controller_period if sampled else None,
                            gain=design.gain)
    gain_u = design.delay_gain if design.delay_samples else np.zeros((m, 0))
    return DelayedGain(timing=timing, base=base, gain_x=design.gain, gain_u=gain_u,
                       compensated=design.delay_samples > 0)


@dataclass
class _Law:
    gain: DelayedGain
    controller: DelayedController
    enabled: bool


class FeedbackLaw:
    """The controller's law in the loop: a :class:`~.delayed.DelayedController` (commands in flight, guards
    before saturation: never a non-finite voltage), an enable switch, and an atomic swap of the design.

    :meth:`command` answers a state stamped ``stamp_ns``; it returns None for a state that is not a
    controller sample (stamp not a multiple of the controller period). Disabled: zero volts, and the
    commands in flight are forgotten (the plant applies zeros).
    """

    def __init__(self, gain: DelayedGain, *, enabled: bool = True, v_max: float | None = None):
        self._lock = threading.Lock()
        self._law = _Law(gain, DelayedController(gain, v_max), bool(enabled))

    @property
    def gain(self) -> DelayedGain:
        return self._law.gain

    @property
    def design(self) -> ControllerDesign:
        return self._law.gain.base

    @property
    def controller(self) -> DelayedController:
        return self._law.controller

    @property
    def enabled(self) -> bool:
        return self._law.enabled

    @property
    def v_max(self) -> float:
        return self._law.controller.v_max

    @property
    def saturations(self) -> int:
        return self._law.controller.saturations

    @property
    def nonfinite(self) -> int:
        return self._law.controller.guarded

    @property
    def patch_saturations(self) -> np.ndarray:
        return self._law.controller.patch_saturations

    def swap(self, gain: DelayedGain | None = None, *, enabled: bool | None = None, v_max: float | None = None) -> None:
        """Take a new design / enable flag / limit into use at once (the next command uses them)."""
        with self._lock:
            law = self._law
            new_gain = law.gain if gain is None else gain
            vm = law.controller.v_max if v_max is None else float(v_max)
            on = law.enabled if enabled is None else bool(enabled)
            if gain is not None or vm != law.controller.v_max or (on and not law.enabled):
                ctl = DelayedController(new_gain, vm)  # fresh commands in flight (zeros, as the plant applied)
                if gain is None:  # keep the counters across a limit change
                    ctl.saturations, ctl.guarded = law.controller.saturations, law.controller.guarded
                    ctl.patch_saturations = law.controller.patch_saturations
            else:
                ctl = law.controller
            self._law = _Law(new_gain, ctl, on)

    def command(self, x: np.ndarray, stamp_ns: int) -> np.ndarray | None:
        """Patch voltages [V] (m,) answering the state ``x = [W; W']`` stamped ``stamp_ns``: finite, within
        +-v_max; None when the stamp is not a controller sample."""
        law = self._law  # one consistent snapshot (swap replaces the object)
        k = law.gain.timing.sample_index(stamp_ns)
        if k is None:
            return None
        if not law.enabled:
            return np.zeros(law.gain.n_patches)
        try:
            return law.controller.step(x, sample=k)
        except ValueError:  # an older sample than the last (a restarted plant): start over
            law.controller.reset()
            return law.controller.step(x, sample=k)
