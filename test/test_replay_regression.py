"""Replay regression on the sample bags (``bags/samples/``, made by the suite itself:
``python -m panel_flutter_ros.ros.sample_bags``; see ``bags/README.md``).

* each sample is read by independent readers (rosbags' rosbag2 Reader with types rebuilt from
  the stored definitions, and the mcap library's reader) with the right types and counts, and
  holds every state the plant published;
* ``evaluate`` reproduces the recorded monitor outputs within the stated tolerances and with
  the same warning transitions;
* a live ``monitor`` fed by ``panel-flutter replay`` produces the same warnings;
* at the suite's 2 kHz state rate every published message is recorded (10 s here; 60 s with
  ``-m slow``);
* corrupt and truncated bags give clear errors through the command lines.
"""

from __future__ import annotations

import contextlib
import math
import os

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", "47")

import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import mcap.reader
import numpy as np
import pytest
import yaml
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from panel_flutter_ros.bag import BagWriter, bag_info
from panel_flutter_ros.cli.evaluate import evaluate_bag
from panel_flutter_ros.interfaces.topics import split_status_name


def bag_metadata(path: Path) -> dict:
    return yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]

REPO = Path(__file__).resolve().parents[1]
SAMPLES = REPO / "bags" / "samples"
NS = "/panel"
BUDGET = 5_000_000  # bytes of sample bags in git

TYPES = {
    f"{NS}/state": "sensor_msgs/msg/JointState",
    f"{NS}/dynamic_pressure": "sensor_msgs/msg/FluidPressure",
    f"{NS}/lambda": "std_msgs/msg/Float64",
    f"{NS}/monitor/angle": "std_msgs/msg/Float64",
    f"{NS}/monitor/angle_model": "std_msgs/msg/Float64",
    f"{NS}/monitor/angle_data": "std_msgs/msg/Float64",
    f"{NS}/monitor/warning": "diagnostic_msgs/msg/DiagnosticStatus",
    f"{NS}/piezo_command": "std_msgs/msg/Float64MultiArray",
    f"{NS}/controller/design": "std_msgs/msg/String",
    f"{NS}/applied_command": "sensor_msgs/msg/JointState",
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
    "/clock": "rosgraph_msgs/msg/Clock",
}
# What each sample must hold: sim duration, lambda range, warning levels in order (changes from OK;
# the closed-loop run starts at 88 % of the open-loop boundary: WARN until the monitor has verified
# from the plant's applied voltages that the loop is closed, then OK).
EXPECT = {
    "open_loop": {"duration": 1.38, "lam": (390.0, 560.0), "levels": ["WARN", "ERROR"], "controller": False},
    "closed_loop": {"duration": 0.70, "lam": (480.0, 585.0), "levels": ["WARN", "OK"], "controller": True},
}
# evaluate runs the monitor's own pipeline on the recorded inputs (the flight condition is stamped), so
# it reproduces the recorded outputs exactly (docs/recording.md):
MODEL_MAX_DEG = 1e-9
DATA_MAX_DEG = 1e-6  # data estimator before the flutter boundary (past it: round-off of the growing sums)
TRANSITION_S = 1e-3  # the same update instants
LEVEL = {0: "OK", 1: "WARN", 2: "ERROR", 3: "STALE"}


#: sample bags checked elsewhere: the sensors-only run (test/test_sensor_replay.py)
OTHER_SAMPLES = ("sensors",)


def samples() -> list[str]:
    return sorted(EXPECT)


def cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "panel_flutter_ros.cli.main", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=timeout)


def clean_error(r: subprocess.CompletedProcess, *words: str) -> None:
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    assert "Traceback" not in r.stderr + r.stdout, r.stderr
    for w in words:
        assert w in r.stderr, r.stderr


@pytest.fixture(scope="module")
def labels() -> list[str]:
    from panel_flutter_ros.model.factory import build_model

    return list(build_model("ss_square").labels)


@pytest.fixture(scope="module")
def evaluated() -> dict[str, tuple]:
    """(report, (recorded run, offline monitor, pairs)) of each sample."""
    return {name: evaluate_bag(SAMPLES / name) for name in samples()}


@pytest.fixture(scope="module")
def reports(evaluated) -> dict[str, dict]:
    return {name: r for name, (r, _) in evaluated.items()}


# -- the samples themselves -----------------------------------------------------------------
def test_samples_within_budget_and_documented():
    files = [f for f in SAMPLES.rglob("*") if f.is_file()]
    total = sum(f.stat().st_size for f in files)
    assert total <= BUDGET, f"sample bags take {total / 1e6:.2f} MB > 5 MB"
    assert sorted(p.name for p in SAMPLES.iterdir()) == sorted([*samples(), *OTHER_SAMPLES])
    for name in [*samples(), *OTHER_SAMPLES]:
        assert sorted(f.name for f in (SAMPLES / name).iterdir()) == sorted(["metadata.yaml", f"{name}_0.mcap"])
    readme = (REPO / "bags" / "README.md").read_text()
    assert "python -m panel_flutter_ros.ros.sample_bags" in readme
    # /bags/* is ignored except bags/README.md and bags/samples/ (checked by reading .gitignore)
    ignore = (REPO / ".gitignore").read_text().split()
    assert "!/bags/samples/" in ignore and "!/bags/README.md" in ignore


@pytest.mark.parametrize("name", samples())
def test_rosbags_reader(name: str, labels: list[str]):
    """rosbags' reader, types built from the definitions stored in the bag (not from ROS)."""
    bag = SAMPLES / name
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "mcap" and meta["custom_data"]["panel_flutter_ros.status"] == "complete"
    meta_counts = {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]}
    store = get_typestore(Stores.EMPTY)
    msgs: dict[str, list] = {}
    with Reader(bag) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        for c in reader.connections:
            store.register(get_types_from_msg(c.msgdef.data, c.msgtype))
        for conn, t, raw in reader.messages():
            msgs.setdefault(conn.topic, []).append((t, store.deserialize_cdr(raw, conn.msgtype)))
        assert reader.message_count == sum(meta_counts.values())
    exp = EXPECT[name]
    wanted = set(TYPES) - ({f"{NS}/piezo_command", f"{NS}/controller/design"} if not exp["controller"] else set())
    assert wanted <= set(types), sorted(set(TYPES) - set(types))
    assert {t: types[t] for t in wanted} == {t: TYPES[t] for t in wanted}
    assert {t: len(v) for t, v in msgs.items()} == meta_counts
    # every state the plant published: contiguous 0.5 ms stamps from 0 (lock-step re-sends repeat one)
    states = [m for _, m in msgs[f"{NS}/state"]]
    stamps = np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in states])
    uniq = np.unique(stamps)
    assert uniq[0] == 0 and np.all(np.diff(uniq) == 500_000), "states missing from the bag"
    assert abs(uniq[-1] * 1e-9 - exp["duration"]) < 0.01
    assert np.all(np.diff(stamps) >= 0)
    assert list(states[0].name) == labels and all(len(m.position) == len(labels) == len(m.velocity) for m in states)
    assert all(np.isfinite(m.position).all() and np.isfinite(m.velocity).all() for m in states)
    lam = np.array([m.data for _, m in msgs[f"{NS}/lambda"]])
    assert np.all(np.diff(lam) >= 0) and lam[0] == pytest.approx(exp["lam"][0], abs=2) \
        and lam[-1] == pytest.approx(exp["lam"][1], abs=2)
    assert len(lam) == pytest.approx(100 * exp["duration"], abs=3)  # 100 Hz (sim time)
    flight = [m for _, m in msgs[f"{NS}/dynamic_pressure"]]  # q [Pa], stamped on the state grid
    fstamps = np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in flight])
    assert len(flight) == len(lam) and fstamps[0] == 0 and np.all(fstamps % 500_000 == 0)
    assert np.all(np.diff(fstamps) > 0) and np.all(np.diff([m.fluid_pressure for m in flight]) >= 0)
    n_model = len(msgs[f"{NS}/monitor/angle_model"])
    assert n_model == pytest.approx(20 * exp["duration"], abs=2)  # 20 Hz model updates (sim time)
    assert [m.data for _, m in msgs[f"{NS}/monitor/angle"]] == [m.data for _, m in msgs[f"{NS}/monitor/angle_model"]]
    warnings = [m for _, m in msgs[f"{NS}/monitor/warning"]]
    levels = [LEVEL[int(w.level)] for w in warnings]
    # nothing before the first estimate, then the changes; STALE once the plant stopped
    assert "no estimate" not in warnings[0].message
    published = [lv for lv in levels if lv != "STALE"]
    assert (published[1:] if published[0] == "OK" else published) == exp["levels"]
    assert all(0.0 <= m.data <= math.pi / 2 + 1e-12 for _, m in msgs[f"{NS}/monitor/angle_model"])  # radians
    assert bag_metadata(SAMPLES / name)["custom_data"]["panel_flutter_ros.angle_unit"] == "rad"
    parts = {split_status_name(s.name) for _, a in msgs["/diagnostics"] for s in a.status}
    assert {(f"{NS}/monitor", p) for p in ("", "model estimator", "data estimator")} <= parts
    assert {(f"{NS}/plant", "")} <= parts
    if exp["controller"]:
        cmds = [m for _, m in msgs[f"{NS}/piezo_command"]]
        answered = {int(d.label.split("=")[1]) for m in cmds for d in m.layout.dim if d.label.startswith("state_")}
        assert set(uniq) <= answered  # lock-step: every state was answered by a command
        assert all(len(m.data) == 16 for m in cmds) and max(abs(v) for m in cmds for v in m.data) > 0


@pytest.mark.parametrize("name", samples())
def test_mcap_reader(name: str):
    """The mcap library's own reader: profile, schemas, channels, statistics; CDR decoded by rosbags."""
    store = get_typestore(Stores.ROS2_JAZZY)  # stock ROS 2 definitions, not the bag's
    with open(SAMPLES / name / f"{name}_0.mcap", "rb") as f:
        rd = mcap.reader.make_reader(f, validate_crcs=True)
        assert rd.get_header().profile == "ros2"
        summary = rd.get_summary()
        schemas = {s.name: s for s in summary.schemas.values()}
        assert all(s.encoding == "ros2msg" for s in schemas.values())
        js = schemas["sensor_msgs/msg/JointState"].data.decode()
        assert "\n" + "=" * 80 + "\nMSG: std_msgs/Header\n" in js  # full concatenated definitions
        assert all(c.message_encoding == "cdr" and "offered_qos_profiles" in c.metadata
                   for c in summary.channels.values())
        assert len(summary.chunk_indexes) > 1 and all(ci.compression == "zstd" for ci in summary.chunk_indexes)
        counts: dict[str, int] = {}
        last_log = 0
        for schema, channel, message in rd.iter_messages(log_time_order=False):
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            msg = store.deserialize_cdr(message.data, schema.name)
            if channel.topic == f"{NS}/state":
                stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
                assert message.publish_time == stamp  # header stamp stored as publish time
            assert message.log_time >= last_log
            last_log = message.log_time
    st = summary.statistics
    assert st.message_count == sum(counts.values())
    assert {summary.channels[k].topic: v for k, v in st.channel_message_counts.items()} == counts
    assert counts == {t.name: t.count for t in bag_info(SAMPLES / name).topics.values()}


# -- evaluate ---------------------------------------------------------------------------------
@pytest.mark.parametrize("name", samples())
def test_evaluate_reproduces_the_recording(name: str, reports: dict[str, dict]):
    r = reports[name]
    streams = r["angles"]["streams"]
    model, data = streams["angle_model"], streams["angle_data"]
    assert model["n"] == model["recorded_messages"] == model["offline_updates"] and model["unpaired_recorded"] == 0
    assert model["shift"] == 0 and model["max_abs"] <= MODEL_MAX_DEG, model
    assert data["n"] == data["recorded_messages"] >= 1
    assert data["before_boundary"]["n"] >= 1 and data["before_boundary"]["max_abs"] <= DATA_MAX_DEG, data
    assert streams["angle"]["max_abs"] == model["max_abs"]  # monitor/angle is the model estimator's
    snaps = r["angles"]["diagnostics_snapshots"]
    # /diagnostics key/values carry 6 significant digits
    assert snaps["model"]["n"] >= 5 and snaps["model"]["max_abs"] <= 1e-4
    cmp = r["warnings"]["comparison"]
    assert cmp["same_levels"] and cmp["max_abs_dt_s"] <= TRANSITION_S, r["warnings"]
    assert [t["level"] for t in r["warnings"]["offline"]] == EXPECT[name]["levels"]
    assert r["reproduces_recording"] is True
    assert r["states"]["missing"] == 0 and r["lambda"]["stamped"]
    b = r["boundary"]
    assert b["open_loop_lambda_cr"] == pytest.approx(545.45, abs=0.05)
    if name == "open_loop":
        assert b["predicted_lambda_cr"] == pytest.approx(545.45, abs=0.05)
        assert b["crossed_at_s"] == pytest.approx((545.45 - 390.0) / 130.0, abs=0.02)
        lead = b["lead_times_offline"]
        assert 0.9 < lead["WARN"]["lead_time_s"] < 1.3 and 0.3 < lead["ERROR"]["lead_time_s"] < 0.6
        assert lead["ERROR"]["predicted_lead_time_s"] == pytest.approx(lead["ERROR"]["lead_time_s"], abs=0.1)
    else:
        assert r["loop"].startswith("closed loop") and b["predicted_lambda_cr"] > 1000
        assert b["crossed_at_s"] is None and b["detected_growing_mode"] is None


# -- a live monitor fed by replay -----------------------------------------------------------
class Listener:
    """Records the monitor's warning and data angles (own context, spun in a thread)."""

    def __init__(self) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticStatus
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, QoSProfile
        from std_msgs.msg import Float64

        self.ctx = Context()
        rclpy.init(context=self.ctx)
        self.node = rclpy.create_node("regression_listener", context=self.ctx)
        self.warnings: list = []
        self.angle_data: list[float] = []
        self.lock = threading.Lock()
        latched = QoSProfile(depth=10, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.node.create_subscription(DiagnosticStatus, f"{NS}/monitor/warning", self._warning, latched)
        self.node.create_subscription(Float64, f"{NS}/monitor/angle_data", self._angle, 100)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.thread = threading.Thread(target=self.ex.spin, daemon=True)
        self.thread.start()

    def _warning(self, msg) -> None:
        with self.lock:
            self.warnings.append(msg)

    def _angle(self, msg) -> None:
        with self.lock:
            self.angle_data.append(math.degrees(msg.data))  # the topic carries radians

    def close(self) -> None:
        import rclpy

        self.ex.shutdown()
        self.thread.join(5)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def transitions(warnings: list) -> list[tuple[str, float]]:
    """(level, stamp) of the level changes after the first estimate's OK (STALE skipped)."""
    out, prev = [], None
    for w in warnings:
        kv = {k.key: k.value for k in w.values}
        level = LEVEL[int.from_bytes(w.level, "little") if isinstance(w.level, bytes) else int(w.level)]
        src = kv.get("source", "none")
        if level == "STALE" or (prev is None and level == "OK"):
            prev = prev or level
            continue
        if level != prev:
            out.append((level, float(kv.get("stamp_s", kv.get(f"{src}_stamp_s", "nan")))))
            prev = level
    return out


@contextlib.contextmanager
def monitor_process(*ros_args: str) -> Iterator[Listener]:
    """A ``monitor`` process in namespace ``NS`` with ``ros_args``, and a listener of its outputs."""
    proc = subprocess.Popen([sys.executable, "-m", "panel_flutter_ros.ros.monitor", "--ros-args",
                             "-r", f"__ns:={NS}", *ros_args],
                            cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, OPENBLAS_NUM_THREADS="1"))
    lis = Listener()
    try:
        deadline = time.monotonic() + 60
        # the monitor is up and its latched warning publisher matched the listener
        while lis.node.count_publishers(f"{NS}/monitor/warning") < 1:
            if time.monotonic() > deadline or proc.poll() is not None:
                raise AssertionError(f"monitor did not start: {proc.stderr.read() if proc.poll() else ''}")
            time.sleep(0.05)
        yield lis
    finally:
        lis.close()
        if proc.poll() is None:
            proc.send_signal(2)
            try:
                proc.wait(20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


@pytest.fixture
def live_monitor() -> Iterator[Listener]:
    """A ``monitor`` process as in the sample runs, and a listener of its outputs."""
    # a 3x replay on a loaded machine can starve the monitor's executor for a second: STALE (a
    # steady-clock check) would then hold back a transition
    with monitor_process("-p", "data.window:=0.5", "-p", "stale_timeout:=30.0") as lis:
        yield lis


@pytest.mark.parametrize("name", samples())
def test_live_monitor_fed_by_replay_gives_the_same_warnings(name: str, live_monitor: Listener, evaluated):
    bag = SAMPLES / name
    topics = [f"{NS}/state", f"{NS}/dynamic_pressure"]
    if EXPECT[name]["controller"]:  # the monitor verifies the loop from the voltages the plant applied
        topics += [f"{NS}/controller/design", f"{NS}/applied_command"]
    # The flight condition is stamped: the replay speed does not change which lambda a state gets.
    r = cli("replay", str(bag), "--rate", "3", "--topics", *topics, "--no-clock", "--wait-for-subscribers", "20")
    assert r.returncode == 0, r.stderr
    report, (rec, offline) = evaluated[name]
    n_data = report["angles"]["streams"]["angle_data"]["recorded_messages"]
    deadline = time.monotonic() + 20
    while len(live_monitor.angle_data) < n_data and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)
    with live_monitor.lock:
        got = transitions(live_monitor.warnings)
        angles = list(live_monitor.angle_data)
    recorded = [(t["level"], t["t_s"]) for t in report["warnings"]["recorded"]]
    assert [lvl for lvl, _ in got] == [lvl for lvl, _ in recorded] == EXPECT[name]["levels"], (got, recorded)
    assert max(abs(a[1] - b[1]) for a, b in zip(got, recorded, strict=True)) <= TRANSITION_S, (got, recorded)
    # The data estimator depends on the states only: the same angles before the boundary.
    rec_data = rec.angles["angle_data"][1]
    t_cross = report["boundary"]["crossed_at_s"]
    stamps = [u.stamp for u in offline.updates("data")]
    assert len(angles) == len(rec_data) == len(stamps)
    n_before = sum(1 for s in stamps if t_cross is None or s < t_cross)
    np.testing.assert_allclose(angles[:n_before], rec_data[:n_before], atol=DATA_MAX_DEG)


# -- nothing lost at 2 kHz --------------------------------------------------------------------
def record_plant(tmp_path: Path, seconds: float) -> tuple[int, dict[str, int], np.ndarray, float]:
    """The plant (real time, 2 kHz) and ``panel-flutter record`` as processes; returns
    (states published, recorded counts, recorded state stamps [ns], wall seconds)."""
    ns = f"/rate{os.getpid()}_{int(seconds)}"
    rec = subprocess.Popen([sys.executable, "-m", "panel_flutter_ros.cli.main", "record", "--namespace", ns,
                            "--topics", "state", "dynamic_pressure", "--out", str(tmp_path), "--name", "rate"],
                           cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    plant = subprocess.Popen([sys.executable, "-m", "panel_flutter_ros.ros.sample_bags", "_plant",
                              "--subscribers", "1", "--ros-args", "-r", f"__ns:={ns}", "-p", f"stop_time:={seconds!r}",
                              "-p", "real_time_factor:=1.0", "-p", "lambda:=300.0", "-p", "publish_clock:=false",
                              "-p", "time_base:=sim"],
                             cwd=REPO, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                             text=True, env=dict(os.environ, OPENBLAS_NUM_THREADS="1"))
    try:
        assert plant.stdout.readline().strip() == "ready"
        t0 = time.monotonic()
        plant.stdin.write("go\n")
        plant.stdin.flush()
        done = plant.stdout.readline().split()
        wall = time.monotonic() - t0
        assert done[0] == "done", done
        published = int(done[1])
        time.sleep(1.0)  # let the recorder drain
        rec.send_signal(2)
        _out, err = rec.communicate(timeout=60)
        assert rec.returncode == 0, err
    finally:
        for p in (plant, rec):
            if p.poll() is None:
                p.send_signal(2)
                try:
                    p.wait(20)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
    bag = tmp_path / "rate"
    counts = {t.name[len(ns):]: t.count for t in bag_info(bag).topics.values()}
    with Reader(bag) as reader:
        store = get_typestore(Stores.ROS2_JAZZY)
        conns = [c for c in reader.connections if c.topic == f"{ns}/state"]
        stamps = np.array([(m := store.deserialize_cdr(raw, c.msgtype)).header.stamp.sec * 10**9
                           + m.header.stamp.nanosec for c, _, raw in reader.messages(connections=conns)])
    return published, counts, stamps, wall


def _check_rate(published: int, counts: dict[str, int], stamps: np.ndarray, seconds: float) -> None:
    assert published == round(seconds * 2000) + 1  # t = 0, 0.5 ms, ... seconds
    assert counts["/state"] == published, f"{published - counts['/state']} of {published} states lost"
    assert np.array_equal(stamps, np.arange(published) * 500_000)
    assert counts["/dynamic_pressure"] == pytest.approx(100 * seconds, abs=2)


def test_every_state_recorded_at_2khz_3s(tmp_path: Path):
    """(The 60 s version runs with ``-m slow``.)"""
    published, counts, stamps, wall = record_plant(tmp_path, 3.0)
    print(f"3 s at 2 kHz: {published} published, {counts['/state']} recorded, wall {wall:.1f} s")
    _check_rate(published, counts, stamps, 3.0)


@pytest.mark.slow
def test_every_state_recorded_at_2khz_60s(tmp_path: Path):
    published, counts, stamps, wall = record_plant(tmp_path, 60.0)
    print(f"60 s at 2 kHz: {published} published, {counts['/state']} recorded, wall {wall:.1f} s")
    _check_rate(published, counts, stamps, 60.0)


# -- damaged bags and wrong input through the command lines ----------------------------------
@pytest.fixture
def damaged(tmp_path: Path) -> dict[str, Path]:
    src = SAMPLES / "closed_loop"
    out = {}
    for kind in ("truncated", "corrupt", "badmeta"):
        dst = tmp_path / kind
        shutil.copytree(src, dst)
        out[kind] = dst
    mc = out["truncated"] / "closed_loop_0.mcap"
    mc.write_bytes(mc.read_bytes()[: mc.stat().st_size // 2])  # a recorder killed mid-run
    mc = out["corrupt"] / "closed_loop_0.mcap"
    with open(mc, "rb") as f:
        ci = mcap.reader.make_reader(f).get_summary().chunk_indexes[3]
    data = bytearray(mc.read_bytes())
    mid = ci.chunk_start_offset + ci.chunk_length // 2
    data[mid:mid + 64] = bytes(64)  # zeros inside compressed chunk data: CRC/zstd failure
    mc.write_bytes(bytes(data))
    (out["badmeta"] / "metadata.yaml").write_text("rosbag2_bagfile_information: [not, a, mapping\n")
    empty = tmp_path / "nostate"
    with BagWriter(empty) as w:
        ch = w.add_topic(f"{NS}/dynamic_pressure", "std_msgs/msg/Float64")
        w.write(ch, b"\x00\x01\x00\x00" + np.float64(1.0).tobytes(), 1)
    out["nostate"] = empty
    return out


def test_damaged_bags_give_clear_errors(damaged: dict[str, Path]):
    clean_error(cli("evaluate", str(damaged["truncated"])), "no MCAP footer", "--recover")
    clean_error(cli("replay", str(damaged["truncated"])), "no MCAP footer", "--recover")
    clean_error(cli("evaluate", str(damaged["corrupt"])), "corrupt")
    clean_error(cli("evaluate", str(damaged["badmeta"])), "not a rosbag2 metadata file")
    clean_error(cli("replay", str(damaged["badmeta"])), "not a rosbag2 metadata file")
    clean_error(cli("evaluate", str(damaged["nostate"])), "no state or sensors topic")
    clean_error(cli("replay", str(damaged["nostate"]), "--topics", f"{NS}/state"), f"{NS}/state", "available")
    # the readable part of a killed recorder's bag is still usable
    r = cli("evaluate", str(damaged["truncated"]), "--recover", "--json")
    assert r.returncode == 0, r.stderr
    assert '"used": ' in r.stdout
