"""``recorder`` node: records the suite's topics, serialized, into a rosbag2 MCAP bag.

Subscriptions are ``raw=True`` (no deserialization); the callback only timestamps the
bytes and queues them, and a writer thread compresses and writes chunks, so the executor
keeps up with 2 kHz ``JointState``. The suite topics have fixed types and QoS, so the
recorder subscribes before their publishers exist (and catches latched messages); other
topics are typed from the ROS graph once they appear.

Parameters: ``topics`` (names relative to the namespace or absolute, optionally
``name:pkg/msg/Type``), ``record_all``, ``output_dir`` (``bags``), ``bag_name`` (default
``panel_YYYY_MM_DD-hh_mm_ss``), ``max_chunk_bytes``, ``compression`` (zstd|lz4|none),
``flush_interval`` [s], ``history`` (keep_last | keep_all) and ``queue_depth`` of the stream
subscriptions, ``max_queue``, ``discovery_period`` [s], and for
the standalone process ``executor`` (auto|events|single; auto = rclpy's C++ events
executor where available, Jazzy and newer, which is several times cheaper per message).

Run: ``ros2 run panel_flutter_ros recorder --ros-args -p output_dir:=/tmp/bags``. SIGINT or
SIGTERM closes the bag cleanly; after SIGKILL every finished chunk is still readable
(``read_bag(path, recover=True)`` or ``repair_bag(path)``).
"""

from __future__ import annotations

import contextlib
import os
import queue
import signal
import struct
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException
from rclpy.expand_topic_name import expand_topic_name
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from panel_flutter_ros.bag.metadata import ANGLE_UNIT_KEY, RECORDER_KEY
from panel_flutter_ros.bag.msgdefs import get_message_class, has_leading_stamp, normalize_type
from panel_flutter_ros.bag.writer import BagWriter, default_bag_name
from panel_flutter_ros.interfaces import topics
from panel_flutter_ros.interfaces.levels import Level
from panel_flutter_ros.interfaces.state import LossCounter
from panel_flutter_ros.interfaces.topics import ANGLE_UNIT
from panel_flutter_ros.ros.diagnostics import Diagnostics
from panel_flutter_ros.ros.runtime import make_executor

try:  # Iron and newer
    from rclpy.event_handler import SubscriptionEventCallbacks
except ImportError:  # Humble
    from rclpy.qos_event import SubscriptionEventCallbacks  # type: ignore[no-redef]

__all__ = ["DEFAULT_HISTORY", "LATCHED_TOPICS", "SUITE_TOPICS", "Recorder", "main"]

#: subscription history of the recorded streams. bench/recording_qos.py (plant at 2 kHz real time, two CPU
#: burners on the 2 cores, 2 x 20 s per setting, interleaved): keep_last 10 lost 9.5 % of the states,
#: keep_last 100 0.96 %, keep_last 1000 / 5000 and keep_all 0. keep_all never overwrites an unread sample
#: on the reader side by construction (what is left is the writer's own history), so it is the default.
DEFAULT_HISTORY = "keep_all"

# Suite topics (relative to the node namespace unless absolute) and their types; /clock too.
SUITE_TOPICS: dict[str, str] = {t.name: t.msgtype for t in (*topics.SUITE_TOPICS, topics.CLOCK)}
# Published transient_local by the suite: a late recorder still gets the last value.
LATCHED_TOPICS = frozenset(t.name for t in topics.SUITE_TOPICS if t.qos == "latched")
# /clock publishers are often best effort; a best-effort reader matches either kind.
BEST_EFFORT_TOPICS = frozenset({"/clock"})
# Topics of fixed-period publishers with a header stamp: missing messages are counted exactly.
LOSS_COUNTED_TYPES = frozenset({topics.STATE.msgtype})
# Never recorded by record_all (noise, and /rosout carries the recorder's own logs).
_SKIP_ALL = frozenset({"/parameter_events", "/rosout"})


@dataclass
class _Sub:
    key: int
    topic: str  # fully resolved name, as stored in the bag
    msgtype: str
    latched: bool
    has_stamp: bool
    received: int = 0
    registered: bool = False


class Recorder(Node):
    """Record topics to ``<output_dir>/<bag_name>/`` (rosbag2 MCAP).

    Keyword arguments are parameter defaults (command-line/YAML parameters still win), so
    a program can embed it: ``ex.add_node(Recorder(output_dir="out/bags"))`` and later
    ``recorder.close()`` (also done by ``destroy_node``).
    """

    def __init__(
        self,
        *,
        node_name: str = "recorder",
        namespace: str = "/panel",
        topics: Sequence[str] | None = None,
        output_dir: str | os.PathLike[str] = "bags",
        bag_name: str = "",
        max_chunk_bytes: int = 512 * 1024,
        compression: str = "zstd",
        flush_interval: float = 1.0,
        queue_depth: int = 1000,
        history: str = DEFAULT_HISTORY,
        max_queue: int = 50_000,
        record_all: bool = False,
        discovery_period: float = 0.5,
        **node_kwargs: Any,
    ) -> None:
        super().__init__(node_name, namespace=namespace, **node_kwargs)
        p = self._param
        topic_list = list(SUITE_TOPICS) if topics is None else list(topics)
        self._topic_specs: list[str] = list(p("topics", topic_list or Parameter.Type.STRING_ARRAY) or [])
        self._record_all: bool = p("record_all", record_all)
        out_dir = Path(p("output_dir", str(output_dir)))
        name = p("bag_name", bag_name) or default_bag_name("panel")
        self._queue_depth = int(p("queue_depth", queue_depth))
        self._history = str(p("history", history))
        if self._history not in ("keep_all", "keep_last"):
            raise ValueError(f"history must be keep_all or keep_last, got {self._history!r}")
        self._qos_kind = ("reliable, keep_all" if self._history == "keep_all"
                          else f"reliable, keep_last {self._queue_depth}")
        self._max_queue = int(p("max_queue", max_queue))
        chunk = int(p("max_chunk_bytes", max_chunk_bytes))
        comp = p("compression", compression)
        flush = float(p("flush_interval", flush_interval))
        period = float(p("discovery_period", discovery_period))
        p("executor", "auto")  # read by main(): auto | events | single
        self.bag_path = _unique_path(out_dir / name)
        self._writer = BagWriter(
            self.bag_path,
            compression=comp,
            chunk_size=chunk,
            flush_interval=flush,
            custom_data={RECORDER_KEY: self.get_fully_qualified_name(),
                         ANGLE_UNIT_KEY: ANGLE_UNIT},
        ).open()

        # Sim time is honoured if the user turns it on; otherwise wall time is cheaper.
        self._use_sim_time = bool(self.get_parameter("use_sim_time").value)
        self._now: Callable[[], int] = (
            (lambda: self.get_clock().now().nanoseconds) if self._use_sim_time else time.time_ns
        )
        self._queue: queue.SimpleQueue[tuple[Any, ...] | None] = queue.SimpleQueue()
        self._subs: dict[int, _Sub] = {}
        self._handles: list[Any] = []
        self._by_topic: dict[str, _Sub] = {}
        self._pending: dict[str, str] = {}  # resolved name → spec, type still unknown
        self._failed: set[str] = set()  # topics whose type cannot be imported here
        self.dropped = 0  # queue overflow (disk too slow)
        self.losses: dict[str, LossCounter] = {}  # per fixed-period stamped topic (JointState): missing states
        self.write_error: BaseException | None = None
        self._closed = False
        self._lock = threading.Lock()

        try:
            for spec in self._topic_specs:
                if spec.strip():
                    self._add_spec(spec.strip())
        except Exception:
            self._writer.close()  # leave a valid (empty) bag, not a locked half-open one
            raise
        self._thread = threading.Thread(target=self._write_loop, name="recorder-writer", daemon=True)
        self._thread.start()
        self.diag = Diagnostics(self, hardware_id="mcap")
        self.diag.set_status(Level.OK, f"recording to {self.bag_path}")
        self._diag_timer = self.create_timer(1.0, self._update_diagnostics,
                                             clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._reported_missing: dict[str, int] = {}
        self._timer = None
        if self._pending or self._record_all:
            self._timer = self.create_timer(period, self._discover)
        self.get_logger().info(
            f"recording {len(self._subs)} topic(s) to {self.bag_path}"
            + (f", waiting for {len(self._pending)} untyped" if self._pending else "")
        )

    # -- setup --------------------------------------------------------------------------
    def _param(self, name: str, default: Any) -> Any:
        # Already declared (e.g. by a parameter override with automatic declaration): reuse.
        if self.has_parameter(name):
            return self.get_parameter(name).value
        return self.declare_parameter(name, default).value

    def _resolve(self, name: str) -> str:
        # with remapping (e.g. the launch file's /clock:=<namespace>/clock): the bag names what was recorded
        resolve = getattr(self, "resolve_topic_name", None)
        if resolve is not None:
            return resolve(name)
        return expand_topic_name(name, self.get_name(), self.get_namespace())

    def _add_spec(self, spec: str) -> None:
        name, _, msgtype = spec.partition(":")
        resolved = self._resolve(name.strip())
        # Match suite topics by resolved name, so "state" and "/panel/state" both work.
        suite = {self._resolve(k): k for k in SUITE_TOPICS}
        key = suite.get(resolved)
        msgtype = msgtype.strip() or (SUITE_TOPICS[key] if key else "")
        if msgtype:
            latched, best_effort = key in LATCHED_TOPICS, key in BEST_EFFORT_TOPICS
            self._subscribe(resolved, normalize_type(msgtype), latched, best_effort)
        else:
            self._pending[resolved] = spec

    def _subscribe(self, topic: str, msgtype: str, latched: bool, best_effort: bool) -> None:
        if topic in self._by_topic:
            return
        cls = get_message_class(msgtype)
        keep_all = self._history == "keep_all" and not latched
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_ALL if keep_all else HistoryPolicy.KEEP_LAST,
            depth=10 if latched else self._queue_depth,
            reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
        )
        sub = _Sub(len(self._subs) + 1, topic, msgtype, latched, has_leading_stamp(msgtype))
        self._subs[sub.key] = sub
        self._by_topic[topic] = sub
        handle = self.create_subscription(
            cls, topic, self._callback_for(sub), qos, raw=True, event_callbacks=self._events(topic)
        )
        self._handles.append(handle)

    def _events(self, topic: str) -> SubscriptionEventCallbacks:
        def incompatible(_info: Any) -> None:
            self.get_logger().warning(f"{topic}: a publisher's QoS is incompatible; not recorded")

        # No message_lost handler: under overload rclpy's EventsExecutor spins on it forever.
        return SubscriptionEventCallbacks(incompatible_qos=incompatible)

    def _callback_for(self, sub: _Sub) -> Callable[[bytes], None]:
        put, qsize, now, key = self._queue.put, self._queue.qsize, self._now, sub.key
        limit = self._max_queue

        def callback(data: bytes) -> None:
            # Runs in the executor: keep it tiny; the writer thread does the real work.
            t = now()
            if not sub.registered:
                self._register(sub)
            sub.received += 1
            if qsize() > limit:
                self.dropped += 1
                return
            put((key, data, t))

        return callback

    def _register(self, sub: _Sub) -> None:
        """Queue the bag channel with the publishers' offered QoS (first message only)."""
        try:
            infos = self.get_publishers_info_by_topic(sub.topic)
            profiles: list[Any] = [i.qos_profile for i in infos]
        except Exception:  # graph query failure must not lose the message
            profiles = []
        if not profiles:
            profiles = [self._nominal_qos(sub)]
        sub.registered = True
        self._queue.put(("topic", sub.key, sub.topic, sub.msgtype, sub.has_stamp, profiles))

    @staticmethod
    def _nominal_qos(sub: _Sub) -> dict[str, Any]:
        return {
            "history": "keep_last",
            "depth": 1 if sub.latched else 10,
            "reliability": "reliable",
            "durability": "transient_local" if sub.latched else "volatile",
        }

    def _discover(self) -> None:
        """Type pending topics (and, with record_all, every new topic) from the graph."""
        if self._closed:
            return
        try:
            graph = dict(self.get_topic_names_and_types())
        except Exception:
            return
        for topic, types in graph.items():
            if topic in self._by_topic or topic in self._failed or not types:
                continue
            wanted = topic in self._pending or (
                self._record_all and topic not in _SKIP_ALL and not _hidden(topic)
            )
            if not wanted:
                continue
            if len(types) > 1:
                self.get_logger().warning(f"{topic} has several types {types}; recording {types[0]}")
            infos = self.get_publishers_info_by_topic(topic)
            latched = bool(infos) and all(
                i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos
            )
            best_effort = any(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for i in infos)
            try:
                self._subscribe(topic, types[0], latched, best_effort)
            except Exception as exc:  # e.g. message package not installed here
                self.get_logger().error(f"cannot record {topic} ({types[0]}): {exc}")
                self._failed.add(topic)
                continue
            self._pending.pop(topic, None)
            self.get_logger().info(f"recording {topic} ({types[0]})")

    # -- writer thread ------------------------------------------------------------------
    def _write_loop(self) -> None:
        writer, get = self._writer, self._queue.get
        channels: dict[int, int] = {}
        stamps: dict[int, bool] = {}
        counters: dict[int, LossCounter] = {}
        last_t = 0
        while True:
            try:
                item = get(timeout=0.2)
            except queue.Empty:
                with contextlib.suppress(Exception):
                    writer.poll()
                continue
            if item is None:
                return
            if self.write_error is not None:
                continue  # keep draining so memory does not grow; the error was logged
            try:
                if item[0] == "topic":
                    _, key, topic, msgtype, has_stamp, profiles = item
                    channels[key] = writer.add_topic(topic, msgtype, qos_profiles=profiles)
                    stamps[key] = has_stamp
                    if msgtype in LOSS_COUNTED_TYPES:
                        counters[key] = self.losses[topic] = LossCounter()
                    continue
                key, data, t = item
                # Callbacks of one node never overlap, but the wall clock may step back.
                t = last_t = max(t, last_t)
                stamp = _stamp(data) if stamps[key] else None
                writer.write(channels[key], data, t, stamp)
                counter = counters.get(key)
                if counter is not None and stamp is not None:
                    counter.add(stamp)  # what reaches the bag: queue overflows count as missing too
            except Exception as exc:
                self.write_error = exc
                self.get_logger().error(f"writing {self.bag_path} failed, recording stopped: {exc}")

    # -- public -------------------------------------------------------------------------
    @property
    def topics(self) -> dict[str, str]:
        """Subscribed topic → type."""
        return {s.topic: s.msgtype for s in self._subs.values()}

    @property
    def received_count(self) -> int:
        """Messages received so far (all topics)."""
        return sum(s.received for s in self._subs.values())

    def received(self) -> dict[str, int]:
        return {s.topic: s.received for s in self._subs.values()}

    def close(self) -> Path:
        """Stop recording, write everything queued, finish the bag; returns its path. Idempotent."""
        with self._lock:
            if self._closed:
                return self.bag_path
            self._closed = True
        if self._timer is not None:
            with contextlib.suppress(Exception):
                self.destroy_timer(self._timer)
        for h in self._handles:
            # Stop new messages first; after rclpy.shutdown() this may fail harmlessly.
            with contextlib.suppress(Exception):
                self.destroy_subscription(h)
        self._handles.clear()
        self._queue.put(None)
        self._thread.join()
        with contextlib.suppress(Exception):
            self._writer.set_custom_data(self.loss_metadata())
        self._writer.close()
        size = sum(f.stat().st_size for f in self.bag_path.iterdir() if f.is_file())
        text = f"closed {self.bag_path}: {self._writer.message_count} messages, {size / 1e6:.1f} MB" + (
            f", {self.dropped} dropped (queue full)" if self.dropped else ""
        )
        for topic, c in self.losses.items():
            text += f"\n  {topic}: {c.describe()}" + ("" if c.missing == 0 else "  <- STATES MISSING")
        if self.context.ok():
            self.get_logger().info(text)
        else:  # after SIGINT/SIGTERM the context is gone and /rosout with it
            print(f"[recorder] {text}", file=sys.stderr)
        return self.bag_path

    def loss_metadata(self) -> dict[str, str]:
        """``metadata.yaml`` custom_data: per state topic the exact loss (LossCounter.as_dict as text)."""
        out = {"panel_flutter_ros.recorder.dropped_queue_full": str(self.dropped)}
        for topic, c in self.losses.items():
            d = c.as_dict()
            out[f"panel_flutter_ros.loss.{topic}"] = ", ".join(f"{k}={v}" for k, v in d.items())
        return out

    def _update_diagnostics(self) -> None:
        if self._closed:
            return
        missing = {t: c.missing for t, c in self.losses.items()}
        values: dict[str, Any] = {"bag": str(self.bag_path), "messages_received": self.received_count,
                                  "messages_written": self._writer.message_count, "dropped_queue_full": self.dropped,
                                  "qos": f"{self._qos_kind}"}
        for topic, c in self.losses.items():
            values[f"{topic}: missing"] = c.missing
            values[f"{topic}: loss"] = c.describe()
        self.diag.update(**values)
        for topic, n in missing.items():
            before = self._reported_missing.get(topic, 0)
            if n > before:
                self.diag.event("state_loss", f"{topic}: {n - before} more state(s) missing from the bag; in total "
                                f"{self.losses[topic].describe()}", level=Level.WARN)
                self._reported_missing[topic] = n
        if self.write_error is not None:
            self.diag.set_status(Level.ERROR, f"writing failed, recording stopped: {self.write_error}")
        elif any(missing.values()) or self.dropped:
            self.diag.set_status(Level.WARN, f"recording to {self.bag_path}; "
                                 f"{sum(missing.values())} state(s) missing, {self.dropped} dropped")
        else:
            self.diag.set_status(Level.OK, f"recording to {self.bag_path}")

    def destroy_node(self) -> None:
        self.close()
        if hasattr(self, "diag"):
            self.diag.destroy()
        super().destroy_node()


def _stamp(data: bytes) -> int | None:
    """Header/Clock stamp right after the CDR encapsulation header, in ns (None if absurd)."""
    if len(data) < 12:
        return None
    fmt = "<iI" if data[1] & 1 else ">iI"  # encapsulation id 0x0001 = CDR little endian
    sec, nsec = struct.unpack_from(fmt, data, 4)
    if sec < 0 or nsec >= 1_000_000_000:
        return None
    return sec * 1_000_000_000 + nsec


def _hidden(topic: str) -> bool:
    return any(part.startswith("_") for part in topic.split("/"))


def _unique_path(path: Path) -> Path:
    """``path``, or ``path_1``, ``path_2`` ... if a bag of that name exists already."""
    if not path.exists():
        return path
    n = 1
    while (candidate := path.with_name(f"{path.name}_{n}")).exists():
        n += 1
    return candidate


def _make_executor(kind: str) -> Any:
    """``auto`` (rclpy's C++ EventsExecutor where available: in bench/recording.py it records 10 kHz
    JointState with a few % loss where the Python executor loses half), ``events`` or ``single``."""
    if kind not in ("auto", "events", "single"):
        raise ValueError(f"executor must be auto, events or single, not {kind!r}")
    return make_executor("events" if kind == "auto" else kind)


class RecordingError(RuntimeError):
    """Recording could not run (no ROS here)."""


def record(*, namespace: str, topics: Sequence[str], output_dir: str, bag_name: str | None = None,
           compression: str = "zstd", record_all: bool = False, use_sim_time: bool = False, duration: float = 0.0,
           on_start: Callable[[Recorder], None] | None = None) -> tuple[Path, Recorder, float]:
    """Record until SIGINT/SIGTERM or ``duration`` wall seconds (0: until a signal); close the bag.

    Returns (bag path, the recorder node, wall seconds recorded). rclpy is initialized here
    unless a host program already did.
    """
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")  # DDS stays on this machine
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    own_init = not rclpy.ok()
    if own_init:
        rclpy.init(args=None, signal_handler_options=SignalHandlerOptions.NO)
    node = executor = None
    elapsed = 0.0
    try:
        overrides = [Parameter("use_sim_time", value=True)] if use_sim_time else None
        node = Recorder(namespace=namespace, topics=list(topics), output_dir=output_dir, bag_name=bag_name,
                        compression=compression, record_all=record_all, parameter_overrides=overrides)
        if on_start is not None:
            on_start(node)
        executor = _make_executor("auto")
        executor.add_node(node)
        t0 = time.monotonic()
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=0.05)
            if duration and time.monotonic() - t0 >= duration:
                break
        elapsed = time.monotonic() - t0
    finally:
        path = node.close() if node is not None else None
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        if own_init:
            rclpy.try_shutdown()
        for s, handler in previous.items():
            signal.signal(s, handler)
    return path, node, elapsed


def main(args: list[str] | None = None) -> int:
    """Console entry point ``recorder``: record until SIGINT/SIGTERM, then close the bag."""
    from rclpy.utilities import remove_ros_args

    if {"-h", "--help"} & set(remove_ros_args(sys.argv if args is None else args)[1:]):
        print(__doc__)  # rclpy has no --help: without this the node would start recording
        return 0
    # Own handlers instead of rclpy's: a flag checked between short spins always ends the
    # loop (rclpy's SIGTERM handling occasionally left spin() blocked with no traffic).
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except TypeError:  # pragma: no cover - very old rclpy
        rclpy.init(args=args)
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    node = None
    executor = None
    try:
        node = Recorder()
        executor = _make_executor(node.get_parameter("executor").value)
        executor.add_node(node)
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.close()
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        # Not the previous handlers: a second Ctrl-C (terminal and ros2 launch both send one) arriving
        # while the interpreter exits would raise KeyboardInterrupt there (exit -2, traceback).
        for s in previous:
            signal.signal(s, signal.SIG_IGN)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
