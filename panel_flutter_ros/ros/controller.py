"""``controller`` node: LQR flutter suppression through the piezo patches (DESIGN §1.6, §2).

The gain comes from the control core (:func:`panel_flutter_ros.control.design_lqr`, by default a
discrete-time LQR for the plant's 0.5 ms zero-order-hold loop); the node applies it through
:class:`panel_flutter_ros.control.feedback.FeedbackLaw` (non-finite guard, then saturation at
``v_max``) and answers every state it processes with one ``piezo_command`` echoing that state's
stamp (the plant's lock-step mode and its latency statistics use the echo).

Topics (relative names, default namespace ``/panel``):

* subscribes ``state`` (sensor_msgs/JointState): validated (length, DOF names — any order —,
  NaN/inf, stamp order); a bad message is reported on /diagnostics and ignored. Only the newest
  state is kept (depth 1): a controller that falls behind acts on the newest state, never on a
  queued old one;
* publishes ``piezo_command`` (std_msgs/Float64MultiArray, :mod:`panel_flutter_ros.interfaces.command`);
  every command answers a state (its stamp echoed); zeros when disabled. While no valid state came
  for ``state_timeout`` (wall clock) it sends nothing and reports ``state_stale``: the plant, which
  accepts only answers to its own states, falls back to 0 V after its ``command_timeout``;
* publishes ``controller/design`` (std_msgs/String, latched): the JSON
  :class:`~panel_flutter_ros.interfaces.design.DesignSummary`, re-published on every change, when
  the background boundary prediction finishes, and at most once a second when saturations grew;
* publishes ``/diagnostics``.

Parameters are validated in the parameter callback (ranges, layout); a change that needs a new
design is accepted at once and designed in the background — the old gain stays active until the
new one is ready, then both are swapped atomically. A design that fails (e.g. the Riccati solver's
reason) is reported on /diagnostics and /rosout and the parameters revert to the active design's.
Service ``~/enable`` (std_srvs/SetBool) sets ``enabled``; every call is logged with the calling node, as
are ``ros2 param set`` callers. ``v_max``, ``state_timeout``, ``max_displacement`` and the patch layout
are read-only at run time. Authority: ``state`` is used only from ``state_source`` (default ``plant``
in the controller's namespace; the publisher of each message is checked) — a forged state stream
would otherwise steer the real controller's commands; states beyond the physical bounds
(:mod:`panel_flutter_ros.model.bounds`) are rejected.

**Output feedback** (``feedback: lqg``, fixed at start; :mod:`panel_flutter_ros.control.output_feedback`):
the controller then runs on the sensor channels only — it does not subscribe to ``state``. It subscribes
``sensors`` (sensor_msgs/JointState, :mod:`panel_flutter_ros.interfaces.sensors`; every sample, in order),
``sensors/layout`` (the plant's latched description: the channels, kinds, positions, anti-alias filter and
sample timing must be those the design assumes — ``lqg.sensors``, ``lqg.antialias_*``, ``sample_time``,
``controller_period_samples`` — else it sends nothing and reports ERROR) and ``dynamic_pressure`` (the
filter's model follows the measured lambda, ``lqg.schedule``). The LQG (Kalman filter + LQR, the loop
delay predicted over) steps exactly once per controller sample in order, restarts from a zero estimate
after a missing sample, and answers each sensor sample with a ``piezo_command`` echoing its stamp (the
stamp of the state it was taken at). ``controller/design`` then describes the LQG (``feedback: lqg``);
the predicted boundary is the full-plant LQG loop's (background, about a minute).
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.subscription import MessageInfo
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import SetBool

from ..analysis.flutter import coalescence_boundary, default_lambda_max
from ..control import ControllerDesign, closed_loop_boundary
from ..control.delayed import DelayedGain, predict_delayed_boundary
from ..control.feedback import (
    DESIGN_SETTINGS,
    FeedbackLaw,
    controller_settings,
    design_from_settings,
    design_kind,
    design_problem,
    parse_actuators,
    summarize,
)
from ..control.lqg import lqg_stable_window
from ..control.lqr import LqrError
from ..control.output_feedback import (
    LQG_DESIGN_SETTINGS,
    OutputFeedback,
    OutputFeedbackLaw,
    lqg_problem,
    lqg_settings,
    output_feedback_from_settings,
    summarize_lqg,
)
from ..interfaces import topics
from ..interfaces.command import PiezoCommand
from ..interfaces.design import DesignSummary
from ..interfaces.flight import FlightTimeline
from ..interfaces.levels import Level
from ..interfaces.sensors import SensorDescription, SensorDescriptionError, SensorReader
from ..interfaces.state import PlantSample, StateReader
from ..model.bounds import sensor_bounds, state_bounds
from ..model.factory import PANEL_SETTINGS, model_from_settings
from ..monitoring.inputs import flight_problem
from ..sim.turbulence import disturbance_matrix
from .authority import CallerLog, SourceGate, audit_parameter_services, source_setting, subscribe_checked
from .diagnostics import Diagnostics
from .messages import NonFiniteError, command_msg, design_msg, flight_from_msg, sensor_description_from_msg
from .params import ParameterError, declare_params, overrides_list
from .qos import COMMAND_QOS, LATCHED_QOS, LATEST_QOS, STATE_QOS
from .runtime import BackgroundWorker, StartupError, log_startup, log_startup_error, run_node

__all__ = ["ControllerNode", "main"]

SAMPLE_TIME_RTOL = 1e-3  # measured state period versus sample_time: mismatch reported above this

#: node-only settings beside the controller's ROS-free ones
NODE_SETTINGS = {"state_source": source_setting("plant", "state (and, for output feedback, sensors, sensors/layout "
                                                  "and dynamic_pressure)")}


class ControllerNode(Node):
    """LQR controller (see the module docstring).

    ``namespace`` defaults to ``/panel`` (a ``__ns`` remap overrides it); ``parameter_overrides``
    a dict or a list of rclpy Parameters.
    """

    def __init__(self, namespace: str = "/panel", parameter_overrides: Any = None, *,
                 node_name: str = "controller", subscribe_state: bool = True, **kwargs: Any):
        super().__init__(node_name, namespace=namespace, parameter_overrides=overrides_list(parameter_overrides),
                         **kwargs)
        self._pool = BackgroundWorker("controller-design")
        try:
            self._init(subscribe_state)
        except BaseException as exc:
            if isinstance(exc, StartupError):
                log_startup_error(self, exc)
            self._pool.shutdown()
            Node.destroy_node(self)  # a half-built node must not stay in the context
            raise

    def _init(self, subscribe_state: bool) -> None:
        panel = declare_params(self, PANEL_SETTINGS)
        self._node_params = declare_params(self, NODE_SETTINGS)
        log_startup(self, panel)
        self.model = model_from_settings(panel)
        self.labels = list(self.model.labels)
        self.n = self.model.n_dof
        try:
            self.lambda_coalescence: float | None = float(coalescence_boundary(self.model).lam)
        except Exception:  # no coalescence in range (e.g. no aerodynamics)
            self.lambda_coalescence = None
        self._lock = threading.Lock()
        self._summary_lock = threading.Lock()
        self._reverting = False
        self.output_law: OutputFeedbackLaw | None = None
        self.params = declare_params(self, {**controller_settings(self.model, self.lambda_coalescence),
                                            **lqg_settings(self.model)},
                                     validate=self._validate_with_lqg, apply=self._apply)
        p = self.params.as_dict()
        try:
            gain = design_from_settings(self.model, p)
        except (LqrError, ValueError) as exc:
            raise ParameterError(f"LQR design failed: {exc}") from None
        self.law = FeedbackLaw(gain, enabled=bool(p["enabled"]), v_max=float(p["v_max"]))
        design = gain.base
        self._design_values = {k: p[k] for k in DESIGN_SETTINGS}
        self._generation = 0
        self.lambda_cr_open: float | None = None
        self._open_status = "pending"
        self._closed: dict[int, tuple[float | None, str, str]] = {}
        self.commands = 0
        self._published_saturations = 0
        self._last_state_wall: float | None = None
        self._stale = True
        self._compute_us = 0.0
        self._period_ns: int | None = None  # smallest positive state-stamp step seen (skipped states: multiples)
        self._last_stamp_ns: int | None = None
        self._period_count = 0
        self._period_reported = False

        self.reader = StateReader(self.labels, bounds=state_bounds(self.model, float(p["max_displacement"])))
        self._pub_cmd = self.create_publisher(Float64MultiArray, topics.PIEZO_COMMAND.name, COMMAND_QOS)
        self._pub_design = self.create_publisher(String, topics.CONTROLLER_DESIGN.name, LATCHED_QOS)
        self.diag = Diagnostics(self, hardware_id=topics.hardware_id(self.get_namespace(), self.model.config.name))
        # inputs are used only from the configured node(s) (state_source: the plant's state, sensors,
        # sensors/layout and dynamic_pressure; a forged stream would steer the commands)
        self._gates: dict[str, SourceGate] = {}
        self._init_output_feedback(p, subscribe_state)
        # else a plant in this process calls answer() (plant_controller); output feedback needs no state
        if subscribe_state and self.output_law is None:
            subscribe_checked(self, JointState, topics.STATE.name, self._on_state, LATEST_QOS,
                              self._gate(topics.STATE.name))
        srv_enable = self.create_service(SetBool, "~/enable", self._srv_enable)
        self._callers = [CallerLog(self, srv_enable), *audit_parameter_services(self)]
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._watchdog = self.create_timer(min(0.05, 0.5 * float(p["state_timeout"])), self._on_watchdog,
                                           clock=steady)
        self._summary_timer = self.create_timer(1.0, self._on_summary_timer, clock=steady)
        self._publish_summary()
        if p["predict_boundary"]:
            self._pool.submit(self._predict_open)
            self._start_prediction(gain, self._generation)
        if self.output_law is not None:
            self.get_logger().info(f"output feedback: {self.output_law.feedback.describe()}")
        self.get_logger().info(
            f"LQR on {self.model.config.name}: {design.layout.n_patches} patches ({design.layout.describe()}), "
            f"lambda_design={design.lambda_design:g}, q={design.q:g}, r={design.r:g}, {design.modes} modes, "
            f"{design.weighting} weighting, {design_kind(gain)}, enabled={self.law.enabled}")

    @property
    def design(self) -> ControllerDesign:
        return self.law.design

    @property
    def gain(self) -> DelayedGain:
        return self.law.gain

    # ------------------------------------------------------------------ parameters
    def _validate(self, merged: dict, changed: dict) -> str | None:
        if "actuators" in changed:
            try:
                parse_actuators(merged["actuators"])
            except ValueError as exc:
                return f"actuators: {exc}"
        if any(k in changed for k in DESIGN_SETTINGS):
            return design_problem(self.model, merged)
        return None

    def _apply(self, merged: dict, changed: dict) -> str | None:
        if not hasattr(self, "law"):  # initial declaration
            return None
        if self._reverting:
            return None
        if any(k in changed for k in DESIGN_SETTINGS):
            values = dict(merged)
            self._pool.submit(self._redesign, values)
        elif self.output_law is not None and any(k in changed for k in LQG_DESIGN_SETTINGS):
            self._pool.submit(self._redesign, dict(merged))
        # v_max and state_timeout are read-only: only ``enabled`` changes here
        self.law.swap(enabled=bool(merged["enabled"]))
        if self.output_law is not None:
            self.output_law.swap(enabled=bool(merged["enabled"]))
        if "enabled" in changed:
            self.get_logger().info(f"controller {'enabled' if merged['enabled'] else 'disabled'}")
        if "predict_boundary" in changed and merged["predict_boundary"]:
            if self.lambda_cr_open is None:
                self._pool.submit(self._predict_open)
            self._start_prediction(self.gain, self._generation)
        self._publish_summary(merged)
        return None

    def _redesign(self, values: dict[str, Any]) -> None:
        """Design in the background; swap it in when ready, or revert the parameters on failure."""
        if self.output_law is not None:
            self._redesign_output(values)
            return
        try:
            gain, error = design_from_settings(self.model, values), None
        except (LqrError, ValueError) as exc:
            gain, error = None, str(exc)
        if error is not None:
            self.diag.event("design_failed", f"LQR design failed, the previous design stays active: {error}",
                            level=Level.ERROR)
            self.get_logger().error(f"LQR design failed, the previous design stays active: {error}")
            self._revert()
            return
        with self._lock:
            self._generation += 1
            gen = self._generation
            self._design_values = {k: values[k] for k in DESIGN_SETTINGS}
            self.law.swap(gain)
            self._period_reported = False
        design = gain.base
        self.get_logger().info(f"new design: {design.layout.n_patches} patches, lambda_design="
                               f"{design.lambda_design:g}, q={design.q:g}, r={design.r:g}, {design.modes} modes, "
                               f"{design.weighting}, {design_kind(gain)} ({gain.design_time_s * 1e3:.1f} ms)")
        if self.params["predict_boundary"]:
            self._start_prediction(gain, gen)
        self._publish_summary()

    def _revert(self) -> None:
        active = self._design_values
        back = [Parameter(k, value=v) for k, v in active.items() if self.params[k] != v]
        if not back:
            return
        self._reverting = True
        try:
            self.set_parameters(back)
        finally:
            self._reverting = False

    def _start_prediction(self, gain: DelayedGain, gen: int) -> None:
        if self.output_law is not None:
            self._start_prediction_output(self.output_law.feedback, gen)
            return
        if gen in self._closed:
            return
        self._closed[gen] = (None, "pending", "")
        self._pool.submit(self._predict_closed, gain, gen)

    def _predict_open(self) -> None:
        try:
            b = closed_loop_boundary(self.model, None)
            self.lambda_cr_open = None if b is None else float(b.lam)
            self._open_status = "done" if b is not None else "stable"
        except Exception as exc:
            self._open_status = f"failed: {exc}"
        self._publish_summary()

    def _predict_closed(self, gain: DelayedGain, gen: int) -> None:
        """The full-model boundary of the loop the design runs in (sampled and delayed as it is)."""
        try:
            if gain.base.sampled:
                rng = predict_delayed_boundary(self.model, gain)
                if not rng.from_zero:
                    result = (0.0, "unstable_at_start", f"closed loop unstable at lambda = 0 ({rng.describe()})")
                elif rng.hi is None:
                    result = (None, "stable", f"stable up to {rng.lam_max:.6g}")
                else:
                    result = (float(rng.hi), "done", "")
            else:
                b = closed_loop_boundary(self.model, gain.base)
                if b is None:
                    result = (None, "stable", "stable in the scanned range")
                elif b.unstable_at_start:
                    result = (0.0, "unstable_at_start", "closed loop unstable already at lambda = 0")
                else:
                    result = (float(b.lam), "done", "")
        except Exception as exc:
            result = (None, "failed", str(exc))
        self._closed[gen] = result
        if gen == self._generation:
            self._publish_summary()
            if result[1] == "done":
                open_loop = "unknown" if self.lambda_cr_open is None else f"{self.lambda_cr_open:.6g}"
                self.get_logger().info(f"predicted closed-loop boundary {result[0]:.6g} (open loop {open_loop})")

    def summary(self, p: dict | None = None) -> DesignSummary:
        """The design summary published on ``controller/design``."""
        p = self.params.as_dict() if p is None else p
        if self.output_law is not None:
            return self._summary_output(p)
        with self._lock:
            gain, gen = self.gain, self._generation
        closed, status, note = self._closed.get(gen, (None, "off" if not p["predict_boundary"] else "pending", ""))
        law = self.law
        return summarize(self.model, gain, enabled=law.enabled, v_max=law.v_max, generation=gen,
                         state_period=None if self._period_ns is None else self._period_ns * 1e-9,
                         lambda_cr_open=self.lambda_cr_open, lambda_cr_closed=closed, prediction=status,
                         prediction_note=note, lambda_coalescence=self.lambda_coalescence,
                         saturations=law.saturations, patch_saturations=[int(c) for c in law.patch_saturations])

    def _publish_summary(self, p: dict | None = None) -> None:
        # one at a time (parameter callback and design worker both publish): the last message sent
        # is always the summary of the state that is current when it is sent
        with self._summary_lock:
            try:
                s = self.summary(p)
                self._pub_design.publish(design_msg(s))
                self._published_saturations = s.saturations
            except Exception:  # context shut down (background thread at exit)
                pass

    # ------------------------------------------------------------------ feedback
    def _gate(self, topic: str) -> SourceGate:
        """The publisher check of an input topic (accepted from ``state_source``), made once per topic."""
        gate = self._gates.get(topic)
        if gate is None:
            gate = self._gates[topic] = SourceGate(
                self, topic, self._node_params["state_source"], what=topic,
                on_reject=lambda pub, n: self._on_foreign(topic, pub, n))
        return gate

    def _sources(self) -> str:
        """Where the inputs are accepted from (diagnostics)."""
        if not self._gates:
            return "the plant in this process (no input topics)"
        return next(iter(self._gates.values())).describe()

    def _on_foreign(self, topic: str, publisher: str, count: int) -> None:
        kind = "state" if topic == topics.STATE.name else "input"
        self.diag.event(f"{kind}_wrong_source", f"{topic} from {publisher} ignored: accepted only from "
                        f"{self._gates[topic].describe()} ({count} from it so far)", level=Level.ERROR)

    def _mark_input(self) -> None:
        """A valid input (state or sensor sample) arrived: feedback active (logged when it resumes)."""
        now = time.monotonic()
        if self._stale and self._last_state_wall is not None:
            self.get_logger().info(f"input resumed after {now - self._last_state_wall:.3f} s without it: "
                                   "feedback active", throttle_duration_sec=1.0)
        self._last_state_wall = now

    def _on_state(self, msg: JointState, info: MessageInfo | None) -> None:
        t0 = time.perf_counter()
        s = self.reader.parse(msg)
        if s is None:
            self.diag.event(f"bad_state_{self.reader.error_kind}", self.reader.error)
            return
        if self.reader.notice:
            self.diag.event("time_jump", self.reader.notice)
        self._answer(s.t_ns, s.x, t0)

    def answer(self, sample: PlantSample) -> np.ndarray | None:
        """The voltages [V] (n_patches,) answering the plant's sample (also published on ``piezo_command``), or
        None when it is not a controller sample, for a plant in the same process (``plant_controller``): state
        feedback answers the state, output feedback the sensor sample taken with it (None: no sensor sample
        at that stamp)."""
        if self.output_law is None:
            return self._answer(int(sample.t_ns), sample.x, time.perf_counter())
        if sample.sensors is None:
            return None
        return self._answer_sensors(int(sample.t_ns), np.asarray(sample.sensors, float),
                                    self._lambda_of_q(sample.q_pa), time.perf_counter())

    def _answer(self, t_ns: int, x: np.ndarray, t0: float) -> np.ndarray | None:
        self._track_period(t_ns)
        self._mark_input()
        self._stale = False
        u = self.law.command(x, t_ns)
        if u is None:  # not a controller sample (the controller acts on every N-th state)
            return None
        u = self._publish_command(u, t_ns)
        if u is None:
            return None
        self._compute_us = 0.9 * self._compute_us + 0.1 * (time.perf_counter() - t0) * 1e6
        return u

    def _track_period(self, t_ns: int) -> None:
        """The plant's state period: the greatest common divisor of the stamp steps (a controller that
        skips states sees multiples of it); a sampled design needs it to match ``sample_time``."""
        last = self._last_stamp_ns
        self._last_stamp_ns = t_ns
        if last is None or t_ns <= last:
            return
        step = t_ns - last
        self._period_ns = step if self._period_ns is None else math.gcd(self._period_ns, step)
        self._period_count += 1
        d = self.design
        if d.sample_time is None or self._period_reported or self._period_count < 10:
            return
        period = self._period_ns * 1e-9
        ts = self.gain.timing.state_period
        if abs(period - ts) > SAMPLE_TIME_RTOL * ts:
            self._period_reported = True
            self.diag.event("sample_time_mismatch",
                            f"the state arrives every {period:g} s but the discrete-time gain is designed for "
                            f"sample_time = {ts:g} s: set sample_time to the plant's 1/publish_rate")

    def _on_watchdog(self) -> None:
        timeout = float(self.params["state_timeout"])
        last = self._last_state_wall
        if last is not None and time.monotonic() - last <= timeout:
            return
        if not self._stale:
            self._stale = True
            self.diag.event("state_stale", f"no valid state for {timeout:g} s: no commands (the plant "
                            "falls back to 0 V after its command_timeout)")

    def _on_summary_timer(self) -> None:
        law = self.law
        if law.saturations != self._published_saturations:
            self._publish_summary()
        d = self.design
        closed, status, _ = self._closed.get(self._generation, (None, "off", ""))
        self.diag.update(enabled=law.enabled, lambda_design=d.lambda_design, q=d.q, r=d.r, modes=d.modes,
                         weighting=d.weighting, sample_time=0.0 if d.sample_time is None else d.sample_time,
                         state_period=None if self._period_ns is None else self._period_ns * 1e-9,
                         patches=d.layout.describe(), v_max=law.v_max, commands=self.commands,
                         saturations=law.saturations, nonfinite_commands=law.nonfinite,
                         lambda_cr_open=self.lambda_cr_open, lambda_cr_closed=closed, prediction=status,
                         states_accepted=self.reader.accepted, states_rejected=self.reader.rejected,
                         state_source=self._sources(),
                         inputs_wrong_source=sum(g.rejected_total for g in self._gates.values()),
                         inputs_wrong_source_by_publisher="; ".join(
                             f"{t}: {g.summary()}" for t, g in self._gates.items() if g.rejected_total) or "none",
                         compute_us=self._compute_us)
        self._output_diagnostics()
        if self.output_law is not None and self._sensor_problem:
            self.diag.set_status(Level.ERROR, f"no commands: {self._sensor_problem}")
        elif self._stale:
            self.diag.set_status(Level.WARN, "state stale: no commands" if self._last_state_wall is not None
                                 else "waiting for state")
        else:
            self.diag.set_status(Level.OK, "running" + ("" if law.enabled else " (disabled: zero volts)"))

    # ------------------------------------------------------------------ output feedback (feedback: lqg)
    def _validate_with_lqg(self, merged: dict, changed: dict) -> str | None:
        reason = self._validate(merged, changed)
        if reason is None and merged["feedback"] == "lqg" and any(k in changed for k in (*LQG_DESIGN_SETTINGS,
                                                                                        "feedback", "lqg.sensors")):
            reason = lqg_problem(self.model, merged)
        return reason

    def _turbulence_loads(self, p: dict[str, Any]) -> np.ndarray:
        return disturbance_matrix(self.model, int(p["lqg.turbulence_modes"]))

    def _init_output_feedback(self, p: dict[str, Any], subscribe: bool) -> None:
        """Design the LQG and subscribe its inputs (``feedback: lqg``); nothing for state feedback."""
        self._sensor_problem = "waiting for the plant's sensors/layout"
        self._sensor_description: SensorDescription | None = None
        self._closed_output: dict[int, tuple[float | None, str, str]] = {}
        self._last_answer: tuple[int, np.ndarray] | None = None
        self._schedule_pool: BackgroundWorker | None = None
        self.flight = FlightTimeline()
        if p["feedback"] != "lqg":
            return
        try:
            fb = output_feedback_from_settings(self.model, p, self._turbulence_loads(p))
        except (LqrError, ValueError) as exc:
            raise ParameterError(f"LQG design failed: {exc}") from None
        self._schedule_pool = BackgroundWorker("controller-lqg-schedule")
        self._design_values = {k: p[k] for k in LQG_DESIGN_SETTINGS}
        self.output_law = OutputFeedbackLaw(fb, enabled=bool(p["enabled"]), v_max=float(p["v_max"]),
                                            prefetch=self._prefetch)
        layout = fb.sensors.layout
        self.sensor_reader = SensorReader(layout.channel_names, units=layout.units,
                                          bounds=sensor_bounds(self.model, layout.kinds, float(p["max_displacement"])))
        self._lambda_max = default_lambda_max(self.model)
        if subscribe:  # a plant in this process hands the samples to answer (plant_controller)
            # every sample, in order: the filter's recursion must see each one (a late answer misses its slot,
            # a skipped sample restarts the estimate)
            subscribe_checked(self, JointState, topics.SENSORS.name, self._on_sensors, STATE_QOS,
                              self._gate(topics.SENSORS.name))
        subscribe_checked(self, String, topics.SENSOR_LAYOUT.name, self._on_sensor_layout, LATCHED_QOS,
                          self._gate(topics.SENSOR_LAYOUT.name))
        subscribe_checked(self, FluidPressure, topics.DYNAMIC_PRESSURE.name, self._on_flight, STATE_QOS,
                          self._gate(topics.DYNAMIC_PRESSURE.name))

    def _prefetch(self, fb: OutputFeedback, lam: float) -> None:
        """Prepare the neighbouring grid designs of a scheduled filter in the background (same designs as on demand)."""
        if self._schedule_pool is None or not math.isfinite(lam) or fb.schedule_step is None:
            return
        for d in (fb.schedule_step, -fb.schedule_step):
            if not fb.cached(lam + d) and self._schedule_pool.pending() < 4:
                self._schedule_pool.submit(fb.design_at, lam + d)

    def _lambda_of_q(self, q_pa: float) -> float:
        return self.model.aero.parameter_from_q(q_pa) if math.isfinite(q_pa) else math.nan

    def _on_flight(self, msg: FluidPressure, info: MessageInfo | None) -> None:
        sample = flight_from_msg(msg)
        reason = flight_problem(self.model, sample.q_pa, self._lambda_max)  # the filter's schedule follows it
        if reason:
            self.diag.event("bad_flight_condition", f"dynamic_pressure: {reason}; ignored")
            return
        if not self.flight.add(sample):
            self.flight = FlightTimeline()  # older than the newest: a restarted plant
            self.flight.add(sample)

    def _on_sensor_layout(self, msg: String, info: MessageInfo | None) -> None:
        try:
            desc = sensor_description_from_msg(msg)
        except SensorDescriptionError as exc:
            self._sensor_problem = f"sensors/layout not usable: {exc}"
            self.diag.event("bad_sensor_layout", self._sensor_problem, level=Level.ERROR)
            return
        self._sensor_description = desc
        problem = self._sensor_mismatch(desc)
        if problem != self._sensor_problem:
            if problem:
                self.diag.event("sensor_mismatch", problem, level=Level.ERROR)
                self.get_logger().error(f"LQG: {problem}: no commands")
            else:
                self.get_logger().info(f"LQG: the plant's sensors match the design ({desc.describe()})")
        self._sensor_problem = problem

    def _sensor_mismatch(self, desc: SensorDescription) -> str:
        """Why the described sensors are not those the LQG is designed for ('' when they are)."""
        fb = self.output_law.feedback
        mine = fb.sensors.layout
        theirs = {c.get("name"): c for c in desc.channels}
        if desc.channel_names != mine.channel_names:
            return (f"the plant's sensors {desc.layout_name} ({', '.join(desc.channel_names[:4])}, ...) are not the "
                    f"LQG's {mine.name} ({', '.join(mine.channel_names[:4])}, ...)")
        for sensor in mine.sensors:
            c = theirs[sensor.name]
            same = (c.get("kind") == sensor.kind and math.isclose(float(c.get("x", math.nan)), sensor.x, abs_tol=1e-9)
                    and math.isclose(float(c.get("y", math.nan)), sensor.y, abs_tol=1e-9))
            if sensor.kind == "strain":
                same = same and math.isclose(float(c.get("direction_deg", 0.0)), sensor.direction_deg, abs_tol=1e-9) \
                    and c.get("surface", "top") == sensor.surface
            if not same:
                return f"sensor {sensor.name!r}: the plant's {c} is not the LQG's {sensor}"
        aa = fb.base.antialias
        want = (0.0, 0) if aa is None else (float(aa.cutoff_hz), int(aa.order))
        have = (float(desc.antialias_hz), int(desc.antialias_order) if desc.antialias_hz > 0 else 0)
        if not (math.isclose(want[0], have[0], rel_tol=1e-9) and want[1] == have[1]):
            return (f"anti-alias filter: the plant's sensors have {have[0]:g} Hz order {have[1]}, the LQG assumes "
                    f"{want[0]:g} Hz order {want[1]} (lqg.antialias_hz / lqg.antialias_order)")
        t = fb.timing
        if not math.isclose(desc.state_period_s, t.state_period, rel_tol=1e-9):
            return (f"the plant's state period is {desc.state_period_s:g} s, the LQG's sample_time "
                    f"{t.state_period:g} s")
        if t.controller_period_samples % desc.rate_divisor:
            return (f"sensor samples come every {desc.rate_divisor} states but the LQG needs one every "
                    f"{t.controller_period_samples} (controller_period_samples a multiple of sensors.rate_divisor)")
        return ""

    def _on_sensors(self, msg: JointState, info: MessageInfo | None) -> None:
        t0 = time.perf_counter()
        s = self.sensor_reader.parse(msg)
        if s is None:
            self.diag.event(f"bad_sensors_{self.sensor_reader.error_kind}", self.sensor_reader.error)
            return
        if self.sensor_reader.notice:
            self.diag.event("time_jump", self.sensor_reader.notice)
        if s.duplicate:  # a lock-step re-send: the recursion must not step twice; re-send the answer
            last = self._last_answer
            if last is not None and last[0] == s.t_ns:
                self._publish_command(last[1], s.t_ns)
            return
        q = self.flight.at(s.t_ns)
        self._answer_sensors(s.t_ns, s.y, self._lambda_of_q(q), t0)

    def _answer_sensors(self, t_ns: int, y: np.ndarray, lam: float, t0: float) -> np.ndarray | None:
        self._mark_input()
        self._stale = False
        if self._sensor_problem:
            return None  # not the sensors the design assumes: no commands (the plant falls back to 0 V)
        try:
            u = self.output_law.command(y, t_ns, lam)
        except ValueError as exc:
            self.diag.event("bad_sensors", str(exc))
            return None
        if u is None:
            return None
        u = self._publish_command(u, t_ns)
        if u is None:
            return None
        self._last_answer = (t_ns, u)
        self._compute_us = 0.9 * self._compute_us + 0.1 * (time.perf_counter() - t0) * 1e6
        return u

    def _publish_command(self, u: np.ndarray, t_ns: int) -> np.ndarray | None:
        """Publish ``u`` [V] answering the sample stamped ``t_ns``; the voltages published (0 V if ``u`` is not
        finite: the laws guard first, this is the last line of defence), None if the context shut down."""
        try:
            msg = command_msg(PiezoCommand(u, t_ns))
        except NonFiniteError as exc:
            self.diag.event("nonfinite_suppressed", str(exc), level=Level.ERROR)
            u = np.zeros(np.shape(u))
            msg = command_msg(PiezoCommand(u, t_ns))
        try:
            self._pub_cmd.publish(msg)
        except Exception:
            if self.context.ok():
                raise
            return None  # SIGINT shut the context down under this callback
        self.commands += 1
        return u

    def _redesign_output(self, values: dict[str, Any]) -> None:
        try:
            fb, error = output_feedback_from_settings(self.model, values, self._turbulence_loads(values)), None
        except (LqrError, ValueError) as exc:
            fb, error = None, str(exc)
        if fb is None:
            self.diag.event("design_failed", f"LQG design failed, the previous design stays active: {error}",
                            level=Level.ERROR)
            self.get_logger().error(f"LQG design failed, the previous design stays active: {error}")
            self._revert()
            return
        with self._lock:
            self._generation += 1
            gen = self._generation
            self._design_values = {k: values[k] for k in LQG_DESIGN_SETTINGS}
            self.output_law.swap(fb)
        if self._sensor_description is not None:
            self._on_sensor_layout(String(data=self._sensor_description.to_json()))
        self.get_logger().info(f"new LQG design: {fb.describe()} ({fb.base.design_time_s * 1e3:.0f} ms)")
        if self.params["predict_boundary"]:
            self._start_prediction_output(fb, gen)
        self._publish_summary()

    def _start_prediction_output(self, fb: OutputFeedback, gen: int) -> None:
        if gen in self._closed_output:
            return
        self._closed_output[gen] = (None, "pending", "")
        self._pool.submit(self._predict_output, fb, gen)

    def _predict_output(self, fb: OutputFeedback, gen: int) -> None:
        """The stable lambda interval of the full plant with this LQG (sampled, delayed, spillover included)."""
        try:
            rng = lqg_stable_window(self.model, fb.schedule())
            if not rng.stable:
                result = (0.0, "unstable_at_start", "the LQG loop is not stable anywhere in the scanned range")
            elif not rng.from_zero:
                result = (0.0, "unstable_at_start", f"LQG loop unstable at lambda = 0 ({rng.describe()})")
            elif rng.hi is None:
                result = (None, "stable", f"stable up to {rng.lam_max:.6g}")
            else:
                result = (float(rng.hi), "done", rng.describe())
        except Exception as exc:
            result = (None, "failed", str(exc))
        self._closed_output[gen] = result
        if gen == self._generation:
            self._publish_summary()
            self.get_logger().info(f"LQG loop: {result[2] or result[1]}"
                                   + (f"; boundary {result[0]:.6g}" if result[1] == "done" else ""))

    def _summary_output(self, p: dict[str, Any]) -> DesignSummary:
        law = self.output_law
        with self._lock:
            fb, gen = law.feedback, self._generation
        closed, status, note = self._closed_output.get(gen, (None, "off" if not p["predict_boundary"] else "pending",
                                                             ""))
        return summarize_lqg(self.model, fb, enabled=law.enabled, v_max=law.v_max, generation=gen,
                             state_period=fb.timing.state_period, lambda_cr_open=self.lambda_cr_open,
                             lambda_cr_closed=closed, prediction=status, prediction_note=note,
                             lambda_coalescence=self.lambda_coalescence, saturations=law.saturations,
                             patch_saturations=[int(c) for c in law.patch_saturations])

    def _output_diagnostics(self) -> None:
        law = self.output_law
        if law is None:
            self.diag.update(feedback="state")
            return
        fb = law.feedback
        self.diag.update(feedback="lqg", lqg=fb.describe(), lqg_modes=fb.base.lqr.modes, lqg_q=fb.base.lqr.q,
                         lqg_filter_lambda=law.lambda_model, lqg_gaps=law.gaps, lqg_restarts=law.restarts,
                         lqg_saturations=law.saturations, lqg_nonfinite=law.nonfinite,
                         lqg_schedule_failures=fb.failures, sensors_accepted=self.sensor_reader.accepted,
                         sensors_rejected=self.sensor_reader.rejected,
                         sensors_problem=self._sensor_problem or "none")

    # ------------------------------------------------------------------ services
    def _srv_enable(self, request: SetBool.Request, response: SetBool.Response) -> SetBool.Response:
        result = self.set_parameters([Parameter("enabled", value=bool(request.data))])[0]
        response.success = bool(result.successful)
        response.message = (f"controller {'enabled' if request.data else 'disabled'}" if result.successful
                            else result.reason)
        return response

    def destroy_node(self) -> None:
        self._pool.shutdown()
        if getattr(self, "_schedule_pool", None) is not None:
            self._schedule_pool.shutdown()
        if hasattr(self, "diag"):
            self.diag.destroy()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Console script ``controller`` (``ros2 run panel_flutter_ros controller``)."""
    return run_node(ControllerNode, args, description=__doc__)


if __name__ == "__main__":
    raise SystemExit(main())
