"""The plant simulator, ROS-free: exact zero-order-hold stepping of the aeroelastic panel, band-limited
turbulence, the lambda ramp, command timing and the divergence guard (the ``plant`` node runs it), and the
virtual sensors' measurement chain (:mod:`.sensors`)."""

from .plant import CommandSchedule, PlantSimulator, plant_settings
from .turbulence import Turbulence, disturbance_matrix

__all__ = ["CommandSchedule", "PlantSimulator", "Turbulence", "disturbance_matrix", "plant_settings"]
