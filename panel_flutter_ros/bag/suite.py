"""A suite run from a bag: the states, flight condition, designs and monitor outputs of one namespace.

Reads with :func:`panel_flutter_ros.bag.read_bag` into a
:class:`panel_flutter_ros.monitoring.offline.RecordedRun`, which ``panel-flutter evaluate`` runs
through the monitor pipeline. Older bags are read too: ``dynamic_pressure`` recorded as
unstamped ``std_msgs/Float64`` lambda becomes a flight sample stamped just after the newest state
recorded before it (the rule those monitors used: a lambda applies to the states received after it),
design summaries with the element list under ``actuators`` are accepted, angle topics in degrees
(the suite's recorder before the topics were in radians: ``metadata.yaml`` without
``panel_flutter_ros.angle_unit``) are read as such, and diagnostics names without the
``panel_flutter_ros:`` prefix are recognized. :attr:`RecordedRun.angles` are in degrees.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..interfaces import topics
from ..interfaces.command import STAMP_LABEL_PREFIX, AppliedCommand
from ..interfaces.design import DesignError, DesignSummary
from ..interfaces.flight import FlightSample
from ..interfaces.levels import Level
from ..interfaces.sensors import SensorDescription, SensorDescriptionError, SensorReader
from ..interfaces.state import StateReader, stamp_to_ns
from ..model.panel import PanelModel
from ..monitoring.offline import EvaluationError, RecordedRun
from . import bag_info, read_bag
from .metadata import ANGLE_UNIT_KEY, RECORDER_KEY
from .reader import resolve_bag

__all__ = ["load_run", "pick_namespace", "recorded_angle_unit"]


def _kv(values: Iterable[Any]) -> dict[str, str]:
    return {kv.key: kv.value for kv in values}


def recorded_angle_unit(path: str | Path) -> str:
    """Unit of the bag's angle topics: ``metadata.yaml`` custom_data says; the suite's recorder wrote
    degrees before it recorded the unit; any other recorder (rosbag2, Foxglove) recorded the suite's
    topics as they are now, in radians."""
    try:
        meta = resolve_bag(path)[2] or {}
    except Exception:  # the reading functions report unreadable bags
        return topics.ANGLE_UNIT
    custom = meta.get("custom_data") or {}
    if ANGLE_UNIT_KEY in custom:
        return str(custom[ANGLE_UNIT_KEY])
    return topics.LEGACY_ANGLE_UNIT if RECORDER_KEY in custom else topics.ANGLE_UNIT


def pick_namespace(recorded: Mapping[str, str], namespace: str | None) -> str:
    """The suite namespace of the bag (the only one with a state or sensors topic, or the one asked for)."""
    inputs = sorted(t for t, ty in recorded.items()
                    if ty == topics.STATE.msgtype and (t.endswith("/state") or t.endswith("/sensors")))
    suites = sorted({t.rsplit("/", 1)[0] or "/" for t in inputs})
    if namespace:
        ns = "/" + namespace.strip("/")
        if topics.STATE.resolve(ns) not in recorded and topics.SENSORS.resolve(ns) not in recorded:
            raise EvaluationError(f"the bag has no {topics.STATE.resolve(ns)} (nor {topics.SENSORS.resolve(ns)}); "
                                  f"state and sensors topics in it: {', '.join(inputs) or 'none'}")
        return ns
    if not suites:
        raise EvaluationError(f"the bag has no state or sensors topic ({topics.STATE.msgtype} '<namespace>/state' "
                              f"or '<namespace>/sensors'); topics: {', '.join(sorted(recorded)) or 'none'}")
    if len(suites) > 1:
        raise EvaluationError(f"the bag holds several suites ({', '.join(suites)}): choose one with --namespace")
    return suites[0]


def load_run(path: str | Path, *, namespace: str | None = None, recover: bool = False,
             labels: Sequence[str] | None = None, model: PanelModel | None = None) -> RecordedRun:
    """Read a bag's suite topics (raises the bag errors, or EvaluationError).

    ``model`` converts legacy lambda messages to dynamic pressure (its aero theory); without it the
    default panel's theory is used.
    """
    info = bag_info(path, recover=recover)
    recorded = {t.name: t.msgtype for t in info.topics.values()}
    angle_unit = recorded_angle_unit(path)
    ns = pick_namespace(recorded, namespace)
    names = {k: t.resolve(ns) for k, t in (("state", topics.STATE), ("flight", topics.DYNAMIC_PRESSURE),
                                           ("applied", topics.APPLIED_COMMAND),
                                           ("design", topics.CONTROLLER_DESIGN), ("warning", topics.MONITOR_WARNING),
                                           ("command", topics.PIEZO_COMMAND), ("diag", topics.DIAGNOSTICS),
                                           ("angle", topics.MONITOR_ANGLE), ("angle_model", topics.MONITOR_ANGLE_MODEL),
                                           ("angle_data", topics.MONITOR_ANGLE_DATA),
                                           ("angle_sensors", topics.MONITOR_ANGLE_SENSORS),
                                           ("sensors", topics.SENSORS), ("sensor_layout", topics.SENSOR_LAYOUT))}
    legacy = recorded.get(names["flight"]) == topics.LEGACY_DYNAMIC_PRESSURE_TYPE
    wanted = [t for t in names.values() if t in recorded]
    by_topic = {v: k for k, v in names.items()}
    reader: StateReader | None = StateReader(labels) if labels is not None else None
    T: list[int] = []
    X: list[np.ndarray] = []
    LOG: list[int] = []
    events: list[tuple[int, int, str, Any]] = []
    notes: list[str] = []
    n_state = dup = 0
    TS: list[int] = []
    YS: list[np.ndarray] = []
    LOGS: list[int] = []
    sreader: SensorReader | None = None
    n_sens = sdup = early = 0
    angles: dict[str, tuple[list[int], list[float]]] = {k: ([], []) for k in ("angle", "angle_model", "angle_data",
                                                                               "angle_sensors")}
    warnings: list[dict[str, Any]] = []
    diags: list[dict[str, Any]] = []
    cmd_log: list[int] = []
    cmd_stamp: list[float] = []
    cmd_v: list[np.ndarray] = []
    monitor_fqn = f"{'' if ns == '/' else ns}/monitor"
    aero = None
    c_p: float | None = None
    bad_designs = 0
    for m in read_bag(path, wanted, recover=recover, deserialize=True):
        kind = by_topic[m.topic]
        msg = m.data
        if kind == "state":
            n_state += 1
            if reader is None:
                reader = StateReader(list(msg.name))
            s = reader.parse(msg)
            if s is None:
                continue
            if reader.notice and T:
                events.append((len(T), len(TS), "restart", None))
            if s.duplicate:
                dup += 1
                continue
            T.append(s.t_ns)
            X.append(s.x)
            LOG.append(m.timestamp)
        elif kind == "sensor_layout":
            try:
                desc = SensorDescription.from_json(msg.data)
            except SensorDescriptionError as exc:
                notes.append(f"sensors/layout message ignored: {exc}")
                continue
            if sreader is None or sreader.labels != desc.channel_names:
                sreader = SensorReader(desc)
            events.append((len(T), len(TS), "sensors", desc))
        elif kind == "sensors":
            n_sens += 1
            if sreader is None:
                early += 1
                continue
            ss = sreader.parse(msg)
            if ss is None:
                continue
            if sreader.notice and TS and not T:  # a sensors-only run whose clock restarted
                events.append((len(T), len(TS), "restart", None))
            if ss.duplicate:
                sdup += 1
                continue
            TS.append(ss.t_ns)
            YS.append(ss.y)
            LOGS.append(m.timestamp)
        elif kind == "flight":
            if legacy:
                lam = float(msg.data)
                if not math.isfinite(lam):
                    continue
                if aero is None:
                    from ..model.factory import build_model

                    aero = (model if model is not None else build_model()).aero
                stamp = T[-1] + 1 if T else 0
                events.append((len(T), len(TS), "flight", FlightSample(stamp, float(aero.flight(lam).q))))
            else:
                q = float(msg.fluid_pressure)
                if math.isfinite(q) and q >= 0:
                    events.append((len(T), len(TS), "flight", FlightSample(stamp_to_ns(msg.header.stamp), q)))
        elif kind == "applied":
            if c_p is None:
                from ..control.actuators import piezo_coefficient
                from ..model.factory import build_model

                c_p = piezo_coefficient((model if model is not None else build_model()).config)
            e = np.asarray(msg.effort, dtype=float)
            if np.all(np.isfinite(e)):
                events.append((len(T), len(TS), "applied", AppliedCommand(stamp_to_ns(msg.header.stamp), e / c_p)))
        elif kind == "design":
            try:
                d = DesignSummary.from_json(msg.data)
            except DesignError as exc:
                bad_designs += 1
                notes.append(f"controller/design message ignored: {exc}")
                continue
            events.append((len(T), len(TS), "design", d))
        elif kind in angles:
            angles[kind][0].append(m.timestamp)
            angles[kind][1].append(topics.angle_to_degrees(float(msg.data), angle_unit))
        elif kind == "warning":
            warnings.append({"log_ns": m.timestamp, "level": int(Level.of(msg.level)), "message": msg.message,
                             "values": _kv(msg.values)})
        elif kind == "diag":
            stamp = stamp_to_ns(msg.header.stamp)
            for st in msg.status:
                node, part = topics.split_status_name(st.name)
                if node == monitor_fqn:
                    name = part or "node"
                    diags.append({"log_ns": m.timestamp, "stamp_ns": stamp, "name": name,
                                  "level": int(Level.of(st.level)), "message": st.message, "values": _kv(st.values)})
        elif kind == "command":
            stamp = math.nan
            for d in msg.layout.dim:
                if d.label.startswith(STAMP_LABEL_PREFIX):
                    try:
                        stamp = int(d.label[len(STAMP_LABEL_PREFIX):]) * 1e-9
                    except ValueError:
                        pass
            cmd_log.append(m.timestamp)
            cmd_stamp.append(stamp)
            cmd_v.append(np.asarray(msg.data, dtype=float))
    if n_state == 0 and n_sens == 0:
        raise EvaluationError(f"neither {names['state']} nor {names['sensors']} has messages")
    if not T and not TS:
        rejected = {**(reader.rejected_by_kind if reader else {}), **(sreader.rejected_by_kind if sreader else {})}
        why = f"{early} sensor samples before any sensors/layout description; " if early else ""
        raise EvaluationError(f"no usable state in {names['state']} and no usable sensor sample in "
                              f"{names['sensors']} ({why}rejected: {rejected})")
    if early:
        notes.append(f"{early} sensor samples recorded before the sensors/layout description: not used")
    if legacy:
        notes.append("dynamic_pressure recorded as unstamped lambda (std_msgs/Float64, bags before the stamped "
                     "flight condition): each value applies from the state recorded after it")
    width = max((len(v) for v in cmd_v), default=0)
    V = np.full((len(cmd_v), width), np.nan)
    for i, v in enumerate(cmd_v):
        V[i, : len(v)] = v
    width = len(YS[0]) if YS else 0
    return RecordedRun(
        path=Path(path), namespace=ns, labels=list(reader.labels) if reader is not None else [],
        t_ns=np.asarray(T, np.int64), X=np.asarray(X) if X else np.zeros((0, 0)),
        log_ns=np.asarray(LOG, np.int64), events=events, state_messages=n_state, duplicates=dup,
        rejected=dict(reader.rejected_by_kind) if reader is not None else {},
        angles={k: (np.asarray(a, np.int64), np.asarray(b, float)) for k, (a, b) in angles.items()},
        warnings=warnings, diagnostics=diags, commands=(np.asarray(cmd_log, np.int64), np.asarray(cmd_stamp, float), V),
        topics=recorded, flight_legacy=legacy, notes=notes, sensor_t_ns=np.asarray(TS, np.int64),
        sensor_y=np.asarray(YS).reshape(len(YS), width), sensor_log_ns=np.asarray(LOGS, np.int64),
        sensor_messages=n_sens, sensor_duplicates=sdup,
        sensor_rejected=dict(sreader.rejected_by_kind) if sreader is not None else {})
