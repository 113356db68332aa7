"""The ``data`` estimator — operational: modes identified from the measured states alone.

From the measured states alone:
:class:`..identification.StreamingDMD` over a sliding window on the mass-weighted state
(DESIGN §2 prototype findings: Cholesky of ``M`` on displacements, the same over ``omega_1``
on velocities; rank-truncated exact DMD; oscillatory modes with damping ratio < 0.3). The
sample period is measured from the stamps; a few dropped samples are bridged, a longer gap or
a change of rate restarts the window. Defaults: 1.0 s window (2000 pairs at 2 kHz), rank 12
(twice the four modes the plant's turbulence forces, plus margin), instrumental-variable lag
of 2 samples, modes kept with -0.05 < zeta < 0.45 (faster growth is a fitting artefact; closed-loop
modes reach 0.35), and of second-mode candidates within 3 % in frequency the one least
orthogonal to mode 1 (a near-degenerate pair's order is noise). The lag matters: band-limited
turbulence is correlated with the current state,
which biases plain exact DMD (frequencies 2-6 % low, damping ratios 0.02-0.05 low, angle
errors up to 4 deg on the plant's 400 Hz turbulence); with lag 2 the bias is gone. Measured
on the plant's open-loop simulation (4x4 panel, 4 forced modes, 400 or 800 Hz cutoff, 20
overlapping windows per point): angle error mean < 1.5 deg and max < 2.5 deg over 35-85 % of
the boundary, max 4-6 deg at 90 % (near coalescence), frequencies within 4 %, damping ratios
within 0.015. Below ~25 % the in-vacuo pair 2/3 is nearly degenerate, so which of them is
"second" is ill-conditioned and single windows may err by 5-12 deg (the angle is 75-90 deg
there, far from any threshold).
Without a model there is no predicted boundary: the angle trend is extrapolated instead —
``lambda_cr`` where a line through recent (lambda, angle) reaches 0 deg (the coalescence, where
the angle vanishes), and the lead time where a line through recent (t, angle) reaches 0 deg.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..analysis.orientation import orientation_angle
from .estimates import ClockedStream, MeasuredTrends, ModalEstimate, SampleClock
from .identification import NotReady, StreamingDMD, mass_weighted_transform

__all__ = ["DataEstimator"]


class DataEstimator(ClockedStream):
    """Operational estimator: streaming DMD on measured states over a sliding window.

    ``M`` mass matrix and ``omega1`` [rad/s] define the weighting (DESIGN §2 (b));
    ``window_s`` window length [s] (converted to snapshot pairs once the sample period is
    known); ``rank``, ``decimation``, ``max_damping``, ``lag`` as :class:`StreamingDMD`;
    modes with damping ratio not above ``min_damping`` are dropped as fitting artefacts; of
    second-mode candidates within ``degenerate_tolerance`` (relative frequency) of the lowest
    one, the least orthogonal to mode 1 is taken (a near-degenerate pair's order is noise);
    ``metric`` for the angle (default M). ``trend_window_s`` for the angle/lambda trends.
    The sample period is the median stamp difference of the first ``probe`` samples; later,
    a step larger than ``gap_factor`` periods with at most ``max_bridge`` samples missing is
    bridged (counted in :attr:`bridged`), a longer one is a gap (window restarts), a step
    shorter than half a period a change of rate (period re-measured).
    """

    def __init__(self, M: np.ndarray, omega1: float, *, window_s: float = 1.0, rank: int = 12,
                 decimation: int = 1, max_damping: float = 0.45, min_damping: float = -0.05, lag: int = 2,
                 degenerate_tolerance: float = 0.03, metric: Any = None,
                 trend_window_s: float = 2.0, gap_factor: float = 1.5, max_bridge: int = 10, probe: int = 8):
        if not window_s > 0:
            raise ValueError(f"window must be positive [s], got {window_s}")
        self.transform = mass_weighted_transform(M, omega1)
        self.n = self.transform.n
        self.window_s = float(window_s)
        if not min_damping < max_damping:
            raise ValueError(f"min_damping ({min_damping:g}) must be below max_damping ({max_damping:g})")
        self.min_damping = float(min_damping)
        if not 0 <= degenerate_tolerance < 1:
            raise ValueError(f"degenerate_tolerance must be in [0, 1), got {degenerate_tolerance:g}")
        self.degenerate_tolerance = float(degenerate_tolerance)
        self.kw = {"rank": int(rank), "decimation": int(decimation), "max_damping": float(max_damping),
                   "lag": int(lag)}
        # validate now (raises ValueError with the reason)
        StreamingDMD(1e-3, transform=self.transform, window=4, **self.kw)
        self.metric = metric
        # A few dropped samples are bridged (one corrupted pair of ~window; measured: up to 3 % dropped
        # samples move the angle by < 0.5 deg) rather than the window lost.
        self.clock = SampleClock(gap_factor=gap_factor, max_bridge=max_bridge, probe=probe, what="state",
                                 window="DMD window")
        self.trends = MeasuredTrends(trend_window_s)
        self.trend_window_s = float(trend_window_s)
        self.dmd: StreamingDMD | None = None
        self.samples = 0
        self.identifications = 0

    def reset(self, keep_period: bool = True) -> None:
        """Forget the window (and the sample period unless ``keep_period``)."""
        if not keep_period:
            self.dmd = None
        elif self.dmd is not None:
            self.dmd.reset()
        self.clock.reset(keep_period)
        self.trends.clear()

    @property
    def ready(self) -> bool:
        return self.dmd is not None and self.dmd.ready

    @property
    def fill(self) -> float:
        """Fraction of the window filled (0..1)."""
        if self.dmd is None:
            return 0.0
        return min(1.0, self.dmd.n_pairs / self.dmd.min_pairs)

    def _start(self, dt: float) -> None:
        window = max(2, round(self.window_s / (dt * self.kw["decimation"])))
        self.dmd = StreamingDMD(dt, transform=self.transform, window=window, metric=self.metric, **self.kw)

    sample_name = "states"

    def _width(self) -> int:
        return self.n

    def _window(self) -> StreamingDMD | None:
        return self.dmd

    def _drop_window(self) -> None:
        self.dmd = None

    def estimate(self, stamp: float, lam: float = math.nan) -> tuple[ModalEstimate | None, str]:
        """Identify over the current window: (estimate, "") or (None, reason it has none)."""
        if self.dmd is None:
            return None, "measuring the state sample period"
        try:
            res = self.dmd.identify()
        except NotReady as exc:
            return None, f"filling the window ({exc})"
        self.identifications += 1
        # Growth faster than zeta = min_damping is not physical in a bounded window (zeta = -0.05 at
        # 300 Hz grows e^94 over 1 s, long past the plant's divergence guard): such DMD eigenvalues
        # are fitting artefacts (seen under feedback, zeta -0.09 .. -0.47). Real flutter onset shows
        # as -0.05 < zeta < error_damping.
        keep = np.flatnonzero(res.damping_ratios > self.min_damping)
        if len(keep) < 2:
            return None, (f"fewer than two oscillatory modes identified with {self.min_damping:g} < zeta < "
                          f"{self.kw['max_damping']:g} ({len(keep)} of {res.n_modes})")
        i, j = int(keep[0]), int(keep[1])
        metric = self.dmd.metric
        angle = orientation_angle(res.mode_shapes[:, i], res.mode_shapes[:, j], metric)
        # Nearly degenerate second mode (the in-vacuo pair 2/3 of a square panel): which of the two
        # is "lower" is within the identification noise, so take the one coupled to mode 1 (the
        # least orthogonal: the flutter partner) among those within degenerate_tolerance of it.
        f_j = res.frequencies_hz[j]
        for k in keep[2:]:
            k = int(k)
            if abs(res.frequencies_hz[k] - f_j) > self.degenerate_tolerance * f_j:
                break
            a_k = orientation_angle(res.mode_shapes[:, i], res.mode_shapes[:, k], metric)
            if a_k < angle:
                j, angle = k, a_k
        f = (float(res.frequencies_hz[i]), float(res.frequencies_hz[j]))
        z = (float(res.damping_ratios[i]), float(res.damping_ratios[j]))
        if not all(math.isfinite(v) for v in (angle, *f, *z)):
            return None, "identification produced non-finite numbers"
        tr = self.trends.update(stamp, lam, angle, min(z))
        info = {"window_s": self.dmd.window_seconds, "window_pairs": float(self.dmd.n_pairs),
                "sample_period_s": float(self.dt), "modes_identified": float(res.n_modes),
                "angle_rate_deg_per_s": self.trends.angle_trend.rate}
        return (ModalEstimate("data", stamp, angle, f, z, lam=lam,
                              boundary="coalescence extrapolated from the angle trend (angle -> 0)",
                              lambda_rate=math.nan, loop="measured", info=info, **tr), "")
