"""Warnings: OK / WARN / ERROR from one estimator's estimates, with hysteresis, and their combination.

Warnings (:class:`WarningLogic`, thresholds in :class:`Thresholds`). The default thresholds
come from the angle-versus-lambda curve of the default 4x4 ``ss_square`` panel (mass metric;
aerodynamic damping is mass-proportional there, so the damped state-matrix angle equals the
undamped one below coalescence):

    lambda / lambda_s   0.50  0.60  0.70  0.75  0.80  0.85  0.90  0.93 (coalescence)  1.00
    angle [deg]         49.8  41.7  33.3  28.8  24.0  18.5  11.3  3.1                  15.4

(lambda_s = 545.45, the damped open-loop stability boundary; coalescence at 508.6). WARN below
30 deg is reached at ~74 % of the boundary (26 % margin, ~13 s before flutter on a ramp of
11 lambda/s); ERROR below 12 deg at ~89.5 %. Hysteresis 3 deg on both (clear above 33 / 15 deg):
~3 % of the boundary in lambda, and three times the ~1 deg scatter of the ``data`` angle
over a 1 s window, so neither estimator chatters. Note the curve is not monotonic: past the
coalescence the angle rises again (15 deg at the stability boundary, more under feedback). A
rising angle while lambda keeps increasing beyond the lambda of the episode's angle minimum
is therefore *not* a recovery: the level is held (``branch hold``). Further criteria:

* damping: ERROR while the least damped of the two modes has ``zeta < error_damping``
  (default -0.01: a mode is growing — flutter in progress; -0.01 rather than 0 because the
  undamped panel at lambda = 0 sits at zeta = 0 and the identified zeta scatters by ~0.005);
  optional WARN below ``warn_damping`` (default -1: off);
* coalescence: ERROR while the two frequencies are within ``coalescence_separation``
  (default 5 %) of each other — only true past ~92 % of the boundary on the default panel,
  where the angle alone (12.5 deg at 530) would clear;
* margin (``model`` only): WARN below ``warn_margin`` (25 %) and ERROR below ``error_margin``
  (10 %) of the predicted boundary. In the open loop these agree with the angle thresholds
  (26 % / 10.5 %); under strong feedback the closed-loop angle no longer reaches small
  values before the closed-loop boundary, and the margin carries the warning.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields, replace
from typing import Any

from ..interfaces.levels import Level
from .estimates import ModalEstimate

__all__ = ["LevelChange", "Thresholds", "WarningLogic", "combine_levels", "combined_warning"]


@dataclass(frozen=True)
class Thresholds:
    """Warning thresholds (see the module docstring for the defaults' justification).

    Angles [deg]; damping ratios [-]; ``coalescence_separation`` relative frequency
    separation; margins as fractions of the predicted boundary (model estimator only);
    ``*_hysteresis`` added to a threshold to clear the level; ``branch_tolerance`` relative
    lambda tolerance of the branch hold.
    """

    warn_angle: float = 30.0
    error_angle: float = 12.0
    angle_hysteresis: float = 3.0
    warn_damping: float = -1.0
    error_damping: float = -0.01
    damping_hysteresis: float = 0.005
    coalescence_separation: float = 0.05
    warn_margin: float = 0.25
    error_margin: float = 0.10
    margin_hysteresis: float = 0.02
    branch_tolerance: float = 0.005
    warn_amplitude: float = 0.001
    error_amplitude: float = 0.005
    damping_sigmas: float = 1.0

    def __post_init__(self) -> None:
        reason = self.problem()
        if reason:
            raise ValueError(reason)

    def problem(self) -> str | None:
        """Reason these thresholds are inconsistent, or None."""
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                return f"{f.name} must be a finite number, got {v!r}"
        if not 0 <= self.error_angle < self.warn_angle <= 90:
            return (f"angle thresholds need 0 <= error_angle < warn_angle <= 90 deg, "
                    f"got error_angle={self.error_angle:g}, warn_angle={self.warn_angle:g}")
        if not 0 <= self.angle_hysteresis < 90:
            return f"angle_hysteresis must be in [0, 90) deg, got {self.angle_hysteresis:g}"
        if not -1 <= self.warn_damping <= 1 or not -1 <= self.error_damping <= 1:
            return "damping thresholds must lie in [-1, 1] (damping ratios)"
        if self.warn_damping > -1 and self.error_damping > self.warn_damping:
            return (f"error_damping ({self.error_damping:g}) must not exceed warn_damping "
                    f"({self.warn_damping:g}) unless warn_damping = -1 (off)")
        if self.damping_sigmas < 0:
            return f"damping_sigmas must be >= 0, got {self.damping_sigmas:g}"
        if self.damping_hysteresis < 0 or self.margin_hysteresis < 0 or self.branch_tolerance < 0:
            return "hysteresis values and branch_tolerance must be >= 0"
        if not 0 <= self.coalescence_separation < 1:
            return f"coalescence_separation must be in [0, 1), got {self.coalescence_separation:g}"
        if not 0 < self.warn_amplitude <= self.error_amplitude:
            return (f"amplitudes need 0 < warn_amplitude <= error_amplitude [m], got warn_amplitude="
                    f"{self.warn_amplitude:g}, error_amplitude={self.error_amplitude:g}")
        if not 0 <= self.error_margin <= self.warn_margin < 1:
            return (f"margins need 0 <= error_margin <= warn_margin < 1 (fractions of the boundary), "
                    f"got error_margin={self.error_margin:g}, warn_margin={self.warn_margin:g}")
        return None

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any], prefix: str = "") -> Thresholds:
        """From e.g. ROS parameter values ``{prefix + field: value}`` (missing fields: defaults)."""
        kw = {f.name: float(values[prefix + f.name]) for f in fields(cls) if prefix + f.name in values}
        return cls(**kw)

    def with_(self, **kw: float) -> Thresholds:
        return replace(self, **kw)


@dataclass(frozen=True)
class LevelChange:
    """A level change of one warning logic: ``old`` -> ``new`` at sim time ``stamp``, with the reason."""

    stamp: float
    estimator: str
    old: Level
    new: Level
    reason: str
    estimate: ModalEstimate


def _lam_text(est: ModalEstimate) -> str:
    if not math.isfinite(est.lam):
        return ""
    s = f"lambda {est.lam:.1f}"
    if math.isfinite(est.lambda_cr) and est.lambda_cr > 0 and est.estimator == "model":
        s += f" = {100 * est.lam / est.lambda_cr:.1f} % of the {est.boundary.split(' (')[0]} boundary " \
             f"{est.lambda_cr:.2f}"
    if est.lead_time_s == est.lead_time_s and math.isfinite(est.lead_time_s):
        s += f", lead time {est.lead_time_s:.2f} s"
    return s


class WarningLogic:
    """OK / WARN / ERROR from one estimator's estimates, with hysteresis and the branch hold.

    :meth:`update` returns a :class:`LevelChange` when the level changes (else None);
    :attr:`level`, :attr:`reason` hold the current state. ``use_margin``: apply the margin
    criteria (the model estimator, whose boundary is a prediction, not an extrapolation).
    ``persistence``: updates in a row that must indicate a higher level before it is raised (the
    identified modes of single windows scatter; a level is lowered with hysteresis only). The
    measured-response criteria (amplitude, frozen state) raise at once: they are measurements.
    """

    def __init__(self, estimator: str, thresholds: Thresholds | None = None, use_margin: bool = False,
                 persistence: int = 1):
        self.estimator = estimator
        self.thresholds = thresholds or Thresholds()
        self.use_margin = use_margin
        if persistence < 1:
            raise ValueError(f"persistence must be >= 1 update, got {persistence}")
        self.persistence = int(persistence)
        self._raise_count = 0
        #: apply the criteria on the two lowest modes, angle and frequency coalescence (they say nothing about a
        #: closed loop, whose critical mode crosses alone and whose modes may sit close without any flutter:
        #: there the margin, the damping and the measured amplitude decide)
        self.use_pair_criteria = True
        self.level = Level.OK
        self.reason = "no estimate yet"
        self.last: ModalEstimate | None = None
        self._min_angle = math.inf
        self._lam_at_min = math.nan
        self.changes = 0

    def reset(self) -> LevelChange | None:
        """Back to OK (e.g. the state stream restarted); returns the change if there was one."""
        old = self.level
        self.level, self._min_angle, self._lam_at_min = Level.OK, math.inf, math.nan
        self._raise_count = 0
        self.reason = "reset"
        if old != Level.OK and self.last is not None:
            self.changes += 1
            return LevelChange(self.last.stamp, self.estimator, old, Level.OK, "reset: the estimator restarted",
                               self.last)
        return None

    def new_episode(self) -> None:
        """The analysed system changed (e.g. the loop was closed or opened): the angle history of the
        current episode (branch hold) no longer applies; the level is re-judged at the next update."""
        self._min_angle, self._lam_at_min = math.inf, math.nan

    def _criteria(self, est: ModalEstimate) -> dict[Level, list[str]]:
        """Reasons holding each level (given the previous level: hysteresis and branch hold)."""
        th, prev = self.thresholds, self.level
        out: dict[Level, list[str]] = {Level.WARN: [], Level.ERROR: []}
        a = est.angle_deg
        past_min = (prev >= Level.WARN and math.isfinite(est.lam) and math.isfinite(self._lam_at_min)
                    and est.lam > self._lam_at_min + th.branch_tolerance * max(1.0, abs(self._lam_at_min)))
        for lvl, thr in ((Level.WARN, th.warn_angle), (Level.ERROR, th.error_angle)):
            if not self.use_pair_criteria:
                break
            if a < thr:
                out[lvl].append(f"angle {a:.1f} deg below the {lvl.name} threshold {thr:g} deg")
            elif prev >= lvl and a < thr + th.angle_hysteresis:
                out[lvl].append(f"angle {a:.1f} deg not yet back above {thr + th.angle_hysteresis:g} deg "
                                f"({lvl.name} threshold {thr:g} + hysteresis {th.angle_hysteresis:g})")
            elif prev >= lvl and past_min:
                out[lvl].append(f"angle {a:.1f} deg rising again while lambda {est.lam:.1f} keeps increasing past "
                                f"the angle minimum {self._min_angle:.1f} deg at lambda {self._lam_at_min:.1f} "
                                "(post-coalescence branch, not a recovery)")
        z = est.min_damping
        sigma = est.damping_sigma if math.isfinite(est.damping_sigma) else 0.0
        z_conf = z + th.damping_sigmas * sigma  # below a threshold only when confidently so
        for lvl, thr in ((Level.WARN, th.warn_damping), (Level.ERROR, th.error_damping)):
            if thr <= -1:
                continue
            if z_conf < thr:
                out[lvl].append(f"damping ratio {z:.4f}" + (f" +- {sigma:.4f}" if sigma else "")
                                + f" below the {lvl.name} threshold {thr:g}"
                                + (" (a mode is growing: flutter)" if z < 0 else ""))
            elif prev >= lvl and z < thr + th.damping_hysteresis:
                out[lvl].append(f"damping ratio {z:.4f} not yet back above {thr + th.damping_hysteresis:g}")
        amp = est.amplitude_m
        if math.isfinite(amp):
            for lvl, thr in ((Level.WARN, th.warn_amplitude), (Level.ERROR, th.error_amplitude)):
                if amp > thr:
                    out[lvl].append(f"measured deflection max |w| = {1e3 * amp:.3g} mm above the {lvl.name} "
                                    f"threshold {1e3 * thr:g} mm (the response is growing)")
        if est.frozen:
            out[Level.ERROR].append("the measured state is frozen (identical samples: the plant holds after a "
                                    "divergence)")
        sep = est.frequency_separation
        if th.coalescence_separation > 0 and self.use_pair_criteria:
            if sep < th.coalescence_separation:
                out[Level.ERROR].append(f"the two lowest modes have coalesced: {est.frequencies_hz[0]:.1f} and "
                                        f"{est.frequencies_hz[1]:.1f} Hz are {100 * sep:.1f} % apart "
                                        f"(< {100 * th.coalescence_separation:g} %)")
            elif prev >= Level.ERROR and sep < th.coalescence_separation * 1.2:
                out[Level.ERROR].append(f"frequencies only {100 * sep:.1f} % apart (clears above "
                                        f"{120 * th.coalescence_separation:g} %)")
        if self.use_margin and math.isfinite(est.margin_fraction):
            mf = est.margin_fraction
            for lvl, thr in ((Level.WARN, th.warn_margin), (Level.ERROR, th.error_margin)):
                if mf < thr:
                    out[lvl].append(f"margin {100 * mf:.1f} % of the predicted boundary {est.lambda_cr:.1f} "
                                    f"below the {lvl.name} threshold {100 * thr:g} %")
                elif prev >= lvl and mf < thr + th.margin_hysteresis:
                    clear = 100 * (thr + th.margin_hysteresis)
                    out[lvl].append(f"margin {100 * mf:.1f} % not yet back above {clear:g} %")
        return out

    def update(self, est: ModalEstimate) -> LevelChange | None:
        crit = self._criteria(est)
        self.last = est
        if crit[Level.ERROR]:
            new, reasons = Level.ERROR, crit[Level.ERROR]
        elif crit[Level.WARN]:
            new, reasons = Level.WARN, crit[Level.WARN]
        else:
            new, reasons = Level.OK, []
        measured = est.frozen or (math.isfinite(est.amplitude_m) and est.amplitude_m > self.thresholds.warn_amplitude)
        if new > self.level and not measured and self.persistence > 1:
            self._raise_count += 1
            if self._raise_count < self.persistence:  # not yet persistent: keep the level
                new, reasons = self.level, [f"{r} (for {self._raise_count} of {self.persistence} updates)"
                                            for r in reasons] if self.level > Level.OK else []
        else:
            self._raise_count = 0
        # track the angle minimum of the current episode (for the branch hold)
        if new >= Level.WARN:
            if est.angle_deg < self._min_angle:
                self._min_angle, self._lam_at_min = est.angle_deg, est.lam
        else:
            self._min_angle, self._lam_at_min = math.inf, math.nan
        where = _lam_text(est)
        if new == Level.OK:
            text = (f"angle {est.angle_deg:.1f} deg, damping {est.min_damping:.3f}: all criteria clear"
                    + (f" ({where})" if where else ""))
        else:
            text = "; ".join(reasons) + (f" ({self.estimator} estimator, {where})" if where else
                                         f" ({self.estimator} estimator)")
        old = self.level
        self.level, self.reason = new, text
        if new == old:
            return None
        self.changes += 1
        verb = "raised" if new > old else "lowered"
        return LevelChange(est.stamp, self.estimator, old, new, f"{new.name} ({verb} from {old.name}): {text}", est)


def combine_levels(levels: Sequence[Level]) -> Level:
    """The worst level (OK if none)."""
    return max(levels, default=Level.OK)


def combined_warning(logics: Mapping[str, WarningLogic],
                     change: LevelChange | None) -> tuple[Level, str | None, str]:
    """Combined level of several estimators' warning logics, its source and its reason in words.

    The source is the estimator whose ``change`` produced the new level, else the first at the
    worst level; the reason reads ``[<source> estimator] <why>``. Used by the monitor node and by
    ``panel-flutter evaluate`` so both combine identically.
    """
    level = combine_levels([lg.level for lg in logics.values()])
    src = None
    if change is not None and change.estimator in logics and change.new == level:
        src = change.estimator
    else:
        src = next((k for k, lg in logics.items() if lg.level == level), None)
    reason = (change.reason if change is not None and src == change.estimator
              else f"{level.name}: {logics[src].reason}" if src else level.name)
    return level, src, (f"[{src} estimator] {reason}" if src else reason)
