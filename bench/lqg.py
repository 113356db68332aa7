"""Output-feedback (LQG) flutter suppression versus full-state LQR, on the full finite-element plant.

    python bench/lqg.py [--quick] [--json out/lqg.json]

Panel ``ss_square`` (4x4 BFS, 16 patches ``all``), the controller node's default regulator: sampled
LQR at 2 kHz, ``q = 3e7``, ``r = 1``, ``lambda_d = 410``, on 8 (or 24) in-vacuo modes. The LQG adds
a steady-state Kalman filter on the sensor channels (turbulence 5 Pa on 4 modes as process noise,
sensor noise 5 % of the predicted RMS response, model-error share 1e-3), optionally with an analog
4th-order Butterworth anti-alias filter at 400 Hz in the loop and the design model, the filter
model either fixed at ``lambda_d`` or scheduled on the measured lambda, and a loop delay of 0-2
samples. For each configuration the stable interval ``[lo, hi]`` of lambda of the **full** plant
(64 DOFs, every mode; exact ZOH) with the controller, found by scan + Brent on the spectral radius,
and the peak patch voltage after the 0.01 N s impulse at (a/4, b/4) at ``lambda_d`` (full-state
rows: the sampled LQR's own evaluation). The spillover rows switch control spillover (patch loads
on unmodelled modes) and observation spillover (sensors seeing unmodelled modes) off one at a time.
Printed numbers are measured in this run.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from panel_flutter_ros.control.lqg import design_lqg, lqg_impulse_response, lqg_stable_window
from panel_flutter_ros.control.lqr import closed_loop_boundary, design_lqr, impulse_response
from panel_flutter_ros.model.panel import PanelModel
from panel_flutter_ros.model.sensors import sensor_matrices
from panel_flutter_ros.sim.turbulence import disturbance_matrix

DT = 5e-4
LAM_D = 410.0
Q = 3e7
LAM_MAX = 2000.0  # scan limit of the stable intervals


def configs(quick: bool) -> list[dict]:
    out = []
    for zeta in (0.0, 0.01):
        for modes in (8, 24):
            out.append({"zeta": zeta, "modes": modes, "sensors": "full state"})
            for sensors in ("acc4", "acc9", "acc16", "strain9"):
                if not quick or sensors == "acc9":
                    aa_opts: tuple = (None, 400.0)
                else:  # accelerometers need the filter (acc9 rows show why); strain gauges run without
                    aa_opts = (None,) if sensors == "strain9" else (400.0,)
                for aa in aa_opts:
                    out.append({"zeta": zeta, "modes": modes, "sensors": sensors, "antialias_hz": aa,
                                "schedule": False, "delay": 0})
            best = "acc9"
            out.append({"zeta": zeta, "modes": modes, "sensors": best, "antialias_hz": 400.0, "schedule": True,
                        "delay": 0})
            out.append({"zeta": zeta, "modes": modes, "sensors": "strain9", "antialias_hz": None, "schedule": True,
                        "delay": 0})
            for delay in (1, 2):
                out.append({"zeta": zeta, "modes": modes, "sensors": best, "antialias_hz": 400.0, "schedule": False,
                            "delay": delay})
    return out


def evaluate(cfg: dict, cache: dict) -> dict:
    key = (cfg["zeta"], cfg["modes"])
    if key not in cache:
        model = PanelModel.from_file("ss_square", structural_damping=cfg["zeta"])
        lqr = design_lqr(model, "all", LAM_D, Q, n_modes=cfg["modes"], sample_time=DT)
        cache[key] = (model, lqr, disturbance_matrix(model, 4))
    model, lqr, F = cache[key]
    row = dict(cfg)
    t0 = time.perf_counter()
    if cfg["sensors"] == "full state":
        b = closed_loop_boundary(model, lqr, lam_max=LAM_MAX)
        row["window"] = [0.0, None if b is None else b.lam]
        row["peak_voltage_v"] = impulse_response(model, lqr, dt=DT, sampled=True).peak_voltage
    else:
        sm = sensor_matrices(model, cfg["sensors"])
        kw = {"lqr": lqr, "turbulence_loads": F, "antialias_hz": cfg["antialias_hz"], "antialias_order": 4,
              "delay": cfg["delay"]}
        d = design_lqg(model, sm, **kw)
        design = (lambda lam: design_lqg(model, sm, lambda_model=lam, noise_std=d.noise_std, **kw)) \
            if cfg["schedule"] else d
        w = lqg_stable_window(model, design, lam_max=LAM_MAX)
        row["window"] = [w.lo, w.hi] if w.stable else None
        stable_at_design = w.stable and w.lo <= LAM_D and (w.hi is None or w.hi > LAM_D)
        row["peak_voltage_v"] = lqg_impulse_response(model, d).peak_voltage if stable_at_design else None
        if not cfg["schedule"] and cfg["delay"] == 0 and w.stable:
            for cs, os_ in ((False, True), (True, False)):
                ws = lqg_stable_window(model, d, lam_max=LAM_MAX, control_spillover=cs, observation_spillover=os_)
                row[f"window_{'no_control' if not cs else 'no_observation'}_spillover"] = \
                    [ws.lo, ws.hi] if ws.stable else None
    row["time_s"] = time.perf_counter() - t0
    return row


def _w(w) -> str:
    if w is None:
        return "never stable"
    return f"{w[0]:.1f} – {f'> {LAM_MAX:g}' if w[1] is None else f'{w[1]:.1f}'}"


def _v(v: float | None) -> str:
    return f"unstable at {LAM_D:g}" if v is None else f"{v:.0f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer anti-alias variants")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    rows, cache = [], {}
    for cfg in configs(args.quick):
        r = evaluate(cfg, cache)
        rows.append(r)
        print(f"  done: {r['sensors']}, zeta_s {r['zeta']}, {r['modes']} modes ({r['time_s']:.1f} s)", flush=True)
    print("\nOpen-loop boundary: 545.45 (zeta_s = 0), 549.96 (zeta_s = 0.01). Stable interval of lambda of the full "
          "plant with each controller; peak voltage after the 0.01 N s impulse at lambda_d = 410.\n")
    print("| zeta_s | modes | sensors | anti-alias | filter model | delay | stable lambda interval | "
          "no control spillover | no observation spillover | peak voltage [V] |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        full = r["sensors"] == "full state"
        print(f"| {r['zeta']:g} | {r['modes']} | {r['sensors'] if not full else 'full state (LQR)'} | "
              f"{'—' if full or r['antialias_hz'] is None else '4th order 400 Hz'} | "
              f"{'—' if full else ('scheduled on lambda' if r['schedule'] else 'fixed at 410')} | "
              f"{'—' if full else r['delay']} | {_w(r['window'])} | "
              f"{_w(r['window_no_control_spillover']) if 'window_no_control_spillover' in r else ''} | "
              f"{_w(r['window_no_observation_spillover']) if 'window_no_observation_spillover' in r else ''} | "
              f"{_v(r['peak_voltage_v'])} |")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
