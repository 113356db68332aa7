"""The suite without ROS: plant simulator, controller and monitor pipeline in one deterministic loop.

Benchmarks (false alarms per simulated hour, lead times) and tests use it to run hours of sim time
with exactly the objects the nodes run; the ROS nodes are thin wrappers around the same three.
"""

from .offline import OfflineSuite, SuiteRecord

__all__ = ["OfflineSuite", "SuiteRecord"]
