"""Every topic of the suite: name, ROS message type, QoS kind and meaning — one definition.

Names are relative to the suite namespace (``/panel`` by default) unless absolute. The ROS
layer (:mod:`panel_flutter_ros.ros`) creates publishers and subscriptions from these, the
recorder records :data:`SUITE_TOPICS`, and the offline tools (``evaluate``, bag readers)
look the recorded topics up by the same names.

Units follow REP-103: SI, angles on topics in radians (``monitor/angle*``). Degrees appear only
where a person reads them: diagnostics key/values named ``*_deg``, warning texts, and the monitor's
threshold parameters (``warn_angle`` etc., documented as degrees).

Diagnostics status names (:func:`status_name`) are ``panel_flutter_ros: <node>`` with the node's
fully qualified name (``panel_flutter_ros: /panel/plant``), and ``panel_flutter_ros: <node>: <part>``
for a node's further statuses (``panel_flutter_ros: /panel/monitor: model estimator``); the
``hardware_id`` names the simulated panel of the suite (:func:`hardware_id`: ``/panel/ss_square``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Topic:
    """A suite topic. ``qos``: ``stream`` (reliable, deep queue), ``latched`` (transient local,
    last message for late joiners), ``diagnostics`` or ``clock``."""

    name: str
    msgtype: str
    qos: str
    description: str

    def resolve(self, namespace: str) -> str:
        """Absolute name in ``namespace`` (``'/panel'`` + ``'state'`` -> ``'/panel/state'``)."""
        if self.name.startswith("/"):
            return self.name
        ns = "/" + namespace.strip("/")
        return f"{ns.rstrip('/')}/{self.name}"


STATE = Topic("state", "sensor_msgs/msg/JointState", "stream",
              "nodal state: name = DOF labels (n12.w ...), position W, velocity W', stamp = sim time")
DYNAMIC_PRESSURE = Topic("dynamic_pressure", "sensor_msgs/msg/FluidPressure", "stream",
                         "flight condition: fluid_pressure = dynamic pressure q [Pa], stamped with the sim "
                         "time of the first state it applies to (zero-order hold until the next)")
LAMBDA = Topic("lambda", "std_msgs/msg/Float64", "stream",
               "non-dimensional dynamic-pressure parameter (lambda or lambda_1) for dashboards; unstamped")
APPLIED_COMMAND = Topic("applied_command", "sensor_msgs/msg/JointState", "stream",
                        "what the plant applied: name = patch labels, effort = bending moment per unit length "
                        "c_p V [N] over the state period starting at the stamp (0: no, stale or disabled command)")
PIEZO_COMMAND = Topic("piezo_command", "std_msgs/msg/Float64MultiArray", "stream",
                      "patch voltages [V]; layout labels per interfaces.command")
CONTROLLER_DESIGN = Topic("controller/design", "std_msgs/msg/String", "latched",
                          "JSON DesignSummary of the active controller design (interfaces.design)")
MONITOR_ANGLE = Topic("monitor/angle", "std_msgs/msg/Float64", "stream",
                      "orientation angle of the selected estimator [rad]")
MONITOR_ANGLE_MODEL = Topic("monitor/angle_model", "std_msgs/msg/Float64", "stream",
                            "orientation angle of the model estimator [rad]")
MONITOR_ANGLE_DATA = Topic("monitor/angle_data", "std_msgs/msg/Float64", "stream",
                           "orientation angle of the data estimator [rad]")
SENSORS = Topic("sensors", "sensor_msgs/msg/JointState", "stream",
                "sensor channels (interfaces.sensors): name = channel names, position = values [SI: m/s^2, m/s, m, "
                "m/m by kind], one message per sample, stamp = the sim time of the state it was taken at")
SENSOR_LAYOUT = Topic("sensors/layout", "std_msgs/msg/String", "latched",
                      "JSON SensorDescription of the sensor channels: layout, units, rate, noise, anti-alias filter")
MONITOR_ANGLE_SENSORS = Topic("monitor/angle_sensors", "std_msgs/msg/Float64", "stream",
                              "orientation angle of the sensors (output-only) estimator [rad]")
MONITOR_WARNING = Topic("monitor/warning", "diagnostic_msgs/msg/DiagnosticStatus", "latched",
                        "combined flutter warning level with the reason, on every change")
DIAGNOSTICS = Topic("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", "diagnostics",
                    "status of every node (REP-107 style)")
CLOCK = Topic("/clock", "rosgraph_msgs/msg/Clock", "clock",
              "simulation time published by the plant when its stamps are sim time (the launch file remaps it to "
              "<namespace>/clock: one clock per suite)")

#: angle topic of each estimator
ANGLE_TOPICS = {"model": MONITOR_ANGLE_MODEL, "data": MONITOR_ANGLE_DATA, "sensors": MONITOR_ANGLE_SENSORS}

#: what the recorder records by default
SUITE_TOPICS: tuple[Topic, ...] = (STATE, DYNAMIC_PRESSURE, LAMBDA, APPLIED_COMMAND, PIEZO_COMMAND, CONTROLLER_DESIGN,
                                   MONITOR_ANGLE,
                                   MONITOR_ANGLE_MODEL, MONITOR_ANGLE_DATA, MONITOR_WARNING, DIAGNOSTICS,
                                   SENSORS, SENSOR_LAYOUT, MONITOR_ANGLE_SENSORS)

#: bags recorded before the stamped flight condition: ``dynamic_pressure`` was std_msgs/Float64 lambda
LEGACY_DYNAMIC_PRESSURE_TYPE = "std_msgs/msg/Float64"

#: unit of the angle topics (``monitor/angle*``); bags record it in ``metadata.yaml`` custom_data
ANGLE_UNIT = "rad"
#: bags of the suite's recorder made before the angle topics were in radians carried degrees
LEGACY_ANGLE_UNIT = "deg"


def angle_to_degrees(value: float, unit: str = ANGLE_UNIT) -> float:
    """An angle-topic value in ``unit`` (``rad`` or ``deg``) in degrees (for people and the offline tools)."""
    if unit == "rad":
        return math.degrees(value)
    if unit == "deg":
        return float(value)
    raise ValueError(f"angle unit must be rad or deg, got {unit!r}")


# ----------------------------------------------------------------------------------- diagnostics names
PACKAGE = "panel_flutter_ros"
_STATUS_PREFIX = f"{PACKAGE}: "


def status_name(node_fqn: str, part: str | None = None) -> str:
    """Diagnostics status name of a node (its fully qualified name) or of one ``part`` of it."""
    base = f"{_STATUS_PREFIX}{node_fqn}"
    return base if not part else f"{base}: {part}"


def split_status_name(name: str) -> tuple[str, str]:
    """``(node fully qualified name, part)`` of a status name (``part`` '' for the node's own status).

    Also reads the names of older recordings (``/panel/monitor: model estimator``, no package prefix).
    """
    if name.startswith(_STATUS_PREFIX):
        name = name[len(_STATUS_PREFIX):]
    node, _, part = name.partition(": ")
    return node, part


def hardware_id(namespace: str, panel_name: str) -> str:
    """``hardware_id`` of every status of a suite: the simulated panel ``panel_name`` in ``namespace``."""
    ns = "/" + namespace.strip("/")
    return f"{ns.rstrip('/')}/{panel_name}"


def panel_frame(namespace: str) -> str:
    """Default ``frame_id`` of a suite's panel: its namespace without slashes at the ends (``/panel`` -> ``panel``;
    ``/`` -> ``panel``). The frame is the finite-element model's: x along the flow, y across it, z the
    panel normal with w positive (right-handed, REP-103), metres."""
    return namespace.strip("/") or "panel"
