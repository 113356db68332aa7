"""What an estimator reports (:class:`ModalEstimate`) and the trend fits behind lead times."""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["LambdaTrend", "MeasuredTrends", "ModalEstimate", "SampleClock", "fit_line"]


@dataclass(frozen=True)
class ModalEstimate:
    """One estimator's view of the panel at ``stamp`` [s] (sim time of the newest state used).

    ``angle_deg`` between the two lowest oscillatory modes; ``frequencies_hz`` and
    ``damping_ratios`` (2,) of those modes (sorted by frequency); ``lam`` the measured dynamic
    pressure parameter (nan if none received); ``lambda_cr`` the boundary (inf: none up to the
    scan limit; nan: unknown), named by ``boundary``; ``margin = lambda_cr - lam``,
    ``margin_fraction = margin / lambda_cr``; ``lead_time_s`` time until the boundary is reached at
    the current trend (inf: not approaching, nan: unknown, 0: at or past it); ``lambda_rate``
    [1/s]; ``loop`` ``open`` / ``closed`` (model) or ``measured`` (data); ``info`` extra numbers.
    """

    estimator: str
    stamp: float
    angle_deg: float
    frequencies_hz: tuple[float, float]
    damping_ratios: tuple[float, float]
    lam: float = math.nan
    lambda_cr: float = math.nan
    boundary: str = ""
    margin: float = math.nan
    margin_fraction: float = math.nan
    lead_time_s: float = math.nan
    lambda_rate: float = math.nan
    loop: str = "open"
    amplitude_m: float = math.nan  # max |w| of the newest measured state [m]
    frozen: bool = False  # the measured state has not changed for many samples (a held plant)
    damping_sigma: float = math.nan  # uncertainty of the least damping ratio (data: scatter of recent fits)
    info: dict[str, float] = field(default_factory=dict)

    @property
    def min_damping(self) -> float:
        return float(min(self.damping_ratios))

    @property
    def frequency_separation(self) -> float:
        """``|f2 - f1| / mean(f1, f2)`` of the two modes (0 at a coalescence)."""
        f1, f2 = self.frequencies_hz
        mean = 0.5 * (f1 + f2)
        return abs(f2 - f1) / mean if mean > 0 else 0.0

    def as_dict(self) -> dict[str, Any]:
        """Flat key/values (for ``/diagnostics`` and logs)."""
        d: dict[str, Any] = {
            "angle_deg": self.angle_deg,
            "frequency_1_hz": self.frequencies_hz[0], "frequency_2_hz": self.frequencies_hz[1],
            "damping_ratio_1": self.damping_ratios[0], "damping_ratio_2": self.damping_ratios[1],
            "lambda": self.lam, "lambda_cr": self.lambda_cr, "boundary": self.boundary,
            "margin": self.margin, "margin_percent": 100.0 * self.margin_fraction,
            "lead_time_s": self.lead_time_s, "lambda_rate_per_s": self.lambda_rate, "loop": self.loop,
            "amplitude_m": self.amplitude_m, "state_frozen": self.frozen, "damping_sigma": self.damping_sigma,
            "stamp_s": self.stamp,
        }
        d.update(self.info)
        return d


def fit_line(x: np.ndarray, y: np.ndarray) -> tuple[float, float] | None:
    """Least-squares ``y = a + b x``: (a, b), or None with fewer than 2 distinct x."""
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    if len(x) < 2:
        return None
    xm = x.mean()
    dx = x - xm
    sxx = float(dx @ dx)
    if not sxx > 0:
        return None
    b = float(dx @ (y - y.mean())) / sxx
    return float(y.mean() - b * xm), b


class LambdaTrend:
    """Recent ``(t, value)`` history over ``window_s`` [s] and its straight-line trend.

    ``time_to(target)`` is the time from the newest sample until the fitted line reaches
    ``target``: 0 if the fitted value is already at/over it in the direction of travel,
    inf if the trend does not approach it (|slope| below ``min_rate``), nan with too little
    history (``min_points`` samples spanning ``min_span_s``).
    """

    def __init__(self, window_s: float = 2.0, min_points: int = 3, min_span_s: float = 0.05,
                 min_rate: float = 1e-9, max_points: int = 4000):
        if not window_s > 0:
            raise ValueError(f"trend window must be positive [s], got {window_s}")
        self.window_s = float(window_s)
        self.min_points = int(min_points)
        self.min_span_s = float(min_span_s)
        self.min_rate = float(min_rate)
        self._buf: deque[tuple[float, float]] = deque(maxlen=max_points)
        self._fit: tuple[float, float] | None = None
        self._dirty = True

    def clear(self) -> None:
        self._buf.clear()
        self._dirty = True

    def add(self, t: float, value: float) -> None:
        if not (math.isfinite(t) and math.isfinite(value)):
            return
        if self._buf and t < self._buf[-1][0]:
            self._buf.clear()  # time went backwards: a new run
        self._buf.append((float(t), float(value)))
        while self._buf and self._buf[-1][0] - self._buf[0][0] > self.window_s:
            self._buf.popleft()
        self._dirty = True

    def __len__(self) -> int:
        return len(self._buf)

    @property
    def latest(self) -> tuple[float, float] | None:
        return self._buf[-1] if self._buf else None

    def fit(self) -> tuple[float, float] | None:
        """(value at the newest sample time, slope per second) or None without enough history."""
        if self._dirty:
            self._dirty = False
            self._fit = None
            if len(self._buf) >= self.min_points and self._buf[-1][0] - self._buf[0][0] >= self.min_span_s:
                arr = np.asarray(self._buf)
                t0 = arr[-1, 0]
                line = fit_line(arr[:, 0] - t0, arr[:, 1])
                if line is not None:
                    self._fit = line
        return self._fit

    @property
    def rate(self) -> float:
        f = self.fit()
        return f[1] if f is not None else math.nan

    def time_to(self, target: float) -> float:
        f = self.fit()
        if f is None:
            return math.nan
        if not math.isfinite(target):
            return math.inf
        value, slope = f
        gap = target - value
        if gap == 0:
            return 0.0
        if abs(slope) <= self.min_rate or (gap > 0) != (slope > 0):
            return math.inf  # not approaching (callers handle "already past it")
        return gap / slope


class SampleClock:
    """The sample period of a stamped stream feeding a sliding window, and what its irregular steps mean.

    The period is the median stamp difference of the first ``probe`` samples (an irregular probe drops
    its oldest sample and keeps probing); later, a step larger than ``gap_factor`` periods with at most
    ``max_bridge`` samples missing is bridged (counted in :attr:`bridged`: one corrupted pair of a
    window of thousands), a longer one is a gap (the window restarts), a step shorter than half a
    period a change of rate (period re-measured). :meth:`feed` turns a block of samples into the
    actions the estimator applies, in order:

    ``("start", (dt, X_probe))`` period known, the probe's samples; ``("extend", X)`` regular samples;
    ``("bridge", X_row)`` a sample after a bridged step; ``("gap", X_row)`` a sample after a gap (restart
    the window first); ``("rate", None)`` the rate changed (drop the window; probing again).
    ``what`` / ``window`` name the stream and the window in the notes (:attr:`notes`).
    """

    def __init__(self, *, gap_factor: float = 1.5, max_bridge: int = 10, probe: int = 8, what: str = "state",
                 window: str = "window"):
        self.gap_factor = float(gap_factor)
        self.max_bridge = int(max_bridge)
        self.probe = int(probe)
        self.what, self.window = what, window
        self.dt: float | None = None
        self.last_t: float | None = None
        self._probe_t: list[float] = []
        self._probe_x: list[np.ndarray] = []
        self.gaps = 0
        self.bridged = 0
        self.rate_changes = 0
        self.notes: list[str] = []
        self.time_origin_s = 0.0  # added to the stamps in the notes (the caller's time origin) [s]

    def reset(self, keep_period: bool = True) -> None:
        """Forget the stream position (and the period unless ``keep_period``)."""
        if not keep_period:
            self.dt = None
        self._probe_t, self._probe_x = [], []
        self.last_t = None

    def feed(self, stamps: np.ndarray, X: np.ndarray) -> Iterator[tuple[str, Any]]:
        """Actions for samples ``X`` (k, ...) stamped ``stamps`` (k,) [s] (see the class docstring)."""
        i, k = 0, len(stamps)
        while i < k:
            if self.dt is None:  # measuring the sample period
                while i < k and len(self._probe_t) < self.probe:
                    if self._probe_t and stamps[i] <= self._probe_t[-1]:
                        self._probe_t, self._probe_x = [], []
                    self._probe_t.append(float(stamps[i]))
                    self._probe_x.append(X[i])
                    i += 1
                if len(self._probe_t) < self.probe:
                    return
                dts = np.diff(self._probe_t)
                dt = float(np.median(dts))
                if not dt > 0 or np.any(np.abs(dts - dt) > 0.25 * dt):
                    self._probe_t.pop(0)  # irregular probe: drop the oldest sample and keep probing
                    self._probe_x.pop(0)
                    continue
                self.dt = dt
                self.last_t = self._probe_t[-1]
                probe_x, self._probe_t, self._probe_x = np.asarray(self._probe_x), [], []
                yield "start", (dt, probe_x)
                continue
            prev = self.last_t if self.last_t is not None else stamps[i] - self.dt
            steps = np.diff(np.concatenate([[prev], stamps[i:]]))
            bad = np.flatnonzero((steps > self.gap_factor * self.dt) | (steps < 0.5 * self.dt))
            j = k if len(bad) == 0 else i + int(bad[0])
            if j > i:
                self.last_t = float(stamps[j - 1])
                yield "extend", X[i:j]
                i = j
            if i < k:
                step = float(stamps[i] - self.last_t)
                missing = round(step / self.dt) - 1
                if step > self.gap_factor * self.dt and missing <= self.max_bridge:
                    self.bridged += missing
                    self.last_t = float(stamps[i])
                    yield "bridge", X[i:i + 1]
                    i += 1
                elif step > self.gap_factor * self.dt:
                    self.gaps += 1
                    self.notes.append(f"gap of {step * 1e3:.2f} ms in the {self.what} stream at t = "
                                      f"{self.time_origin_s + stamps[i]:.4f} s "
                                      f"(period {self.dt * 1e3:.3f} ms, more than {self.max_bridge} samples missing): "
                                      f"{self.window} restarted")
                    self.last_t = float(stamps[i])
                    yield "gap", X[i:i + 1]
                    i += 1
                else:
                    self.rate_changes += 1
                    self.notes.append(f"{self.what} period changed ({step * 1e3:.3f} ms vs {self.dt * 1e3:.3f} ms): "
                                      "re-measuring it")
                    self.dt = None
                    self.last_t = None
                    yield "rate", None


class ClockedStream:
    """An estimator with a sliding window fed through a :class:`SampleClock` (``self.clock``): :meth:`add`,
    and the clock's counters as its attributes. Subclasses give the window (:meth:`_window`, created by
    :meth:`_start` once the period is known, dropped by :meth:`_drop_window`) and the sample width."""

    clock: SampleClock
    samples: int
    sample_name = "samples"  # what the samples are called in errors

    def _width(self) -> int:
        raise NotImplementedError

    def _start(self, dt: float) -> None:
        raise NotImplementedError

    def _window(self) -> Any:
        raise NotImplementedError

    def _drop_window(self) -> None:
        raise NotImplementedError

    def _restarted(self) -> None:
        """The window restarted after a gap or was dropped on a change of rate (hook)."""

    def add(self, stamps: np.ndarray, X: np.ndarray) -> None:
        """Append samples: ``stamps`` (k,) [s] strictly increasing, ``X`` (k, width) [SI].

        Non-increasing stamps must be filtered by the caller (the nodes reject them). Gaps and rate
        changes restart the window and are noted in :attr:`notes` (:class:`SampleClock`)."""
        stamps = np.asarray(stamps, float)
        X = np.asarray(X, float)
        if len(stamps) == 0:
            return
        if X.shape != (len(stamps), self._width()):
            raise ValueError(f"expected {self.sample_name} of shape ({len(stamps)}, {self._width()}), got {X.shape}")
        self.samples += len(stamps)
        for kind, payload in self.clock.feed(stamps, X):
            if kind == "start":
                dt, probe = payload
                self._start(dt)
                self._window().extend(probe)
            elif kind in ("extend", "bridge"):
                self._window().extend(payload)
            elif kind == "gap":
                self._window().reset()
                self._restarted()
                self._window().extend(payload)
            else:  # rate change
                self._drop_window()
                self._restarted()

    @property
    def dt(self) -> float | None:
        return self.clock.dt

    @property
    def gaps(self) -> int:
        return self.clock.gaps

    @property
    def bridged(self) -> int:
        return self.clock.bridged

    @property
    def rate_changes(self) -> int:
        return self.clock.rate_changes

    @property
    def notes(self) -> list[str]:
        return self.clock.notes

    @property
    def time_origin_s(self) -> float:
        """Added to the stamps given to ``add()`` in texts (the caller's time origin) [s]."""
        return self.clock.time_origin_s

    @time_origin_s.setter
    def time_origin_s(self, value: float) -> None:
        self.clock.time_origin_s = float(value)


class MeasuredTrends:
    """What a measured (model-free) estimator derives from its sequence of identified pairs.

    * the angle trend: the lead time until a line through recent ``(t, angle)`` reaches 0 deg;
    * the boundary: ``lambda_cr`` where a line through recent ``(lambda, angle)`` reaches 0 deg (the
      coalescence, where the angle vanishes), once lambda spans > 1 % over ``window_s``;
    * the damping confidence: the scatter (standard deviation) of the least damping ratio over the last
      ``damping_history`` identifications (overlapping windows: a lower bound of the uncertainty, but
      it grows where the fits are unstable); nan with fewer than 3.
    """

    def __init__(self, window_s: float = 2.0, damping_history: int = 5):
        self.window_s = float(window_s)
        self.angle_trend = LambdaTrend(window_s, min_points=5, min_span_s=0.2)
        self.lam_hist: deque[tuple[float, float, float]] = deque(maxlen=4000)  # (t, lam, angle)
        self._z_hist: deque[float] = deque(maxlen=damping_history)

    def clear(self) -> None:
        self.angle_trend.clear()
        self.lam_hist.clear()
        self._z_hist.clear()

    def update(self, stamp: float, lam: float, angle: float, min_damping: float) -> dict[str, float]:
        """Add one identification; returns ``lambda_cr``, ``margin``, ``margin_fraction``, ``lead_time_s``,
        ``damping_sigma``."""
        self.angle_trend.add(stamp, angle)
        self._z_hist.append(min_damping)
        sigma = float(np.std(self._z_hist, ddof=1)) if len(self._z_hist) >= 3 else math.nan
        if math.isfinite(lam):
            self.lam_hist.append((stamp, lam, angle))
        while self.lam_hist and stamp - self.lam_hist[0][0] > self.window_s:
            self.lam_hist.popleft()
        lead = self.angle_trend.time_to(0.0) if angle > 0 else 0.0
        lam_cr = math.nan
        if len(self.lam_hist) >= 5:
            arr = np.asarray(self.lam_hist)
            span = arr[:, 1].max() - arr[:, 1].min()
            if span > 0.01 * max(1.0, abs(arr[:, 1].mean())):
                line = fit_line(arr[:, 1], arr[:, 2])
                if line is not None and line[1] < 0:
                    lam_cr = -line[0] / line[1]
        margin = lam_cr - lam if math.isfinite(lam_cr) and math.isfinite(lam) else math.nan
        frac = margin / lam_cr if math.isfinite(margin) and lam_cr > 0 else math.nan
        return {"lambda_cr": lam_cr, "margin": margin, "margin_fraction": frac, "lead_time_s": lead,
                "damping_sigma": sigma}
