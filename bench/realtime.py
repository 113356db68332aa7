"""Real-time performance of the suite: plant + controller + monitor (+ recorder) running together.

    python bench/realtime.py [--seconds 8] [--no-recorder] [--only inproc|procs] [--domain-id 64]

Four configurations — the nodes in one process (EventsExecutor where rclpy has it, else the
SingleThreadedExecutor) or one process per node (the console scripts, as ``ros2 run`` starts
them), each in real-time mode (``real_time_factor = 1``) and as fast as possible in lock-step
(``real_time_factor = 0``, the plant waits for the controller's answer to each state). For each:

* state rate: states per wall second seen by a probe node; real-time factor: sim time advanced
  per wall second (header stamps);
* state -> command latency p50 / p99: a probe receives both ``state`` and ``piezo_command``; the
  command echoes the stamp of the state it answers (``layout.dim[1]``), so the latency is the
  probe's receive time of the command minus its receive time of that state (one clock). The
  probe lives in the nodes' process in the in-process case, in the bench process otherwise;
* monitor update latency p50 / p99 per estimator: from the newest sample's arrival at the monitor
  to the published estimate (``monitor``'s own statistics, also on ``/diagnostics``), and the
  estimator's compute time;
* CPU: per process from ``/proc/<pid>/stat`` (utime + stime) over the measuring window; in-process
  the process total (per node is not separable there).

DDS stays on loopback (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``), domain 64 unless given.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.pop("ROS_STATIC_PEERS", None)
CLK = os.sysconf("SC_CLK_TCK")
LAMBDA = 272.7  # half the open-loop boundary of ss_square
# A moderate LQR (as in the demo): its closed-loop modes stay below 0.45 damping, so the data estimator
# has two oscillatory modes to identify (a very stiff design damps them beyond what it accepts).
CONTROLLER = {"q": 1.0e5}


def cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK


class Probe:
    """Subscribes state and piezo_command; latency from the command's echoed state stamp."""

    def __init__(self, ctx, namespace: str = "/panel"):
        from rclpy.node import Node
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray

        from panel_flutter_ros.interfaces.command import STAMP_LABEL_PREFIX
        from panel_flutter_ros.ros.qos import COMMAND_QOS, STATE_QOS

        self.prefix = STAMP_LABEL_PREFIX
        self.node = Node("bench_probe", namespace=namespace, context=ctx)
        self.lock = threading.Lock()
        self.state_rx: dict[int, float] = {}
        self.lat: list[float] = []
        self.n_states = 0
        self.first: tuple[float, int] | None = None
        self.last: tuple[float, int] | None = None
        self.measuring = False
        self.node.create_subscription(JointState, "state", self._on_state, STATE_QOS)
        self.node.create_subscription(Float64MultiArray, "piezo_command", self._on_cmd, COMMAND_QOS)

    def _on_state(self, m) -> None:
        now = time.monotonic()
        ns = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
        with self.lock:
            if ns not in self.state_rx:
                self.state_rx[ns] = now
                if len(self.state_rx) > 20000:
                    for k in list(self.state_rx)[:10000]:
                        del self.state_rx[k]
            if self.measuring:
                self.n_states += 1
                if self.first is None:
                    self.first = (now, ns)
                self.last = (now, ns)

    def _on_cmd(self, m) -> None:
        now = time.monotonic()
        for d in m.layout.dim:
            if d.label.startswith(self.prefix):
                ns = int(d.label[len(self.prefix):])
                with self.lock:
                    t = self.state_rx.get(ns)
                    if t is not None and self.measuring:
                        self.lat.append(now - t)
                return

    def start(self) -> None:
        with self.lock:
            self.measuring, self.n_states, self.first, self.last, self.lat = True, 0, None, None, []

    def stop(self) -> dict[str, float]:
        with self.lock:
            self.measuring = False
            if self.first is None or self.last is None or self.last[0] <= self.first[0]:
                return {"rate": 0.0, "rtf": 0.0, "lat50": float("nan"), "lat99": float("nan")}
            wall = self.last[0] - self.first[0]
            lat = np.asarray(self.lat) * 1e3
            return {"rate": self.n_states / wall, "rtf": (self.last[1] - self.first[1]) * 1e-9 / wall,
                    "lat50": float(np.percentile(lat, 50)) if len(lat) else float("nan"),
                    "lat99": float(np.percentile(lat, 99)) if len(lat) else float("nan"),
                    "n_lat": float(len(lat))}


def plant_overrides(rtf: float) -> dict:
    return {"lambda": LAMBDA, "real_time_factor": rtf, "lock_step": rtf == 0.0}


def run_inprocess(rtf: float, seconds: float, recorder: bool, domain: int) -> dict:
    import rclpy
    from threadpoolctl import threadpool_limits

    from panel_flutter_ros.ros.authority import IN_PROCESS_TRUST
    from panel_flutter_ros.ros.controller import ControllerNode
    from panel_flutter_ros.ros.monitor import MonitorNode
    from panel_flutter_ros.ros.plant import PlantNode
    from panel_flutter_ros.ros.runtime import make_executor

    threadpool_limits(1)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    nodes = []
    # one process on the EventsExecutor (no message info): the nodes trust each other
    plant = PlantNode(context=ctx, start=False,
                      parameter_overrides={**plant_overrides(rtf), **IN_PROCESS_TRUST["plant"]})
    ctrl = ControllerNode(context=ctx, parameter_overrides={**CONTROLLER, **IN_PROCESS_TRUST["controller"]})
    mon = MonitorNode(context=ctx, parameter_overrides=IN_PROCESS_TRUST["monitor"])
    nodes += [plant, ctrl, mon]
    if recorder:
        from panel_flutter_ros.ros.recorder import Recorder

        nodes.append(Recorder(context=ctx, output_dir=tempfile.mkdtemp(prefix="bench_bag_")))
    probe = Probe(ctx)
    nodes.append(probe.node)
    kind = "events"
    ex = make_executor(kind, ctx)
    for n in nodes:
        ex.add_node(n)
    plant.start()
    t0 = time.monotonic()
    while time.monotonic() - t0 < 1.5:  # warm-up: discovery, data window
        ex.spin_once(timeout_sec=0.05)
    probe.start()
    c0, w0 = time.process_time(), time.monotonic()
    while time.monotonic() - w0 < seconds:
        ex.spin_once(timeout_sec=0.05)
    res = probe.stop()
    res["cpu"] = {"all nodes (1 process)": (time.process_time() - c0) / (time.monotonic() - w0)}
    res["monitor"] = mon.latency_stats()
    res["executor"] = kind
    res["bridged"] = mon.data_estimator.bridged
    res["gaps"] = mon.data_estimator.gaps
    plant.stop()
    for r in nodes:
        if hasattr(r, "close"):
            try:
                r.close()
            except Exception:
                pass
    ex.shutdown(timeout_sec=1.0)
    for n in nodes:
        n.destroy_node()
    rclpy.shutdown(context=ctx)
    return res


def run_processes(rtf: float, seconds: float, recorder: bool, domain: int) -> dict:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor

    from panel_flutter_ros.ros.qos import DIAG_QOS

    env = {**os.environ, "ROS_DOMAIN_ID": str(domain), "PYTHONUNBUFFERED": "1", "OPENBLAS_NUM_THREADS": "1"}
    po = plant_overrides(rtf)
    specs = {
        "plant": ["plant", "--ros-args", "-p", f"lambda:={po['lambda']}", "-p", f"real_time_factor:={float(rtf)}",
                  "-p", f"lock_step:={'true' if po['lock_step'] else 'false'}"],
        "controller": ["controller", "--ros-args", *[a for k, v in CONTROLLER.items() for a in ("-p", f"{k}:={v}")]],
        "monitor": ["monitor"],
    }
    tmp = tempfile.mkdtemp(prefix="bench_bag_")
    if recorder:
        specs["recorder"] = ["recorder", "--ros-args", "-p", f"output_dir:={tmp}"]
    procs: dict[str, subprocess.Popen] = {}
    logs = {}
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    probe = Probe(ctx)
    diags: dict[str, dict[str, str]] = {}

    def on_diag(arr) -> None:
        for st in arr.status:
            diags[st.name] = {v.key: v.value for v in st.values}

    probe.node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, DIAG_QOS)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(probe.node)
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set():
            ex.spin_once(timeout_sec=0.05)

    th = threading.Thread(target=spin, daemon=True)
    th.start()
    try:
        for name in ("controller", "monitor", "recorder", "plant"):  # the plant last: the others listen
            if name not in specs:
                continue
            exe, *rest = specs[name]
            logs[name] = tempfile.TemporaryFile(mode="w+")
            procs[name] = subprocess.Popen([sys.executable, "-m", f"panel_flutter_ros.ros.{exe}", *rest], cwd=ROOT,
                                           env=env, stdout=logs[name], stderr=subprocess.STDOUT)
            time.sleep(0.3)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 60 and probe.last is None:
            probe.measuring = True
            time.sleep(0.2)
        time.sleep(2.0)  # warm-up
        probe.start()
        c0 = {k: cpu_seconds(p.pid) for k, p in procs.items()}
        w0 = time.monotonic()
        time.sleep(seconds)
        res = probe.stop()
        wall = time.monotonic() - w0
        res["cpu"] = {k: (cpu_seconds(p.pid) - c0[k]) / wall for k, p in procs.items()}
        time.sleep(1.2)  # one more /diagnostics period
        mon = {}
        for name, kv in diags.items():
            for est in ("model", "data"):
                if name.endswith(f"monitor: {est} estimator"):
                    mon[est] = {"latency_p50_ms": float(kv.get("update_latency_ms_p50", "nan").replace("n/a", "nan")),
                                "latency_p99_ms": float(kv.get("update_latency_ms_p99", "nan").replace("n/a", "nan")),
                                "compute_p50_ms": float(kv.get("compute_ms_p50", "nan").replace("n/a", "nan")),
                                "updates": float(kv.get("updates", "0"))}
                    if est == "data":
                        res["bridged"] = int(kv.get("bridged_samples", 0))
                        res["gaps"] = int(kv.get("gaps", 0))
        res["monitor"] = mon
        res["executor"] = "single-threaded (one per process)"
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in procs.values():
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        stop.set()
        th.join(timeout=2)
        ex.shutdown(timeout_sec=1.0)
        probe.node.destroy_node()
        rclpy.shutdown(context=ctx)
    return res


def fmt(v: float, spec: str = ".2f") -> str:
    return "-" if v != v else f"{v:{spec}}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=8.0, help="measuring window per configuration [s]")
    ap.add_argument("--no-recorder", action="store_true")
    ap.add_argument("--only", choices=("inproc", "procs"))
    ap.add_argument("--domain-id", type=int, default=int(os.environ.get("BENCH_DOMAIN_ID", "64")))
    args = ap.parse_args()
    rec = not args.no_recorder
    try:
        import panel_flutter_ros.ros.recorder  # noqa: F401
    except ImportError:
        rec = False
    configs = []
    if args.only != "procs":
        configs += [("1 process", "real time (RTF 1)", lambda: run_inprocess(1.0, args.seconds, rec, args.domain_id)),
                    ("1 process", "AFAP lock-step", lambda: run_inprocess(0.0, args.seconds, rec, args.domain_id))]
    if args.only != "inproc":
        configs += [("1 per node", "real time (RTF 1)", lambda: run_processes(1.0, args.seconds, rec, args.domain_id)),
                    ("1 per node", "AFAP lock-step", lambda: run_processes(0.0, args.seconds, rec, args.domain_id))]
    rows = []
    for where, mode, fn in configs:
        print(f"... {where}, {mode}", file=sys.stderr, flush=True)
        r = fn()
        m = r.get("monitor", {})
        mm, md = m.get("model", {}), m.get("data", {})
        cpu = ", ".join(f"{k} {100 * v:.0f}%" for k, v in r["cpu"].items())
        def lat(d: dict) -> str:
            nan = float("nan")
            return (f"{fmt(d.get('latency_p50_ms', nan), '.1f')} / {fmt(d.get('latency_p99_ms', nan), '.1f')} "
                    f"({fmt(d.get('compute_p50_ms', nan))})")

        rows.append([where, mode, fmt(r["rate"], ".0f"), fmt(r["rtf"]), f"{fmt(r['lat50'])} / {fmt(r['lat99'])}",
                     lat(mm), lat(md), f"{r.get('bridged', 0)}/{r.get('gaps', 0)}", cpu, r.get("executor", "")])
    head = ["nodes", "mode", "states/s", "RTF", "state->cmd ms p50/p99", "monitor model ms p50/p99 (compute)",
            "monitor data ms p50/p99 (compute)", "bridged/gaps", "CPU (of one core)", "executor"]
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(head)]
    print(f"suite benchmark: ss_square 4x4, state 2 kHz, lambda {LAMBDA}, controller on (LQR q={CONTROLLER['q']:g}), "
          f"recorder {'on' if rec else 'off'}, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}")
    print(" | ".join(h.ljust(w) for h, w in zip(head, widths, strict=True)))
    print("-+-".join("-" * w for w in widths))
    for r in rows:
        print(" | ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)))


if __name__ == "__main__":
    main()
