"""The ``sensors`` estimator — output-only: the monitored pair identified from the sensor channels alone.

What a wind-tunnel panel offers: a handful of accelerometers or strain gauges (the ``sensors`` topic),
no state. Over a sliding window of the channels, :class:`~.ssi.StreamingSSI` (covariance-driven
stochastic subspace identification on running correlation sums) identifies the lightly damped modes
with their order scatter; :class:`~.ssi.PairTracker` follows the monitored pair from update to update
(a window that misses a mode of the pair gives no estimate instead of pairing its neighbours); the
orientation angle of the pair is the mass-metric angle of their expansions on the first
``min(l, projection_modes)`` in-vacuo modes (:class:`~.ssi.ModalProjection`, SEREP-like; assumptions
in :mod:`.ssi`) or, with ``angle = 'sensor'``, the angle between the channel shapes. The stream is
handled as the data estimator's (:class:`~.estimates.SampleClock`: the sample period probed from the
stamps, a few dropped samples bridged, a gap or a rate change restarts the window) and the same
measured trends give the extrapolated boundary, the lead time and the damping confidence
(:class:`~.estimates.MeasuredTrends`). Measured accuracy: docs/sensors.md.

It needs the sensors' description (layout, kinds, positions) bound to the panel model
(:class:`~panel_flutter_ros.model.sensors.SensorModel`) for the SEREP projection; the flight condition
is not needed.
"""

from __future__ import annotations

import math
from typing import Any

from ..model.panel import PanelModel
from ..model.sensors import SensorModel
from .estimates import ClockedStream, MeasuredTrends, ModalEstimate, SampleClock
from .ssi import ModalProjection, NotReady, PairTracker, StabilizationSettings, StreamingSSI

__all__ = ["ANGLES", "SensorEstimator"]

#: which angle the estimator reports
ANGLES = ("serep", "sensor")


class SensorEstimator(ClockedStream):
    """Output-only estimator on ``sensors`` (l channels): streaming SSI-cov, pair tracking, SEREP angle.

    ``window_s`` sliding window [s] (samples once the period is known), ``block_rows`` p of the
    block Hankel matrix, modes kept with ``min_damping < zeta < max_damping``; ``angle`` ``serep``
    or ``sensor``; ``projection_modes`` the cap on the SEREP basis (``r = min(l, projection_modes)``);
    tracker ``max_jump`` (relative frequency per update), ``min_mac``, ``max_misses``;
    ``trend_window_s`` for the trends; stream handling ``gap_factor``, ``max_bridge``, ``probe``.
    """

    def __init__(self, model: PanelModel, sensors: SensorModel, *, window_s: float = 1.0, block_rows: int = 8,
                 max_damping: float = 0.45, min_damping: float = -0.05, angle: str = "serep",
                 projection_modes: int = 6, max_jump: float = 0.15, min_mac: float = 0.5, max_misses: int = 5,
                 trend_window_s: float = 2.0, gap_factor: float = 1.5, max_bridge: int = 10, probe: int = 8):
        if not window_s > 0:
            raise ValueError(f"window must be positive [s], got {window_s}")
        if angle not in ANGLES:
            raise ValueError(f"angle must be one of {', '.join(ANGLES)}, got {angle!r}")
        if not min_damping < max_damping:
            raise ValueError(f"min_damping ({min_damping:g}) must be below max_damping ({max_damping:g})")
        if sensors.n_dof != model.n_dof:
            raise ValueError("the sensor model belongs to another panel model (DOF count differs)")
        self.sensors = sensors
        self.l = sensors.n_channels
        if self.l < 2:
            raise ValueError(f"output-only identification of a mode pair needs >= 2 channels, the layout has {self.l}")
        self.window_s = float(window_s)
        self.block_rows = int(block_rows)
        self.angle = angle
        self.stabilization = StabilizationSettings(min_damping=float(min_damping), max_damping=float(max_damping))
        r = min(self.l, int(projection_modes))
        _, Phi = model.lowest_modes(r)
        self.projection = ModalProjection(sensors, Phi[:, :r])
        self.tracker = PairTracker(self.projection if angle == "serep" else None, max_jump=max_jump, min_mac=min_mac,
                                   max_misses=max_misses, min_damping=min_damping)
        self.trends = MeasuredTrends(trend_window_s)
        self.clock = SampleClock(gap_factor=gap_factor, max_bridge=max_bridge, probe=probe, what="sensors",
                                 window="SSI window")
        self.kinds = list(sensors.layout.kinds)
        # validate now (raises ValueError with the reason): a window of at least 8 samples
        StreamingSSI(1e-3, self.l, window=max(8, 4 * self.block_rows + 1), block_rows=self.block_rows,
                     stabilization=self.stabilization)
        self.ssi: StreamingSSI | None = None
        self.samples = 0
        self.identifications = 0

    # ..................................................................... stream
    @property
    def ready(self) -> bool:
        return self.ssi is not None and self.ssi.ready

    @property
    def fill(self) -> float:
        """Fraction of the window filled (0..1)."""
        return 0.0 if self.ssi is None else min(1.0, self.ssi.n_samples / self.ssi.min_samples)

    def reset(self, keep_period: bool = True) -> None:
        """Forget the window, the tracked pair and the trends (and the sample period unless ``keep_period``)."""
        if not keep_period:
            self.ssi = None
        elif self.ssi is not None:
            self.ssi.reset()
        self.clock.reset(keep_period)
        self.tracker.reset()
        self.trends.clear()

    def _start(self, dt: float) -> None:
        window = max(4 * self.block_rows + 1, round(self.window_s / dt))
        self.ssi = StreamingSSI(dt, self.l, window=window, block_rows=self.block_rows,
                                stabilization=self.stabilization, kinds=self.kinds)

    sample_name = "sensor samples"

    def _width(self) -> int:
        return self.l

    def _window(self) -> StreamingSSI | None:
        return self.ssi

    def _drop_window(self) -> None:
        self.ssi = None

    def _restarted(self) -> None:
        self.tracker.reset()

    # ..................................................................... estimate
    def estimate(self, stamp: float, lam: float = math.nan) -> tuple[ModalEstimate | None, str]:
        """Identify over the current window: (estimate, "") or (None, reason it has none)."""
        if self.ssi is None:
            return None, "measuring the sensor sample period"
        try:
            res = self.ssi.identify()
        except NotReady as exc:
            return None, f"filling the window ({exc})"
        self.identifications += 1
        pair = self.tracker.update(res)
        if pair is None:
            why = (f"{len(res.modes)} stable mode(s) identified" if self.tracker.last is None
                   else f"the tracked pair ({self.tracker.last.frequencies_hz[0]:.1f}, "
                        f"{self.tracker.last.frequencies_hz[1]:.1f} Hz) was not identified in this window "
                        f"({self.tracker.misses} in a row)")
            return None, f"no mode pair: {why}"
        angle = pair.angle_serep_deg if self.angle == "serep" else pair.angle_sensor_deg
        f = pair.frequencies_hz
        z = pair.damping_ratios
        if angle is None or not all(math.isfinite(v) for v in (angle, *f, *z)):
            return None, "identification produced non-finite numbers"
        tr = self.trends.update(stamp, lam, float(angle), min(z))
        info: dict[str, Any] = {
            "window_s": self.ssi.window_seconds, "window_samples": float(self.ssi.n_samples),
            "sample_period_s": float(self.dt), "modes_identified": float(len(res.modes)),
            "angle_sensor_deg": float(pair.angle_sensor_deg),
            "angle_serep_deg": math.nan if pair.angle_serep_deg is None else float(pair.angle_serep_deg),
            "serep_residual": math.nan if pair.serep_residual is None else float(pair.serep_residual),
            "frequency_std_1_hz": pair.first.frequency_std_hz, "frequency_std_2_hz": pair.second.frequency_std_hz,
            "damping_std_1": pair.damping_std[0], "damping_std_2": pair.damping_std[1],
            "tracker_restarts": float(self.tracker.restarts), "angle_rate_deg_per_s": self.trends.angle_trend.rate,
        }
        return (ModalEstimate("sensors", stamp, float(angle), (float(f[0]), float(f[1])), (float(z[0]), float(z[1])),
                              lam=lam, boundary="coalescence extrapolated from the angle trend (angle -> 0)",
                              lambda_rate=math.nan, loop="measured", info=info, **tr), "")
