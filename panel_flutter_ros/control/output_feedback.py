"""Output feedback in the loop, ROS-free: the LQG controller's settings, its design from settings, the law
that answers sensor samples, and the :class:`~panel_flutter_ros.interfaces.design.DesignSummary` it publishes.

The numerics are :mod:`.lqg` (steady-state Kalman filter + sampled LQR with the loop delay); this module
puts them in a running loop the way :mod:`.feedback` does for state feedback:

* :func:`lqg_settings` — the ``feedback`` switch (``state`` | ``lqg``) and the ``lqg.*`` settings;
* :func:`output_feedback_from_settings` — an :class:`OutputFeedback`: the LQR (``q``, ``r``,
  ``lambda_design``, ``actuators``, ``weighting``, ``lqg.modes``) at the controller period, the
  Kalman filter for the sensor layout ``lqg.sensors`` with its analog anti-alias filter, the loop
  delay of the timing settings, and — with ``lqg.schedule`` — the filter's model redesigned at the
  measured lambda on a grid of ``lqg.schedule_step`` (a pure function of the grid point, cached: a
  design computed in the background or on demand is the same design, so runs stay deterministic);
* :class:`OutputFeedbackLaw` — steps the :class:`~.lqg.LqgController` exactly once per controller
  sample, in order; a missing sample (a gap) or an older one (a restarted plant) restarts it from a
  zero estimate; non-finite output is replaced by 0 V (counted); enable switch and ``v_max``;
* :func:`summarize_lqg` — the design summary (``feedback = 'lqg'``): what the monitor learns about it.
"""

from __future__ import annotations

import math
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..interfaces.design import DesignSummary
from ..model.panel import PanelModel
from ..model.sensors import SensorLayoutError, SensorModel, sensor_matrices
from ..settings import Setting
from .delayed import LoopTiming
from .feedback import DESIGN_SETTINGS, loop_timing, parse_actuators
from .lqg import LqgController, LqgDesign, LqgError, design_lqg
from .lqr import design_lqr, modal_basis

__all__ = ["FEEDBACK_KINDS", "LQG_DESIGN_SETTINGS", "OutputFeedback", "OutputFeedbackLaw", "lqg_problem",
           "lqg_settings", "output_feedback_from_settings", "summarize_lqg"]

FEEDBACK_KINDS = ("state", "lqg")
#: settings whose change needs a new LQG design (besides the read-only sensor ones)
LQG_DESIGN_SETTINGS = (*DESIGN_SETTINGS, "lqg.modes", "lqg.noise_fraction", "lqg.model_noise",
                       "lqg.turbulence_intensity", "lqg.turbulence_modes", "lqg.schedule", "lqg.schedule_step")
SCHEDULE_CACHE = 256  # filter designs kept (about 100 kB each for 24 modes and 9 filtered channels)


def lqg_settings(model: PanelModel) -> dict[str, Setting]:
    """The output-feedback settings of the ``controller`` node (defaults: docs/sensors.md §5)."""
    return {
        "feedback": Setting("state", "feedback law: 'state' (LQR on the full state topic) or 'lqg' (Kalman filter + "
                            "LQR on the sensors topic only)", choices=FEEDBACK_KINDS, read_only=True),
        "lqg.sensors": Setting("acc9", "sensor layout the LQG's filter is designed for (the plant's sensors.layout: "
                               "an embedded name or a layout YAML file)", read_only=True),
        "lqg.antialias_hz": Setting(400.0, "the analog anti-alias low-pass of the plant's sensors "
                                    "(sensors.antialias_hz), part of the design model; 0: none", "Hz", lo=0.0, hi=1e6,
                                    read_only=True),
        "lqg.antialias_order": Setting(4, "order of that low-pass (sensors.antialias_order)", lo=1, hi=8,
                                       read_only=True),
        "lqg.modes": Setting(min(24, model.n_dof), "in-vacuo modes of the LQG's design model (regulator and filter)",
                             lo=1, hi=model.n_dof),
        "lqg.noise_fraction": Setting(0.05, "sensor noise the Kalman filter assumes: this fraction of each channel's "
                                      "RMS response predicted at lambda_design", lo=0.0, lo_open=True, hi=10.0),
        "lqg.model_noise": Setting(1e-3, "process noise share spread over every modal state (model error)", lo=0.0,
                                   lo_open=True, hi=1.0),
        "lqg.turbulence_intensity": Setting(5.0, "RMS turbulence pressure the filter assumes (the plant's "
                                            "turbulence_intensity)", "Pa", lo=0.0, hi=1e5),
        "lqg.turbulence_modes": Setting(min(4, model.n_dof), "in-vacuo modes the assumed turbulence forces (the "
                                        "plant's turbulence_modes)", lo=1, hi=model.n_dof),
        "lqg.schedule": Setting(True, "redesign the filter's model at the measured lambda (dynamic_pressure); false: "
                                "fixed at lambda_design"),
        "lqg.schedule_step": Setting(5.0, "lambda grid of the scheduled filter designs", lo=0.0, lo_open=True),
    }


def _layout(model: PanelModel, p: Mapping[str, Any]) -> SensorModel:
    return sensor_matrices(model, str(p["lqg.sensors"]).strip())


def lqg_problem(model: PanelModel, p: Mapping[str, Any]) -> str | None:
    """Why the settings cannot give an LQG design, found without solving a Riccati equation, or None."""
    try:
        sm = _layout(model, p)
    except SensorLayoutError as exc:
        return f"lqg.sensors: {exc}"
    try:
        parse_actuators(p["actuators"])
        modal_basis(model, int(p["lqg.modes"]))
        loop_timing(p)
    except ValueError as exc:
        return str(exc)
    if float(p["sample_time"]) <= 0:
        return "feedback lqg needs a sampled loop: sample_time > 0 (the plant's state period)"
    if sm.n_channels < 1:
        return "lqg.sensors: the layout has no channels"
    if any(k == "accelerometer" for k in sm.layout.kinds) and float(p["lqg.antialias_hz"]) <= 0:
        return ("lqg.antialias_hz: accelerometers without an anti-alias filter make every LQG loop unstable (aliased "
                "high modes, docs/sensors.md §5): give the plant's filter (e.g. 400 Hz)")
    return None


@dataclass
class OutputFeedback:
    """An LQG design from settings, with its filter schedule (see the module docstring)."""

    model: PanelModel
    sensors: SensorModel
    timing: LoopTiming
    base: LqgDesign  # the filter's model at lambda_design
    schedule_step: float | None  # None: fixed filter
    kw: dict[str, Any] = field(default_factory=dict)  # design_lqg arguments of every scheduled design
    failures: int = 0  # scheduled designs that failed (the previous design stayed in use)
    notes: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._cache: OrderedDict[float, LqgDesign] = OrderedDict()
        self._lock = threading.Lock()
        self._failed: set[float] = set()

    @property
    def scheduled(self) -> bool:
        return self.schedule_step is not None

    def grid(self, lam: float) -> float | None:
        """The grid point whose design serves ``lam`` (None: unscheduled, or lambda unknown)."""
        if self.schedule_step is None or not math.isfinite(lam):
            return None
        return max(0.0, self.schedule_step * round(lam / self.schedule_step))

    def design_at(self, lam: float) -> LqgDesign:
        """The design for the measured ``lam`` (the base design when unscheduled or lambda unknown).

        A grid design that cannot be made (Kalman DARE rejected there) falls back to the base design
        (counted in :attr:`failures`, the reason in :attr:`notes`)."""
        g = self.grid(lam)
        if g is None:
            return self.base
        with self._lock:
            d = self._cache.get(g)
            if d is not None:
                self._cache.move_to_end(g)
                return d
            if g in self._failed:
                return self.base
        try:
            d = design_lqg(self.model, self.sensors, lambda_model=g, **self.kw)
        except (LqgError, ValueError) as exc:
            with self._lock:
                if g not in self._failed:
                    self._failed.add(g)
                    self.failures += 1
                    self.notes.append(f"filter design at lambda {g:g} failed, the lambda_design filter serves it: "
                                      f"{exc}")
            return self.base
        with self._lock:
            self._cache[g] = d
            while len(self._cache) > SCHEDULE_CACHE:
                self._cache.popitem(last=False)
        return d

    def cached(self, lam: float) -> bool:
        g = self.grid(lam)
        with self._lock:
            return g is None or g in self._cache or g in self._failed

    def schedule(self) -> Callable[[float], LqgDesign] | LqgDesign:
        """For :func:`~.lqg.lqg_stable_window`: the scheduled design map, or the fixed design."""
        return self.design_at if self.scheduled else self.base

    def describe(self) -> str:
        b = self.base
        aa = (f"{b.antialias.order}th-order {b.antialias.cutoff_hz:g} Hz anti-alias in the model"
              if b.antialias is not None else "no anti-alias filter")
        filt = (f"filter scheduled on the measured lambda (grid {self.schedule_step:g})" if self.scheduled
                else f"filter fixed at lambda {b.lambda_model:g}")
        return (f"LQG on {self.sensors.layout.name} ({self.sensors.n_channels} channels, {aa}), {b.lqr.modes} modes, "
                f"{filt}, {self.timing.describe()}")


def output_feedback_from_settings(model: PanelModel, p: Mapping[str, Any],
                                  turbulence_loads: np.ndarray | None) -> OutputFeedback:
    """The LQG the settings ask for (``turbulence_loads`` F_d (n_dof, n_f) per Pa RMS: the plant's
    turbulence model, :func:`panel_flutter_ros.sim.turbulence.disturbance_matrix`). Raises LqgError
    (a Riccati failure, with the reason) or ValueError."""
    reason = lqg_problem(model, p)
    if reason:
        raise ValueError(reason)
    t0 = time.perf_counter()
    sm = _layout(model, p)
    timing = loop_timing(p)
    lqr = design_lqr(model, parse_actuators(p["actuators"]), float(p["lambda_design"]), float(p["q"]), float(p["r"]),
                     n_modes=int(p["lqg.modes"]), weighting=str(p["weighting"]), sample_time=timing.controller_period)
    if not lqr.ok:
        raise LqgError(f"LQR design failed: {lqr.error}")
    aa = float(p["lqg.antialias_hz"])
    kw: dict[str, Any] = {"lqr": lqr, "sample_time": timing.controller_period, "delay": timing.delay_samples,
                          "turbulence_loads": turbulence_loads,
                          "turbulence_intensity": float(p["lqg.turbulence_intensity"]),
                          "model_noise": float(p["lqg.model_noise"]), "antialias_hz": aa if aa > 0 else None,
                          "antialias_order": int(p["lqg.antialias_order"])}
    base = design_lqg(model, sm, noise_fraction=float(p["lqg.noise_fraction"]), **kw)
    kw["noise_std"] = base.noise_std  # scheduled designs: the same sensors, the same noise
    base.design_time_s = time.perf_counter() - t0
    step = float(p["lqg.schedule_step"]) if p["lqg.schedule"] else None
    return OutputFeedback(model, sm, timing, base, step, kw)


@dataclass
class _Law:
    fb: OutputFeedback
    controller: LqgController
    enabled: bool
    v_max: float
    last_k: int | None = None


class OutputFeedbackLaw:
    """The LQG in the loop (see the module docstring). :meth:`command` answers the sensor sample stamped
    ``stamp_ns`` (None when it is not a controller sample); thread-safe swap of design, enable, limit.

    ``prefetch(lam)``: optional callable run after each command with the measured lambda, to prepare
    the neighbouring filter designs in the background (the node hands it to its worker)."""

    def __init__(self, fb: OutputFeedback, *, enabled: bool = True, v_max: float | None = None,
                 prefetch: Callable[[OutputFeedback, float], None] | None = None):
        self._lock = threading.Lock()
        vm = fb.base.v_max if v_max is None else float(v_max)
        self._law = _Law(fb, self._controller(fb, vm), bool(enabled), vm)
        self.prefetch = prefetch
        self.saturations = 0
        self.nonfinite = 0
        self.gaps = 0
        self.restarts = 0
        self.patch_saturations = np.zeros(fb.base.B.shape[1], dtype=int)

    @staticmethod
    def _controller(fb: OutputFeedback, v_max: float) -> LqgController:
        c = LqgController(fb.base)
        c.v_max = min(v_max, fb.base.v_max)
        return c

    @property
    def feedback(self) -> OutputFeedback:
        return self._law.fb

    @property
    def enabled(self) -> bool:
        return self._law.enabled

    @property
    def v_max(self) -> float:
        return self._law.v_max

    @property
    def n_patches(self) -> int:
        return self._law.fb.base.B.shape[1]

    @property
    def lambda_model(self) -> float:
        """The lambda of the filter's model in use."""
        return self._law.controller.design.lambda_model

    def swap(self, fb: OutputFeedback | None = None, *, enabled: bool | None = None,
             v_max: float | None = None) -> None:
        """Take a new design / enable flag / limit into use at once; a new design or re-enabling starts
        from a zero estimate (the plant applied other commands meanwhile)."""
        with self._lock:
            law = self._law
            new_fb = law.fb if fb is None else fb
            vm = law.v_max if v_max is None else float(v_max)
            on = law.enabled if enabled is None else bool(enabled)
            if fb is not None or (on and not law.enabled):
                self._law = _Law(new_fb, self._controller(new_fb, vm), on, vm)
                if fb is not None:
                    self.patch_saturations = np.zeros(new_fb.base.B.shape[1], dtype=int)
            else:
                law.controller.v_max = min(vm, new_fb.base.v_max)
                self._law = _Law(new_fb, law.controller, on, vm, law.last_k)

    def command(self, y: np.ndarray, stamp_ns: int, lam: float = math.nan) -> np.ndarray | None:
        """Patch voltages [V] answering the sensor sample ``y`` (l,) [SI] stamped ``stamp_ns``, with the
        filter's model at the measured ``lam`` when scheduled; finite, within +-v_max; None when the stamp
        is not a controller sample. Raises ValueError for a wrongly sized or non-finite sample (unchanged)."""
        law = self._law  # one consistent snapshot (swap replaces the object)
        k = law.fb.timing.sample_index(stamp_ns)
        if k is None:
            return None
        ctl = law.controller
        y = np.asarray(y, dtype=float)
        if y.shape != (ctl.design.C.shape[0],) or not np.isfinite(y).all():
            raise ValueError(f"sensor sample must hold {ctl.design.C.shape[0]} finite values")
        if not law.enabled:
            return np.zeros(self.n_patches)
        if law.last_k is not None and k != law.last_k + 1:
            # the recursion keeps the commands in flight: a skipped sample (or a restarted plant) breaks it
            if k > law.last_k:
                self.gaps += 1
            else:
                self.restarts += 1
            ctl.reset()
        law.last_k = k
        ctl.set_design(law.fb.design_at(lam))
        sat = ctl.saturations
        u = ctl.step(y)
        if not np.all(np.isfinite(u)):
            self.nonfinite += 1
            ctl.reset()
            u = np.zeros(self.n_patches)
        elif ctl.saturations > sat:
            self.saturations += 1
            self.patch_saturations += np.abs(u) >= ctl.v_max * (1 - 1e-12)
        if self.prefetch is not None and law.fb.scheduled:
            self.prefetch(law.fb, lam)
        return u


def summarize_lqg(model: PanelModel, fb: OutputFeedback, *, enabled: bool, v_max: float, generation: int,
                  **extra: Any) -> DesignSummary:
    """The DesignSummary of an LQG design (``feedback = 'lqg'``; ``gain`` is its regulator on the nodal state,
    for information: the command comes from the filter's estimate, not from the state)."""
    b, t = fb.base, fb.timing
    lqr = b.lqr
    lay = lqr.layout
    labels = list(model.labels)
    boundary_kind = (f"stability of the sampled-data loop of the full model with the LQG (spectral radius = 1, "
                     f"ZOH every {t.controller_period:g} s, command {t.delay_samples} period(s) late, "
                     f"{'filter scheduled on lambda' if fb.scheduled else 'filter fixed'}, "
                     "control and observation spillover included)")
    aa = b.antialias
    return DesignSummary(
        panel=model.config.name, enabled=bool(enabled), lambda_design=lqr.lambda_design, q=lqr.q, r=lqr.r,
        weighting=lqr.weighting, modes=lqr.modes, sample_time=t.state_period, layout=lay.name,
        elements=[int(e) for e in lay.elements], patch_labels=list(lay.labels), v_max=float(v_max),
        state_labels=labels + [f"{s}_dot" for s in labels], gain=lqr.gain, delay_samples=t.delay_samples,
        controller_period=t.controller_period_samples, delay_gain=None, design_kind=f"output feedback: {fb.describe()}",
        parameter_name=model.aero.parameter_name, generation=generation, boundary_kind=boundary_kind,
        riccati_residual=None if not math.isfinite(lqr.riccati_residual) else float(lqr.riccati_residual),
        design_time_s=b.design_time_s, feedback="lqg", sensors=fb.sensors.layout.name,
        sensor_channels=list(fb.sensors.channel_names), antialias_hz=0.0 if aa is None else float(aa.cutoff_hz),
        filter_schedule=(f"scheduled on the measured lambda, grid {fb.schedule_step:g}" if fb.scheduled
                         else f"fixed at lambda {b.lambda_model:g}"), **extra)
