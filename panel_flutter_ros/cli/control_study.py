"""``panel-flutter control-study``: LQR flutter suppression through piezo patches (DESIGN §1.6).

For the uncontrolled panel and every combination of actuator layout, retained modes,
design dynamic pressure ``lambda_d`` and weight ``q``: the closed-loop stability boundary on
the full finite-element model (gain fixed, lambda swept, located exactly), its change versus
the open loop with the same damping, the boundary on the reduced design model (spillover:
full versus reduced), the largest real part at the design point, and the peak patch voltage
after an impulsive disturbance with the saturation flag against ``V_max``. Riccati failures
are listed with their reasons.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from typing import Any

import numpy as np

from ..analysis.flutter import damping_description, open_loop_stability_boundary
from ..config import load_panel, parse_mesh
from ..control.actuators import actuator_layout, parse_layout
from ..control.lqr import (
    BASES,
    METHODS,
    WEIGHTINGS,
    DesignEvaluation,
    Impulse,
    closed_loop_sweep,
    default_scan,
    design_lqr,
    evaluate_design,
    modal_basis,
    sampled_spectral_radius,
)
from ..control.scaling import UNITS
from ..model.panel import PanelModel
from .delay_study import add_arguments as add_delay_arguments
from .delay_study import format_delay_table, run_delay_study
from .progress import Progress
from .tables import aligned


def _layout(text: str) -> str:
    try:
        parse_layout(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def _lambda(text: str) -> str:
    t = text.strip()
    try:
        v = float(t[:-1]) if t.endswith("%") else float(t)
    except ValueError:
        raise argparse.ArgumentTypeError(f"lambda_design must be a number or a percentage of the open-loop "
                                         f"boundary such as 90%, got {text!r}") from None
    if not math.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError(f"lambda_design must be finite and >= 0, got {text!r}")
    return t


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return v


def _modes(text: str) -> int | None:
    if text.strip().lower() == "all":
        return None
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--modes takes positive integers or 'all', got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"--modes must be >= 1, got {v}")
    return v


def _point(text: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--impulse-at takes X,Y fractions of the panel, got {text!r}") from None
    if not (0 <= x <= 1 and 0 <= y <= 1):
        raise argparse.ArgumentTypeError(f"--impulse-at fractions must lie in [0, 1], got {text!r}")
    return x, y


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("control-study", help="LQR flutter suppression with piezo patches: closed-loop boundaries",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("config", help="panel YAML file (or an embedded panel name, e.g. ss_square)")
    p.add_argument("--actuators", nargs="+", type=_layout, metavar="LAYOUT",
                   help="one or more layouts: all | end | interior | element list such as 1,2,5 or 1-4,13-16 "
                        "(default: the config's piezo.actuators)")
    p.add_argument("--lambda-design", nargs="+", type=_lambda, metavar="L",
                   help="design dynamic pressures; a value ending in %% is a percentage of the open-loop "
                        "boundary (default: 0)")
    p.add_argument("--q", nargs="+", type=_positive, metavar="Q", help="state weights (default 1e6)")
    p.add_argument("--r", type=_positive, default=1.0, help="input weight R = r I (default 1, u in volts)")
    p.add_argument("--modes", nargs="+", type=_modes, metavar="N",
                   help="retained in-vacuo modes of the design model, or 'all' (default all)")
    p.add_argument("--weighting", choices=WEIGHTINGS, default="identity",
                   help="Q = q I (identity) or q blkdiag(Omega^2, I) (energy)")
    p.add_argument("--basis", choices=BASES, default="modal",
                   help="modal design (default) or direct LQR on the raw nodal state (demonstrates its failure)")
    p.add_argument("--units", choices=UNITS, default="si",
                   help="units of the design state that Q = q I weights: si (default), nondimensional "
                        "(w/h, x/a, tau = omega_0 t) or nondimensional_input (also u = V / V_ref); "
                        "see control/scaling.py")
    p.add_argument("--no-aero-damping", action="store_true",
                   help="drop the aerodynamic damping term (aero.aerodynamic_damping: false), as the reference "
                        "paper's undamped model")
    p.add_argument("--method", choices=METHODS, default="scipy",
                   help="python-control Riccati back end (default scipy; slycot is less accurate here)")
    p.add_argument("--damping", type=float, help="override the structural modal damping ratio zeta_s")
    p.add_argument("--mesh", help="override the mesh: NXxNY cells")
    p.add_argument("--impulse", type=float, default=Impulse().impulse,
                   help=f"disturbance impulse [N s] for the peak voltage (default {Impulse().impulse:g})")
    p.add_argument("--impulse-at", type=_point, default=(Impulse().x, Impulse().y), metavar="X,Y",
                   help="impulse location as fractions of the panel extent, x along the flow (default 0.25,0.25)")
    p.add_argument("--lambda-max", type=_positive, help="upper end of the boundary scan (default 10x the "
                                                        "two-mode coalescence estimate)")
    p.add_argument("--scan-steps", type=int, default=40,
                   help="coarse-scan steps per two-mode estimate before the exact root (default 40)")
    p.add_argument("--sample-time", type=_positive, metavar="DT",
                   help="also report the spectral radius of the sampled-data loop (ZOH every DT s) at lambda_d")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of tables")
    p.add_argument("--save", metavar="FILE.json", help="also write the JSON object to FILE.json")
    p.add_argument("--plot", metavar="FILE.png", help="closed-loop angle and largest real part versus lambda")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")
    add_delay_arguments(p)
    p.set_defaults(run=run)


def _resolve_lambda(spec: str, lam_open: float | None) -> float:
    if spec.endswith("%"):
        if lam_open is None:
            raise ValueError(f"lambda_design {spec}: the open loop has no stability boundary to take a percentage of")
        return float(spec[:-1]) / 100.0 * lam_open
    return float(spec)


def study(model: PanelModel, actuators: list[Any], lambda_designs: list[str], qs: list[float],
          modes: list[int | None], *, r: float = 1.0, weighting: str = "identity", basis: str = "modal",
          method: str = "scipy", impulse: Impulse | None = None, lam_max: float | None = None,
          steps: int = 40, sample_time: float | None = None, quiet: bool = False,
          units: str = "si") -> dict[str, Any]:
    """Run the grid; returns the JSON-ready dict (designs under ``designs``) plus ``_evaluations``."""
    imp = impulse or Impulse()
    layouts = [actuator_layout(model, a) for a in actuators]  # invalid layouts fail before any work
    imp.load(model)
    t0 = time.perf_counter()
    with Progress("open-loop boundary") as prog:
        ob = open_loop_stability_boundary(model, progress=None if quiet else prog)
    lam_open = None if ob is None else ob.lam
    t_open = time.perf_counter() - t0
    lams = [_resolve_lambda(s, lam_open) for s in lambda_designs]
    if basis == "nodal":
        modes = [None]  # the nodal design uses the full model
    grid = [(lay, n, lam, q) for lay in layouts for n in modes for lam in lams for q in qs]
    evaluations: list[DesignEvaluation] = []
    rows = []
    for i, (lay, n, lam, q) in enumerate(grid):
        t1 = time.perf_counter()
        d = design_lqr(model, lay, lam, q, r, n_modes=n, weighting=weighting, method=method, basis=basis,
                       units=units)
        ev = evaluate_design(model, d, lam_open, impulse=imp, lam_max=lam_max, steps=steps)
        row = ev.to_json()
        if sample_time is not None:
            row["sample_time_s"] = sample_time
            row["sampled_spectral_radius"] = sampled_spectral_radius(model, d, sample_time) if d.ok else None
        evaluations.append(ev)
        rows.append(row)
        if not quiet:
            res = "FAILED" if not d.ok else ("stable to scan limit" if ev.lambda_cr_closed is None
                                            else f"lambda_cr = {ev.lambda_cr_closed:.6g}")
            print(f"[{i + 1}/{len(grid)}] {lay.name} modes={d.modes} lambda_d={lam:g} q={q:g}: {res} "
                  f"({time.perf_counter() - t1:.1f} s)", file=sys.stderr, flush=True)
    cfg = model.config
    fc = None if ob is None else model.flight(ob.lam)
    return {
        "panel": cfg.name, "config": cfg.source, "mesh": f"{cfg.mesh.nx}x{cfg.mesh.ny}", "n_dof": model.n_dof,
        "structural_damping": cfg.structural_damping, "damping": damping_description(model),
        "parameter_name": model.aero.parameter_name,
        "lambda_cr_open": lam_open,
        "open_loop_frequency_hz": None if ob is None else ob.frequency_hz,
        "q_cr_open_pa": None if fc is None else fc.q,
        "weighting": weighting, "r": r, "basis": basis, "method": method, "units": units,
        "impulse": {"impulse_n_s": imp.impulse, "x_fraction": imp.x, "y_fraction": imp.y,
                    "dof": imp.load(model)[1]},
        "v_max": cfg.piezo.v_max, "c_p_n_per_v": layouts[0].c_p if layouts else None,
        "lambda_scan_max": default_scan(model, lam_max)[1],
        "timings_s": {"open_loop_boundary": round(t_open, 4), "total": round(time.perf_counter() - t0, 4)},
        "designs": rows,
        "_evaluations": evaluations,
    }


def _fmt(v: float | None, spec: str = ".6g", none: str = "-") -> str:
    return none if v is None else format(v, spec)


def format_table(res: dict[str, Any]) -> str:
    lo = res["lambda_cr_open"]
    lines = [
        f"panel {res['panel']} ({res['config']}), mesh {res['mesh']}, {res['n_dof']} DOFs; {res['damping']}",
        f"LQR: {res['basis']} design, weighting {res['weighting']}, r = {res['r']:g}, Riccati {res['method']}; "
        f"V_max = {res['v_max']:g} V; c_p = {_fmt(res['c_p_n_per_v'], '.5g')} N/V",
        f"impulse {res['impulse']['impulse_n_s']:g} N s at {res['impulse']['dof']} "
        f"(x/a = {res['impulse']['x_fraction']:g}, y/b = {res['impulse']['y_fraction']:g}); "
        f"boundaries scanned up to {res['parameter_name']} = {res['lambda_scan_max']:.6g}",
        "",
        f"uncontrolled: {res['parameter_name']}_cr = {_fmt(lo, '.6g', 'none')}"
        + ("" if lo is None else f" at {res['open_loop_frequency_hz']:.1f} Hz, q = {res['q_cr_open_pa']:.1f} Pa"),
        "",
    ]
    sampled = any("sampled_spectral_radius" in d for d in res["designs"])
    head = ["actuators", "modes", "lambda_d", "q", "lambda_cr", "change%", "reduced", "full-red%",
            "maxRe@ld", "peak V", "sat"]
    if sampled:
        head.append("rho(dt)")
    table = [head]
    notes = []
    for d in res["designs"]:
        act = d["actuators"] if isinstance(d["actuators"], str) else ",".join(map(str, d["actuators"]))
        lam_txt = ">" + _fmt(d["lambda_scan_max"], ".5g") if d["lambda_cr_closed"] is None else \
            _fmt(d["lambda_cr_closed"], ".6g")
        if d["lambda_cr_closed"] == 0.0:
            w = d.get("stable_window")
            lam_txt = "0 (never stable)" if w is None else \
                f"0 (stable {w[0]:.4g}-{_fmt(w[1], '.4g', '>' + format(d['lambda_scan_max'], '.5g'))})"
        red_txt = ">" + _fmt(d["lambda_scan_max"], ".5g") if d["lambda_cr_closed_reduced"] is None else \
            _fmt(d["lambda_cr_closed_reduced"], ".6g")
        spill = None
        if d["lambda_cr_closed"] is not None and d["lambda_cr_closed_reduced"]:
            spill = 100.0 * (d["lambda_cr_closed"] / d["lambda_cr_closed_reduced"] - 1.0)
        if d["error"]:
            notes.append(d["error"])
            row = [act, str(d["modes"]), _fmt(d["lambda_design"], ".6g"), _fmt(d["q"], ".0e"),
                   f"FAILED [{len(notes)}]", "", "", "", "", "", ""]
            if sampled:
                row.append("")
        else:
            row = [act, str(d["modes"]), _fmt(d["lambda_design"], ".6g"), _fmt(d["q"], ".0e"), lam_txt,
                   _fmt(d["change_percent"], "+.1f"), red_txt, _fmt(spill, "+.1f"),
                   _fmt(d["max_real_at_design"], ".3g"), _fmt(d["peak_voltage_v"], ".4g"),
                   "yes" if d["saturated"] else "no"]
            if sampled:
                row.append(_fmt(d.get("sampled_spectral_radius"), ".4f"))
        table.append(row)
    lines += aligned(table)
    lines += ["", "lambda_cr: closed-loop stability boundary on the full FE model (gain fixed, lambda swept);",
              "'0 (stable a-b)': unstable already at lambda = 0, stable only for a < lambda < b;",
              "change%: versus the uncontrolled boundary with the same damping; reduced: the same on the design model;",
              "full-red%: full versus reduced (negative = spillover lowers it); maxRe@ld: largest Re(s) [1/s] of",
              "the full closed loop at lambda_d; peak V: max |u| after the impulse (unsaturated), sat: peak > V_max."]
    if sampled:
        lines.append("rho(dt): spectral radius of the sampled-data loop, ZOH at the given sample time (>1: unstable).")
    for k, n in enumerate(notes, 1):
        lines.append(f"[{k}] {n}")
    return "\n".join(lines)


def plot_study(model: PanelModel, res: dict[str, Any], path: str, quiet: bool = False) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    evs: list[DesignEvaluation] = [e for e in res["_evaluations"] if e.design.ok]
    lo = res["lambda_cr_open"] or default_scan(model)[0]
    tops = [e.lambda_cr_closed for e in evs if e.lambda_cr_closed is not None] + [lo]
    lam_hi = 1.15 * max(tops)
    lams = np.linspace(0.0, lam_hi, 80)
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 8), sharex=True)
    curves = [("uncontrolled", None, "k")] + [
        (f"{e.design.layout.name} N={e.design.modes} λd={e.design.lambda_design:g} q={e.design.q:g}", e.design, None)
        for e in evs]
    with Progress(f"plot sweeps ({len(curves)})") as prog:
        for i, (label, design, color) in enumerate(curves):
            sw = closed_loop_sweep(model, design, lams)
            kw = {"color": color, "lw": 2.0} if color else {"lw": 1.0}
            ax1.plot(sw["lam"], sw["angle_deg"], label=label, **kw)
            ax2.plot(sw["lam"], sw["max_real"], label=label, **kw)
            if not quiet:
                prog((i + 1) / len(curves))
    ax1.set_ylabel("orientation angle, two lowest closed-loop modes [deg]")
    ax1.set_ylim(0, 92)
    ax2.axhline(0.0, color="0.5", lw=0.8)
    ax2.set_ylabel("largest Re(s) [1/s]")
    ax2.set_xlabel(f"{res['parameter_name']} (gain fixed at its design)")
    ax1.legend(fontsize=7, ncol=2)
    ax1.set_title(f"{res['panel']} {res['mesh']}: {res['damping']}")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    mesh = parse_mesh(args.mesh, "--mesh")
    cfg = load_panel(args.config)
    if mesh:
        cfg = cfg.with_mesh(*mesh)
    if args.damping is not None:
        cfg = cfg.with_damping(args.damping)
    if args.no_aero_damping:
        cfg = cfg.with_aerodynamic_damping(False)
    if args.scan_steps < 2:
        raise ValueError("--scan-steps must be >= 2")
    model = PanelModel.from_config(cfg)
    actuators = args.actuators or [cfg.piezo.actuators]
    for n in args.modes or []:
        if n is not None:
            if n > model.n_dof:
                raise ValueError(f"--modes {n}: the model has only {model.n_dof} modes")
            modal_basis(model, n)  # rejects counts that split a degenerate pair, before any long work
    if args.delay_samples:
        return _run_delay(model, args, actuators)
    imp = Impulse(args.impulse, *args.impulse_at)
    res = study(model, actuators, args.lambda_design or ["0"], args.q or [1e6], args.modes or [None], r=args.r,
                weighting=args.weighting,
                basis=args.basis, method=args.method, impulse=imp, lam_max=args.lambda_max,
                steps=args.scan_steps, sample_time=args.sample_time, quiet=args.quiet, units=args.units)
    if args.plot:
        plot_study(model, res, args.plot, quiet=args.quiet)
    public = {k: v for k, v in res.items() if not k.startswith("_")}
    if args.save:
        with open(args.save, "w") as fh:
            json.dump(public, fh, indent=2)
    if args.json:
        print(json.dumps(public, indent=2))
    else:
        print(format_table(public))
        if args.plot:
            print(f"\nplot written to {args.plot}")
    failed = [d for d in public["designs"] if d["error"]]
    if public["designs"] and len(failed) == len(public["designs"]):
        print(f"panel-flutter control-study: error: every design failed ({len(failed)} of {len(failed)}): "
              f"{failed[0]['error'].split('. ')[0]}", file=sys.stderr)
        return 1
    return 0


def _run_delay(model: PanelModel, args: argparse.Namespace, actuators: list[Any]) -> int:
    if args.basis != "modal":
        raise ValueError("the delay study designs on the modal basis (--basis modal)")
    res = run_delay_study(model, args, actuators)
    public = {k: v for k, v in res.items() if not k.startswith("_")}
    if args.save:
        with open(args.save, "w") as fh:
            json.dump(public, fh, indent=2)
    print(json.dumps(public, indent=2) if args.json else format_delay_table(res))
    return 0
