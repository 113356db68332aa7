"""The ``sensors`` topic (sensor_msgs/JointState) and its latched description ``sensors/layout``, ROS-free.

What a wind-tunnel panel's acquisition delivers: a handful of named channels (accelerometers,
strain gauges, displacement or velocity probes), each in SI units, sampled together.

``sensors`` — one message per sample: ``header.stamp`` = the sample's sim time (the stamp of the
plant state it was taken at: sensor samples share the state stamps, so a controller answering a
sensor sample echoes a stamp the plant published), ``name`` = the channel names (the layout's sensor
names), ``position`` = the channel values in SI units (m/s^2, m/s, m, m/m by kind — see
:class:`SensorDescription`), ``velocity`` and ``effort`` empty. Why JointState (README "Sensors and
output-only monitoring"): it is the standard message that carries a stamped, *named* vector of
doubles — the channels of one sample stay together, every stock tool (``ros2 topic echo``, Foxglove
plots by name, rosbag2) reads it, and it is what the suite's ``state`` already uses.

``sensors/layout`` (std_msgs/String, latched) — :class:`SensorDescription` as JSON: the layout in
the layout-file format (kinds, units, positions, gauge axes), the sample rate, the measurement
chain (noise, anti-alias filter) and its calibration; re-published whenever it changes (e.g. when
the relative noise has been calibrated). :class:`SensorReader` validates samples against it.
"""

from __future__ import annotations

import json
import math
from dataclasses import MISSING, asdict, dataclass, field, fields
from typing import Any

import numpy as np

from .state import JointReader

__all__ = ["NOISE_KINDS", "SensorDescription", "SensorDescriptionError", "SensorReader", "SensorSample"]

#: how ``noise`` is given: a fraction of each channel's RMS response, or a standard deviation in SI
NOISE_KINDS = ("relative", "absolute")


class SensorDescriptionError(ValueError):
    """A sensor description that cannot be used (the message names the field)."""


@dataclass(frozen=True)
class SensorSample:
    """One sample of every channel: sim time ``t_ns`` [ns], values ``y`` (l,) [SI] in description order."""

    t_ns: int
    y: np.ndarray
    duplicate: bool = False  # same stamp as the previous accepted sample (a lock-step re-send)

    @property
    def t(self) -> float:
        return self.t_ns * 1e-9


@dataclass
class SensorDescription:
    """What the ``sensors`` channels are and how they were measured.

    ``layout``: the sensor layout in the layout-file format (:func:`panel_flutter_ros.model.sensors.parse_layout`:
    ``name``, ``sensors`` = list of ``{name, kind, x, y[, direction_deg, surface]}``, positions [m]);
    ``units``: the SI unit of each channel; ``rate_hz`` the sample rate, ``rate_divisor`` samples are
    taken at every k-th state (``state_period_s``); noise: ``noise_kind`` ``relative`` (``noise`` x each
    channel's RMS response, measured over the first ``calibration_s`` of the run) or ``absolute``
    (``noise`` [SI]); ``noise_std`` the standard deviation now in effect per channel [SI] and
    ``calibrated`` whether it is final; ``antialias_hz`` (0: none) / ``antialias_order``: the analog
    Butterworth low-pass before sampling; ``seed`` of the noise; ``generation`` counts changes.
    """

    panel: str
    layout: dict[str, Any]
    units: list[str]
    rate_hz: float
    rate_divisor: int
    state_period_s: float
    noise_kind: str = "relative"
    noise: float = 0.0
    noise_std: list[float] = field(default_factory=list)
    calibrated: bool = True
    calibration_s: float = 0.0
    antialias_hz: float = 0.0
    antialias_order: int = 4
    seed: int = 0
    generation: int = 0

    def __post_init__(self) -> None:
        problem = self.problem()
        if problem:
            raise SensorDescriptionError(problem)

    # ............................................................ views
    @property
    def channels(self) -> list[dict[str, Any]]:
        return list(self.layout.get("sensors", []))

    @property
    def channel_names(self) -> list[str]:
        return [str(c.get("name")) for c in self.channels]

    @property
    def kinds(self) -> list[str]:
        return [str(c.get("kind")) for c in self.channels]

    @property
    def n_channels(self) -> int:
        return len(self.channels)

    @property
    def layout_name(self) -> str:
        return str(self.layout.get("name", ""))

    @property
    def sample_period_s(self) -> float:
        return self.rate_divisor * self.state_period_s

    def chain(self) -> dict[str, Any]:
        """The measurement-chain fields a consumer's own sensor model must agree with (not noise, seed)."""
        return {"layout": self.layout, "rate_divisor": self.rate_divisor, "antialias_hz": self.antialias_hz,
                "antialias_order": self.antialias_order if self.antialias_hz > 0 else 0}

    def describe(self) -> str:
        aa = f"{self.antialias_order}th-order {self.antialias_hz:g} Hz anti-alias" if self.antialias_hz > 0 \
            else "no anti-alias filter"
        noise = (f"noise {100 * self.noise:g} % of the RMS response" if self.noise_kind == "relative"
                 else f"noise {self.noise:g} (SI)")
        return (f"{self.layout_name}: {self.n_channels} channels ({', '.join(sorted(set(self.kinds)))}) at "
                f"{self.rate_hz:g} Hz, {aa}, {noise}{'' if self.calibrated else ' (calibrating)'}")

    # ............................................................ validation
    def problem(self) -> str | None:
        if not isinstance(self.layout, dict):
            return "layout: must be a mapping in the layout-file format"
        chans = self.layout.get("sensors")
        if not isinstance(chans, list) or not chans or not all(isinstance(c, dict) for c in chans):
            return "layout.sensors: must be a non-empty list of sensors"
        names = [c.get("name") for c in chans]
        if not all(isinstance(n, str) and n for n in names) or len(set(names)) != len(names):
            return "layout.sensors: every sensor needs a unique, non-empty name"
        if len(self.units) != len(chans):
            return f"units: {len(self.units)} units for {len(chans)} channels"
        if self.noise_std and len(self.noise_std) != len(chans):
            return f"noise_std: {len(self.noise_std)} values for {len(chans)} channels"
        if any(not math.isfinite(v) or v < 0 for v in self.noise_std):
            return "noise_std: values must be finite and >= 0"
        if self.noise_kind not in NOISE_KINDS:
            return f"noise_kind: {self.noise_kind!r} is not one of {', '.join(NOISE_KINDS)}"
        for name in ("rate_hz", "state_period_s"):
            v = getattr(self, name)
            if not math.isfinite(v) or v <= 0:
                return f"{name}: must be a finite number > 0, got {v!r}"
        for name in ("noise", "calibration_s", "antialias_hz"):
            v = getattr(self, name)
            if not math.isfinite(v) or v < 0:
                return f"{name}: must be a finite number >= 0, got {v!r}"
        if self.rate_divisor < 1:
            return f"rate_divisor: must be >= 1, got {self.rate_divisor}"
        if not 1 <= self.antialias_order <= 8:
            return f"antialias_order: must be in 1..8, got {self.antialias_order}"
        return None

    # ............................................................ JSON
    def to_json(self) -> str:
        return json.dumps(asdict(self), allow_nan=False)

    @classmethod
    def from_json(cls, text: str) -> SensorDescription:
        try:
            d = json.loads(text)
        except ValueError as exc:
            raise SensorDescriptionError(f"sensor description is not JSON: {exc}") from None
        if not isinstance(d, dict):
            raise SensorDescriptionError(f"sensor description must be a JSON object, got {type(d).__name__}")
        kw: dict[str, Any] = {}
        for f in fields(cls):
            if f.name not in d:
                if f.default is MISSING and f.default_factory is MISSING:
                    raise SensorDescriptionError(f"sensor description: missing field {f.name!r}")
                continue
            kw[f.name] = _coerce(f.name, d[f.name], str(f.type))
        return cls(**kw)


def _coerce(name: str, v: Any, typ: str) -> Any:
    def bad(what: str) -> SensorDescriptionError:
        return SensorDescriptionError(f"sensor description: {name!r} must be {what}, got {v!r}")

    if typ.startswith("dict"):
        if not isinstance(v, dict):
            raise bad("a mapping")
        return v
    if typ == "list[str]":
        if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
            raise bad("a list of strings")
        return list(v)
    if typ == "list[float]":
        if not isinstance(v, list) or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
            raise bad("a list of numbers")
        return [float(x) for x in v]
    if typ == "bool":
        if not isinstance(v, bool):
            raise bad("true or false")
        return v
    if typ == "str":
        if not isinstance(v, str):
            raise bad("a string")
        return v
    if typ == "int":
        if isinstance(v, bool) or not isinstance(v, (int, float)) or int(v) != v:
            raise bad("an integer")
        return int(v)
    if typ == "float":
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise bad("a number")
        return float(v)
    return v


class SensorReader(JointReader):
    """Validates ``sensors`` JointState messages against the channel names of a description (or a list).

    Rejections as :class:`~.state.JointReader` (kinds ``length``, ``names``, ``nonfinite``,
    ``range``, ``stamp``): a sample with a missing, extra or unknown channel name, a wrong number of
    values, a NaN/inf or (with ``bounds``, e.g. :func:`panel_flutter_ros.model.bounds.sensor_bounds`)
    a value no panel can produce is counted and ignored.
    """

    what = "channel"

    def __init__(self, channels: SensorDescription | list[str], resync_after: int = 20,
                 bounds: np.ndarray | None = None, units: list[str] | None = None):
        names = channels.channel_names if isinstance(channels, SensorDescription) else list(channels)
        super().__init__(names, ("position",), resync_after, bounds)
        self.units = (list(channels.units) if isinstance(channels, SensorDescription) and units is None
                      else list(units or []))

    def _entry(self, i: int) -> tuple[str, str]:
        return self.labels[i], (self.units[i] if i < len(self.units) else "")

    def _length_error(self, msg: Any) -> str:
        return (f"wrong length: {len(msg.name)} names, {len(msg.position)} values (expected the {self.n} "
                f"channels {', '.join(self.labels[:4])}{', ...' if self.n > 4 else ''})")

    def parse(self, msg: Any) -> SensorSample | None:
        """A validated sample (values in the description's channel order), or None (see :attr:`error`)."""
        r = self.read(msg)
        if r is None:
            return None
        t_ns, (y,), duplicate = r
        return SensorSample(t_ns, y, duplicate)
