"""``monitor`` node: the eigenvector-orientation flutter monitor on the ROS graph (DESIGN §2, Monitor).

All processing is :class:`panel_flutter_ros.monitoring.MonitorPipeline` (the same object
``panel-flutter evaluate`` drives offline); this node validates the inputs, hands them to the
pipeline in arrival order, runs it in a worker thread (so eigen-analyses never block message
intake) and publishes what it returns.

Subscribes (relative names, default namespace ``/panel``): ``state`` (sensor_msgs/JointState),
``dynamic_pressure`` (sensor_msgs/FluidPressure, q [Pa], stamped), ``controller/design``
(std_msgs/String JSON DesignSummary, latched), ``sensors`` (sensor_msgs/JointState, the sensor channels)
and ``sensors/layout`` (std_msgs/String JSON SensorDescription, latched) for the output-only ``sensors``
estimator (sensor samples before their description, with unknown channel names, a wrong count or NaN
are counted on /diagnostics and ignored). Publishes:

* ``monitor/angle`` std_msgs/Float64 [rad] (REP-103) — the estimator named by ``angle_source``;
  ``monitor/angle_model``, ``monitor/angle_data``, ``monitor/angle_sensors`` — each estimator (degrees
  are in the ``*_deg`` diagnostics values and the warning texts; the thresholds ``warn_angle`` etc. are
  degrees);
* ``monitor/warning`` diagnostic_msgs/DiagnosticStatus, latched, on every change of the combined
  level, the reason in ``message``; nothing before the first estimate (a restarted monitor does not
  replace a latched WARN by an uninformed OK); STALE while no state arrives for ``stale_timeout``
  (checked on a steady timer, independent of the processing);
* ``/diagnostics``: input status (accepted / rejected messages by kind), one status per estimator
  (angle, frequencies, damping ratios, lambda, lambda_cr, margin, lead time, latency) and the warning;
  names ``panel_flutter_ros: /panel/monitor``, ``...: model estimator``, ``...: data estimator``,
  ``...: flutter warning`` (:func:`~panel_flutter_ros.interfaces.topics.status_name`).

It also subscribes ``applied_command`` (sensor_msgs/JointState, what the plant applied): the evidence
that a controller's loop is closed (voltages beyond the piezo limit are rejected).

Authority: every input is accepted only from the nodes named by ``state_source`` (the plant's
streams: ``state``, ``dynamic_pressure``, ``applied_command``, ``sensors``, ``sensors/layout``) and
``design_source`` (``controller/design``); the publisher of each message is checked, others are
counted and reported (ERROR) on /diagnostics. States, sensor samples and flight conditions beyond
the physical bounds are rejected (:mod:`panel_flutter_ros.model.bounds`, ``lambda_max``).

Run: ``ros2 run panel_flutter_ros monitor --ros-args -p warn_angle:=25.0``. The protections
(thresholds, persistences, which estimators make the warning and their update rates, the closed-loop
check, ``follow_controller``, the input range limits, ``stale_timeout``:
:data:`panel_flutter_ros.monitoring.settings.PROTECTIONS`) are read-only at run time; the other
settings (windows, ranks ...) can be changed with ``ros2 param set``; invalid values are rejected with
the reason.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Sequence
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from rclpy.clock import Clock as SteadyClock
from rclpy.clock import ClockType
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile
from rclpy.subscription import MessageInfo
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import Float64, String
from threadpoolctl import threadpool_limits

from ..analysis.flutter import default_lambda_max
from ..control.actuators import piezo_coefficient
from ..interfaces import topics
from ..interfaces.design import DesignError
from ..interfaces.levels import Level
from ..interfaces.sensors import SensorDescriptionError, SensorReader
from ..interfaces.state import StateReader
from ..model.bounds import sensor_bounds, state_bounds
from ..model.factory import model_from_settings
from ..monitoring.inputs import flight_problem
from ..monitoring.pipeline import (
    DATA_REBUILD,
    MODEL_REBUILD,
    MonitorPipeline,
    PipelineOutput,
    WarningChange,
    make_data_estimator,
)
from ..monitoring.settings import ESTIMATORS, MONITOR_SETTINGS, check_monitor_settings
from ..settings import Setting
from .authority import SourceGate, audit_parameter_services, source_setting, subscribe_checked
from .diagnostics import Diagnostics, format_value, level_byte
from .messages import (
    NonFiniteError,
    applied_from_msg,
    design_from_msg,
    flight_from_msg,
    float_msg,
    sensor_description_from_msg,
)
from .params import ParameterError, declare_params, overrides_list
from .qos import LATCHED_QOS, STATE_QOS, WARNING_QOS
from .runtime import StartupError, log_startup, log_startup_error, run_node

__all__ = ["PARAMS", "MonitorNode", "main"]

MAX_BATCH = 400  # inputs handed to the pipeline per worker iteration

#: node-only settings beside the monitor's ROS-free ones
NODE_SETTINGS: dict[str, Setting] = {
    "stale_timeout": Setting(1.0, "wall time without state after which the monitor reports STALE; set at start",
                             "s", lo=0.0, lo_open=True, read_only=True),
    # the suite's own replay tool (panel-flutter replay) publishes as bag_replay_<pid>
    "state_source": source_setting("plant,*/bag_replay_*", "state, dynamic_pressure, applied_command, sensors and "
                                   "sensors/layout"),
    "design_source": source_setting("controller,*/bag_replay_*", "controller/design"),
    "diagnostics_period": Setting(1.0, "period of /diagnostics", "s", lo=0.01, hi=3600.0, read_only=True),
    "state_queue_depth": Setting(2000, "depth of the state subscription queue (samples)", lo=1, hi=100000,
                                 read_only=True),
    "blas_threads": Setting(1, "limit BLAS to this many threads (0: leave as is); small matrices only lose with "
                            "threads", lo=0, hi=256, read_only=True),
}
PARAMS: dict[str, Setting] = {**MONITOR_SETTINGS, **NODE_SETTINGS}


def _percentile(values: Sequence[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q)) if len(values) else math.nan


class _MonitorDiagnostics(Diagnostics):
    """The node's Diagnostics plus the estimator and warning statuses in every array."""

    def __init__(self, node: MonitorNode, **kw: Any):
        self._monitor = node
        super().__init__(node, **kw)

    def publish(self, extra: Sequence[DiagnosticStatus] = ()) -> None:
        try:
            statuses = self._monitor._estimator_statuses()
        except Exception as exc:  # never let a formatting problem stop diagnostics
            statuses = [DiagnosticStatus(level=level_byte(Level.ERROR), name=f"{self.name}: estimators",
                                         message=f"status failed: {type(exc).__name__}: {exc}")]
        super().publish([*statuses, *extra])


class MonitorNode(Node):
    """Eigenvector-orientation monitor (node ``monitor``, default namespace ``/panel``).

    ``parameter_overrides``: dict ``{name: value}`` or a list of rclpy Parameters; other keyword
    arguments go to :class:`rclpy.node.Node` (e.g. ``context``).
    """

    def __init__(self, namespace: str = "/panel", parameter_overrides: Any = None, **kwargs: Any):
        super().__init__("monitor", namespace=namespace, parameter_overrides=overrides_list(parameter_overrides),
                         **kwargs)
        self._stop = threading.Event()
        try:
            self._init()
        except BaseException as exc:
            if isinstance(exc, StartupError):
                log_startup_error(self, exc)
            Node.destroy_node(self)
            raise

    def _init(self) -> None:
        self.params = declare_params(self, PARAMS, validate=self._validate, apply=self._apply)
        p = self.params
        log_startup(self, p)
        self._blas = threadpool_limits(int(p["blas_threads"])) if int(p["blas_threads"]) > 0 else None
        self._model = model_from_settings(p)
        self._n = self._model.n_dof
        try:
            self.pipeline = MonitorPipeline(self._model, self._monitor_values(p.as_dict()))
        except ValueError as exc:
            raise ParameterError(f"monitor settings: {exc}") from None
        self._reader = StateReader(self._model.labels,
                                   bounds=state_bounds(self._model, float(p["max_displacement"])))
        self.lambda_max = (float(p["lambda_max"]) if float(p["lambda_max"]) > 0
                           else default_lambda_max(self._model))
        self._inbox: deque[tuple[str, Any]] = deque()
        self._inbox_cv = threading.Condition()
        self._recv_wall: deque[tuple[int, float]] = deque(maxlen=20000)  # (state index, receive wall time)
        self._states = 0
        self._flights = 0
        self._last_state_wall: float | None = None
        self._published_level: Level | None = None
        self._stale = False
        self._stale_reason = ""
        self._lagging = False
        self._warn_lock = threading.RLock()  # the warning is published by the worker and the stale timer
        self._busy_until = 0.0
        self.latency_ms = {k: deque(maxlen=2000) for k in ESTIMATORS}
        self.compute_ms: deque[float] = deque(maxlen=2000)
        self._history = {k: deque(maxlen=100_000) for k in ESTIMATORS}
        self._events: deque = deque(maxlen=200)
        self._combined_changes: list[tuple[float, Level, str]] = []

        self._pub_angle = self.create_publisher(Float64, topics.MONITOR_ANGLE.name, 10)
        self._pub_angle_est = {k: self.create_publisher(Float64, t.name, 10) for k, t in topics.ANGLE_TOPICS.items()}
        self._pub_warning = self.create_publisher(DiagnosticStatus, topics.MONITOR_WARNING.name, WARNING_QOS)
        # A deep reader queue absorbs scheduling hiccups without dropping samples, which would break the
        # contiguous snapshot pairs of the data estimator.
        state_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=int(p["state_queue_depth"]),
                               reliability=STATE_QOS.reliability, durability=STATE_QOS.durability)
        self._hardware_id = topics.hardware_id(self.get_namespace(), self._model.config.name)
        self._diag = _MonitorDiagnostics(self, period=float(p["diagnostics_period"]),
                                         hardware_id=self._hardware_id, stamp=self._diag_stamp_ns)
        # inputs that make the warning are accepted only from the configured nodes (state_source: the plant's
        # streams; design_source: the controller's design)
        gates = self._gates = {
            topic.name: SourceGate(self, topic.name, p[source], what=topic.name,
                                   on_reject=lambda pub, n, t=topic.name: self._on_foreign(t, pub, n))
            for topic, source in ((topics.STATE, "state_source"), (topics.DYNAMIC_PRESSURE, "state_source"),
                                  (topics.APPLIED_COMMAND, "state_source"), (topics.SENSORS, "state_source"),
                                  (topics.SENSOR_LAYOUT, "state_source"), (topics.CONTROLLER_DESIGN, "design_source"))}
        subscribe_checked(self, JointState, topics.STATE.name, self._on_state, state_qos, gates[topics.STATE.name])
        subscribe_checked(self, FluidPressure, topics.DYNAMIC_PRESSURE.name, self._on_flight, STATE_QOS,
                          gates[topics.DYNAMIC_PRESSURE.name])
        subscribe_checked(self, String, topics.CONTROLLER_DESIGN.name, self._on_design, LATCHED_QOS,
                          gates[topics.CONTROLLER_DESIGN.name])
        self._c_p = piezo_coefficient(self._model.config)
        subscribe_checked(self, JointState, topics.APPLIED_COMMAND.name, self._on_applied, STATE_QOS,
                          gates[topics.APPLIED_COMMAND.name])
        self._init_sensors(state_qos)
        self._callers = audit_parameter_services(self)
        self._diag.set_status(Level.OK, "waiting for state")
        self._stale_timer = self.create_timer(0.1, self._check_stale,
                                              clock=SteadyClock(clock_type=ClockType.STEADY_TIME))
        self._worker = threading.Thread(target=self._work_loop, name="monitor-pipeline", daemon=True)
        self._worker.start()
        est = self.pipeline.model_estimator
        th = self.pipeline.logic["model"].thresholds
        self.get_logger().info(
            f"monitor on {self._model.config.name} ({self._n} DOFs): estimators "
            f"{', '.join(k for k in ESTIMATORS if self.pipeline.enabled(k))}; open-loop boundary lambda_cr = "
            f"{est.open_loop.lambda_cr:.6g}; WARN < {th.warn_angle:g} deg, ERROR < {th.error_angle:g} deg "
            f"(hysteresis {th.angle_hysteresis:g} deg)")

    @staticmethod
    def _monitor_values(values: dict[str, Any]) -> dict[str, Any]:
        return {k: v for k, v in values.items() if k in MONITOR_SETTINGS}

    # ------------------------------------------------------------------ parameters
    def _validate(self, merged: dict[str, Any], changed: dict[str, Any]) -> str | None:
        reason = check_monitor_settings(merged, getattr(self, "_n", None))
        if reason is None and hasattr(self, "_model") and any(k in changed for k in DATA_REBUILD):
            try:
                make_data_estimator(self._model, merged)
            except ValueError as exc:
                return f"data estimator: {exc}"
        return reason

    def _apply(self, merged: dict[str, Any], changed: dict[str, Any]) -> str | None:
        self._post("settings", (self._monitor_values(merged), self._monitor_values(changed)))
        if any(k in changed for k in MODEL_REBUILD):
            self.get_logger().info("model estimator settings changed: it is rebuilt in the worker")
        return None

    # ------------------------------------------------------------------ callbacks (cheap)
    def _post(self, kind: str, payload: Any) -> None:
        with self._inbox_cv:
            self._inbox.append((kind, payload))
            self._inbox_cv.notify()

    def _on_foreign(self, topic: str, publisher: str, count: int) -> None:
        gate = self._gates[topic]
        self._diag.event("input_wrong_source", f"{topic} from {publisher} ignored: accepted only from "
                         f"{gate.describe()} ({count} from it so far)", level=Level.ERROR)

    def _on_state(self, msg: JointState, info: MessageInfo | None) -> None:
        recv = time.monotonic()
        s = self._reader.parse(msg)
        if s is None:
            self._diag.event(self._reader.error_kind or "bad_state", self._reader.error)
            return
        if self._reader.notice:
            self._diag.event("time_jump", self._reader.notice)
            self._post("restart", None)
        if s.duplicate:
            return
        self._last_state_wall = recv
        self._states += 1
        self._post("state", (s.t_ns, s.x, recv))

    def _on_flight(self, msg: FluidPressure, info: MessageInfo | None) -> None:
        sample = flight_from_msg(msg)
        reason = flight_problem(self._model, sample.q_pa, self.lambda_max)
        if reason:
            self._diag.event("bad_flight_condition", f"dynamic_pressure: {reason}; ignored")
            return
        self._flights += 1
        self._post("flight", sample)

    def _on_applied(self, msg: JointState, info: MessageInfo | None) -> None:
        sample = applied_from_msg(msg, self._c_p)
        if sample is None:
            self._diag.event("bad_applied_command", "applied_command with NaN/inf effort; ignored")
            return
        v_max = self._model.config.piezo.v_max  # the plant saturates every command at most here
        if np.any(np.abs(sample.voltages) > v_max * (1.0 + 1e-9)):
            self._diag.event("bad_applied_command", f"applied_command beyond the piezo limit {v_max:g} V "
                             f"(max |V| = {float(np.max(np.abs(sample.voltages))):.4g} V); ignored")
            return
        self._post("applied", sample)

    # ------------------------------------------------------------------ sensors (output-only estimator)
    def _init_sensors(self, qos: QoSProfile) -> None:
        self._sensor_reader: SensorReader | None = None
        self._sensor_samples = 0
        self._sensors_early = 0  # samples before a description
        self._recv_wall_sensors: deque[tuple[int, float]] = deque(maxlen=20000)
        self._sensor_index = 0
        self._sensor_missing_reported = 0
        g = self._gates
        subscribe_checked(self, JointState, topics.SENSORS.name, self._on_sensors, qos, g[topics.SENSORS.name])
        subscribe_checked(self, String, topics.SENSOR_LAYOUT.name, self._on_sensor_layout, LATCHED_QOS,
                          g[topics.SENSOR_LAYOUT.name])

    def _on_sensor_layout(self, msg: String, info: MessageInfo | None) -> None:
        try:
            desc = sensor_description_from_msg(msg)
        except SensorDescriptionError as exc:
            self._diag.event("bad_sensor_layout", f"sensors/layout: {exc}")
            return
        try:
            bounds = sensor_bounds(self._model, desc.kinds, float(self.params["max_displacement"]))
        except ValueError as exc:
            self._diag.event("bad_sensor_layout", f"sensors/layout: {exc}")
            return
        reader = self._sensor_reader
        if reader is None or reader.labels != desc.channel_names or not np.array_equal(reader.bounds, bounds):
            self._sensor_reader = SensorReader(desc, bounds=bounds)
        self._post("sensor_layout", desc)

    def _on_sensors(self, msg: JointState, info: MessageInfo | None) -> None:
        recv = time.monotonic()
        reader = self._sensor_reader
        if reader is None:
            self._sensors_early += 1
            self._diag.event("sensors_without_layout", "sensors sample before the sensors/layout description: ignored")
            return
        s = reader.parse(msg)
        if s is None:
            self._diag.event(f"sensors_{reader.error_kind or 'bad'}", reader.error)
            return
        if reader.notice:
            self._diag.event("time_jump", reader.notice)
            if self._states == 0:  # no state stream to tell: the sensors' clock restarted
                self._post("restart", None)
        if s.duplicate:
            return
        self._last_state_wall = recv
        self._sensor_samples += 1
        self._post("sensors", (s.t_ns, s.y, recv))

    def _recv_of_sensor(self, index: int) -> float | None:
        for i, w in reversed(self._recv_wall_sensors):
            if i == index:
                return w
            if i < index:
                break
        return None

    def _on_design(self, msg: String, info: MessageInfo | None) -> None:
        try:
            design = design_from_msg(msg)
        except DesignError as exc:
            self._diag.event("bad_design", f"controller/design: {exc}")
            return
        self._post("design", design)

    # ------------------------------------------------------------------ worker
    def _work_loop(self) -> None:
        while not self._stop.is_set():
            with self._inbox_cv:
                if not self._inbox:
                    self._inbox_cv.wait(0.02)
                # a bounded batch (0.2 s of states at 2 kHz): a backlog never delays a shutdown for long
                items = [self._inbox.popleft() for _ in range(min(len(self._inbox), MAX_BATCH))]
            t0 = time.monotonic()
            try:
                self._process(items)
            except Exception as exc:  # never die silently
                if self._stop.is_set() or not self.context.ok():
                    return
                self._diag.event("internal_error", f"{type(exc).__name__}: {exc}", level=Level.ERROR)
                self.get_logger().error(f"monitor pipeline failed: {type(exc).__name__}: {exc}")
            if time.monotonic() - t0 > 0.5 * float(self.params["stale_timeout"]):
                # a long computation (a new design's analysis) can starve the subscriptions of the GIL: give
                # them stale_timeout from now before calling the input stale
                self._busy_until = time.monotonic()
            self._check_stale()

    def _lag_s(self) -> float:
        """Wall time the oldest state (or sensor sample) not yet processed has waited (0 when the worker keeps
        up)."""
        with self._inbox_cv:
            for kind, payload in self._inbox:
                if kind in ("state", "sensors"):
                    return time.monotonic() - payload[2]
        return 0.0

    def _process(self, items: list[tuple[str, Any]]) -> None:
        pipe = self.pipeline
        T: list[int] = []
        X: list[np.ndarray] = []
        TS: list[int] = []
        Y: list[np.ndarray] = []

        def flush() -> None:
            if T:
                pipe.feed(T, np.asarray(X))
                T.clear()
                X.clear()
            if TS:
                try:
                    pipe.feed_sensors(TS, np.asarray(Y))
                except ValueError as exc:  # samples of another description than the pipeline's
                    self._diag.event("sensors_rejected", f"sensor samples not fed: {exc}")
                TS.clear()
                Y.clear()

        for kind, payload in items:
            if kind == "state":
                t_ns, x, recv = payload
                self._recv_wall.append((pipe.received + len(T), recv))
                T.append(t_ns)
                X.append(x)
                continue
            if kind == "sensors":
                t_ns, y, recv = payload
                self._recv_wall_sensors.append((pipe.sensors_received + len(TS), recv))
                TS.append(t_ns)
                Y.append(y)
                continue
            flush()
            if kind == "sensor_layout":
                pipe.set_sensors(payload)
            elif kind == "flight":
                pipe.add_flight(payload)
            elif kind == "applied":
                pipe.add_applied(payload)
            elif kind == "design":
                pipe.set_design(payload)
            elif kind == "restart":
                pipe.restart()
            elif kind == "settings":
                pipe.reconfigure(*payload)
        flush()
        t0 = time.monotonic()
        out = pipe.process()
        if out.updates:
            self.compute_ms.append(1e3 * (time.monotonic() - t0) / len(out.updates))
        self._publish(out)

    def _recv_of(self, index: int) -> float | None:
        for i, w in reversed(self._recv_wall):
            if i == index:
                return w
            if i < index:
                break
        return None

    def _publish(self, out: PipelineOutput) -> None:
        pipe = self.pipeline
        src = pipe.angle_source()
        now = time.monotonic()
        for u in out.updates:
            try:  # REP-103: radians on topics
                msg = float_msg(math.radians(u.estimate.angle_deg), f"{u.estimator} angle")
            except NonFiniteError as exc:  # the pipeline skips non-finite estimates; last line of defence
                self._diag.event("nonfinite_suppressed", str(exc), level=Level.ERROR)
                continue
            self._pub_angle_est[u.estimator].publish(msg)
            if u.estimator == src:
                self._pub_angle.publish(msg)
            self._history[u.estimator].append(u.estimate)
            recv = self._recv_of(u.index) if u.stream == "state" else self._recv_of_sensor(u.index)
            if recv is not None:
                self.latency_ms[u.estimator].append(1e3 * (now - recv))
        for ch in out.changes:
            self._events.append(ch)
            self._log("warning" if ch.new > ch.old else "info", f"[{ch.estimator}] {ch.reason}")
        for w in out.warnings:
            self._combined_changes.append((w.stamp, w.level, w.reason))
            old = "none" if w.old is None else w.old.name
            self._log("error" if w.level == Level.ERROR else "warning" if w.level > (w.old or Level.OK) else "info",
                      f"flutter warning {old} -> {w.level.name} at t = {w.stamp:.3f} s: {w.reason}")
        if out.warnings:
            with self._warn_lock:
                if not self._stale:
                    for w in out.warnings:  # every change, also several from one batch (a monitor catching up)
                        self._publish_warning_locked(w)
        for note in out.notes:
            self._diag.event("state_gap" if "gap" in note else "pipeline", note, level=Level.OK)
        if out.losses:
            lost = sum(k for _, k in out.losses)
            self._diag.event("state_loss", f"{lost} state(s) missing in {len(out.losses)} gap(s) before t = "
                             f"{out.losses[-1][0]:.4f} s; in total {pipe.losses.describe()}", level=Level.WARN)
        missing = pipe.sensor_losses.missing
        if missing > self._sensor_missing_reported:
            self._diag.event("sensor_loss", f"{missing - self._sensor_missing_reported} more sensor sample(s) "
                             f"missing; in total {pipe.sensor_losses.describe()}", level=Level.WARN)
            self._sensor_missing_reported = missing
        for note in out.loops:
            self.get_logger().info(f"model estimator: {note}")

    def _check_stale(self) -> None:
        """STALE when no state came for ``stale_timeout``. Runs on a steady timer in the executor (independent
        of the worker) and after every worker batch. A worker lagging that far behind the state stream
        (overload) is reported on /diagnostics (WARN, ``processing_lag_s``), not as STALE: a replay faster than
        real time lags by design and its warnings must still come in order."""
        last = self._last_state_wall
        timeout = float(self.params["stale_timeout"])
        now = time.monotonic()
        lag = self._lag_s()
        if lag > timeout and not self._lagging:
            self._diag.event("processing_lag", f"processing lags {lag:.1f} s behind the state stream (overloaded): "
                             "the published level describes the past", level=Level.WARN)
        self._lagging = lag > timeout
        # a long computation (a new design's analysis) can starve the subscriptions of the GIL: they get
        # stale_timeout from its end (_busy_until) before the input counts as stale
        if last is not None and now - max(last, self._busy_until) > timeout:
            reason = f"no state for more than {timeout:g} s: the monitor cannot judge the panel"
        else:
            reason = ""
        with self._warn_lock:
            stale = bool(reason)
            if stale == self._stale:
                return
            self._stale, self._stale_reason = stale, reason
            if stale:
                self.get_logger().warning(f"monitor/warning STALE: {reason}")
            else:
                level = self.pipeline.level
                self.get_logger().info("state resumed: monitor/warning "
                                       + (f"back to {level.name}" if level is not None else "waits for an estimate"))
            if stale or self.pipeline.level is not None:
                self._publish_warning()

    def _log(self, severity: str, text: str) -> None:
        # rclpy fixes the severity per call site: one call site per severity
        logger = self.get_logger()
        if severity == "error":
            logger.error(text)
        elif severity == "warning":
            logger.warning(text)
        else:
            logger.info(text)

    def _publish_warning(self, change: WarningChange | None = None) -> None:
        with self._warn_lock:
            self._publish_warning_locked(change)

    def _publish_warning_locked(self, change: WarningChange | None = None) -> None:
        """``monitor/warning``: ``change`` (a level change, stamped with its sim time in ``stamp_s``),
        else the current level (STALE while no state arrives)."""
        pipe = self.pipeline
        stamp: float | None = None
        if change is not None:
            level, reason, src, stamp = change.level, change.reason, change.source, change.stamp
        elif self._stale:
            level, reason, src = Level.STALE, self._stale_reason, "none"
        elif pipe.level is None:
            return
        else:
            level, reason, src = pipe.level, pipe.reason, pipe.source
        st = DiagnosticStatus(level=level_byte(level), name=self._status_name("flutter warning"),
                              message=reason, hardware_id=self._hardware_id)
        kv = [KeyValue(key="level", value=level.name), KeyValue(key="source", value=src)]
        if stamp is not None:
            kv.append(KeyValue(key="stamp_s", value=format_value(stamp, "stamp_s")))
        for k in ESTIMATORS:
            kv.append(KeyValue(key=f"{k}_level", value=pipe.logic[k].level.name))
            e = pipe.last[k]
            if e is not None:
                kv += [KeyValue(key=f"{k}_angle_deg", value=format_value(e.angle_deg)),
                       KeyValue(key=f"{k}_lambda", value=format_value(e.lam)),
                       KeyValue(key=f"{k}_lambda_cr", value=format_value(e.lambda_cr)),
                       KeyValue(key=f"{k}_margin", value=format_value(e.margin)),
                       KeyValue(key=f"{k}_lead_time_s", value=format_value(e.lead_time_s)),
                       KeyValue(key=f"{k}_stamp_s", value=format_value(e.stamp, "stamp_s"))]
        st.values = kv
        self._published_level = level
        try:
            self._pub_warning.publish(st)
        except Exception:  # context already shut down
            pass

    # ------------------------------------------------------------------ diagnostics
    def _status_name(self, part: str) -> str:
        return topics.status_name(self.get_fully_qualified_name(), part)

    def _diag_stamp_ns(self) -> int:
        if self.pipeline.last_stamp_ns is not None:
            return self.pipeline.last_stamp_ns  # the state stamps' time base (sim or ROS time)
        return self.get_clock().now().nanoseconds

    def _estimator_statuses(self) -> list[DiagnosticStatus]:
        pipe = self.pipeline
        now = time.monotonic()
        last = self._last_state_wall
        timeout = float(self.params["stale_timeout"])
        if last is None:
            self._diag.set_status(Level.OK, "waiting for state")
        elif now - last > timeout:
            self._diag.set_status(Level.STALE, f"no state for {now - last:.1f} s (stale)")
        elif (lag := self._lag_s()) > timeout:
            self._diag.set_status(Level.WARN, f"receiving state, but the processing lags {lag:.1f} s behind "
                                  "(overloaded): the published level describes the past")
        else:
            self._diag.set_status(Level.OK, f"receiving state ({self._states} accepted, {self._reader.rejected} "
                                  "rejected)")
        self._diag.update(states_accepted=self._states, states_rejected=self._reader.rejected,
                          flight_messages=self._flights, controller=pipe.loop_note, backlog=pipe.pending,
                          lambda_max=self.lambda_max, processing_lag_s=self._lag_s(),
                          states_missing=pipe.losses.missing,
                          state_gaps=pipe.losses.gaps, state_loss=pipe.losses.describe(),
                          inputs_wrong_source=sum(g.rejected_total for g in self._gates.values()),
                          inputs_wrong_source_by_publisher="; ".join(
                              f"{k}: {g.summary()}" for k, g in self._gates.items() if g.rejected_total) or "none")
        hw = self._hardware_id
        out = []
        for name in ESTIMATORS:
            st = DiagnosticStatus(name=self._status_name(f"{name} estimator"), hardware_id=hw)
            kv: list[KeyValue] = [KeyValue(key="enabled", value=str(pipe.enabled(name)).lower())]
            e = pipe.last[name]
            if not pipe.enabled(name):
                st.level, st.message = level_byte(Level.OK), "disabled"
            elif e is None:
                st.level = level_byte(Level.STALE if self._stale or last is None else Level.OK)
                st.message = pipe.why_none[name] or "no estimate yet"
            else:
                lg = pipe.logic[name]
                st.level = level_byte(Level.STALE if self._stale else lg.level)
                st.message = f"{lg.level.name}: {lg.reason}" + (" (input stale)" if self._stale else "")
                if pipe.why_none[name]:
                    st.message += f"; latest update skipped: {pipe.why_none[name]}"
                kv += [KeyValue(key=k, value=format_value(v, k)) for k, v in e.as_dict().items()]
            kv.append(KeyValue(key="updates", value=str(pipe.updates_count[name])))
            kv.append(KeyValue(key="update_latency_ms_p50", value=format_value(_percentile(self.latency_ms[name], 50))))
            kv.append(KeyValue(key="update_latency_ms_p99", value=format_value(_percentile(self.latency_ms[name], 99))))
            if name == "model":
                kv.append(KeyValue(key="eigen_analyses", value=str(pipe.model_estimator.evaluations)))
            elif name == "sensors":
                kv += self._sensor_status_values()
            else:
                d = pipe.data_estimator
                kv += [KeyValue(key="window_fill", value=format_value(d.fill)),
                       KeyValue(key="window_s", value=format_value(float(pipe.settings["data.window"]))),
                       KeyValue(key="rank", value=str(pipe.settings["data.rank"])),
                       KeyValue(key="lag", value=str(pipe.settings["data.lag"])),
                       KeyValue(key="gaps", value=str(d.gaps)),
                       KeyValue(key="bridged_samples", value=str(d.bridged))]
            st.values = kv
            out.append(st)
        level = Level.STALE if self._stale else pipe.level
        warn = DiagnosticStatus(level=level_byte(Level.OK if level is None else level),
                                name=self._status_name("flutter warning"),
                                message=pipe.reason, hardware_id=hw,
                                values=[KeyValue(key="level", value="none" if level is None else level.name),
                                        KeyValue(key="sources", value=",".join(pipe.warning_names())),
                                        KeyValue(key="angle_source", value=pipe.angle_source()),
                                        KeyValue(key="changes", value=str(len(self._combined_changes)))])
        out.append(warn)
        return out

    def _sensor_status_values(self) -> list[KeyValue]:
        pipe = self.pipeline
        reader = self._sensor_reader
        desc = pipe.sensor_description
        kv = [KeyValue(key="sensors", value="none" if desc is None else desc.describe()),
              KeyValue(key="samples_accepted", value=str(self._sensor_samples)),
              KeyValue(key="samples_rejected", value=str(0 if reader is None else reader.rejected)),
              KeyValue(key="samples_before_layout", value=str(self._sensors_early)),
              KeyValue(key="samples_missing", value=str(pipe.sensor_losses.missing)),
              KeyValue(key="sample_loss", value=pipe.sensor_losses.describe())]
        if reader is not None:
            kv += [KeyValue(key=f"rejected_{k}", value=str(v)) for k, v in sorted(reader.rejected_by_kind.items())]
            if reader.error:
                kv.append(KeyValue(key="last_rejection", value=reader.error))
        est = pipe.sensor_estimator
        if est is not None:
            kv += [KeyValue(key="window_fill", value=format_value(est.fill)),
                   KeyValue(key="window_s", value=format_value(float(pipe.settings["sensors.window"]))),
                   KeyValue(key="angle", value=str(pipe.settings["sensors.angle"])),
                   KeyValue(key="gaps", value=str(est.gaps)), KeyValue(key="bridged_samples", value=str(est.bridged)),
                   KeyValue(key="tracker_restarts", value=str(est.tracker.restarts))]
        return kv

    # ------------------------------------------------------------------ introspection (tests, demo, bench)
    @property
    def level(self) -> Level | None:
        return Level.STALE if self._stale else self.pipeline.level

    @property
    def warning_reason(self) -> str:
        return self.pipeline.reason

    @property
    def model_estimator(self):
        return self.pipeline.model_estimator

    @property
    def data_estimator(self):
        return self.pipeline.data_estimator

    @property
    def sensor_estimator(self):
        return self.pipeline.sensor_estimator

    def last_estimate(self, name: str):
        return self.pipeline.last[name]

    def history(self, name: str) -> list:
        """Recent estimates of ``model``, ``data`` or ``sensors`` (oldest first, up to 100 000)."""
        return list(self._history[name])

    def estimator_level(self, name: str) -> Level:
        return self.pipeline.logic[name].level

    @property
    def level_changes(self) -> list[tuple[float, Level, str]]:
        """Combined level changes (sim time [s], new level, reason)."""
        return list(self._combined_changes)

    @property
    def estimator_events(self) -> list:
        return list(self._events)

    def latency_stats(self) -> dict[str, dict[str, float]]:
        """Per estimator: p50/p99 of the update latency [ms] and the update count."""
        return {k: {"latency_p50_ms": _percentile(self.latency_ms[k], 50),
                    "latency_p99_ms": _percentile(self.latency_ms[k], 99),
                    "compute_p50_ms": _percentile(self.compute_ms, 50),
                    "updates": float(self.pipeline.updates_count[k])} for k in ESTIMATORS}

    def destroy_node(self) -> None:
        self._stop.set()
        worker = getattr(self, "_worker", None)
        if worker is not None and worker is not threading.current_thread():
            with self._inbox_cv:
                self._inbox_cv.notify_all()
            worker.join(timeout=5.0)
        diag = getattr(self, "_diag", None)
        if diag is not None:
            diag.destroy()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Console script ``monitor`` (``ros2 run panel_flutter_ros monitor``)."""
    return run_node(MonitorNode, args, description=__doc__, executor="events")


if __name__ == "__main__":
    raise SystemExit(main())
