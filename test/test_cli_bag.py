"""The bag command lines: ``panel-flutter record``, ``replay``, ``evaluate`` and ``dashboard``.

Each runs as its own process (the real console entry point) against small publishers and
subscribers in this process, over loopback DDS in a namespace of its own per test.
"""

from __future__ import annotations

import os

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", "47")

import json
import math
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile
from rosbags.rosbag2 import Reader
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension, String

from panel_flutter_ros.bag import bag_info, read_bag

REPO = Path(__file__).resolve().parents[1]
SAMPLES = REPO / "bags" / "samples"
LATCHED = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
_COUNTER = iter(range(1_000_000))


def cli(*args: str, timeout: float = 120, **kw) -> subprocess.CompletedProcess:
    """``panel-flutter ARGS`` as a process (the console entry point's module)."""
    return subprocess.run([sys.executable, "-m", "panel_flutter_ros.cli.main", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=timeout, **kw)


def start_cli(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "panel_flutter_ros.cli.main", *args], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_for(cond: Callable[[], bool], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.01)


def state(i: int, n: int = 8) -> JointState:
    msg = JointState()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(i * 500_000, 1_000_000_000)
    msg.name = [f"n{k}.w" for k in range(n)]
    msg.position = np.random.default_rng(i).standard_normal(n).tolist()
    msg.velocity = [float(i)] * n
    return msg


@pytest.fixture
def ns() -> str:
    return f"/cli{os.getpid()}_{next(_COUNTER)}"


@pytest.fixture
def node(ns: str) -> Iterator:
    """A node in its own context, spun in a thread (publishers and subscriptions of the test)."""
    ctx = Context()
    rclpy.init(context=ctx)
    n = rclpy.create_node("cli_test", namespace=ns, context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(n)
    th = threading.Thread(target=ex.spin, daemon=True)
    th.start()
    yield n
    ex.shutdown()
    th.join(5)
    n.destroy_node()
    rclpy.try_shutdown(context=ctx)


def assert_clean_error(r: subprocess.CompletedProcess, *words: str) -> None:
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    assert "Traceback" not in r.stderr + r.stdout, r.stderr
    assert r.stderr.count("\n") <= 2, r.stderr  # one line (plus at most a hint)
    for w in words:
        assert w in r.stderr, r.stderr


# -- record ---------------------------------------------------------------------------------
def test_record_duration_prints_path_and_counts(node, ns, tmp_path: Path):
    states = node.create_publisher(JointState, "state", 1000)
    lam = node.create_publisher(FluidPressure, "dynamic_pressure", 100)
    design = node.create_publisher(String, "controller/design", LATCHED)
    design.publish(String(data='{"panel": "ss_square", "enabled": false}'))
    proc = start_cli("record", "--namespace", ns, "--out", str(tmp_path), "--name", "r1", "--duration", "4")
    try:
        wait_for(lambda: states.get_subscription_count() and lam.get_subscription_count(), 30, "record to subscribe")
        time.sleep(0.3)
        n = 500
        for i in range(n):
            states.publish(state(i))
            if i % 10 == 0:
                lam.publish(FluidPressure(header=state(i).header, fluid_pressure=float(i)))
            time.sleep(0.0005)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    bag = tmp_path / "r1"
    lines = out.splitlines()
    assert lines[0] == str(bag)
    assert lines[1].startswith("recorded ")
    counts = {ln.split()[0]: int(ln.split()[1]) for ln in lines[2:]}
    assert counts[f"{ns}/state"] == n and counts[f"{ns}/dynamic_pressure"] == n // 10
    assert counts[f"{ns}/controller/design"] == 1  # latched, published before the recorder started
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["custom_data"]["panel_flutter_ros.status"] == "complete"
    with Reader(bag) as reader:  # an independent reader agrees
        by_topic = {c.topic: c.msgcount for c in reader.connections}
    assert by_topic[f"{ns}/state"] == n


@pytest.mark.parametrize("sig", [signal.SIGINT, pytest.param(signal.SIGTERM, marks=pytest.mark.slow)])
def test_record_stops_cleanly_on_signal(node, ns, tmp_path: Path, sig: int):
    states = node.create_publisher(JointState, "state", 1000)
    proc = start_cli("record", "--namespace", ns, "--topics", "state", "--out", str(tmp_path), "--name", "sig")
    try:
        wait_for(lambda: states.get_subscription_count() > 0, 30, "record to subscribe")
        time.sleep(0.3)
        for i in range(200):
            states.publish(state(i))
        bag = tmp_path / "sig"
        wait_for(lambda: bag_info(bag, recover=True).message_count == 200, 15, "messages on disk")
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    assert "Traceback" not in err
    assert out.splitlines()[0] == str(bag)
    assert bag_info(bag).complete and bag_info(bag).topics[f"{ns}/state"].count == 200


def test_record_killed_then_repair(node, ns, tmp_path: Path):
    states = node.create_publisher(JointState, "state", 1000)
    proc = start_cli("record", "--namespace", ns, "--topics", "state", "--out", str(tmp_path), "--name", "k")
    bag = tmp_path / "k"
    try:
        wait_for(lambda: states.get_subscription_count() > 0, 30, "record to subscribe")
        for i in range(3000):
            states.publish(state(i, 64))
            if i % 100 == 0:
                time.sleep(0.02)
        time.sleep(1.5)  # > flush interval: finished chunks are on disk
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    r = cli("replay", str(bag), "--topics", f"{ns}/state")
    assert_clean_error(r, "no MCAP footer", "--recover")
    readable = sum(1 for _ in read_bag(bag, recover=True))
    assert readable > 0
    r = cli("record", "--repair", str(bag))
    assert r.returncode == 0, r.stderr
    fixed = tmp_path / "k_repaired"  # written next to the killed bag, which stays as it was
    assert r.stdout.splitlines()[0] == str(fixed) and f"kept {readable} messages" in r.stdout
    with Reader(fixed) as reader:
        assert reader.message_count == readable
    assert sum(1 for _ in read_bag(bag, recover=True)) == readable


def test_record_rejects_bad_arguments():
    assert_clean_error(cli("record", "--duration", "-1"), "--duration")


# -- replay ---------------------------------------------------------------------------------
def test_replay_publishes_with_clock(node, tmp_path: Path):
    bag = SAMPLES / "open_loop"
    got: dict[str, list] = {"state": [], "lambda": [], "clock": 0}
    lock = threading.Lock()

    def keep(key: str):
        def cb(msg) -> None:
            with lock:
                got[key].append(msg)
        return cb

    from rosgraph_msgs.msg import Clock

    node.create_subscription(JointState, "/panel/state", keep("state"), 5000)
    node.create_subscription(FluidPressure, "/panel/dynamic_pressure", keep("lambda"), 1000)

    def on_clock(_msg) -> None:
        with lock:
            got["clock"] += 1

    node.create_subscription(Clock, "/clock", on_clock, 1000)
    n_states = bag_info(bag).topics["/panel/state"].count
    n_flight = bag_info(bag).topics["/panel/dynamic_pressure"].count
    # 10x the recorded pace (the sample ran at a tenth of real time): 2 kHz, no DDS overrun
    r = cli("replay", str(bag), "--rate", "10", "--topics", "/panel/state", "/panel/dynamic_pressure",
            "--wait-for-subscribers", "20")
    assert r.returncode == 0, r.stderr
    counts = {ln.split()[0]: int(ln.split()[1]) for ln in r.stdout.splitlines()[1:]}
    assert r.stdout.startswith("replayed ")
    assert counts == {"/panel/state": n_states, "/panel/dynamic_pressure": n_flight}
    wait_for(lambda: len(got["state"]) >= n_states, 30, "all replayed states")
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in got["state"]]
    assert stamps == sorted(stamps) and len(stamps) == n_states
    assert got["clock"] > 0


def test_replay_errors_are_clear(tmp_path: Path):
    assert_clean_error(cli("replay", str(tmp_path / "missing")), "does not exist")
    assert_clean_error(cli("replay", str(SAMPLES / "open_loop"), "--topics", "/nope"), "/nope", "available")
    assert_clean_error(cli("replay", str(SAMPLES / "open_loop"), "--rate", "-2"), "--rate")
    (tmp_path / "notabag").mkdir()
    (tmp_path / "notabag" / "x.txt").write_text("hello")
    assert_clean_error(cli("replay", str(tmp_path / "notabag")), "not a bag")


# -- evaluate -------------------------------------------------------------------------------
def test_evaluate_json_and_plot(tmp_path: Path):
    png = tmp_path / "run.png"
    r = cli("evaluate", str(SAMPLES / "closed_loop"), "--json", "--plot", str(png))
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)
    assert rep["panel"] == {"name": "ss_square", "n_dof": 64, "source": "bag controller/design"}
    assert rep["loop"].startswith("closed loop")
    assert rep["reproduces_recording"] is True
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000

def test_evaluate_text_report(capsys):
    from panel_flutter_ros.cli.main import main

    assert main(["evaluate", str(SAMPLES / "open_loop"), "--param", "data.window=0.5"]) == 0
    out = capsys.readouterr().out
    assert "warning transitions" in out and "reproduces the recording: True" in out
    assert "data.window <- --param" in out


def test_evaluate_errors_are_clear(tmp_path: Path, capsys):
    assert_clean_error(cli("evaluate", str(tmp_path / "missing")), "does not exist")
    assert_clean_error(cli("evaluate", str(SAMPLES / "open_loop"), "--panel", "swept_cantilever"),
                       "DOFs", "--panel")
    from panel_flutter_ros.cli.main import main  # the same code path, in this process

    for args, words in (
        (["--namespace", "/wing9"], ["/wing9/state"]),
        (["--param", "data.window"], ["NAME=VALUE"]),
        (["--param", "nope=1"], ["not a monitor parameter"]),
        (["--param", "data.rank=many"], ["data.rank", "integer"]),
        (["--params-file", str(tmp_path / "none.yaml")], ["cannot read"]),
        (["--namespace", "/panel", "--mesh", "3"], ["mesh", "NXxNY"]),
    ):
        assert main(["evaluate", str(SAMPLES / "open_loop"), *args]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and all(w in err for w in words), err


def test_evaluate_params_file(tmp_path: Path):
    from panel_flutter_ros.cli.evaluate import evaluate_bag

    f = tmp_path / "p.yaml"
    f.write_text("/**/monitor:\n  ros__parameters:\n    warn_angle: 20.0\n    data:\n      update_rate: 5.0\n")
    r, _ = evaluate_bag(SAMPLES / "open_loop", params_file=str(f))
    assert r["thresholds"]["warn_angle"] == 20.0 and r["settings"]["data.update_rate"] == 5.0
    offline, recorded = r["warnings"]["offline"], r["warnings"]["recorded"]
    assert [t["level"] for t in offline] == [t["level"] for t in recorded] == ["WARN", "ERROR"]
    # the recorded monitor warned at 30 deg; with 20 deg the margin criterion (25 %) warns, later
    assert offline[0]["t_s"] > recorded[0]["t_s"] and "margin" in offline[0]["reason"]
    assert "below the WARN threshold 20 deg" not in offline[0]["reason"]


# -- dashboard ------------------------------------------------------------------------------
def test_dashboard_snapshot(node, ns):
    """The dashboard against a small publisher of every suite topic: the --json snapshot."""
    pubs = {
        "state": node.create_publisher(JointState, "state", 100),
        "lam": node.create_publisher(Float64, "lambda", 10),
        "angle": node.create_publisher(Float64, "monitor/angle", 10),
        "angle_model": node.create_publisher(Float64, "monitor/angle_model", 10),
        "angle_data": node.create_publisher(Float64, "monitor/angle_data", 10),
        "warning": node.create_publisher(DiagnosticStatus, "monitor/warning", LATCHED),
        "cmd": node.create_publisher(Float64MultiArray, "piezo_command", 10),
        "diag": node.create_publisher(DiagnosticArray, "/diagnostics", 10),
        "design": node.create_publisher(String, "controller/design", LATCHED),
    }
    pubs["warning"].publish(DiagnosticStatus(level=DiagnosticStatus.WARN, name=f"{ns}/monitor: flutter",
                                             message="[model estimator] WARN: angle 27.0 deg below 30 deg"))
    pubs["design"].publish(String(data=json.dumps({"enabled": True, "lambda_design": 410.0, "q": 1e6,
                                                   "lambda_cr_closed": 1249.9, "saturations": 0,
                                                   "gain": [[0.0] * 16]})))
    stop = threading.Event()

    def publish() -> None:
        i = 0
        while not stop.is_set():
            pubs["state"].publish(state(i, 64))
            if i % 5 == 0:
                pubs["lam"].publish(Float64(data=400.0 + 0.1 * i))
                pubs["angle"].publish(Float64(data=math.radians(27.0)))  # the topics carry radians
                pubs["angle_model"].publish(Float64(data=math.radians(27.0)))
                pubs["angle_data"].publish(Float64(data=math.radians(26.5)))
                cmd = Float64MultiArray(data=[1.5 * k for k in range(16)])
                cmd.layout.dim = [MultiArrayDimension(label="patch_voltage_V", size=16, stride=16)]
                pubs["cmd"].publish(cmd)
            if i % 50 == 0:
                st = DiagnosticStatus(level=DiagnosticStatus.WARN, name=f"{ns}/monitor: model estimator",
                                      message="WARN", values=[KeyValue(key="frequency_1_hz", value="301.2"),
                                                              KeyValue(key="damping_ratio_1", value="0.05")])
                pubs["diag"].publish(DiagnosticArray(status=[st]))
            i += 1
            time.sleep(0.005)

    th = threading.Thread(target=publish, daemon=True)
    th.start()
    proc = start_cli("dashboard", "--namespace", ns, "--duration", "5", "--json")
    try:
        wait_for(lambda: all(p.get_subscription_count() > 0 for k, p in pubs.items() if k != "diag"), 20,
                 "the dashboard to subscribe")
        out, err = proc.communicate(timeout=30)
    finally:
        stop.set()
        th.join(5)
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    snap = json.loads(out)
    assert snap["n_dof"] == 64 and snap["sim_time_s"] > 0
    assert 400.0 <= snap["lambda"] < 1000.0
    assert snap["angle_deg"] == pytest.approx(27.0)  # shown in degrees
    assert snap["angles_deg"] == pytest.approx({"angle_model": 27.0, "angle_data": 26.5})
    assert snap["warning_level"] == "WARN" and "angle 27.0" in snap["warning_reason"]
    assert snap["voltages_v"] == [1.5 * k for k in range(16)]
    assert snap["design"]["lambda_cr_closed"] == 1249.9 and "gain" not in snap["design"]
    model = snap["diagnostics"][f"{ns}/monitor: model estimator"]
    assert model["frequency_1_hz"] == "301.2"
    # rates over the wall clock: shown, whatever the machine's load (their size is not asserted)
    assert snap["rates_hz"]["state"] > 0 and snap["rates_hz"]["lambda"] > 0


@pytest.mark.parametrize("sig", [signal.SIGINT, pytest.param(signal.SIGTERM, marks=pytest.mark.slow)])
def test_dashboard_plain_frames_until_signal(node, ns, sig: int):
    pub = node.create_publisher(Float64, "monitor/angle", 10)
    stop = threading.Event()

    def publish() -> None:
        while not stop.is_set():
            pub.publish(Float64(data=math.radians(42.0)))  # radians on the topic, degrees on the screen
            time.sleep(0.02)

    th = threading.Thread(target=publish, daemon=True)
    th.start()
    proc = start_cli("dashboard", "--namespace", ns, "--plain", "--refresh", "4")
    try:
        wait_for(lambda: pub.get_subscription_count() > 0, 20, "the dashboard to subscribe")
        time.sleep(1.5)
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=20)
    finally:
        stop.set()
        th.join(5)
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0 and "Traceback" not in err, err
    assert out.count("panel-flutter dashboard") >= 3
    assert "42.00 deg" in out and "\x1b[" not in out
