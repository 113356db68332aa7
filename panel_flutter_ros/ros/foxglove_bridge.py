"""``foxglove_bridge`` node: serves a running suite to the Foxglove app over the Foxglove WebSocket protocol.

Subscribes (serialized, ``raw=True``) to the suite's topics in its namespace and hands them to
:class:`panel_flutter_ros.bag.foxglove.FoxgloveView`, whose channels go to a ``foxglove-sdk``
WebSocket server: every suite topic unchanged (``ros2msg`` / ``cdr``, as in the bags and as
``ros2 topic echo`` shows them), ``<ns>/foxglove/surface`` (the deflected panel as a
``foxglove.SceneUpdate`` mesh) and ``<ns>/foxglove/monitor`` (JSON summary for plots).

The server binds ``127.0.0.1`` by default (``host``; another address exposes the suite to the
network). Open it in the Foxglove app: *Open connection* -> *Foxglove WebSocket* ->
``ws://localhost:8765``, then import the layout ``config/foxglove/panel_flutter.json``.

Parameters: ``host`` (127.0.0.1), ``port`` (8765; 0 = any free port, printed), ``scene_rate``
[Hz of stamp time] (20), ``surface_subdivisions`` (6), and the panel model (``panel``, ``mesh``,
``structural_damping``: the suite's, e.g. from the same ``--params-file``). The state subscription is
best effort with a short queue: a slow viewer skips states, it never slows the plant.
"""

from __future__ import annotations

import time
from typing import Any

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..bag.foxglove import PASS_THROUGH, FoxgloveView
from ..bag.msgdefs import get_message_class
from ..interfaces import topics
from ..model.factory import PANEL_SETTINGS, model_from_settings
from ..settings import Setting
from .params import declare_params, overrides_list
from .runtime import StartupError, log_startup_error, run_node

__all__ = ["BRIDGE_SETTINGS", "FoxgloveBridge", "main", "serve"]

BRIDGE_SETTINGS: dict[str, Setting] = {
    "host": Setting("127.0.0.1", "address the WebSocket server binds (127.0.0.1: this machine only)",
                    read_only=True),
    "port": Setting(8765, "WebSocket port (0: any free port)", lo=0, hi=65535, read_only=True),
    "scene_rate": Setting(20.0, "surface redraws per second of stamp time", "Hz", lo=0.1, hi=1000.0,
                          read_only=True),
    "surface_subdivisions": Setting(6, "surface sample grid per element edge", lo=1, hi=32, read_only=True),
}


def _qos(topic: topics.Topic) -> QoSProfile:
    if topic.qos == "latched":
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL)
    if topic is topics.STATE:  # a viewer skips states rather than holding the plant's writer back
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=20, reliability=ReliabilityPolicy.BEST_EFFORT)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.RELIABLE)


class _Listener:
    """foxglove ServerListener: a viewer subscribing to a latched topic gets its current message."""

    def __init__(self, bridge: FoxgloveBridge):
        self.bridge = bridge

    def on_subscribe(self, client: Any, channel: Any) -> None:
        try:
            self.bridge.view.replay_latched(channel.topic, time.time_ns())
        except Exception:  # never break the server's thread
            pass

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        return None


class FoxgloveBridge(Node):
    """The suite's Foxglove WebSocket server (see the module docstring)."""

    def __init__(self, namespace: str = "/panel", parameter_overrides: Any = None, **kwargs: Any):
        super().__init__("foxglove_bridge", namespace=namespace,
                         parameter_overrides=overrides_list(parameter_overrides), **kwargs)
        self.server: Any = None
        try:
            self._init()
        except BaseException as exc:
            if isinstance(exc, StartupError):
                log_startup_error(self, exc)
            self._stop_server()
            Node.destroy_node(self)
            raise

    def _init(self) -> None:
        import foxglove

        panel = declare_params(self, PANEL_SETTINGS)
        p = declare_params(self, BRIDGE_SETTINGS)
        model = model_from_settings(panel)
        self.fox_context = foxglove.Context()  # (Node.context is rclpy's)
        self.view = FoxgloveView(model, self.get_namespace(), self.fox_context,
                                 scene_period_s=1.0 / float(p["scene_rate"]), n_sub=int(p["surface_subdivisions"]))
        self.server = foxglove.start_server(name=f"panel_flutter_ros {self.get_namespace()}", host=str(p["host"]),
                                            port=int(p["port"]), context=self.fox_context,
                                            server_listener=_Listener(self))
        self.port = int(self.server.port)
        self.host = str(p["host"])
        self._subs = []
        for t in PASS_THROUGH:
            name = t.resolve(self.get_namespace())
            self._subs.append(self.create_subscription(get_message_class(t.msgtype), name,
                                                       self._callback(name, t.msgtype), _qos(t), raw=True))
        self.get_logger().info(f"Foxglove WebSocket server on ws://{self.host}:{self.port} for the suite in "
                               f"{self.get_namespace()} ({model.config.name}, {model.n_dof} DOFs): "
                               f"{len(PASS_THROUGH)} suite topics, {self.view.surface_topic}, "
                               f"{self.view.monitor_topic}")

    def _callback(self, name: str, msgtype: str):
        view, clock = self.view, self.get_clock()

        def cb(raw: bytes) -> None:
            view.handle(name, msgtype, raw, clock.now().nanoseconds or time.time_ns())
            if view.problems:
                for text in view.problems:
                    self.get_logger().error(text, throttle_duration_sec=10.0)
                view.problems.clear()

        return cb

    def _stop_server(self) -> None:
        if self.server is not None:
            try:
                self.server.stop()
            except Exception:
                pass
            self.server = None

    def destroy_node(self) -> None:
        self._stop_server()
        super().destroy_node()


def serve(namespace: str, params: dict[str, Any], *, use_sim_time: bool = False,
          on_start: Any = None) -> int:
    """``panel-flutter foxglove``: run the bridge in this process until Ctrl-C / SIGTERM (exit code)."""
    import os

    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")  # DDS stays on this machine
    overrides = {**params, **({"use_sim_time": True} if use_sim_time else {})}

    def make() -> FoxgloveBridge:
        node = FoxgloveBridge(namespace=namespace, parameter_overrides=overrides)
        if on_start is not None:
            on_start(f"ws://{node.host}:{node.port}")
        return node

    make.__name__ = "foxglove_bridge"
    return run_node(make, ["panel-flutter foxglove"], description=__doc__)


def main(args: list[str] | None = None) -> int:
    """Console script ``foxglove_bridge`` (``ros2 run panel_flutter_ros foxglove_bridge``)."""
    return run_node(FoxgloveBridge, args, description=__doc__)


if __name__ == "__main__":
    raise SystemExit(main())
