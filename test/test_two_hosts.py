"""Two hosts: the plant in one network namespace, the monitor and the controller in another, joined by
a veth pair; the link is cut for 2 s and restored (issue 11, "Two hosts"; docs/safety.md has the recipe).

Runs only as root inside a private network namespace (``unshare -n``, as the test suite runs): the
test's own namespace is "host A" (plant), a child ``unshare -n`` process holds "host B" (monitor,
controller, an observer), the veth pair ``pfA``/``pfB`` (10.77.0.1/2 on a /24) is the only link,
nothing touches a real interface. DDS: ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` plus
``ROS_STATIC_PEERS`` of the other end, UDPv4 only (``FASTDDS_BUILTIN_TRANSPORTS=UDPv4``: both
namespaces share /dev/shm, and Fast DDS' shared-memory transport would bypass the cut link).

Expected during the cut: the controller sends nothing (it answers states only) and reports stale
state, the plant zeroes the command after ``command_timeout`` and reports it, the monitor reports STALE; after the link
returns all of them recover by themselves. The recovery times (link up -> commands resumed at the
plant, state resumed at the controller, monitor out of STALE) are printed: measurements, not
assertions (no test asserts a duration).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
A_IP, B_IP = "10.77.0.1", "10.77.0.2"
CUT_S = 2.0
HANG_S = 120.0
pytestmark = pytest.mark.slow

OBSERVER = textwrap.dedent("""
    # logs (wall time, event) as JSON lines: the controller's commands, the monitor's warning, and the
    # plant's and the controller's /diagnostics counters (runs on either host)
    import json, sys, time
    import numpy as np
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from rclpy.executors import ExternalShutdownException
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64MultiArray
    out = open(sys.argv[1], "w", buffering=1)
    def log(kind, **kw):
        out.write(json.dumps({"t": time.time(), "kind": kind, **kw}) + "\\n")
    def on_diag(m):
        for s in m.status:
            kv = {v.key: v.value for v in s.values}
            node = s.name.split(": ")[1] if s.name.startswith("panel_flutter_ros: ") else s.name
            if node == "/panel/plant" and "stale_command_periods" in kv:
                log("plant", stale_periods=int(kv["stale_command_periods"]), message=s.message)
            elif node == "/panel/controller" and "states_accepted" in kv:
                log("controller", message=s.message, level=int(s.level[0]))
    try:
        with rclpy.init():
            node = rclpy.create_node(sys.argv[2], namespace="/panel")
            latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL)
            node.create_subscription(Float64MultiArray, "piezo_command",
                                     lambda m: log("command", zero=not np.any(np.asarray(m.data)),
                                                   echo=len(m.layout.dim) > 1), 100)
            node.create_subscription(DiagnosticStatus, "monitor/warning",
                                     lambda m: log("warning", level=int(m.level[0]), message=m.message), latched)
            node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 100)
            log("ready")
            rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
""")

def _have_privileges() -> bool:
    if os.geteuid() != 0 or not shutil.which("ip") or not shutil.which("nsenter"):
        return False
    r = subprocess.run(["ip", "link", "add", "pfprobeA", "type", "veth", "peer", "name", "pfprobeB"],
                       capture_output=True)
    if r.returncode != 0:
        return False
    subprocess.run(["ip", "link", "del", "pfprobeA"], capture_output=True)
    # never on a real network: this namespace must hold nothing but loopback
    links = subprocess.run(["ip", "-o", "link"], capture_output=True, text=True).stdout
    return all(re.search(r"^\d+: (lo|pf[AB])[:@]", line) for line in links.splitlines())


def sh(*cmd: str, netns_pid: int | None = None) -> None:
    full = (["nsenter", "-t", str(netns_pid), "-n"] if netns_pid else []) + list(cmd)
    subprocess.run(full, check=True, capture_output=True, text=True)


@contextmanager
def two_hosts() -> Iterator[int]:
    """Create host B (a child network namespace) and the veth link; yields B's holder PID."""
    holder = subprocess.Popen(["unshare", "-n", "sleep", "3600"])
    try:
        time.sleep(0.2)
        sh("ip", "link", "add", "pfA", "type", "veth", "peer", "name", "pfB")
        sh("ip", "link", "set", "pfB", "netns", str(holder.pid))
        sh("ip", "addr", "add", f"{A_IP}/24", "dev", "pfA")
        sh("ip", "link", "set", "pfA", "up")
        sh("ip", "route", "add", "224.0.0.0/4", "dev", "pfA")
        for cmd in (["ip", "link", "set", "lo", "up"], ["ip", "addr", "add", f"{B_IP}/24", "dev", "pfB"],
                    ["ip", "link", "set", "pfB", "up"], ["ip", "route", "add", "224.0.0.0/4", "dev", "pfB"]):
            sh(*cmd, netns_pid=holder.pid)
        yield holder.pid
    finally:
        subprocess.run(["ip", "link", "del", "pfA"], capture_output=True)  # deletes the pair
        holder.kill()
        holder.wait()


def env_for(peer: str) -> dict[str, str]:
    return dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET", ROS_STATIC_PEERS=peer,
                FASTDDS_BUILTIN_TRANSPORTS="UDPv4", ROS_DOMAIN_ID=os.environ.get("ROS_DOMAIN_ID", "77"),
                OPENBLAS_NUM_THREADS="1", RCUTILS_CONSOLE_OUTPUT_FORMAT="[{severity}] [{time}] [{name}]: {message}")


def start(name: str, log: Path, peer: str, netns_pid: int | None = None, *ros_args: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "panel_flutter_ros.ros.entry", name, "--ros-args", *ros_args]
    if netns_pid:
        cmd = ["nsenter", "-t", str(netns_pid), "-n", *cmd]
    return subprocess.Popen(cmd, cwd=REPO, env=env_for(peer), stdout=log.open("w"), stderr=subprocess.STDOUT)


def log_events(log: Path, pattern: str) -> list[float]:
    """Wall times of the log lines matching ``pattern`` (RCUTILS format with {time} in seconds)."""
    out = []
    for line in log.read_text(errors="replace").splitlines():
        m = re.match(r"\[\w+\] \[(\d+\.\d+)\] \[[^\]]*\]: (.*)", line)
        if m and re.search(pattern, m.group(2)):
            out.append(float(m.group(1)))
    return out


def wait_until(cond, timeout: float, what: str, procs: list[subprocess.Popen], logs: list[Path]) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        dead = [p for p in procs if p.poll() is not None]
        if dead or time.monotonic() > deadline:
            tails = "\n".join(f"--- {p.name}\n{p.read_text(errors='replace')[-1500:]}" for p in logs)
            raise AssertionError(f"{what}: {'a process died' if dead else 'timed out'}\n{tails}")
        time.sleep(0.1)


def stop(procs: list[subprocess.Popen]) -> list[int | None]:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    rcs = []
    for p in procs:
        try:
            rcs.append(p.wait(20))
        except subprocess.TimeoutExpired:
            p.kill()
            rcs.append(p.wait())
    return rcs


@pytest.mark.skipif(not _have_privileges(), reason="needs root in a private network namespace (unshare -n)")
def test_link_cut_between_plant_and_monitor_controller_fails_safe_and_recovers(tmp_path: Path) -> None:
    with two_hosts() as b_pid:
        logs = {k: tmp_path / f"{k}.log" for k in ("plant", "controller", "monitor", "observer_a", "observer_b")}
        events = {h: tmp_path / f"observer_{h}.jsonl" for h in "ab"}
        obs_py = tmp_path / "observer.py"
        obs_py.write_text(OBSERVER)
        # no sensor channels: the link is under test, and they would double the monitor's 2 kHz intake
        plant = start("plant", logs["plant"], B_IP, None, "-p", "lambda:=300.0", "-p", "sensors.layout:=none")
        ctl = start("controller", logs["controller"], A_IP, b_pid, "-p", "predict_boundary:=false")
        # the link is under test, not the estimation: the model estimator alone keeps the monitor light (on a
        # loaded 2-core machine the data estimator's 2 kHz identification can lag, which is STALE too)
        mon = start("monitor", logs["monitor"], A_IP, b_pid, "-p", "data.enabled:=false",
                    "-p", "sensors.enabled:=false")
        obs_a = subprocess.Popen([sys.executable, str(obs_py), str(events["a"]), "observer_a"], cwd=REPO,
                                 env=env_for(B_IP), stdout=logs["observer_a"].open("w"), stderr=subprocess.STDOUT)
        obs_b = subprocess.Popen(["nsenter", "-t", str(b_pid), "-n", sys.executable, str(obs_py), str(events["b"]),
                                  "observer_b"], cwd=REPO, env=env_for(A_IP), stdout=logs["observer_b"].open("w"),
                                 stderr=subprocess.STDOUT)
        procs = [plant, ctl, mon, obs_a, obs_b]
        all_logs = list(logs.values())
        try:
            def obs_events(host: str = "b") -> list[dict]:
                path = events[host]
                return [json.loads(x) for x in path.read_text().splitlines()] if path.exists() else []

            # 1. closed loop across the link: the controller answers the plant's states, the monitor estimates
            wait_until(lambda: any(e["kind"] == "command" and e["echo"] and not e["zero"] for e in obs_events()),
                       HANG_S, "controller answering states over the link", procs, all_logs)
            wait_until(lambda: log_events(logs["monitor"], "model estimator: closed loop")
                       and (w := [e for e in obs_events() if e["kind"] == "warning"]) and w[-1]["level"] != 3,
                       HANG_S, "monitor following the closed loop, not STALE", procs, all_logs)
            time.sleep(2.0)
            # 2. cut the link for 2 s
            t_down = time.time()
            sh("ip", "link", "set", "pfA", "down")
            time.sleep(CUT_S)
            t_up = time.time()
            sh("ip", "link", "set", "pfA", "up")
            def monitor_recovered() -> bool:  # not STALE now, after having been STALE for the cut
                w = [e for e in obs_events() if e["kind"] == "warning" and e["t"] > t_down]
                return bool(w) and w[-1]["level"] != 3 and any(e["level"] == 3 for e in w)

            def plant_recovered() -> bool:  # commands B -> A again
                return (any(t > t_up for t in log_events(logs["plant"], "commands resumed"))
                        or any(e["kind"] == "plant" and e["t"] > t_up + 1.0 and "command stale" not in e["message"]
                               for e in obs_events("a")))

            def controller_recovered() -> bool:  # states A -> B answered again
                return any(e["kind"] == "command" and e["echo"] and not e["zero"] and e["t"] > t_up
                           for e in obs_events())

            wait_until(lambda: plant_recovered() and controller_recovered() and monitor_recovered(), HANG_S,
                       "recovery after the link returned", procs, all_logs)
            time.sleep(2.5)  # two more /diagnostics periods
        finally:
            rcs = stop(procs)
        ev, ev_a = obs_events("b"), obs_events("a")

    # during the cut: each side failed safe and said so
    # (from /diagnostics, not the log: the log throttles repeated warnings to one a second)
    ctl_stale = [e["t"] for e in ev if e["kind"] == "controller" and "state stale" in e["message"]
                 and t_down < e["t"] < t_up + 0.5]
    assert ctl_stale, "controller did not report stale state"
    # without state the controller sends nothing (it can only answer states); the plant falls back to 0 V
    during = [e["t"] for e in ev if e["kind"] == "command" and t_down < e["t"] < t_up]
    assert not [t for t in during if t > t_down + 0.5], "controller kept commanding without state"
    # the plant's cumulative count of periods at 0 V (command older than command_timeout), from its
    # /diagnostics on host A: it grows by most of the 2 s cut (4000 periods of 0.5 ms)
    plant_diag = [e for e in ev_a if e["kind"] == "plant"]
    before = max((e["stale_periods"] for e in plant_diag if e["t"] <= t_down), default=0)
    after = min((e["stale_periods"] for e in plant_diag if e["t"] >= t_up + 1.2), default=0)
    assert after - before >= 0.5 * CUT_S / 5e-4, ("plant did not zero the command during the cut", before, after)
    plant_stale = [e["t"] for e in plant_diag if t_down < e["t"] < t_up and "command stale" in e["message"]]
    # STALE during the cut (no state). On a loaded machine the monitor may first work off a backlog (it is
    # then STALE because its processing lags) and notice the silence up to that backlog later.
    warnings = [e for e in ev if e["kind"] == "warning"]
    stale_warn = [e for e in warnings if e["level"] == 3 and t_down < e["t"] <= t_up + 1.0]
    in_effect = [e for e in warnings if e["t"] <= t_up]
    if in_effect and in_effect[-1]["level"] == 3:
        stale_warn.insert(0, in_effect[-1])
    assert stale_warn, ("monitor did not report STALE", warnings)
    # after: all recovered by themselves
    assert any(e["kind"] == "command" and e["echo"] and not e["zero"] and e["t"] > t_up for e in ev)
    after_cut = [e for e in ev if e["kind"] == "warning" and e["t"] > t_down]
    assert after_cut and after_cut[-1]["level"] != 3, "monitor stayed STALE"
    last_stale = max(e["t"] for e in after_cut if e["level"] == 3)
    back = min(e["t"] for e in after_cut if e["level"] != 3 and e["t"] > last_stale)
    assert rcs == [0, 0, 0, 0, 0], (rcs, [p.read_text()[-800:] for p in all_logs])
    resumed = [t for t in log_events(logs["plant"], "commands resumed") if t > t_up]
    rec = {
        "plant commands resumed": (min(resumed) - t_up) if resumed else float("nan"),
        "controller answering again": min(e["t"] for e in ev if e["kind"] == "command" and e["echo"]
                                          and not e["zero"] and e["t"] > t_up) - t_up,
        # negative: a starved monitor took states queued before the cut and left STALE before the link returned
        "monitor out of STALE": back - t_up,
        "controller silent after cut": (max(during) if during else t_down) - t_down,
        "controller reports stale state after cut": min(ctl_stale) - t_down,
        "plant reports command stale after cut": (min(plant_stale) - t_down) if plant_stale else float("nan"),
        "plant periods at 0 V during the cut": float(after - before),
        "monitor STALE after cut": min(e["t"] for e in stale_warn) - t_down,  # negative: it already was
    }
    print("\ntwo hosts, link cut for 2 s:", ", ".join(f"{k} {v:.3f}" for k, v in rec.items()))
