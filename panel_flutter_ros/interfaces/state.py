"""The ``state`` topic (sensor_msgs/JointState), ROS-free: DOF labels, units, validation.

``name`` = the model's free-DOF labels ``n<node>.<kind>``; ``position`` = W, ``velocity`` = W'
(per second); ``header.stamp`` = sim time. Units by DOF kind (:func:`dof_unit`): ``w`` [m],
``wx``/``wy`` slopes [rad], ``wxy`` twist [1/m]. :class:`StateReader` validates messages for
the nodes and for offline tools that read recorded JointState messages without a ROS graph.
"""

from __future__ import annotations

import array
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["DOF_UNITS", "JointReader", "LossCounter", "PlantSample", "StateReader", "StateSample", "dof_unit",
           "finite_array", "stamp_to_ns"]

#: SI unit of each DOF kind (the label suffix after the dot)
DOF_UNITS = {"w": "m", "wx": "rad", "wy": "rad", "wxy": "1/m"}


def dof_unit(label: str) -> str:
    """Unit of a DOF label such as ``'n12.wx'`` (``'rad'``); raises ValueError for unknown kinds."""
    kind = label.rsplit(".", 1)[-1]
    if kind not in DOF_UNITS:
        raise ValueError(f"unknown DOF kind in {label!r}; kinds are {', '.join(DOF_UNITS)}")
    return DOF_UNITS[kind]


def stamp_to_ns(stamp: Any) -> int:
    """builtin_interfaces/Time -> integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def finite_array(values: Any, n: int | None = None) -> np.ndarray | None:
    """A float64 array view of a message field (array.array('d'), list...), or None if it has
    the wrong length (when ``n`` is given) or holds NaN/inf."""
    try:
        a = np.frombuffer(values, dtype=np.float64) if isinstance(values, array.array) \
            else np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    if a.ndim != 1 or (n is not None and a.shape[0] != n) or not np.isfinite(a).all():
        return None
    return a


@dataclass
class StateSample:
    t_ns: int  # header stamp [ns]
    W: np.ndarray  # positions in model DOF order
    Wd: np.ndarray  # velocities
    duplicate: bool = False  # same stamp as the previous accepted sample (a lock-step re-send)

    @property
    def t(self) -> float:
        return self.t_ns * 1e-9

    @property
    def x(self) -> np.ndarray:
        return np.concatenate([self.W, self.Wd])


class JointReader:
    """Validates stamped ``sensor_msgs/JointState`` messages against fixed, named channels.

    ``labels`` the expected names (any order accepted, reordered to ``labels``); ``fields`` the
    array fields that must hold one finite value per name (the others are not read); ``bounds``
    (optional) the largest physical ``|value|`` per entry of the fields' arrays concatenated in
    field order, each in label order (e.g. :func:`panel_flutter_ros.model.bounds.state_bounds` for
    ``[W; W']``). Rejections (:meth:`read` returns None with :attr:`error` and :attr:`error_kind`
    set): wrong array lengths (``length``), unknown, missing or repeated names (``names``), NaN/inf
    values (``nonfinite``), values beyond ``bounds`` (``range``: a sensor or transport fault, or a
    forgery), stamps older than the last accepted one (``stamp``). A stamp equal to the last is
    accepted and flagged ``duplicate`` (the plant re-sends a sample in lock-step mode while it
    waits). If ``resync_after`` consecutive messages are older than the last accepted stamp but
    monotonic among themselves, the source is taken to have restarted its clock (a new plant or
    ``/clock`` jumped back) and the reader resynchronizes (reported for that one accepted message
    via :attr:`notice`).
    """

    #: noun for the names in messages ("DOF", "channel")
    what = "channel"

    def __init__(self, labels: Sequence[str], fields: Sequence[str] = ("position",), resync_after: int = 20,
                 bounds: np.ndarray | None = None):
        self.labels = list(labels)
        self.n = len(self.labels)
        self.fields = tuple(fields)
        self.bounds = None if bounds is None else np.asarray(bounds, dtype=float)
        if self.bounds is not None and self.bounds.shape != (len(self.fields) * self.n,):
            raise ValueError(f"bounds must have {len(self.fields) * self.n} entries ({'; '.join(self.fields)}), "
                             f"got {self.bounds.shape}")
        self._index = {name: i for i, name in enumerate(self.labels)}
        self.resync_after = resync_after
        self.last_ns: int | None = None
        self._back: list[int] = []
        self.error = ""
        self.error_kind = ""
        self.notice = ""
        self.accepted = 0
        self.rejected = 0
        self.rejected_by_kind: dict[str, int] = {}
        # the name order of the last message and its permutation: checked once per new order,
        # not per sample (this runs at the sample rate)
        self._order: tuple[tuple[str, ...], np.ndarray | None] | None = None

    def reset(self) -> None:
        self.last_ns = None
        self._back.clear()

    def _reject(self, kind: str, reason: str) -> None:
        self.error_kind, self.error = kind, reason
        self.rejected += 1
        self.rejected_by_kind[kind] = self.rejected_by_kind.get(kind, 0) + 1

    def _length_error(self, msg: Any) -> str:
        counts = ", ".join(f"{len(getattr(msg, f))} {f}s" for f in self.fields)
        return f"wrong length: {len(msg.name)} names, {counts} (expected {self.n} each)"

    def read(self, msg: Any) -> tuple[int, list[np.ndarray], bool] | None:
        """``(stamp [ns], arrays in label order (one per field), duplicate)`` of a valid message, or None."""
        self.notice = ""
        n = self.n
        names = msg.name
        if len(names) != n or any(len(getattr(msg, f)) != n for f in self.fields):
            self._reject("length", self._length_error(msg))
            return None
        order = tuple(names)
        if self._order is None or self._order[0] != order:
            perm = None
            if list(order) != self.labels:
                idx = [self._index.get(name, -1) for name in order]
                unknown = [name for name, i in zip(order, idx, strict=False) if i < 0]
                if unknown or len(set(idx)) != n:
                    shown = ", ".join(map(repr, unknown[:4])) or "duplicates"
                    self._reject("names", f"unknown or repeated {self.what} names ({shown}); expected "
                                 f"{self.labels[0]!r}, ... ({n} names)")
                    return None
                perm = np.argsort(np.asarray(idx))
            self._order = (order, perm)
        perm = self._order[1]
        arrays = [finite_array(getattr(msg, f), n) for f in self.fields]
        if any(a is None for a in arrays):
            self._reject("nonfinite", f"NaN or inf in {'/'.join(self.fields)}")
            return None
        if perm is not None:
            arrays = [a[perm] for a in arrays]
        if self.bounds is not None:
            reason = self._beyond_bounds(arrays)
            if reason:
                self._reject("range", reason)
                return None
        t_ns = stamp_to_ns(msg.header.stamp)
        duplicate = False
        if self.last_ns is not None and t_ns < self.last_ns:
            if self._back and t_ns <= self._back[-1]:
                self._back.clear()
            self._back.append(t_ns)
            if len(self._back) < self.resync_after:
                self._reject("stamp", f"out-of-order stamp {t_ns * 1e-9:.6f} s < last {self.last_ns * 1e-9:.6f} s")
                return None
            self.notice = (f"time jumped back from {self.last_ns * 1e-9:.6f} s to {t_ns * 1e-9:.6f} s: "
                           "resynchronized (plant restarted?)")
        elif self.last_ns is not None and t_ns == self.last_ns:
            duplicate = True
        self._back.clear()
        self.last_ns = t_ns
        self.accepted += 1
        self.error, self.error_kind = "", ""
        return t_ns, arrays, duplicate

    def _entry(self, i: int) -> tuple[str, str]:
        """Name and unit of entry ``i`` of the fields' arrays concatenated (range messages)."""
        label, field_index = self.labels[i % self.n], i // self.n
        return (label if field_index == 0 else f"{label}.{self.fields[field_index]}"), ""

    def _beyond_bounds(self, arrays: list[np.ndarray]) -> str:
        b = self.bounds
        x = np.concatenate(arrays) if len(arrays) > 1 else arrays[0]
        if np.all(np.abs(x) <= b):
            return ""
        with np.errstate(over="ignore"):
            i = int(np.argmax(np.abs(x) / b))
        name, unit = self._entry(i)
        unit = f" {unit}" if unit else ""
        return (f"{name} = {x[i]:.4g}{unit} is beyond the physical bound {b[i]:.4g}{unit} (a sensor or transport "
                "fault): sample ignored")


class StateReader(JointReader):
    """Validates ``state`` JointState messages against the model's DOF labels (:class:`JointReader`
    with ``position`` = W and ``velocity`` = W')."""

    what = "DOF"

    def __init__(self, labels: Sequence[str], resync_after: int = 20, bounds: np.ndarray | None = None):
        super().__init__(labels, ("position", "velocity"), resync_after, bounds)

    def _entry(self, i: int) -> tuple[str, str]:
        label = self.labels[i % self.n]
        return (label, dof_unit(label)) if i < self.n else (f"{label}_dot", f"{dof_unit(label)}/s")

    def _length_error(self, msg: Any) -> str:
        return (f"wrong length: {len(msg.name)} names, {len(msg.position)} positions, "
                f"{len(msg.velocity)} velocities (expected {self.n} each)")

    def parse(self, msg: Any) -> StateSample | None:
        """A validated sample of a ``sensor_msgs/JointState`` (any object with its fields), or None."""
        r = self.read(msg)
        if r is None:
            return None
        t_ns, (W, Wd), duplicate = r
        return StateSample(t_ns, W, Wd, duplicate)


class LossCounter:
    """Samples missing from a fixed-period stream, counted exactly from the stamps (JointState has no
    sequence number; the plant publishes one state every period of sim time).

    Feed the stamps in arrival order (:meth:`add`). Within a segment every step ``s > 0`` between
    consecutive stamps is tallied; the period ``T`` is the most common step, and a step ``s``
    means ``round(s / T) - 1`` missing samples. A repeated stamp (the plant re-sends a state in
    lock-step while it waits) is a duplicate, not a step; a stamp that goes back starts a new
    segment (a restarted plant; the step across is not counted). So the counts are exact for any
    interleaving of losses, duplicates and restarts, as long as the period stays the same; a
    publisher that changes its rate shows as the stamps say (a halved rate looks like every other
    sample missing). Samples before the first and after the last received one are unknowable.
    Memory is bounded: at most ``max_steps`` distinct steps are tallied (jittery wall-clock stamps
    beyond that are counted against the period known then).
    """

    def __init__(self, max_steps: int = 4096):
        self.max_steps = int(max_steps)
        self._steps: dict[int, int] = {}
        self._extra_missing = 0
        self.last_ns: int | None = None
        self.received = 0
        self.duplicates = 0
        self.restarts = 0
        self.largest_step_ns = 0

    def restart(self) -> None:
        """The next stamp starts a new segment (the stream restarted; e.g. detected by the caller)."""
        self.last_ns = None

    def add(self, t_ns: int) -> int:
        """Take one stamp [ns]; returns the samples missing right before it by the current period estimate
        (0 for the first sample, a duplicate or a restart; the exact totals are :attr:`missing`)."""
        t_ns = int(t_ns)
        last, self.last_ns = self.last_ns, t_ns
        if last is None:
            self.received += 1
            return 0
        step = t_ns - last
        if step == 0:
            self.duplicates += 1
            return 0
        self.received += 1
        if step < 0:
            self.restarts += 1
            return 0
        self.largest_step_ns = max(self.largest_step_ns, step)
        steps = self._steps
        if step in steps:
            steps[step] += 1
        elif len(steps) < self.max_steps:
            steps[step] = 1
        else:
            self._extra_missing += self._missing_of(step, self.period_ns)
            return self._missing_of(step, self.period_ns)
        return self._missing_of(step, self.period_ns)

    def add_many(self, stamps_ns: Any) -> None:
        for t in np.asarray(stamps_ns, dtype=np.int64).tolist():
            self.add(t)

    @staticmethod
    def _missing_of(step: int, period: int | None) -> int:
        if not period:
            return 0
        return max(0, round(step / period) - 1)

    @property
    def period_ns(self) -> int | None:
        """The stream's period: the most common step (None before the second sample)."""
        if not self._steps:
            return None
        return max(self._steps.items(), key=lambda kv: (kv[1], -kv[0]))[0]

    @property
    def missing(self) -> int:
        period = self.period_ns
        return self._extra_missing + sum(c * self._missing_of(s, period) for s, c in self._steps.items())

    @property
    def gaps(self) -> int:
        """Steps with at least one sample missing."""
        period = self.period_ns
        return sum(c for s, c in self._steps.items() if self._missing_of(s, period) > 0)

    @property
    def expected(self) -> int:
        return self.received + self.missing

    def as_dict(self) -> dict[str, Any]:
        period = self.period_ns
        expected = self.expected
        return {"period_s": None if period is None else period * 1e-9, "received": self.received,
                "missing": self.missing, "gaps": self.gaps, "largest_gap_s": self.largest_step_ns * 1e-9,
                "expected": expected, "loss_fraction": self.missing / expected if expected else 0.0,
                "duplicates": self.duplicates, "restarts": self.restarts}

    def describe(self) -> str:
        """One line: ``'41023 received, 735 missing (1.79 %) in 5 gaps, largest 121.5 ms, period 0.5 ms'``."""
        d = self.as_dict()
        if d["period_s"] is None:
            return f"{d['received']} received (period unknown)"
        text = (f"{d['received']} received, {d['missing']} missing ({100 * d['loss_fraction']:.3g} %) in "
                f"{d['gaps']} gaps, largest step {d['largest_gap_s'] * 1e3:.4g} ms, period "
                f"{d['period_s'] * 1e3:.4g} ms")
        if d["duplicates"] or d["restarts"]:
            text += f", {d['duplicates']} duplicates, {d['restarts']} restarts"
        return text


@dataclass(frozen=True)
class PlantSample:
    """What a plant offers an in-process controller at one instant (``plant_controller``): the stamp [ns],
    the state ``x = [W; W']``, the sensor channels [SI] when this stamp is a sensor sample (else None) and
    the dynamic pressure q [Pa] in effect."""

    t_ns: int
    x: np.ndarray
    sensors: np.ndarray | None = None
    q_pa: float = float("nan")
