"""Benchmark: exact flutter-boundary location vs fixed-step sweeps, and cost vs mesh size.

Run: .venv/bin/python bench/flutter_boundary.py [--max-mesh 32]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from panel_flutter_ros.analysis.flutter import coalescence_boundary, pencil_eigs
from panel_flutter_ros.analysis.grid_search import grid_boundary
from panel_flutter_ros.config import load_panel
from panel_flutter_ros.model import PanelModel


def fixed_step_sweep(model: PanelModel, step: float) -> tuple[float, int]:
    """First grid point lambda = k * step at which a complex pair appears (what a sweep reports)."""
    def complexity(lam: float) -> float:
        mu, _ = pencil_eigs(model, lam, 6)
        return float(np.max(np.abs(mu.imag) / np.abs(mu)))

    g = grid_boundary(complexity, step, 2000.0, tol=1e-7)
    if g.first_unstable is None:
        raise RuntimeError(f"no coalescence on the grid up to {g.lam_max:g}")
    return g.first_unstable, g.evaluations


def timed(fn, repeat: int = 3):
    best, out = np.inf, None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--max-mesh", type=int, default=32)
    args = ap.parse_args()

    model = PanelModel.from_file("ss_square")
    t_exact, exact = timed(lambda: coalescence_boundary(model))
    # reference: the same model solved far tighter than any method below
    ref = coalescence_boundary(model, rtol=1e-13).lam
    print("## Locating lambda_cr on the 4x4 BFS panel (64 DOFs)")
    print(f"reference lambda_cr = {ref:.9f}\n")
    print("| method | lambda_cr | rel. error | eigen-solutions | time [ms] | time / exact |")
    print("|---|---|---|---|---|---|")
    rows = [("exact (scan + Brent on discriminant, rtol 1e-10)", exact.lam, exact.evaluations, t_exact)]
    for step in (40.0, 1.0):
        t, (lam, n) = timed(lambda s=step: fixed_step_sweep(model, s))
        rows.append((f"fixed-step sweep, d lambda = {step:g}", lam, n, t))
    for name, lam, n, t in rows:
        print(f"| {name} | {lam:.6f} | {abs(lam / ref - 1):.2e} | {n} | {1e3 * t:.1f} | {t / t_exact:.2f} |")

    print("\n## Assembly and eigen-solution cost versus mesh size (BFS, simply supported square)")
    print("| mesh | DOFs | assembly [s] | 10 lowest modes [s] | coalescence boundary [s] | lambda_cr |")
    print("|---|---|---|---|---|---|")
    cfg = load_panel("ss_square")
    sizes, t_asm, t_eig = [], [], []
    for n in [k for k in (4, 8, 12, 16, 24, 32, 48) if k <= args.max_mesh]:
        c = cfg.with_mesh(n, n)
        ta, m = timed(lambda c=c: PanelModel.from_config(c), repeat=1 if n > 16 else 3)
        te, _ = timed(lambda m=m: m.lowest_modes(10), repeat=1)
        tb, b = timed(lambda m=m: coalescence_boundary(m), repeat=1)
        sizes.append(m.n_dof)
        t_asm.append(ta)
        t_eig.append(te)
        print(f"| {n}x{n} | {m.n_dof} | {ta:.3f} | {te:.3f} | {tb:.2f} | {b.lam:.4f} |")
    big = np.array(sizes) >= 200
    if big.sum() >= 2:
        ea = np.polyfit(np.log(np.array(sizes)[big]), np.log(np.array(t_asm)[big]), 1)[0]
        ee = np.polyfit(np.log(np.array(sizes)[big]), np.log(np.array(t_eig)[big]), 1)[0]
        print(f"\ngrowth exponent (time ~ DOFs^p, meshes with >= 200 DOFs): assembly p = {ea:.2f}, "
              f"lowest modes p = {ee:.2f}")


if __name__ == "__main__":
    main()
