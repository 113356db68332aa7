"""Accuracy of output-only monitoring from sparse noisy sensors versus the model (truth).

    python bench/sensors.py [--windows 3] [--loops open closed] [--json out/sensors.json]

Panel ``ss_square`` (4x4 BFS) with the plant's turbulence (4 modes, 400 Hz 2nd-order low-pass,
5 Pa RMS, internal step 0.1 ms, exact ZOH), states at 2 kHz. For every dynamic pressure from 0 to
98 % of the boundary (open loop: 545.45; closed loop: the default sampled LQR of the controller
node, q = 3e7, lambda_d = 410, 8 modes, 2 kHz, full-state feedback, boundary 1229.5) the same
record is measured by each layout (acc4, acc9, acc16, strain9) at noise 1, 5 and 10 % of each
channel's RMS response and identified by the streaming SSI-cov (1 s windows, 8 block rows,
orders 4..40; the pair by :func:`~panel_flutter_ros.monitoring.ssi.select_pair`); the
full-state streaming DMD of the monitor (mass-weighted, rank 12, lag 2) on the same windows is the
reference row. Errors against the model's two lowest modes of the loop at
that lambda (open: S(lambda); closed: S - B G):

* angle, SEREP: mass-metric angle of the identified modes expanded on the first min(l, 6)
  in-vacuo modes, minus the model's mass-metric angle [deg];
* angle, sensor: sensor-metric angle minus the model's modes sampled by the same sensors [deg];
* frequency: relative error of modes 1 and 2 [%]; damping: absolute error of the damping ratio.

The model's pair is the two lowest modes with damping ratio below 0.45 (the identification's own
limit): open loop the two lowest modes; closed loop the LQR damps some low modes far beyond that
(zeta > 0.5, invisible to any output-only identification), and the two lowest lightly damped
ones are compared.

A second table follows the **critical mode** (the model's mode most like, by mass-weighted MAC, the
mode that is unstable just past the boundary: the flutter mode), open and closed loop: the identified mode nearest in
frequency (within 5 %), its frequency and damping errors. Closed loop only this table is printed:
the "two lowest modes" of the controlled panel are not the pair that flutters (issue 10).
A window "fails" when fewer than two modes are identified. Each table cell is the median |error|
over the windows (and the worst window in brackets) in a lambda band. Everything printed is
measured in this run.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from panel_flutter_ros.analysis.orientation import orientation_angle
from panel_flutter_ros.control import actuator_layout
from panel_flutter_ros.control.lqr import design_lqr, sampled_closed_loop_matrix
from panel_flutter_ros.model.panel import PanelModel
from panel_flutter_ros.model.sensors import sensor_matrices
from panel_flutter_ros.monitoring.identification import StreamingDMD, mass_weighted_transform
from panel_flutter_ros.monitoring.ssi import ModalProjection, StreamingSSI, model_sensor_angle, select_pair
from panel_flutter_ros.sim.sensors import measure, sensor_output, simulate
from panel_flutter_ros.sim.turbulence import Turbulence, disturbance_matrix

DT = 5e-4
N_SUB = 5
LAYOUTS = ("acc4", "acc9", "acc16", "strain9")
NOISES = (0.01, 0.05, 0.10)
FRACTIONS = (0.0, 0.2, 0.4, 0.6, 0.75, 0.85, 0.9, 0.95, 0.98)
# lambda = 0 is left out of the bands: the square panel's (1,2)/(2,1) pair is exactly degenerate there, so
# "mode 2" is any mix of the two and a sensor-metric angle has no unique value (the rows keep it).
BANDS = (("20-60 %", 0.15, 0.6), ("75-90 %", 0.7, 0.9), ("95-98 %", 0.93, 1.0))
BOUNDARY = {"open": 545.453258, "closed": 1229.530954}


MAX_DAMPING = 0.45  # the identification's own limit (StabilizationSettings, the monitor's DMD)


def truth(model: PanelModel, Phi_d: np.ndarray, w_crit: np.ndarray) -> dict:
    """The model's two lowest modes that an identification can see, from the one-sample transition
    matrix of the loop (open: Ad; closed: the sampled-data loop Ad - Bd G): continuous equivalents
    ``s = log(mu)/dt`` with Im s > 0 and damping ratio below MAX_DAMPING, lowest frequencies first,
    of the physical modes (eigenvectors mostly in the in-vacuo modes below Nyquist: the modes above
    it alias to arbitrary low frequencies in a sampled loop and are not what a 2 kHz record shows).

    Open loop these are the two lowest modes; closed loop the LQR damps several low modes far beyond
    that (zeta > 0.5, invisible to any output-only identification), and the two lowest lightly damped
    ones are compared.
    """
    mu, V = np.linalg.eig(Phi_d)
    s = np.log(mu.astype(complex)) / DT
    zeta = -s.real / np.abs(s)
    n = model.n_dof
    # physical (not aliased) modes: shapes mostly (> 50 % of the mass-norm) in in-vacuo modes below Nyquist
    omega, Phi = model.in_vacuo_modes
    q = np.abs(Phi.T @ model.M @ V[:n]) ** 2
    below = q[omega < np.pi / DT].sum(axis=0) / np.maximum(q.sum(axis=0), 1e-300)
    phys = (s.imag > 1e-9 * np.abs(s)) & (below > 0.5)
    keep = np.flatnonzero(phys & (zeta < MAX_DAMPING))
    keep = keep[np.argsort(np.abs(s[keep]))][:2]
    # the critical mode: the one most like (mass-weighted MAC) the mode that is unstable just past the boundary
    osc = np.flatnonzero(phys)
    Wv = V[:n, osc]
    M = model.M
    mac_c = np.abs(w_crit.conj() @ M @ Wv) ** 2 / (np.real(w_crit.conj() @ M @ w_crit)
                                                    * np.real(np.einsum("ij,ij->j", Wv.conj(), M @ Wv)))
    crit = osc[int(np.argmax(mac_c))]
    s2, shapes = s[keep], V[:n, keep]
    return {"s": s2, "shapes": shapes, "f": np.abs(s2) / (2 * np.pi), "zeta": -s2.real / np.abs(s2),
            "angle": orientation_angle(shapes[:, 0], shapes[:, 1], model.M),
            "f_crit": float(abs(s[crit]) / (2 * np.pi)), "zeta_crit": float(zeta[crit])}


def critical(tr: dict, f: np.ndarray, z: np.ndarray) -> tuple[float, float] | None:
    """The identified mode nearest the model's critical mode (within 5 % in frequency): (f, zeta)."""
    if len(f) == 0:
        return None
    j = int(np.argmin(np.abs(f - tr["f_crit"])))
    return (float(f[j]), float(z[j])) if abs(f[j] / tr["f_crit"] - 1) < 0.05 else None


def dmd_pair(est: StreamingDMD, min_damping: float = -0.05) -> tuple[tuple | None, np.ndarray, np.ndarray]:
    """(pair (f, zeta, angle) or None, all frequencies, all damping ratios) of a DMD identification."""
    r = est.identify()
    keep = np.flatnonzero(r.damping_ratios > min_damping)
    f, z = r.frequencies_hz[keep], r.damping_ratios[keep]
    if len(keep) < 2:
        return None, f, z
    i, j = keep[:2]
    ang = orientation_angle(r.mode_shapes[:, i], r.mode_shapes[:, j], est.metric)
    return (r.frequencies_hz[[i, j]], r.damping_ratios[[i, j]], ang), f, z


def run(loops: list[str], windows: int) -> list[dict]:
    model = PanelModel.from_file("ss_square")
    E = actuator_layout(model, "all").E
    F = disturbance_matrix(model, 4)
    omega, Phi = model.lowest_modes(6)
    sensors = {name: sensor_matrices(model, name) for name in LAYOUTS}
    proj = {name: ModalProjection(sm, Phi[:, : min(sm.n_channels, 6)]) for name, sm in sensors.items()}
    design = design_lqr(model, "all", 410.0, 3e7, n_modes=8, sample_time=DT)
    rows = []
    n_samples = 1000 + windows * 2000
    for loop in loops:
        # the mode that goes unstable: largest |mu| just past the boundary
        Phi_b = sampled_closed_loop_matrix(model, None if loop == "open" else design, 1.001 * BOUNDARY[loop], DT)
        mu_b, V_b = np.linalg.eig(Phi_b)
        w_crit = V_b[: model.n_dof, int(np.argmax(np.abs(mu_b)))]
        for frac in FRACTIONS:
            lam = frac * BOUNDARY[loop]
            turb = Turbulence(4, 400.0, DT / N_SUB, 0)
            ctrl = None if loop == "open" else (lambda x: -design.gain @ x)
            t0 = time.perf_counter()
            rec = simulate(model, lam, E, F, turb.block, n_samples, DT, N_SUB, controller=ctrl, intensity=5.0)
            t_sim = time.perf_counter() - t0
            tr = truth(model, sampled_closed_loop_matrix(model, None if loop == "open" else design, lam, DT), w_crit)
            u_held = rec.u
            # full-state reference: the monitor's streaming DMD on the same windows
            for w in range(windows):
                sl = slice(1000 + 2000 * w, 3000 + 2000 * w)
                dmd = StreamingDMD(DT, transform=mass_weighted_transform(model.M, omega[0]), window=1997, rank=12,
                                   lag=2, max_damping=0.45, metric=model.M)
                dmd.extend(rec.x[sl])
                got, f_all, z_all = dmd_pair(dmd)
                rows.append(_row(loop, frac, lam, "full state (DMD)", 0.0, w, tr, got, None,
                                 critical(tr, f_all, z_all)))
            for name, sm in sensors.items():
                out = sensor_output(model, sm, lam, E, F)
                for noise in NOISES:
                    meas = measure(sm, out, rec.x, 1 / DT, U=u_held, D=rec.d, noise_fraction=noise, seed=11)
                    for w in range(windows):
                        sl = slice(1000 + 2000 * w, 3000 + 2000 * w)
                        est = StreamingSSI(DT, sm.n_channels, window=2000, kinds=sm.layout.kinds)
                        est.extend(meas.y[sl])
                        t1 = time.perf_counter()
                        res = est.identify()
                        t_id = time.perf_counter() - t1
                        got = None
                        pair = select_pair(res, proj[name], weights=est.angle_weights())
                        if pair is not None:
                            got = (np.array(pair.frequencies_hz), np.array(pair.damping_ratios),
                                   pair.angle_serep_deg,
                                   pair.angle_sensor_deg - model_sensor_angle(sm, tr["s"], tr["shapes"],
                                                                              est.angle_weights()),
                                   pair.serep_residual)
                        crit = critical(tr, res.frequencies_hz, res.damping_ratios)
                        rows.append(_row(loop, frac, lam, name, noise, w, tr, got, t_id, crit))
            print(f"  {loop} loop, lambda = {lam:8.2f} ({100 * frac:3.0f} %): simulated in {t_sim:.2f} s", flush=True)
    return rows


def _row(loop, frac, lam, layout, noise, w, tr, got, t_id, crit) -> dict:
    r = {"loop": loop, "fraction": frac, "lam": lam, "layout": layout, "noise": noise, "window": w,
         "f_crit_model": tr["f_crit"], "zeta_crit_model": tr["zeta_crit"], "crit_found": crit is not None,
         "angle_model": tr["angle"], "f_model": tr["f"].tolist(), "zeta_model": tr["zeta"].tolist(),
         "ok": got is not None,
         "identify_ms": None if t_id is None else 1e3 * t_id}
    if crit is not None:
        r.update({"crit_df_pct": 100 * (crit[0] / tr["f_crit"] - 1), "crit_dzeta": crit[1] - tr["zeta_crit"]})
    if got is not None:
        f, z, ang = got[0], got[1], got[2]
        r.update({"f": f.tolist(), "zeta": z.tolist(), "angle": float(ang), "d_angle": float(ang - tr["angle"]),
                  "df_pct": (100 * (f / tr["f"] - 1)).tolist(), "dzeta": (z - tr["zeta"]).tolist()})
        if len(got) > 3:
            r["d_angle_sensor"] = float(got[3])
            r["serep_residual"] = float(got[4])
    return r


def _cell(vals: list[float]) -> str:
    if not vals:
        return "—"
    a = np.abs(np.asarray(vals))
    return f"{np.median(a):.2g} ({a.max():.2g})"


def _groups(rows: list[dict], loop: str):
    """(layout, noise column text, band, rows of that layout, noise and band of lambda / boundary)."""
    keys = sorted({(r["layout"], r["noise"]) for r in rows if r["loop"] == loop},
                  key=lambda k: (k[0] != "full state (DMD)", LAYOUTS.index(k[0]) if k[0] in LAYOUTS else -1, k[1]))
    for layout, noise in keys:
        for band, lo, hi in BANDS:
            sel = [r for r in rows if r["loop"] == loop and r["layout"] == layout and r["noise"] == noise
                   and lo <= r["fraction"] <= hi]
            yield layout, "—" if layout.startswith("full") else f"{100 * noise:.0f} %", band, sel


def table(rows: list[dict], loop: str) -> str:
    out = [f"\n{loop} loop (boundary {BOUNDARY[loop]:.1f}); median |error| over windows (worst), per band of "
           f"lambda / boundary", "",
           "| layout | noise | band | failed | angle SEREP [deg] | angle sensor [deg] | f1, f2 [%] | zeta1, zeta2 |",
           "|---|---|---|---|---|---|---|---|"]
    for layout, noise, band, sel in _groups(rows, loop):
        good = [r for r in sel if r["ok"]]
        df = [v for r in good for v in r["df_pct"]]
        dz = [v for r in good for v in r["dzeta"]]
        out.append(f"| {layout} | {noise} | {band} | {len(sel) - len(good)}/{len(sel)} | "
                   f"{_cell([r['d_angle'] for r in good])} | "
                   f"{_cell([r['d_angle_sensor'] for r in good if 'd_angle_sensor' in r])} | {_cell(df)} | "
                   f"{_cell(dz)} |")
    return "\n".join(out)


def critical_table(rows: list[dict], loop: str) -> str:
    out = [f"\n{loop} loop: the critical (flutter) mode, the identified mode nearest in frequency (within 5 %); "
           f"median |error| (worst)", "",
           "| layout | noise | band | model f [Hz], zeta (band mean) | found | f [%] | zeta |",
           "|---|---|---|---|---|---|---|"]
    for layout, noise, band, sel in _groups(rows, loop):
        good = [r for r in sel if r["crit_found"]]
        fm = np.mean([r["f_crit_model"] for r in sel])
        zm = np.mean([r["zeta_crit_model"] for r in sel])
        out.append(f"| {layout} | {noise} | {band} | {fm:.0f}, {zm:.3f} | {len(good)}/{len(sel)} | "
                   f"{_cell([r['crit_df_pct'] for r in good])} | {_cell([r['crit_dzeta'] for r in good])} |")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--windows", type=int, default=3, help="independent 1 s windows per condition")
    ap.add_argument("--loops", nargs="+", default=["open", "closed"], choices=["open", "closed"])
    ap.add_argument("--json", type=Path, help="write every row as JSON")
    args = ap.parse_args()
    t0 = time.perf_counter()
    rows = run(args.loops, args.windows)
    for loop in args.loops:
        if loop == "open":  # closed loop the "two lowest modes" are not the pair that flutters (issue 10)
            print(table(rows, loop))
        print(critical_table(rows, loop))
    ids = [r["identify_ms"] for r in rows if r["identify_ms"] is not None]
    print(f"\nSSI identify(): median {np.median(ids):.1f} ms, max {np.max(ids):.1f} ms over {len(ids)} windows; "
          f"whole study {time.perf_counter() - t0:.0f} s")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
