"""Re-publish a recorded bag with its timing (like ``ros2 bag play``).

Messages go out as the recorded CDR bytes (no deserialization) on publishers created
from the recorded type names and QoS (transient_local where the recording publishers
were latched), spaced by their recorded log times divided by ``rate``. ``/clock`` is
generated from the recorded log times (so nodes with ``use_sim_time`` follow the bag);
a recorded ``/clock`` topic is then not re-published. With ``loop`` the clock keeps
increasing from one pass to the next instead of jumping back.

Command line: ``python -m panel_flutter_ros.ros.replay BAG [--rate 2] [--topics /a /b]
[--loop] [--no-clock] [--recover]``.
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from ..bag.errors import UnknownTopicError
from ..bag.msgdefs import get_message_class
from ..bag.reader import TopicInfo, bag_info, read_bag

__all__ = ["ReplayStats", "main", "replay_bag", "replay_until_signal"]

CLOCK_TOPIC = "/clock"


@dataclass
class ReplayStats:
    """What a replay did."""

    messages: int = 0
    per_topic: dict[str, int] = field(default_factory=dict)
    clock_messages: int = 0
    loops: int = 0
    wall_s: float = 0.0
    bag_duration_s: float = 0.0
    interrupted: bool = False


def _qos_for(info: TopicInfo, depth: int) -> Any:
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    best_effort = any(q.get("reliability") in ("best_effort", 2) for q in info.qos)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        # A latched topic keeps only its last value for late joiners, as its publisher did.
        depth=1 if info.latched else depth,
        reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if info.latched else DurabilityPolicy.VOLATILE,
    )


def replay_bag(
    path: str | os.PathLike[str],
    rate: float = 1.0,
    topics: Iterable[str] | None = None,
    loop: bool = False,
    node: Any = None,
    publish_clock: bool = True,
    *,
    clock_rate: float = 100.0,
    recover: bool = False,
    delay: float = 0.0,
    wait_for_subscribers: float = 0.0,
    stop_event: threading.Event | None = None,
    queue_depth: int = 4000,
    linger: float = 0.2,
) -> ReplayStats:
    """Publish the messages of a bag with their recorded timing; returns statistics.

    Args:
        path: bag directory or ``.mcap`` file.
        rate: playback speed factor (2.0 = twice as fast; 0 = as fast as possible).
        topics: only these (absolute) topics; default all (except ``/clock`` when generated).
        loop: start over at the end until ``stop_event`` is set or Ctrl-C.
        node: publish through this node (its namespace does not apply: names are absolute);
            default: a private node, initialising rclpy if needed.
        publish_clock: publish ``rosgraph_msgs/Clock`` on ``/clock`` from the log times.
        clock_rate: /clock messages per wall-clock second; 0 = one before every message.
        recover: replay the readable part of a truncated (killed) bag.
        delay: seconds to wait after creating the publishers (discovery).
        wait_for_subscribers: wait up to this long until every publisher has a subscriber.
        stop_event: set it from another thread to stop.
        queue_depth: publisher history depth of non-latched topics.
        linger: seconds to keep the publishers after the last message (reliable delivery).

    Raises:
        BagNotFoundError, NotABagError, BagTruncatedError: see :func:`read_bag`.
        UnknownTopicError: a requested topic is not in the bag.
        MessageDefinitionError: a recorded type's Python package is not installed.
    """
    if rate < 0:
        raise ValueError(f"rate must be >= 0 (0 = as fast as possible), got {rate}")
    info = bag_info(path, recover=recover)
    wanted = list(info.topics) if topics is None else list(topics)
    if missing := [t for t in wanted if t not in info.topics]:
        raise UnknownTopicError(missing, sorted(info.topics))
    if publish_clock and topics is None:
        wanted = [t for t in wanted if t != CLOCK_TOPIC]
    if not wanted:
        return ReplayStats(bag_duration_s=info.duration_s)
    classes = {t: get_message_class(info.topics[t].msgtype) for t in wanted}  # fail before publishing

    import rclpy
    from rosgraph_msgs.msg import Clock

    own_init = node is None and not rclpy.ok()
    if own_init:
        rclpy.init()
    own_node = node is None
    if own_node:
        node = rclpy.create_node(f"bag_replay_{os.getpid()}")
    pubs: dict[str, Any] = {}
    clock_pub = None
    stats = ReplayStats(bag_duration_s=info.duration_s)
    try:
        for t in wanted:
            pubs[t] = node.create_publisher(classes[t], t, _qos_for(info.topics[t], queue_depth))
        if publish_clock:
            clock_pub = node.create_publisher(Clock, CLOCK_TOPIC, 10)
        _wait(list(pubs.values()) + ([clock_pub] if clock_pub else []), wait_for_subscribers, stop_event)
        if delay > 0:
            time.sleep(delay)
        stop = stop_event or threading.Event()
        wall_start = time.monotonic()
        offset = 0  # bag-time offset of the current pass (keeps /clock increasing on loop)
        period_ns = int(1e9 / clock_rate) if clock_rate > 0 else 0
        clock_msg = Clock()

        def send_clock(t_ns: int) -> None:
            clock_msg.clock.sec, clock_msg.clock.nanosec = divmod(t_ns, 1_000_000_000)
            clock_pub.publish(clock_msg)
            stats.clock_messages += 1

        try:
            while not stop.is_set():
                t0 = info.start_ns
                wall0 = time.monotonic()
                next_clock = wall0  # wall time of the next /clock tick
                for msg in read_bag(path, wanted, recover=recover):
                    if stop.is_set():
                        break
                    if rate > 0:
                        target = wall0 + (msg.timestamp - t0) / 1e9 / rate
                        while True:  # sleep, ticking /clock at clock_rate meanwhile
                            now = time.monotonic()
                            if clock_pub is not None and period_ns and now >= next_clock:
                                # Never ahead of the next message, even when running late.
                                bag_now = t0 + int((now - wall0) * rate * 1e9)
                                send_clock(offset + min(bag_now, msg.timestamp))
                                next_clock = max(next_clock + period_ns / 1e9, now)
                            if now >= target or stop.is_set():
                                break
                            wake = min(target, next_clock) if clock_pub is not None and period_ns else target
                            time.sleep(max(0.0, min(wake - now, 0.05)))
                    if clock_pub is not None and not period_ns:
                        send_clock(offset + msg.timestamp)
                    pubs[msg.topic].publish(msg.data)
                    stats.messages += 1
                    stats.per_topic[msg.topic] = stats.per_topic.get(msg.topic, 0) + 1
                stats.loops += 1
                if not loop:
                    break
                offset += max(info.end_ns - info.start_ns, 0) + max(period_ns, 1)
        except KeyboardInterrupt:
            stats.interrupted = True
        stats.interrupted = stats.interrupted or bool(stop_event and stop_event.is_set())
        stats.wall_s = time.monotonic() - wall_start
        if linger > 0:
            time.sleep(linger)
    finally:
        for pub in [*pubs.values(), clock_pub]:
            if pub is not None and not own_node:
                node.destroy_publisher(pub)
        if own_node:
            node.destroy_node()
        if own_init:
            rclpy.try_shutdown()
    return stats


def _wait(pubs: list[Any], timeout: float, stop_event: threading.Event | None) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not (stop_event and stop_event.is_set()):
        if all(p.get_subscription_count() > 0 for p in pubs):
            return
        time.sleep(0.01)


def main(argv: list[str] | None = None) -> int:
    """``python -m panel_flutter_ros.ros.replay`` entry point."""
    import rclpy
    from rclpy.utilities import remove_ros_args

    argv = sys.argv if argv is None else argv
    parser = argparse.ArgumentParser(prog="replay", description="Re-publish an MCAP bag with its timing.")
    parser.add_argument("bag", help="bag directory or .mcap file")
    parser.add_argument("--rate", type=float, default=1.0, help="speed factor (0 = as fast as possible)")
    parser.add_argument("--topics", nargs="+", help="only these topics")
    parser.add_argument("--loop", action="store_true", help="repeat until Ctrl-C")
    parser.add_argument("--no-clock", action="store_true", help="do not publish /clock")
    parser.add_argument("--clock-rate", type=float, default=100.0, help="/clock messages per second")
    parser.add_argument("--recover", action="store_true", help="replay the readable part of a killed bag")
    parser.add_argument("--delay", type=float, default=0.5, help="seconds to wait for discovery first")
    args = parser.parse_args(remove_ros_args(argv)[1:])
    rclpy.init(args=argv)
    try:
        stats = replay_bag(
            args.bag,
            rate=args.rate,
            topics=args.topics,
            loop=args.loop,
            publish_clock=not args.no_clock,
            clock_rate=args.clock_rate,
            recover=args.recover,
            delay=args.delay,
        )
    finally:
        rclpy.try_shutdown()
    print(f"replayed {stats.messages} messages ({stats.loops} pass(es)) in {stats.wall_s:.2f} s")
    return 0


def replay_until_signal(bag: Any, **kw: Any) -> ReplayStats:
    """:func:`replay_bag` until done or SIGINT/SIGTERM (rclpy initialized here unless a host program did)."""
    import signal

    import rclpy
    from rclpy.signals import SignalHandlerOptions

    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    own_init = not rclpy.ok()
    if own_init:
        rclpy.init(args=None, signal_handler_options=SignalHandlerOptions.NO)
    try:
        return replay_bag(bag, stop_event=stop, **kw)
    finally:
        if own_init:
            rclpy.try_shutdown()
        for s, handler in previous.items():
            signal.signal(s, handler)


if __name__ == "__main__":
    raise SystemExit(main())
