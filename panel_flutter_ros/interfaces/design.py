"""The controller's design summary on ``controller/design`` (std_msgs/String, JSON), ROS-free.

One typed definition used by the controller (writes it), the monitor (follows the closed loop)
and ``panel-flutter evaluate`` (replays what the monitor saw). :meth:`DesignSummary.from_json`
validates every field and raises :class:`DesignError` naming the first bad one.

State-feedback law (``feedback = 'state'``, see :mod:`panel_flutter_ros.control`):
``u_k = -gain @ x_k - delay_gain @ [u_{k-1}; ...; u_{k-d}]`` on the nodal state ``x = [W; W']``
(order ``state_labels``), computed every ``controller_period`` state periods and applied by the plant
``delay_samples`` controller periods after the state it answers (DESIGN §1.6; ``delay_samples = 0``: the
lock-step loop).
Output feedback (``feedback = 'lqg'``, :mod:`panel_flutter_ros.control.output_feedback`): the command
answers a sensor sample through a Kalman filter on ``sensor_channels``; ``gain`` is its regulator on the
nodal state, for information (no ``delay_gain``: the filter predicts over the delay itself).
"""

from __future__ import annotations

import json
import math
from dataclasses import MISSING, asdict, dataclass, field, fields
from typing import Any

import numpy as np

#: values of :attr:`DesignSummary.prediction`
PREDICTION_STATES = ("off", "pending", "done", "stable", "unstable_at_start", "failed")
#: values of :attr:`DesignSummary.feedback`
FEEDBACK_KINDS = ("state", "lqg")


class DesignError(ValueError):
    """A design summary that cannot be used (the message names the field)."""


@dataclass
class DesignSummary:
    """What a controller design is and predicts. Units: voltages [V], times [s], lambda non-dimensional."""

    panel: str
    enabled: bool
    lambda_design: float
    q: float
    r: float
    weighting: str
    modes: int
    sample_time: float  # [s] 0: continuous-time design
    layout: str  # 'all' | 'end' | 'interior' | 'custom'
    elements: list[int]  # actuated elements, 1-based (DESIGN §1.6)
    patch_labels: list[str]
    v_max: float
    state_labels: list[str]  # [W labels..., W' labels...] (2 n_dof)
    gain: np.ndarray  # (m, 2 n_dof) [V per state unit]
    delay_samples: int = 0
    controller_period: int = 1  # in state periods
    delay_gain: np.ndarray | None = None  # (m, d m) on the past commands, None for d = 0
    design_kind: str = ""
    parameter_name: str = "lambda"
    generation: int = 0  # increments with every new design of the same controller
    lambda_cr_open: float | None = None
    lambda_cr_closed: float | None = None  # predicted closed-loop boundary (None: not known)
    prediction: str = "pending"  # one of PREDICTION_STATES
    prediction_note: str = ""
    boundary_kind: str = ""
    lambda_coalescence: float | None = None
    state_period: float | None = None  # [s] measured by the controller
    saturations: int = 0
    patch_saturations: list[int] = field(default_factory=list)
    riccati_residual: float | None = None
    design_time_s: float = 0.0
    #: 'state': u from the nodal state (the law above); 'lqg': output feedback — a Kalman filter on the
    #: sensor channels ``sensor_channels`` (layout ``sensors``) and the LQR ``gain`` on its estimate
    feedback: str = "state"
    sensors: str = ""
    sensor_channels: list[str] = field(default_factory=list)
    antialias_hz: float = 0.0  # lqg: the anti-alias low-pass in the filter's model (0: none)
    filter_schedule: str = ""  # lqg: how the filter's model follows lambda

    def __post_init__(self) -> None:
        self.gain = np.atleast_2d(np.asarray(self.gain, dtype=float))
        if self.delay_gain is not None:
            self.delay_gain = np.atleast_2d(np.asarray(self.delay_gain, dtype=float))
        problem = self.problem()
        if problem:
            raise DesignError(problem)

    # ............................................................ validation
    def problem(self) -> str | None:
        m = len(self.patch_labels)
        if self.prediction not in PREDICTION_STATES:
            return f"prediction: {self.prediction!r} is not one of {', '.join(PREDICTION_STATES)}"
        if m == 0 or len(self.elements) != m:
            return f"elements: {len(self.elements)} actuated elements for {m} patch labels"
        if len(self.state_labels) == 0 or len(self.state_labels) % 2:
            return f"state_labels: expected [W; W'] labels (an even count), got {len(self.state_labels)}"
        if self.gain.shape != (m, len(self.state_labels)):
            return f"gain: shape {self.gain.shape}, expected ({m}, {len(self.state_labels)})"
        if not np.all(np.isfinite(self.gain)):
            return "gain: contains NaN or inf"
        if self.delay_samples < 0 or self.controller_period < 1:
            return (f"delay_samples must be >= 0 and controller_period >= 1, got {self.delay_samples}, "
                    f"{self.controller_period}")
        if self.feedback not in FEEDBACK_KINDS:
            return f"feedback: {self.feedback!r} is not one of {', '.join(FEEDBACK_KINDS)}"
        if self.feedback == "lqg" and not self.sensor_channels:
            return "sensor_channels: an output-feedback (lqg) design needs its sensor channels"
        if self.feedback == "state" and self.delay_samples and (
                self.delay_gain is None or self.delay_gain.shape != (m, self.delay_samples * m)
                or not np.all(np.isfinite(self.delay_gain))):
            shape = None if self.delay_gain is None else self.delay_gain.shape
            return f"delay_gain: shape {shape}, expected finite ({m}, {self.delay_samples * m})"
        for name in ("lambda_design", "q", "r", "sample_time", "v_max"):
            v = getattr(self, name)
            if not math.isfinite(v) or v < 0:
                return f"{name}: must be a finite number >= 0, got {v!r}"
        return None

    @property
    def n_dof(self) -> int:
        return len(self.state_labels) // 2

    @property
    def dof_labels(self) -> list[str]:
        return list(self.state_labels[: self.n_dof])

    @property
    def active(self) -> bool:
        """The loop is closed by this design (enabled, with a gain)."""
        return bool(self.enabled) and self.gain.size > 0

    @property
    def state_feedback(self) -> bool:
        """The command is ``-gain x`` of the nodal state (a monitor can shadow it on the received states)."""
        return self.feedback == "state"

    # ............................................................ JSON
    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["gain"] = self.gain.tolist()
        d["delay_gain"] = None if self.delay_gain is None else self.delay_gain.tolist()
        return {k: _json_number(v) for k, v in d.items()}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), allow_nan=False)

    @classmethod
    def from_dict(cls, d: Any) -> DesignSummary:
        if not isinstance(d, dict):
            raise DesignError(f"design summary must be a JSON object, got {type(d).__name__}")
        d = dict(d)
        # bags before the typed summary: 'actuators' held the element list, 'layout' the name
        if "elements" not in d and isinstance(d.get("actuators"), list):
            d["elements"] = d.pop("actuators")
        if d.get("prediction") in ("stable in the scanned range",):
            d["prediction"] = "stable"
        elif isinstance(d.get("prediction"), str) and d["prediction"].startswith("closed loop unstable"):
            d["prediction"] = "unstable_at_start"
        elif isinstance(d.get("prediction"), str) and d["prediction"].startswith("failed"):
            d["prediction"] = "failed"
        known = {f.name: f for f in fields(cls)}
        kw: dict[str, Any] = {}
        for name, f in known.items():
            if name not in d:
                if f.default is not MISSING or f.default_factory is not MISSING:
                    continue
                raise DesignError(f"design summary: missing field {name!r}")
            kw[name] = _coerce(name, d[name], f.type)
        return cls(**kw)

    @classmethod
    def from_json(cls, text: str) -> DesignSummary:
        try:
            d = json.loads(text)
        except ValueError as exc:
            raise DesignError(f"design summary is not JSON: {exc}") from None
        return cls.from_dict(d)


def _json_number(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


_SCALARS = {"float": float, "int": int, "bool": bool, "str": str}


def _coerce(name: str, v: Any, typ: Any) -> Any:
    t = str(typ)
    if t.startswith("np.ndarray"):
        if v is None and "None" in t:
            return None
        try:
            return np.asarray(v, dtype=float)
        except (TypeError, ValueError):
            raise DesignError(f"design summary: {name!r} is not a numeric matrix") from None
    if t.startswith("list["):
        if not isinstance(v, list):
            raise DesignError(f"design summary: {name!r} must be a list, got {type(v).__name__}")
        inner = _SCALARS[t[5:-1]]
        try:
            return [inner(x) if not isinstance(x, bool) or inner is bool else int(x) for x in v]
        except (TypeError, ValueError):
            raise DesignError(f"design summary: {name!r} has a non-{inner.__name__} entry") from None
    base = t.split(" | ")[0]
    if v is None:
        if "None" in t:
            return None
        raise DesignError(f"design summary: {name!r} must not be null")
    conv = _SCALARS.get(base)
    if conv is None:
        return v
    if conv is bool:
        if not isinstance(v, bool):
            raise DesignError(f"design summary: {name!r} must be true or false, got {v!r}")
        return v
    if conv is str and not isinstance(v, str):
        raise DesignError(f"design summary: {name!r} must be a string, got {v!r}")
    if conv in (int, float) and (isinstance(v, bool) or not isinstance(v, (int, float))):
        raise DesignError(f"design summary: {name!r} must be a number, got {v!r}")
    if conv is int and int(v) != v:
        raise DesignError(f"design summary: {name!r} must be an integer, got {v!r}")
    return conv(v)
