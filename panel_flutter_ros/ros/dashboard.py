"""The dashboard's ROS side: a node that subscribes to a suite's topics and keeps a :class:`Snapshot`.

``panel-flutter dashboard`` (:mod:`panel_flutter_ros.cli.dashboard`) renders it in the terminal.
"""

from __future__ import annotations

import collections
import json
import os
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from ..interfaces import topics
from ..interfaces.levels import level_name

__all__ = ["Snapshot", "watch"]


@dataclass
class Snapshot:
    """What the dashboard knows; filled by subscription callbacks."""

    lam: float | None = None
    angle: float | None = None
    angles: dict[str, float] = field(default_factory=dict)
    warning_level: str | None = None
    warning_reason: str = ""
    warning_since: float | None = None
    voltages: list[float] = field(default_factory=list)
    diagnostics: dict[str, dict[str, str]] = field(default_factory=dict)
    design: dict = field(default_factory=dict)
    n_dof: int = 0
    sim_time: float | None = None
    arrivals: dict[str, collections.deque] = field(default_factory=dict)

    def tick(self, topic: str) -> None:
        q = self.arrivals.setdefault(topic, collections.deque(maxlen=5000))
        q.append(time.monotonic())

    def rate(self, topic: str, window: float = 2.0) -> float:
        q = self.arrivals.get(topic)
        if not q:
            return 0.0
        now = time.monotonic()
        recent = [t for t in q if now - t <= window]
        if len(recent) < 2:
            return 0.0
        return (len(recent) - 1) / max(recent[-1] - recent[0], 1e-9)

    def as_dict(self) -> dict:
        return {"lambda": self.lam, "angle_deg": self.angle, "angles_deg": self.angles,
                "warning_level": self.warning_level, "warning_reason": self.warning_reason,
                "voltages_v": self.voltages, "diagnostics": self.diagnostics, "design": self.design,
                "n_dof": self.n_dof, "sim_time_s": self.sim_time,
                "rates_hz": {t: round(self.rate(t), 1) for t in self.arrivals}}


def watch(namespace: str, *, refresh_hz: float, duration_s: float, on_frame: Callable[[Snapshot], None] | None,
          on_end: Callable[[Snapshot], None] | None = None) -> int:
    """Spin a ``dashboard`` node in ``namespace`` until Ctrl-C or ``duration_s`` (0: forever);
    ``on_frame(snapshot)`` every ``1/refresh_hz`` s, ``on_end(snapshot)`` at the end (under the lock)."""
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64, Float64MultiArray, String

    from .qos import DIAG_QOS, LATCHED_QOS

    ns = "/" + namespace.strip("/")
    rclpy.init(args=None)
    node = rclpy.create_node("dashboard", namespace=ns)
    s = Snapshot()
    lock = threading.Lock()

    def on_state(m: JointState) -> None:
        with lock:
            s.tick(topics.STATE.name)
            s.n_dof = len(m.name)
            s.sim_time = round(m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec, 4)

    def on_lambda(m: Float64) -> None:
        with lock:
            s.tick(topics.LAMBDA.name)
            s.lam = m.data

    def on_angle(topic: str):
        def cb(m: Float64) -> None:
            with lock:
                s.tick(topic)
                deg = topics.angle_to_degrees(m.data)  # the topics carry radians; people read degrees
                if topic == topics.MONITOR_ANGLE.name:
                    s.angle = deg
                else:
                    s.angles[topic.split("/")[-1]] = deg
        return cb

    def on_warning(m: DiagnosticStatus) -> None:
        with lock:
            s.tick(topics.MONITOR_WARNING.name)
            s.warning_level = level_name(m.level)
            s.warning_reason = m.message

    def on_command(m: Float64MultiArray) -> None:
        with lock:
            s.tick(topics.PIEZO_COMMAND.name)
            s.voltages = list(m.data)

    def on_diag(m: DiagnosticArray) -> None:
        with lock:
            s.tick(topics.DIAGNOSTICS.name)
            for st in m.status:
                if st.name.startswith(ns) or ns.strip("/") in st.name:
                    s.diagnostics[st.name] = {kv.key: kv.value for kv in st.values}

    def on_design(m: String) -> None:
        with lock:
            s.tick(topics.CONTROLLER_DESIGN.name)
            try:
                d = json.loads(m.data)
            except json.JSONDecodeError:
                d = {"error": "undecodable design summary"}
            if isinstance(d, dict):
                d.pop("gain", None)
                d.pop("delay_gain", None)
            s.design = d if isinstance(d, dict) else {"error": "design summary is not an object"}

    subs = [node.create_subscription(JointState, topics.STATE.name, on_state, 50),
            node.create_subscription(Float64, topics.LAMBDA.name, on_lambda, 10),
            node.create_subscription(DiagnosticStatus, topics.MONITOR_WARNING.name, on_warning, LATCHED_QOS),
            node.create_subscription(Float64MultiArray, topics.PIEZO_COMMAND.name, on_command, 10),
            node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS.name, on_diag, DIAG_QOS),
            node.create_subscription(String, topics.CONTROLLER_DESIGN.name, on_design, LATCHED_QOS)]
    for t in (topics.MONITOR_ANGLE, topics.MONITOR_ANGLE_MODEL, topics.MONITOR_ANGLE_DATA):
        subs.append(node.create_subscription(Float64, t.name, on_angle(t.name), 10))
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    t0 = time.monotonic()
    next_frame = t0
    try:
        while rclpy.ok():
            ex.spin_once(timeout_sec=0.02)
            now = time.monotonic()
            if duration_s and now - t0 >= duration_s:
                break
            if on_frame is not None and now >= next_frame:
                next_frame = now + 1.0 / max(refresh_hz, 0.1)
                with lock:
                    on_frame(s)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass  # Ctrl-C / SIGTERM: rclpy's handler shut the context down
    except BrokenPipeError:  # e.g. piped into `head`
        _silence_stdout()
    finally:
        if on_end is not None:
            with lock:
                try:
                    on_end(s)
                except BrokenPipeError:
                    _silence_stdout()
        ex.remove_node(node)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def _silence_stdout() -> None:
    """The reader of our stdout went away: drop further output (no error at exit)."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
