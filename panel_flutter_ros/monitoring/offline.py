"""Offline evaluation: a recorded run through the same :class:`MonitorPipeline` the live monitor runs,
compared with what the live monitor published.

:class:`RecordedRun` is plain data (the bag layer, :func:`panel_flutter_ros.bag.suite.load_run`,
fills it from a bag); :func:`evaluate_run` feeds its inputs to a pipeline in recorded order and
returns a report (angles, warnings, boundary, lead times, losses) and the pipeline's output.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..analysis.flutter import default_lambda_max
from ..interfaces.design import DesignSummary
from ..interfaces.flight import FlightSample
from ..interfaces.levels import Level
from ..interfaces.sensors import SensorDescription
from ..interfaces.state import LossCounter
from ..model.bounds import sensor_bounds, state_bounds
from ..model.panel import PanelModel
from .inputs import flight_problem
from .pipeline import MonitorPipeline, PipelineOutput, Update, WarningChange

__all__ = ["EvaluationError", "RecordedRun", "align_stream", "compare_transitions", "evaluate_run", "state_losses"]


class EvaluationError(ValueError):
    """The run cannot be evaluated (the message says why)."""


@dataclass
class RecordedRun:
    """What a bag holds for one suite namespace.

    States: accepted, non-duplicate samples in recorded order (``t_ns`` stamps, ``X`` [W; W'],
    ``log_ns`` receive times); sensor samples the same (``sensor_t_ns``, ``sensor_y`` (k, l) in the
    description's channel order, ``sensor_log_ns``; none without a ``sensors`` topic). ``events``:
    ``(state position, sensor-sample position, kind, payload)`` in recorded order — ``flight``
    (FlightSample), ``applied`` (AppliedCommand), ``design`` (DesignSummary or None), ``sensors``
    (SensorDescription), ``restart``. Recorded monitor outputs: angle streams ``{key: (log_ns, values)}``, ``warnings``
    (dicts with ``log_ns``, ``level``, ``message``, ``values``), monitor ``diagnostics`` statuses; commands
    ``(log_ns, echoed stamp [s] or nan, voltages (k, m))``.
    """

    path: Path
    namespace: str
    labels: list[str]
    t_ns: np.ndarray
    X: np.ndarray
    log_ns: np.ndarray
    events: list[tuple[int, int, str, Any]]
    state_messages: int
    duplicates: int
    rejected: dict[str, int]
    angles: dict[str, tuple[np.ndarray, np.ndarray]]
    warnings: list[dict[str, Any]]
    diagnostics: list[dict[str, Any]]
    commands: tuple[np.ndarray, np.ndarray, np.ndarray]
    topics: dict[str, str]
    flight_legacy: bool = False  # dynamic_pressure recorded as unstamped lambda (std_msgs/Float64)
    notes: list[str] = field(default_factory=list)
    sensor_t_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    sensor_y: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    sensor_log_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    sensor_messages: int = 0
    sensor_duplicates: int = 0
    sensor_rejected: dict[str, int] = field(default_factory=dict)

    @property
    def t(self) -> np.ndarray:
        return self.t_ns * 1e-9

    @property
    def has_states(self) -> bool:
        return len(self.t_ns) > 0

    @property
    def clock_ns(self) -> np.ndarray:
        """The stamps of the run's time base: the states, or the sensor samples of a sensors-only run."""
        return self.t_ns if self.has_states else self.sensor_t_ns

    @property
    def clock_log_ns(self) -> np.ndarray:
        return self.log_ns if self.has_states else self.sensor_log_ns

    @property
    def flights(self) -> list[FlightSample]:
        return [p for _, _, k, p in self.events if k == "flight"]

    @property
    def designs(self) -> list[tuple[int, DesignSummary | None]]:
        return [(i, p) for i, _, k, p in self.events if k == "design"]

    @property
    def sensor_descriptions(self) -> list[SensorDescription | None]:
        return [p for _, _, k, p in self.events if k == "sensors"]

    @property
    def restarts(self) -> list[int]:
        return [i for i, _, k, _ in self.events if k == "restart"]

    def stamp_of_log(self, log_ns: np.ndarray) -> np.ndarray:
        """Sim time [s] at given log times, interpolated on the time base's (log time, stamp) pairs."""
        clock = self.clock_ns
        if len(clock) == 0:
            return np.full(np.shape(log_ns), np.nan)
        return np.interp(np.asarray(log_ns, float), self.clock_log_ns.astype(float), clock * 1e-9)


def state_losses(t_ns: np.ndarray, restarts: Sequence[int] = ()) -> dict[str, Any]:
    """States missing from a stream of a fixed-period source (:class:`~..interfaces.state.LossCounter`,
    the counter the recorder and the live monitor use): ``restarts`` are positions where a new segment
    starts. Keys: period_s, received, missing, gaps, largest_gap_s, expected, loss_fraction ..."""
    counter = LossCounter()
    t = np.asarray(t_ns, dtype=np.int64)
    cuts = sorted({0, len(t), *(int(r) for r in restarts if 0 <= r <= len(t))})
    for a, b in itertools.pairwise(cuts):
        counter.restart()
        counter.add_many(t[a:b])
    return counter.as_dict()


@dataclass
class OfflineResult:
    """The pipeline's output over a whole run, split per estimator."""

    pipeline: MonitorPipeline
    output: PipelineOutput

    def updates(self, estimator: str) -> list[Update]:
        return [u for u in self.output.updates if u.estimator == estimator]

    @property
    def transitions(self) -> list[WarningChange]:
        return [w for w in self.output.warnings if w.old is not None or w.level != Level.OK]


def run_pipeline(run: RecordedRun, model: PanelModel, settings: Mapping[str, Any], block: int = 2000) -> OfflineResult:
    """Feed the run's inputs to a fresh :class:`MonitorPipeline` in recorded order."""
    try:
        pipe = MonitorPipeline(model, settings)
    except ValueError as exc:
        raise EvaluationError(f"monitor settings: {exc}") from None
    out = PipelineOutput()
    pos = spos = 0
    n, ns = len(run.t_ns), len(run.sensor_t_ns)
    # the live monitor's input range checks: states and sensor samples beyond the physical bounds and
    # impossible flight conditions never reach its pipeline
    s = pipe.settings
    max_displacement = float(s["max_displacement"])
    bounds = state_bounds(model, max_displacement)
    in_range = np.all(np.abs(run.X) <= bounds, axis=1) if n else np.zeros(0, bool)
    lam_max = float(s["lambda_max"]) if float(s["lambda_max"]) > 0 else default_lambda_max(model)
    y_bounds: list[np.ndarray | None] = [None]  # of the sensor description in effect

    def feed_to(end: int, send: int) -> None:
        nonlocal pos, spos
        while pos < end or spos < send:
            e, se = min(end, pos + block), min(send, spos + block)
            if e > pos:
                ok = in_range[pos:e]
                pipe.feed(run.t_ns[pos:e][ok], run.X[pos:e][ok])
            if se > spos:
                y = run.sensor_y[spos:se]
                ok = (np.ones(len(y), bool) if y_bounds[0] is None or y.shape[1] != len(y_bounds[0])
                      else np.all(np.abs(y) <= y_bounds[0], axis=1))
                pipe.feed_sensors(run.sensor_t_ns[spos:se][ok], y[ok])
            pos, spos = e, se
            out.extend(pipe.process())

    for at, sat, kind, payload in run.events:
        feed_to(min(at, n), min(sat, ns))
        if kind == "flight":
            if flight_problem(model, payload.q_pa, lam_max) is None:
                pipe.add_flight(payload)
        elif kind == "applied":
            pipe.add_applied(payload)
        elif kind == "design":
            pipe.set_design(payload)
        elif kind == "sensors":
            y_bounds[0] = None if payload is None else sensor_bounds(model, payload.kinds, max_displacement)
            pipe.set_sensors(payload)
        elif kind == "restart":
            pipe.restart()
    feed_to(n, ns)
    out.extend(pipe.process())
    return OfflineResult(pipe, out)


# ------------------------------------------------------------------------------------------ comparison
def _stats(diff: np.ndarray) -> dict[str, Any]:
    d = np.abs(np.asarray(diff, float))
    d = d[np.isfinite(d)]
    if d.size == 0:
        return {"n": 0, "mean_abs": None, "max_abs": None, "p95_abs": None}
    return {"n": int(d.size), "mean_abs": float(d.mean()), "max_abs": float(d.max()),
            "p95_abs": float(np.percentile(d, 95))}


def align_stream(offline: np.ndarray, offline_log: np.ndarray, recorded: np.ndarray, recorded_log: np.ndarray,
                 max_shift: int = 25) -> tuple[int | None, np.ndarray, np.ndarray]:
    """Pair a recorded (unstamped) angle stream with the offline updates of the same estimator.

    Both are one value per update; the recorded one may start later (the recorder started after
    the monitor) or end earlier. The shift ``d`` (recorded[j] <-> offline[j + d]) with the smallest
    median difference is taken, among shifts for which the recorded message does not precede the
    state that triggered its update by more than 50 ms of log time (causality).
    Returns (shift, recorded indices, offline indices); shift None if nothing pairs.
    """
    best: tuple[float, int] | None = None
    n_off, n_rec = len(offline), len(recorded)
    if n_off == 0 or n_rec == 0:
        return None, np.zeros(0, int), np.zeros(0, int)
    for d in range(-max_shift, max_shift + 1):
        j = np.arange(max(0, -d), min(n_rec, n_off - d))
        if len(j) < max(1, min(n_rec, n_off) // 2):
            continue
        k = j + d
        early = recorded_log[j] < offline_log[k] - 50_000_000
        if early.mean() > 0.1:
            continue
        score = float(np.median(np.abs(recorded[j] - offline[k])))
        if best is None or score < best[0] - 1e-12:
            best = (score, d)
    if best is None:
        return None, np.zeros(0, int), np.zeros(0, int)
    d = best[1]
    j = np.arange(max(0, -d), min(n_rec, n_off - d))
    return d, j, j + d


@dataclass
class Transition:
    """A combined warning change at sim time ``stamp``; ``published_s`` (recorded ones): the sim time of
    the state stream when it was recorded."""

    stamp: float
    level: int
    source: str
    reason: str
    published_s: float | None = None

    def as_dict(self) -> dict[str, Any]:
        d = {"t_s": self.stamp, "level": Level(self.level).name, "source": self.source, "reason": self.reason}
        if self.published_s is not None:
            d["published_s"] = self.published_s
        return d


def recorded_transitions(run: RecordedRun) -> list[Transition]:
    """Level changes of the recorded ``monitor/warning`` (re-publications of the same level skipped).

    STALE (no input) is the node's statement about its input, not an estimate: it is reported
    separately (:func:`recorded_stale`) and the level after it continues the estimate's sequence.
    """
    out: list[Transition] = []
    prev = None
    for w in run.warnings:
        level = int(w["level"])
        if level == Level.STALE:
            continue
        if level == prev or (prev is None and level == Level.OK):
            prev = level  # re-publications, and the first OK after start (the offline run starts OK too)
            continue
        prev = level
        src = w["values"].get("source", "none")
        # the change's own sim time; bags before it was published: the source estimate's
        stamp = _finite(w["values"].get("stamp_s", w["values"].get(f"{src}_stamp_s"))) if src != "none" else None
        out.append(Transition(math.nan if stamp is None else stamp, level, src, w["message"],
                              float(run.stamp_of_log(w["log_ns"]))))
    return out


def recorded_stale(run: RecordedRun) -> list[dict[str, Any]]:
    """When the live monitor reported STALE (sim time of the state stream then, and why)."""
    return [{"published_s": float(run.stamp_of_log(w["log_ns"])), "message": w["message"]}
            for w in run.warnings if int(w["level"]) == Level.STALE]


def compare_transitions(offline: list[Transition], recorded: list[Transition], tolerance_s: float) -> dict[str, Any]:
    same_levels = [t.level for t in offline] == [t.level for t in recorded]
    pairs = []
    for a, b in zip(offline, recorded, strict=False):
        dt = b.stamp - a.stamp if math.isfinite(a.stamp) and math.isfinite(b.stamp) else math.nan
        pairs.append({"level_offline": Level(a.level).name, "level_recorded": Level(b.level).name,
                      "t_offline_s": a.stamp, "t_recorded_s": b.stamp, "dt_s": dt,
                      "source_offline": a.source, "source_recorded": b.source})
    dts = [abs(p["dt_s"]) for p in pairs if math.isfinite(p["dt_s"])]
    max_dt = max(dts) if dts else None
    agree = same_levels and (max_dt is None or max_dt <= tolerance_s)
    return {"same_levels": same_levels, "max_abs_dt_s": max_dt, "tolerance_s": tolerance_s, "agree": agree,
            "pairs": pairs}


def _first(seq: Iterable[Any], cond: Callable[[Any], bool]) -> Any:
    for x in seq:
        if cond(x):
            return x
    return None


def _finite(x: Any) -> float | None:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def evaluate_run(run: RecordedRun, model: PanelModel, settings: Mapping[str, Any], *,
                 angle_tolerance: float = 2.0, time_tolerance: float | None = None) -> tuple[dict[str, Any],
                                                                                              OfflineResult]:
    """The report of a recorded run (see :mod:`panel_flutter_ros.cli.evaluate` for its fields)."""
    if run.has_states and sorted(model.labels) != sorted(run.labels):
        raise EvaluationError(
            f"the recorded state has {len(run.labels)} DOFs ({', '.join(run.labels[:3])}, ...) but the panel model "
            f"has {model.n_dof} ({', '.join(model.labels[:3])}, ...): give the run's --panel / --mesh")
    if run.has_states and list(model.labels) != run.labels:  # reorder to the model's DOF order
        perm = np.asarray([run.labels.index(s) for s in model.labels])
        n = model.n_dof
        run = RecordedRun(**{**run.__dict__, "labels": list(model.labels),
                             "X": run.X[:, np.concatenate([perm, perm + n])]})
    res = run_pipeline(run, model, settings)
    pipe = res.pipeline
    s = pipe.settings
    tol_t = time_tolerance if time_tolerance is not None else 2.0 / float(s["model.update_rate"])
    clock = run.clock_ns  # the time base: the states, or the sensor samples of a sensors-only run
    t_clock = clock * 1e-9
    lam_states = _lambda_per_state(run, model)
    flights = run.flights
    lam_values = np.asarray([model.aero.parameter_from_q(f.q_pa) for f in flights])
    losses = state_losses(run.t_ns, run.restarts)
    sensor_losses = state_losses(run.sensor_t_ns)

    report: dict[str, Any] = {
        "bag": str(run.path), "namespace": run.namespace,
        "panel": {"name": model.config.name, "n_dof": model.n_dof},
        "settings": {k: s[k] for k in ("model.update_rate", "data.update_rate", "data.window", "data.rank",
                                       "data.lag", "sensors.update_rate", "sensors.window", "sensors.angle",
                                       "angle_source", "warning_source", "metric")},
        "thresholds": asdict(pipe.logic["model"].thresholds),
        "states": {"messages": run.state_messages, "used": len(run.t_ns), "duplicates": run.duplicates,
                   "rejected": run.rejected, "t_start_s": float(t_clock[0]), "t_end_s": float(t_clock[-1]),
                   "rate_hz": float((len(run.t) - 1) / (run.t[-1] - run.t[0])) if len(run.t) > 1 else None,
                   "missing": losses["missing"], "gaps": losses["gaps"], "largest_gap_s": losses["largest_gap_s"],
                   "period_s": losses["period_s"]},
        "sensors": {"messages": run.sensor_messages, "used": len(run.sensor_t_ns), "duplicates": run.sensor_duplicates,
                    "rejected": run.sensor_rejected, "missing": sensor_losses["missing"],
                    "gaps": sensor_losses["gaps"], "period_s": sensor_losses["period_s"],
                    "description": (run.sensor_descriptions[-1].describe()
                                    if run.sensor_descriptions and run.sensor_descriptions[-1] is not None else None)},
        "lambda": {"messages": len(flights), "stamped": not run.flight_legacy,
                   "min": float(lam_values.min()) if len(lam_values) else None,
                   "max": float(lam_values.max()) if len(lam_values) else None},
        "loop": pipe.loop_note,
        "recorded_topics": sorted(run.topics),
        "notes": list(run.notes),
    }
    mu = res.updates("model")
    lam_cr = mu[-1].estimate.lambda_cr if mu else math.nan
    t_cross = None
    if math.isfinite(lam_cr):
        hit = np.flatnonzero(np.nan_to_num(lam_states, nan=-np.inf) >= lam_cr)
        if hit.size:
            t_cross = float(t_clock[hit[0]])

    # angles: recorded streams and stamped /diagnostics snapshots vs offline. Past the boundary the
    # growing oscillation dominates the data window's sums, which makes the identification sensitive
    # to round-off, so the data estimator is held to the tolerance only before the boundary.
    angles: dict[str, Any] = {}
    pairs_for_plot: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    src_name = pipe.angle_source()
    for key, est in (("angle_model", "model"), ("angle_data", "data"), ("angle_sensors", "sensors"),
                     ("angle", src_name)):
        ups = res.updates(est)
        off = np.asarray([u.estimate.angle_deg for u in ups])
        off_log = np.asarray([(run.log_ns if u.stream == "state" else run.sensor_log_ns)[u.index] for u in ups],
                             np.int64) if ups else np.zeros(0, np.int64)
        r_log, r_val = run.angles.get(key, (np.zeros(0, np.int64), np.zeros(0)))
        entry: dict[str, Any] = {"estimator": est, "offline_updates": len(off), "recorded_messages": len(r_val)}
        if len(r_val):
            d, jr, jo = align_stream(off, off_log, r_val, r_log)
            entry["shift"] = d
            if d is not None:
                diff = r_val[jr] - off[jo]
                entry.update(_stats(diff))
                stamps = np.asarray([ups[k].stamp for k in jo])
                entry["before_boundary"] = _stats(diff[stamps < t_cross] if t_cross is not None else diff)
                entry["unpaired_recorded"] = int(len(r_val) - len(jr))
                lag = (r_log[jr] - off_log[jo]) * 1e-9
                entry["publish_lag_s_median"] = float(np.median(lag)) if len(lag) else None
                pairs_for_plot[key] = (stamps, r_val[jr])
        angles[key] = entry
    snaps: dict[str, Any] = {}
    for est in ("model", "data", "sensors"):
        ups = res.updates(est)
        st = np.asarray([u.stamp for u in ups])
        diffs, lam_d = [], []
        for d in run.diagnostics:
            if d["name"] != f"{est} estimator":
                continue
            a, stamp = _finite(d["values"].get("angle_deg")), _finite(d["values"].get("stamp_s"))
            if a is None or stamp is None or not len(st):
                continue
            k = int(np.argmin(np.abs(st - stamp)))
            if abs(st[k] - stamp) > 0.5 / float(s[f"{est}.update_rate"]):
                continue
            diffs.append(a - ups[k].estimate.angle_deg)
            la = _finite(d["values"].get("lambda"))
            if la is not None and math.isfinite(ups[k].estimate.lam):
                lam_d.append(la - ups[k].estimate.lam)
        snaps[est] = {**_stats(np.asarray(diffs)), "lambda_diff": _stats(np.asarray(lam_d))}
    compared = [v if v["estimator"] == "model" else v["before_boundary"] for v in angles.values() if v.get("n")]
    compared = [v for v in compared if v.get("n")]
    worst = max((v["max_abs"] for v in compared), default=None)
    report["angles"] = {"streams": angles, "diagnostics_snapshots": snaps, "tolerance_deg": angle_tolerance,
                        "max_abs_error_deg": worst, "agree": None if worst is None else bool(worst <= angle_tolerance)}

    offline_tr = [Transition(w.stamp, int(w.level), w.source, w.reason) for w in res.transitions]
    rec_tr = recorded_transitions(run)
    report["warnings"] = {
        "offline": [t.as_dict() for t in offline_tr],
        "recorded": [t.as_dict() for t in rec_tr],
        "recorded_stale": recorded_stale(run),
        "comparison": compare_transitions(offline_tr, rec_tr, tol_t) if run.warnings else None,
        "estimator_events": [{"t_s": e.stamp, "estimator": e.estimator, "from": e.old.name, "to": e.new.name}
                             for e in res.output.changes],
    }

    du = res.updates("data")
    growing = _first(du, lambda u: u.estimate.min_damping < 0)
    data_cr = [u.estimate.lambda_cr for u in du if math.isfinite(u.estimate.lambda_cr)
               and (t_cross is None or u.stamp <= t_cross)]

    def leads(trs: list[Transition]) -> dict[str, Any]:
        out = {}
        for lvl in (Level.WARN, Level.ERROR):
            tr = _first(trs, lambda t, lvl=lvl: lvl <= t.level <= Level.ERROR and math.isfinite(t.stamp))
            if tr is None:
                out[lvl.name] = None
                continue
            k = min(int(np.searchsorted(t_clock, tr.stamp)), len(lam_states) - 1)
            lam_at = float(lam_states[k])
            item = {"t_s": tr.stamp, "lambda": lam_at if math.isfinite(lam_at) else None,
                    "lead_time_s": None if t_cross is None else t_cross - tr.stamp,
                    "margin_percent": (100 * (lam_cr - lam_at) / lam_cr
                                       if math.isfinite(lam_cr) and lam_cr > 0 and math.isfinite(lam_at) else None)}
            mk = _first(reversed(mu), lambda u, s=tr.stamp: u.stamp <= s + 1e-9)
            if mk is not None:
                item["predicted_lead_time_s"] = _finite(mk.estimate.lead_time_s)
            if tr.published_s is not None:
                item["published_s"] = tr.published_s
                item["lead_time_published_s"] = None if t_cross is None else t_cross - tr.published_s
            out[lvl.name] = item
        return out

    est = pipe.model_estimator
    report["boundary"] = {
        "predicted_lambda_cr": _finite(lam_cr), "predicted_kind": mu[-1].estimate.boundary if mu else None,
        "open_loop_lambda_cr": _finite(est.open_loop.lambda_cr), "open_loop_coalescence": _finite(est.coalescence),
        "crossed_at_s": t_cross,
        "detected_growing_mode": _growing(growing, lam_cr),
        "sensors_growing_mode": _growing(_first(res.updates("sensors"), lambda u: u.estimate.min_damping < 0), lam_cr),
        "data_extrapolated_lambda_cr": float(np.median(data_cr[-5:])) if data_cr else None,
        "lead_times_offline": leads(offline_tr),
        "lead_times_recorded": leads(rec_tr),
    }
    report["estimates"] = {k: {"updates": len(res.updates(k))} for k in ("model", "data", "sensors")}
    if len(run.commands[0]):
        V = run.commands[2]
        report["commands"] = {"messages": int(V.shape[0]), "patches": int(V.shape[1]),
                              "max_abs_v": float(np.nanmax(np.abs(V))) if V.size else 0.0}
    ok = [x for x in (report["angles"]["agree"],
                      report["warnings"]["comparison"]["agree"] if report["warnings"]["comparison"] else None)
          if x is not None]
    report["reproduces_recording"] = all(ok) if ok else None
    res.pairs_for_plot = pairs_for_plot  # type: ignore[attr-defined]
    res.lam_states = lam_states  # type: ignore[attr-defined]
    return report, res


def _growing(u: Update | None, lam_cr: float) -> dict[str, Any] | None:
    """The first update that identified a growing mode (the lambda it was made at)."""
    if u is None:
        return None
    lam = u.estimate.lam
    return {"t_s": u.stamp, "lambda": _finite(lam), "min_damping": u.estimate.min_damping,
            "percent_of_predicted": 100 * lam / lam_cr if math.isfinite(lam_cr) and math.isfinite(lam) else None}


def _lambda_per_state(run: RecordedRun, model: PanelModel) -> np.ndarray:
    """The lambda in effect at each sample of the run's time base (the pipeline's rule: last flight sample
    stamped <= it)."""
    clock = run.clock_ns
    fl = sorted(run.flights, key=lambda f: f.stamp_ns)
    if not fl:
        return np.full(len(clock), np.nan)
    st = np.asarray([f.stamp_ns for f in fl], np.int64)
    lam = np.asarray([model.aero.parameter_from_q(f.q_pa) for f in fl])
    k = np.searchsorted(st, clock, side="right") - 1
    out = np.full(len(clock), np.nan)
    out[k >= 0] = lam[k[k >= 0]]
    return out
