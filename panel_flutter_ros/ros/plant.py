"""``plant`` node: the panel simulator on the ROS graph (DESIGN §2 "Plant").

The numerics — exact ZOH stepping, turbulence, lambda ramp, command timing, divergence guard —
are :class:`panel_flutter_ros.sim.PlantSimulator`; this node paces it to the wall clock (or runs
as fast as possible), waits for the controller in lock-step mode, and publishes.

Topics (relative names, default namespace ``/panel``; :mod:`panel_flutter_ros.interfaces.topics`):

* publishes ``state`` (sensor_msgs/JointState): DOF labels, W, W', every ``1/publish_rate`` s of
  simulation time, ``header.frame_id`` the panel frame (``frame_id``);
* publishes ``dynamic_pressure`` (sensor_msgs/FluidPressure, q [Pa]) stamped like the state it applies
  to, at ``pressure_rate`` and at every change, and ``lambda`` (std_msgs/Float64, the non-dimensional
  parameter, for dashboards);
* publishes ``/clock`` (rosgraph_msgs/Clock) at ``clock_rate`` when the stamps are sim time and
  ``publish_clock`` (remap it per suite: ``-r /clock:=/wing2/clock``; the launch file does);
* publishes ``/diagnostics``: level, sim time, lambda, achieved rates, command statistics;
* publishes ``sensors`` (sensor_msgs/JointState: channel names, values [SI] in ``position``) at the
  sampled states — virtual accelerometers / strain gauges (``sensors.*`` parameters, default the 9
  accelerometers ``acc9`` with 5 % noise; ``sensors.layout: none`` switches them off) — and
  ``sensors/layout`` (std_msgs/String JSON, latched: :class:`~panel_flutter_ros.interfaces.sensors.SensorDescription`);
* subscribes ``piezo_command`` (std_msgs/Float64MultiArray, :mod:`panel_flutter_ros.interfaces.command`).

**Time base** (``time_base``, fixed at start; one per run, never mixed): ``sim`` stamps everything
with the simulation time (0 at start, never going back, also not on reset) and publishes the clock —
the other nodes run with ``use_sim_time:=true``; ``ros`` stamps with the ROS time of this node's
clock at the first step plus the simulation time, so in real time (``real_time_factor`` 1, no
lock-step) the stamps are ROS time and the other nodes keep the system clock; a plant that falls
behind real time publishes late, and ``stamp_lag_s`` on /diagnostics says by how much. ``auto``
(default) is ``ros`` when the plant starts in real time without lock-step, else ``sim``.
Echoed command stamps are mapped back to simulation time.

Services: ``~/reset`` and ``~/impulse`` (std_srvs/Trigger), applied at the next step boundary; every
call is logged with the calling node (service introspection), as are ``ros2 param set`` callers.

Authority: ``piezo_command`` is applied only from the node(s) named by ``command_source`` (default
``controller`` in the plant's namespace; the publisher of each message is checked): any other
publisher's commands are ignored, counted and reported (ERROR) on /diagnostics. The protections
(``command_timeout``, ``divergence_limit``, ``lambda_max``) and what the loop design assumes are
read-only at run time (:func:`panel_flutter_ros.sim.plant.plant_settings`).

Run: ``ros2 run panel_flutter_ros plant --ros-args -p lambda:=300.0`` (doubles need a decimal
point), or in-process: ``PlantNode(parameter_overrides={'lambda': 300.0})`` added to any executor
(the node steps in its own thread, started by the constructor unless ``start=False``).
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
from rclpy.node import Node
from rclpy.subscription import MessageInfo
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import Float64, Float64MultiArray, String
from std_srvs.srv import Trigger

from ..control.actuators import piezo_coefficient
from ..interfaces import topics
from ..interfaces.command import AppliedCommand, CommandError
from ..interfaces.flight import FlightSample
from ..interfaces.levels import Level
from ..interfaces.state import PlantSample
from ..model.factory import PANEL_SETTINGS, model_from_settings
from ..settings import Setting
from ..sim.plant import STRUCTURAL, PlantSimulator, Structure, build_structure, check_settings, plant_settings
from .authority import CallerLog, SourceGate, audit_parameter_services, source_setting, subscribe_checked
from .diagnostics import Diagnostics
from .messages import (
    AppliedMessage,
    NonFiniteError,
    SensorMessage,
    StateMessage,
    command_from_msg,
    flight_msg,
    float_msg,
    ns_to_stamp,
    sensor_description_msg,
)
from .params import ParameterError, declare_params, overrides_list
from .qos import CLOCK_QOS, COMMAND_QOS, LATCHED_QOS, STATE_QOS
from .runtime import StartupError, log_startup, log_startup_error, run_node

__all__ = ["NODE_SETTINGS", "PlantNode", "main"]

MAX_LAG = 0.2  # [s] wall: further behind schedule than this, the pacing re-anchors (an overrun)

#: node-only settings beside the simulator's (:func:`panel_flutter_ros.sim.plant.plant_settings`)
NODE_SETTINGS: dict[str, Setting] = {
    "time_base": Setting("auto", "stamps of state, dynamic_pressure and /diagnostics: sim = simulation time "
                         "from 0 (and /clock), ros = ROS time at the first step + simulation time (real time "
                         "only); auto = ros if real_time_factor is 1 and lock_step false at start, else sim",
                         choices=("auto", "sim", "ros"), read_only=True),
    "frame_id": Setting("", "header.frame_id of state and dynamic_pressure: the panel frame (x along the flow, "
                        "y across, z normal, w positive); empty = the namespace (/panel -> panel)", read_only=True),
    "command_source": source_setting("controller", "piezo_command"),
}


class PlantNode(Node):
    """The panel simulator (see the module docstring).

    ``namespace`` defaults to ``/panel`` (a ``__ns`` remap overrides it); ``parameter_overrides``
    a dict or a list of rclpy Parameters; ``start=False`` defers the stepping thread to
    :meth:`start`. Other keyword arguments go to ``rclpy.node.Node``.
    """

    def __init__(self, namespace: str = "/panel", parameter_overrides: Any = None, *, start: bool = True,
                 node_name: str = "plant", **kwargs: Any):
        super().__init__(node_name, namespace=namespace, parameter_overrides=overrides_list(parameter_overrides),
                         **kwargs)
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="plant-discretize")
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        try:
            self._init(start)
        except BaseException as exc:
            if isinstance(exc, StartupError):
                log_startup_error(self, exc)
            self._pool.shutdown(wait=False)
            Node.destroy_node(self)  # a half-built node must not stay in the context
            raise

    # ------------------------------------------------------------------ setup
    def _init(self, start: bool) -> None:
        panel = declare_params(self, PANEL_SETTINGS)
        node = declare_params(self, NODE_SETTINGS)
        log_startup(self, panel)
        base = model_from_settings(panel)
        self.labels = list(base.labels)
        self.n = base.n_dof
        self.params = declare_params(self, plant_settings(base),
                                     validate=lambda m, c: check_settings(base, m, c) or self._time_base_problem(m),
                                     apply=self._apply)
        p0 = self.params
        tb = str(node["time_base"])
        if tb == "auto":
            tb = "ros" if float(p0["real_time_factor"]) == 1.0 and not p0["lock_step"] else "sim"
        self.time_base = tb
        reason = self._time_base_problem(p0.as_dict())
        if reason:
            raise ParameterError(f"invalid parameter {reason}")
        #: stamp = simulation time + offset (0 for sim time; ROS time at the first step for ``ros``)
        self.stamp_offset_ns = 0
        self.frame_id = str(node["frame_id"]) or topics.panel_frame(self.get_namespace())
        self.sim = PlantSimulator(base, self.params.as_dict(), pool=self._pool)

        # cross-thread hand-over to the stepping thread
        self._lock = threading.Lock()
        self._pending_params: list[tuple[dict, dict, Structure | None]] = []
        self._pending_ops: list[str] = []
        self._pub_wall = time.monotonic()
        self._pub_t_ns = 0
        self._rtf = float(self.params["real_time_factor"])
        self._pub_times: dict[int, float] = {}  # state stamp -> wall time of publication (latency)
        self._latencies: deque[float] = deque(maxlen=4000)
        self.stats: dict[str, Any] = dict(publishes=0, resends=0, overruns=0, state_rate_hz=0.0,
                                          real_time_factor=0.0)
        self._rate_mark = (time.monotonic(), 0, 0)
        self._finished_reported = False

        self._state_msg = StateMessage(self.labels, frame_id=self.frame_id)
        self._pub_state = self.create_publisher(JointState, topics.STATE.name, STATE_QOS)
        self._pub_flight = self.create_publisher(FluidPressure, topics.DYNAMIC_PRESSURE.name, STATE_QOS)
        self._pub_lambda = self.create_publisher(Float64, topics.LAMBDA.name, STATE_QOS)
        self._pub_applied = self.create_publisher(JointState, topics.APPLIED_COMMAND.name, STATE_QOS)
        self._applied_msg = AppliedMessage(self.sim.layout.labels, piezo_coefficient(base.config))
        # ROS-time stamps: the system clock is the clock, so no clock topic exists at all
        self._pub_clock = (self.create_publisher(Clock, topics.CLOCK.name, CLOCK_QOS) if self.time_base == "sim"
                           else None)
        self._clock_msg = Clock()
        self._init_sensors()
        self._answer: Callable[[PlantSample], np.ndarray | None] | None = None
        self.diag = Diagnostics(self, hardware_id=topics.hardware_id(self.get_namespace(), base.config.name),
                                stamp=lambda: self.sim.t_ns + self.stamp_offset_ns)
        self.diag.set_status(Level.OK, "starting")
        self.command_gate = SourceGate(self, topics.PIEZO_COMMAND.name, node["command_source"],
                                       what="piezo_command", on_reject=self._on_forged_command)
        self._sub_cmd = subscribe_checked(self, Float64MultiArray, topics.PIEZO_COMMAND.name, self._on_command,
                                          COMMAND_QOS, self.command_gate)
        srv_reset = self.create_service(Trigger, "~/reset", self._srv_reset)
        srv_impulse = self.create_service(Trigger, "~/impulse", self._srv_impulse)
        self._callers = [CallerLog(self, srv_reset), CallerLog(self, srv_impulse), *audit_parameter_services(self)]
        p = self.params
        clock = (f"simulation time, {self._pub_clock.topic_name} at {p['clock_rate']:g} Hz"
                 if p["publish_clock"] and self._pub_clock is not None
                 else "simulation time, no clock published (publish_clock false)")
        self.get_logger().info(
            f"panel {base.config.name}: {self.n} DOFs, {self.sim.layout.n_patches} patches "
            f"({self.sim.layout.describe()}), dt={p['dt']:g} s, state at {p['publish_rate']:g} Hz, "
            f"real_time_factor={p['real_time_factor']:g}, lock_step={p['lock_step']}, "
            f"commands: {self.sim.commands.timing.describe()}; stamps: "
            f"{'ROS time (system clock), no clock published' if self.time_base == 'ros' else clock}; "
            f"frame {self.frame_id}; piezo_command accepted from {self.command_gate.describe()}")
        if start:
            self.start()

    # ------------------------------------------------------------------ compatibility views
    @property
    def t_ns(self) -> int:
        return self.sim.t_ns

    @property
    def state(self) -> np.ndarray:
        """Copy of the current state ``[W; W']``."""
        return self.sim.x.copy()

    @property
    def structure(self) -> Structure:
        return self.sim.struct

    # ------------------------------------------------------------------ parameters
    def _time_base_problem(self, merged: dict) -> str | None:
        """Why ``merged`` does not fit the time base fixed at start (ROS-time stamps need real time), or None."""
        if getattr(self, "time_base", None) != "ros":
            return None
        if float(merged["real_time_factor"]) != 1.0 or merged["lock_step"]:
            return ("time_base is 'ros' (the stamps are ROS time, fixed at start): real_time_factor must stay 1.0 "
                    "and lock_step false; for other speeds or lock-step start the plant with time_base:=sim "
                    "(or real_time_factor/lock_step set at start with time_base auto) and the other nodes with "
                    "use_sim_time:=true")
        return None

    def _apply(self, merged: dict, changed: dict) -> str | None:
        struct = None
        if any(k in changed for k in STRUCTURAL):
            try:
                struct = build_structure(self.sim.base_model, merged, self._pool)
            except ValueError as exc:
                return str(exc)
        with self._lock:
            self._pending_params.append((dict(merged), dict(changed), struct))
        with self.sim.commands.condition:
            self.sim.commands.condition.notify_all()  # a lock-step wait re-checks its configuration
        return None

    # ------------------------------------------------------------------ services & subscriptions
    def _request(self, op: str) -> None:
        with self._lock:
            self._pending_ops.append(op)
        with self.sim.commands.condition:
            self.sim.commands.condition.notify_all()

    def _srv_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self._request("reset")
        response.success = True
        response.message = f"reset requested at t={self.sim.t_ns * 1e-9:.6f} s; applied at the next step"
        return response

    def _srv_impulse(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        p = self.params
        self._request("impulse")
        response.success = True
        response.message = (f"impulse of {p['impulse_magnitude']:g} N s at ({p['impulse_x']:g} a, "
                            f"{p['impulse_y']:g} b) requested at t={self.sim.t_ns * 1e-9:.6f} s; applied at the "
                            "next step")
        return response

    def _sim_now_ns(self) -> int:
        """Current simulation time as seen from the wall clock (a command's receive time)."""
        t0, w0, rtf = self._pub_t_ns, self._pub_wall, self._rtf
        if rtf <= 0.0 or self.params["lock_step"]:
            return t0  # sim time does not run while the plant waits for the answer
        dt = int((time.monotonic() - w0) * rtf * 1e9)
        return t0 + min(max(dt, 0), self.sim.period_ns)

    def _on_forged_command(self, publisher: str, count: int) -> None:
        self.diag.event("command_wrong_source", f"piezo_command from {publisher} ignored: commands are accepted "
                        f"only from {self.command_gate.describe()} ({count} from it so far)", level=Level.ERROR)

    def _on_command(self, msg: Float64MultiArray, info: MessageInfo | None) -> None:
        sim = self.sim
        try:
            cmd = command_from_msg(msg, sim.layout.n_patches)
        except CommandError as exc:
            sim.commands.stats.rejected += 1
            self.diag.event("bad_command", str(exc))
            return
        self._accept(cmd.voltages, None if cmd.echo_ns is None else cmd.echo_ns - self.stamp_offset_ns)

    def _accept(self, voltages: np.ndarray, echo_ns: int | None) -> None:
        """A command answering the state at simulation time ``echo_ns`` (the published stamp minus
        ``stamp_offset_ns``)."""
        reason = self.sim.commands.submit(voltages, echo_ns, self._sim_now_ns())
        if reason:
            self.diag.event("bad_command", reason)
            return
        if echo_ns is not None:
            sent = self._pub_times.get(echo_ns)
            if sent is not None:
                self._latencies.append(time.monotonic() - sent)

    def attach_controller(self, answer: Callable[[PlantSample], np.ndarray | None]) -> None:
        """Close the loop in-process (``plant_controller``): after publishing each state the stepping
        thread calls ``answer(sample)`` (:class:`~panel_flutter_ros.interfaces.state.PlantSample`: stamp,
        state, the sensor sample published with it, the dynamic pressure last published) and submits the
        voltages it returns as the answer to that state (same slot rule and checks as a received command).
        No transport hop and no second thread to be scheduled: a stall of the process delays both alike,
        so commands are not late in sim time.
        ``piezo_command`` from the network is then not subscribed: only the attached controller acts."""
        self._answer = answer
        if self._sub_cmd is not None:
            self.destroy_subscription(self._sub_cmd)
            self._sub_cmd = None

    # ------------------------------------------------------------------ thread control
    def start(self) -> None:
        """Start the stepping thread (the constructor does, unless ``start=False``)."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="plant-step", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        with self.sim.commands.condition:
            self.sim.commands.condition.notify_all()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)

    def destroy_node(self) -> None:
        if hasattr(self, "sim"):
            self.stop()
        self._pool.shutdown(wait=False, cancel_futures=True)
        if hasattr(self, "diag"):
            self.diag.destroy()
        super().destroy_node()

    # ------------------------------------------------------------------ stepping thread
    def _run(self) -> None:
        try:
            self._loop()
        except Exception as exc:  # never die silently; a shut-down context is the normal end
            if not self._stop.is_set() and self.context.ok():
                self.get_logger().error(f"stepping thread failed: {type(exc).__name__}: {exc}")
                self.diag.set_status(Level.ERROR, f"stepping thread failed: {exc}")
                try:
                    self.diag.publish()
                except Exception:
                    pass

    def _take_pending(self, ops: bool = True) -> None:
        """Apply parameter changes (and, with ``ops``, queued reset/impulse) in the stepping thread."""
        sim = self.sim
        with self._lock:
            pending, self._pending_params = self._pending_params, []
            ops_list, self._pending_ops = (self._pending_ops, []) if ops else ([], self._pending_ops)
        for merged, changed, struct in pending:
            sim.apply(merged, changed, struct)
            if "lambda" in changed or "lambda_max" in changed:
                self._publish_flight()
            if any(k in changed for k in ("dt", "publish_rate", "real_time_factor")):
                self._rtf = float(merged["real_time_factor"])
                self._reanchor = True
        for op in ops_list:
            if op == "reset":
                sim.reset()
                self.diag.set_status(Level.OK, "reset")
                self.get_logger().info(f"reset at t={sim.t_ns * 1e-9:.6f} s")
                self._publish_flight()
            elif op == "impulse":
                text = sim.impulse()
                if text.startswith("ignored"):
                    self.diag.event("impulse", text)
                else:
                    self.get_logger().info(text)

    def _loop(self) -> None:
        sim = self.sim
        if self.time_base == "ros":
            # a whole number of controller periods: the controller samples keep stamps that are multiples of
            # the controller period (the slot rule, the controller and the monitor's loop check use them)
            tc = sim.commands.timing.controller_period_ns
            self.stamp_offset_ns = (self.get_clock().now().nanoseconds - sim.t_ns) // tc * tc
        self._reanchor = True
        next_flight_ns = 0
        next_clock_ns = 0
        next_applied_ns = 0
        self._take_pending()
        self._publish_flight()
        self._publish_state()
        wall0 = sim0 = 0.0
        while not self._stop.is_set():
            self._take_pending(ops=False)  # reset/impulse only between a step and the next publication
            p = sim.p
            if sim.finished:
                if not self._finished_reported:
                    self._finished_reported = True
                    self.get_logger().info(f"stop_time {p['stop_time']:g} s reached: stepping stopped")
                    self.diag.set_status(Level.OK, f"finished at t={sim.t_ns * 1e-9:.6f} s (stop_time)")
                self._stop.wait(0.05)
                continue
            # 1. lock-step: wait for the answer to the state just published
            if p["lock_step"] and not self._wait_lock_step(p):
                continue
            # 2. pacing to the wall clock
            t_next = sim.t_ns + sim.period_ns
            rtf = float(p["real_time_factor"])
            if rtf > 0.0:
                now = time.monotonic()
                if self._reanchor:
                    wall0, sim0, self._reanchor = now, sim.t_ns * 1e-9, False
                delay = wall0 + (t_next * 1e-9 - sim0) / rtf - now
                if delay > 0:
                    if self._stop.wait(delay):
                        break
                elif delay < -MAX_LAG:
                    self.stats["overruns"] += 1
                    wall0, sim0 = now, t_next * 1e-9
            else:
                self._reanchor = True
            # 3. advance one publish period
            was_held = sim.held
            sim.advance()
            if sim.held and not was_held:
                self.diag.set_status(Level.ERROR, sim.hold_reason)
                self.get_logger().error(sim.hold_reason)
                self.diag.publish()
            if sim.commands.stale and not getattr(self, "_stale", False):
                self.diag.event("command_stale", f"last command older than command_timeout = "
                                f"{p['command_timeout']:g} s at t={sim.t_ns * 1e-9:.6f} s: 0 V applied")
            elif getattr(self, "_stale", False) and not sim.commands.stale:
                self.get_logger().info(f"commands resumed at t={sim.t_ns * 1e-9:.6f} s", throttle_duration_sec=1.0)
            self._stale = sim.commands.stale
            self._take_pending()
            # 4. publish
            if sim.t_ns >= next_flight_ns:
                self._publish_flight()
                next_flight_ns = sim.t_ns + int(1e9 / p["pressure_rate"])
            self._publish_state()
            rate = float(p["applied_rate"])
            if rate > 0 and sim.applied_ns >= next_applied_ns:
                if sim.applied.shape[0] != len(self._applied_msg.msg.name):
                    self._applied_msg = AppliedMessage(sim.layout.labels, self._applied_msg.c_p)
                try:
                    self._pub_applied.publish(self._applied_msg.fill(
                        AppliedCommand(sim.applied_ns + self.stamp_offset_ns, sim.applied)))
                except NonFiniteError as exc:  # commands are checked finite on arrival: the last guard
                    self.diag.event("nonfinite_suppressed", str(exc), level=Level.ERROR)
                next_applied_ns = sim.applied_ns + int(1e9 / rate)
            if p["publish_clock"] and self._pub_clock is not None and sim.t_ns >= next_clock_ns:
                ns_to_stamp(sim.t_ns, self._clock_msg.clock)
                self._pub_clock.publish(self._clock_msg)
                next_clock_ns = sim.t_ns + int(1e9 / p["clock_rate"])
            self._update_stats()

    def _wait_lock_step(self, p: Any) -> bool:
        """True once the state just published is answered (states that are not controller samples need no
        answer); False if settings changed or the node stops."""
        target = self.sim.t_ns
        if self.sim.commands.timing.sample_index(target) is None:
            return True
        timeout = float(p["lock_step_timeout"])
        while not self._stop.is_set():
            if self.sim.commands.wait_for_answer(target, timeout, self._stop):
                return True
            with self._lock:
                if self._pending_params:
                    return False
            self.stats["resends"] += 1
            self.diag.event("lock_step_wait", f"no command answering the state at t={target * 1e-9:.6f} s within "
                            f"{timeout:g} s; re-publishing it (is the controller running?)")
            self._take_pending()  # a reset/impulse requested meanwhile shows in the re-sent state
            self._publish_state()
        return False

    # ------------------------------------------------------------------ publication
    def _publish_state(self) -> None:
        sim = self.sim
        try:
            msg = self._state_msg.fill(sim.t_ns + self.stamp_offset_ns, sim.x[: self.n], sim.x[self.n:])
        except NonFiniteError as exc:  # the divergence guard holds first; this is the last line of defence
            self.diag.event("nonfinite_suppressed", str(exc), level=Level.ERROR)
            return
        self._pub_t_ns, self._pub_wall = sim.t_ns, time.monotonic()
        times = self._pub_times
        times[sim.t_ns] = self._pub_wall
        if len(times) > 512:
            for k in list(times)[:256]:
                del times[k]
        sim.commands.published(sim.t_ns)
        self._pub_state.publish(msg)
        y = self._publish_sensors()
        self.stats["publishes"] += 1
        if self._answer is not None:  # the in-process controller answers the sample as published (its stamp)
            u = self._answer(PlantSample(sim.t_ns + self.stamp_offset_ns, sim.x.copy(), y, self._flight_q))
            if u is not None:
                self._accept(u, sim.t_ns)

    def _publish_flight(self) -> None:
        sim = self.sim
        f = sim.model.flight(sim.lambda_at(sim.t_ns))
        try:
            flight = flight_msg(FlightSample(sim.t_ns + self.stamp_offset_ns, float(f.q)), frame_id=self.frame_id)
            lam = float_msg(f.parameter, "lambda")
        except NonFiniteError as exc:
            self.diag.event("nonfinite_suppressed", str(exc), level=Level.ERROR)
            return
        self._flight_q = float(f.q)  # what a controller in this process reads (as the topic's subscribers)
        self._pub_flight.publish(flight)
        self._pub_lambda.publish(lam)

    def _update_stats(self) -> None:
        sim = self.sim
        now = time.monotonic()
        w0, n0, t0 = self._rate_mark
        if now - w0 < 1.0:
            return
        p = sim.p
        dn = self.stats["publishes"] - n0
        self.stats["state_rate_hz"] = dn / (now - w0)
        self.stats["real_time_factor"] = (sim.t_ns - t0) * 1e-9 / (now - w0)
        self._rate_mark = (now, self.stats["publishes"], sim.t_ns)
        flight = sim.flight()
        cs = sim.commands.stats
        self.diag.update(sim_time_s=sim.t_ns * 1e-9, **{"lambda": sim.lam}, lambda_used=sim.lam_used,
                         q_pa=flight.q, velocity_m_s=flight.velocity, mach=flight.mach,
                         state_rate_hz=self.stats["state_rate_hz"],
                         real_time_factor_achieved=self.stats["real_time_factor"],
                         real_time_factor_set=float(p["real_time_factor"]), lock_step=bool(p["lock_step"]),
                         lock_step_resends=self.stats["resends"], overruns=self.stats["overruns"],
                         commands=cs.received, commands_rejected=cs.rejected, commands_clipped=cs.clipped,
                         command_source=self.command_gate.describe(),
                         commands_wrong_source=self.command_gate.rejected_total,
                         commands_wrong_source_by_publisher=self.command_gate.summary() or "none",
                         slots_on_time=cs.on_time, slots_late=cs.late, commands_superseded=cs.superseded,
                         commands_dropped=cs.dropped, delay_samples=int(p["delay_samples"]),
                         controller_period_samples=int(p["controller_period_samples"]),
                         stale_command_periods=cs.stale_periods, max_abs_w_m=sim.stats.max_abs_w,
                         diverged=sim.held, diverged_lambda=sim.held_lambda if sim.held else "none",
                         patches=sim.layout.describe(), discretizations=sim.struct.disc.computed,
                         time_base=self.time_base, frame_id=self.frame_id)
        if self.time_base == "ros":  # how far the stamps (nominal sample instants) are behind ROS time
            lag = self.get_clock().now().nanoseconds - (sim.t_ns + self.stamp_offset_ns)
            self.diag.update(stamp_lag_s=lag * 1e-9)
        self._sensor_diagnostics()
        lat = np.array(self._latencies)
        if lat.size:
            p50, p99 = np.percentile(lat, [50, 99]) * 1e3
            self.stats["command_latency_ms"] = (float(p50), float(p99))
            self.diag.update(command_latency_p50_ms=float(p50), command_latency_p99_ms=float(p99))
        if not sim.held and not sim.finished:
            if sim.commands.stale:
                level, text = Level.WARN, "running; command stale (0 V)"
            elif not sim.commands.has_command:
                level, text = Level.OK, "running; no command received (0 V)"
            else:
                level, text = Level.OK, "running"
            self.diag.set_status(level, f"{text}; t={sim.t_ns * 1e-9:.3f} s, lambda={sim.lam:.6g}")


    # ------------------------------------------------------------------ virtual sensors
    def _init_sensors(self) -> None:
        """Publishers of the sensor channels and of their latched description (a plant with sensors)."""
        self._flight_q = float("nan")
        self._sensor_chain = None
        self._sensor_msg: SensorMessage | None = None
        self._sensor_last: tuple[int, np.ndarray | None] | None = None  # the sample drawn at this stamp
        self._sensor_generation = 0
        self._sensor_calibrated: bool | None = None
        self._pub_sensors = self._pub_sensor_layout = None
        if self.sim.sensors is None:
            return
        self._pub_sensors = self.create_publisher(JointState, topics.SENSORS.name, STATE_QOS)
        self._pub_sensor_layout = self.create_publisher(String, topics.SENSOR_LAYOUT.name, LATCHED_QOS)
        self._publish_sensor_layout()
        self.get_logger().info(f"sensors: {self.sim.sensors.description(self.sim.model.config.name).describe()}")

    def _publish_sensor_layout(self) -> None:
        ch = self.sim.sensors
        if ch is None or self._pub_sensor_layout is None:
            return
        if self._sensor_msg is None or ch.sensors.channel_names != list(self._sensor_msg.msg.name):
            self._sensor_msg = SensorMessage(ch.sensors.channel_names, frame_id=self.frame_id)
        self._sensor_chain, self._sensor_calibrated = ch, ch.calibrated
        self._pub_sensor_layout.publish(sensor_description_msg(ch.description(self.sim.model.config.name,
                                                                              self._sensor_generation)))
        self._sensor_generation += 1

    def _publish_sensors(self) -> np.ndarray | None:
        """Publish the sensor sample of the current state (None: sensors off or not a sensor sample). Drawn
        once per stamp: a lock-step re-send repeats the same sample."""
        sim = self.sim
        if self._pub_sensors is None:
            return None
        if self._sensor_last is not None and self._sensor_last[0] == sim.t_ns:
            y = self._sensor_last[1]
        else:
            if sim.sensors is not self._sensor_chain:  # a new structure (e.g. mach): describe it first
                self._publish_sensor_layout()
            y = sim.sensor_sample()
            self._sensor_last = (sim.t_ns, y)
        if y is not None:
            try:
                msg = self._sensor_msg.fill(sim.t_ns + self.stamp_offset_ns, y)
            except NonFiniteError as exc:  # as for the state: never published, never answered
                self.diag.event("nonfinite_suppressed", str(exc), level=Level.ERROR)
                return None
            self._pub_sensors.publish(msg)
        if sim.sensors is not None and sim.sensors.calibrated != self._sensor_calibrated:
            self._publish_sensor_layout()  # the relative noise is calibrated: its final level
        return y

    def _sensor_diagnostics(self) -> None:
        ch = self.sim.sensors
        if ch is None:
            self.diag.update(sensors="none")
            return
        self.diag.update(sensors=ch.sensors.layout.name, sensor_channels=ch.l, sensor_samples=ch.samples,
                         sensor_rate_hz=1e9 / (ch.state_period_ns * ch.rate_divisor),
                         sensor_noise_calibrated=ch.calibrated,
                         sensor_antialias_hz=0.0 if ch.filter is None else ch.filter.cutoff_hz)


def main(args: list[str] | None = None) -> int:
    """Console script ``plant`` (``ros2 run panel_flutter_ros plant``)."""
    return run_node(PlantNode, args, description=__doc__)


if __name__ == "__main__":
    raise SystemExit(main())
