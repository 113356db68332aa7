"""Warnings from sensors only versus the full-state data estimator: lead time on ramps, false alarms.

    python bench/sensor_warnings.py [--rates 10 30 100] [--minutes 60] [--layout acc9] [--noise 0.05]

Open loop, ``ss_square`` with the plant's turbulence (4 modes, 400 Hz, 5 Pa, 0.1 ms internal step,
exact ZOH; lambda held on a 0.5 grid during a ramp, as the plant node), states at 2 kHz. Two
estimators run side by side on the same record, updated every 0.1 s with the monitor's warning
logic (:class:`~panel_flutter_ros.monitoring.warnings.WarningLogic`, default thresholds: WARN below
30 deg, ERROR below 12 deg or a damping ratio below -0.01 or frequencies within 5 %; persistence
3 updates, as the monitor's data estimator):

* ``data`` — the monitor's full-state :class:`~panel_flutter_ros.monitoring.data_estimator.DataEstimator`;
* ``sensors`` — the layout's channels (noise: ``--noise`` times each channel's RMS response in the
  first 2 s, then fixed, a sensor's noise floor), streaming SSI-cov (1 s window), the pair followed
  from update to update by :class:`~panel_flutter_ros.monitoring.ssi.PairTracker`, the SEREP angle.

Ramps from lambda = 250 at ``--rates`` [1/s] to past the open-loop boundary 545.45: the time of
the first WARN and ERROR before the boundary is crossed (lead time). Steady operation at 60 % of
the boundary (lambda = 327.3) for ``--minutes`` of simulated time: WARN/ERROR raises per hour.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from panel_flutter_ros.control import actuator_layout
from panel_flutter_ros.interfaces.levels import Level
from panel_flutter_ros.model.panel import PanelModel
from panel_flutter_ros.model.sensors import sensor_matrices
from panel_flutter_ros.monitoring.data_estimator import DataEstimator
from panel_flutter_ros.monitoring.estimates import ModalEstimate
from panel_flutter_ros.monitoring.ssi import ModalProjection, NotReady, PairTracker, StreamingSSI
from panel_flutter_ros.monitoring.warnings import WarningLogic
from panel_flutter_ros.sim.sensors import sensor_output, simulate
from panel_flutter_ros.sim.turbulence import Turbulence, disturbance_matrix

DT = 5e-4
N_SUB = 5
UPDATE = 200  # samples between estimator updates (0.1 s)
BOUNDARY = 545.453258
GRID = 0.5


class Run:
    """Both estimators and their warning logics on one simulated record."""

    def __init__(self, model: PanelModel, layout: str, noise: float, seed: int):
        self.model = model
        self.E = actuator_layout(model, "all").E
        self.F = disturbance_matrix(model, 4)
        self.sm = sensor_matrices(model, layout)
        _, Phi = model.lowest_modes(6)
        self.proj = ModalProjection(self.sm, Phi[:, : min(self.sm.n_channels, 6)])
        self.turb = Turbulence(4, 400.0, DT / N_SUB, seed)
        self.rng = np.random.default_rng(seed + 1)
        self.noise = noise
        self.sigma: np.ndarray | None = None
        omega1 = float(model.lowest_modes(1)[0][0])
        self.data = DataEstimator(model.M, omega1)
        self.ssi = StreamingSSI(DT, self.sm.n_channels, window=2000, kinds=self.sm.layout.kinds)
        self.tracker = PairTracker(self.proj)
        self.logic = {"data": WarningLogic("data", persistence=3), "sensors": WarningLogic("sensors", persistence=3)}
        self.raises: dict[str, list[tuple[float, Level, float]]] = {"data": [], "sensors": []}
        self.x = np.zeros(2 * model.n_dof)
        self.u = np.zeros(self.E.shape[1])
        self.d = np.zeros(4)
        self.t = 0.0
        self._out_lam: float | None = None
        self._out = None
        self._warm: list[np.ndarray] = []

    def step(self, lam: float) -> None:
        """Simulate 0.1 s at ``lam``, feed both estimators, update the warnings."""
        rec = simulate(self.model, lam, self.E, self.F, self.turb.block, UPDATE, DT, N_SUB, x0=self.x,
                       intensity=5.0, u_held0=self.u, d_held0=self.d)
        self.x, self.u, self.d = rec.x_end, rec.u_end, rec.d_end
        if self._out_lam != lam:
            self._out, self._out_lam = sensor_output(self.model, self.sm, lam, self.E, self.F), lam
        clean = self._out(rec.x, rec.u, rec.d)
        stamps = self.t + rec.t
        self.t += UPDATE * DT
        if self.sigma is None:  # noise floor: a fraction of the RMS response over the first 2 s
            self._warm.append(clean)
            if len(self._warm) * UPDATE * DT >= 2.0:
                self.sigma = self.noise * np.sqrt(np.mean(np.vstack(self._warm) ** 2, axis=0))
            y = clean
        else:
            y = clean + self.rng.standard_normal(clean.shape) * self.sigma
        self.data.add(stamps, rec.x)
        self.ssi.extend(y)
        stamp = float(stamps[-1])
        est, _ = self.data.estimate(stamp, lam)
        if est is not None:
            self._update("data", est)
        try:
            res = self.ssi.identify()
        except NotReady:
            return
        pair = self.tracker.update(res)
        if pair is None or pair.angle_serep_deg is None:
            return
        est = ModalEstimate("sensors", stamp, float(pair.angle_serep_deg), pair.frequencies_hz, pair.damping_ratios,
                            lam=lam, loop="measured")
        self._update("sensors", est)

    def _update(self, name: str, est: ModalEstimate) -> None:
        ch = self.logic[name].update(est)
        if ch is not None and ch.new > ch.old:
            self.raises[name].append((est.stamp, ch.new, est.lam))


def ramp(rate: float, layout: str, noise: float, seed: int) -> dict:
    model = PanelModel.from_file("ss_square")
    run = Run(model, layout, noise, seed)
    lam0, lam_end = 250.0, 1.03 * BOUNDARY
    t_cross = (BOUNDARY - lam0) / rate + 2.0  # 2 s at lam0 first (window fill, noise floor)
    t = 0.0
    while True:
        lam_nominal = lam0 if t < 2.0 else lam0 + rate * (t - 2.0)
        if lam_nominal > lam_end or np.max(np.abs(run.x[: model.n_dof])) > 0.01:
            break
        run.step(GRID * round(lam_nominal / GRID))
        t = run.t
    out = {"rate": rate, "t_cross": t_cross}
    for name, events in run.raises.items():
        for lvl in (Level.WARN, Level.ERROR):
            first = next(((s, lm) for s, lv, lm in events if lv >= lvl), None)
            out[(name, lvl.name)] = None if first is None else (t_cross - first[0], first[1])
    return out


def steady(minutes: float, layout: str, noise: float, seed: int) -> dict:
    model = PanelModel.from_file("ss_square")
    run = Run(model, layout, noise, seed)
    lam = 0.6 * BOUNDARY
    n = round(minutes * 60 / (UPDATE * DT))
    for _ in range(n):
        run.step(lam)
    return {name: len(ev) for name, ev in run.raises.items()} | {"hours": minutes / 60, "lam": lam}


def _lead(v) -> str:
    return "—" if v is None else f"{v[0]:.2f} s (lambda {v[1]:.1f})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rates", type=float, nargs="+", default=[10.0, 30.0, 100.0])
    ap.add_argument("--minutes", type=float, default=60.0, help="steady run at 60 %% of the boundary (sim time)")
    ap.add_argument("--layout", default="acc9")
    ap.add_argument("--noise", type=float, default=0.05)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    t0 = time.perf_counter()
    print(f"layout {args.layout}, noise {100 * args.noise:g} % of the RMS response; open loop, boundary {BOUNDARY}")
    print("\n| ramp [1/s] | WARN lead: full state (data) | WARN lead: sensors | ERROR lead: data "
          "| ERROR lead: sensors | sensors / data (WARN, ERROR) |")
    print("|---|---|---|---|---|---|")
    for rate in args.rates:
        r = ramp(rate, args.layout, args.noise, args.seed)
        ratios = []
        for lvl in ("WARN", "ERROR"):
            a, b = r[("data", lvl)], r[("sensors", lvl)]
            ratios.append("—" if a is None or b is None or a[0] <= 0 else f"{b[0] / a[0]:.2f}")
        print(f"| {rate:g} | {_lead(r[('data', 'WARN')])} | {_lead(r[('sensors', 'WARN')])} | "
              f"{_lead(r[('data', 'ERROR')])} | {_lead(r[('sensors', 'ERROR')])} | {', '.join(ratios)} |", flush=True)
    if args.minutes > 0:
        s = steady(args.minutes, args.layout, args.noise, args.seed)
        per_h = {k: s[k] / s["hours"] for k in ("data", "sensors")}
        print(f"\nsteady lambda = {s['lam']:.1f} (60 % of the boundary) for {60 * s['hours']:g} min of simulated time: "
              f"WARN/ERROR raises: data {s['data']} ({per_h['data']:.1f}/h), sensors {s['sensors']} "
              f"({per_h['sensors']:.1f}/h)")
    print(f"\nwall time {time.perf_counter() - t0:.0f} s")



if __name__ == "__main__":
    main()
