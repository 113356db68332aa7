"""Who may talk to a node: publisher checks on inputs that act on the run, callers of services logged.

DDS without security authenticates nobody: any process on the domain can publish ``piezo_command``
or call ``~/reset``. What a node can still do (and does, here):

* :class:`SourceGate` — accept a topic only from configured nodes. rclpy hands a two-argument
  subscription callback the message info with the ``publisher_gid``; the ROS graph maps endpoint
  GIDs to node names (``get_publishers_info_by_topic``). Messages from any other node are rejected
  and counted per publisher (reported on /diagnostics). This stops every peer that does not take
  the configured node's name; a deliberate impostor that does is stopped by SROS2 (signed
  permissions, ``config/sros2/policy.xml``) where the DDS has security — see docs/safety.md.
* :class:`CallerLog` — log the caller of a service (service introspection metadata gives the
  client's GID; the graph maps it to a node), for the services that change the run and for the
  parameter services.

Source patterns are node names: relative ones are taken in the gate owner's namespace
(``controller`` -> ``/panel/controller``); ones starting with ``/`` or ``*`` are absolute;
``fnmatch`` wildcards are allowed (``*/bag_replay_*``: the replay tool in any namespace); ``*``
alone accepts any publisher (no check).

Executors: rclpy's EventsExecutor (9.x) cannot call a two-argument callback (``SystemError: null
argument to internal routine``), so it cannot say who sent a message. Two attributions
(:func:`set_attribution`, chosen by :func:`~panel_flutter_ros.ros.runtime.run_node` from the
node's executor before the nodes are built):

* ``message`` (Python executors: plant, controller): each message's publisher GID is checked —
  a forger's messages are rejected, the allowed node's keep flowing;
* ``topic`` (the EventsExecutor: monitor, plant_controller — the 2 kHz streams need its speed; on
  the SingleThreadedExecutor the monitor lost 20 % of the states under load): a message is accepted
  only while *every* publisher of its topic is an allowed node. A forger on the topic stops the
  whole topic (rejected and counted while it is there: the monitor goes STALE, the controller
  stops commanding) — a denial of service, never a forged input. The publisher set is re-read when
  the topic's publisher count changes and at least every ``refresh_s``.
"""

from __future__ import annotations

import fnmatch
import time
from collections import Counter, deque
from collections.abc import Callable, Iterable
from typing import Any

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.service_introspection import ServiceIntrospectionState

from ..settings import Setting

__all__ = ["IN_PROCESS_TRUST", "CallerLog", "SourceGate", "attribution", "audit_parameter_services",
           "needs_message_info", "node_fqn", "set_attribution", "source_setting", "subscribe_checked"]

UNKNOWN = "<unknown publisher>"
#: parameter overrides that switch the publisher checks off, per node: for suites whose nodes share one
#: process on rclpy's EventsExecutor (which cannot pass message info; see the module docstring)
IN_PROCESS_TRUST: dict[str, dict[str, str]] = {"plant": {"command_source": "*"}, "controller": {"state_source": "*"},
                                               "monitor": {"state_source": "*", "design_source": "*"}}
_GID_BYTES = 16  # RMW_GID_STORAGE_SIZE (older distros pad endpoint GIDs to 24 bytes)
_GRAPH_UNKNOWN = "_NODE_NAME_UNKNOWN_"  # rmw's name for an endpoint whose node is not discovered yet
_EVENT_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)  # service introspection events
_TOPIC_KEY = b"<topic attribution>"  # the hold pen's queue of messages whose topic has an unnamed publisher
_MODE = {"attribution": "message"}


def set_attribution(mode: str) -> None:
    """``message`` (check each message's publisher) or ``topic`` (accept while every publisher of the topic
    is allowed: for the EventsExecutor); applies to the subscriptions created afterwards."""
    if mode not in ("message", "topic"):
        raise ValueError(f"attribution must be 'message' or 'topic', got {mode!r}")
    _MODE["attribution"] = mode


def attribution() -> str:
    return _MODE["attribution"]


def source_setting(default: str, what: str) -> Setting:
    """The read-only setting naming the nodes a gate accepts (comma-separated patterns)."""
    return Setting(default, f"nodes whose {what} this node accepts: comma-separated node names (relative to its "
                   "namespace, or absolute), fnmatch patterns allowed; '*' = any publisher (no check); set at "
                   "start", read_only=True)


def node_fqn(namespace: str, name: str) -> str:
    ns = namespace.rstrip("/")
    return f"{ns}/{name}" if name else ns


def _gid(data: Any) -> bytes:
    return bytes(bytearray(int(b) & 0xFF for b in data))[:_GID_BYTES] if not isinstance(data, bytes) \
        else data[:_GID_BYTES]


class _HoldPen:
    """Messages of publishers the graph cannot name yet, held per DDS participant in arrival order (one pen
    per node, shared by its gates: the order across topics of one sender is kept — a replay's latched
    design before its states), released by a timer once their nodes are known."""

    def __init__(self, node: Node, refresh_s: float, grace_s: float, max_held: int):
        self.grace_s, self.max_held = float(grace_s), int(max_held)
        self.queues: dict[bytes, tuple[float, deque]] = {}  # participant -> (first seen, held messages)
        node.create_timer(refresh_s, self.release, clock=Clock(clock_type=ClockType.STEADY_TIME))

    @staticmethod
    def of(node: Node, refresh_s: float, grace_s: float, max_held: int) -> _HoldPen:
        pen = getattr(node, "_panel_flutter_hold_pen", None)
        if pen is None:
            pen = _HoldPen(node, refresh_s, grace_s, max_held)
            node._panel_flutter_hold_pen = pen  # type: ignore[attr-defined]
        return pen

    def hold(self, participant: bytes, entry: tuple) -> None:
        _, queue = self.queues.setdefault(participant, (time.monotonic(), deque()))
        queue.append(entry)
        if len(queue) > self.max_held:
            gate = queue.popleft()[0]
            gate._reject(UNKNOWN)

    def release(self) -> None:
        now = time.monotonic()
        for participant in list(self.queues):
            first, queue = self.queues[participant]
            refreshed: set[int] = set()
            while queue:
                gate, key, msg, info, deliver = queue[0]
                if id(gate) not in refreshed:  # one fresh graph lookup per gate and round
                    gate._last_lookup = gate._verdict_t = -1e9
                    refreshed.add(id(gate))
                name = gate.name_of(key) if key is not None else gate.publishers_verdict()
                if name is None and now - first < self.grace_s:
                    break  # keep the order: wait for this one
                queue.popleft()
                gate._decide(UNKNOWN if name is None else name, msg, info, deliver)
            if not queue:
                del self.queues[participant]

    @property
    def held(self) -> int:
        return sum(len(q) for _, q in self.queues.values())


class SourceGate:
    """Accepts messages of ``topic`` only from the nodes named by ``sources`` (see the module docstring).

    Publisher GIDs (from the rclpy ``MessageInfo`` of a two-argument callback) are mapped to node
    names through the graph. A publisher's first messages can arrive before the graph knows its
    node (node names travel separately from DDS discovery), so messages of a sender not identified
    yet are *held* — per DDS participant, in arrival order across the node's checked topics, at most
    ``max_held`` — and the graph is polled every ``refresh_s``: once the node is known they are
    delivered (an allowed node loses nothing — the latched ``controller/design`` is one message) or
    rejected; one still unknown after ``grace_s`` is rejected as ``<unknown publisher>``. Senders
    already known are never delayed by an unknown one. Use it through :func:`subscribe_checked`.
    ``on_reject(publisher, count)`` is called for rejected messages (e.g. a /diagnostics event).
    """

    def __init__(self, node: Node, topic: str, sources: str, *, what: str = "messages",
                 on_reject: Callable[[str, int], None] | None = None, refresh_s: float = 0.05,
                 grace_s: float = 5.0, max_held: int = 4000):
        self.node = node
        self.topic = node.resolve_topic_name(topic)
        self.what = what
        own_ns = node.get_namespace()
        self.patterns = [p.strip() for p in str(sources).split(",") if p.strip()]
        if not self.patterns:
            raise ValueError(f"{what}: no source node given (use '*' to accept any publisher)")
        self.any = "*" in self.patterns
        self.allowed = [p if p.startswith(("/", "*")) else node_fqn(own_ns, p) for p in self.patterns]
        self.on_reject = on_reject
        self.refresh_s = float(refresh_s)
        self._names: dict[bytes, str] = {}
        self._last_lookup = -1e9
        self._n_publishers = -1  # topic attribution: the publisher count and verdict last read
        self._verdict: str | None = None
        self._verdict_t = -1e9
        self._pen = None if self.any else _HoldPen.of(node, refresh_s, grace_s, max_held)
        self.accepted = 0
        self.rejected: Counter[str] = Counter()

    def describe(self) -> str:
        return "any publisher" if self.any else ", ".join(self.allowed)

    def allows(self, fqn: str) -> bool:
        return self.any or any(fnmatch.fnmatchcase(fqn, p) for p in self.allowed)

    @staticmethod
    def key_of(info: Any) -> bytes | None:
        gid = info.get("publisher_gid") if isinstance(info, dict) else None
        data = gid.get("data") if isinstance(gid, dict) else None
        return _gid(data) if data else None

    def name_of(self, key: bytes | None) -> str | None:
        """Fully qualified node name of a publisher GID, or None while the graph does not know it
        (looked up at most every ``refresh_s``: a flood from one forger costs one lookup)."""
        if key is None:
            return UNKNOWN
        name = self._names.get(key)
        if name is None:
            now = time.monotonic()
            if now - self._last_lookup >= self.refresh_s:
                self._last_lookup = now
                self._refresh()
                name = self._names.get(key)
        return name

    def _refresh(self) -> None:
        try:
            infos = self.node.get_publishers_info_by_topic(self.topic)
        except Exception:  # graph query failed (shutting down): treat as unknown
            return
        if len(self._names) > 4096:  # publishers come and go: keep the cache bounded
            self._names.clear()
        for i in infos:
            if i.node_name and i.node_name != _GRAPH_UNKNOWN:
                self._names[_gid(i.endpoint_gid)] = node_fqn(i.node_namespace, i.node_name)

    def _reject(self, name: str, n: int = 1) -> None:
        self.rejected[name] += n
        if self.on_reject is not None:
            self.on_reject(name, self.rejected[name])

    def _decide(self, name: str, msg: Any, info: Any, deliver: Callable[[Any, Any], None]) -> None:
        if name != UNKNOWN and self.allows(name):
            self.accepted += 1
            deliver(msg, info)
        else:
            self._reject(name)

    def submit(self, msg: Any, info: Any, deliver: Callable[[Any, Any], None]) -> None:
        """Deliver ``msg`` if it comes from an allowed node, hold it while its node is unknown, else reject it."""
        if self.any:
            self.accepted += 1
            deliver(msg, info)
            return
        key = self.key_of(info)
        if key is None:
            self._reject(UNKNOWN)
            return
        participant = key[:12]  # the DDS GUID prefix: all writers of one process / context
        pen = self._pen
        if participant in pen.queues:  # behind that sender's held messages, whatever the topic
            pen.hold(participant, (self, key, msg, info, deliver))
            return
        name = self.name_of(key)
        if name is None:
            pen.hold(participant, (self, key, msg, info, deliver))
            return
        self._decide(name, msg, info, deliver)

    def publishers_verdict(self) -> str | None:
        """Topic attribution: the name of a publisher of the topic that is not allowed (refuse), else an
        allowed publisher's (accept); None while a publisher is not named yet or none is seen."""
        try:
            n = self.node.count_publishers(self.topic)
        except Exception:  # graph query failed (shutting down)
            return None
        now = time.monotonic()
        if n != self._n_publishers or now - self._verdict_t >= self.refresh_s:
            try:
                infos = self.node.get_publishers_info_by_topic(self.topic)
            except Exception:
                return None
            self._n_publishers, self._verdict_t = n, now
            bad = good = None
            unnamed = False
            for i in infos:
                if not i.node_name or i.node_name == _GRAPH_UNKNOWN:
                    unnamed = True
                    continue
                fqn = node_fqn(i.node_namespace, i.node_name)
                if not self.allows(fqn):
                    bad = bad or fqn
                else:
                    good = good or fqn
            self._verdict = bad if bad is not None else None if unnamed else good
        return self._verdict

    def submit_unattributed(self, msg: Any, deliver: Callable[[Any, Any], None]) -> None:
        """Topic attribution (no message info): deliver ``msg`` while every publisher of the topic is
        allowed, hold it while one is not named yet, else reject it (counted under the disallowed name)."""
        if self.any:
            self.accepted += 1
            deliver(msg, None)
            return
        pen = self._pen
        if _TOPIC_KEY in pen.queues:  # behind held messages: keep the order across the node's topics
            pen.hold(_TOPIC_KEY, (self, None, msg, None, deliver))
            return
        name = self.publishers_verdict()
        if name is None:
            pen.hold(_TOPIC_KEY, (self, None, msg, None, deliver))
            return
        self._decide(name, msg, None, deliver)

    @property
    def held(self) -> int:
        return 0 if self._pen is None else self._pen.held

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())

    def summary(self) -> str:
        """``'/x/intruder: 12, <unknown publisher>: 1'`` (the most frequent first)."""
        return ", ".join(f"{k}: {v}" for k, v in self.rejected.most_common(8))


class CallerLog:
    """Logs every call of ``service`` (a Service of ``node``) with the calling node where known.

    Service introspection (metadata only: no request contents) publishes an event per request
    with the client's GID; the client's response reader appears in the graph under the node that
    made the client (a client just created may not be in the graph yet: retried for ``grace_s``,
    then logged as ``<unknown caller>``). ``describe(caller)`` returns the log text (default:
    ``'<service> called by <caller>'``).
    """

    def __init__(self, node: Node, service: Any, *, describe: Callable[[str], str] | None = None,
                 grace_s: float = 2.0):
        self.node = node
        self.service = service
        self.name = service.service_name
        self.describe = describe or (lambda caller: f"{self.name} called by {caller}")
        self.grace_s = float(grace_s)
        self.calls: list[str] = []
        self._pending: deque[tuple[float, bytes]] = deque(maxlen=100)
        self._clients: dict[bytes, str] = {}  # client GIDs seen in the graph (a client may be gone by the event)
        service.configure_introspection(node.get_clock(), _EVENT_QOS, ServiceIntrospectionState.METADATA)
        # the client exists while its request is served (it waits for the response), not necessarily when
        # the event is read (ros2 param set / Probe.call exit at once): read the graph in the handler
        inner = service.callback

        def handler(request: Any, response: Any) -> Any:
            self._refresh()
            return inner(request, response)

        service.callback = handler
        node.create_subscription(service.srv_type.Event, f"{self.name}/_service_event", self._on_event, _EVENT_QOS)
        node.create_timer(0.1, self._retry, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _refresh(self) -> None:
        try:
            infos = self.node.get_subscriptions_info_by_topic(f"rr{self.name}Reply", no_mangle=True)
        except Exception:
            return
        if len(self._clients) > 1024:
            self._clients.clear()
        for i in infos:
            if i.node_name and i.node_name != _GRAPH_UNKNOWN:
                self._clients[_gid(i.endpoint_gid)] = node_fqn(i.node_namespace, i.node_name)

    def caller_of(self, client_gid: Iterable[int]) -> str | None:
        """The calling node of a client GID (also one seen before and gone since), or None if not known."""
        key = _gid(client_gid)
        if key not in self._clients:
            self._refresh()
        return self._clients.get(key)

    def _log(self, caller: str) -> None:
        self.calls.append(caller)
        del self.calls[:-100]
        self.node.get_logger().info(self.describe(caller))

    def _on_event(self, msg: Any) -> None:
        from service_msgs.msg import ServiceEventInfo

        if msg.info.event_type != ServiceEventInfo.REQUEST_RECEIVED:
            return
        key = _gid(msg.info.client_gid)
        caller = self.caller_of(key)
        if caller is None:
            self._pending.append((time.monotonic(), key))
        else:
            self._log(caller)

    def _retry(self) -> None:
        self._refresh()  # every 0.1 s: catches clients that call and disappear (ros2 service call)
        now = time.monotonic()
        for _ in range(len(self._pending)):
            t, key = self._pending.popleft()
            caller = self.caller_of(key)
            if caller is not None:
                self._log(caller)
            elif now - t > self.grace_s:
                self._log("<unknown caller>")
            else:
                self._pending.append((t, key))


def audit_parameter_services(node: Node) -> list[CallerLog]:
    """Log the callers of the node's ``set_parameters`` services (``ros2 param set``): a changed value is
    logged by the parameter layer, the caller here."""
    out = []
    for srv in list(node.services):
        if srv.service_name.endswith(("/set_parameters", "/set_parameters_atomically")):
            out.append(CallerLog(node, srv, describe=lambda c, n=srv.service_name: f"{n} called by {c}"))
    return out


def subscribe_checked(node: Node, msg_type: Any, topic: str, callback: Callable[[Any, Any], None], qos: Any,
                      gate: SourceGate) -> Any:
    """``create_subscription`` whose ``callback(msg, info)`` runs only for messages ``gate`` accepts, in
    their order (see :class:`SourceGate`); with ``info`` None (a one-argument callback, EventsExecutor-
    compatible) when the gate accepts any publisher or under topic attribution (:func:`set_attribution`).
    A message-checked subscription is marked (:func:`needs_message_info`)."""
    if gate.any:
        return node.create_subscription(msg_type, topic, lambda msg: callback(msg, None), qos)
    if attribution() == "topic":
        return node.create_subscription(msg_type, topic, lambda msg: gate.submit_unattributed(msg, callback), qos)
    sub = node.create_subscription(msg_type, topic, lambda msg, info: gate.submit(msg, info, callback), qos)
    sub._panel_flutter_checked = True  # type: ignore[attr-defined]
    return sub


def needs_message_info(node: Node) -> bool:
    """The node has a live checked subscription: it needs an executor that passes ``MessageInfo`` (not rclpy's
    EventsExecutor)."""
    return any(getattr(s, "_panel_flutter_checked", False) for s in node.subscriptions)
