"""``plant_controller``: the plant and the controller in one process, the loop closed in-process (a deployment).

With the controller in a process of its own, the state -> command latency under load was p50
2.4 ms / p99 11 ms: no design then raises this panel's boundary above the open loop's
(docs/control_study.md §11). Two nodes in one process over DDS are no better under load: the
plant's stepping thread and the executor thread that runs the controller compete for the GIL and
the cores, and a stalled process first starves, then bursts (commands late, then stale). Here the
plant's stepping thread calls the controller directly after publishing each state
(:meth:`PlantNode.attach_controller`): every command meets its slot (one state period after its
state, the default design's delay), whatever the load — a stall delays the simulated panel and its
controller alike. Both nodes are the usual ``plant`` and ``controller`` (same parameters, services,
``piezo_command``, ``controller/design``, ``/diagnostics``); ``--ros-args --params-file`` applies
the ``/**/plant`` and ``/**/controller`` sections to each. The plant takes no ``piezo_command``
from the network in this deployment. An output-feedback controller (``feedback: lqg``) gets the
sensor sample the plant published with each state (and the dynamic pressure it last published) in
the same call, instead of the state.

Run: ``ros2 run panel_flutter_ros plant_controller --ros-args --params-file suite.yaml``.
"""

from __future__ import annotations

from rclpy.node import Node

from .controller import ControllerNode
from .plant import PlantNode
from .runtime import run_node

__all__ = ["build", "main"]


def build(namespace: str = "/panel", plant_overrides: object = None, controller_overrides: object = None,
          **kwargs: object) -> list[Node]:
    """The controller and the plant, the loop closed in-process; the plant is stepping on return."""
    controller = ControllerNode(namespace, controller_overrides, subscribe_state=False, **kwargs)
    try:
        plant = PlantNode(namespace, plant_overrides, start=False, **kwargs)
    except BaseException:
        controller.destroy_node()
        raise
    plant.attach_controller(controller.answer)
    plant.start()
    return [controller, plant]


def main(args: list[str] | None = None) -> int:
    """Console script ``plant_controller``."""
    return run_node(build, args, description=__doc__, executor="events")


if __name__ == "__main__":
    raise SystemExit(main())
