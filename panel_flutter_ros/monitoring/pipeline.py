"""The monitor's processing pipeline, ROS-free: the ``monitor`` node and ``panel-flutter evaluate`` run this.

Inputs, in the order they were received:

* states — accepted, non-duplicate samples ``(stamp [ns], [W; W'])`` (:meth:`MonitorPipeline.feed`);
  the states missing between them are counted exactly (:attr:`MonitorPipeline.losses`, a
  :class:`~panel_flutter_ros.interfaces.state.LossCounter`; new gaps in ``PipelineOutput.losses``);
* sensor samples — accepted, non-duplicate samples ``(stamp [ns], channels [SI])`` of the ``sensors``
  topic (:meth:`MonitorPipeline.feed_sensors`; missing samples counted likewise in
  :attr:`MonitorPipeline.sensor_losses`) and the sensors' description
  (:meth:`MonitorPipeline.set_sensors`), for the output-only ``sensors`` estimator;
* flight-condition samples — dynamic pressure q [Pa] stamped with the sim time from which it
  holds (:meth:`MonitorPipeline.add_flight`); the lambda of a state is that of the last sample
  stamped at or before it (:class:`~panel_flutter_ros.interfaces.flight.FlightTimeline`), the same
  rule online and offline — no arrival-time pairing;
* controller designs (:meth:`MonitorPipeline.set_design`) and restarts of the state stream
  (:meth:`MonitorPipeline.restart`), which take effect at their position in the state stream.

:meth:`MonitorPipeline.process` then runs every state and sensor sample whose flight condition is known
(a sample stamped at or after it has arrived, or the streams are ``flight_timeout`` ahead of the newest
sample) and that the other stream has reached too, in stamp order (the two streams are merged by
stamp: a sensor sample and a state of the same stamp are one instant): the data estimator's window
takes every state, the sensors estimator's every sensor sample; each estimator is updated at the
sim-time instants ``t0 + k / update_rate`` (``t0`` the first sample of its stream: states for the data
estimator, sensor samples for the sensors estimator, states — or sensor samples when no state comes,
as on a test article — for the model estimator); estimators due at the same instant run in the order
model, data, sensors; each update goes through that estimator's :class:`~.warnings.WarningLogic`; the
levels are combined (``warning_source``). It returns the updates, the per-estimator level changes and
the combined warning changes.

Results depend only on the inputs, not on how they were batched or how fast they came, so a
recorded run evaluated offline gives what the live monitor gave.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..analysis.orientation import metric_weight
from ..interfaces.command import AppliedCommand
from ..interfaces.design import DesignSummary
from ..interfaces.flight import FlightSample, FlightTimeline
from ..interfaces.levels import Level
from ..interfaces.sensors import SensorDescription
from ..interfaces.state import LossCounter
from ..model.panel import PanelModel
from ..model.sensors import SensorLayoutError, parse_layout, sensor_matrices
from ..settings import check_values
from .data_estimator import DataEstimator
from .estimates import ModalEstimate
from .loop_check import LoopCheck, LoopVerdict
from .model_estimator import LoopModel, ModelEstimator
from .sensor_estimator import SensorEstimator
from .settings import ESTIMATORS, MONITOR_SETTINGS, check_monitor_settings, thresholds_from, warning_estimators
from .warnings import LevelChange, WarningLogic, combined_warning

__all__ = ["MonitorPipeline", "PipelineOutput", "Update", "WarningChange", "make_data_estimator",
           "make_model_estimator", "make_sensor_estimator"]

#: settings that need a new model estimator / data estimator when they change
MODEL_REBUILD = ("metric", "model.lambda_tolerance", "trend_window")
DATA_REBUILD = ("data.window", "data.rank", "data.decimation", "data.max_damping", "data.min_damping", "data.lag",
                "data.max_bridge", "metric", "trend_window")
SENSORS_REBUILD = ("sensors.window", "sensors.block_rows", "sensors.max_damping", "sensors.min_damping",
                   "sensors.angle", "sensors.projection_modes", "sensors.max_jump", "sensors.min_mac",
                   "sensors.max_misses", "sensors.max_bridge", "trend_window")
LOOP_CHECK = ("closed_loop.window", "closed_loop.min_similarity", "closed_loop.max_lag", "closed_loop.hold")


@dataclass(frozen=True)
class Update:
    """One estimator update: sim time [s] and index of the sample it was made at (in ``stream``: ``state``
    or ``sensors``, counted from the first sample fed), the estimate."""

    estimator: str
    stamp: float
    index: int
    estimate: ModalEstimate
    stream: str = "state"


@dataclass(frozen=True)
class WarningChange:
    """A change of the combined warning (``old`` None: the first level after start or restart)."""

    stamp: float
    old: Level | None
    level: Level
    source: str
    reason: str


@dataclass
class PipelineOutput:
    updates: list[Update] = field(default_factory=list)
    changes: list[LevelChange] = field(default_factory=list)
    warnings: list[WarningChange] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    loops: list[str] = field(default_factory=list)  # loop switches, in words
    losses: list[tuple[float, int]] = field(default_factory=list)  # (stamp [s], states missing right before it)

    def extend(self, other: PipelineOutput) -> None:
        self.updates += other.updates
        self.changes += other.changes
        self.warnings += other.warnings
        self.notes += other.notes
        self.loops += other.loops
        self.losses += other.losses


def make_model_estimator(model: PanelModel, values: Mapping[str, Any]) -> ModelEstimator:
    return ModelEstimator(model, metric=str(values["metric"]), lambda_tolerance=float(values["model.lambda_tolerance"]),
                          trend_window_s=float(values["trend_window"]))


def make_loop_check(values: Mapping[str, Any]) -> LoopCheck:
    return LoopCheck(window_s=float(values["closed_loop.window"]), max_lag=int(values["closed_loop.max_lag"]),
                     min_similarity=float(values["closed_loop.min_similarity"]),
                     hold_s=float(values["closed_loop.hold"]))


def make_logic(values: Mapping[str, Any]) -> dict[str, WarningLogic]:
    th = thresholds_from(values)
    return {"model": WarningLogic("model", th, use_margin=True),
            "data": WarningLogic("data", th, use_margin=False, persistence=int(values["data.persistence"])),
            "sensors": WarningLogic("sensors", th, use_margin=False, persistence=int(values["sensors.persistence"]))}


def make_data_estimator(model: PanelModel, values: Mapping[str, Any]) -> DataEstimator:
    omega, _ = model.lowest_modes(1)
    return DataEstimator(model.M, float(omega[0]), window_s=float(values["data.window"]),
                         rank=int(values["data.rank"]), decimation=int(values["data.decimation"]),
                         max_damping=float(values["data.max_damping"]), lag=int(values["data.lag"]),
                         min_damping=float(values["data.min_damping"]), max_bridge=int(values["data.max_bridge"]),
                         metric=metric_weight(model, str(values["metric"])),
                         trend_window_s=float(values["trend_window"]))


def make_sensor_estimator(model: PanelModel, values: Mapping[str, Any],
                          description: SensorDescription) -> SensorEstimator:
    """The sensors estimator for the described sensors on ``model`` (raises SensorLayoutError / ValueError)."""
    sm = sensor_matrices(model, parse_layout(description.layout, f"sensors/layout ({description.layout_name})"),
                         avoid_nodal_lines=0)
    if sm.channel_names != description.channel_names:  # pragma: no cover - parse_layout keeps the order
        raise ValueError("sensor description channels do not match its layout")
    return SensorEstimator(model, sm, window_s=float(values["sensors.window"]),
                           block_rows=int(values["sensors.block_rows"]),
                           max_damping=float(values["sensors.max_damping"]),
                           min_damping=float(values["sensors.min_damping"]), angle=str(values["sensors.angle"]),
                           projection_modes=int(values["sensors.projection_modes"]),
                           max_jump=float(values["sensors.max_jump"]), min_mac=float(values["sensors.min_mac"]),
                           max_misses=int(values["sensors.max_misses"]), max_bridge=int(values["sensors.max_bridge"]),
                           trend_window_s=float(values["trend_window"]))


class MonitorPipeline:
    """The estimators, their warning logic and the combined warning over the state and sensor streams (see
    the module docstring).

    ``settings``: :data:`~.settings.MONITOR_SETTINGS` values (missing ones: defaults); raises
    ValueError (:class:`~panel_flutter_ros.settings.SettingsError`) for invalid ones.
    ``model_estimator``: an already built one to reuse (it is reset to the open loop).
    """

    def __init__(self, model: PanelModel, settings: Mapping[str, Any] | None = None, *,
                 model_estimator: ModelEstimator | None = None):
        values = check_values(MONITOR_SETTINGS, dict(settings or {}))
        reason = check_monitor_settings(values, model.n_dof)
        if reason:
            raise ValueError(reason)
        self.model = model
        self.settings = values
        self.model_estimator = model_estimator if model_estimator is not None else make_model_estimator(model, values)
        self.model_estimator.set_loop(None)
        self.data_estimator = make_data_estimator(model, values)
        self.sensor_estimator: SensorEstimator | None = None  # built from the sensors' description
        self.sensor_description: SensorDescription | None = None
        self.logic = make_logic(values)
        self.loop_check = make_loop_check(values)
        self._wmask = np.asarray(model.translation_mask)
        self._frozen_run = 0  # consecutive identical states so far
        self._x_last: np.ndarray | None = None
        self.last: dict[str, ModalEstimate | None] = {k: None for k in ESTIMATORS}
        self.why_none: dict[str, str] = {k: "no state received yet" for k in ESTIMATORS}
        self.why_none["sensors"] = "waiting for the sensors' description (sensors/layout)"
        self.updates_count = {k: 0 for k in ESTIMATORS}
        self.level: Level | None = None  # None until the first estimate (nothing to report yet)
        self.reason = "no estimate yet"
        self.source = "none"
        self.flight = FlightTimeline()
        self._flight_backlog: list[FlightSample] = []
        self._t: list[int] = []  # buffered states not yet processed
        self._x: list[np.ndarray] = []
        self._ts: list[int] = []  # buffered sensor samples not yet processed
        self._y: list[np.ndarray] = []
        self._events: list[tuple[int, int, str, Any]] = []  # (state position, sensor position, kind, payload)
        self.losses = LossCounter()  # states missing from the stream, exactly (from the stamps)
        self.sensor_losses = LossCounter()  # sensor samples missing from theirs
        self._new_losses: list[tuple[float, int]] = []
        self.received = 0  # states fed
        self.processed = 0  # states processed
        self.sensors_received = 0  # sensor samples fed
        self.sensors_processed = 0
        self.sensor_rejected = 0  # sensor blocks of the wrong width (not this description's channels)
        self._posted_description: SensorDescription | None = None
        self._last_state_ns: int | None = None  # newest processed sample of each stream
        self._last_sensor_ns: int | None = None
        self._next_due: dict[str, float | None] = {k: None for k in ESTIMATORS}
        self.last_stamp: float | None = None
        self.last_stamp_ns: int | None = None
        # The data estimator gets stamps relative to the first state of the stream: stamps in ROS time
        # (~1.8e9 s) keep only ~0.24 us in a double, which would quantize the 0.5 ms sample period.
        self._origin_ns: int | None = None
        self._sensor_origin_ns: int | None = None
        self.design: DesignSummary | None = None
        self._closed: LoopModel | None = None  # the closed loop of the design, used while verified
        self.verdict: LoopVerdict | None = None
        self._applied_seen = False
        self.loop_note = "open loop (no controller design)"

    # ..................................................................... inputs
    def enabled(self, name: str) -> bool:
        return bool(self.settings[f"{name}.enabled"])

    def feed(self, stamps_ns: np.ndarray | list[int], states: np.ndarray) -> None:
        """Queue accepted states (stamps strictly increasing within the stream; ``states`` (k, 2 n_dof))."""
        stamps = np.asarray(stamps_ns, dtype=np.int64)
        X = np.asarray(states, dtype=float).reshape(len(stamps), -1)
        if X.shape[1] != 2 * self.model.n_dof:
            raise ValueError(f"states have {X.shape[1]} entries, expected {2 * self.model.n_dof} ([W; W'])")
        self._t.extend(int(s) for s in stamps)
        self._x.extend(X)
        self.received += len(stamps)
        for t in stamps.tolist():
            k = self.losses.add(t)
            if k:
                self._new_losses.append((t * 1e-9, k))
        del self._new_losses[:-1000]

    def feed_sensors(self, stamps_ns: np.ndarray | list[int], samples: np.ndarray) -> None:
        """Queue accepted sensor samples (stamps strictly increasing; ``samples`` (k, l) in the channel order
        of the description given with :meth:`set_sensors`)."""
        stamps = np.asarray(stamps_ns, dtype=np.int64)
        if len(stamps) == 0:
            return
        Y = np.asarray(samples, dtype=float).reshape(len(stamps), -1)
        desc = self._posted_description
        if desc is None or Y.shape[1] != desc.n_channels:
            self.sensor_rejected += 1
            want = "no description yet" if desc is None else f"{desc.n_channels} channels"
            raise ValueError(f"sensor samples have {Y.shape[1]} channels ({want})")
        self._ts.extend(int(s) for s in stamps)
        self._y.extend(Y)
        self.sensors_received += len(stamps)
        self.sensor_losses.add_many(stamps)

    def set_sensors(self, description: SensorDescription | None) -> None:
        """The sensors' description (None: no sensors) from this point of the streams on."""
        self._posted_description = description
        self._post("sensors", description)

    def _post(self, kind: str, payload: Any) -> None:
        self._events.append((self.received, self.sensors_received, kind, payload))

    def add_flight(self, sample: FlightSample) -> None:
        if not self.flight.add(sample) and math.isfinite(sample.q_pa):
            self._flight_backlog.append(sample)  # older than the newest: belongs to a restarted stream?
            del self._flight_backlog[:-1000]

    def add_applied(self, sample: AppliedCommand) -> None:
        """What the plant applied (stamped): evidence for the closed-loop check."""
        self._applied_seen = True
        self.loop_check.add_applied(sample)

    def set_design(self, design: DesignSummary | None) -> None:
        """A controller design (None or a disabled one: open loop) from this point of the state stream on."""
        self._post("design", design)

    def restart(self) -> None:
        """The state stream restarted (a new plant; time went back): estimators and warnings start over."""
        self._post("restart", None)

    def reconfigure(self, values: Mapping[str, Any], changed: Mapping[str, Any]) -> None:
        """New settings from this point of the state stream on (validated by the caller)."""
        self._post("settings", (dict(values), dict(changed)))

    # ..................................................................... state
    @property
    def pending(self) -> int:
        return len(self._t) + len(self._ts)

    def lam_at(self, stamp_ns: int) -> float:
        """The non-dimensional dynamic pressure in effect at a state stamp (nan if unknown)."""
        q = self.flight.at(stamp_ns)
        return self.model.aero.parameter_from_q(q) if math.isfinite(q) else math.nan

    def warning_names(self) -> list[str]:
        return [k for k in warning_estimators(str(self.settings["warning_source"])) if self.enabled(k)]

    def angle_source(self) -> str:
        src = str(self.settings["angle_source"])
        if not self.enabled(src):
            return next((k for k in ESTIMATORS if k != src and self.enabled(k)), src)
        return src

    # ..................................................................... processing
    def process(self, final: bool = False) -> PipelineOutput:
        """Run every state and sensor sample whose flight condition is known and that the other stream has
        reached (``final``: all buffered samples)."""
        out = PipelineOutput()
        out.losses, self._new_losses = self._new_losses, []
        if not self._t and not self._ts and not self._events:
            return out
        n, ns = len(self._t), len(self._ts)
        if final:
            k, ks = n, ns
        else:
            newest = max(([self._t[-1]] if n else []) + ([self._ts[-1]] if ns else []), default=None)
            if newest is None:
                k = ks = 0
            else:
                covered = [self.flight.newest_ns]
                if self._closed is not None and self._applied_seen:  # the loop check needs the applied commands
                    covered.append(self.loop_check.newest_applied_ns)
                # merged by stamp: a stream that has delivered samples must have reached the instant too
                if self.received:
                    covered.append(self._t[-1] if n else self._last_state_ns)
                if self.sensors_received:
                    covered.append(self._ts[-1] if ns else self._last_sensor_ns)
                limit = newest - int(float(self.settings["flight_timeout"]) * 1e9)
                if all(c is not None for c in covered):
                    limit = max(limit, min(covered))
                k = int(np.searchsorted(np.asarray(self._t), limit, side="right")) if n else 0
                ks = int(np.searchsorted(np.asarray(self._ts), limit, side="right")) if ns else 0
        # apply events and segments in stream order up to state k and sensor sample ks
        s0, y0 = self.processed, self.sensors_processed
        t = np.asarray(self._t[:k], dtype=np.int64)
        X = np.asarray(self._x[:k]) if k else np.zeros((0, 2 * self.model.n_dof))
        ts = np.asarray(self._ts[:ks], dtype=np.int64)
        Y = np.asarray(self._y[:ks]) if ks else np.zeros((0, 0))
        pos, ypos = 0, 0
        while True:
            while self._events and self._events[0][0] <= s0 + pos and self._events[0][1] <= y0 + ypos:
                _, _, kind, payload = self._events.pop(0)
                self._apply_event(kind, payload, out)
            end, yend = k, ks
            if self._events:
                end, yend = min(k, self._events[0][0] - s0), min(ks, self._events[0][1] - y0)
            if end <= pos and yend <= ypos:
                break
            self._segment(t[pos:end], X[pos:end], s0 + pos, ts[ypos:yend], Y[ypos:yend], y0 + ypos, out)
            pos, ypos = max(pos, end), max(ypos, yend)
        del self._t[:pos]
        del self._x[:pos]
        del self._ts[:ypos]
        del self._y[:ypos]
        self.processed += pos
        self.sensors_processed += ypos
        if pos:
            self._last_state_ns = int(t[pos - 1])
        if ypos:
            self._last_sensor_ns = int(ts[ypos - 1])
        last = max(([int(t[pos - 1])] if pos else []) + ([int(ts[ypos - 1])] if ypos else []), default=None)
        if last is not None:
            self.flight.forget_before(last)
        return out

    def _apply_event(self, kind: str, payload: Any, out: PipelineOutput) -> None:
        if kind == "restart":
            self._restart(out)
        elif kind == "design":
            self._switch_loop(payload, out)
        elif kind == "settings":
            self._apply_settings(*payload, out)
        elif kind == "sensors":
            self._set_sensors(payload, out)

    def _set_sensors(self, desc: SensorDescription | None, out: PipelineOutput) -> None:
        old = self.sensor_description
        self.sensor_description = desc
        if desc is None:
            self.sensor_estimator = None
            self.why_none["sensors"] = "no sensors (the plant publishes none)"
            return
        if old is not None and self.sensor_estimator is not None and old.chain() == desc.chain():
            return  # the same sensors (e.g. a noise calibration finished): the window continues
        try:
            self.sensor_estimator = make_sensor_estimator(self.model, self.settings, desc)
        except (SensorLayoutError, ValueError) as exc:
            self.sensor_estimator = None
            self.why_none["sensors"] = f"sensors' description not usable on this panel: {exc}"
            out.notes.append(f"sensors estimator off: {exc}")
            return
        self._next_due["sensors"] = None
        self._sensor_origin_ns = None
        self.why_none["sensors"] = "no sensor sample yet"
        out.notes.append(f"sensors estimator on {desc.describe()}")

    def _restart(self, out: PipelineOutput) -> None:
        self.data_estimator.reset()
        self._origin_ns = None
        if self.sensor_estimator is not None:
            self.sensor_estimator.reset()
        self._sensor_origin_ns = None
        self.model_estimator.trend.clear()
        self.loop_check.clear()
        self._frozen_run, self._x_last = 0, None
        backlog, self._flight_backlog = self._flight_backlog, []
        self.flight = FlightTimeline()
        for s in sorted(backlog, key=lambda s: s.stamp_ns):
            self.flight.add(s)
        for name in ESTIMATORS:
            self._next_due[name] = None
            ch = self.logic[name].reset()
            if ch is not None:
                out.changes.append(ch)
        self.level, self.reason, self.source = None, "restarted: no estimate yet", "none"
        out.notes.append("state stream restarted: estimators and warnings start over")

    def _switch_loop(self, design: DesignSummary | None, out: PipelineOutput) -> None:
        est = self.model_estimator
        if design is not None and design.active and not design.state_feedback and self.settings["follow_controller"]:
            # output feedback: its command comes from a Kalman filter on the sensor channels, not from the state;
            # the loop check cannot shadow it, so the loop is unverified and the open-loop model (the lower
            # boundary: the safe side) stays in use; the measured estimators judge the controlled panel
            self.design, self._closed, self.verdict = design, None, None
            for lg in self.logic.values():
                lg.use_pair_criteria = True
            est.set_loop(None)
            self._note(f"open loop model: output feedback ({design.feedback}, sensors {design.sensors}) is not "
                       "verified by the monitor (conservative)", out)
            return
        if design is None or not design.active or not self.settings["follow_controller"]:
            self.design, self._closed, self.verdict = None, None, None
            for lg in self.logic.values():
                lg.use_pair_criteria = True
            why = ("controller disabled" if design is not None and not design.enabled
                   else "follow_controller = false" if design is not None else "no controller design")
            est.set_loop(None)
            self._note(f"open loop ({why})", out)
            return
        if self.design is not None and self._closed is not None and _same_loop(design, self.design):
            self.design = design  # a re-publication (new counters, prediction): the loop and its verdict stay
            return
        try:
            loop = est.closed_loop(design)
        except ValueError as exc:
            out.notes.append(f"controller design not usable, loop unchanged: {exc}")
            return
        self.design, self._closed, self.verdict = design, loop, None
        est.set_loop(None)  # until the applied commands show that the loop is closed
        self._note(f"open loop until verified closed (design: {loop.boundary}, lambda_cr = {loop.lambda_cr:.6g})",
                   out)

    def _note(self, note: str, out: PipelineOutput) -> None:
        if note != self.loop_note:
            self.loop_note = note
            out.loops.append(note)

    def _check_loop(self, t_ns: int, out: PipelineOutput) -> None:
        """Use the design's closed loop only while the measured evidence says it is closed."""
        if self._closed is None or self.design is None:
            return
        d = self.design
        v = self.loop_check.verdict(d.gain, t_ns, d.v_max, delay_gain=d.delay_gain if d.delay_samples else None,
                                    controller_period=d.controller_period)
        changed = self.verdict is None or v.state != self.verdict.state
        self.verdict = v
        # in a closed loop the critical mode crosses alone: the two lowest modes' angle and frequency spacing say
        # nothing (measured at lambda 400 in real time: the sensors' two lowest closed-loop modes 0.5 % apart
        # with 7-10 % damping), and the model's critical-mode angle is a damping measure whose distance from
        # the boundary depends on the design; the margin to the boundary computed here, the damping ratios and the
        # measured amplitude decide (docs/monitoring.md)
        for lg in self.logic.values():
            lg.use_pair_criteria = v.state != "closed"
        est = self.model_estimator
        if v.state == "closed":
            if est.loop is not self._closed:
                est.set_loop(self._closed)
                self.logic["model"].new_episode()
            if changed:
                self._note(f"closed loop: {self._closed.boundary}, lambda_cr = {self._closed.lambda_cr:.6g} "
                           f"({v.reason})", out)
        else:
            if est.loop is not est.open_loop:
                est.set_loop(None)
                self.logic["model"].new_episode()
            if changed:
                self._note(f"open loop: the controller's loop is {v.state} ({v.reason})", out)

    def _apply_settings(self, values: dict[str, Any], changed: dict[str, Any], out: PipelineOutput) -> None:
        self.settings = values
        th = thresholds_from(values)
        for lg in self.logic.values():
            lg.thresholds = th
        self.logic["data"].persistence = int(values["data.persistence"])
        self.logic["sensors"].persistence = int(values["sensors.persistence"])
        if any(k in changed for k in LOOP_CHECK):
            self.loop_check = make_loop_check(values)
        if any(k in changed for k in MODEL_REBUILD):
            loop_design = self.design
            self.model_estimator = make_model_estimator(self.model, values)
            if loop_design is not None:
                self._switch_loop(loop_design, out)
        if any(k in changed for k in DATA_REBUILD):
            self.data_estimator = make_data_estimator(self.model, values)
            self._origin_ns = None
            self._next_due["data"] = None
        if any(k in changed for k in SENSORS_REBUILD) and self.sensor_description is not None:
            desc, self.sensor_description = self.sensor_description, None
            self._set_sensors(desc, out)
        for name in ESTIMATORS:
            if f"{name}.update_rate" in changed:
                self._next_due[name] = None
        out.notes.append(f"settings changed: {', '.join(sorted(changed))}")

    def _segment(self, t_ns: np.ndarray, X: np.ndarray, offset: int, ts_ns: np.ndarray, Y: np.ndarray,
                 yoffset: int, out: PipelineOutput) -> None:
        """States ``offset ...`` (stamps ``t_ns``) and sensor samples (stamps ``ts_ns``), merged by stamp: feed the
        data and sensors windows, run the updates that fall due."""
        n, ns = len(t_ns), len(ts_ns)
        t = t_ns * 1e-9
        tsec = ts_ns * 1e-9
        data_on = self.enabled("data") and n > 0
        sens = self.sensor_estimator if self.enabled("sensors") else None
        sens_on = sens is not None and ns > 0
        # The data and sensors estimators get stamps relative to the first sample of their stream: stamps in
        # ROS time (~1.8e9 s) keep only ~0.24 us in a double, which would quantize a 0.5 ms sample period.
        if data_on and self._origin_ns is None:
            self._origin_ns = int(t_ns[0])
        if data_on:
            self.data_estimator.time_origin_s = self._origin_ns * 1e-9
        t_rel = (t_ns - (self._origin_ns or 0)) * 1e-9
        if sens_on and self._sensor_origin_ns is None:
            self._sensor_origin_ns = int(ts_ns[0])
            sens.time_origin_s = self._sensor_origin_ns * 1e-9
        ts_rel = (ts_ns - (self._sensor_origin_ns or 0)) * 1e-9
        rates = {k: float(self.settings[f"{k}.update_rate"]) for k in ESTIMATORS}
        # the stream whose samples time each estimator's updates (None: no samples of it in this segment)
        clock = {"model": t if n else (tsec if ns and not self.received else None), "data": t if data_on else None,
                 "sensors": tsec if sens_on else None}
        active = [k for k in ESTIMATORS if self.enabled(k) and clock[k] is not None]
        if n:
            self.loop_check.add_states(t_ns, X)
            same = np.zeros(n, dtype=bool)  # state k equal to state k-1 (a held plant re-publishes its state)
            if self._x_last is not None:
                same[0] = np.array_equal(X[0], self._x_last)
            if n > 1:
                same[1:] = ~np.any(X[1:] != X[:-1], axis=1)
            self._x_last = X[-1]
            run = np.empty(n, dtype=np.int64)  # length of the run of identical states ending at k
            r = self._frozen_run
            for k in range(n):
                r = r + 1 if same[k] else 0
                run[k] = r
            self._frozen_run = r
        for name in active:
            nd = self._next_due[name]
            c = clock[name]
            if nd is None or nd > c[-1] + 10.0 / rates[name]:
                self._next_due[name] = float(c[0])
        i = iy = 0  # next state / sensor sample to feed
        while active:
            # the earliest instant at which an estimator is due: its first clock sample at or after its due time
            trig = {}
            for name in active:
                c = clock[name]
                j = int(np.searchsorted(c, self._next_due[name], side="left"))
                if j < len(c):
                    trig[name] = float(c[j])
            if not trig:
                break
            stamp = min(trig.values())
            j = int(np.searchsorted(t, stamp, side="right")) if n else 0  # states up to the instant
            jy = int(np.searchsorted(tsec, stamp, side="right")) if ns else 0
            if data_on and j > i:
                self.data_estimator.add(t_rel[i:j], X[i:j])
            if sens_on and jy > iy:
                sens.add(ts_rel[iy:jy], Y[iy:jy])
            i, iy = max(i, j), max(iy, jy)
            at_state = bool(n and j and t[j - 1] == stamp)  # a state at this instant (else a sensor sample)
            stamp_ns = int(t_ns[j - 1]) if at_state else int(ts_ns[jy - 1])
            lam = self.lam_at(stamp_ns)
            measured: dict[str, Any] = {}
            if at_state:  # the measured response
                w = X[j - 1, : self.model.n_dof][self._wmask]
                measured = {"amplitude_m": float(np.max(np.abs(w))) if w.size else 0.0,
                            "frozen": bool(run[j - 1] >= int(self.settings["frozen_samples"]) and np.any(X[j - 1]))}
            for name in active:
                if trig.get(name) != stamp:
                    continue
                if name == "model":
                    self._check_loop(stamp_ns, out)
                on_states = clock[name] is t
                where = (offset + j - 1, "state") if on_states else (yoffset + jy - 1, "sensors")
                self._update(name, stamp, lam, where, out, measured if on_states else {})
                nxt = self._next_due[name] + 1.0 / rates[name]
                self._next_due[name] = nxt if nxt > stamp else stamp + 1.0 / rates[name]
        if data_on and i < n:
            self.data_estimator.add(t_rel[i:], X[i:])
        if sens_on and iy < ns:
            sens.add(ts_rel[iy:], Y[iy:])
        if data_on:
            out.notes.extend(self.data_estimator.notes)
            self.data_estimator.notes.clear()
        if sens_on:
            out.notes.extend(sens.notes)
            sens.notes.clear()
        last = max(([float(t[-1])] if n else []) + ([float(tsec[-1])] if ns else []), default=None)
        if last is not None:
            self.last_stamp = last
        if n:
            self.last_stamp_ns = int(t_ns[-1])

    def _update(self, name: str, stamp: float, lam: float, where: tuple[int, str], out: PipelineOutput,
                measured: Mapping[str, Any]) -> None:
        est: ModalEstimate | None
        if name == "model":
            if not math.isfinite(lam):
                self.why_none[name] = "waiting for dynamic_pressure"
                return
            self.model_estimator.observe_lambda(stamp, lam)
            est = self.model_estimator.estimate(lam, stamp)
        else:
            estimator = self.data_estimator if name == "data" else self.sensor_estimator
            est, why = estimator.estimate(stamp, lam)
            if est is None:
                self.why_none[name] = why
                return
        if not math.isfinite(est.angle_deg):
            self.why_none[name] = "non-finite angle"
            return
        est = dataclasses.replace(est, **measured)
        self.last[name] = est
        self.why_none[name] = ""
        self.updates_count[name] += 1
        out.updates.append(Update(name, stamp, where[0], est, where[1]))
        change = self.logic[name].update(est)
        if change is not None:
            out.changes.append(change)
        self._combine(change, stamp, out)

    def _combine(self, change: LevelChange | None, stamp: float, out: PipelineOutput) -> None:
        names = [k for k in self.warning_names() if self.last[k] is not None]
        if not names:
            return
        level, src, reason = combined_warning({k: self.logic[k] for k in names}, change)
        if level == self.level:
            return
        old, self.level = self.level, level
        self.reason, self.source = reason, src or "none"
        out.warnings.append(WarningChange(stamp, old, level, self.source, reason))

    # ..................................................................... loop in effect
    @property
    def loop(self) -> LoopModel:
        return self.model_estimator.loop


def _same_loop(a: DesignSummary, b: DesignSummary) -> bool:
    """Both summaries close the same loop (gains, timing and patches equal; counters may differ)."""
    return (a.active == b.active and a.sample_time == b.sample_time and a.delay_samples == b.delay_samples
            and a.controller_period == b.controller_period and list(a.elements) == list(b.elements)
            and list(a.state_labels) == list(b.state_labels) and np.array_equal(a.gain, b.gain)
            and ((a.delay_gain is None and b.delay_gain is None)
                 or (a.delay_gain is not None and b.delay_gain is not None
                     and np.array_equal(a.delay_gain, b.delay_gain))))
