"""``panel-flutter evaluate``: run the monitor offline over a bag and compare with what the live
``monitor`` published (no ROS graph needed).

The recorded ``state``, ``sensors`` with their ``sensors/layout`` description, ``dynamic_pressure``
(stamped flight condition) and ``controller/design`` messages go, in recorded order, through
:class:`~panel_flutter_ros.monitoring.pipeline.MonitorPipeline` — the object the ``monitor`` node
runs — so the offline result equals the live one by construction
(:mod:`panel_flutter_ros.monitoring.offline`). The report compares it with the recorded
``monitor/angle*`` streams, the stamped estimator snapshots in ``/diagnostics`` and the
``monitor/warning`` level changes, and gives:

* angle error statistics per estimator (mean / max absolute, 95th percentile),
* the warning transitions (offline and recorded, with their sim times) and whether they agree,
* the lead time of each warning level before the predicted boundary is crossed,
* the predicted boundary (model) versus what the data shows (first growing mode identified,
  the data estimator's extrapolated boundary),
* states missing from the recording (the plant publishes at a fixed period: every larger stamp
  step is counted).

Settings: the monitor's defaults (:data:`~panel_flutter_ros.monitoring.settings.MONITOR_SETTINGS`),
then what the bag tells (the data estimator's window/rank/lag, the sensors estimator's window and
angle and the warning sources from ``/diagnostics``; the panel from ``controller/design``), then
``--params-file`` (a ROS parameter YAML, e.g. ``config/params/suite.yaml``) and ``--param name=value``
(e.g. ``--param data.window=0.5``). ``--panel``/``--mesh`` override the panel; it must have the
recorded state's DOF labels. A bag without ``state`` (a test article's sensors only) is evaluated on
its sensor samples' time base.

    panel-flutter evaluate bags/samples/open_loop
    panel-flutter evaluate BAG --json > report.json
    panel-flutter evaluate BAG --plot run.png

Exit codes: 0 done (also when the comparison shows differences: read the report), 2 the bag
cannot be read or evaluated (missing, corrupt, no states, wrong panel).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..config import ConfigError, resolve_embedded
from ..model.factory import model_from_settings
from ..monitoring.offline import EvaluationError, evaluate_run
from ..monitoring.settings import MONITOR_SETTINGS, WARNING_SOURCES
from ..settings import SettingsError, defaults, values_from_parameter_file

__all__ = ["add_parser", "evaluate_bag", "format_report", "monitor_defaults", "plot_run", "run"]

LEVEL_NAMES = ("OK", "WARN", "ERROR", "STALE")


def monitor_defaults() -> dict[str, Any]:
    """The monitor's setting defaults (the node's parameters have the same)."""
    return defaults(MONITOR_SETTINGS)


def evaluate_bag(path: str | Path, *, panel: str | None = None, mesh: str | None = None,
                 params: Mapping[str, Any] | None = None, params_file: str | None = None,
                 namespace: str | None = None, recover: bool = False, angle_tolerance: float = 2.0,
                 time_tolerance: float | None = None) -> tuple[dict[str, Any], Any]:
    """Evaluate a bag; returns (report dict, context for :func:`plot_run`).

    ``angle_tolerance`` [deg]: max |offline - recorded| for ``angles_agree``; ``time_tolerance`` [s]:
    max transition time difference (default: two model update periods). Raises the bag errors
    (BagError subclasses), EvaluationError, SettingsError and ConfigError.
    """
    from ..bag.suite import load_run

    values = monitor_defaults()
    sources: dict[str, str] = {}
    run0 = load_run(path, namespace=namespace, recover=recover)
    read: set[str] = set()
    for d in run0.diagnostics:
        if d["name"] in read:
            continue
        kv = d["values"]
        if d["name"] == "data estimator":
            keys = (("window_s", "data.window", float), ("rank", "data.rank", int), ("lag", "data.lag", int))
        elif d["name"] == "sensors estimator":
            keys = (("window_s", "sensors.window", float), ("angle", "sensors.angle", str))
        elif d["name"] == "flutter warning" and "sources" in kv:
            listed = tuple(x for x in kv["sources"].split(",") if x)
            match = next((k for k, est in WARNING_SOURCES.items() if est == listed), None)
            if match is not None:
                values["warning_source"], sources["warning_source"] = match, "bag /diagnostics"
            if kv.get("angle_source") in MONITOR_SETTINGS["angle_source"].choices:
                values["angle_source"], sources["angle_source"] = kv["angle_source"], "bag /diagnostics"
            read.add(d["name"])
            continue
        else:
            continue
        found = False
        for key, name, conv in keys:
            if key in kv:
                try:
                    values[name] = conv(kv[key])
                    sources[name] = "bag /diagnostics"
                    found = True
                except ValueError:
                    pass
        if found:  # (a status before the estimator was built has no settings in it)
            read.add(d["name"])
    for _, design in run0.designs:
        if design is not None and design.panel:
            if Path(design.panel).exists() or resolve_embedded(design.panel) is not None:
                values["panel"] = design.panel
                sources["panel"] = "bag controller/design"
            break
    if params_file:
        for k, v in values_from_parameter_file(params_file, "monitor").items():
            if k in values:
                values[k] = v
                sources[k] = f"--params-file {params_file}"
    for k, v in (params or {}).items():
        if k not in MONITOR_SETTINGS:
            known = ", ".join(sorted(MONITOR_SETTINGS))
            raise EvaluationError(f"--param {k}: not a monitor parameter (known: {known})")
        values[k] = MONITOR_SETTINGS[k].coerce_text(k, v) if isinstance(v, str) else v
        sources[k] = "--param"
    if panel:
        values["panel"], sources["panel"] = panel, "--panel"
    if mesh is not None:
        values["mesh"], sources["mesh"] = mesh, "--mesh"
    try:
        model = model_from_settings(values)
    except ConfigError as exc:
        raise EvaluationError(f"cannot build the panel model: {exc}") from None
    run_ = run0 if not run0.flight_legacy else load_run(path, namespace=namespace, recover=recover, model=model)
    report, res = evaluate_run(run_, model, values, angle_tolerance=angle_tolerance, time_tolerance=time_tolerance)
    report["panel"]["source"] = sources.get("panel", "default")
    report["settings_from"] = sources
    return report, (run_, res)


# ------------------------------------------------------------------------------------------ output
def _f(x: Any, fmt: str = ".3f", none: str = "-") -> str:
    return none if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, fmt)


def format_report(r: dict[str, Any]) -> str:
    L = []
    st = r["states"]
    L.append(f"bag {r['bag']}  (suite {r['namespace']}, panel {r['panel']['name']}, {r['panel']['n_dof']} DOFs; "
             f"{r['loop']})")
    where = (f"t = {st['t_start_s']:.3f} .. {st['t_end_s']:.3f} s; lambda {_f(r['lambda']['min'], '.1f')} .. "
             f"{_f(r['lambda']['max'], '.1f')} ({r['lambda']['messages']} flight-condition samples)")
    if st["messages"]:
        L.append(f"states: {st['used']} used of {st['messages']} ({st['duplicates']} duplicates, rejected "
                 f"{sum(st['rejected'].values())}) at {_f(st['rate_hz'], '.0f')} Hz, {where}")
    else:
        L.append(f"states: none recorded (sensors only), {where}")
    s = r["settings"]
    sen = r.get("sensors", {})
    if sen.get("messages"):
        L.append(f"sensors: {sen['used']} used of {sen['messages']} ({sen['duplicates']} duplicates, rejected "
                 f"{sum(sen['rejected'].values())}, missing {sen['missing']}); "
                 f"{sen['description'] or 'no description'}")
    L.append(f"monitor settings: model {s['model.update_rate']:g} Hz, data {s['data.update_rate']:g} Hz, window "
             f"{s['data.window']:g} s, rank {s['data.rank']}, lag {s['data.lag']}; sensors "
             f"{s['sensors.update_rate']:g} Hz, window {s['sensors.window']:g} s, {s['sensors.angle']} angle; "
             f"angle from {s['angle_source']}, warnings from {s['warning_source']}"
             + (f" (from: {', '.join(f'{k} <- {v}' for k, v in r['settings_from'].items())})"
                if r["settings_from"] else ""))
    if not st["messages"]:
        pass
    elif st["missing"]:
        L.append(f"LOSS: {st['missing']} states missing from the recording ({st['gaps']} gaps, largest "
                 f"{1e3 * st['largest_gap_s']:.1f} ms; the plant publishes every {1e3 * st['period_s']:.3f} ms)")
    else:
        L.append(f"loss: none (every state of the {_f(st['period_s'] and 1e3 * st['period_s'])} ms stream recorded)")
    for note in r.get("notes", []):
        L.append(f"note: {note}")
    L.append("")
    a = r["angles"]
    L.append(f"angle: offline vs recorded [deg]  (tolerance {a['tolerance_deg']:g}; agree: {a['agree']})")
    for key, e in a["streams"].items():
        if e.get("n"):
            bb = e["before_boundary"]
            extra = (f"; before the boundary n={bb['n']} max|err| {_f(bb['max_abs'])}"
                     if bb["n"] != e["n"] else "")
            L.append(f"  monitor/{key:<12} {e['estimator']:<5} n={e['n']:<4d} mean|err| {_f(e['mean_abs'])}  "
                     f"max|err| {_f(e['max_abs'])}  p95 {_f(e['p95_abs'])}  (offline updates {e['offline_updates']}, "
                     f"recorded {e['recorded_messages']}, unpaired {e.get('unpaired_recorded', 0)}{extra})")
        elif e["offline_updates"]:
            L.append(f"  monitor/{key:<12} {e['estimator']:<5} not recorded (offline updates {e['offline_updates']})")
    for est, e in a["diagnostics_snapshots"].items():
        if e["n"]:
            L.append(f"  /diagnostics  {est:<5} n={e['n']:<5d} mean|err| {_f(e['mean_abs'])}  max|err| "
                     f"{_f(e['max_abs'])}  (lambda used: max |diff| {_f(e['lambda_diff']['max_abs'])})")
    L.append("")
    w = r["warnings"]
    L.append("warning transitions (sim time):")
    L.append("  offline : " + ("; ".join(f"{t['t_s']:.3f} s -> {t['level']} ({t['source']})" for t in w["offline"])
                               or "none"))
    if w["comparison"] is not None:
        L.append("  recorded: " + ("; ".join(f"{t['t_s']:.3f} s -> {t['level']} ({t['source']})"
                                             for t in w["recorded"]) or "none"))
        c = w["comparison"]
        L.append(f"  same levels: {c['same_levels']}, max |dt| {_f(c['max_abs_dt_s'])} s "
                 f"(tolerance {c['tolerance_s']:g} s): agree {c['agree']}")
    else:
        L.append("  recorded: monitor/warning not in the bag")
    for t in w["offline"]:
        L.append(f"    {t['t_s']:.3f} s {t['level']}: {t['reason']}")
    L.append("")
    b = r["boundary"]
    L.append(f"boundary: predicted lambda_cr {_f(b['predicted_lambda_cr'], '.2f')} ({b['predicted_kind'] or '-'}); "
             f"open loop {_f(b['open_loop_lambda_cr'], '.2f')}, coalescence {_f(b['open_loop_coalescence'], '.2f')}")
    L.append(f"  measured lambda reached it at t = {_f(b['crossed_at_s'])} s")
    g = b["detected_growing_mode"]
    if g:
        L.append(f"  data estimator: first growing mode (damping {g['min_damping']:.4f}) at t = {g['t_s']:.3f} s, "
                 f"lambda {_f(g['lambda'], '.1f')} = {_f(g['percent_of_predicted'], '.1f')} % of predicted")
    else:
        L.append("  data estimator: no growing mode identified")
    g = b.get("sensors_growing_mode")
    if g:
        L.append(f"  sensors estimator: first growing mode (damping {g['min_damping']:.4f}) at t = {g['t_s']:.3f} s, "
                 f"lambda {_f(g['lambda'], '.1f')} = {_f(g['percent_of_predicted'], '.1f')} % of predicted")
    L.append(f"  data estimator's extrapolated boundary (angle -> 0): {_f(b['data_extrapolated_lambda_cr'], '.1f')}")
    for which in ("offline", "recorded"):
        lt = b[f"lead_times_{which}"]
        parts = []
        for lvl, item in lt.items():
            if item:
                text = (f"{lvl} at {item['t_s']:.3f} s (lambda {_f(item['lambda'], '.1f')}, margin "
                        f"{_f(item['margin_percent'], '.1f')} %): lead {_f(item['lead_time_s'], '.2f')} s, "
                        f"predicted {_f(item.get('predicted_lead_time_s'), '.2f')} s")
                if item.get("published_s") is not None:
                    text += (f", published at {item['published_s']:.3f} s (lead "
                             f"{_f(item.get('lead_time_published_s'), '.2f')} s)")
                parts.append(text)
        L.append(f"  lead time ({which}): " + ("; ".join(parts) or "no warning"))
    L.append("")
    L.append(f"reproduces the recording: {r['reproduces_recording']}")
    return "\n".join(L)


def plot_run(ctx: Any, report: dict[str, Any], path: str | Path) -> None:
    """A picture of the run: angles (offline and recorded), lambda, warning levels, commands."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rec, res = ctx
    pairs = res.pairs_for_plot
    th = res.pipeline.logic["model"].thresholds
    fig, axes = plt.subplots(4, 1, figsize=(11, 10), sharex=True, constrained_layout=True,
                             gridspec_kw={"height_ratios": [3, 2, 1.3, 1.7]})
    ax = axes[0]
    for est, color in (("model", "C0"), ("data", "C1"), ("sensors", "C4")):
        ups = res.updates(est)
        if ups:
            ax.plot([u.stamp for u in ups], [u.estimate.angle_deg for u in ups], "-", color=color, lw=1.5,
                    label=f"{est} (offline)")
        key = f"angle_{est}"
        if key in pairs:
            ax.plot(pairs[key][0], pairs[key][1], ".", color=color, ms=4, alpha=0.7, label=f"{est} (recorded)")
    ax.axhline(th.warn_angle, color="orange", ls="--", lw=1, label=f"WARN < {th.warn_angle:g} deg")
    ax.axhline(th.error_angle, color="red", ls="--", lw=1, label=f"ERROR < {th.error_angle:g} deg")
    ax.set_ylabel("orientation angle [deg]")
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=8, ncol=3, loc="upper right")
    ax.set_title(f"{Path(report['bag']).name}: {report['panel']['name']}, {report['loop']}", fontsize=10)
    ax = axes[1]
    if np.isfinite(res.lam_states).any():
        ax.plot(rec.clock_ns * 1e-9, res.lam_states, "-", color="k", lw=1.2, label="lambda (measured)")
    b = report["boundary"]
    if b["predicted_lambda_cr"]:
        ax.axhline(b["predicted_lambda_cr"], color="red", ls="--", lw=1,
                   label=f"predicted boundary {b['predicted_lambda_cr']:.1f}")
    ol = b["open_loop_lambda_cr"]
    if ol and (not b["predicted_lambda_cr"] or abs(ol - b["predicted_lambda_cr"]) > 1e-6 * ol):
        ax.axhline(ol, color="red", ls=":", lw=1, label=f"open-loop boundary {ol:.1f}")
    if b["open_loop_coalescence"]:
        ax.axhline(b["open_loop_coalescence"], color="purple", ls=":", lw=1,
                   label=f"open-loop coalescence {b['open_loop_coalescence']:.1f}")
    if b["detected_growing_mode"]:
        g = b["detected_growing_mode"]
        ax.plot([g["t_s"]], [g["lambda"]], "v", color="C1", label="data: first growing mode")
    ax.set_ylabel("lambda")
    ax.legend(fontsize=8, loc="lower right")
    ax = axes[2]
    t_end = float(rec.clock_ns[-1] * 1e-9)

    def steps(trs: list[dict[str, Any]], t0: float) -> tuple[list[float], list[int]]:
        xs, ys, lvl = [t0], [0], 0
        for t in trs:
            if t["t_s"] is None or not math.isfinite(t["t_s"]):
                continue
            xs.append(t["t_s"])
            ys.append(lvl)
            lvl = LEVEL_NAMES.index(t["level"]) if t["level"] in LEVEL_NAMES else 3
            xs.append(t["t_s"])
            ys.append(lvl)
        xs.append(t_end)
        ys.append(lvl)
        return xs, ys

    t0 = float(rec.clock_ns[0] * 1e-9)
    x, y = steps(report["warnings"]["offline"], t0)
    ax.plot(x, y, "-", color="C2", lw=2.5, label="offline")
    if report["warnings"]["comparison"] is not None:
        x, y = steps(report["warnings"]["recorded"], t0)
        ax.plot(x, np.asarray(y) + 0.06, "--", color="k", lw=1.2, label="recorded monitor/warning")
    ax.set_yticks([0, 1, 2], ["OK", "WARN", "ERROR"])
    ax.set_ylim(-0.3, 2.4)
    ax.legend(fontsize=8, loc="upper left")
    ax.set_ylabel("warning")
    ax = axes[3]
    log, stamp, V = rec.commands
    if V.size:
        ts = np.where(np.isfinite(stamp), stamp, rec.stamp_of_log(log))
        for k in range(min(V.shape[1], 16)):
            ax.plot(ts, V[:, k], lw=0.6, alpha=0.6)
        ax.plot(ts, np.nanmax(np.abs(V), axis=1), color="k", lw=1, label="max |V|")
        ax.legend(fontsize=8, loc="upper left")
    else:
        ax.text(0.5, 0.5, "no piezo_command recorded (open loop)", ha="center", va="center",
                transform=ax.transAxes, color="0.4")
    ax.set_ylabel("command [V]")
    ax.set_xlabel("sim time [s]")
    if b["crossed_at_s"] is not None:
        for a in axes:
            a.axvline(b["crossed_at_s"], color="red", lw=0.8, alpha=0.6)
        axes[1].text(b["crossed_at_s"], axes[1].get_ylim()[0], " boundary reached", color="red", fontsize=8,
                     va="bottom")
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ------------------------------------------------------------------------------------------ CLI
def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("evaluate", help="run the monitor estimators offline over a bag and compare",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("bag", help="bag directory (or its metadata.yaml, or an .mcap file)")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")
    p.add_argument("--plot", metavar="FILE.png", help="draw the run (angles, lambda, warnings, commands)")
    p.add_argument("--panel", help="panel YAML or embedded name (default: from controller/design, else ss_square)")
    p.add_argument("--mesh", help="mesh override 'NXxNY' as given to the nodes")
    p.add_argument("--namespace", help="suite namespace in the bag (default: the only one)")
    p.add_argument("--params-file", help="ROS parameter YAML with the monitor's parameters")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="a monitor parameter, e.g. data.window=0.5 (repeatable)")
    p.add_argument("--recover", action="store_true", help="evaluate the readable part of a killed recorder's bag")
    p.add_argument("--angle-tolerance", type=float, default=2.0,
                   help="angle agreement tolerance [deg] (model estimator; data estimator before the boundary)")
    p.add_argument("--time-tolerance", type=float, default=None,
                   help="warning-time agreement tolerance [s] (default: two model update periods)")
    p.set_defaults(run=run)


def _error(text: str) -> int:
    print(f"panel-flutter evaluate: error: {text}", file=sys.stderr)
    return 2


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def run(args: argparse.Namespace) -> int:
    from panel_flutter_ros.bag import BagError

    params: dict[str, str] = {}
    for item in args.param:
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            return _error(f"--param expects NAME=VALUE, got {item!r}")
        params[name.strip()] = value.strip()
    try:
        report, ctx = evaluate_bag(args.bag, panel=args.panel, mesh=args.mesh, params=params,
                                   params_file=args.params_file, namespace=args.namespace, recover=args.recover,
                                   angle_tolerance=args.angle_tolerance, time_tolerance=args.time_tolerance)
    except BagError as exc:
        hint = " (use --recover to evaluate its readable part)" if "no MCAP footer" in str(exc) else ""
        return _error(f"{exc}{hint}")
    except (EvaluationError, SettingsError, ConfigError) as exc:
        return _error(str(exc))
    if args.plot:
        try:
            plot_run(ctx, report, args.plot)
        except OSError as exc:
            return _error(f"cannot write the plot {args.plot}: {exc}")
        report["plot"] = str(args.plot)
    if args.json:
        print(json.dumps(_jsonable(report), indent=1))
    else:
        print(format_report(report))
        if args.plot:
            print(f"plot: {args.plot}")
    return 0
