"""Benchmark and convergence: doublet-lattice p-k flutter of the swept plates and the Goland wing.

Run: .venv/bin/python bench/dlm_flutter.py [--quick]

Prints (Markdown) the tables of docs/swept_plate.md §DLM: lift slope of the planform (VLM, DLM k -> 0,
Helmbold's formula), the Goland wing (strip theory and DLM against published values), the swept
plates' DLM flutter point versus aerodynamic grid, FE mesh, retained modes and the root wall, and
the cost of each step.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from panel_flutter_ros.aero.dlm import (
    DoubletLattice,
    SampledModes,
    default_reduced_frequencies,
    gaf_table,
    planform_grid,
)
from panel_flutter_ros.aero.theodorsen import strip_generalized_forces
from panel_flutter_ros.analysis.dlm_flutter import DlmSettings, dlm_flutter
from panel_flutter_ros.analysis.pk import AeroelasticSystem, FunctionAerodynamics, pk_sweep
from panel_flutter_ros.config import load_panel
from panel_flutter_ros.model import PanelModel
from panel_flutter_ros.model.beam import goland_wing
from panel_flutter_ros.model.elements import gauss_legendre_01


def helmbold(aspect_ratio: float, sweep_half_chord_deg: float) -> float:
    """DATCOM/Helmbold lift slope [1/rad] of a full wing of aspect ratio A (incompressible, kappa = 1)."""
    A = aspect_ratio
    t = math.tan(math.radians(sweep_half_chord_deg))
    return 2 * math.pi * A / (2 + math.sqrt(A**2 * (1 + t**2) + 4))


def lift_slopes() -> None:
    print("## Lift slope of the swept planform (chord 0.2 m, semi-span 0.4 m, 30 deg; image wing at the root)\n")
    print("| boxes (chord x span) | VLM dC_L/dalpha [1/rad] | DLM at k = 1e-3 / b | Helmbold (A = 4, 30 deg) |")
    print("|---|---|---|---|")
    for nc, ns in ((4, 8), (8, 16), (12, 24), (16, 32)):
        d = DoubletLattice(planform_grid(0.2, 0.4, 30.0, nc, ns), 0.05)
        print(f"| {nc} x {ns} | {d.lift_slope().real:.4f} | {d.lift_slope(d.pressure_matrix(1e-3 / 0.1)).real:.4f} "
              f"| {helmbold(4.0, 30.0):.4f} |")
    print()


def goland(quick: bool) -> None:
    beam = goland_wing(20)
    n = 4
    omega, Phi = beam.modes(n)
    b = beam.chord / 2
    a = beam.x_ea / b - 1
    s, w = gauss_legendre_01(40)
    h, th = beam.span_shapes(s * beam.span, Phi)
    print("## Goland wing (Goland 1945; beam model model/beam.py, 20 elements, 4 modes)\n")
    print(f"in-vacuo frequencies [rad/s]: {', '.join(f'{x:.2f}' for x in omega)}\n")
    print("| aerodynamics | air density [kg/m^3] | flutter speed [m/s] | flutter frequency [rad/s] | published "
          "| time [s] |")
    print("|---|---|---|---|---|---|")
    for rho in (1.225, 1.02):
        t0 = time.perf_counter()
        sysm = AeroelasticSystem(np.eye(n), np.zeros((n, n)), np.diag(omega**2),
                                 FunctionAerodynamics(lambda k: strip_generalized_forces(k, b, a, h, th,
                                                                                          w * beam.span)), b, rho)
        f = pk_sweep(sysm, np.linspace(60, 250, 96)).first("flutter")
        pub = "137.2 m/s, 70.7 rad/s (Goland 1945, sea level)" if rho == 1.225 else "—"
        print(f"| Theodorsen strip theory | {rho} | {f.speed:.2f} | {2 * np.pi * f.frequency_hz:.2f} | {pub} | "
              f"{time.perf_counter() - t0:.2f} |")
    grids = ((6, 16),) if quick else ((4, 10), (6, 16), (8, 24))
    for nc, ns in grids:
        t0 = time.perf_counter()
        g = planform_grid(beam.chord, beam.span, 0.0, nc, ns)
        dlm = DoubletLattice(g, 0.0)
        wj, wxj = beam.sample(Phi, g.downwash_points[:, :2])
        wl, _ = beam.sample(Phi, g.force_points[:, :2])
        tab = gaf_table(dlm, SampledModes(wj, wxj, wl), b, default_reduced_frequencies(omega[-1] * b / 60 * 1.05))
        for rho in (1.225, 1.02):
            sysm = AeroelasticSystem(np.eye(n), np.zeros((n, n)), np.diag(omega**2), tab, b, rho)
            f = pk_sweep(sysm, np.linspace(60, 250, 96)).first("flutter")
            pub = ("166 m/s (3-D UVLM, SHARPy regression test TestGolandFlutter, rho = 1.02)" if rho == 1.02
                   else "—")
            print(f"| DLM {nc} x {ns} boxes, image wing | {rho} | {f.speed:.2f} | {2 * np.pi * f.frequency_hz:.2f} | "
                  f"{pub} | {time.perf_counter() - t0:.2f} |")
    print()


def swept(quick: bool) -> None:
    print("## Swept plates: DLM p-k flutter versus discretization\n")
    print("| plate | FE mesh | DLM boxes | modes | image wing | f1, f2 [Hz] | flutter U [m/s] | f [Hz] | modes | "
          "angle at flutter [deg] | min angle [deg] at U | divergence U [m/s] | time [s] |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    cases = [("swept_cantilever_tested", (6, 7), (8, 16), 6, True),
             ("swept_cantilever", (6, 7), (8, 16), 6, True)]
    if not quick:
        cases += [("swept_cantilever_tested", (12, 14), (8, 16), 6, True),
                  ("swept_cantilever_tested", (24, 28), (8, 16), 6, True),
                  ("swept_cantilever_tested", (12, 14), (12, 24), 6, True),
                  ("swept_cantilever_tested", (12, 14), (16, 32), 6, True),
                  ("swept_cantilever_tested", (12, 14), (8, 16), 4, True),
                  ("swept_cantilever_tested", (12, 14), (8, 16), 8, True),
                  ("swept_cantilever_tested", (12, 14), (8, 16), 6, False),
                  ("swept_cantilever", (12, 14), (8, 16), 6, True),
                  ("swept_cantilever", (24, 28), (8, 16), 6, True)]
    for name, mesh, boxes, modes, refl in cases:
        t0 = time.perf_counter()
        cfg = load_panel(name).with_mesh(*mesh)
        r = dlm_flutter(PanelModel.from_config(cfg), DlmSettings(n_chord=boxes[0], n_span=boxes[1], modes=modes,
                                                                 reflection=refl))
        f, d = r.flutter, r.divergence
        fr = r.omega / (2 * np.pi)
        ang = r.angle_deg
        amin = "—" if ang is None else f"{ang.min():.1f} at {r.pk.speeds[int(np.argmin(ang))]:.1f}"
        fl = "none" if f is None else f"{f.speed:.2f} | {f.frequency_hz:.3f} | {f.branch + 1}+{f.partner + 1}"
        if f is None:
            fl += " | — | —"
        print(f"| {name} | {mesh[0]}x{mesh[1]} | {boxes[0]}x{boxes[1]} | {modes} | {'yes' if refl else 'no'} | "
              f"{fr[0]:.3f}, {fr[1]:.3f} | {fl} | "
              f"{'—' if r.angle_at_flutter() is None else f'{r.angle_at_flutter():.1f}'} | {amin} | "
              f"{'none' if d is None else f'{d.speed:.1f}'} | {time.perf_counter() - t0:.1f} |")
    print()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="fewer grids (about 1 min)")
    args = ap.parse_args()
    lift_slopes()
    goland(args.quick)
    swept(args.quick)


if __name__ == "__main__":
    main()
