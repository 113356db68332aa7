"""The monitor's settings (ROS parameters of the ``monitor`` node, ``--param`` of ``evaluate``).

One spec (:data:`MONITOR_SETTINGS`): defaults, bounds, units, meaning. The ROS node declares it
as parameters; ``panel-flutter evaluate`` starts from the same defaults, so an offline evaluation
runs exactly what a default monitor runs.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import fields
from typing import Any

from ..analysis.orientation import METRICS
from ..model.bounds import MAX_DISPLACEMENT
from ..model.factory import PANEL_SETTINGS
from ..settings import Setting
from .sensor_estimator import ANGLES
from .warnings import Thresholds

__all__ = ["ESTIMATORS", "MONITOR_SETTINGS", "PROTECTIONS", "WARNING_SOURCES", "check_monitor_settings",
           "thresholds_from", "warning_estimators"]

ESTIMATORS = ("model", "data", "sensors")
#: ``warning_source`` values and the estimators each combines (``both``: the model and the full-state data
#: estimator, the suite's default before the sensors estimator; ``measured``: the model-free ones)
WARNING_SOURCES: dict[str, tuple[str, ...]] = {
    "both": ("model", "data"), "all": ESTIMATORS, "measured": ("data", "sensors"),
    **{k: (k,) for k in ESTIMATORS}}


def warning_estimators(source: str) -> tuple[str, ...]:
    """The estimators a ``warning_source`` value combines."""
    return WARNING_SOURCES[source]

_TH = Thresholds()
MONITOR_SETTINGS: dict[str, Setting] = {
    **PANEL_SETTINGS,
    "mach": Setting(-1.0, "Mach number the model estimator assumes (match the plant's); <= 0: from the panel file",
                    hi=50.0, read_only=True),
    "speed_of_sound": Setting(-1.0, "speed of sound the model estimator assumes; <= 0: from the panel file",
                              "m/s", hi=1e4, read_only=True),
    "metric": Setting("mass", "orientation-angle inner product", choices=METRICS),
    "model.enabled": Setting(True, "run the model estimator (eigen-analysis of the panel model at the measured "
                             "lambda)"),
    "model.update_rate": Setting(20.0, "model estimator updates per second of sim time", "Hz", lo=0.1, hi=2000.0),
    "model.lambda_tolerance": Setting(0.05, "reuse the last eigen-analysis while lambda moved less than this",
                                      lo=0.0),
    "data.enabled": Setting(True, "run the data estimator (streaming DMD on the measured states)"),
    "data.update_rate": Setting(10.0, "data estimator identifications per second of sim time", "Hz",
                                lo=0.1, hi=1000.0),
    "data.window": Setting(1.0, "sliding window of the data estimator", "s", lo=0.005, hi=60.0),
    "data.rank": Setting(12, "DMD truncation rank (>= 4; cover twice the number of excited modes)", lo=4, hi=4096),
    "data.decimation": Setting(1, "use every k-th state sample", lo=1, hi=1000),
    "data.max_damping": Setting(0.45, "keep identified oscillatory modes with damping ratio below this "
                                "(closed-loop modes reach 0.35)", lo=0.0, lo_open=True, hi=1.0),
    "data.min_damping": Setting(-0.05, "drop identified modes growing faster than this damping ratio (fitting "
                                "artefacts)", lo=-1.0, hi=0.0),
    "data.lag": Setting(2, "instrumental-variable lag in samples (0: plain exact DMD, biased by coloured "
                        "turbulence)", lo=0, hi=1000),
    "data.max_bridge": Setting(10, "bridge up to this many dropped state samples; a longer gap restarts the "
                               "window", lo=0, hi=1000),
    "sensors.enabled": Setting(True, "run the sensors estimator (output-only: streaming SSI-cov on the sensors topic, "
                               "needs the plant's sensors/layout)"),
    "sensors.update_rate": Setting(10.0, "sensors estimator identifications per second of sim time", "Hz", lo=0.1,
                                   hi=1000.0),
    "sensors.window": Setting(1.0, "sliding window of the sensors estimator", "s", lo=0.005, hi=60.0),
    "sensors.block_rows": Setting(8, "block rows p of the SSI-cov Hankel matrix (lags 1..2p-1; model orders up to "
                                  "min(p l - l, 32))", lo=2, hi=64),
    "sensors.max_damping": Setting(0.45, "keep identified modes with damping ratio below this", lo=0.0, lo_open=True,
                                   hi=1.0),
    "sensors.min_damping": Setting(-0.05, "drop identified modes growing faster than this damping ratio", lo=-1.0,
                                   hi=0.0),
    "sensors.angle": Setting("serep", "angle of the sensors estimator: serep (mass-metric angle of the expansions on "
                             "the first in-vacuo modes) or sensor (channel shapes, translation metric at the sensors)",
                             choices=ANGLES),
    "sensors.projection_modes": Setting(6, "SEREP basis: the first min(channels, this) in-vacuo modes", lo=2, hi=64),
    "sensors.max_jump": Setting(0.15, "pair tracking: largest relative frequency change of a mode between updates",
                                lo=0.0, lo_open=True, hi=1.0, hi_open=True),
    "sensors.min_mac": Setting(0.5, "pair tracking: smallest MAC of a mode's channel shape between updates", lo=0.0,
                               hi=1.0),
    "sensors.max_misses": Setting(5, "pair tracking: start over after this many windows in a row missing the pair",
                                  lo=1, hi=1000),
    "sensors.max_bridge": Setting(10, "bridge up to this many dropped sensor samples; a longer gap restarts the window",
                                  lo=0, hi=1000),
    "sensors.persistence": Setting(3, "sensors estimator: updates in a row that must indicate a higher level before "
                                   "it is raised", lo=1, hi=100),
    "angle_source": Setting("model", "estimator whose angle goes to monitor/angle", choices=ESTIMATORS),
    "warning_source": Setting("both", "estimators whose levels make monitor/warning (the worst of them): both (model "
                              "and data), all, measured (data and sensors), model, data or sensors",
                              choices=tuple(WARNING_SOURCES)),
    "warn_angle": Setting(_TH.warn_angle, "WARN below this orientation angle", "deg", lo=0.0, hi=90.0),
    "error_angle": Setting(_TH.error_angle, "ERROR below this orientation angle", "deg", lo=0.0, hi=90.0),
    "angle_hysteresis": Setting(_TH.angle_hysteresis, "a level clears when the angle is this far above its "
                                "threshold", "deg", lo=0.0, hi=89.0),
    "warn_damping": Setting(_TH.warn_damping, "WARN below this damping ratio of the two modes (-1: off)",
                            lo=-1.0, hi=1.0),
    "error_damping": Setting(_TH.error_damping, "ERROR below this damping ratio (negative: a growing mode)",
                             lo=-1.0, hi=1.0),
    "damping_hysteresis": Setting(_TH.damping_hysteresis, "damping-ratio hysteresis", lo=0.0, hi=1.0),
    "coalescence_separation": Setting(_TH.coalescence_separation, "ERROR while the two frequencies are closer "
                                      "than this fraction (0: off)", lo=0.0, hi=1.0, hi_open=True),
    "warn_margin": Setting(_TH.warn_margin, "model estimator: WARN below this margin to the predicted boundary "
                           "(fraction of lambda_cr)", lo=0.0, hi=1.0, hi_open=True),
    "error_margin": Setting(_TH.error_margin, "model estimator: ERROR below this margin (fraction of lambda_cr)",
                            lo=0.0, hi=1.0, hi_open=True),
    "margin_hysteresis": Setting(_TH.margin_hysteresis, "margin hysteresis (fraction of lambda_cr)", lo=0.0,
                                 hi=1.0),
    "branch_tolerance": Setting(_TH.branch_tolerance, "relative lambda tolerance of the post-coalescence branch "
                                "hold", lo=0.0, hi=1.0),
    "warn_amplitude": Setting(_TH.warn_amplitude, "WARN while the measured deflection max |w| exceeds this (a growing "
                              "response: measured, no model needed)", "m", lo=0.0, lo_open=True, hi=1.0),
    "error_amplitude": Setting(_TH.error_amplitude, "ERROR while max |w| exceeds this (the plant's divergence guard "
                               "holds at 0.01 m)", "m", lo=0.0, lo_open=True, hi=1.0),
    "damping_sigmas": Setting(_TH.damping_sigmas, "a damping criterion holds only when the damping ratio is below "
                              "its threshold by this many standard deviations of its recent scatter (data estimator)",
                              lo=0.0, hi=10.0),
    "frozen_samples": Setting(200, "ERROR when this many consecutive states are identical and nonzero (a plant "
                              "holding after divergence)", lo=2, hi=1_000_000),
    "data.persistence": Setting(3, "data estimator: updates in a row that must indicate a higher level before it is "
                                "raised (single windows scatter)", lo=1, hi=100),
    "closed_loop.window": Setting(0.1, "evidence window of the closed-loop check (applied commands vs the design's "
                                  "gain on the measured states)", "s", lo=0.005, hi=10.0),
    "closed_loop.min_similarity": Setting(0.8, "applied voltages must follow the design's state feedback with at "
                                          "least this cosine similarity for the loop to count as closed", lo=0.0,
                                          hi=1.0),
    "closed_loop.max_lag": Setting(16, "largest loop delay the check tries [state periods]", lo=0, hi=1000),
    "closed_loop.hold": Setting(2.0, "a closed verdict is kept this long while states are lost but the plant keeps "
                                "applying nonzero voltages (no contrary evidence)", "s", lo=0.0, hi=10.0),
    "trend_window": Setting(2.0, "history used for the lambda/angle trends and lead times", "s", lo=0.05,
                            hi=600.0),
    "follow_controller": Setting(True, "analyse the closed loop of an enabled controller design (controller/design)"),
    "flight_timeout": Setting(1.0, "process states without a flight-condition sample covering them once the "
                              "state stream is this far ahead of the newest one", "s", lo=0.0, hi=60.0),
    "lambda_max": Setting(-1.0, "flight conditions above this lambda are rejected as faults and reported (<= 0: "
                          "the plant's default, 10x the two-mode estimate; set it to the plant's lambda_max)"),
    "max_displacement": MAX_DISPLACEMENT,
}

#: what a peer must not switch off or blunt at run time (set at start, read-only afterwards): the warning
#: thresholds and persistences, which estimators make the warning and how often they update, the frozen-plant
#: detector, the input range checks, and what lets the monitor judge the closed loop instead of the open one
#: (follow_controller and the closed-loop check: a check that always passes would raise the predicted boundary)
PROTECTIONS = (*(f.name for f in fields(Thresholds)), "model.enabled", "data.enabled", "sensors.enabled",
               "warning_source", "model.update_rate", "data.update_rate", "sensors.update_rate", "data.persistence",
               "sensors.persistence", "frozen_samples", "lambda_max", "max_displacement", "follow_controller",
               "closed_loop.window", "closed_loop.min_similarity", "closed_loop.max_lag", "closed_loop.hold")
MONITOR_SETTINGS = {k: dataclasses.replace(s, read_only=True) if k in PROTECTIONS and not s.read_only else s
                    for k, s in MONITOR_SETTINGS.items()}
assert set(PROTECTIONS) <= set(MONITOR_SETTINGS), "every protection is a setting"

_THRESHOLD_NAMES = tuple(f.name for f in fields(Thresholds))
assert set(_THRESHOLD_NAMES) <= set(MONITOR_SETTINGS), "every threshold is a setting"


def thresholds_from(values: Mapping[str, Any]) -> Thresholds:
    """The warning thresholds of a settings mapping (raises ValueError if inconsistent)."""
    return Thresholds.from_mapping(values)


def check_monitor_settings(values: Mapping[str, Any], n_dof: int | None = None) -> str | None:
    """Reason a combination of monitor settings is invalid, or None."""
    try:
        thresholds_from(values)
    except ValueError as exc:
        return str(exc)
    if n_dof is not None and int(values["data.rank"]) > 2 * n_dof:
        return f"data.rank: must be <= the state dimension {2 * n_dof}, got {values['data.rank']}"
    if not (values["model.enabled"] or values["data.enabled"] or values["sensors.enabled"]):
        return "at least one of model.enabled, data.enabled and sensors.enabled must stay true"
    for k in ("data", "sensors"):
        if not values[f"{k}.min_damping"] < values[f"{k}.max_damping"]:
            return (f"{k}.min_damping ({values[f'{k}.min_damping']:g}) must be below {k}.max_damping "
                    f"({values[f'{k}.max_damping']:g})")
    return None
