"""Where does the panel really flutter in wall-clock real time? Observed vs predicted, per deployment (issue 10).

For each deployment the suite runs as separate processes on loopback DDS, in real time
(``real_time_factor = 1``), with the monitor: lambda is held at ``--start`` until the monitor has
verified the closed loop, then ramped at ``--rate`` per second (``ros2 param set`` through the
parameter service) until the plant's divergence guard holds. Reported:

* the loop's measured delay: state publication -> command receipt at the plant, p50 / p99 (the
  plant's own statistics), and the fraction of controller slots whose command came late;
* the boundary predicted for the design's loop timing (delayed sampled loop, on time), and the one
  predicted for the measured delay (late commands drawn from a log-normal fit of p50/p99, held over,
  :func:`panel_flutter_ros.control.delayed.late_command_boundary`);
* the observed divergence: lambda when the plant's guard held;
* the monitor's first WARN and ERROR (lambda), before the divergence.

Deployments: ``combined`` — ``plant_controller`` (plant and controller in one process, the launch
default) + ``monitor``; ``separate`` — ``plant``, ``controller`` and ``monitor`` each in its own
process, with the design recommended for that latency (controller every 2 states, 8 periods of
delay, q = 1e5: it cannot raise the boundary, docs/control_study.md section 11).

    .venv/bin/python bench/realtime_boundary.py [--deployments combined separate] [--rate 10]
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.pop("ROS_STATIC_PEERS", None)

DEPLOYMENTS = {
    "combined": {"procs": {"plant_controller": "panel_flutter_ros.ros.plant_controller"},
                 "loop": {"delay_samples": 1, "controller_period_samples": 1}, "controller": {"q": 3.0e6}},
    "separate": {"procs": {"plant": "panel_flutter_ros.ros.plant", "controller": "panel_flutter_ros.ros.controller"},
                 "loop": {"delay_samples": 8, "controller_period_samples": 2}, "controller": {"q": 1.0e5}},
}


def ros_value(v) -> str:
    return ("true" if v else "false") if isinstance(v, bool) else repr(v) if isinstance(v, float) else str(v)


def spawn(module: str, params: dict, log: Path) -> subprocess.Popen:
    args = [sys.executable, "-m", module, "--ros-args"]
    for k, v in params.items():
        args += ["-p", f"{k}:={ros_value(v)}"]
    env = dict(os.environ, PYTHONUNBUFFERED="1", OPENBLAS_NUM_THREADS="1")
    return subprocess.Popen(args, cwd=ROOT, env=env, stdout=open(log, "w"), stderr=subprocess.STDOUT)


def predicted(loop: dict, controller: dict, latency: tuple[float, float] | None) -> tuple[float, float | None]:
    """(boundary of the design's loop, on time; boundary for the measured latency)."""
    from panel_flutter_ros.analysis.flutter import coalescence_boundary
    from panel_flutter_ros.control.delayed import LognormalLatency, delayed_stability_range, late_command_boundary
    from panel_flutter_ros.control.feedback import controller_settings, design_from_settings
    from panel_flutter_ros.model.factory import build_model
    from panel_flutter_ros.settings import check_values

    model = build_model("ss_square")
    gain = design_from_settings(model, check_values(controller_settings(model, coalescence_boundary(model).lam),
                                                    {**loop, **controller}))
    rng = delayed_stability_range(model, gain)
    on_time = rng.hi if rng.from_zero else 0.0
    late = None
    if latency is not None and latency[0] > 0 and latency[1] > latency[0]:
        b = late_command_boundary(model, gain, LognormalLatency(*latency), rng, n_samples=4000)
        late = None if b is None else (b[0] if not b[1] else 0.0)
    return on_time, late


def run(name: str, args: argparse.Namespace, domain: int) -> dict:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    from rclpy.executors import SingleThreadedExecutor

    from panel_flutter_ros.interfaces.levels import Level
    from panel_flutter_ros.interfaces.topics import status_name
    from panel_flutter_ros.ros.qos import DIAG_QOS, LATCHED_QOS

    dep = DEPLOYMENTS[name]
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    logs = ROOT / "out" / "realtime_boundary" / name
    logs.mkdir(parents=True, exist_ok=True)
    plant_p = {"lambda": args.start, "lambda_max": args.max, "real_time_factor": 1.0, "publish_clock": False,
               **dep["loop"]}
    ctl_p = {**dep["loop"], **dep["controller"]}
    procs = [spawn("panel_flutter_ros.ros.monitor", {}, logs / "monitor.log")]
    for proc_name, module in dep["procs"].items():
        params = {**plant_p, **ctl_p} if proc_name == "plant_controller" else plant_p if proc_name == "plant" else ctl_p
        procs.append(spawn(module, params, logs / f"{proc_name}.log"))
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node("bench_realtime_boundary", namespace="/panel", context=ctx)
    seen: dict = {"plant": {}, "monitor_note": "", "warnings": [], "held": None}
    lock = threading.Lock()

    def on_diag(msg: DiagnosticArray) -> None:
        for st in msg.status:
            kv = {k.key: k.value for k in st.values}
            with lock:
                if st.name == status_name("/panel/plant"):
                    seen["plant"] = kv
                    if kv.get("diverged") == "True" and seen["held"] is None:
                        seen["held"] = float(kv.get("diverged_lambda", kv.get("lambda", "nan")))
                elif st.name == status_name("/panel/monitor"):
                    seen["monitor_note"] = kv.get("controller", "")

    def on_warning(msg: DiagnosticStatus) -> None:
        kv = {k.key: k.value for k in msg.values}
        with lock:
            seen["warnings"].append((int(Level.of(msg.level)), float(kv.get("model_lambda", "nan")), msg.message))

    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, DIAG_QOS)
    node.create_subscription(DiagnosticStatus, "monitor/warning", on_warning, LATCHED_QOS)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    th = threading.Thread(target=ex.spin, daemon=True)
    th.start()
    out = {"deployment": name, **dep["loop"], **dep["controller"]}
    try:
        # a loop the monitor cannot verify (states lost under load) is run anyway: the monitor then judges
        # against the open loop, which is what this bench checks it says
        deadline = time.monotonic() + 90
        while not seen["monitor_note"].startswith("closed loop") and time.monotonic() < deadline:
            if any(p.poll() is not None for p in procs):
                raise RuntimeError(f"{name}: a node exited during start-up; logs in {logs}")
            time.sleep(0.2)
        out["loop_verdict_at_ramp"] = seen["monitor_note"]
        time.sleep(args.settle)
        if args.steady > 0:  # false alarms: lambda held, every warning change after the settling is one
            with lock:
                n0, level0 = len(seen["warnings"]), (seen["warnings"][-1][0] if seen["warnings"] else None)
            t_end = time.monotonic() + args.steady
            while time.monotonic() < t_end and not any(p.poll() is not None for p in procs):
                time.sleep(0.5)
            with lock:
                out["steady"] = {"lambda": args.start, "seconds": args.steady, "level_at_start": level0,
                                 "changes": list(seen["warnings"][n0:]), "plant": dict(seen["plant"]),
                                 "loop_verdict_at_end": seen["monitor_note"]}
            return out
        cli = node.create_client(SetParameters, "/panel/plant/set_parameters")
        assert cli.wait_for_service(timeout_sec=20)
        req = SetParameters.Request(parameters=[Parameter(name="lambda_rate", value=ParameterValue(
            type=ParameterType.PARAMETER_DOUBLE, double_value=float(args.rate)))])
        with lock:
            n_before = len(seen["warnings"])  # warnings before the ramp (start-up) are not counted
        fut = cli.call_async(req)
        while not fut.done():
            time.sleep(0.01)
        # lambda ramps in sim time, which runs slower than the wall clock on a loaded machine: wait for the
        # divergence or lambda_max, with a generous wall-clock bound
        t0 = time.monotonic()
        nominal = (args.max - args.start) / args.rate
        while seen["held"] is None and time.monotonic() - t0 < 4 * nominal + 60:
            with lock:
                lam = float(seen["plant"].get("lambda", "nan"))
            if lam >= args.max:
                break
            time.sleep(0.1)
        with lock:
            kv = dict(seen["plant"])
            out["observed_lambda"] = seen["held"]
            out["warnings"] = list(seen["warnings"][n_before:])
            out["startup_warnings"] = list(seen["warnings"][:n_before])
        for key in ("command_latency_p50_ms", "command_latency_p99_ms", "slots_late", "slots_on_time",
                    "real_time_factor_achieved", "stale_command_periods", "overruns"):
            out[key] = float(kv[key]) if key in kv else math.nan
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in procs:
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()
        ex.shutdown()
        th.join(timeout=10)  # a spinning thread alive at interpreter exit aborts it (std::terminate)
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    slots = out["slots_late"] + out["slots_on_time"]
    out["late_fraction"] = out["slots_late"] / slots if slots > 0 else math.nan
    # no late slot: the loop ran as designed, whatever the wall-clock latency (in-process: a stall delays
    # the simulated panel too); else the measured latency decides which commands miss their slots
    lat = (out["command_latency_p50_ms"] * 1e-3, out["command_latency_p99_ms"] * 1e-3) \
        if out["slots_late"] > 0 else None
    out["predicted_on_time"], out["predicted_measured_delay"] = predicted(dep["loop"], dep["controller"], lat)
    if lat is None:
        out["predicted_measured_delay"] = out["predicted_on_time"]
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--deployments", nargs="*", default=list(DEPLOYMENTS), choices=list(DEPLOYMENTS))
    ap.add_argument("--start", type=float, default=400.0, help="lambda held until the loop is verified")
    ap.add_argument("--rate", type=float, default=10.0, help="lambda ramp per wall (= sim) second")
    ap.add_argument("--max", type=float, default=1300.0)
    ap.add_argument("--settle", type=float, default=3.0, help="seconds at the start lambda before the ramp")
    ap.add_argument("--domain-id", type=int, default=65)
    ap.add_argument("--steady", type=float, default=0.0,
                    help="instead of the ramp: hold lambda at --start for this many seconds and count the warnings "
                         "(false alarms)")
    args = ap.parse_args()
    rows = [run(name, args, args.domain_id + i) for i, name in enumerate(args.deployments)]
    if args.steady > 0:
        print("| deployment | lambda | wall seconds held | level after settling | warning changes | state rate [Hz] | "
              "late slots | loop verdict at the end |")
        print("|---|---|---|---|---|---|---|---|")
        names = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE", None: "none"}
        for r in rows:
            st, kv = r["steady"], r["steady"]["plant"]
            changes = ", ".join(f"{names[lv]} ({msg[:60]})" for lv, _, msg in st["changes"]) or "0"
            print(f"| {r['deployment']} | {st['lambda']:g} | {st['seconds']:g} | {names[st['level_at_start']]} | "
                  f"{changes} | {kv.get('state_rate_hz', 'n/a')} | {kv.get('slots_late', 'n/a')} of "
                  f"{kv.get('slots_on_time', 'n/a')} on time | {st['loop_verdict_at_end'].split(':')[0]} |")
        return 0
    print("| deployment | loop (N, d) | latency p50 / p99 [ms] | late slots | predicted on time | predicted for the "
          "measured delay | observed divergence | observed / predicted | monitor WARN / ERROR at lambda | "
          "monitor's loop verdict at the ramp start | last warning level |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        pred = r["predicted_measured_delay"] if r["predicted_measured_delay"] is not None else r["predicted_on_time"]
        obs = r["observed_lambda"]
        ratio = obs / pred if obs and pred else math.nan
        warn = next((lam for lv, lam, _ in r["warnings"] if lv == 1), None)
        err = next((lam for lv, lam, _ in r["warnings"] if lv == 2), None)
        levels = [lv for lv, _, _ in r["startup_warnings"] + r["warnings"]]
        last = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}.get(levels[-1], levels[-1]) if levels else "none"
        print(f"| {r['deployment']} | {r['controller_period_samples']}, {r['delay_samples']} | "
              f"{r['command_latency_p50_ms']:.2f} / {r['command_latency_p99_ms']:.2f} | "
              f"{100 * r['late_fraction']:.1f} % | "
              f"{r['predicted_on_time']:.1f} | {r['predicted_measured_delay'] or float('nan'):.1f} | "
              f"{obs if obs is None else round(obs, 1)} | {ratio:.3f} | {warn} / {err} | "
              f"{r['loop_verdict_at_ramp'].split(':')[0]} | {last} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
