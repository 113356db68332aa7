"""The suite driven by the stock ROS 2 tools from a colcon-built workspace, as a ROS user does.

Every command runs as its own process in the environment of the README's section "Using the suite
from ROS" (the venv activated, ``AMENT_PREFIX_PATH`` on the venv, ``install/local_setup.sh``
sourced): ``ros2 launch`` of the suite (all nodes up, topics flowing with the documented types,
latched warning and design, one time base), ``ros2 topic echo --once`` of every output topic,
``ros2 param describe/set`` (units, ranges, rejections), ``ros2 service call`` (impulse, reset,
enable), ``ros2 interface show`` of every type, the Foxglove bridge (a WebSocket client decodes what
it serves, with the schemas and encodings of the recorded bags), Ctrl-C to the launch process group
(every node exits 0, no traceback), two lock-step suites in two namespaces (no cross-talk, also not
on the clock), ``ros2 run`` of each executable with ``--params-file``, ``--help``, start-up errors on
``/rosout``. One colcon build (conftest) and one launched suite serve all tests. Nothing here
asserts a wall-clock duration: conditions are awaited with generous timeouts.

Without the stock tools (``ros2``, ``launch_ros``: not on PyPI) these tests skip with the reason.
"""

from __future__ import annotations

import asyncio
import itertools
import json
import math
import os
import re
import shlex
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml

from panel_flutter_ros.interfaces import topics

REPO = Path(__file__).resolve().parents[1]
VENV = Path(sys.prefix)
ROS2 = VENV / "bin" / "ros2"
PKG = "panel_flutter_ros"
DOMAIN = os.environ["ROS_DOMAIN_ID"]


def _tools_missing() -> str | None:
    if not ROS2.exists():
        return ("stock ROS 2 tools not installed: run ../shared/ros2-tools/install.sh .venv (make venv does when "
                "../shared/ros2-tools exists) or use a ROS 2 installation")
    probe = subprocess.run([sys.executable, "-c", "import launch_ros, ros2cli, ros2launch"], capture_output=True)
    if probe.returncode != 0:
        return "launch_ros / ros2cli do not import: re-run ../shared/ros2-tools/install.sh .venv"
    return None


MISSING = _tools_missing()
pytestmark = [pytest.mark.skipif(MISSING is not None, reason=MISSING or ""), pytest.mark.ros2cli]

# ----------------------------------------------------------------------------------- the README's commands
#: the README section's commands, each run below exactly as written (``readme(key)``);
#: test_readme_commands_are_the_tested_ones checks that the README shows these and no others
README_ENV = """\
source .venv/bin/activate
export AMENT_PREFIX_PATH=$VIRTUAL_ENV
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=42
mkdir -p ~/ws/src && ln -s $PWD ~/ws/src/panel_flutter_ros
cd ~/ws && colcon build
. install/local_setup.sh
"""
README: dict[str, str] = {
    "launch": "ros2 launch panel_flutter_ros flutter_suite.launch.py",
    "nodes": "ros2 node list",
    "types": "ros2 topic list -t",
    "warning": "ros2 topic echo --once /panel/monitor/warning",
    "angle": "ros2 topic echo --once /panel/monitor/angle",
    "design": "ros2 topic echo --once --full-length /panel/controller/design",
    "hz": "timeout -s INT 15 ros2 topic hz /panel/state",
    "describe": "ros2 param describe /panel/plant lambda_rate",
    "set": "ros2 param set /panel/plant lambda_rate 10.0",
    "reject": "ros2 param set /panel/controller q -5.0",
    "impulse": "ros2 service call /panel/plant/impulse std_srvs/srv/Trigger",
    "disable": 'ros2 service call /panel/controller/enable std_srvs/srv/SetBool "{data: false}"',
    "reset": "ros2 service call /panel/plant/reset std_srvs/srv/Trigger",
    "interface": "ros2 interface show sensor_msgs/msg/JointState",
    "foxglove": "ros2 run panel_flutter_ros foxglove_bridge",
    "lockstep": "ros2 launch panel_flutter_ros flutter_suite.launch.py mode:=lockstep namespace:=wing2",
    "clock": "ros2 topic info /wing2/clock",
    "help": "ros2 run panel_flutter_ros plant --help",
    "run": ("ros2 run panel_flutter_ros plant --ros-args "
            "--params-file install/panel_flutter_ros/share/panel_flutter_ros/config/params/suite.yaml "
            "--params-file install/panel_flutter_ros/share/panel_flutter_ros/config/params/lockstep.yaml "
            "-r __ns:=/wing3"),
}


# ----------------------------------------------------------------------------------- environment
@pytest.fixture(scope="module")
def ws(colcon_ws: Path) -> Path:
    return colcon_ws


@pytest.fixture(scope="module")
def env(ws: Path) -> dict[str, str]:
    """The README's environment (its lines run in bash: activate, AMENT_PREFIX_PATH, local_setup.sh)
    with this run's ROS_DOMAIN_ID; the ros2 daemon is stopped at the end."""
    lines = [ln for ln in README_ENV.splitlines() if not ln.startswith(("mkdir", "cd ~/ws && colcon"))]
    script = "\n".join(lines).replace("ROS_DOMAIN_ID=42", f"ROS_DOMAIN_ID={DOMAIN}")
    script = script.replace("source .venv/", f"source {VENV}/").replace(". install/", f". {ws}/install/")
    res = subprocess.run(["bash", "-e", "-c", script + "\nenv -0"], capture_output=True, text=True, cwd=REPO,
                         timeout=60)
    assert res.returncode == 0, res.stderr
    out = dict(kv.split("=", 1) for kv in res.stdout.split("\0") if "=" in kv)
    out.update(PYTHONUNBUFFERED="1", OPENBLAS_NUM_THREADS="1", PYTHONDONTWRITEBYTECODE="1",
               HOME=str(ws.parent))
    assert out["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST" and out["ROS_DOMAIN_ID"] == DOMAIN
    assert str(VENV) in out["AMENT_PREFIX_PATH"].split(":") and f"{ws}/install/{PKG}" in out["AMENT_PREFIX_PATH"]
    # the ros2 daemon the first graph query would start: started now, so queries see a warm graph
    subprocess.run([str(ROS2), "daemon", "start"], env=out, capture_output=True, timeout=60)
    yield out
    subprocess.run([str(ROS2), "daemon", "stop"], env=out, capture_output=True, timeout=60)


def run(env: dict[str, str], cmd: str, cwd: Path, timeout: float = 90) -> subprocess.CompletedProcess:
    """One command line, as a shell would split it, in the README's environment."""
    return subprocess.run(shlex.split(cmd), env=env, cwd=cwd, capture_output=True, text=True, timeout=timeout)


def run_all(env: dict[str, str], cmds: dict[str, str], cwd: Path, timeout: float = 120) -> dict[str, Any]:
    """Commands in parallel (each its own process); their CompletedProcess-like results by key."""
    procs = {k: subprocess.Popen(shlex.split(c), env=env, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                 text=True) for k, c in cmds.items()}
    out = {}
    for k, p in procs.items():
        try:
            o, e = p.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            o, e = p.communicate()
        out[k] = subprocess.CompletedProcess(p.args, p.returncode, o, e)
    return out


def until(what: str, fn: Callable[[], Any], timeout: float = 120, every: float = 1.0) -> Any:
    """Repeat ``fn`` until it returns something truthy (discovery on a loaded machine takes a while)."""
    deadline = time.monotonic() + timeout
    last = None
    while time.monotonic() < deadline:
        last = fn()
        if last:
            return last
        time.sleep(every)
    raise AssertionError(f"timed out after {timeout:g} s waiting for {what} (last: {last!r})")


def readme(key: str) -> str:
    return README[key]


def first_yaml(text: str) -> Any:
    """The first message of ``ros2 topic echo`` output (without its "A message was lost" notices)."""
    lines = [ln for ln in text.split("\n---")[0].splitlines()
             if not ln.startswith(("A message was lost", "\t"))]
    return yaml.safe_load("\n".join(lines))


class Launch:
    """``ros2 launch`` (or ``ros2 run``) in its own process group, like a terminal's foreground job."""

    def __init__(self, env: dict[str, str], cmd: str, cwd: Path, log: Path):
        self.log_path = log
        self.log = open(log, "w")
        self.p = subprocess.Popen(shlex.split(cmd), env=env, cwd=cwd, stdout=self.log, stderr=subprocess.STDOUT,
                                  start_new_session=True)

    def text(self) -> str:
        if not self.log.closed:
            self.log.flush()
        return self.log_path.read_text(errors="replace")

    def ctrl_c(self, timeout: float = 90) -> int:
        """SIGINT to the whole process group (what Ctrl-C in a terminal does); the exit code."""
        if self.p.poll() is None:
            os.killpg(self.p.pid, signal.SIGINT)
        try:
            return self.p.wait(timeout)
        finally:
            self.close()

    def close(self) -> None:
        if self.p.poll() is None:
            try:
                os.killpg(self.p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self.p.wait(30)
        self.log.close()


#: the processes of the default launch (deployment combined: plant and controller share one process)
SUITE_PROCESSES = ["plant_controller", "monitor"]


def clean_exit(text: str, nodes: list[str]) -> None:
    """Launch's log: every node finished cleanly (exit 0), nothing died, no traceback."""
    for n in nodes:
        assert re.search(rf"\[INFO\] \[{n}-\d+\]: process has finished cleanly", text), \
            f"{n} did not exit cleanly:\n{text[-3000:]}"
    assert "process has died" not in text, text[-3000:]
    assert "Traceback" not in text, text[-3000:]


# ----------------------------------------------------------------------------------- an in-test listener
class Listener:
    """rclpy subscriptions in this test process (own context) for checks over many messages."""

    def __init__(self, subs: dict[str, tuple[type, str, Any]]):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        self.ctx = Context()
        rclpy.init(context=self.ctx)
        self.node = rclpy.create_node(f"test_listener_{os.getpid()}", context=self.ctx)
        self.got: dict[str, list] = {k: [] for k in subs}
        self.lock = threading.Lock()
        for key, (cls, name, qos) in subs.items():
            self.node.create_subscription(cls, name, self._cb(key), qos)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _cb(self, key: str):
        def cb(msg) -> None:
            with self.lock:
                self.got[key].append(msg)
        return cb

    def _spin(self) -> None:
        try:
            self.ex.spin()
        except Exception:
            pass

    def __getitem__(self, key: str) -> list:
        with self.lock:
            return list(self.got[key])

    def close(self) -> None:
        import rclpy

        self.ex.shutdown(timeout_sec=2.0)
        self.thread.join(5)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def _stamp_ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


# ----------------------------------------------------------------------------------- the launched suite
@pytest.fixture(scope="module")
def suite(env: dict[str, str], ws: Path, tmp_path_factory: pytest.TempPathFactory):
    """``ros2 launch panel_flutter_ros flutter_suite.launch.py`` (real time, /panel), shared by the tests
    below until test_ctrl_c_stops_every_node stops it; yields (launch, listener) once the three nodes
    report on /diagnostics and the monitor follows the controller's design."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import FluidPressure, JointState

    best = QoSProfile(depth=200, reliability=ReliabilityPolicy.BEST_EFFORT)
    lis = Listener({"state": (JointState, "/panel/state", best),
                    "flight": (FluidPressure, "/panel/dynamic_pressure", 50),
                    "diag": (DiagnosticArray, "/diagnostics", 50), "clock": (Clock, "/clock", best),
                    "clock_ns": (Clock, "/panel/clock", best)})
    log = tmp_path_factory.mktemp("launch") / "launch.log"
    launch = Launch(env, readme("launch"), ws, log)
    try:
        def up() -> bool:
            assert launch.p.poll() is None, f"ros2 launch ended:\n{launch.text()[-3000:]}"
            loop = [kv.value for a in lis["diag"] for st in a.status
                    if topics.split_status_name(st.name) == ("/panel/monitor", "") for kv in st.values
                    if kv.key == "controller"]
            return {"/panel/plant", "/panel/monitor", "/panel/controller"} <= _reporting(lis) and bool(loop) \
                and loop[-1].startswith("closed loop")

        until("plant, monitor, controller on /diagnostics, the monitor on the closed loop", up, timeout=240)
        yield launch, lis
    finally:
        lis.close()
        if launch.p.poll() is None:
            launch.ctrl_c()
        launch.close()


def _reporting(lis: Listener) -> set[str]:
    return {topics.split_status_name(st.name)[0] for a in lis["diag"] for st in a.status}


def test_launch_brings_up_the_suite(suite, env: dict[str, str], ws: Path) -> None:
    """All nodes in `ros2 node list`, every documented topic with its type, the monitor on the
    controller's design (the fixture waited for it); real time is one time base: state,
    dynamic_pressure and every node's /diagnostics stamped with ROS time, and no clock at all."""
    _, lis = suite
    expected = {t.resolve("/panel"): t.msgtype for t in topics.SUITE_TOPICS}
    def nodes() -> bool:
        out = run(env, readme("nodes"), ws).stdout
        return all(f"/panel/{n}" in out for n in ("plant", "monitor", "controller"))

    until("the three nodes in `ros2 node list`", nodes)

    def listed() -> dict[str, str] | None:
        got = dict(re.findall(r"^(\S+) \[(\S+)\]$", run(env, readme("types"), ws).stdout, re.M))
        return got if {k: got.get(k) for k in expected} == expected else None

    until("every topic with its documented type in `ros2 topic list -t`", listed)
    # real time has no clock (the two clock topics listed are this listener's subscriptions)
    assert lis.node.count_publishers("/clock") == 0 and lis.node.count_publishers("/panel/clock") == 0
    until("state and flight condition", lambda: lis["state"] and lis["flight"], timeout=60)
    now = time.time_ns()
    stamps = [_stamp_ns(m.header.stamp) for m in lis["state"] + lis["flight"]] + \
             [_stamp_ns(a.header.stamp) for a in lis["diag"]]
    far = [s * 1e-9 for s in stamps if abs(s - now) > 120e9]
    assert not far, f"stamps not on ROS time (wall clock {now * 1e-9:.0f} s): {far[:5]}"
    assert lis["state"][-1].header.frame_id == "panel" and lis["flight"][-1].header.frame_id == "panel"
    hw = {st.hardware_id for a in lis["diag"] for st in a.status
          if topics.split_status_name(st.name)[0].startswith("/panel/")}
    assert hw == {"/panel/ss_square"}, hw
    assert not lis["clock"] and not lis["clock_ns"]


def test_topic_echo_once_of_every_output_topic(suite, env: dict[str, str], ws: Path) -> None:
    """``ros2 topic echo --once TOPIC TYPE`` with the documented type of every output topic, and what
    the message holds: SI, radians on the angle topics, the panel frame, the command layout; the
    latched warning and design reach these late joiners; ``ros2 topic hz`` runs."""
    cmds = {t.name: f"ros2 topic echo --once --full-length {t.resolve('/panel')} {t.msgtype}"
            for t in topics.SUITE_TOPICS if t not in (topics.MONITOR_WARNING, topics.CONTROLLER_DESIGN,
                                                      topics.MONITOR_ANGLE)}
    for key in ("warning", "angle", "design"):
        cmds[key] = readme(key)
    r = run_all(env, cmds, ws)
    r["hz"] = run(env, readme("hz"), ws)  # alone: it must start up within its 15 s
    for k, res in r.items():
        # (ros2cli's `echo --once` of these wheels sometimes segfaults at exit, after printing: -11)
        if k != "hz":
            assert res.returncode in (0, -11) and "\n---" in res.stdout, \
                f"{cmds[k]}: {res.returncode}\n{res.stderr[-2000:]}"
    msg = {k: first_yaml(v.stdout) for k, v in r.items() if k != "hz"}
    state = msg["state"]
    assert state["header"]["frame_id"] == "panel" and len(state["name"]) == 64 == len(state["position"])
    assert state["name"][0].split(".")[1] in ("w", "wx", "wy", "wxy")
    assert msg["dynamic_pressure"]["fluid_pressure"] > 0 and msg["dynamic_pressure"]["header"]["frame_id"] == "panel"
    assert msg["lambda"]["data"] == pytest.approx(250.0)  # suite.yaml
    for k in ("monitor/angle_model", "monitor/angle_data", "angle"):
        assert 0.0 <= msg[k]["data"] <= math.pi / 2 + 1e-9, f"{k}: {msg[k]} is not an angle in radians"
    cmd = msg["piezo_command"]
    assert cmd["layout"]["dim"][0]["label"] == "patch_voltage_V" and len(cmd["data"]) == 16
    assert all(abs(v) <= 200.0 for v in cmd["data"])
    warning = msg["warning"]
    assert warning["name"] == "panel_flutter_ros: /panel/monitor: flutter warning", warning
    assert warning["hardware_id"] == "/panel/ss_square"
    assert {"model_angle_deg", "model_lambda_cr", "model_margin"} <= {kv["key"] for kv in warning["values"]}
    design = json.loads(msg["design"]["data"])
    assert design["enabled"] is True and design["panel"] == "ss_square" and len(design["gain"]) == 16
    assert any(st["name"].startswith("panel_flutter_ros: /panel/") for st in msg["/diagnostics"]["status"])
    # `ros2 topic hz` runs (its rate is the CLI's ceiling on this machine, not the plant's: see the README)
    assert "average rate" in r["hz"].stdout, r["hz"].stdout + r["hz"].stderr[-2000:]


def test_param_describe_set_and_service_calls(suite, env: dict[str, str], ws: Path) -> None:
    """``ros2 param describe`` gives meaning, unit and range; ``ros2 param set`` applies valid values
    and prints the reason of a rejection (a value out of range, a speed the time base cannot take,
    a read-only parameter); ``ros2 service call`` of impulse and reset (std_srvs/Trigger) on the
    plant and enable (std_srvs/SetBool) on the controller. All at once, each its own process."""
    cmds = {"describe": readme("describe"), "set": readme("set"), "reject": readme("reject"),
            "more": "ros2 param describe /panel/plant dt time_base",
            "warn": "ros2 param describe /panel/monitor warn_angle",  # a threshold in degrees
            "rtf": "ros2 param set /panel/plant real_time_factor 0.0",
            "ro": "ros2 param set /panel/plant time_base sim",
            "impulse": readme("impulse"), "disable": readme("disable"), "reset": readme("reset")}
    expect = {"describe": ["Parameter name: lambda_rate", "Type: double", "[1/s]"],
              "set": ["Set parameter successful"],
              "reject": ["Setting parameter failed: q: must be > 0, got -5"],
              "more": ["[s]", "Min value: 0.0", "Max value: 0.01", "Read only: true", "ros = ROS time"],
              "warn": ["[deg]"], "rtf": ["Setting parameter failed", "time_base is 'ros'"],
              "ro": ["Setting parameter failed"],
              "impulse": ["success=True", "impulse of 0.01 N s"],
              "disable": ["success=True", "controller disabled"],
              "reset": ["success=True", "reset requested"]}
    todo = dict(cmds)
    deadline = time.monotonic() + 180
    while todo:  # a parameter command that found no node yet (discovery on a loaded machine) runs again
        r = run_all(env, todo, ws)
        for k, res in r.items():
            text = res.stdout + res.stderr
            if all(w in text for w in expect[k]):
                del todo[k]
            else:
                assert "not found" in text or "not available" in text or "timed out waiting for" in text, \
                    f"{cmds[k]}: {text[-2000:]}"
        assert time.monotonic() < deadline, f"still failing: {todo}"


def test_foxglove_bridge_serves_decodable_messages(suite, env: dict[str, str], ws: Path,
                                                   tmp_path: Path) -> None:
    """``ros2 run panel_flutter_ros foxglove_bridge`` serves the suite on ws://127.0.0.1:8765 (loopback);
    a WebSocket client (the Foxglove WebSocket protocol) subscribes and decodes the
    suite topics (CDR with the advertised ros2msg schema), the surface (protobuf SceneUpdate from the
    advertised descriptor set) and the JSON summary; the suite topics carry the schema names,
    encodings and definitions of the recorded bags, and a converted bag has the same channels."""
    pytest.importorskip("foxglove", reason="foxglove-sdk not installed: pip install '.[foxglove]'")
    websockets = pytest.importorskip("websockets", reason="pip install websockets")
    pytest.importorskip("google.protobuf", reason="pip install protobuf")
    bridge = Launch(env, readme("foxglove"), ws, tmp_path / "bridge.log")
    try:
        until("the bridge's server", lambda: "ws://127.0.0.1:8765" in bridge.text() or bridge.p.poll() is not None)
        assert bridge.p.poll() is None, bridge.text()
        want = ["/panel/state", "/panel/monitor/angle", "/panel/monitor/warning", "/panel/piezo_command",
                "/panel/foxglove/surface", "/panel/foxglove/monitor"]
        def complete(msgs: dict[str, list[bytes]]) -> bool:  # a summary once every input has arrived
            return any(json.loads(m)["lambda"] is not None and json.loads(m)["angle_deg"] is not None
                       and json.loads(m)["patch_voltages_v"] for m in msgs["/panel/foxglove/monitor"])

        got = asyncio.run(_foxglove_client(websockets, "ws://127.0.0.1:8765", want, timeout=120, done=complete))
    finally:
        rc = bridge.ctrl_c()
    assert rc == 0 and "Traceback" not in bridge.text(), bridge.text()[-3000:]
    chans, msgs = got
    # the suite's topics: exactly the bag's schemas and encodings
    from panel_flutter_ros.bag import bag_info

    bag = {t.name: t for t in bag_info(REPO / "bags" / "samples" / "closed_loop").topics.values()}
    for topic in ("/panel/state", "/panel/monitor/angle", "/panel/monitor/warning", "/panel/piezo_command"):
        ch = chans[topic]
        assert ch["encoding"] == "cdr" and ch["schemaEncoding"] == "ros2msg", ch
        assert ch["schemaName"] == bag[topic].msgtype and ch["schema"] == bag[topic].definition, topic
    state = _decode_cdr(chans["/panel/state"], msgs["/panel/state"][-1])
    assert len(state.name) == 64 and state.header.frame_id == "panel"
    angle = _decode_cdr(chans["/panel/monitor/angle"], msgs["/panel/monitor/angle"][-1])
    assert 0.0 <= angle.data <= math.pi / 2 + 1e-9
    surface = chans["/panel/foxglove/surface"]
    assert surface["encoding"] == "protobuf" and surface["schemaName"] == "foxglove.SceneUpdate"
    scene = _decode_protobuf(surface, msgs["/panel/foxglove/surface"][-1])
    entity = scene.entities[0]
    tri = entity.triangles[0]
    assert entity.frame_id == "panel" and len(tri.points) == 784 and len(tri.indices) == 3 * 1152
    assert len(tri.colors) == len(tri.points)
    mon = chans["/panel/foxglove/monitor"]
    assert mon["encoding"] == "json" and mon["schemaEncoding"] == "jsonschema"
    record = next(r for r in map(json.loads, reversed(msgs["/panel/foxglove/monitor"])) if r["lambda"] is not None)
    assert set(json.loads(mon["schema"])["properties"]) >= set(record)
    assert record["level_name"] in ("OK", "WARN", "ERROR", "STALE", "none") and len(record["patch_voltages_v"]) == 16
    assert 0.0 <= record["angle_deg"] <= 90.0 and record["lambda"] > 0  # (ramping since test_param_...)

    # a recorded bag opens the same way: its Foxglove conversion has the bridge's channels
    import mcap.reader

    from panel_flutter_ros.bag.foxglove import convert_bag

    out = convert_bag(REPO / "bags" / "samples" / "closed_loop", tmp_path / "closed.mcap")
    assert out["problems"] == [] and out["scenes"] > 0 and out["summaries"] > 0
    with open(tmp_path / "closed.mcap", "rb") as f:
        summary = mcap.reader.make_reader(f).get_summary()
    conv = {c.topic: (c.message_encoding, summary.schemas[c.schema_id]) for c in summary.channels.values()}
    for topic, ch in chans.items():
        if topic in conv:
            enc, schema = conv[topic]
            assert (enc, schema.name, schema.encoding) == (ch["encoding"], ch["schemaName"], ch["schemaEncoding"])
    assert {"/panel/foxglove/surface", "/panel/foxglove/monitor", "/panel/state"} <= set(conv)


async def _foxglove_client(websockets: Any, url: str, want: list[str], timeout: float,
                           done: Callable[[dict], bool] = lambda msgs: True) -> tuple[dict, dict]:
    """Foxglove WebSocket protocol: read the advertisements, subscribe to ``want``, collect messages."""
    import struct

    chans: dict[str, dict] = {}
    msgs: dict[str, list[bytes]] = {t: [] for t in want}
    # a latched topic's current message comes once per subscription; streams: at least two messages
    need = {t: 1 if t.endswith(("/warning", "/design")) else 2 for t in want}
    by_sub: dict[int, str] = {}
    # foxglove-sdk servers speak "foxglove.sdk.v1" (the app offers it), older bridges "foxglove.websocket.v1"
    protocols = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
    async with websockets.connect(url, subprotocols=protocols, max_size=None) as ws:
        deadline = time.monotonic() + timeout
        subscribed: set[str] = set()
        while time.monotonic() < deadline and not (all(len(msgs[t]) >= need[t] for t in want) and done(msgs)):
            try:
                frame = await asyncio.wait_for(ws.recv(), timeout=5)
            except asyncio.TimeoutError:
                continue
            if isinstance(frame, str):
                op = json.loads(frame)
                if op.get("op") == "advertise":
                    for ch in op["channels"]:
                        chans[ch["topic"]] = ch
                    new = [t for t in want if t in chans and t not in subscribed]
                    if new:
                        subs = [{"id": len(by_sub) + i + 1, "channelId": chans[t]["id"]} for i, t in enumerate(new)]
                        for s, t in zip(subs, new, strict=True):
                            by_sub[s["id"]] = t
                        subscribed |= set(new)
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            elif frame[0] == 0x01:  # message data: opcode, subscription id, log time, payload
                sub_id, _log = struct.unpack_from("<IQ", frame, 1)
                topic = by_sub.get(sub_id)
                if topic is not None:
                    msgs[topic].append(bytes(frame[13:]))
    missing = [t for t, v in msgs.items() if len(v) < need[t]]
    assert not missing, f"no messages on {missing} (advertised: {sorted(chans)})"
    assert done(msgs), "the messages never became complete"
    return chans, msgs


def _decode_cdr(channel: dict, payload: bytes) -> Any:
    """CDR payload -> message, built from the advertised ros2msg schema only (as the Foxglove app does)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(channel["schema"], channel["schemaName"]))
    return store.deserialize_cdr(payload, channel["schemaName"])


def _decode_protobuf(channel: dict, payload: bytes) -> Any:
    """Protobuf payload -> message, from the advertised FileDescriptorSet (base64) only."""
    import base64

    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"]))
    return cls.FromString(payload)


def test_ctrl_c_stops_every_node(suite) -> None:
    """Ctrl-C (SIGINT to the launch process group: every node gets it from the terminal and again
    from launch): each node exits 0 without a traceback, and so does ros2 launch."""
    launch, _ = suite
    rc = launch.ctrl_c()
    text = launch.text()
    clean_exit(text, SUITE_PROCESSES)
    assert rc == 0, f"ros2 launch exit {rc}:\n{text[-2000:]}"


def test_interface_show_every_type(env: dict[str, str], ws: Path) -> None:
    """``ros2 interface show`` knows every message and service type the suite uses (the venv on
    AMENT_PREFIX_PATH: the README's environment)."""
    types = sorted({t.msgtype for t in (*topics.SUITE_TOPICS, topics.CLOCK)}
                   | {"std_srvs/srv/Trigger", "std_srvs/srv/SetBool"})
    cmds = {t: f"ros2 interface show {t}" for t in types if t != "sensor_msgs/msg/JointState"}
    cmds["readme"] = readme("interface")  # JointState
    r = run_all(env, cmds, ws)
    for t, res in r.items():
        assert res.returncode == 0 and res.stdout.strip(), f"{cmds[t]}: {res.stderr[-1000:]}"
    assert "string[] name" in r["readme"].stdout and "float64[] position" in r["readme"].stdout
    assert "float64 fluid_pressure" in r["sensor_msgs/msg/FluidPressure"].stdout
    assert "bool data" in r["std_srvs/srv/SetBool"].stdout


# ----------------------------------------------------------------------------------- two suites
def test_two_lockstep_suites_do_not_cross_talk(env: dict[str, str], ws: Path, tmp_path: Path) -> None:
    """Two lock-step suites (/wing2, /wing3 with a list of parameter files and the recorder), each on
    its own simulated clock (<ns>/clock, one publisher each, nothing on /clock), their followers on
    their own clock: /wing3 stops its simulation at 2 s (its recorder and controller are up by then),
    and its controller's clock (its
    /diagnostics stamps) stays there while /wing2's runs on — with one shared clock both would jump
    between the two; /wing3's bag holds /wing3/clock."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock

    stop = tmp_path / "stop.yaml"
    stop.write_text("/**/plant:\n  ros__parameters:\n    stop_time: 2.0\n"
                    f"/**/recorder:\n  ros__parameters:\n    output_dir: {tmp_path}\n    bag_name: wing3\n")
    suite_yaml = ws / "install" / PKG / "share" / PKG / "config" / "params" / "suite.yaml"
    a = Launch(env, readme("lockstep"), ws, tmp_path / "wing2.log")
    b = Launch(env, f"ros2 launch panel_flutter_ros flutter_suite.launch.py mode:=lockstep namespace:=wing3 "
                    f"params_file:={suite_yaml},{stop} record:=true", ws, tmp_path / "wing3.log")
    best = QoSProfile(depth=500, reliability=ReliabilityPolicy.BEST_EFFORT)
    lis = Listener({"clock2": (Clock, "/wing2/clock", best), "clock3": (Clock, "/wing3/clock", best),
                    "clock": (Clock, "/clock", best), "diag": (DiagnosticArray, "/diagnostics", 100)})
    try:
        def stamps(node: str) -> list[int]:
            return [_stamp_ns(arr.header.stamp) for arr in lis["diag"] for st in arr.status
                    if topics.split_status_name(st.name) == (node, "")]

        until("/wing2 past 3 s of sim time and /wing3 stopped, both controllers reporting",
              lambda: (lis["clock2"] and _stamp_ns(lis["clock2"][-1].clock) > 3_000_000_000 and lis["clock3"]
                       and len(stamps("/wing3/controller")) >= 1 and len(stamps("/wing2/controller")) >= 3
                       and max(stamps("/wing2/controller")) > 2_500_000_000), timeout=120, every=1.0)
        info = run_all(env, {"2": readme("clock"), "3": "ros2 topic info /wing3/clock",
                             "global": "ros2 topic info /clock"}, ws)
        assert "Publisher count: 1" in info["2"].stdout and "Publisher count: 1" in info["3"].stdout, info
        assert "Publisher count: 0" in info["global"].stdout or "Unknown topic" in info["global"].stderr, info
        assert lis["clock"] == [], "a suite published on the global /clock"
        c2 = [_stamp_ns(m.clock) for m in lis["clock2"]]
        c3 = [_stamp_ns(m.clock) for m in lis["clock3"]]
        assert c2 == sorted(c2) and c3 == sorted(c3) and max(c3) <= 2_000_000_000 < max(c2)
        s3 = stamps("/wing3/controller")
        assert max(s3) <= 2_000_000_000, f"/wing3's controller follows a clock that is not its suite's: {s3[-5:]}"
        assert max(stamps("/wing2/controller")) > 2_500_000_000
        assert all(t < 1e12 for t in s3 + stamps("/wing2/controller")), "a follower stamps with wall time"
    finally:
        lis.close()
        ra, rb = a.ctrl_c(), b.ctrl_c()
    for launch, rc, nodes in ((a, ra, []), (b, rb, ["recorder"])):
        clean_exit(launch.text(), [*SUITE_PROCESSES, *nodes])
        assert rc == 0
    # the recorder of /wing3 recorded its suite's clock under its real name, and only that clock
    from panel_flutter_ros.bag import bag_info

    recorded = {t.name: t.count for t in bag_info(tmp_path / "wing3").topics.values()}
    assert recorded.get("/wing3/clock", 0) >= 1 and "/clock" not in recorded and recorded["/wing3/state"] >= 50


# ----------------------------------------------------------------------------------- ros2 run
def test_ros2_run_each_executable_with_params_file(env: dict[str, str], ws: Path, tmp_path: Path) -> None:
    """``ros2 run panel_flutter_ros <exe> --ros-args --params-file suite.yaml --params-file lockstep.yaml``
    for plant (the README's command), controller, monitor and recorder in /wing3: the plant advances
    only with the controller's answers (every recorded state answered), the monitor publishes on the
    simulated clock, the recorder writes a readable bag; SIGINT ends each with exit 0."""
    from diagnostic_msgs.msg import DiagnosticArray

    from panel_flutter_ros.bag import read_bag

    share = "install/panel_flutter_ros/share/panel_flutter_ros/config/params"
    files = f"--params-file {share}/suite.yaml --params-file {share}/lockstep.yaml"
    ns = "-r __ns:=/wing3"
    assert readme("run").startswith(f"ros2 run {PKG} plant --ros-args {files} {ns}")
    out = tmp_path / "recorder.yaml"  # (a node's section in a file wins over -p's /** values)
    out.write_text(f"/**/recorder:\n  ros__parameters:\n    output_dir: {tmp_path}\n    bag_name: wing3\n")
    lis = Listener({"diag": (DiagnosticArray, "/diagnostics", 100)})
    procs = {
        "controller": Launch(env, f"ros2 run {PKG} controller --ros-args {files} {ns}",
                             ws, tmp_path / "controller.log"),
        "monitor": Launch(env, f"ros2 run {PKG} monitor --ros-args {files} {ns}", ws, tmp_path / "monitor.log"),
        "recorder": Launch(env, f"ros2 run {PKG} recorder --ros-args {files} --params-file {out} {ns}", ws,
                           tmp_path / "recorder.log"),
    }
    try:
        until("controller and monitor reporting, the recorder's bag open",
              lambda: {"/wing3/controller", "/wing3/monitor"} <= _reporting(lis)
              and (tmp_path / "wing3" / "metadata.yaml").exists(), timeout=180)
        procs["plant"] = Launch(env, readme("run"), ws, tmp_path / "plant.log")

        def progressed() -> bool:
            st = [st for a in lis["diag"] for st in a.status
                  if topics.split_status_name(st.name) == ("/wing3/plant", "")]
            kv = {k.key: k.value for k in st[-1].values} if st else {}
            # 1.5 s: the recorder may match the plant's state writer a little after the plant's first states
            return float(kv.get("sim_time_s", 0)) > 1.5 and _stamp_ns(lis["diag"][-1].header.stamp) < 1e12

        until("the lock-step plant past 1.5 s of simulated time", progressed, timeout=240)
        dead = {k: p.text()[-2000:] for k, p in procs.items() if p.p.poll() is not None}
        assert not dead, dead
        codes = {k: procs[k].ctrl_c() for k in ("plant", "controller", "monitor", "recorder")}
    finally:
        lis.close()
        for p in procs.values():
            p.close()
    for k, p in procs.items():
        assert codes[k] == 0, f"{k}: exit {codes[k]}\n{p.text()[-3000:]}"
        assert "Traceback" not in p.text(), p.text()
    states, answers, angles = [], set(), 0
    for m in read_bag(tmp_path / "wing3", deserialize=True):
        if m.topic == "/wing3/state":
            states.append(_stamp_ns(m.data.header.stamp))
        elif m.topic == "/wing3/piezo_command":
            answers |= {int(d.label.split("=")[1]) for d in m.data.layout.dim if d.label.startswith("state_stamp")}
        elif m.topic == "/wing3/monitor/angle":
            angles += 1
    uniq = sorted(set(states))
    # contiguous from the recorder's first state on (it may have matched the plant after its first states)
    assert len(uniq) >= 500 and all(b - a == 500_000 for a, b in itertools.pairwise(uniq))
    assert set(uniq[:-1]) <= answers, "lock-step: a state the controller did not answer was followed by another"
    assert angles >= 5


def test_help_of_every_executable(env: dict[str, str], ws: Path) -> None:
    """``ros2 run panel_flutter_ros <exe> --help`` prints the usage and starts no node."""
    exes = ("monitor", "controller", "recorder", "foxglove_bridge")
    cmds = {e: f"ros2 run {PKG} {e} --help" for e in exes}
    cmds["readme"] = readme("help")  # the plant
    r = run_all(env, cmds, ws, timeout=120)
    for e, res in r.items():
        assert res.returncode == 0, f"{cmds[e]}: {res.returncode}\n{res.stderr[-1000:]}"
        assert "--ros-args" in res.stdout or "ros2 run" in res.stdout, (e, res.stdout[:500])
        assert "[INFO]" not in res.stdout + res.stderr, f"{e} --help started the node: {res.stderr[-500:]}"
    assert r["readme"].stdout.startswith("usage: plant")


def test_startup_error_reaches_rosout(env: dict[str, str], ws: Path) -> None:
    """An invalid parameter at start: a one-line FATAL reason on /rosout (rqt_console, `ros2 topic echo
    /rosout`) and stderr, exit code 2."""
    from rcl_interfaces.msg import Log
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    lis = Listener({"log": (Log, "/rosout", QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                                                       durability=DurabilityPolicy.TRANSIENT_LOCAL))})
    try:
        time.sleep(1.0)
        r = run(env, f"ros2 run {PKG} plant --ros-args -r __ns:=/bad -p dt:=-1.0", ws, timeout=120)
        assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
        assert "Traceback" not in r.stderr and "cannot start: invalid parameter dt: must be > 0" in r.stderr
        until("the FATAL message on /rosout", lambda: [m for m in lis["log"] if m.name == "bad.plant"], timeout=30)
        log = [m for m in lis["log"] if m.name == "bad.plant"]
        assert any(m.level == Log.FATAL and "dt: must be > 0" in m.msg for m in log), [(m.level, m.msg) for m in log]
    finally:
        lis.close()


def test_launch_argument_errors(env: dict[str, str], ws: Path) -> None:
    """A wrong launch argument is a clear error, and nothing is started."""
    r = run_all(env, {
        "mode": "ros2 launch panel_flutter_ros flutter_suite.launch.py mode:=bogus",
        "lockstep": "ros2 launch panel_flutter_ros flutter_suite.launch.py mode:=lockstep controller:=false",
    }, ws)
    assert r["mode"].returncode != 0 and "bogus" in r["mode"].stdout + r["mode"].stderr
    text = r["lockstep"].stdout + r["lockstep"].stderr
    assert r["lockstep"].returncode != 0 and "needs the controller" in text, text[-1500:]
    assert "process started" not in text


def test_readme_commands_are_the_tested_ones() -> None:
    """The README section "Using the suite from ROS" shows exactly the commands run here."""
    text = (REPO / "README.md").read_text()
    section = text.split("## Using the suite from ROS", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```bash\n(.*?)```", section, re.S)
    shown = []
    for block in blocks:
        for line in block.splitlines():
            cmd = line.split("  #", 1)[0].strip()
            if cmd and not cmd.startswith("#"):
                shown.append(cmd)
    tested = [ln for ln in README_ENV.splitlines()] + list(README.values())
    assert [c for c in shown if c not in tested] == [], "README commands no test runs"
    assert [c for c in tested if c not in shown] == [], "tested commands the README does not show"
    source = Path(__file__).read_text().split("README: dict[str, str] = {", 1)[1].split("\n}\n", 1)[1]
    unused = [k for k in README if f'"{k}"' not in source]  # each key is used by a test (readme(key))
    assert not unused, f"README commands no test runs: {unused}"
