"""The suite in one process, for ``panel-flutter demo``: plant, controller, monitor (and recorder) nodes in
one executor, lock-step and as fast as possible, a lambda ramp, samples collected for the report.

The CLI (:mod:`panel_flutter_ros.cli.demo`) prints and plots what :func:`run_one` returns.
"""

from __future__ import annotations

import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from ..interfaces import topics
from ..interfaces.design import DesignError, DesignSummary
from .authority import IN_PROCESS_TRUST
from .runtime import make_executor

__all__ = ["RunResult", "RunSpec", "run_all", "run_one", "setup_environment"]

NS = "/panel"


class View(Protocol):
    def show(self, text: str, force: bool = False) -> None: ...

    def done(self) -> None: ...


def setup_environment(domain_id: int | None) -> int:
    """Loopback-only DDS and a domain id, before rclpy.init. Returns the domain id."""
    if os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST") != "LOCALHOST":
        print(f"demo: ROS_AUTOMATIC_DISCOVERY_RANGE={os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE']} replaced by "
              "LOCALHOST (the demo never leaves loopback)", file=sys.stderr)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.pop("ROS_STATIC_PEERS", None)
    if domain_id is None:
        env = os.environ.get("ROS_DOMAIN_ID", "").strip()
        domain_id = int(env) if env.isdigit() else 20 + os.getpid() % 80
    if not 0 <= domain_id <= 232:
        raise ValueError(f"ROS domain id must be in 0..232, got {domain_id}")
    os.environ["ROS_DOMAIN_ID"] = str(domain_id)
    return domain_id


# ----------------------------------------------------------------------------------------- runs
@dataclass
class RunSpec:
    index: int
    title: str
    controller: bool
    lam_start: float
    lam_end: float
    rate: float
    lam_cr: float  # predicted boundary of this configuration (run 2: filled from the controller's design)
    boundary: str
    lam_open: float = math.nan
    end_frac: float = 1.06
    design_kind: str = ""

    @property
    def t_end(self) -> float:
        return (self.lam_end - self.lam_start) / self.rate + 0.3

    def lam_at(self, t: float) -> float:
        return min(self.lam_start + self.rate * t, self.lam_end)

    @property
    def t_boundary(self) -> float:
        return (self.lam_cr - self.lam_start) / self.rate


@dataclass
class RunResult:
    spec: RunSpec
    samples: dict[str, list[float]] = field(default_factory=lambda: {"t": [], "lam": [], "w": [], "v": []})
    model: list[dict[str, Any]] = field(default_factory=list)
    data: list[dict[str, Any]] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    combined: list[dict[str, Any]] = field(default_factory=list)
    design: dict[str, Any] | None = None
    wall_s: float = 0.0
    sim_s: float = 0.0
    states: int = 0
    diverged_at: float | None = None
    onset_t: float | None = None
    onset_lam: float | None = None
    bag: str | None = None
    executor: str = ""
    plant_stats: dict[str, Any] = field(default_factory=dict)
    aborted: str = ""

    def first(self, estimator: str, level: str) -> dict[str, Any] | None:
        """The estimator's first change to ``level`` or worse (an OK -> ERROR jump is also its first WARN)."""
        rank = {"OK": 0, "WARN": 1, "ERROR": 2}  # STALE (no data) is no warning about the panel
        for e in self.events:
            if e["estimator"] == estimator and rank.get(e["new"], -1) >= rank[level]:
                return e
        return None


def _estimate_row(e) -> dict[str, Any]:
    return {"t": e.stamp, "lam": e.lam, "angle": e.angle_deg, "f1": e.frequencies_hz[0], "f2": e.frequencies_hz[1],
            "z1": e.damping_ratios[0], "z2": e.damping_ratios[1], "lead": e.lead_time_s, "lam_cr": e.lambda_cr}


def run_one(spec: RunSpec, ctx: Any, args: Any, out: Path, model: Any, lam_design: float, view: View) -> RunResult:
    from rclpy.node import Node
    from std_msgs.msg import String

    from .controller import ControllerNode
    from .monitor import MonitorNode
    from .plant import PlantNode
    from .qos import LATCHED_QOS

    res = RunResult(spec)
    nodes = []
    kind = "events" if args.executor == "auto" else args.executor
    # the EventsExecutor cannot pass message info: the in-process nodes trust each other (authority.py)
    trust = IN_PROCESS_TRUST if kind == "events" else {}
    # controller, monitor and an observer first: run 2 takes its boundary from the controller's design
    ctrl = ControllerNode(context=ctx, parameter_overrides={
        "panel": args.panel, "enabled": spec.controller, "q": float(args.q), "modes": int(args.modes),
        "lambda_design": lam_design, **trust.get("controller", {})})
    nodes.append(ctrl)
    mon = MonitorNode(context=ctx, parameter_overrides={"panel": args.panel, "data.window": float(args.data_window),
                                                        **trust.get("monitor", {})})
    nodes.append(mon)
    obs = Node("demo_observer", namespace=NS, context=ctx)
    nodes.append(obs)
    design_box: dict[str, Any] = {}

    def on_design(m: String) -> None:
        try:
            design_box["design"] = DesignSummary.from_json(m.data)
        except DesignError as exc:
            view.show(f"  bad controller/design: {exc}", force=True)

    obs.create_subscription(String, topics.CONTROLLER_DESIGN.name, on_design, LATCHED_QOS)
    ex, res.executor = make_executor(kind, ctx), kind
    for n in nodes:
        ex.add_node(n)
    if spec.controller:
        t_wait = time.monotonic()
        while time.monotonic() - t_wait < 120.0 and (
                "design" not in design_box or design_box["design"].prediction == "pending"):
            ex.spin_once(timeout_sec=0.05)
        d = design_box.get("design")
        lam_cc = None if d is None else d.lambda_cr_closed
        if lam_cc is None or not math.isfinite(lam_cc) or lam_cc <= 0:
            raise ValueError(f"the controller predicts no closed-loop boundary "
                             f"({None if d is None else d.prediction}); choose another --q")
        spec.lam_cr = float(lam_cc)
        spec.lam_end = spec.end_frac * spec.lam_cr
        spec.boundary = d.boundary_kind.split(" (")[0] or "closed-loop stability"
        spec.design_kind = d.design_kind
        print(f"  controller design ({spec.design_kind or 'LQR'}): predicted closed-loop boundary {spec.lam_cr:.2f} "
              f"({100 * (spec.lam_cr / spec.lam_open - 1):+.0f} % over the open loop); ramp to {spec.lam_end:.1f}")
    plant = PlantNode(context=ctx, start=False, parameter_overrides={
        "panel": args.panel, "lambda": spec.lam_start, "lambda_rate": spec.rate, "lambda_max": spec.lam_end,
        "lock_step": True, "real_time_factor": 0.0, "turbulence_seed": 1, **trust.get("plant", {})})
    nodes.append(plant)
    ex.add_node(plant)
    rec = None
    if not args.no_record:
        try:
            from .recorder import Recorder
        except ImportError:
            Recorder = None
        if Recorder is not None:
            rec = Recorder(context=ctx, output_dir=str(out / "bags"), bag_name=f"run{spec.index}")
            nodes.append(rec)
            ex.add_node(rec)
    n_dof = model.n_dof
    wmask = np.asarray(model.translation_mask)
    G = None
    v_max = float(model.config.piezo.v_max)
    if spec.controller:  # the monitor must follow the closed loop (with its boundary) from the first state
        t_wait = time.monotonic()
        while time.monotonic() - t_wait < 30.0:
            ex.spin_once(timeout_sec=0.05)
            loop = mon.pipeline.loop
            if loop.loop == "closed" and math.isfinite(loop.lambda_cr):
                break
        else:
            view.show("  (the monitor did not switch to the closed loop within 30 s; starting anyway)", force=True)
    t0 = time.monotonic()
    plant.start()
    t_end_ns = int(spec.t_end * 1e9)
    last_sample = -1.0
    diverged_hold_until = None
    try:
        while True:
            ex.spin_once(timeout_sec=0.05)
            t = plant.t_ns * 1e-9
            d = design_box.get("design")
            if G is None and spec.controller and d is not None and d.active:
                G = d.gain
                v_max = d.v_max
            if t - last_sample >= 0.005:
                last_sample = t
                x = plant.state
                w = float(np.max(np.abs(x[:n_dof][wmask])))
                v = float(np.max(np.abs(np.clip(-G @ x, -v_max, v_max)))) if G is not None else 0.0
                res.samples["t"].append(t)
                res.samples["lam"].append(spec.lam_at(t))
                res.samples["w"].append(w)
                res.samples["v"].append(v)
                if plant.sim.held and res.diverged_at is None:
                    res.diverged_at = t
                    diverged_hold_until = t + 0.2
                em, ed = mon.last_estimate("model"), mon.last_estimate("data")
                wall = time.monotonic() - t0
                view.show(
                    f"run {spec.index} {spec.title:<18} {100 * min(1.0, t / spec.t_end):5.1f}%  t={t:6.2f} s  "
                    f"lambda={spec.lam_at(t):6.1f} ({100 * spec.lam_at(t) / spec.lam_cr:5.1f}% of {spec.lam_cr:.0f})  "
                    f"angle model {em.angle_deg if em else float('nan'):5.1f} data "
                    f"{ed.angle_deg if ed else float('nan'):5.1f} deg  {mon.level.name if mon.level else '-':<5}  "
                    f"|V| {v:5.1f} V  |w| {w * 1e6:8.2f} um  RTF {t / max(wall, 1e-9):4.2f}"
                    + ("  DIVERGED (held)" if res.diverged_at is not None else ""))
            if plant.t_ns >= t_end_ns or (diverged_hold_until is not None and t >= diverged_hold_until):
                break
            if time.monotonic() - t0 > args.wall_limit:
                res.aborted = f"wall-time limit {args.wall_limit:g} s reached at sim t = {t:.2f} s"
                break
    finally:
        res.wall_s = time.monotonic() - t0
        plant.stop()
        # let the monitor's worker take the last samples
        t_stop = time.monotonic()
        while time.monotonic() - t_stop < 0.2:
            ex.spin_once(timeout_sec=0.02)
        view.done()
        res.sim_s = plant.t_ns * 1e-9
        res.states = mon._states
        res.model = [_estimate_row(e) for e in mon.history("model")]
        res.data = [_estimate_row(e) for e in mon.history("data")]
        res.events = [{"t": e.stamp, "estimator": e.estimator, "old": e.old.name, "new": e.new.name,
                       "lam": e.estimate.lam, "angle": e.estimate.angle_deg, "lead": e.estimate.lead_time_s,
                       "reason": e.reason} for e in mon.estimator_events]
        res.combined = [{"t": t_, "level": lv.name, "reason": r} for t_, lv, r in mon.level_changes]
        d = design_box.get("design")
        res.design = None if d is None else {k: v for k, v in d.to_dict().items() if k not in ("gain", "delay_gain")}
        res.plant_stats = {k: (v if isinstance(v, (int, float)) else str(v)) for k, v in plant.stats.items()}
        if rec is not None:
            try:
                res.bag = str(rec.close())
            except Exception as exc:  # report, keep the demo going
                res.bag = f"failed: {exc}"
        try:
            ex.shutdown(timeout_sec=1.0)
        except Exception:
            pass
        for n in nodes:
            try:
                n.destroy_node()
            except Exception:
                pass
    _find_onset(res)
    return res


def _find_onset(res: RunResult) -> None:
    """Observed flutter onset: the amplitude leaves the turbulence response (20x its early median) or the plant held."""
    t = np.asarray(res.samples["t"])
    w = np.asarray(res.samples["w"])
    if len(t) < 10:
        return
    lam = np.asarray(res.samples["lam"])
    early = w[(lam < 0.75 * res.spec.lam_cr) & (t > 0.2)]
    if len(early) < 5:
        return
    thr = 20.0 * float(np.median(early))
    idx = np.flatnonzero(w > thr)
    if len(idx):
        res.onset_t = float(t[idx[0]])
        res.onset_lam = float(lam[idx[0]])
    elif res.diverged_at is not None:
        res.onset_t = res.diverged_at
        res.onset_lam = res.spec.lam_at(res.diverged_at)


def run_all(specs: list[RunSpec], domain: int, args: Any, out: Path, model: Any, lam_design: float, view: View, *,
            before: Any = None, after: Any = None) -> list[RunResult]:
    """Each run in its own fresh set of nodes, in one rclpy context on ``domain``."""
    import rclpy

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    results = []
    try:
        for spec in specs:
            if before is not None:
                before(spec)
            res = run_one(spec, ctx, args, out, model, lam_design, view)
            results.append(res)
            if after is not None:
                after(res)
    finally:
        rclpy.try_shutdown(context=ctx)
    return results
