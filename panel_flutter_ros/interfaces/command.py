"""The ``piezo_command`` format (std_msgs/Float64MultiArray), ROS-free.

``data`` = patch voltages [V] in the order of the design's ``patch_labels``. Layout::

    dim[0] = (label 'patch_voltage_V', size m, stride m)
    dim[1] = (label 'state_stamp_ns=<stamp of the state it answers, ns>', size 1, stride 1)   optional

The echoed stamp lets the plant's lock-step mode match an answer to the state it published
and measure the loop latency. It is never trusted for the command's age: the plant ages a
command by when it *received* it (a sender cannot extend its own validity).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .state import finite_array

COMMAND_LABEL = "patch_voltage_V"
STAMP_LABEL_PREFIX = "state_stamp_ns="


class CommandError(ValueError):
    """A piezo command that cannot be used (the message says why)."""


@dataclass(frozen=True)
class Dim:
    """One ``std_msgs/MultiArrayDimension``."""

    label: str
    size: int
    stride: int


@dataclass(frozen=True)
class PiezoCommand:
    """Patch voltages [V] (m,) and the stamp [ns] of the state they answer (None: unsolicited)."""

    voltages: np.ndarray
    echo_ns: int | None = None

    def dims(self) -> list[Dim]:
        m = int(np.size(self.voltages))
        out = [Dim(COMMAND_LABEL, m, m)]
        if self.echo_ns is not None:
            out.append(Dim(f"{STAMP_LABEL_PREFIX}{int(self.echo_ns)}", 1, 1))
        return out

    @classmethod
    def decode(cls, data: Any, dims: Sequence[Any], n_patches: int) -> PiezoCommand:
        """From a message's ``data`` and ``layout.dim`` (objects with ``label``); raises CommandError."""
        if len(data) and finite_array(data) is None:
            raise CommandError("NaN or inf in piezo command")
        u = finite_array(data)
        u = np.zeros(0) if u is None else u
        if u.shape[0] != n_patches:
            raise CommandError(f"piezo command has {u.shape[0]} voltages, expected {n_patches} (one per patch)")
        echo = None
        for d in dims:
            label = str(d.label)
            if label.startswith(STAMP_LABEL_PREFIX):
                try:
                    echo = int(label[len(STAMP_LABEL_PREFIX):])
                except ValueError:
                    raise CommandError(f"bad stamp label {label!r}") from None
                if echo < 0:
                    raise CommandError(f"negative echoed stamp in {label!r}")
        return cls(u.copy(), echo)


@dataclass(frozen=True)
class AppliedCommand:
    """What the plant applied over the state period starting at ``stamp_ns``: patch voltages [V] (m,).

    On the ``applied_command`` topic (sensor_msgs/JointState) as ``effort`` = ``c_p * voltages``, the
    bimorphs' bending moment per unit length [N] (``c_p`` [N/V] from the panel's piezo data). It is the
    plant's measurement of its own actuator input — the monitor uses it to verify that a controller's
    loop is actually closed instead of trusting the controller's design message.
    """

    stamp_ns: int
    voltages: np.ndarray
