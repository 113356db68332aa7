"""``panel-flutter control-study ... --delay-samples D...``: closed-loop boundary versus loop delay and rate.

Formatting and argument handling only; the numbers come from
:func:`panel_flutter_ros.control.delayed.delay_study` (timing defined in
:mod:`panel_flutter_ros.control.delayed`).
"""

from __future__ import annotations

import argparse
import math
import sys
from typing import Any

from ..analysis.flutter import coalescence_boundary, damping_description, open_loop_stability_boundary
from ..control.delayed import (
    DEFAULT_DESIGN_MODES,
    DEFAULT_DESIGN_Q,
    DelayStudyRow,
    LognormalLatency,
    default_lambda_design,
    delay_study,
)
from ..model.panel import PanelModel
from .tables import aligned


def add_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("delay study (closed-loop boundary versus loop delay and controller rate)")
    g.add_argument("--delay-samples", nargs="+", type=_count(0), metavar="D",
                   help="run the delay study: command applied D controller periods after its state's stamp "
                        "(0 = lock-step). Defaults for the design become the controller node's: 8 modes, "
                        "q = 3e7, lambda_d = 0.8 x coalescence (410 on ss_square)")
    g.add_argument("--controller-period", nargs="+", type=_count(1), default=[1], metavar="N",
                   help="controller period in plant state periods (default 1)")
    g.add_argument("--state-period", type=float, default=5e-4, metavar="TS",
                   help="plant state period [s] (1/publish_rate; default 0.0005)")
    g.add_argument("--latency", nargs=2, type=float, metavar=("P50", "P99"),
                   help="state->command latency [s], log-normal through its median and 99th percentile: adds the "
                        "fraction of commands that miss their slot")
    g.add_argument("--late-commands", action="store_true",
                   help="with --latency: also the boundary with those late commands (previous command held; "
                        "Monte Carlo, ~1 min per row)")


def _count(lo: int):
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer >= {lo}, got {text!r}") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"expected an integer >= {lo}, got {v}")
        return v
    return parse


def run_delay_study(model: PanelModel, args: argparse.Namespace, actuators: list[Any]) -> dict[str, Any]:
    """The study for every design of the grid (actuators x modes x lambda_d x q) and every (N, d)."""
    if not (math.isfinite(args.state_period) and args.state_period > 0):
        raise ValueError(f"--state-period must be a finite time > 0 s, got {args.state_period!r}")
    latency = None if args.latency is None else LognormalLatency(*args.latency)
    if args.late_commands and latency is None:
        raise ValueError("--late-commands needs --latency P50 P99")
    ob = open_loop_stability_boundary(model)
    lam_open = None if ob is None else ob.lam
    lds = args.lambda_design or [format(default_lambda_design(coalescence_boundary(model).lam), "g")]
    lams = []
    for spec in lds:
        if spec.endswith("%"):
            if lam_open is None:
                raise ValueError(f"lambda_design {spec}: the open loop has no stability boundary")
            lams.append(float(spec[:-1]) / 100 * lam_open)
        else:
            lams.append(float(spec))
    modes = args.modes or [DEFAULT_DESIGN_MODES]
    qs = args.q or [DEFAULT_DESIGN_Q]
    designs = [{"actuators": a, "n_modes": n, "lambda_design": lam, "q": q}
               for a in actuators for n in modes for lam in lams for q in qs]

    def progress(i: int, total: int, row: DelayStudyRow) -> None:
        if not args.quiet:
            print(f"[{i}/{total}] N={row.timing.controller_period_samples} d={row.timing.delay_samples} "
                  f"q={row.q:g} modes={row.modes}: {_range(row.compensated, row.compensated_error or row.error)} "
                  f"({row.seconds:.1f} s)", file=sys.stderr, flush=True)

    rows = delay_study(model, designs, args.controller_period, args.delay_samples, state_period=args.state_period,
                       r=args.r, weighting=args.weighting, latency=latency, late_commands=args.late_commands,
                       lam_max=args.lambda_max, steps=args.scan_steps, progress=progress)
    cfg = model.config
    return {"panel": cfg.name, "config": cfg.source, "mesh": f"{cfg.mesh.nx}x{cfg.mesh.ny}", "n_dof": model.n_dof,
            "damping": damping_description(model), "lambda_cr_open": lam_open,
            "state_period_s": args.state_period, "r": args.r, "weighting": args.weighting,
            "latency": None if latency is None else {"p50_s": latency.p50, "p99_s": latency.p99,
                                                     "model": "log-normal"},
            "rows": [r.to_json() for r in rows], "_rows": rows}


def _range(r: Any, error: str | None) -> str:
    if r is None:
        return "FAILED" if error else "-"
    return r.describe(".6g")


def format_delay_table(res: dict[str, Any]) -> str:
    lat = res["latency"]
    lines = [f"panel {res['panel']} ({res['config']}), mesh {res['mesh']}, {res['n_dof']} DOFs; {res['damping']}",
             f"uncontrolled: lambda_cr = {res['lambda_cr_open']:.6g}" if res["lambda_cr_open"] else "uncontrolled: "
             "no boundary", f"plant state period Ts = {res['state_period_s'] * 1e3:g} ms; r = {res['r']:g}, "
             f"{res['weighting']} weighting" + ("" if lat is None else
                                                f"; latency log-normal p50 {lat['p50_s'] * 1e3:g} ms, "
                                                f"p99 {lat['p99_s'] * 1e3:g} ms"), ""]
    head = ["act", "modes", "lambda_d", "q", "N", "Tc[ms]", "d", "budget[ms]"]
    if lat is not None:
        head.append("miss%")
    head += ["delay-free gain, late", "compensated redesign", "rho@ld", "peak V"]
    late = any(r.late_boundary is not None for r in res["_rows"])
    if late:
        head.append("with late cmds")
    table = [head]
    notes: list[str] = []
    for row in res["_rows"]:
        tm = row.timing
        cells = [row.layout, str(row.modes), f"{row.lambda_design:g}", f"{row.q:.0e}",
                 str(tm.controller_period_samples), f"{tm.controller_period * 1e3:g}", str(tm.delay_samples),
                 f"{tm.latency_budget * 1e3:g}"]
        if lat is not None:
            cells.append("-" if row.miss_probability is None else f"{100 * row.miss_probability:.1f}")
        for err in (row.error, row.compensated_error):
            if err and err not in notes:
                notes.append(err)
        unc = _range(row.uncompensated, row.error)
        comp = _range(row.compensated, row.compensated_error or row.error)
        if row.error:
            unc = comp = f"FAILED [{notes.index(row.error) + 1}]"
        elif row.compensated_error:
            comp = f"FAILED [{notes.index(row.compensated_error) + 1}]"
        cells += [unc, comp, "-" if row.rho_at_design is None else f"{row.rho_at_design:.4f}",
                  "diverges" if row.rho_at_design is not None and row.rho_at_design >= 1 else
                  ("-" if row.peak_voltage is None else f"{row.peak_voltage:.4g}")]
        if late:
            cells.append("-" if row.late_boundary is None else
                         (f"unstable at {row.late_boundary:.4g}" if row.late_unstable else f"{row.late_boundary:.4g}"))
        table.append(cells)
    lines += aligned(table)
    lines += ["", "Timing: the command computed from the state stamped t_k acts over [t_k + d Tc, t_k + (d+1) Tc)",
              "(Tc = N Ts); budget = d Tc is the largest state->command latency that meets that slot",
              "(d = 0: lock-step). Boundaries: sampled-data loop on the full FE model (spectral radius = 1,",
              "gain fixed, lambda swept from 0); '0 (stable a-b)': unstable at lambda = 0, stable only for",
              "a < lambda < b. 'delay-free gain, late': the discrete design for Tc without delay, its commands",
              "applied d periods late (N = 1: the node's default gain); 'compensated redesign': the",
              "delay-augmented LQR for this (N, d). rho@ld, peak V: the redesign at lambda_d (spectral radius;",
              "largest command after the reference 0.01 N s impulse, 50 ms, unsaturated)."]
    if lat is not None:
        lines.append("miss%: commands later than the budget under the latency model (then the previous one is held).")
    if late:
        lines.append("with late cmds: boundary of the redesign when commands arrive with that latency (Monte Carlo "
                     "Lyapunov exponent, 10000 periods; scanned from 2 % of its stable range up).")
    for k, n in enumerate(notes, 1):
        lines.append(f"[{k}] {n}")
    return "\n".join(lines)


__all__ = ["add_arguments", "format_delay_table", "run_delay_study"]
