"""The plant simulator core (DESIGN §2 "Plant"), ROS-free.

Model ``M W'' + C(lambda) W' + K(lambda) W = E u + f_d(t)`` on the free DOFs of a
:class:`~panel_flutter_ros.model.panel.PanelModel`, state ``x = [W; W']``, ``u`` the patch
voltages [V], ``f_d`` the turbulence load (:mod:`.turbulence`). Integration is exact: with the
internal step ``dt`` the augmented system is discretized by the matrix exponential (zero-order
hold on the command and on the disturbance over each internal step)::

    x[j+1] = Ad x[j] + Bd [u[j]; d[j]]

and one publish period of ``N = 1 / (publish_rate dt)`` internal steps is a single product with
the period matrix ``[Ad^N | Ad^(N-1) Bd | ... | Bd]`` (:func:`period_matrix`), cached per lambda.
During a ramp (``lambda_rate != 0``) the dynamics use lambda quantized on the grid
``anchor + k lambda_tolerance`` (model error <= tolerance / 2; the next grid point is prepared in
a worker thread); otherwise the exact value. Lambda is held over each publish period.

**Command timing** (:class:`CommandSchedule`; the rule is
:class:`panel_flutter_ros.control.delayed.CommandSchedule`, the loop the controller's design assumes).
The controller acts on every ``controller_period_samples`` (N) state, the ones stamped at multiples
of ``Tc = N T`` (T the state period), and its command answering the state stamped ``t_k`` acts over
the slot ``[t_k + d Tc, t_k + (d+1) Tc)`` (``d = delay_samples``), held until the next slot.
Commands change only at slot starts: there the newest arrived command whose slot has begun takes
over; a late one misses its slot (the previous is held; counted). A command's age is measured from
its receive time — never from a stamp the sender chose — and an echoed stamp of a state this plant
did not publish (e.g. from the future) is rejected; older than ``command_timeout`` (sim seconds):
0 V instead (fail-safe).

**Lock-step** (``lock_step``): after publishing the state stamped ``t_k`` the node waits for the
command echoing ``t_k`` (:meth:`CommandSchedule.wait_for_answer`) before the next period, so a
closed-loop run is deterministic and reproduces the offline simulation exactly.

**Divergence guard**: when ``max |w|`` exceeds ``divergence_limit`` [m] or the state would not be
finite, the state is held (no NaN is ever produced) until :meth:`PlantSimulator.reset`.

The ROS node (:mod:`panel_flutter_ros.ros.plant`) paces this to the wall clock, waits in
lock-step, and publishes; everything numerical happens here.
"""

from __future__ import annotations

import bisect
import math
import threading
from collections import OrderedDict
from collections.abc import Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..analysis.flutter import default_lambda_max
from ..analysis.statespace import discretize, state_matrices
from ..config import ConfigError
from ..control import ActuatorLayout, Impulse, actuator_layout, parse_layout
from ..control.delayed import CommandSchedule as SlotSchedule
from ..control.delayed import LoopTiming
from ..interfaces.command import CommandError
from ..model.factory import with_flight
from ..model.panel import PanelModel
from ..settings import Setting
from .sensors import SensorChain, check_sensor_settings, sensor_chain, sensor_settings
from .turbulence import Turbulence, disturbance_matrix

__all__ = ["CommandSchedule", "PlantSimulator", "Structure", "period_matrix", "plant_matrices", "plant_settings",
           "quantized_lambda"]

CACHE_SIZE = 128  # discretizations kept (128 x 228 doubles each on the 4x4 panel at 5 steps: ~230 kB)
#: settings whose change rebuilds the discretization structure (expensive: done off the stepping thread)
STRUCTURAL = ("mach", "speed_of_sound", "actuators", "dt", "publish_rate", "turbulence_modes")


# ----------------------------------------------------------------------------------- settings
def plant_settings(model: PanelModel) -> dict[str, Setting]:
    """The plant's settings (ROS parameters of the ``plant`` node); defaults from the panel file.

    Read-only (fixed at start, a peer cannot change them at run time): the protections
    (``command_timeout``, ``divergence_limit``, ``lambda_max``), the hardware (``actuators``) and
    what the controller's design assumes about the loop (``dt``, ``publish_rate``,
    ``controller_period_samples``, ``delay_samples``). The flight condition (``lambda``,
    ``lambda_rate``, ``mach``) stays settable: it is the experiment, bounded by ``lambda_max``.
    """
    cfg = model.config
    acts = cfg.piezo.actuators
    acts = acts if isinstance(acts, str) else ",".join(str(int(e)) for e in acts)
    unit = model.aero.parameter_unit
    name = model.aero.parameter_name
    return {
        "lambda": Setting(float(cfg.aero.dynamic_pressure), f"dynamic-pressure parameter ({name}) of the flight "
                          "condition; setting it restarts the ramp from this value", unit, lo=0.0),
        "lambda_rate": Setting(0.0, "lambda ramp rate per second of simulation time (0: steady)", "1/s"),
        "lambda_max": Setting(default_lambda_max(model), "upper limit of lambda (the ramp stops there; a larger "
                              "lambda is rejected); default: the end of the suite's boundary scans, 10x the two-mode "
                              "estimate; set at start", unit, lo=0.0, read_only=True),
        "lambda_tolerance": Setting(0.5, "lambda grid step of the discretization during a ramp "
                                    "(model error <= tolerance/2)", unit, lo=0.0, lo_open=True),
        "mach": Setting(float(cfg.aero.mach), "Mach number of the flow"),
        "speed_of_sound": Setting(float(cfg.aero.speed_of_sound), "speed of sound", "m/s", lo=0.0, lo_open=True),
        "dt": Setting(1e-4, "internal integration step (exact ZOH discretization); set at start", "s", lo=0.0,
                      lo_open=True, hi=0.01, read_only=True),
        "publish_rate": Setting(2000.0, "state publication rate (simulation time); 1/(publish_rate dt) must "
                                "be an integer; the sample rate a discrete-time controller is designed for: set at "
                                "start", "Hz", lo=0.0, lo_open=True, read_only=True),
        "pressure_rate": Setting(100.0, "dynamic_pressure publication rate (simulation time)", "Hz", lo=0.0,
                                 lo_open=True),
        "applied_rate": Setting(200.0, "applied_command publication rate (simulation time; what the plant applied, "
                                "the monitor's evidence that a loop is closed); 0: off", "Hz", lo=0.0),
        "publish_clock": Setting(True, "publish /clock with the simulation time while the stamps are simulation "
                                 "time (the plant node's time_base)"),
        "clock_rate": Setting(100.0, "/clock publication rate (simulation time)", "Hz", lo=0.0, lo_open=True),
        "real_time_factor": Setting(1.0, "simulation speed relative to the wall clock; 0: as fast as possible",
                                    "-", lo=0.0, hi=1000.0),
        "stop_time": Setting(0.0, "stop stepping once the simulation time reaches this (0: run until stopped)", "s",
                             lo=0.0),
        "turbulence_intensity": Setting(5.0, "RMS of the turbulence pressure field over the panel (0: off)", "Pa",
                                        lo=0.0),
        "turbulence_seed": Setting(0, "seed of the turbulence generator (re-seeds at once)", lo=0),
        "turbulence_modes": Setting(4, "number of lowest in-vacuo modes the turbulence forces", lo=1,
                                    hi=model.n_dof),
        "turbulence_cutoff": Setting(400.0, "cutoff of the turbulence low-pass (2nd-order Butterworth); below "
                                     "publish_rate/2", "Hz", lo=0.0, lo_open=True),
        "lock_step": Setting(False, "wait for the controller's answer to every state (deterministic closed loop)"),
        "lock_step_timeout": Setting(0.5, "lock-step: re-publish the state if no answer within this wall time",
                                     "s", lo=0.0, lo_open=True),
        "controller_period_samples": Setting(1, "the controller acts on every N-th state (stamps multiple of N state "
                                             "periods): commands change only at those slot starts; must match the "
                                             "controller", lo=1, hi=10_000, read_only=True),
        "delay_samples": Setting(1, "controller periods between a state and the slot where its command is applied "
                                 "(the controller design's loop delay); must match the controller", lo=0, hi=256,
                                 read_only=True),
        "command_timeout": Setting(0.05, "a command received longer ago than this (simulation time) is replaced "
                                   "by 0 V (fail-safe); set at start", "s", lo=0.0, lo_open=True, read_only=True),
        "divergence_limit": Setting(0.01, "max |w| above which the simulation holds and reports ERROR (guard); "
                                    "set at start", "m", lo=0.0, lo_open=True, read_only=True),
        "actuators": Setting(acts, "piezo patch layout: all, end, interior or element numbers such as "
                             "'1,2,13' or '1-4 13-16' (must match the controller; hardware: set at start)",
                             read_only=True),
        "impulse_magnitude": Setting(0.01, "impulse of the ~/impulse point force", "N s"),
        "impulse_x": Setting(0.25, "impulse point: fraction of the panel length along the flow", lo=0.0, hi=1.0),
        "impulse_y": Setting(0.25, "impulse point: fraction of the panel width across the flow", lo=0.0, hi=1.0),
        **sensor_settings(),
    }


def check_settings(model: PanelModel, merged: Mapping[str, Any], changed: Mapping[str, Any]) -> str | None:
    """Reason the combination of plant settings is invalid, or None (each value is already in range)."""
    if merged["lambda"] > merged["lambda_max"]:
        return f"lambda ({merged['lambda']:g}) must not exceed lambda_max ({merged['lambda_max']:g})"
    ratio = 1.0 / (merged["publish_rate"] * merged["dt"])
    if ratio < 1.0 - 1e-9 or abs(ratio - round(ratio)) > 1e-6 * ratio:
        return (f"publish_rate ({merged['publish_rate']:g} Hz) x dt ({merged['dt']:g} s) must give an integer "
                f"number of internal steps per state (1/(rate dt) = {ratio:.6g})")
    nyq = 0.5 * min(merged["publish_rate"], 1.0 / merged["dt"])
    if merged["turbulence_cutoff"] >= nyq:
        return (f"turbulence_cutoff ({merged['turbulence_cutoff']:g} Hz) must be below the Nyquist frequency "
                f"of the state rate ({nyq:g} Hz)")
    if not math.isfinite(merged["impulse_magnitude"]):
        return "impulse_magnitude must be finite"
    if "mach" in changed or "speed_of_sound" in changed:
        try:
            with_flight(model, float(merged["mach"]), float(merged["speed_of_sound"]))
        except ConfigError as exc:
            return f"mach/speed_of_sound: {exc}"
    if "actuators" in changed:
        try:
            actuator_layout(model, parse_layout(str(merged["actuators"]).strip().strip("[]()")))
        except ValueError as exc:
            return f"actuators: {exc}"
    return check_sensor_settings(model, merged, changed)


# ----------------------------------------------------------------------------------- numerics
def plant_matrices(model: PanelModel, lam: float, E: np.ndarray, F_d: np.ndarray,
                   dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH discretization ``(Ad, Bd)`` at ``lam`` over ``dt``; inputs ``[u (m,); d (r,)]``."""
    S, B = state_matrices(model, lam, np.hstack([E, F_d]))
    return discretize(S, B, dt)


def quantized_lambda(lam: float, anchor: float, tol: float, ramping: bool) -> float:
    """Lambda the dynamics use: ``lam`` itself unless ramping, else the nearest grid point ``anchor + k tol``."""
    if not ramping:
        return float(lam)
    return float(anchor + tol * round((lam - anchor) / tol))


def period_matrix(Ad: np.ndarray, Bd: np.ndarray, n_sub: int) -> np.ndarray:
    """``[Ad^N | Ad^(N-1) Bd | ... | Bd]``: one publish period of ``N`` internal steps,
    ``x[k+1] = P @ [x[k]; w_0; ...; w_(N-1)]`` with ``w_j`` the step inputs ``[u_j; d_j]``."""
    blocks = [Bd]
    for _ in range(n_sub - 1):
        blocks.append(Ad @ blocks[-1])
    AN = np.linalg.matrix_power(Ad, n_sub)
    return np.ascontiguousarray(np.hstack([AN, *blocks[::-1]]))


class _Discretizer:
    """Per-lambda cache of the period matrix for one (model, layout, turbulence, dt, steps per period)."""

    def __init__(self, model: PanelModel, E: np.ndarray, F_d: np.ndarray, dt: float, n_sub: int,
                 pool: ThreadPoolExecutor | None, sensors: SensorChain | None = None):
        self.model, self.E, self.F_d, self.dt, self.n_sub = model, E, F_d, dt, n_sub
        # with an analog anti-alias filter its states advance with the plant's (one matrix exponential)
        self.sensors = sensors if sensors is not None and sensors.n_filter else None
        self._cache: OrderedDict[float, np.ndarray] = OrderedDict()
        self._futures: dict[float, Future] = {}
        self._lock = threading.Lock()
        self._pool = pool
        self.computed = 0

    def _compute(self, lam: float) -> np.ndarray:
        if self.sensors is None:
            Ad, Bd = plant_matrices(self.model, lam, self.E, self.F_d, self.dt)
        else:
            S, B = state_matrices(self.model, lam, np.hstack([self.E, self.F_d]))
            Ad, Bd = discretize(*self.sensors.augment(S, B, lam), self.dt)
        AB = period_matrix(Ad, Bd, self.n_sub)
        with self._lock:
            self._cache[lam] = AB
            self._cache.move_to_end(lam)
            while len(self._cache) > CACHE_SIZE:
                self._cache.popitem(last=False)
            self._futures.pop(lam, None)
            self.computed += 1
        return AB

    def get(self, lam: float) -> np.ndarray:
        with self._lock:
            AB = self._cache.get(lam)
            if AB is not None:
                self._cache.move_to_end(lam)
                return AB
            fut = self._futures.get(lam)
        if fut is not None:
            return fut.result()
        return self._compute(lam)

    def prefetch(self, lam: float) -> None:
        if self._pool is None:
            return
        with self._lock:
            if lam in self._cache or lam in self._futures:
                return
            try:
                self._futures[lam] = self._pool.submit(self._compute, lam)
            except RuntimeError:  # pool shut down
                pass


@dataclass
class Structure:
    """What changes only with mach, speed of sound, actuators, dt, publish rate or turbulence modes."""

    model: PanelModel
    layout: ActuatorLayout
    F_d: np.ndarray
    disc: _Discretizer
    n_sub: int
    dt_ns: int
    sensors: SensorChain | None = None  # the virtual sensors (None: off)

    @property
    def period_ns(self) -> int:
        return self.n_sub * self.dt_ns

    @property
    def n_filter(self) -> int:
        """Anti-alias filter states advanced with the plant's."""
        return 0 if self.sensors is None else self.sensors.n_filter


def build_structure(base: PanelModel, p: Mapping[str, Any], pool: ThreadPoolExecutor | None = None) -> Structure:
    """The discretization structure for settings ``p`` (raises ConfigError / ValueError)."""
    model = with_flight(base, float(p["mach"]), float(p["speed_of_sound"]))
    layout = actuator_layout(model, parse_layout(str(p["actuators"]).strip().strip("[]()")))
    F_d = disturbance_matrix(model, int(p["turbulence_modes"]))
    n_sub = max(1, round(1.0 / (p["publish_rate"] * p["dt"])))
    dt_ns = max(1, round(p["dt"] * 1e9))
    sensors = sensor_chain(model, p, layout.E, F_d, n_sub * dt_ns) if "sensors.layout" in p else None
    return Structure(model, layout, F_d, _Discretizer(model, layout.E, F_d, float(p["dt"]), n_sub, pool, sensors),
                     n_sub, dt_ns, sensors)


# ----------------------------------------------------------------------------------- commands
@dataclass
class CommandStats:
    received: int = 0
    rejected: int = 0
    clipped: int = 0
    on_time: int = 0  # slots whose own command had arrived by the slot start
    late: int = 0  # slots whose own command had not arrived (the previous one was held)
    superseded: int = 0  # commands replaced before their slot was used
    dropped: int = 0  # commands dropped from a flooded queue
    stale_periods: int = 0  # state periods with 0 V because the held command was older than the timeout


class CommandSchedule:
    """The plant side of the command slot rule (:class:`panel_flutter_ros.control.delayed.CommandSchedule`,
    the rule the controller's design assumes), with what a plant facing the network needs on top:
    thread safety, answers accepted only to states this plant published (a stamp from the future or a
    forged one is rejected), clipping at ``v_max`` (counted), lock-step waiting, statistics.

    ``submit`` is called from the receiving thread, :meth:`take` from the stepping thread.
    """

    def __init__(self, n_patches: int, v_max: float, timing: LoopTiming, timeout_ns: int):
        self.m = int(n_patches)
        self.v_max = float(v_max)
        self.timing = timing
        self.timeout_ns = int(timeout_ns)
        self._cv = threading.Condition()
        self._slots = SlotSchedule(timing, timeout_ns=self.timeout_ns)
        self._hold: np.ndarray | None = None  # voltages over the current slot
        self._published: list[int] = []  # stamps of published controller samples (sorted)
        self._answered: set[int] = set()
        self.stats = CommandStats()
        self.stale = False
        self._had_command = False

    @property
    def condition(self) -> threading.Condition:
        return self._cv

    def published(self, stamp_ns: int) -> None:
        """A state stamped ``stamp_ns`` was published (answers may now echo it, if it is a controller sample)."""
        if self.timing.sample_index(stamp_ns) is None:
            return
        with self._cv:
            if not self._published or stamp_ns > self._published[-1]:
                self._published.append(stamp_ns)
                if len(self._published) > 4096:
                    old = self._published[:2048]
                    del self._published[:2048]
                    self._answered.difference_update(old)

    def clear(self) -> None:
        """Forget every command (reset)."""
        with self._cv:
            self._slots = SlotSchedule(self.timing, timeout_ns=self.timeout_ns)
            self._hold = None
            self.stale = False
            self._had_command = False
            self._cv.notify_all()

    def submit(self, u: np.ndarray, echo_ns: int | None, received_ns: int) -> str | None:
        """Queue a command received at sim time ``received_ns``; returns the reason it was rejected, or None."""
        u = np.asarray(u, dtype=float)
        if u.shape != (self.m,) or not np.all(np.isfinite(u)):
            self.stats.rejected += 1
            return f"expected {self.m} finite voltages"
        if echo_ns is None:
            self.stats.rejected += 1
            return "a command must answer a state (layout label state_stamp_ns=...): ignored"
        with self._cv:
            k = bisect.bisect_left(self._published, echo_ns)
            if k == len(self._published) or self._published[k] != echo_ns:
                self.stats.rejected += 1
                newest = self._published[-1] if self._published else None
                when = ("from the future" if newest is None or echo_ns > newest else
                        "not a controller sample" if self.timing.sample_index(echo_ns) is None else
                        "older than the states the plant remembers (a very late answer)" if k == 0 else
                        "not a published state")
                return (f"echoed state stamp {echo_ns} ns is {when} (newest published controller sample "
                        f"{'none' if newest is None else newest} ns): command ignored")
            if np.any(np.abs(u) > self.v_max):
                self.stats.clipped += 1
                u = np.clip(u, -self.v_max, self.v_max)
            try:
                self._slots.submit(echo_ns, u, received_ns)
            except CommandError as exc:
                self.stats.rejected += 1
                return str(exc)
            self.stats.received += 1
            self._answered.add(echo_ns)
            self._cv.notify_all()
        return None

    def answered(self, echo_ns: int) -> bool:
        with self._cv:
            return echo_ns in self._answered

    def wait_for_answer(self, echo_ns: int, timeout_s: float, interrupted: threading.Event) -> bool:
        """Block until a command echoing ``echo_ns`` was received, ``timeout_s`` passed or ``interrupted`` is set."""
        import time

        deadline = time.monotonic() + timeout_s
        with self._cv:
            while echo_ns not in self._answered:
                if interrupted.is_set():
                    return False
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False
                self._cv.wait(min(remaining, 0.05))
        return True

    def take(self, t0_ns: int, n_sub: int) -> np.ndarray:
        """Voltages held over each internal step of the state period starting at ``t0_ns`` (n_sub, m).

        Commands change only at slot starts (multiples of the controller period): there the newest
        arrived command whose slot has begun takes over; 0 V when none, or when it is older than the
        timeout (by its arrival).
        """
        with self._cv:
            if t0_ns % self.timing.controller_period_ns == 0:
                before = (self._slots.on_time, self._slots.late, self._slots.superseded, self._slots.dropped)
                cur = self._slots.advance(t0_ns)
                if cur is not None:
                    self._had_command = True
                if self._had_command:  # slots before the first command are neither late nor on time
                    self.stats.on_time += self._slots.on_time - before[0]
                    self.stats.late += self._slots.late - before[1]
                self.stats.superseded += self._slots.superseded - before[2]
                self.stats.dropped += self._slots.dropped - before[3]
                self.stale = cur is None and self._had_command
                self._hold = None if cur is None else cur.u
            hold = self._hold
        if self.stale:
            self.stats.stale_periods += 1
        U = np.zeros((n_sub, self.m))
        if hold is not None:
            U[:] = hold
        return U

    @property
    def has_command(self) -> bool:
        return self._had_command


# ----------------------------------------------------------------------------------- simulator
@dataclass
class PlantStats:
    steps: int = 0
    periods: int = 0
    max_abs_w: float = 0.0
    resets: int = 0
    impulses: int = 0
    extra: dict[str, Any] = field(default_factory=dict)


class PlantSimulator:
    """One simulated panel: state, clock, flight condition, commands, turbulence.

    ``settings``: values for :func:`plant_settings` (checked by the caller, e.g. the ROS parameter
    layer; :func:`check_settings` for combinations). Drive it with :meth:`advance` (one publish
    period); change settings with :meth:`apply` (structural changes need a :class:`Structure` built
    by :func:`build_structure`, possibly on another thread); :meth:`reset`, :meth:`impulse`.
    Not thread-safe except :attr:`commands` (the stepping thread owns the simulator).
    """

    def __init__(self, model: PanelModel, settings: Mapping[str, Any], *, pool: ThreadPoolExecutor | None = None):
        self.base_model = model
        self.p = dict(settings)
        self.pool = pool
        self.struct = build_structure(model, self.p, pool)
        p = self.p
        self.turbulence = Turbulence(int(p["turbulence_modes"]), float(p["turbulence_cutoff"]), float(p["dt"]),
                                     int(p["turbulence_seed"]))
        self.n = model.n_dof
        self.t_ns = 0
        self.x = np.zeros(2 * self.n)
        self.lam_anchor = float(p["lambda"])
        self.t_anchor = 0
        self.lam = float(p["lambda"])
        self.lam_used = self.lam
        self.held = False
        self.hold_reason = ""
        self.held_lambda = float("nan")  # lambda at which the divergence guard held the state
        self.stats = PlantStats()
        self.commands = self._schedule()
        self.applied = np.zeros(self.struct.layout.n_patches)  # voltages at the start of the last period [V]
        self.applied_ns = 0  # ... which started at this sim time
        # inputs held over the last internal step (what a sample at t_ns sees: the left limit) and the
        # anti-alias filter states of the virtual sensors
        self.u_held = np.zeros(self.struct.layout.n_patches)
        self.d_held = np.zeros(self.struct.F_d.shape[1])
        self.f = np.zeros(self.struct.n_filter)
        self._wmask = model.translation_mask

    def _schedule(self) -> CommandSchedule:
        p = self.p
        timing = LoopTiming(self.struct.period_ns * 1e-9, int(p["controller_period_samples"]), int(p["delay_samples"]))
        return CommandSchedule(self.struct.layout.n_patches, self.struct.layout.v_max, timing,
                               int(float(p["command_timeout"]) * 1e9))

    # ..................................................................... derived
    @property
    def model(self) -> PanelModel:
        return self.struct.model

    @property
    def layout(self) -> ActuatorLayout:
        return self.struct.layout

    @property
    def period_ns(self) -> int:
        return self.struct.period_ns

    @property
    def finished(self) -> bool:
        stop = float(self.p["stop_time"])
        return stop > 0 and self.t_ns >= round(stop * 1e9)

    def flight(self):
        """The flight condition (lambda, q [Pa], U [m/s], Mach) in effect now."""
        return self.model.flight(self.lam)

    def lambda_at(self, t_ns: int, p: Mapping[str, Any] | None = None) -> float:
        p = self.p if p is None else p
        lam = self.lam_anchor + p["lambda_rate"] * (t_ns - self.t_anchor) * 1e-9
        return float(min(max(lam, 0.0), p["lambda_max"]))

    def ramping(self) -> bool:
        rate = self.p["lambda_rate"]
        return rate != 0.0 and not ((rate > 0 and self.lam >= self.p["lambda_max"])
                                    or (rate < 0 and self.lam <= 0.0))

    # ..................................................................... settings
    def apply(self, merged: Mapping[str, Any], changed: Mapping[str, Any], struct: Structure | None = None) -> None:
        """Take new settings into use at the current step boundary (``struct`` for structural changes)."""
        lam_now = self.lam
        self.p = dict(merged)
        if struct is not None or "command_timeout" in changed:
            if struct is not None:
                self.struct = struct
                self._fit_sensor_state()
            old = self.commands
            self.commands = self._schedule()  # (a new layout or period: commands for the old one are void)
            self.commands.stats = old.stats
            if "turbulence_modes" in changed:
                self.turbulence = Turbulence(int(merged["turbulence_modes"]), float(merged["turbulence_cutoff"]),
                                             float(merged["dt"]), int(merged["turbulence_seed"]))
        if "dt" in changed or "turbulence_cutoff" in changed:
            self.turbulence.configure(float(merged["turbulence_cutoff"]), float(merged["dt"]))
        if "turbulence_seed" in changed:
            self.turbulence.reset(int(merged["turbulence_seed"]))
        if "lambda" in changed:
            self.lam_anchor, self.t_anchor = float(merged["lambda"]), self.t_ns
        elif "lambda_rate" in changed or "lambda_max" in changed or "lambda_tolerance" in changed:
            self.lam_anchor, self.t_anchor = min(lam_now, float(merged["lambda_max"])), self.t_ns
        if "lambda" in changed or "lambda_max" in changed:
            self.lam = self.lambda_at(self.t_ns)

    def _fit_sensor_state(self) -> None:
        st = self.struct
        if self.f.shape != (st.n_filter,):
            self.f = np.zeros(st.n_filter)
        if self.u_held.shape != (st.layout.n_patches,):
            self.u_held = np.zeros(st.layout.n_patches)
        if self.d_held.shape != (st.F_d.shape[1],):
            self.d_held = np.zeros(st.F_d.shape[1])

    @property
    def sensors(self) -> SensorChain | None:
        return self.struct.sensors

    def sensor_sample(self) -> np.ndarray | None:
        """The virtual sensors' channels [SI] at the current state (None: sensors off, or ``t_ns`` is not a
        sensor sample). Call once per state: each call draws the sample's noise."""
        ch = self.struct.sensors
        if ch is None:
            return None
        return ch.sample(self.t_ns, self.x, self.f, self.u_held, self.d_held, self.lam_used)

    # ..................................................................... operations
    def reset(self) -> None:
        """State and turbulence to zero (re-seeded), commands forgotten, hold cleared, ramp restarted."""
        self.x[:] = 0.0
        self.f[:] = 0.0
        self.u_held[:] = 0.0
        self.d_held[:] = 0.0
        if self.struct.sensors is not None:
            self.struct.sensors.reset()
        self.turbulence.reset(int(self.p["turbulence_seed"]))
        self.commands.clear()
        self.held, self.hold_reason, self.held_lambda = False, "", float("nan")
        self.lam_anchor, self.t_anchor = float(self.p["lambda"]), self.t_ns
        self.lam = self.lambda_at(self.t_ns)
        self.stats.resets += 1

    def impulse(self) -> str:
        """Impulsive point force (settings ``impulse_*``): ``W' += M^-1 f``. Returns what was done."""
        p = self.p
        imp = Impulse(impulse=float(p["impulse_magnitude"]), x=float(p["impulse_x"]), y=float(p["impulse_y"]))
        if self.held:
            return "ignored: the simulation is held after divergence (reset it)"
        f, label = imp.load(self.model)
        M = self.model.matrices(self.lam_used)[0]
        self.x[self.n:] += np.linalg.solve(M, f)
        self.stats.impulses += 1
        return f"impulse {imp.impulse:g} N s on {label} at t={self.t_ns * 1e-9:.6f} s"

    def advance(self) -> None:
        """One publish period: apply the scheduled commands, turbulence, exact step; divergence guard."""
        p, st = self.p, self.struct
        n_sub, dt_ns = st.n_sub, st.dt_ns
        n2, m, r = 2 * self.n, st.layout.n_patches, st.F_d.shape[1]
        t0 = self.t_ns
        self.lam = self.lambda_at(t0, p)
        ramping = self.ramping()
        tol = float(p["lambda_tolerance"])
        lam_used = quantized_lambda(self.lam, self.lam_anchor, tol, ramping)
        self.lam_used = lam_used = min(max(lam_used, 0.0), float(p["lambda_max"]))
        U = self.commands.take(t0, n_sub)
        self.applied, self.applied_ns = U[0].copy(), t0
        if not self.held:
            AB = st.disc.get(lam_used)
            if ramping:
                nxt = lam_used + math.copysign(tol, p["lambda_rate"])
                if 0.0 <= nxt <= p["lambda_max"]:
                    st.disc.prefetch(nxt)
            intensity = float(p["turbulence_intensity"])
            d = self.turbulence.block(n_sub) * intensity if intensity > 0 else np.zeros((n_sub, r))
            nf = st.n_filter
            v = np.empty(n2 + nf + n_sub * (m + r))
            v[:n2] = self.x
            v[n2 : n2 + nf] = self.f
            inputs = v[n2 + nf :].reshape(n_sub, m + r)
            inputs[:, :m] = U
            inputs[:, m:] = d
            with np.errstate(all="ignore"):
                xf = AB @ v
            x = xf[:n2]
            t1 = t0 + n_sub * dt_ns
            if not np.isfinite(xf).all():
                self._hold("the state would not be finite", t1)
            else:
                w = np.abs(x[: self.n][self._wmask])
                wmax = float(w.max()) if w.size else 0.0
                self.x = x
                self.f = xf[n2:]
                self.u_held, self.d_held = U[-1].copy(), d[-1].copy()
                self.stats.max_abs_w = wmax
                if wmax > p["divergence_limit"]:
                    self._hold(f"max |w| = {wmax:.4g} m exceeds divergence_limit = {p['divergence_limit']:g} m", t1)
        self.t_ns = t0 + n_sub * dt_ns
        self.stats.steps += n_sub
        self.stats.periods += 1

    def _hold(self, reason: str, t_ns: int) -> None:
        self.held = True
        self.held_lambda = self.lam
        self.hold_reason = (f"diverged at t={t_ns * 1e-9:.6f} s, lambda={self.lam:.6g}: {reason}; "
                            "state held, reset to continue")
