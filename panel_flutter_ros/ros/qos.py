"""QoS profiles of the suite's topics (one place; :func:`qos_for` maps a topic's kind to its profile)."""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..interfaces.topics import Topic

#: state and command streams: reliable, volatile, room for a 1 s backlog at 2 kHz (a monitor or
#: recorder descheduled on a loaded machine must not lose samples; depth 50 lost ~3 %; with 500 a
#: monitor starved on a machine at load 10 lost runs of 0.5 s and more). A reliable KEEP_LAST writer
#: drops unacknowledged samples beyond its depth, so the writer's depth bounds the reader's lag.
STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2000, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
COMMAND_QOS = STATE_QOS
#: feedback input: only the newest sample matters (a controller that fell behind skips old states)
LATEST_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
#: "latched" topics (design summary, warning level): late joiners get the last message
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: the warning's publisher keeps its last changes: a recorder that joins a moment late still gets the
#: sequence (a depth-1 subscriber gets the current level, as from LATCHED_QOS)
WARNING_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: /diagnostics (as diagnostic_updater: reliable, volatile)
DIAG_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
#: /clock publisher (rclpy's time source subscribes best effort; a reliable writer matches it)
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)

_BY_KIND = {"stream": STATE_QOS, "latched": LATCHED_QOS, "diagnostics": DIAG_QOS, "clock": CLOCK_QOS}


def qos_for(topic: Topic) -> QoSProfile:
    """The profile a publisher of ``topic`` offers (subscribers match it)."""
    return _BY_KIND[topic.qos]
