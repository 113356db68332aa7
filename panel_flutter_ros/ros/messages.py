"""Conversions between the ROS messages of the suite and the ROS-free interfaces."""

from __future__ import annotations

import array
from collections.abc import Sequence

import numpy as np
from builtin_interfaces.msg import Time as TimeMsg
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension, String

from ..interfaces.command import AppliedCommand, PiezoCommand
from ..interfaces.design import DesignSummary
from ..interfaces.flight import FlightSample
from ..interfaces.sensors import SensorDescription
from ..interfaces.state import stamp_to_ns

__all__ = ["AppliedMessage", "NonFiniteError", "SensorMessage", "StateMessage", "applied_from_msg", "command_from_msg",
           "command_msg", "design_from_msg", "design_msg", "flight_from_msg", "flight_msg", "float_msg", "ns_to_stamp",
           "sensor_description_from_msg", "sensor_description_msg", "stamp_to_ns"]


class NonFiniteError(ValueError):
    """A message would carry NaN or inf: it is not built (the last guard before every numeric publication)."""


def _finite(values: np.ndarray, what: str) -> np.ndarray:
    a = np.ascontiguousarray(values, dtype=np.float64)
    if not np.all(np.isfinite(a)):
        raise NonFiniteError(f"{what}: {int(np.count_nonzero(~np.isfinite(a)))} non-finite value(s); not published")
    return a


def ns_to_stamp(ns: int, msg: TimeMsg | None = None) -> TimeMsg:
    """Integer nanoseconds (>= 0) -> builtin_interfaces/Time (reusing ``msg`` if given)."""
    msg = TimeMsg() if msg is None else msg
    sec, nsec = divmod(int(ns), 1_000_000_000)
    msg.sec, msg.nanosec = sec, nsec
    return msg


def _as_double_array(a: np.ndarray, what: str) -> array.array:
    return array.array("d", _finite(a, what).tobytes())


class StateMessage:
    """Builds the ``state`` JointState (names set once, the message object reused; :meth:`fill` returns it)."""

    def __init__(self, labels: Sequence[str], frame_id: str = ""):
        self.labels = list(labels)
        self.msg = JointState()
        self.msg.name = self.labels
        self.msg.header.frame_id = frame_id

    def fill(self, t_ns: int, W: np.ndarray, Wd: np.ndarray) -> JointState:
        """The state message; raises NonFiniteError (the message keeps its previous content)."""
        position, velocity = _as_double_array(W, "state position"), _as_double_array(Wd, "state velocity")
        ns_to_stamp(t_ns, self.msg.header.stamp)
        self.msg.position = position
        self.msg.velocity = velocity
        return self.msg


class SensorMessage:
    """Builds the ``sensors`` JointState (channel names set once, ``position`` the values [SI], ``velocity``
    and ``effort`` empty; the message object reused)."""

    def __init__(self, channel_names: Sequence[str], frame_id: str = ""):
        self.msg = JointState()
        self.msg.name = list(channel_names)
        self.msg.header.frame_id = frame_id

    def fill(self, t_ns: int, y: np.ndarray) -> JointState:
        """The sample message; raises NonFiniteError (the message keeps its previous content)."""
        position = _as_double_array(y, "sensor sample")
        ns_to_stamp(t_ns, self.msg.header.stamp)
        self.msg.position = position
        return self.msg


def sensor_description_msg(desc: SensorDescription) -> String:
    return String(data=desc.to_json())


def sensor_description_from_msg(msg: String) -> SensorDescription:
    """Raises :class:`~panel_flutter_ros.interfaces.sensors.SensorDescriptionError` with the reason."""
    return SensorDescription.from_json(msg.data)


def command_msg(cmd: PiezoCommand, msg: Float64MultiArray | None = None) -> Float64MultiArray:
    msg = Float64MultiArray() if msg is None else msg
    msg.layout.dim = [MultiArrayDimension(label=d.label, size=d.size, stride=d.stride) for d in cmd.dims()]
    msg.layout.data_offset = 0
    msg.data = _as_double_array(np.asarray(cmd.voltages, dtype=np.float64).ravel(), "piezo command")
    return msg


def command_from_msg(msg: Float64MultiArray, n_patches: int) -> PiezoCommand:
    """Raises :class:`~panel_flutter_ros.interfaces.command.CommandError` with the reason."""
    return PiezoCommand.decode(msg.data, msg.layout.dim, n_patches)


def float_msg(value: float, what: str = "value") -> Float64:
    """std_msgs/Float64 of a finite value; raises NonFiniteError."""
    return Float64(data=float(_finite(np.asarray([value]), what)[0]))


class AppliedMessage:
    """Builds ``applied_command`` (JointState: patch labels, effort = c_p V [N]); reused like StateMessage."""

    def __init__(self, patch_labels: Sequence[str], c_p: float, frame_id: str = ""):
        self.c_p = float(c_p)
        self.msg = JointState()
        self.msg.name = list(patch_labels)
        self.msg.header.frame_id = frame_id

    def fill(self, sample: AppliedCommand) -> JointState:
        ns_to_stamp(sample.stamp_ns, self.msg.header.stamp)
        self.msg.effort = _as_double_array(self.c_p * np.asarray(sample.voltages, dtype=np.float64), "applied command")
        return self.msg


def applied_from_msg(msg: JointState, c_p: float) -> AppliedCommand | None:
    """The applied voltages of an ``applied_command`` message (None if not finite)."""
    e = np.asarray(msg.effort, dtype=float)
    if not np.all(np.isfinite(e)) or c_p == 0:
        return None
    return AppliedCommand(stamp_to_ns(msg.header.stamp), e / c_p)


def flight_msg(sample: FlightSample, frame_id: str = "") -> FluidPressure:
    msg = FluidPressure(fluid_pressure=float(_finite(np.asarray([sample.q_pa]), "dynamic pressure")[0]),
                        variance=0.0)
    ns_to_stamp(sample.stamp_ns, msg.header.stamp)
    msg.header.frame_id = frame_id
    return msg


def flight_from_msg(msg: FluidPressure) -> FlightSample:
    return FlightSample(stamp_to_ns(msg.header.stamp), float(msg.fluid_pressure))


def design_msg(design: DesignSummary) -> String:
    return String(data=design.to_json())


def design_from_msg(msg: String) -> DesignSummary:
    """Raises :class:`~panel_flutter_ros.interfaces.design.DesignError` with the reason."""
    return DesignSummary.from_json(msg.data)
