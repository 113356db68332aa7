"""The suite seen in Foxglove: its ROS topics as they are, plus a 3D panel surface and a monitor summary.

One ROS-free core (:class:`FoxgloveView`) turns the suite's serialized messages into Foxglove
channels of a ``foxglove.Context``; a sink attached to that context decides where they go — the
live WebSocket server of ``panel-flutter foxglove`` (:mod:`panel_flutter_ros.ros.foxglove_bridge`)
or an MCAP file (:func:`convert_bag`, for recorded bags). So a live suite and a recorded run open
the same way in the Foxglove app, with the same layout (``config/foxglove/panel_flutter.json``):

* every suite topic (``<ns>/state``, ``monitor/angle*``, ``monitor/warning``, ``piezo_command``,
  ``controller/design``, ``dynamic_pressure``, ``lambda``, ``/diagnostics``) unchanged: schema
  encoding ``ros2msg`` with the full concatenated definition and message encoding ``cdr`` — exactly
  what the suite's bags hold, and what ``ros2 topic echo`` prints;
* ``<ns>/foxglove/surface`` (``foxglove.SceneUpdate``, protobuf): the panel surface as a triangle
  mesh in the panel frame, deflected by the current state — ``w`` evaluated from the element shape
  functions on an ``n_sub``-refined grid of every element (:func:`~panel_flutter_ros.model.trimesh.surface_sampling`),
  drawn exaggerated so that the largest recent ``|w|`` shows as 10 % of the panel length, coloured
  by ``|w|`` (blue 0 to red at that peak), with a text giving the true peak and the exaggeration;
* ``<ns>/foxglove/monitor`` (JSON, schema :data:`MONITOR_SCHEMA`): one flat record per monitor angle
  update for plots — angles in degrees, lambda, each estimator's boundary, margin and lead time
  (from the monitor's ``/diagnostics``, about once a second), the warning level, patch voltages,
  ``max |w|``.

``null`` in the JSON means unknown (NaN) or unbounded (inf), as JSON has neither.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..interfaces import topics
from ..interfaces.levels import Level
from ..interfaces.state import stamp_to_ns
from ..model.panel import PanelModel
from ..model.trimesh import surface_sampling
from .msgdefs import get_message_definition
from .reader import make_deserializer

__all__ = ["MONITOR_SCHEMA", "MONITOR_TOPIC", "PASS_THROUGH", "SURFACE_TOPIC", "FoxgloveView", "SurfaceView",
           "convert_bag", "foxglove_available", "ros2msg_schema"]

SURFACE_TOPIC = "foxglove/surface"  # relative to the suite namespace
MONITOR_TOPIC = "foxglove/monitor"
#: suite topics forwarded unchanged (the clock is not data)
PASS_THROUGH: tuple[topics.Topic, ...] = topics.SUITE_TOPICS
#: displayed peak deflection as a fraction of the panel's largest extent
DISPLAY_FRACTION = 0.1
#: per-scene decay of the running |w| peak that sets the exaggeration (~5 s at 20 scenes/s)
PEAK_DECAY = 0.99

_NUMBER = {"type": ["number", "null"]}
MONITOR_SCHEMA: dict[str, Any] = {
    "title": "panel_flutter_ros.FlutterMonitor",
    "description": "Flutter monitor summary of one panel_flutter_ros suite (SI; angles in degrees for people)",
    "type": "object",
    "properties": {
        "timestamp": {"type": "object", "title": "time",
                      "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}},
        "angle_deg": {**_NUMBER, "description": "orientation angle of the selected estimator (monitor/angle)"},
        "angle_model_deg": _NUMBER, "angle_data_deg": _NUMBER,
        "lambda": {**_NUMBER, "description": "non-dimensional dynamic pressure"},
        "lambda_cr_model": _NUMBER, "margin_percent_model": _NUMBER, "lead_time_model_s": _NUMBER,
        "lambda_cr_data": _NUMBER, "margin_percent_data": _NUMBER, "lead_time_data_s": _NUMBER,
        "level": {"type": ["integer", "null"], "description": "0 OK, 1 WARN, 2 ERROR, 3 STALE (monitor/warning)"},
        "level_name": {"type": "string"}, "reason": {"type": "string"},
        "patch_voltages_v": {"type": "array", "items": {"type": "number"}},
        "max_abs_voltage_v": _NUMBER, "max_abs_w_m": _NUMBER,
        "controller_enabled": {"type": ["boolean", "null"]}, "loop": {"type": "string"},
    },
}


def foxglove_available() -> str | None:
    """None if ``foxglove-sdk`` imports, else the one-line reason (how to get it)."""
    try:
        import foxglove  # noqa: F401
    except ImportError as exc:
        return f"foxglove-sdk is not installed ({exc}): pip install foxglove-sdk (or '.[foxglove]')"
    return None


def ros2msg_schema(msgtype: str, definition: str = "") -> Any:
    """``foxglove.Schema`` of a ROS message type as the suite's bags store it (``ros2msg``, full text)."""
    import foxglove

    text = definition or get_message_definition(msgtype).text
    return foxglove.Schema(name=msgtype, encoding="ros2msg", data=text.encode("utf-8"))


def _num(v: float | None) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


def _parse(text: str | None) -> float | None:
    try:
        return _num(float(text)) if text not in (None, "", "n/a") else None
    except ValueError:
        return None


def _colour(t: np.ndarray) -> np.ndarray:
    """Blue (0) -> green -> red (1) for ``t`` in [0, 1]: (n, 3) rgb."""
    t = np.clip(t, 0.0, 1.0)
    return np.column_stack([np.clip(2 * t - 0.5, 0, 1), 1.0 - np.abs(2 * t - 1.0), np.clip(1.5 - 2 * t, 0, 1)])


class SurfaceView:
    """The deflected panel as a ``foxglove.SceneUpdate`` (see the module docstring)."""

    def __init__(self, model: PanelModel, frame_id: str, n_sub: int = 6):
        s = surface_sampling(model.assembler, n_sub)
        self.S = s.free_dof_matrix(model.free)
        self.x, self.y, self.triangles = s.x, s.y, s.triangles
        self.frame_id = frame_id
        self.n_dof = model.n_dof
        self.extent = float(max(np.ptp(s.x), np.ptp(s.y)))
        self.peak = 0.0
        self._indices = [int(i) for i in s.triangles.ravel()]
        self.name = model.config.name

    def w(self, W: np.ndarray) -> np.ndarray:
        """Deflection [m] at the sample points of the free-DOF displacement ``W``."""
        return self.S @ np.asarray(W, dtype=float)[: self.n_dof]

    def scene(self, stamp_ns: int, W: np.ndarray) -> tuple[Any, float]:
        """(SceneUpdate of the panel at ``stamp_ns``, max |w| [m])."""
        from foxglove.messages import (
            Color,
            Point3,
            Pose,
            Quaternion,
            SceneEntity,
            SceneUpdate,
            TextPrimitive,
            Timestamp,
            TriangleListPrimitive,
            Vector3,
        )

        w = self.w(W)
        wmax = float(np.max(np.abs(w))) if w.size else 0.0
        self.peak = max(wmax, PEAK_DECAY * self.peak)
        ref = self.peak if self.peak > 0 else 1.0
        scale = DISPLAY_FRACTION * self.extent / ref
        rgb = _colour(np.abs(w) / ref)
        points = [Point3(x=float(a), y=float(b), z=float(c)) for a, b, c in zip(self.x, self.y, scale * w, strict=True)]
        colors = [Color(r=float(r), g=float(g), b=float(b), a=1.0) for r, g, b in rgb]
        identity = Pose(position=Vector3(x=0.0, y=0.0, z=0.0), orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))
        label = Pose(position=Vector3(x=float(self.x.mean()), y=float(self.y.min()) - 0.1 * self.extent,
                                      z=0.0), orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))
        sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
        entity = SceneEntity(
            timestamp=Timestamp(sec=sec, nsec=nsec), frame_id=self.frame_id, id="panel_surface",
            frame_locked=True,
            triangles=[TriangleListPrimitive(pose=identity, points=points, colors=colors, indices=self._indices)],
            texts=[TextPrimitive(pose=label, billboard=True, font_size=14.0, scale_invariant=True,
                                 color=Color(r=1.0, g=1.0, b=1.0, a=1.0),
                                 text=f"{self.name}: max |w| = {wmax * 1e6:.3g} um (shown x{scale:.3g})")],
        )
        return SceneUpdate(entities=[entity]), wmax


@dataclass
class _Latest:
    """The newest values the monitor summary is made of."""

    angle: float | None = None
    angle_model: float | None = None
    angle_data: float | None = None
    lam: float | None = None
    level: int | None = None
    level_name: str = "none"
    reason: str = ""
    voltages: tuple[float, ...] = ()
    max_abs_w: float | None = None
    enabled: bool | None = None
    loop: str = ""
    model: dict[str, float | None] | None = None
    data: dict[str, float | None] | None = None


class FoxgloveView:
    """Feed the suite's serialized messages (:meth:`handle`); the channels in ``context`` get the view.

    ``model`` the panel the suite simulates (its DOF labels must be those of ``state``);
    ``namespace`` the suite's; ``frame_id`` of the surface (default: the namespace, as the plant's);
    ``scene_period_s`` the surface is redrawn at most this often in stamp time; ``definitions``
    ``{topic: definition text}`` to serve (e.g. a bag's), else this installation's definitions.
    """

    def __init__(self, model: PanelModel, namespace: str = "/panel", context: Any = None, *,
                 frame_id: str | None = None, scene_period_s: float = 0.05, n_sub: int = 6,
                 definitions: dict[str, str] | None = None, angle_unit: str = topics.ANGLE_UNIT):
        import foxglove
        from foxglove.channels import SceneUpdateChannel

        self.ns = "/" + namespace.strip("/")
        self.model = model
        self.labels = list(model.labels)
        self.context = context
        self.surface = SurfaceView(model, frame_id or topics.panel_frame(self.ns), n_sub)
        self.scene_period_ns = int(scene_period_s * 1e9)
        self.angle_unit = angle_unit
        self.names = {t.resolve(self.ns): t for t in PASS_THROUGH}
        self._definitions = dict(definitions or {})
        self._channels: dict[str, Any] = {}
        kw = {"context": context} if context is not None else {}
        self.surface_topic = f"{self.ns.rstrip('/')}/{SURFACE_TOPIC}"
        self.monitor_topic = f"{self.ns.rstrip('/')}/{MONITOR_TOPIC}"
        self.surface_channel = SceneUpdateChannel(self.surface_topic, **kw)
        self.monitor_channel = foxglove.Channel(self.monitor_topic, schema=MONITOR_SCHEMA, message_encoding="json",
                                                **kw)
        self._decoders: dict[str, Callable[[bytes], Any]] = {}
        self._latest = _Latest()
        self._last_scene_ns: int | None = None
        self._pending_state: bytes | None = None
        self._latched: dict[str, bytes] = {}  # last message of each latched topic (for new subscribers)
        self.scenes = 0
        self.summaries = 0
        self.problems: list[str] = []
        self._monitor_fqn = f"{self.ns.rstrip('/')}/monitor"

    # ..................................................................... channels
    def channel(self, topic: str, msgtype: str) -> Any:
        """The pass-through channel of ``topic`` (created at its first message)."""
        ch = self._channels.get(topic)
        if ch is None:
            import foxglove

            kw = {"context": self.context} if self.context is not None else {}
            ch = foxglove.Channel(topic, schema=ros2msg_schema(msgtype, self._definitions.get(topic, "")),
                                  message_encoding="cdr", **kw)
            self._channels[topic] = ch
        return ch

    def _decode(self, topic: str, msgtype: str, raw: bytes) -> Any:
        dec = self._decoders.get(topic)
        if dec is None:
            dec = self._decoders[topic] = make_deserializer(msgtype, self._definitions.get(topic, ""))
        return dec(raw)

    # ..................................................................... input
    def handle(self, topic: str, msgtype: str, raw: bytes, log_ns: int) -> None:
        """One serialized suite message received (live) or recorded (bag) at ``log_ns``."""
        t = self.names.get(topic)
        if t is None:
            return
        ch = self.channel(topic, msgtype)
        ch.log(bytes(raw), log_time=int(log_ns))
        if t.qos == "latched":
            self._latched[topic] = bytes(raw)
        try:
            self._use(t, topic, msgtype, raw, log_ns)
        except Exception as exc:  # a message the view cannot use never stops the pass-through
            if len(self.problems) < 100:
                self.problems.append(f"{topic}: {type(exc).__name__}: {exc}")

    def replay_latched(self, topic: str, log_ns: int) -> bool:
        """Log the last message of a latched topic again (a viewer that subscribes later gets the current
        warning and design, as a transient-local ROS subscriber would). False if it has none."""
        raw = self._latched.get(topic)
        if raw is None:
            return False
        self._channels[topic].log(raw, log_time=int(log_ns))
        return True

    def _use(self, t: topics.Topic, topic: str, msgtype: str, raw: bytes, log_ns: int) -> None:
        L = self._latest
        if t is topics.STATE:
            self._pending_state = raw
            stamp = _stamp_of_state(raw)
            if stamp is None or self._last_scene_ns is None or stamp - self._last_scene_ns >= self.scene_period_ns \
                    or stamp < self._last_scene_ns:
                self._draw(topic, msgtype, log_ns)
        elif t in (topics.MONITOR_ANGLE, topics.MONITOR_ANGLE_MODEL, topics.MONITOR_ANGLE_DATA):
            deg = _num(topics.angle_to_degrees(float(self._decode(topic, msgtype, raw).data), self.angle_unit))
            if t is topics.MONITOR_ANGLE:
                L.angle = deg
                self._summary(log_ns)  # one record per selected-angle update
            elif t is topics.MONITOR_ANGLE_MODEL:
                L.angle_model = deg
            else:
                L.angle_data = deg
        elif t is topics.LAMBDA:
            L.lam = _num(float(self._decode(topic, msgtype, raw).data))
        elif t is topics.PIEZO_COMMAND:
            L.voltages = tuple(float(v) for v in self._decode(topic, msgtype, raw).data)
        elif t is topics.MONITOR_WARNING:
            m = self._decode(topic, msgtype, raw)
            lv = m.level
            L.level = int(lv[0] if isinstance(lv, (bytes, bytearray)) else lv)
            L.level_name = Level.of(L.level).name
            L.reason = str(m.message)
            self._summary(log_ns)
        elif t is topics.CONTROLLER_DESIGN:
            d = json.loads(self._decode(topic, msgtype, raw).data)
            L.enabled = bool(d.get("enabled")) if isinstance(d, dict) else None
        elif t is topics.DIAGNOSTICS:
            for st in self._decode(topic, msgtype, raw).status:
                node, part = topics.split_status_name(str(st.name))
                if node != self._monitor_fqn:
                    continue
                kv = {str(k.key): str(k.value) for k in st.values}
                if part in ("model estimator", "data estimator") and "lambda_cr" in kv:
                    values = {k: _parse(kv.get(k)) for k in ("lambda_cr", "margin_percent", "lead_time_s")}
                    if part.startswith("model"):
                        L.model = values
                    else:
                        L.data = values
                elif part == "" and "controller" in kv:
                    L.loop = kv["controller"]

    def _draw(self, topic: str, msgtype: str, log_ns: int) -> None:
        raw, self._pending_state = self._pending_state, None
        if raw is None:
            return
        msg = self._decode(topic, msgtype, raw)
        names = list(msg.name)
        if names != self.labels:
            problem = (f"{topic}: DOF names do not match the panel model ({len(names)} vs {len(self.labels)} "
                       "DOFs): start the bridge with the suite's panel and mesh")
            if problem not in self.problems:
                self.problems.append(problem)
            return
        stamp = stamp_to_ns(msg.header.stamp)
        scene, wmax = self.surface.scene(stamp, np.asarray(msg.position, dtype=float))
        self.surface_channel.log(scene, log_time=int(log_ns))
        self._latest.max_abs_w = wmax
        self._last_scene_ns = stamp
        self._stamp_ns = stamp
        self.scenes += 1

    def _summary(self, log_ns: int) -> None:
        L = self._latest
        stamp = getattr(self, "_stamp_ns", log_ns)
        sec, nsec = divmod(int(stamp), 1_000_000_000)
        model, data = L.model or {}, L.data or {}
        record = {
            "timestamp": {"sec": sec, "nsec": nsec},
            "angle_deg": L.angle, "angle_model_deg": L.angle_model, "angle_data_deg": L.angle_data,
            "lambda": L.lam,
            "lambda_cr_model": model.get("lambda_cr"), "margin_percent_model": model.get("margin_percent"),
            "lead_time_model_s": model.get("lead_time_s"),
            "lambda_cr_data": data.get("lambda_cr"), "margin_percent_data": data.get("margin_percent"),
            "lead_time_data_s": data.get("lead_time_s"),
            "level": L.level, "level_name": L.level_name, "reason": L.reason,
            "patch_voltages_v": list(L.voltages),
            "max_abs_voltage_v": max((abs(v) for v in L.voltages), default=None),
            "max_abs_w_m": L.max_abs_w, "controller_enabled": L.enabled, "loop": L.loop,
        }
        self.monitor_channel.log(json.dumps(record, allow_nan=False).encode("utf-8"), log_time=int(log_ns))
        self.summaries += 1


def _stamp_of_state(raw: bytes) -> int | None:
    """``header.stamp`` [ns] of a CDR JointState without deserializing it (little-endian CDR: the
    4-byte encapsulation header, then sec (int32) and nanosec (uint32))."""
    b = bytes(raw[:12])
    if len(b) < 12 or b[1] not in (0x01, 0x03):  # CDR_LE / PL_CDR_LE
        return None
    sec = int.from_bytes(b[4:8], "little", signed=True)
    nsec = int.from_bytes(b[8:12], "little")
    return sec * 1_000_000_000 + nsec


def convert_bag(bag: str | Path, out: str | Path, *, model: PanelModel | None = None, namespace: str | None = None,
                recover: bool = False, scene_period_s: float = 0.05) -> dict[str, Any]:
    """Write ``out`` (one MCAP file): the bag's suite topics unchanged plus the Foxglove view's channels.

    Opens in the Foxglove app with the same layout as the live bridge. Returns counts.
    """
    import foxglove

    from . import bag_info, read_bag
    from .suite import pick_namespace, recorded_angle_unit

    info = bag_info(bag, recover=recover)
    recorded = {t.name: t.msgtype for t in info.topics.values()}
    ns = pick_namespace(recorded, namespace)
    if model is None:
        from ..model.factory import build_model

        model = build_model()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    ctx = foxglove.Context()
    writer = foxglove.open_mcap(str(out), allow_overwrite=True, context=ctx)
    view = FoxgloveView(model, ns, ctx, scene_period_s=scene_period_s,
                        definitions={t.name: t.definition for t in info.topics.values() if t.definition},
                        angle_unit=recorded_angle_unit(bag))
    wanted = [n for n in view.names if n in recorded]
    n = 0
    try:
        for m in read_bag(bag, wanted, recover=recover):
            view.handle(m.topic, m.msgtype, m.data, m.timestamp)
            n += 1
    finally:
        writer.close()
    return {"path": str(out), "namespace": ns, "messages": n, "scenes": view.scenes, "summaries": view.summaries,
            "problems": list(view.problems)}

