"""Make the sample bags in ``bags/samples/`` with the suite itself (reproducibly).

Each run starts the suite's own executables as separate processes, as ``ros2 launch`` would:
``monitor``, ``controller`` (closed loop only), ``plant`` and ``panel-flutter record`` (the
recorder node), all in one namespace on loopback DDS, and this orchestrator, which holds the
plant at t = 0 until every subscriber has matched (so the bag holds every state from the
first) and, in closed loop, until the monitor follows the controller's design; then it
starts the plant, stops it at the wanted simulation time, waits until the monitor has
processed the last state, and stops the recorder (clean close) and the nodes. The plant
runs at a tenth of real time: on a 2-core machine the monitor then keeps up with the 2 kHz
state stream (``panel-flutter evaluate`` reports how far the live monitor lagged).

Runs (``--runs``):

* ``open_loop`` — lambda ramp through the open-loop flutter boundary (545.45) of the default
  4x4 ``ss_square`` panel: 390 -> 560 at 130 /s (1.38 s), no controller. Expect the
  monitor's WARN (angle < 30 deg) near lambda 404, ERROR near 490, the boundary at t = 1.2 s.
* ``closed_loop`` — the LQR controller (the design of ``config/params/suite.yaml``: q = 1e6,
  r = 1, lambda_design = 410, 4 modes, all 16 patches) in lock-step with the plant, lambda
  480 -> 583.5 at 150 /s (0.7 s): through the open-loop boundary without flutter; the monitor
  follows the closed-loop design (boundary ~1160) and warns when the closed-loop angle drops
  below 30 deg.
* ``sensors`` — what a wind-tunnel test article records: the plant's 9 accelerometers (``acc9``,
  5 % noise) and no state. The monitor gets no state either (its ``state`` is remapped away): its
  output-only ``sensors`` estimator (0.5 s window) makes the warnings (``warning_source: sensors``),
  the model estimator runs on the sensors' clock. Lambda 430 -> 560 at 130 /s (1.0 s) through the
  boundary (t = 0.89 s). The bag holds no ``state`` (9 channels instead of 128 per sample): 0.3 MB.

State rate 2 kHz (the suite default) with 64 DOFs makes ~1 kB per state in the bag; the runs are
short so that both fit in the 5 MB budget for samples in git. The monitor uses a 0.5 s data
window (default 1 s) so that the data estimator has estimates within the short runs.

    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=77 \\
        .venv/bin/python -m panel_flutter_ros.ros.sample_bags --out bags/samples

The states are reproducible (seeded turbulence; lock-step closed loop), and so are the
monitor's outputs up to message order: its model estimator applies each lambda message to the
states received after it, so a lambda that overtakes a state changes one update by one lambda
step; its data estimator depends on the states only.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["RUNS", "SuiteRun", "main", "run_suite"]


@dataclass
class SuiteRun:
    """One recorded suite run."""

    name: str
    duration: float  # sim seconds
    plant: dict[str, Any]
    monitor: dict[str, Any] = field(default_factory=dict)
    controller: dict[str, Any] | None = None  # None: no controller (open loop)
    topics: list[str] | None = None  # what the recorder records (None: every suite topic)
    monitor_state: bool = True  # False: the monitor gets no state (sensors only, a test article)


MONITOR = {"data.window": 0.5}
RUNS: dict[str, SuiteRun] = {
    "open_loop": SuiteRun(
        "open_loop", 1.38,
        plant={"lambda": 390.0, "lambda_rate": 130.0, "lambda_max": 560.0, "real_time_factor": 0.1,
               "turbulence_seed": 1},
        monitor=MONITOR),
    "closed_loop": SuiteRun(
        "closed_loop", 0.7,
        plant={"lambda": 480.0, "lambda_rate": 150.0, "lambda_max": 600.0, "real_time_factor": 0.1,
               "lock_step": True, "turbulence_seed": 2, "delay_samples": 0},
        monitor=MONITOR,
        # a lock-step design (no loop delay), pinned (node defaults may be retuned)
        controller={"enabled": True, "q": 1.0e6, "r": 1.0, "lambda_design": 410.0, "modes": 4,
                    "weighting": "identity", "actuators": "all", "sample_time": 5e-4, "delay_samples": 0,
                    "controller_period_samples": 1}),
    "sensors": SuiteRun(
        "sensors", 1.0,
        plant={"lambda": 430.0, "lambda_rate": 130.0, "lambda_max": 560.0, "real_time_factor": 0.1,
               "turbulence_seed": 3, "sensors.layout": "acc9", "sensors.noise": 0.05, "sensors.seed": 3},
        monitor={"sensors.window": 0.5, "warning_source": "sensors", "angle_source": "sensors"},
        topics=["sensors", "sensors/layout", "dynamic_pressure", "lambda", "monitor/angle", "monitor/angle_model",
                "monitor/angle_sensors", "monitor/warning", "/diagnostics", "/clock"],
        monitor_state=False),
}


def _ros_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def _ros_args(ns: str, params: dict[str, Any]) -> list[str]:
    out = ["--ros-args", "-r", f"__ns:={ns}"]
    for k, v in params.items():
        out += ["-p", f"{k}:={_ros_value(v)}"]
    return out


def _check_env() -> None:
    if os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") != "LOCALHOST" or not os.environ.get("ROS_DOMAIN_ID"):
        raise SystemExit("set ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a ROS_DOMAIN_ID first "
                         "(DDS must stay on this machine)")


class _Proc:
    def __init__(self, name: str, args: list[str], log_dir: Path, stdin: bool = False):
        self.name = name
        self.log = open(log_dir / f"{name}.log", "w")
        # One BLAS thread per process: the nodes' matrices are small, and on a small machine
        # threaded BLAS in the plant (expm per lambda step) starves the monitor.
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
        self.p = subprocess.Popen(args, stdin=subprocess.PIPE if stdin else subprocess.DEVNULL,
                                  stdout=subprocess.PIPE if stdin else self.log, stderr=self.log, text=True,
                                  env=env)

    def stop(self, timeout: float = 20.0) -> int:
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGINT)
            try:
                self.p.wait(timeout)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait()
        self.log.close()
        return self.p.returncode


def _bag_topics(bag: Path) -> set[str]:
    """Topics a live recorder has listed in ``metadata.yaml`` so far."""
    import yaml

    try:
        doc = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        return {t["topic_metadata"]["name"] for t in doc.get("topics_with_message_count") or []}
    except (OSError, KeyError, TypeError, yaml.YAMLError):
        return set()


def _expect(proc: _Proc, word: str, timeout: float) -> str:
    """Next stdout line of ``proc`` starting with ``word`` (the plant wrapper's protocol)."""
    result: dict[str, str] = {}

    def read() -> None:
        for line in proc.p.stdout:
            if line.startswith(word):
                result["line"] = line.strip()
                return

    th = threading.Thread(target=read, daemon=True)
    th.start()
    th.join(timeout)
    if "line" not in result:
        raise RuntimeError(f"{proc.name} did not report {word!r} within {timeout:g} s (see {proc.log.name})")
    return result["line"]


def run_suite(run: SuiteRun, out_dir: str | Path, *, namespace: str = "/panel", log_dir: str | Path | None = None,
              python: str = sys.executable, verbose: bool = True) -> Path:
    """Run the suite for ``run`` and return the bag path (``out_dir/run.name``)."""
    _check_env()
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile
    from std_msgs.msg import String

    from ..interfaces import topics

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    bag = out_dir / run.name
    if bag.exists():
        shutil.rmtree(bag)
    logs = Path(log_dir) if log_dir else out_dir / f".{run.name}_logs"
    logs.mkdir(parents=True, exist_ok=True)

    def say(text: str) -> None:
        if verbose:
            print(f"[{run.name}] {text}", file=sys.stderr, flush=True)

    ctx = Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node(f"sample_bags_{os.getpid()}", context=ctx)
    seen: dict[str, Any] = {"monitor_stamp": -1.0, "controller_note": "", "design": None}
    monitor_name = topics.status_name(f"{namespace}/monitor")

    def on_diag(msg: DiagnosticArray) -> None:
        for st in msg.status:
            if st.name == monitor_name:
                seen["monitor_stamp"] = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
                for kv in st.values:
                    if kv.key == "controller":
                        seen["controller_note"] = kv.value

    def on_design(msg: String) -> None:
        seen["design"] = msg.data

    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 50)
    node.create_subscription(String, f"{namespace}/controller/design", on_design,
                             QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    spin = threading.Thread(target=ex.spin, daemon=True)
    spin.start()
    procs: list[_Proc] = []
    try:
        # the plant runs slower than real time, so its stamps are sim time: the others follow its clock
        followers = {"use_sim_time": True}
        monitor_args = _ros_args(namespace, {**run.monitor, **followers})
        if not run.monitor_state:  # a monitor on the sensors alone: its state subscription goes nowhere
            monitor_args += ["-r", "state:=_no_state"]
        procs.append(_Proc("monitor", [python, "-m", "panel_flutter_ros.ros.monitor", *monitor_args], logs))
        subscribers = 2  # monitor and recorder
        if run.controller is not None:
            procs.append(_Proc("controller", [python, "-m", "panel_flutter_ros.ros.controller",
                                              *_ros_args(namespace, {**run.controller, **followers})], logs))
            subscribers = 3
        counted = "state" if run.monitor_state else "sensors"
        plant = _Proc("plant", [python, "-m", "panel_flutter_ros.ros.sample_bags", "_plant",
                                "--subscribers", str(subscribers), "--topic", counted,
                                *_ros_args(namespace, {**run.plant, "stop_time": float(run.duration)})], logs,
                      stdin=True)
        procs.append(plant)
        if run.controller is not None:
            deadline = time.monotonic() + 180
            while True:
                note = seen["controller_note"]
                if note.startswith("closed loop") or "until verified" in note:  # the design is analysed
                    break
                if time.monotonic() > deadline:
                    raise RuntimeError(f"the monitor did not switch to the closed loop (monitor: {note!r})")
                time.sleep(0.1)
            say(f"monitor has the controller's design: {seen['controller_note']}")
        # The recorder starts last, so the bag has no long idle start; latched topics
        # (monitor/warning, controller/design) still reach it.
        rec = _Proc("recorder", [python, "-m", "panel_flutter_ros.cli.main", "record", "--namespace", namespace,
                                 "--out", str(out_dir), "--name", run.name,
                                 *(["--topics", *run.topics] if run.topics else [])], logs)
        procs.insert(0, rec)
        _expect(plant, "ready", 120)
        say(f"{subscribers} state subscribers matched")
        # The recorder lists a topic in metadata.yaml at its first message: wait until the
        # latched controller design is in the bag, so the bag shows what the monitor knew before
        # the first state (the monitor publishes its warning only from its first estimate on).
        latched: list[str] = []
        if run.controller is not None:  # (the controller sends commands only as answers to states)
            latched.append(f"{namespace}/controller/design")
        deadline = time.monotonic() + 60
        while not all(t in _bag_topics(bag) for t in latched):
            if time.monotonic() > deadline or rec.p.poll() is not None:
                raise RuntimeError(f"the recorder did not receive {latched} (see {rec.log.name})")
            time.sleep(0.1)
        warning = f"{namespace}/monitor/warning"
        deadline = time.monotonic() + 60
        while node.count_subscribers(warning) < 1 or node.count_publishers(warning) < 1:
            if time.monotonic() > deadline:
                raise RuntimeError("the recorder and the monitor's warning publisher did not meet")
            time.sleep(0.1)
        time.sleep(1.0)  # let the other endpoints (monitor outputs -> recorder) match too
        plant.p.stdin.write("go\n")
        plant.p.stdin.flush()
        line = _expect(plant, "done", 600)
        _, publishes, t_end_ns = line.split()
        t_end = int(t_end_ns) * 1e-9
        say(f"plant done: {publishes} states, t = {t_end:.4f} s")
        deadline = time.monotonic() + 30
        while seen["monitor_stamp"] < t_end - 1e-9 and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.5)
        rc = rec.stop()
        if rc != 0:
            raise RuntimeError(f"recorder exited with {rc} (see {rec.log.name})")
    finally:
        for p in reversed(procs):
            p.stop()
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    say(f"bag {bag}")
    return bag


def _plant_main(argv: list[str]) -> int:
    """The suite's plant node held at t = 0 until told to go; it stops at its ``stop_time``.

    Protocol on stdout: ``ready`` once ``--subscribers`` subscriptions of ``--topic`` (``state``) matched;
    after a line on stdin it runs; ``done <states published> <t_ns>`` when it reached ``stop_time``.
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.utilities import remove_ros_args

    from .plant import PlantNode

    parser = argparse.ArgumentParser(prog="sample_bags _plant")
    parser.add_argument("--subscribers", type=int, default=1)
    parser.add_argument("--topic", default="state", help="the topic whose subscribers are counted")
    args = parser.parse_args(remove_ros_args(argv)[1:])
    rclpy.init(args=argv)
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    node = PlantNode(start=False)
    ex = SingleThreadedExecutor()  # as the plant executable (ros.runtime.run_node)
    ex.add_node(node)
    th = threading.Thread(target=ex.spin, daemon=True)
    th.start()
    try:
        topic = f"{node.get_namespace().rstrip('/')}/{args.topic}"
        while node.count_subscribers(topic) < args.subscribers and not stop.is_set():
            time.sleep(0.01)
        print("ready", flush=True)
        sys.stdin.readline()
        node.start()
        while not node.sim.finished and not stop.is_set():
            time.sleep(0.01)
        time.sleep(0.1)  # the last state is published right after the step that finished
        node.stop()
        print(f"done {node.stats['publishes']} {node.t_ns}", flush=True)
        while not stop.is_set():
            time.sleep(0.05)
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv if argv is None else argv
    if len(argv) > 1 and argv[1] == "_plant":
        return _plant_main([argv[0], *argv[2:]])
    parser = argparse.ArgumentParser(prog="python -m panel_flutter_ros.ros.sample_bags",
                                     description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="bags/samples", help="output directory (default bags/samples)")
    parser.add_argument("--runs", nargs="+", default=list(RUNS), choices=list(RUNS))
    parser.add_argument("--namespace", default="/panel")
    parser.add_argument("--keep-logs", action="store_true", help="keep the node logs next to the bags")
    args = parser.parse_args(argv[1:])
    _check_env()
    for name in args.runs:
        logs = Path(args.out) / f".{name}_logs"
        run_suite(RUNS[name], args.out, namespace=args.namespace, log_dir=logs)
        if not args.keep_logs:
            shutil.rmtree(logs, ignore_errors=True)
    from panel_flutter_ros.bag import bag_info

    total = 0
    for name in args.runs:
        info = bag_info(Path(args.out) / name)
        size = sum(f.stat().st_size for f in info.files)
        total += size
        counts = ", ".join(f"{t.name} {t.count}" for t in info.topics.values())
        print(f"{info.path}: {size / 1e6:.2f} MB, {info.duration_s:.2f} s: {counts}")
    print(f"total {total / 1e6:.2f} MB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
