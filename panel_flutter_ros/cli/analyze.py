"""``panel-flutter analyze``: modal analysis, flutter boundaries and the orientation-angle table."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

import numpy as np

from ..analysis.dlm_flutter import DlmFlutterResult, DlmSettings, dlm_flutter
from ..analysis.flutter import (
    coalescence_boundary,
    coalescence_sweep,
    divergence_boundary,
    open_loop_stability_boundary,
)
from ..analysis.orientation import METRICS
from ..config import ConfigError, load_panel, parse_mesh
from ..model.panel import PanelModel
from .progress import Progress

ANGLE_FRACTIONS = (0.0, 0.25, 0.50, 0.75, 0.90, 0.95, 0.99)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("analyze", help="modal analysis, flutter boundary and orientation angles of a panel",
                       description=__doc__)
    p.add_argument("config", help="panel YAML file (or the name of an embedded panel, e.g. ss_square)")
    p.add_argument("--mesh", help="override the mesh: NXxNY cells (chordwise x spanwise)")
    p.add_argument("--metric", choices=METRICS, default="mass", help="orientation-angle inner product")
    p.add_argument("--damping", type=float, help="override the structural modal damping ratio zeta_s")
    p.add_argument("--no-aero-damping", action="store_true",
                   help="drop the aerodynamic damping term of the theory (aero.aerodynamic_damping: false), "
                        "e.g. piston theory as the reference paper's undamped model")
    dl = p.add_argument_group("doublet lattice (subsonic lifting plates; on by default for aero.theory subsonic)")
    dl.add_argument("--no-dlm", action="store_true", help="skip the doublet-lattice p-k flutter analysis")
    dl.add_argument("--dlm-grid", type=parse_mesh, default=(DlmSettings.n_chord, DlmSettings.n_span),
                    metavar="NCxNS", help=f"DLM boxes chordwise x spanwise (default {DlmSettings.n_chord}x"
                                          f"{DlmSettings.n_span})")
    dl.add_argument("--dlm-modes", type=int, default=DlmSettings.modes,
                    help=f"in-vacuo modes in the p-k analysis (default {DlmSettings.modes})")
    dl.add_argument("--dlm-speed-max", type=float, help="upper end of the p-k speed sweep [m/s]")
    dl.add_argument("--dlm-kmax", type=float, default=DlmSettings.k_max,
                    help=f"largest reduced frequency omega b/U of the aerodynamic table (default "
                         f"{DlmSettings.k_max:g}); the sweep starts at U = omega_N b / k_max")
    dl.add_argument("--no-reflection", action="store_true",
                    help="no image wing: the root is not on a wall (default: the root plane is a wall)")
    dl.add_argument("--vg-plot", metavar="FILE.png", help="V-g, V-f and orientation-angle plot of the p-k solution")
    p.add_argument("--points", type=int, default=0, help="points of the lambda sweep (default: by mesh size)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of tables")
    p.add_argument("--plot", metavar="FILE.png", help="write frequency/angle/mode-shape figure")
    p.set_defaults(run=run)


def analyze(model: PanelModel, metric: str = "mass", points: int = 0, quiet: bool = False,
            dlm: DlmSettings | None = None) -> dict[str, Any]:
    """All numbers ``analyze`` reports, as a JSON-ready dict (plus private arrays under ``_``).

    ``dlm``: settings of the doublet-lattice p-k analysis run for subsonic (lifting-plate) panels;
    None skips it.
    """
    omega, _ = model.lowest_modes(10)
    name = model.aero.parameter_name
    with Progress("coalescence boundary") as prog:
        co = coalescence_boundary(model, progress=None if quiet else prog)
    with Progress("stability boundary") as prog:
        st = open_loop_stability_boundary(model, progress=None if quiet else prog)
    dv = divergence_boundary(model)
    n_pts = points or (121 if model.n_dof <= 400 else 41)
    # Sweep slightly past the merge so the curves show what happens after it.
    lams = np.unique(np.concatenate([np.linspace(0.0, 1.08 * co.lam, n_pts), [co.lam * f for f in ANGLE_FRACTIONS],
                                     [co.lam * 0.999, co.lam]]))
    with Progress(f"{name} sweep ({len(lams)} points)") as prog:
        sw = coalescence_sweep(model, lams, metric=metric, progress=None if quiet else prog)
    table = [[float(co.lam * f), float(np.interp(co.lam * f, sw.lam, sw.angle_deg))] for f in ANGLE_FRACTIONS]
    fc = model.flight(co.lam)
    out: dict[str, Any] = {
        "panel": model.config.name,
        "config": model.config.source,
        "mesh": f"{model.config.mesh.nx}x{model.config.mesh.ny}",
        "element": model.config.mesh.element,
        "n_dof": model.n_dof,
        "metric": metric,
        "parameter_name": name,
        "parameter_unit": model.aero.parameter_unit,
        "frequencies_hz": [float(w / (2 * np.pi)) for w in omega],
        "frequencies_nondimensional": [float(w / model.frequency_scale) for w in omega],
        "lambda_cr": co.lam,
        "q_cr_pa": fc.q,
        "velocity_cr_m_s": fc.velocity,
        "flutter_frequency_hz": co.frequency_hz,
        "coalescence_frequency_hz": co.frequency_hz,
        "coalescing_modes": list(co.modes),
        "coalescence_oscillatory": co.oscillatory,
        "coalescence_after_divergence": co.after_divergence,
        "divergence": None if dv is None else {"lambda": dv.lam, "q_pa": dv.q_pa, "velocity_m_s": dv.velocity_m_s},
        "lambda_stability": None if st is None else st.lam,
        "stability": None if st is None else {
            "lambda": st.lam, "q_pa": st.q_pa, "velocity_m_s": st.velocity_m_s,
            "frequency_hz": st.frequency_hz, "damping": st.damping, "unstable_at_start": st.unstable_at_start},
        "structural_damping": model.config.structural_damping,
        "angle_table": [{"fraction": f, name: lam, "angle_deg": a} for f, (lam, a) in zip(ANGLE_FRACTIONS, table,
                                                                                        strict=True)],
        "angle_curve": [[float(x), float(a)] for x, a in zip(sw.lam, sw.angle_deg, strict=True)],
    }
    if model.config.aero.theory == "subsonic":
        _subsonic_flutter(model, out, co, st, dv, dlm, quiet)
    out["_sweep"] = sw
    out["_boundary"] = co
    return out


def _subsonic_flutter(model: PanelModel, out: dict[str, Any], co, st, dv, dlm: DlmSettings | None,
                      quiet: bool) -> None:
    """Flutter of a lifting plate in low-speed flow: the panel formula's numbers, each with its mechanism
    and damping, and (``dlm`` given) the doublet-lattice p-k result, which is then the flutter speed."""
    zeta = model.config.structural_damping
    pf: dict[str, Any] = {"theory": "quasi-steady, DESIGN §1.2, a wall-panel approximation",
                          "divergence_speed_m_s": None if dv is None else dv.velocity_m_s}
    if st is None:
        pf["stability"] = f"stable up to the scan limit with zeta_s = {zeta:g}"
        pf["flutter_speed_m_s"] = None
    elif st.unstable_at_start:
        pf["stability"] = (f"unstable as soon as U > 0 with zeta_s = {zeta:g}: mode at {st.frequency_hz:.4g} Hz has "
                           "negative aerodynamic damping in this formula (not a flutter speed; add structural "
                           "damping to get a finite boundary)")
        pf["flutter_speed_m_s"] = None
    else:
        pf["stability"] = (f"damped oscillatory instability at U = {st.velocity_m_s:.4g} m/s, {st.frequency_hz:.4g} Hz "
                           f"with zeta_s = {zeta:g} (set by the assumed structural damping)")
        pf["flutter_speed_m_s"] = st.velocity_m_s
        pf["flutter_frequency_hz"] = st.frequency_hz
    pf["coalescence"] = ("oscillatory merge" if co.oscillatory and not co.after_divergence
                         else "no oscillatory coalescence before static divergence")
    out["panel_formula"] = pf
    out["divergence_speed_m_s"] = pf["divergence_speed_m_s"]
    res: DlmFlutterResult | None = None
    if dlm is not None:
        with Progress("doublet lattice + p-k") as prog:
            res = dlm_flutter(model, dlm, progress=None if quiet else (lambda _label, f: prog(f)))
        out["dlm"] = res.summary()
        out["_dlm"] = res
    f = None if res is None else res.flutter
    if f is not None:
        out["flutter_speed_m_s"] = f.speed
        out["flutter_frequency_hz"] = f.frequency_hz
        out["flutter_boundary"] = "doublet lattice p-k"
        out["flutter_mechanism"] = (f"bending-torsion flutter of modes {f.branch + 1} and {f.partner + 1} "
                                    f"(doublet-lattice p-k, zeta_s = {zeta:g})")
    elif pf["flutter_speed_m_s"] is not None:
        out["flutter_speed_m_s"] = pf["flutter_speed_m_s"]
        out["flutter_frequency_hz"] = pf["flutter_frequency_hz"]
        out["flutter_boundary"] = "panel formula, stability with the configured damping"
        out["flutter_mechanism"] = pf["stability"]
    else:
        out["flutter_speed_m_s"] = None
        out["flutter_boundary"] = "none"
        out["flutter_mechanism"] = ("no flutter found by the doublet-lattice p-k analysis up to "
                                    f"{res.pk.speeds[-1]:.4g} m/s" if res is not None else pf["stability"])


def _print_dlm(d: dict[str, Any], pr) -> None:
    pr("")
    pr(f"doublet lattice + p-k (lifting surface; {d['grid']} boxes, {d['modes']} modes, "
       f"{'image wing at the root wall' if d['reflection'] else 'no root wall'}, Mach {d['mach']:g}, "
       f"rho = {d['air_density']:g} kg/m^3)")
    pr(f"  lift slope dC_L/dalpha: VLM {d['lift_slope_vlm_per_rad']:.4f} /rad, DLM at k -> 0 "
       f"{d['lift_slope_dlm_k0_per_rad']:.4f} /rad")
    lo, hi = d["speed_range_m_s"]
    if d["unstable_at_lowest_speed"]:
        pr(f"  WARNING: mode(s) {', '.join(map(str, d['unstable_at_lowest_speed']))} already unstable at the lowest "
           f"speed {lo:.4g} m/s: an instability lies below the sweep (lower --dlm-modes or raise --dlm-kmax)")
    f = d["flutter"]
    if f is None:
        pr(f"  no flutter between {lo:.4g} and {hi:.4g} m/s")
    else:
        pr(f"  flutter: U = {f['speed_m_s']:.4f} m/s, {f['frequency_hz']:.4f} Hz, mode {f['branch_mode']} with "
           f"mode {f['partner_mode']} (k = omega b/U = {f['reduced_frequency']:.4f}, q = "
           f"{f['dynamic_pressure_pa']:.5g} Pa)")
    dv = d["divergence"]
    pr(f"  divergence: none between {lo:.4g} and {hi:.4g} m/s" if dv is None
       else f"  divergence: {dv['speed_m_s']:.4g} m/s")
    ang = d["orientation_angle"]
    if ang is not None:
        curve = np.array(ang["curve"])
        i = int(np.argmin(curve[:, 1]))
        pr(f"  orientation angle of modes {ang['modes'][0]} and {ang['modes'][1]} along the p-k solution "
           f"(mass metric): {curve[0, 1]:.1f} deg at {curve[0, 0]:.3g} m/s, {ang['at_flutter_deg']:.1f} deg at the "
           f"flutter speed, minimum {curve[i, 1]:.1f} deg at {curve[i, 0]:.3g} m/s")
        fu = f["speed_m_s"]
        pr(f"  {'% of U_f':>10} {'U [m/s]':>10} {'angle [deg]':>12}")
        for frac in (0.25, 0.5, 0.75, 0.9, 0.95, 1.0, 1.5, 2.0):
            u = frac * fu
            if curve[0, 0] <= u <= curve[-1, 0]:
                pr(f"  {100 * frac:>10.0f} {u:>10.3f} {np.interp(u, curve[:, 0], curve[:, 1]):>12.2f}")


def print_report(r: dict[str, Any], file=None) -> None:
    file = sys.stdout if file is None else file  # looked up per call (callers may redirect stdout)
    name = r["parameter_name"]
    pr = lambda *a: print(*a, file=file)  # noqa: E731
    pr(f"panel {r['panel']}  ({r['config']})")
    pr(f"mesh {r['mesh']} {r['element']}, {r['n_dof']} free DOFs, structural zeta_s = {r['structural_damping']:g}")
    pr("")
    pr("in-vacuo natural frequencies")
    pr(f"  {'mode':>4} {'f [Hz]':>12} {'omega a^2 sqrt(rho h/D)':>24}")
    for i, (f, nd) in enumerate(zip(r["frequencies_hz"], r["frequencies_nondimensional"], strict=True), 1):
        pr(f"  {i:>4} {f:>12.3f} {nd:>24.4f}")
    pr("")
    dv = r["divergence"]
    if dv is not None:
        pr(f"static divergence: {name} = {dv['lambda']:.6f}  "
           f"(q = {dv['q_pa']:.6g} Pa, U = {dv['velocity_m_s']:.6g} m/s)")
    pr(f"coalescence boundary (damping off): {name}_cr = {r['lambda_cr']:.6f}")
    modes = f"modes {r['coalescing_modes'][0]} and {r['coalescing_modes'][1]} merge"
    if r["coalescence_oscillatory"]:
        pr(f"  q_cr = {r['q_cr_pa']:.6g} Pa, U = {r['velocity_cr_m_s']:.6g} m/s, flutter frequency "
           f"{r['coalescence_frequency_hz']:.4f} Hz, {modes}")
    else:
        pr(f"  q_cr = {r['q_cr_pa']:.6g} Pa, U = {r['velocity_cr_m_s']:.6g} m/s, {modes} with Re(omega^2) < 0: "
           "a non-oscillatory merge, not a flutter point")
    if r["coalescence_after_divergence"]:
        pr("  (the merge comes after static divergence)")
    st = r["stability"]
    if st is None:
        pr(f"stability boundary ({r['structural_damping']:g} structural damping): none found")
    elif st["unstable_at_start"]:
        pr(f"stability boundary ({st['damping']}): unstable as soon as {name} > 0 "
           f"(mode at {st['frequency_hz']:.4f} Hz has negative aerodynamic damping; add structural damping)")
    else:
        pr(f"stability boundary ({st['damping']}): {name} = {st['lambda']:.6f}")
        pr(f"  q = {st['q_pa']:.6g} Pa, U = {st['velocity_m_s']:.6g} m/s, unstable mode at {st['frequency_hz']:.4f} Hz"
           f", {100 * (st['lambda'] / r['lambda_cr'] - 1):+.3f} % versus coalescence")
    if "panel_formula" in r:
        pf = r["panel_formula"]
        pr(f"panel formula ({pf['theory']}): {pf['stability']}; {pf['coalescence']}")
        if "dlm" in r:
            _print_dlm(r["dlm"], pr)
        pr("")
        if r["flutter_speed_m_s"] is not None:
            pr(f"flutter speed: {r['flutter_speed_m_s']:.4g} m/s at {r['flutter_frequency_hz']:.4g} Hz — "
               f"{r['flutter_mechanism']}")
        else:
            pr(f"flutter speed: none — {r['flutter_mechanism']}")
    pr("")
    pr(f"orientation angle of the two lowest modes ({r['metric']} metric)")
    pr(f"  {'% of cr':>8} {name:>14} {'angle [deg]':>12}")
    for row in r["angle_table"]:
        pr(f"  {100 * row['fraction']:>8.0f} {row[name]:>14.4f} {row['angle_deg']:>12.3f}")


def run(args: argparse.Namespace) -> int:
    mesh = parse_mesh(args.mesh, "--mesh")  # before loading anything: a bad size fails at once
    cfg = load_panel(args.config)
    if mesh:
        cfg = cfg.with_mesh(*mesh)
    if args.damping is not None:
        if args.damping < 0:
            raise ConfigError(f"--damping must be >= 0, got {args.damping}")
        cfg = cfg.with_damping(args.damping)
    if args.no_aero_damping:
        cfg = cfg.with_aerodynamic_damping(False)
    model = PanelModel.from_config(cfg)
    dlm = None
    if cfg.aero.theory == "subsonic" and not args.no_dlm:
        dlm = DlmSettings(n_chord=args.dlm_grid[0], n_span=args.dlm_grid[1], modes=args.dlm_modes,
                          reflection=not args.no_reflection, speed_max=args.dlm_speed_max, k_max=args.dlm_kmax)
    r = analyze(model, args.metric, args.points, quiet=False, dlm=dlm)
    if args.plot:
        from .plots import analysis_figure

        analysis_figure(model, r, args.plot)
        r["plot"] = args.plot
    if args.vg_plot:
        if "_dlm" not in r:
            raise ValueError("--vg-plot needs the doublet-lattice analysis (a subsonic panel, without --no-dlm)")
        from .plots import vg_figure

        vg_figure(r["_dlm"], args.vg_plot, title=model.config.name)
        r["vg_plot"] = args.vg_plot
    if args.json:
        print(json.dumps({k: v for k, v in r.items() if not k.startswith("_")}, indent=1))
    else:
        print_report(r)
        if args.plot:
            print(f"\nfigure written to {args.plot}")
        if args.vg_plot:
            print(f"V-g figure written to {args.vg_plot}")
    return 0
