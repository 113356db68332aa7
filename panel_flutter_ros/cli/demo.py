"""``panel-flutter demo``: the whole suite in one process — warnings before flutter, LQR moving the boundary.

Two runs on the default 4x4 panel (``ss_square``), each with fresh ``plant``, ``controller``,
``monitor`` (and ``recorder``, one MCAP bag per run) nodes in one executor, simulation time as
fast as possible (``real_time_factor = 0``) and in lock-step (the plant waits for the
controller's answer to every state, so a run is deterministic and no sample is dropped):

1. controller **off** (zero volts): lambda ramps from half the open-loop stability boundary
   past it; the live view shows when WARN and ERROR came against the predicted boundary —
   the lead time — and when the panel actually started to flutter;
2. controller **on** (LQR, ``--q``): the same ramp continued past the closed-loop boundary the
   controller predicts (``lambda_cr_closed`` of its latched ``controller/design``, for the loop
   it actually runs): the warnings come later and the panel stays stable well past the
   open-loop boundary.

Prints a summary table and writes under ``--out`` (default ``out/demo``): ``summary.json``,
``angle_vs_lambda.png`` (model and data estimators, thresholds, boundaries, warning points),
``frequencies_vs_lambda.png``, ``timeline.png`` (lambda, angle, level and amplitude versus
time), and the bags under ``bags/``.

DDS stays on loopback: ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` is forced and, unless
``ROS_DOMAIN_ID`` or ``--domain-id`` is given, a per-run domain is picked (20..99).

Executor: ``auto`` uses rclpy's EventsExecutor where it exists (Jazzy and newer; measured
3x the throughput of the SingleThreadedExecutor here) and the SingleThreadedExecutor on
Humble; the MultiThreadedExecutor is 4-5x slower than single-threaded for this workload
(one process, one GIL, callbacks of ~50 us) and only offered for comparison.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from ..ros.demo_runner import RunResult


# ----------------------------------------------------------------------------------------- CLI
def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="the whole suite in one process: warnings before flutter, LQR moves the boundary",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="out/demo", help="output folder (plots, summary.json, bags)")
    p.add_argument("--panel", default="ss_square", help="panel YAML file or embedded name")
    p.add_argument("--quick", action="store_true", help="shorter ramps (a smoke test, ~30 s)")
    p.add_argument("--rate", type=float, help="lambda ramp rate per second of sim time (default 30, quick 60)")
    p.add_argument("--q", type=float, default=1.0e5, help="LQR state weight of run 2 (default 1e5)")
    p.add_argument("--modes", type=int, default=4, help="modes of the LQR design model (default 4)")
    p.add_argument("--data-window", type=float, default=1.0, help="data estimator window [s] (default 1.0)")
    p.add_argument("--executor", choices=("auto", "events", "single", "multi"), default="auto")
    p.add_argument("--no-record", action="store_true", help="do not record bags")
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--domain-id", type=int, help="ROS domain id (default: $ROS_DOMAIN_ID or a per-run one)")
    p.add_argument("--runs", default="1,2", help="which runs (default 1,2)")
    p.add_argument("--wall-limit", type=float, default=300.0, help="abort a run after this many wall seconds")
    p.set_defaults(run=run)


class LiveView:
    def __init__(self, stream=None):
        self.stream = stream or sys.stdout
        self.tty = self.stream.isatty()
        self.last = 0.0
        self.width = 0

    def show(self, text: str, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self.last < (0.25 if self.tty else 3.0):
            return
        self.last = now
        if self.tty:
            pad = max(0, self.width - len(text))
            self.stream.write("\r" + text + " " * pad)
            self.width = len(text)
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def done(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()
        self.width = 0


# ----------------------------------------------------------------------------------------- report
def _fmt(v: Any, spec: str = ".1f", unit: str = "") -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if isinstance(v, float) and math.isinf(v):
        return "inf"
    return f"{v:{spec}}{unit}"


def summary_rows(results: list[RunResult], window_s: float = 1.0) -> tuple[list[str], list[list[str]]]:
    header = [f"run {r.spec.index}: {r.spec.title}" for r in results]
    rows: list[list[str]] = []

    def row(label: str, values: list[str]) -> None:
        rows.append([label, *values])

    row("predicted boundary lambda_cr", [f"{r.spec.lam_cr:.2f} ({r.spec.boundary})" for r in results])
    if any(r.spec.design_kind for r in results):
        row("controller design", [r.spec.design_kind or "off" for r in results])
    row("ramp", [f"{r.spec.lam_start:.1f} -> {r.spec.lam_end:.1f} at {r.spec.rate:g}/s" for r in results])
    for est in ("model", "data"):
        for lvl in ("WARN", "ERROR"):
            vals = []
            for r in results:
                e = r.first(est, lvl)
                if e is None:
                    vals.append("none")
                    continue
                lead = r.spec.t_boundary - e["t"]
                vals.append(f"lambda {e['lam']:.1f} ({100 * e['lam'] / r.spec.lam_cr:.0f} %), t {e['t']:.2f} s, "
                            f"{lead:.2f} s before the boundary")
            row(f"{lvl:<5} {est} estimator" + (" (or worse)" if lvl == "WARN" else ""), vals)
    row("model lead-time estimate at WARN",
        [(_fmt((r.first("model", "WARN") or {}).get("lead"), ".2f", " s")) for r in results])
    row("observed flutter onset",
        [(f"lambda {r.onset_lam:.1f} (t {r.onset_t:.2f} s)" if r.onset_lam is not None
          else f"none up to lambda {r.spec.lam_end:.1f}") for r in results])
    row("data vs model angle (window centre, < 0.85 lambda_cr)", [_agreement(r, window_s) for r in results])
    row("peak |command| (saturations)",
        [f"{max(r.samples['v'], default=0.0):.1f} V ({(r.design or {}).get('saturations', 0)})" for r in results])
    row("sim / wall / real-time factor",
        [f"{r.sim_s:.2f} s / {r.wall_s:.1f} s / {r.sim_s / max(r.wall_s, 1e-9):.2f} ({r.executor})" for r in results])
    row("states processed by the monitor", [f"{r.states}" for r in results])
    return header, rows


def _agreement(r: RunResult, window_s: float) -> str:
    """Data angle versus the model angle at the centre of the data window (a sliding-window
    estimate describes the window, which lags a ramp by half its length), below 85 % of lambda_cr."""
    if not r.data or len(r.model) < 2:
        return "-"
    mt = np.asarray([m["t"] for m in r.model])
    ma = np.asarray([m["angle"] for m in r.model])
    diffs = []
    for d in r.data:
        tc = d["t"] - 0.5 * window_s
        if d["lam"] < 0.85 * r.spec.lam_cr and mt[0] <= tc <= mt[-1]:
            diffs.append(d["angle"] - float(np.interp(tc, mt, ma)))
    if not diffs:
        return "-"
    diffs = np.asarray(diffs)
    return f"median {np.median(diffs):+.1f} deg, max |diff| {np.max(np.abs(diffs)):.1f} deg ({len(diffs)} updates)"


def print_table(header: list[str], rows: list[list[str]], stream=None) -> None:
    stream = stream or sys.stdout
    w0 = max(len(r[0]) for r in rows)
    widths = [max(len(header[i]), *(len(r[i + 1]) for r in rows)) for i in range(len(header))]
    line = "  ".join([" " * w0, *(h.ljust(w) for h, w in zip(header, widths, strict=True))])
    stream.write(line + "\n" + "-" * len(line) + "\n")
    for r in rows:
        stream.write("  ".join([r[0].ljust(w0), *(c.ljust(w) for c, w in zip(r[1:], widths, strict=True))]) + "\n")
    stream.flush()


def _centre_lams(r: RunResult, window_s: float) -> list[float]:
    """Lambda at the centre of each data estimate's window (where a sliding-window estimate belongs)."""
    return [r.spec.lam_at(max(0.0, d["t"] - 0.5 * window_s)) for d in r.data]


def write_plots(results: list[RunResult], out: Path, thresholds: Any, window_s: float = 1.0) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    colors = {1: "tab:red", 2: "tab:blue"}
    # angle vs lambda
    fig, ax = plt.subplots(figsize=(9, 5.5))
    for r in results:
        c = colors.get(r.spec.index, "k")
        if r.model:
            ax.plot([m["lam"] for m in r.model], [m["angle"] for m in r.model], "-", color=c, lw=1.5,
                    label=f"run {r.spec.index} {r.spec.title}: model")
        if r.data:
            ax.plot(_centre_lams(r, window_s), [d["angle"] for d in r.data], "o", color=c, ms=3, alpha=0.6,
                    label=f"run {r.spec.index}: data (DMD, at the window centre)")
        ax.axvline(r.spec.lam_cr, color=c, ls=":", lw=1.2)
        ax.text(r.spec.lam_cr, 88, f"lambda_cr {r.spec.lam_cr:.0f} ", color=c, fontsize=8, va="top", ha="right")
        for e in r.events:
            if e["new"] in ("WARN", "ERROR") and e["old"] == ("OK" if e["new"] == "WARN" else "WARN"):
                mk = "^" if e["estimator"] == "model" else "s"
                ax.plot(e["lam"], e["angle"], mk, color="orange" if e["new"] == "WARN" else "darkred", ms=9,
                        mec="k")
        if r.onset_lam is not None:
            ax.axvline(r.onset_lam, color=c, ls="-.", lw=0.8)
    ax.axhline(thresholds.warn_angle, color="orange", ls="--", lw=1, label=f"WARN {thresholds.warn_angle:g} deg")
    ax.axhline(thresholds.error_angle, color="darkred", ls="--", lw=1, label=f"ERROR {thresholds.error_angle:g} deg")
    ax.set_xlabel("lambda (dynamic pressure parameter)")
    ax.set_ylabel("orientation angle of the two lowest modes [deg]")
    ax.set_ylim(0, 90)
    ax.set_title("Eigenvector orientation: model vs data estimator (triangles: model, squares: data warnings, at\n"
                 "the lambda they were raised; dotted: predicted boundary, dash-dot: observed flutter onset)",
                 fontsize=9)
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    p = out / "angle_vs_lambda.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    # frequencies vs lambda
    fig, axes = plt.subplots(1, len(results), figsize=(6 * len(results), 4.5), squeeze=False)
    for ax, r in zip(axes[0], results, strict=True):
        if r.model:
            lam = [m["lam"] for m in r.model]
            ax.plot(lam, [m["f1"] for m in r.model], "-", color="k", label="model mode 1")
            ax.plot(lam, [m["f2"] for m in r.model], "--", color="k", label="model mode 2")
        if r.data:
            lam = _centre_lams(r, window_s)
            ax.plot(lam, [d["f1"] for d in r.data], "o", color="tab:green", ms=3, label="data mode 1")
            ax.plot(lam, [d["f2"] for d in r.data], "o", color="tab:purple", ms=3, label="data mode 2")
        ax.axvline(r.spec.lam_cr, color="gray", ls=":")
        ax.set_title(f"run {r.spec.index}: {r.spec.title}", fontsize=10)
        ax.set_xlabel("lambda")
        ax.set_ylabel("frequency [Hz]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    p = out / "frequencies_vs_lambda.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    # timeline
    fig, axes = plt.subplots(3, len(results), figsize=(6 * len(results), 8), squeeze=False, sharex="col")
    for j, r in enumerate(results):
        t = np.asarray(r.samples["t"])
        axes[0, j].plot(t, r.samples["lam"], color="k")
        axes[0, j].axhline(r.spec.lam_cr, color="gray", ls=":")
        axes[0, j].set_ylabel("lambda")
        axes[0, j].set_title(f"run {r.spec.index}: {r.spec.title}", fontsize=10)
        if r.model:
            axes[1, j].plot([m["t"] for m in r.model], [m["angle"] for m in r.model], "-", label="model")
        if r.data:
            axes[1, j].plot([d["t"] for d in r.data], [d["angle"] for d in r.data], ".", label="data")
        axes[1, j].axhline(thresholds.warn_angle, color="orange", ls="--", lw=1)
        axes[1, j].axhline(thresholds.error_angle, color="darkred", ls="--", lw=1)
        axes[1, j].set_ylabel("angle [deg]")
        axes[1, j].legend(fontsize=8)
        for ev in r.combined:
            for k in (0, 1, 2):
                axes[k, j].axvline(ev["t"], color={"WARN": "orange", "ERROR": "darkred"}.get(ev["level"], "green"),
                                   lw=1)
        axes[0, j].axvline(r.spec.t_boundary, color="gray", ls="-.", lw=1)
        w = np.maximum(np.asarray(r.samples["w"]), 1e-12)
        axes[2, j].semilogy(t, w, color="tab:brown")
        axes[2, j].set_ylabel("max |w| [m]")
        axes[2, j].set_xlabel("sim time [s]  (vertical: combined warning changes; dash-dot: boundary reached)")
    fig.tight_layout()
    p = out / "timeline.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    return paths


# ----------------------------------------------------------------------------------------- main
def run(args: argparse.Namespace) -> int:
    t_start = time.monotonic()
    from ..ros.demo_runner import setup_environment

    domain = setup_environment(args.domain_id)
    from threadpoolctl import threadpool_limits

    from ..analysis.flutter import coalescence_boundary, open_loop_stability_boundary
    from ..model.factory import build_model
    from ..monitoring.warnings import Thresholds
    from ..ros.demo_runner import RunSpec, run_all

    threadpool_limits(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    _remove_old_bags(out / "bags")
    runs = sorted({int(x) for x in str(args.runs).replace(" ", "").split(",") if x})
    if not runs or not set(runs) <= {1, 2}:
        raise ValueError(f"--runs must list 1 and/or 2, got {args.runs!r}")
    model = build_model(args.panel)
    open_b = open_loop_stability_boundary(model)
    if open_b is None:
        raise ValueError(f"panel {args.panel}: no open-loop flutter boundary found")
    lam_open = open_b.lam
    coal = coalescence_boundary(model).lam
    lam_design = float(f"{0.8 * coal:.3g}")
    rate = args.rate or (60.0 if args.quick else 30.0)
    start_frac = 0.6 if args.quick else 0.5
    end_frac = 1.03 if args.quick else 1.06
    print(f"panel-flutter demo: panel {model.config.name} ({model.n_dof} DOFs), ROS domain {domain} on loopback; "
          f"open-loop boundary lambda_cr = {lam_open:.2f} (coalescence {coal:.2f})")
    specs = []
    if 1 in runs:
        specs.append(RunSpec(1, "controller off", False, start_frac * lam_open, end_frac * lam_open, rate, lam_open,
                             "open-loop stability", lam_open, end_frac))
    if 2 in runs:
        specs.append(RunSpec(2, f"LQR q={args.q:g}", True, start_frac * lam_open, math.nan, rate, math.nan,
                             "closed-loop stability", lam_open, end_frac))
    view = LiveView()

    def before(spec: RunSpec) -> None:
        if spec.controller:
            print(f"\nrun {spec.index}: {spec.title}: lambda from {spec.lam_start:.1f} at {spec.rate:g} per sim "
                  "second to past the predicted closed-loop boundary")
        else:
            print(f"\nrun {spec.index}: {spec.title}: lambda {spec.lam_start:.1f} -> {spec.lam_end:.1f} at "
                  f"{spec.rate:g} per sim second (boundary {spec.lam_cr:.2f} at t = {spec.t_boundary:.2f} s)")

    def after(res: RunResult) -> None:
        for ev in res.combined:
            print(f"  t = {ev['t']:6.2f} s  {ev['level']:<5} {ev['reason']}")
        if res.aborted:
            print(f"  aborted: {res.aborted}")

    results = run_all(specs, domain, args, out, model, lam_design, view, before=before, after=after)
    thresholds = Thresholds()
    header, rows = summary_rows(results, float(args.data_window))
    print()
    print_table(header, rows)
    summary = {"panel": model.config.name, "domain_id": domain, "lambda_cr_open": lam_open, "lambda_coalescence": coal,
               "thresholds": thresholds.__dict__, "data_window_s": args.data_window,
               "runs": [{"index": r.spec.index, "title": r.spec.title, "spec": r.spec.__dict__,
                         "first_warn_model": r.first("model", "WARN"), "first_error_model": r.first("model", "ERROR"),
                         "first_warn_data": r.first("data", "WARN"), "first_error_data": r.first("data", "ERROR"),
                         "combined": r.combined, "onset_lambda": r.onset_lam, "onset_t": r.onset_t,
                         "diverged_at": r.diverged_at, "sim_s": r.sim_s, "wall_s": r.wall_s, "states": r.states,
                         "executor": r.executor, "bag": r.bag, "design": r.design, "plant_stats": r.plant_stats,
                         "peak_voltage": max(r.samples["v"], default=0.0), "aborted": r.aborted,
                         "table": dict(zip([row[0] for row in rows], [row[1 + i] for row in rows], strict=True))}
                        for i, r in enumerate(results)],
               "total_wall_s": time.monotonic() - t_start}
    (out / "summary.json").write_text(json.dumps(_clean(summary), indent=2, default=str))
    if not args.no_plots and results:
        for p in write_plots(results, out, thresholds, float(args.data_window)):
            print(f"wrote {p}")
    print(f"wrote {out / 'summary.json'}; total {time.monotonic() - t_start:.1f} s")
    ok = all(not r.aborted for r in results)
    return 0 if ok else 1


def _remove_old_bags(folder: Path) -> None:
    """Remove bags of earlier demo runs (``run1``, ``run2``, ``run1_1``...) so the folder holds this run's."""
    import shutil

    if not folder.is_dir():
        return
    for d in folder.iterdir():
        name = d.name.split("_")[0]
        if d.is_dir() and name in ("run1", "run2") and ((d / "metadata.yaml").exists() or any(d.glob("*.mcap"))):
            shutil.rmtree(d, ignore_errors=True)


def _clean(o: Any) -> Any:
    """JSON-safe copy: numpy scalars to Python, non-finite floats to strings ('inf', 'nan')."""
    if isinstance(o, dict):
        return {str(k): _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if isinstance(o, (np.floating, np.integer)):
        o = o.item()
    if isinstance(o, float) and not math.isfinite(o):
        return str(o)
    return o
