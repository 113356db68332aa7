"""Orientation angles versus lambda, open and closed loop, with the boundaries marked (issue 10, item 5).

    .venv/bin/python bench/angle_curves.py [--png docs/figures/angle_curves.png] [--points 60]

For the ss_square panel: the damped open loop and the closed loop of the controller node's default
LQR (8 modes, q = 3e7, lambda_d = 410, discrete at 0.5 ms, lock-step: d = 0) and of the
delay-compensated design for one period of delay (d = 1, 8 modes, q = 3e6). Per loop: the angle
of "the two lowest modes" as the monitor computes it today (continuous ``S - B G``), the
critical-pair angle and the mirror angle of :mod:`panel_flutter_ros.analysis.critical_pair`.
Prints the angles at fractions of each boundary, the one-time tracking cost and the cost of one
per-lambda evaluation (what the monitor's model estimator pays per update); writes the figure.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import panel_flutter_ros  # noqa: F401  (sets single-threaded BLAS before numpy loads)
from panel_flutter_ros.analysis.flutter import state_sweep
from panel_flutter_ros.analysis.orientation import metric_weight
from panel_flutter_ros.analysis.statespace import state_matrices
from panel_flutter_ros.control.delayed import (
    LoopTiming,
    critical_pair_tracker,
    delayed_closed_loop_boundary,
    design_delayed_lqr,
)
from panel_flutter_ros.model.panel import PanelModel

FRACTIONS = (0.0, 0.5, 0.8, 0.9, 0.95, 0.99, 1.0, 1.01)
THRESHOLDS_DEG = (30.0, 12.0)  # the monitor's WARN / ERROR angles


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--png", default="docs/figures/angle_curves.png")
    ap.add_argument("--points", type=int, default=60, help="tracking grid points from 0 to the boundary")
    ap.add_argument("--curve-points", type=int, default=161, help="lambda points per plotted curve")
    args = ap.parse_args(argv)
    model = PanelModel.from_file("ss_square")
    weight = metric_weight(model, "mass")
    loops = [("open loop (aerodynamic damping)", None)]
    for label, q, d in (("closed loop, node default (d = 0, q = 3e7)", 3e7, 0),
                        ("closed loop, one period late (d = 1, q = 3e6)", 3e6, 1)):
        loops.append((label, design_delayed_lqr(model, "all", 410.0, q, n_modes=8, timing=LoopTiming(5e-4, 1, d))))
    results = []
    for label, gain in loops:
        t0 = time.perf_counter()
        if gain is None:
            tracker, matrix = critical_pair_tracker(model, None, points=args.points)
        else:
            b = delayed_closed_loop_boundary(model, gain).lam
            tracker, matrix = critical_pair_tracker(model, gain, boundary=b, points=args.points)
        t_track = time.perf_counter() - t0
        b = tracker.boundary
        A = matrix(0.97 * b)
        t0 = time.perf_counter()
        for _ in range(10):
            tracker.evaluate(0.97 * b, A)
        t_eval = (time.perf_counter() - t0) / 10
        t0 = time.perf_counter()
        for _ in range(10):
            matrix(0.97 * b * (1 + 1e-9 * _))
        t_matrix = (time.perf_counter() - t0) / 10
        lams = np.linspace(0.0, 1.1 * b, args.curve_points)
        cur = tracker.curve(lams, matrix)
        two_fn = _two_lowest_matrix(model, gain)
        two = None if two_fn is None else state_sweep(two_fn, lams, weight)["angle_deg"]
        results.append((label, tracker, lams, cur, two))
        print(f"{label}: boundary {b:.6g}; partner closest at lambda {tracker.partner_lam:.5g} "
              f"({tracker.min_pair_angle_deg:.2f} deg); tracking {t_track:.1f} s ({len(tracker.lam)} points), "
              f"per update: evaluate {t_eval * 1e3:.1f} ms + loop matrix {t_matrix * 1e3:.1f} ms")
        print(f"   {'% of bnd':>8} {'lambda':>9} {'two lowest':>10} {'pair':>7} {'mirror':>7} {'f crit Hz':>9} "
              f"{'f partner':>9} {'zeta crit':>9}")
        for f in FRACTIONS:
            lam = f * b
            st = tracker.evaluate(lam, matrix(lam))
            two_txt = "-" if two_fn is None else f"{state_sweep(two_fn, [lam], weight)['angle_deg'][0]:.2f}"
            print(f"   {100 * f:8.0f} {lam:9.2f} {two_txt:>10} {st.pair_angle_deg:7.2f} {st.mirror_angle_deg:7.2f} "
                  f"{st.frequencies_hz[0]:9.1f} {st.frequencies_hz[1]:9.1f} {st.damping_ratios[0]:9.4f}")
        if gain is not None:
            fr = np.arange(0.80, 1.0 + 1e-9, 0.0025)
            mirror = tracker.curve(fr * b, matrix)["mirror_angle_deg"]
            for th in THRESHOLDS_DEG:
                k = next(i for i in range(len(fr)) if np.all(mirror[i:] < th))
                print(f"   mirror angle below {th:g} deg from {100 * fr[k]:.2f} % of the boundary "
                      f"(lambda {fr[k] * b:.1f}; 0.25 % steps from 80 %)")
    _plot(results, args.png)
    print(f"figure written to {args.png}")
    return 0


def _two_lowest_matrix(model: PanelModel, gain):
    """The state matrix today's monitor takes "the two lowest modes" of: S (open loop), S - B G (closed
    loop, continuous, d = 0); None for a delayed loop (it has no such continuous form)."""
    if gain is None:
        return lambda x: state_matrices(model, x)[0]
    if gain.delay_samples:
        return None

    def closed(x: float) -> np.ndarray:
        S, B = state_matrices(model, x, gain.layout.E)
        return S - B @ gain.gain_x
    return closed


def _plot(results, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(results), 1, figsize=(8.5, 3.2 * len(results)), sharey=True)
    for ax, (label, tracker, lams, cur, two) in zip(axes, results, strict=True):
        if two is not None:
            ax.plot(lams, two, color="0.6", lw=1.2, label="two lowest modes (today's monitor)")
        ax.plot(lams, cur["pair_angle_deg"], color="C0", lw=1.8, label="critical mode and its partner")
        ax.plot(lams, cur["mirror_angle_deg"], color="C3", lw=1.8, label="critical mode and its mirror image")
        ax.axvline(tracker.boundary, color="k", ls="--", lw=1.0)
        ax.text(tracker.boundary, 88, f" boundary {tracker.boundary:.1f}", va="top", fontsize=8)
        if tracker.min_pair_angle_deg < 5:
            ax.axvline(tracker.partner_lam, color="C0", ls=":", lw=1.0)
            ax.text(tracker.partner_lam, 60, f"coalescence {tracker.partner_lam:.1f} ", va="top", ha="right",
                    fontsize=8, color="C0")
        ax.set_title(label, fontsize=10)
        ax.set_ylim(0, 92)
        ax.set_ylabel("angle [deg] (mass metric)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="lower left")
    axes[-1].set_xlabel("lambda (gain fixed at its design, lambda_d = 410)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    from PIL import Image  # matplotlib's own dependency: a 64-colour palette keeps the committed PNG small

    Image.open(path).convert("RGB").quantize(64).save(path, optimize=True)


if __name__ == "__main__":
    raise SystemExit(main())
