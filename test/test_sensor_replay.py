"""Replay regression on the sensors-only sample bag (``bags/samples/sensors``; made by the suite itself:
``python -m panel_flutter_ros.ros.sample_bags --runs sensors``; see ``bags/README.md``).

What a wind-tunnel test article records: the plant's 9 accelerometers, no state; the monitor ran on the
sensors alone. Checked:

* independent readers (rosbags' rosbag2 Reader with types rebuilt from the stored definitions; the
  mcap library with stock ROS 2 definitions) read every message with the right type; every sensor
  sample the plant published is there (contiguous 0.5 ms stamps), finite, named by the description;
* ``evaluate`` runs the output-only estimator on the recorded samples and reproduces the recorded
  ``monitor/angle_sensors`` and the warning transitions;
* a live ``monitor`` fed by ``panel-flutter replay`` (sensors, their latched description, the flight
  condition) gives the same warnings.
"""

from __future__ import annotations

import os

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", "48")

import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import mcap.reader
import numpy as np
import pytest
import yaml
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from test_replay_regression import Listener, monitor_process, transitions

from panel_flutter_ros.cli.evaluate import evaluate_bag
from panel_flutter_ros.interfaces.sensors import SensorDescription

REPO = Path(__file__).resolve().parents[1]
BAG = REPO / "bags" / "samples" / "sensors"
NS = "/panel"
DURATION = 1.0
TYPES = {
    f"{NS}/sensors": "sensor_msgs/msg/JointState",
    f"{NS}/sensors/layout": "std_msgs/msg/String",
    f"{NS}/dynamic_pressure": "sensor_msgs/msg/FluidPressure",
    f"{NS}/lambda": "std_msgs/msg/Float64",
    f"{NS}/monitor/angle": "std_msgs/msg/Float64",
    f"{NS}/monitor/angle_model": "std_msgs/msg/Float64",
    f"{NS}/monitor/angle_sensors": "std_msgs/msg/Float64",
    f"{NS}/monitor/warning": "diagnostic_msgs/msg/DiagnosticStatus",
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
    "/clock": "rosgraph_msgs/msg/Clock",
}
LEVELS = ["ERROR"]  # sensors-only: the SEREP angle below 12 deg in three updates in a row, before the boundary


@pytest.fixture(scope="module")
def evaluated():
    return evaluate_bag(BAG)


def test_rosbags_reader_reads_every_sensor_sample():
    meta = yaml.safe_load((BAG / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["custom_data"]["panel_flutter_ros.status"] == "complete"
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]}
    store = get_typestore(Stores.EMPTY)
    msgs: dict[str, list] = {}
    with Reader(BAG) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        for c in reader.connections:
            store.register(get_types_from_msg(c.msgdef.data, c.msgtype))
        for conn, _, raw in reader.messages():
            msgs.setdefault(conn.topic, []).append(store.deserialize_cdr(raw, conn.msgtype))
    assert types == TYPES and {t: len(v) for t, v in msgs.items()} == counts
    assert f"{NS}/state" not in types  # a test article has no state
    desc = SensorDescription.from_json(msgs[f"{NS}/sensors/layout"][-1].data)
    assert desc.layout_name == "acc9" and desc.calibrated and desc.noise == 0.05 and len(desc.noise_std) == 9
    samples = msgs[f"{NS}/sensors"]
    stamps = np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in samples])
    assert stamps[0] == 0 and np.all(np.diff(stamps) == 500_000) and stamps[-1] == round(DURATION * 1e9)
    assert all(list(m.name) == desc.channel_names and len(m.position) == 9 and not len(m.velocity)
               for m in samples)
    Y = np.array([m.position for m in samples])
    assert np.isfinite(Y).all() and Y.std(axis=0).min() > 0
    # the first samples carry the relative noise of the running calibration (5 % of the RMS so far), the
    # rest that of the first second: the residual scatter is above the noise level set by the description
    assert np.all(Y[200:].std(axis=0) > np.asarray(desc.noise_std))


def test_mcap_reader():
    store = get_typestore(Stores.ROS2_JAZZY)  # stock ROS 2 definitions, not the bag's
    with open(BAG / "sensors_0.mcap", "rb") as f:
        rd = mcap.reader.make_reader(f, validate_crcs=True)
        assert rd.get_header().profile == "ros2"
        summary = rd.get_summary()
        assert all(s.encoding == "ros2msg" for s in summary.schemas.values())
        assert len(summary.chunk_indexes) > 1 and all(ci.compression == "zstd" for ci in summary.chunk_indexes)
        n = 0
        for schema, channel, message in rd.iter_messages(log_time_order=False):
            msg = store.deserialize_cdr(message.data, schema.name)
            if channel.topic == f"{NS}/sensors":
                n += 1
                assert message.publish_time == msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
    assert n == round(DURATION * 2000) + 1


def test_evaluate_runs_the_sensors_estimator_and_reproduces_the_recording(evaluated):
    r, (run, _) = evaluated
    assert not run.has_states and len(run.sensor_t_ns) == 2001 and r["sensors"]["missing"] == 0
    streams = r["angles"]["streams"]
    sens = streams["angle_sensors"]
    assert sens["n"] == sens["recorded_messages"] == sens["offline_updates"] >= 4 and sens["unpaired_recorded"] == 0
    assert sens["max_abs"] <= 1e-9, sens  # the same pipeline on the same samples
    assert streams["angle"]["estimator"] == "sensors" and streams["angle"]["max_abs"] <= 1e-9
    assert streams["angle_model"]["max_abs"] <= 1e-9  # the model estimator on the sensors' clock
    assert r["angles"]["diagnostics_snapshots"]["sensors"]["max_abs"] <= 1e-3  # 6 significant digits
    cmp = r["warnings"]["comparison"]
    assert cmp["agree"] and [t["level"] for t in r["warnings"]["offline"]] == LEVELS
    assert all(t["source"] == "sensors" for t in r["warnings"]["offline"])
    b = r["boundary"]
    assert b["crossed_at_s"] == pytest.approx((545.45 - 430.0) / 130.0, abs=0.01)
    assert b["lead_times_offline"]["ERROR"]["lead_time_s"] > 0.1  # before the boundary
    assert r["reproduces_recording"] is True


@pytest.fixture
def live_monitor() -> Iterator[Listener]:
    """A ``monitor`` process as in the sample run (sensors only), and a listener of its outputs."""
    with monitor_process("-r", "state:=_no_state", "-p", "sensors.window:=0.5", "-p", "warning_source:=sensors",
                         "-p", "angle_source:=sensors") as lis:
        yield lis


def test_live_monitor_fed_by_replay_gives_the_same_warnings(live_monitor: Listener, evaluated):
    r, _ = evaluated
    topics = [f"{NS}/sensors/layout", f"{NS}/sensors", f"{NS}/dynamic_pressure"]
    res = subprocess.run([sys.executable, "-m", "panel_flutter_ros.cli.main", "replay", str(BAG), "--rate", "2",
                          "--topics", *topics, "--no-clock", "--wait-for-subscribers", "20"],
                         cwd=REPO, capture_output=True, text=True, timeout=180)
    assert res.returncode == 0, res.stderr
    recorded = [(t["level"], t["t_s"]) for t in r["warnings"]["recorded"]]
    deadline = time.monotonic() + 30
    while len(transitions(live_monitor.warnings)) < len(recorded) and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)
    with live_monitor.lock:
        got = transitions(live_monitor.warnings)
    assert [lvl for lvl, _ in got] == [lvl for lvl, _ in recorded] == LEVELS, (got, recorded)
    assert max(abs(a[1] - b[1]) for a, b in zip(got, recorded, strict=True)) <= 1e-3, (got, recorded)
