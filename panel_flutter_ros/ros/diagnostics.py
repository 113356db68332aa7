"""A node's status on ``/diagnostics`` (REP-107 style), published periodically and on events."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from ..interfaces.levels import Level
from ..interfaces.topics import DIAGNOSTICS, status_name
from .messages import ns_to_stamp
from .qos import DIAG_QOS

__all__ = ["Diagnostics", "format_value", "level_byte"]


def level_byte(level: int | bytes | Level) -> bytes:
    """DiagnosticStatus ``level`` (a byte) of a Level / int."""
    return level if isinstance(level, bytes) else bytes([int(level)])


class Diagnostics:
    """One node's status on ``/diagnostics`` (absolute), periodically and on events.

    ``name`` defaults to ``panel_flutter_ros: <node>`` (:func:`~panel_flutter_ros.interfaces.topics.status_name`).

    The published level is the maximum of the base level (:meth:`set_status`) and of the
    events (:meth:`event`) of the last ``hold`` seconds; event counts and the last reason of
    each kind appear as key/values. Publication: every ``period`` s of wall time (steady
    clock, so it also works when sim time runs fast or stops) and right after a level
    change or an event (at most every ``min_interval`` s). Thread-safe.
    """

    def __init__(self, node: Node, name: str | None = None, hardware_id: str = "", period: float = 1.0,
                 hold: float = 2.0, min_interval: float = 0.1, stamp: Callable[[], int] | None = None):
        self.node = node
        self.name = name or status_name(node.get_fully_qualified_name())
        self.hardware_id = hardware_id
        self.hold = hold
        self.min_interval = min_interval
        self._stamp = stamp
        self._lock = threading.RLock()
        self._level, self._message = int(Level.OK), "starting"
        self._values: dict[str, str] = {}
        self._counts: dict[str, int] = {}
        self._last_reason: dict[str, str] = {}
        self._recent: list[tuple[float, int, str]] = []
        self._last_pub = 0.0
        self._pending = False
        self._pub = node.create_publisher(DiagnosticArray, DIAGNOSTICS.name, DIAG_QOS)
        self._timer = node.create_timer(min(period, min_interval), self._tick,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._period = period

    # .......................................................................... updates
    def set_status(self, level: int, message: str) -> None:
        level = int(Level.of(level))
        with self._lock:
            if level != self._level:
                self._pending = True
            self._level, self._message = level, message

    def update(self, **values: Any) -> None:
        with self._lock:
            for k, v in values.items():
                self._values[k] = format_value(v, k)

    def event(self, kind: str, reason: str, level: int = Level.WARN) -> None:
        """Count an event (e.g. a rejected message) and raise the level for ``hold`` seconds."""
        level = int(Level.of(level))
        with self._lock:
            self._counts[kind] = self._counts.get(kind, 0) + 1
            self._last_reason[kind] = reason
            self._recent.append((time.monotonic(), level, f"{kind}: {reason}"))
            self._pending = True
        self.node.get_logger().warning(f"{kind}: {reason}", throttle_duration_sec=1.0)

    def count(self, kind: str) -> int:
        return self._counts.get(kind, 0)

    @property
    def level(self) -> int:
        with self._lock:
            return self._current()[0]

    # .......................................................................... publication
    def _current(self) -> tuple[int, str]:
        now = time.monotonic()
        self._recent = [r for r in self._recent if now - r[0] < self.hold]
        level, msg = self._level, self._message
        if self._recent:
            worst = max(r[1] for r in self._recent)
            if worst > level:
                level = worst
            msg = f"{msg}; {self._recent[-1][2]}" + (f" (+{len(self._recent) - 1} more)"
                                                    if len(self._recent) > 1 else "")
        return level, msg

    def status(self) -> DiagnosticStatus:
        with self._lock:
            level, message = self._current()
            kv = [KeyValue(key=k, value=v) for k, v in self._values.items()]
            for kind, c in self._counts.items():
                kv.append(KeyValue(key=f"{kind}_count", value=str(c)))
                kv.append(KeyValue(key=f"{kind}_last", value=self._last_reason[kind]))
        return DiagnosticStatus(level=level_byte(level), name=self.name, message=message,
                                hardware_id=self.hardware_id, values=kv)

    def publish(self, extra: Sequence[DiagnosticStatus] = ()) -> None:
        arr = DiagnosticArray()
        if self._stamp is not None:
            ns_to_stamp(self._stamp(), arr.header.stamp)
        else:
            arr.header.stamp = self.node.get_clock().now().to_msg()
        arr.status = [self.status(), *extra]
        with self._lock:
            self._last_pub = time.monotonic()
            self._pending = False
        try:
            self._pub.publish(arr)
        except Exception:  # context shut down while publishing
            pass

    def _tick(self) -> None:
        now = time.monotonic()
        with self._lock:
            due = now - self._last_pub >= self._period or (self._pending and now - self._last_pub
                                                             >= self.min_interval)
        if due:
            self.publish()

    def destroy(self) -> None:
        self._timer.cancel()


def format_value(v: Any, key: str = "") -> str:
    """Key/value text: numbers with 6 significant digits (stamps, keys ending ``stamp_s``, to the
    nanosecond: ROS-time stamps are ~1.8e9 s), never ``nan`` — ``n/a`` for an unknown value,
    ``inf``/``-inf`` for an unbounded one; arrays element-wise."""
    if isinstance(v, (float, np.floating)):
        if math.isnan(v):
            return "n/a"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return f"{float(v):.9f}" if key.endswith("stamp_s") else f"{float(v):.6g}"
    if isinstance(v, np.ndarray):
        return "[" + ", ".join(format_value(x, key) for x in v.ravel()) + "]"
    return str(v)
