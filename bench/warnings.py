"""False alarms and detection lead times of the monitor's warnings, open and closed loop (issue 10, item 6).

Everything runs in simulated time with the suite's own objects and no ROS
(:class:`panel_flutter_ros.suite.OfflineSuite`: the plant simulator with its turbulence, the
default controller design, the monitor pipeline with its default settings), so the figures do
not depend on the machine's load.

* **False alarms**: the plant held at 60 % of the loop's boundary (open loop: 0.6 x 545.45;
  closed loop: 0.6 x the default delayed design's 994.4) with the default turbulence (5 Pa RMS),
  for ``--hours`` of simulated time per loop type. Every WARN or ERROR of the combined warning is a
  false alarm (the panel is stable with a 40 % margin); also counted per estimator.
* **Lead time**: lambda ramps of 10, 30 and 100 per second from 50 % of the boundary until the
  plant's divergence guard holds; the observed onset is the first time the deflection envelope
  (max |w| over 50 ms) exceeds 10x its median over the first second of the ramp. Lead time = onset
  minus the first WARN (ERROR) of the combined warning; the lambda at each is reported too.

    .venv/bin/python bench/warnings.py                   # 1 h per loop type (~15-30 min per loop on 2 cores)
    .venv/bin/python bench/warnings.py --hours 0.05 --ramps 30   # a quick look
    .venv/bin/python bench/warnings.py --json out/warnings.json
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from threadpoolctl import threadpool_limits

from panel_flutter_ros.analysis.flutter import open_loop_stability_boundary
from panel_flutter_ros.control.delayed import delayed_stability_range
from panel_flutter_ros.control.feedback import controller_settings, design_from_settings
from panel_flutter_ros.interfaces.levels import Level
from panel_flutter_ros.model.factory import build_model
from panel_flutter_ros.settings import check_values
from panel_flutter_ros.suite import OfflineSuite

PANEL = "ss_square"
STARTUP_S = 1.0  # [s] sim time excluded from the false-alarm count (reported apart)


def _loop(loop: str):
    model = build_model(PANEL)
    if loop == "open":
        return model, None, open_loop_stability_boundary(model).lam
    from panel_flutter_ros.analysis.flutter import coalescence_boundary

    gain = design_from_settings(model, check_values(controller_settings(model, coalescence_boundary(model).lam), {}))
    rng = delayed_stability_range(model, gain)
    return model, gain, rng.hi


def false_alarms(loop: str, hours: float, seed: int = 11) -> dict:
    threadpool_limits(1)
    model, gain, boundary = _loop(loop)
    lam = 0.6 * boundary
    suite = OfflineSuite(model, plant={"lambda": lam, "turbulence_seed": seed}, gain=gain, monitor={})
    t0 = time.monotonic()
    rec = suite.run(hours * 3600.0, block=2000)
    wall = time.monotonic() - t0
    # start-up (the first STARTUP_S): the data window fills and, closed loop, the monitor verifies the loop
    # before it uses the closed-loop model (until then it judges the open loop: ERROR above 545) -- reported
    # apart; every later WARN or ERROR is a false alarm
    startup = [w for w in rec.output.warnings if w.stamp < STARTUP_S]
    alarms = [w for w in rec.output.warnings if w.level in (Level.WARN, Level.ERROR) and w.stamp >= STARTUP_S]
    per_est = {}
    for c in rec.output.changes:
        if c.new > c.old and c.stamp >= STARTUP_S:
            per_est[c.estimator] = per_est.get(c.estimator, 0) + 1
    return {"loop": loop, "lambda": lam, "boundary": boundary, "sim_hours": hours, "wall_s": wall,
            "false_alarms": len(alarms), "false_alarms_per_hour": len(alarms) / hours,
            "raises_per_estimator": per_est, "first_alarm": None if not alarms else
            {"t_s": alarms[0].stamp, "level": alarms[0].level.name, "reason": alarms[0].reason[:300]},
            "loop_notes": rec.output.loops[-3:], "held": rec.held_at,
            "startup": [(round(w.stamp, 4), w.level.name) for w in startup]}


def lead_time(loop: str, rate: float, seed: int = 12) -> dict:
    threadpool_limits(1)
    model, gain, boundary = _loop(loop)
    lam0 = 0.5 * boundary
    t_ramp = 1.5  # steady first: the data window fills
    suite = OfflineSuite(model, plant={"lambda": lam0, "turbulence_seed": seed, "lambda_max": 2.0 * boundary},
                         gain=gain, monitor={})
    rec = suite.run(t_ramp, block=1000)
    suite.sim.apply({**suite.sim.p, "lambda_rate": float(rate)}, {"lambda_rate": float(rate)})
    t_cross = t_ramp + (boundary - lam0) / rate
    rec = suite.run((1.3 * boundary - lam0) / rate, block=500, record=rec,
                    on_block=lambda r: r.held_at is not None)
    t, lam, w = rec.arrays()
    dt = t[1] - t[0]
    win = max(1, round(0.05 / dt))
    env = np.array([w[max(0, i - win):i + 1].max() for i in range(len(w))])
    base = float(np.median(env[(t >= t_ramp) & (t < t_ramp + 1.0)]))
    hit = np.flatnonzero((env > 10 * base) & (t > t_ramp))
    onset = float(t[hit[0]]) if hit.size else (rec.held_at or math.nan)
    lam_onset = float(lam[hit[0]]) if hit.size else math.nan
    out = {"loop": loop, "rate": rate, "boundary": boundary, "t_boundary_s": t_cross, "onset_s": onset,
           "lambda_onset": lam_onset, "held_at_s": rec.held_at}
    for lvl in (Level.WARN, Level.ERROR):
        first = next((x for x in rec.output.warnings if x.level >= lvl and x.level <= Level.ERROR
                      and x.stamp > t_ramp - 0.5), None)
        out[lvl.name] = None if first is None else {
            "t_s": first.stamp, "lambda": float(np.interp(first.stamp, t, lam)),
            "lead_to_onset_s": onset - first.stamp, "lead_to_boundary_s": t_cross - first.stamp,
            "source": first.source}
    return out


def _job(args):
    kind, loop, x = args
    return false_alarms(loop, x) if kind == "fa" else lead_time(loop, x)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--hours", type=float, default=1.0, help="simulated hours per loop type (false alarms)")
    ap.add_argument("--ramps", type=float, nargs="*", default=[10.0, 30.0, 100.0], help="lambda ramp rates [1/s]")
    ap.add_argument("--loops", nargs="*", default=["open", "closed"], choices=("open", "closed"))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", help="write every number to this file")
    args = ap.parse_args()
    jobs = [("fa", loop, args.hours) for loop in args.loops if args.hours > 0]
    jobs += [("lead", loop, r) for loop in args.loops for r in args.ramps]
    t0 = time.monotonic()
    with mp.get_context("spawn").Pool(args.workers) as pool:
        results = pool.map(_job, jobs, chunksize=1)
    fa = [r for r in results if "false_alarms" in r]
    lead = [r for r in results if "rate" in r]
    print("false alarms at 60 % of the boundary (default turbulence 5 Pa RMS, default monitor settings):")
    print("| loop | lambda | boundary | simulated | WARN/ERROR raised | per hour | raises per estimator | start-up "
          f"(first {STARTUP_S:g} s) |")
    print("|---|---|---|---|---|---|---|---|")
    for r in fa:
        start = ", ".join(f"{lv} at {t:g} s" for t, lv in r["startup"]) or "-"
        print(f"| {r['loop']} | {r['lambda']:.1f} | {r['boundary']:.1f} | {r['sim_hours']:g} h | {r['false_alarms']} | "
              f"{r['false_alarms_per_hour']:.2f} | {r['raises_per_estimator'] or 'none'} | {start} |")
    print()
    print("lead times on lambda ramps from 50 % of the boundary (onset: deflection envelope 10x its early median):")
    print("| loop | ramp [1/s] | boundary (t) | onset t (lambda) | WARN t (lambda): lead to onset | "
          "ERROR t (lambda): lead to onset |")
    print("|---|---|---|---|---|---|")
    for r in lead:
        def cell(x):
            return "-" if x is None else f"{x['t_s']:.2f} s ({x['lambda']:.0f}): {x['lead_to_onset_s']:.2f} s"
        print(f"| {r['loop']} | {r['rate']:g} | {r['boundary']:.1f} ({r['t_boundary_s']:.2f} s) | "
              f"{r['onset_s']:.2f} s ({r['lambda_onset']:.0f}) | {cell(r['WARN'])} | {cell(r['ERROR'])} |")
    print(f"\ntotal wall time {time.monotonic() - t0:.0f} s")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"false_alarms": fa, "lead_times": lead}, indent=1, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
