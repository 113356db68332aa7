"""Fault catalogue at the ROS level (issue 11; the ROS-free items are in test_faults_core.py).

Each test reproduces an attack or fault an adversarial user tried, over real DDS on loopback (run
inside ``unshare -n``), and checks the suite's answer. Where the code at commit 702068a failed,
the docstring says how. Deterministic where the physics allows: the plant runs without turbulence
where a test needs to see that nothing moved it (its state stays exactly zero unless a command is
applied). Waits are generous deadlines for events, never timing assertions.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from rcl_interfaces.msg import Log, ParameterType, ParameterValue
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.srv import SetParameters
from rclpy.node import Node
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import SetBool, Trigger
from test_controller_node import LABELS, MODEL, answers, small_state, state_msg
from test_plant_node import REPO, Probe, Spinner, make_command, ros, wait_for

from panel_flutter_ros.interfaces.flight import FlightSample
from panel_flutter_ros.interfaces.levels import Level
from panel_flutter_ros.interfaces.state import stamp_to_ns
from panel_flutter_ros.ros.controller import ControllerNode
from panel_flutter_ros.ros.messages import flight_msg
from panel_flutter_ros.ros.monitor import MonitorNode
from panel_flutter_ros.ros.plant import PlantNode
from panel_flutter_ros.ros.qos import COMMAND_QOS, LATCHED_QOS, STATE_QOS
from panel_flutter_ros.ros.recorder import Recorder

T = 500_000  # state period [ns]
QUIET = {"turbulence_intensity": 0.0, "lambda": 300.0}  # nothing moves the panel but a command
HANG_S = 120.0


class Peer(Node):
    """Another node on the domain (``name`` chooses who it pretends to be)."""

    def __init__(self, ctx, ns: str, name: str):
        super().__init__(name, namespace=ns, context=ctx)
        self.cmd = self.create_publisher(Float64MultiArray, "piezo_command", COMMAND_QOS)
        self.state = self.create_publisher(JointState, "state", STATE_QOS)
        self.logs: list[Log] = []
        self.create_subscription(Log, "/rosout", self.logs.append, QoSProfile(depth=1000))

    def logged(self, words: str) -> bool:
        return any(words in m.msg for m in list(self.logs))


def latest(probe: Probe) -> int:
    """The stamp of the newest state the probe received (a valid command must answer a published state)."""
    return stamp_to_ns(probe.states[-1].header.stamp)


def _set(peer: Node, service: str, **values) -> list:
    """``ros2 param set`` from a peer: SetParameters on another node's service."""
    def pv(v):
        if isinstance(v, bool):
            return ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=v)
        if isinstance(v, float):
            return ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=v)
        if isinstance(v, int):
            return ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=v)
        return ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=v)

    req = SetParameters.Request(parameters=[ParameterMsg(name=k, value=pv(v)) for k, v in values.items()])
    return Probe.call(peer, SetParameters, service, req).results


def _call(peer: Node, srv_type, service: str, request):
    return Probe.call(peer, srv_type, service, request)


# ----------------------------------------------------------------------------------- authority
def test_forged_commands_from_another_node_are_ignored_and_reported() -> None:
    """702068a applied ``piezo_command`` from any peer: a node named ``intruder`` publishing 200 V
    moved the panel. Now the plant applies commands only from ``command_source`` (the publisher of
    each message is checked), reports the others (ERROR, count, publisher name) and the state stays
    exactly zero; the same command from the configured controller is applied."""
    ns = "/t_f_forged"
    with ros() as ctx:
        probe = Probe(ctx, ns)
        intruder = Peer(ctx, ns, "intruder")
        plant = PlantNode(namespace=ns, context=ctx, parameter_overrides=QUIET)
        sp = Spinner(ctx, probe, intruder, plant)
        try:
            wait_for(lambda: intruder.cmd.get_subscription_count() >= 1 and len(probe.states) > 20, 30, "plant up")
            for _ in range(200):  # valid answers to published states: only the sender is wrong
                intruder.cmd.publish(make_command(np.full(16, 200.0), latest(probe)))
                time.sleep(0.002)
            wait_for(lambda: plant.command_gate.rejected[f"{ns}/intruder"] >= 100, 20, "forged commands rejected")
            time.sleep(0.2)
            assert plant.sim.commands.stats.received == 0
            assert not np.any(plant.state), "a forged command moved the panel"
            wait_for(lambda: any("intruder" in d[3].get("commands_wrong_source_by_publisher", "")
                                 and int(d[3].get("commands_wrong_source", "0")) >= 100
                                 for d in probe.diag_of("plant")), 10, "forgery reported on /diagnostics")
            assert any(d[1] == Level.ERROR and "command_wrong_source" in d[2] for d in probe.diag_of("plant"))
            # the configured controller (a node of that name) is obeyed
            ctl = Peer(ctx, ns, "controller")
            sp.add(ctl)
            wait_for(lambda: ctl.cmd.get_subscription_count() >= 1, 10, "controller publisher matched")
            # answers to the newest published state, as a controller sends them (under load the probe's newest
            # state can be older than the plant remembers, and one answer can miss its slot)
            deadline = time.monotonic() + 30
            while not np.any(plant.state):
                assert time.monotonic() < deadline, "the controller's command was never applied"
                ctl.cmd.publish(make_command(np.full(16, 200.0), plant.sim.t_ns + plant.stamp_offset_ns))
                time.sleep(0.05)
        finally:
            sp.close()


def test_topic_attribution_on_the_events_executor_refuses_a_topic_with_a_forger() -> None:
    """On rclpy's EventsExecutor (the monitor's: no message info) a checked topic is accepted only while
    every publisher on it is an allowed node: the allowed node's messages flow; a forger on the topic
    stops the whole topic (counted under its name), and it flows again once the forger has gone."""
    from std_msgs.msg import String

    from panel_flutter_ros.ros.authority import SourceGate, set_attribution, subscribe_checked
    from panel_flutter_ros.ros.runtime import make_executor

    ns = "/t_topic_gate"
    got: list[str] = []
    with ros() as ctx:
        set_attribution("topic")
        try:
            rx = Node("receiver", namespace=ns, context=ctx)
            gate = SourceGate(rx, "design", "driver")
            sub = subscribe_checked(rx, String, "design", lambda m, info: got.append(m.data), STATE_QOS, gate)
            assert not getattr(sub, "_panel_flutter_checked", False)  # a one-argument callback
        finally:
            set_attribution("message")
        driver = Node("driver", namespace=ns, context=ctx)
        intruder = Node("intruder", namespace=ns, context=ctx)
        ex = make_executor("events", ctx)
        for n in (rx, driver, intruder):
            ex.add_node(n)
        import threading

        stop = threading.Event()

        def spin() -> None:
            while not stop.is_set() and ctx.ok():
                ex.spin_once(timeout_sec=0.05)

        th = threading.Thread(target=spin, daemon=True)
        th.start()
        try:
            pub = driver.create_publisher(String, "design", STATE_QOS)
            wait_for(lambda: rx.count_publishers(f"{ns}/design") == 1 and pub.get_subscription_count() == 1, 20,
                     "matched")
            pub.publish(String(data="from the driver"))
            wait_for(lambda: "from the driver" in got, 20, "the allowed node's message delivered")
            forged = intruder.create_publisher(String, "design", STATE_QOS)
            wait_for(lambda: forged.get_subscription_count() == 1, 20, "intruder matched")
            forged.publish(String(data="forged"))
            pub.publish(String(data="while the intruder is there"))
            wait_for(lambda: gate.rejected[f"{ns}/intruder"] >= 2, 20, "the topic refused while the intruder is on it")
            assert "forged" not in got and "while the intruder is there" not in got
            intruder.destroy_publisher(forged)
            wait_for(lambda: rx.count_publishers(f"{ns}/design") == 1, 20, "intruder gone")
            pub.publish(String(data="after"))
            wait_for(lambda: "after" in got, 20, "the topic flows again")
            assert "forged" not in got
        finally:
            stop.set()
            th.join(5)
            ex.shutdown()
            for n in (rx, driver, intruder):
                n.destroy_node()


def test_forged_future_echo_stamp_does_not_stay_applied() -> None:
    """702068a aged a command by the stamp it echoed: one ``data=[200]*16`` with
    ``state_stamp_ns=9223372036854775807`` stayed applied forever. Now an echo of a state the plant
    never published is rejected (reported), and any command expires ``command_timeout`` after it
    was *received*: 0 V and ``command_stale``."""
    ns = "/t_f_echo"
    with ros() as ctx:
        probe = Probe(ctx, ns)
        plant = PlantNode(namespace=ns, context=ctx, parameter_overrides={**QUIET, "command_source": "probe"})
        sp = Spinner(ctx, probe, plant)
        try:
            wait_for(lambda: probe.cmd_pub.get_subscription_count() >= 1 and len(probe.states) > 20, 30, "plant up")
            probe.cmd_pub.publish(make_command(np.full(16, 200.0), 9223372036854775807))
            wait_for(lambda: plant.sim.commands.stats.rejected >= 1, 10, "future echo rejected")
            assert "from the future" in plant.diag._last_reason["bad_command"]
            time.sleep(0.3)
            assert not np.any(plant.state) and plant.sim.commands.stats.received == 0
            # a valid command acts, then expires by receive time
            probe.cmd_pub.publish(make_command(np.full(16, 20.0), latest(probe)))
            wait_for(lambda: plant.sim.commands.stats.received == 1, 10, "valid command")
            wait_for(lambda: plant.diag.count("command_stale") >= 1 and plant.sim.commands.stale, 10,
                     "command expired after command_timeout")
            assert plant.sim.commands.stats.stale_periods > 0
        finally:
            sp.close()


def test_parameter_tampering_by_a_peer_is_rejected_and_callers_are_logged() -> None:
    """702068a let any peer set ``command_timeout = 1e9``, ``divergence_limit = 1e9``, ``lambda = 1e5``
    (plant), ``state_timeout = 1e9`` (controller), ``error_angle = 0``, damping -1,
    ``coalescence_separation = 0``, margins 0 (monitor) through the parameter services. Now those are
    read-only (rejected, values unchanged), lambda is bounded by the read-only lambda_max, and every
    call of a parameter service or of ``reset``/``impulse``/``enable`` is logged with the caller."""
    ns = "/t_f_tamper"
    with ros() as ctx:
        peer = Peer(ctx, ns, "peer")
        # a tenth of real time: four nodes share one executor here, and only their parameter services matter
        plant = PlantNode(namespace=ns, context=ctx, parameter_overrides={**QUIET, "real_time_factor": 0.1})
        ctl = ControllerNode(namespace=ns, context=ctx, parameter_overrides={"predict_boundary": False})
        mon = MonitorNode(namespace=ns, context=ctx)
        sp = Spinner(ctx, peer, plant, ctl, mon)
        try:
            attacks = {
                "plant": dict(command_timeout=1e9, divergence_limit=1e9, lambda_max=1e9, publish_rate=100.0,
                              command_source="*"),
                "controller": dict(state_timeout=1e9, v_max=1.0, actuators="end", state_source="*"),
                "monitor": dict(error_angle=0.0, warn_angle=0.0, warn_damping=-1.0, error_damping=-1.0,
                                coalescence_separation=0.0, warn_margin=0.0, error_margin=0.0,
                                **{"model.enabled": False, "model.update_rate": 0.1}, stale_timeout=1e9),
            }
            nodes = {"plant": plant, "controller": ctl, "monitor": mon}
            for node, values in attacks.items():
                before = {k: nodes[node].get_parameter(k).value for k in values}
                results = _set(peer, f"{ns}/{node}/set_parameters", **values)
                for (k, _), r in zip(values.items(), results, strict=True):
                    assert not r.successful and "read-only" in r.reason, (node, k, r.reason)
                assert {k: nodes[node].get_parameter(k).value for k in values} == before
            r = _set(peer, f"{ns}/plant/set_parameters", **{"lambda": 1e5})[0]
            assert not r.successful and "lambda_max" in r.reason
            r = _set(peer, f"{ns}/plant/set_parameters", **{"lambda": -1e9})[0]
            assert not r.successful
            # operational services stay available, and who called them is logged
            assert _call(peer, Trigger, f"{ns}/plant/reset", Trigger.Request()).success
            assert _call(peer, SetBool, f"{ns}/controller/enable", SetBool.Request(data=False)).success
            for words in (f"{ns}/plant/reset called by {ns}/peer", f"{ns}/controller/enable called by {ns}/peer",
                          f"{ns}/plant/set_parameters called by {ns}/peer",
                          f"{ns}/monitor/set_parameters called by {ns}/peer"):
                wait_for(lambda w=words: peer.logged(w), 30, f"log line {words!r}")
        finally:
            sp.close()


def test_floods_of_forged_and_malformed_commands_do_not_stall_the_plant() -> None:
    """A flood of forged commands (another node) and of malformed ones (from the configured source:
    NaN, wrong length) is rejected and counted, the plant keeps stepping and publishing, and nothing
    reaches the panel."""
    ns = "/t_f_flood"
    with ros() as ctx:
        probe = Probe(ctx, ns)
        intruder = Peer(ctx, ns, "intruder")
        ctl = Peer(ctx, ns, "controller")
        plant = PlantNode(namespace=ns, context=ctx, parameter_overrides=QUIET)
        sp = Spinner(ctx, probe, intruder, ctl, plant)
        try:
            wait_for(lambda: ctl.cmd.get_subscription_count() >= 1 and intruder.cmd.get_subscription_count() >= 1
                     and len(probe.states) > 20, 30, "plant up")
            n0 = len(probe.states)
            echo = latest(probe)
            forged, nan, short = make_command(np.full(16, 200.0), echo), _raw_command(np.full(16, np.nan)), \
                make_command(np.ones(3), echo)
            for i in range(3000):  # in bursts: a reliable writer keeps its last 500 (a flood overwrites the rest)
                intruder.cmd.publish(forged)
                ctl.cmd.publish(nan if i % 2 else short)
                if i % 100 == 99:
                    time.sleep(0.01)
            wait_for(lambda: plant.command_gate.rejected_total >= 50 and plant.sim.commands.stats.rejected >= 50, 30,
                     f"flood rejected and counted ({plant.command_gate.rejected_total} forged, "
                     f"{plant.sim.commands.stats.rejected} malformed)")
            t0 = plant.t_ns
            wait_for(lambda: plant.t_ns > t0 + 100 * T and len(probe.states) > n0 + 100, 30,
                     "plant still stepping and publishing after the flood")
            assert plant.sim.commands.stats.received == 0 and not np.any(plant.state)
            assert all(np.isfinite(np.asarray(m.position)).all() for m in list(probe.states))
        finally:
            sp.close()


def test_huge_states_give_no_nan_command_and_are_reported() -> None:
    """702068a answered states of +-1e308 (finite) with NaN commands (341 of 342: the gain product
    overflowed and ``np.clip`` passed NaN). Now such states are beyond the physical bounds: rejected
    and reported (``range``), never answered; every command published is finite (the watchdog's
    0 V); a normal state afterwards is answered again."""
    ns = "/t_f_huge"
    with ros() as ctx:
        probe = Probe(ctx, ns)
        ctl = ControllerNode(namespace=ns, context=ctx, parameter_overrides={"predict_boundary": False,
                                                                             "state_source": "probe"})
        sp = Spinner(ctx, probe, ctl)
        try:
            wait_for(lambda: probe.state_pub.get_subscription_count() >= 1 and probe.designs, 30, "controller up")
            rng = np.random.default_rng(5)
            stamps = []
            for k in range(1, 343):
                x = rng.choice([1e308, -1e308, 1e30], size=2 * MODEL.n_dof) * rng.integers(0, 2, 2 * MODEL.n_dof)
                x[0] = 1e308
                probe.state_pub.publish(state_msg(k * T, x))
                stamps.append(k * T)
                time.sleep(0.002)  # the controller keeps only the newest state (depth 1): let it see most
            wait_for(lambda: ctl.reader.rejected_by_kind.get("range", 0) >= 20, 20, "huge states rejected")
            assert not set(stamps) & set(answers(probe)), "a huge state was answered"
            good = 400 * T
            probe.state_pub.publish(state_msg(good, small_state(1)))
            wait_for(lambda: good in answers(probe), 10, "normal state answered")
            assert all(np.isfinite(np.asarray(c.data)).all() for c in list(probe.commands))
            assert ctl.diag.count("bad_state_range") >= 1
            assert "beyond the physical bound" in ctl.diag._last_reason["bad_state_range"]
        finally:
            sp.close()


def test_out_of_range_flight_condition_and_states_do_not_flip_the_monitor() -> None:
    """702068a accepted any finite lambda: -1e9 or 1e300 among good samples made the warning flap
    ERROR <-> OK ("lambda -1000000000.0 = -183333766.0 %"). Now q < 0, non-finite q and q above that
    of lambda_max are rejected and reported (not used), as are states beyond the physical bounds; the
    warning follows the good samples only, and the plant rejects such lambdas as parameters."""
    ns = "/panel"
    with ros() as ctx:
        probe = Peer(ctx, ns, "plant")  # the monitor's configured source
        from diagnostic_msgs.msg import DiagnosticStatus
        from sensor_msgs.msg import FluidPressure

        flights = probe.create_publisher(FluidPressure, "dynamic_pressure", STATE_QOS)
        warnings: list = []
        probe.create_subscription(DiagnosticStatus, "monitor/warning", warnings.append, LATCHED_QOS)
        mon = MonitorNode(context=ctx, parameter_overrides={"stale_timeout": 600.0, "data.enabled": False})
        sp = Spinner(ctx, probe, mon)
        try:
            wait_for(lambda: probe.state.get_subscription_count() >= 1 and flights.get_subscription_count() >= 1,
                     30, "monitor up")
            good = MODEL.flight(250.0).q
            bad = [MODEL.flight(1e300).q, -abs(MODEL.flight(1e9).q), float("nan"), MODEL.flight(1e5).q]
            zero = np.zeros(2 * MODEL.n_dof)
            from panel_flutter_ros.ros.messages import StateMessage

            sm = StateMessage(LABELS)
            for k in range(2000):
                t = k * T
                if k % 20 == 0:
                    q = good if k % 40 == 0 else bad[(k // 40) % len(bad)]
                    flights.publish(flight_msg(FlightSample(t, good)) if q == good else _raw_flight(t, q))
                x = zero if k % 250 else np.full(2 * MODEL.n_dof, 1e30)
                probe.state.publish(sm.fill(t, x[:MODEL.n_dof], x[MODEL.n_dof:]))
                if k % 200 == 0:
                    time.sleep(0.05)
            wait_for(lambda: mon._diag.count("bad_flight_condition") >= 20, 30, "bad flight conditions rejected")
            wait_for(lambda: mon.last_estimate("model") is not None and mon.pipeline.processed > 1500, 30,
                     "estimates on the good samples")
            assert mon.last_estimate("model").lam == pytest.approx(250.0)
            assert mon._reader.rejected_by_kind.get("range", 0) >= 5
            levels = [lvl for _, lvl, _ in mon.level_changes]
            assert Level.ERROR not in levels and len(levels) <= 1, mon.level_changes  # no flapping
            assert all(int(w.level[0]) != Level.ERROR for w in warnings)
        finally:
            sp.close()


def _raw_command(values: np.ndarray) -> Float64MultiArray:
    """A piezo_command with any values (the suite's builder refuses non-finite ones, a forger does not)."""
    return Float64MultiArray(data=[float(v) for v in values])


def _raw_flight(t_ns: int, q: float):
    """A FluidPressure with any value (the message builder refuses non-finite ones, a forger does not)."""
    from sensor_msgs.msg import FluidPressure

    from panel_flutter_ros.ros.messages import ns_to_stamp

    m = FluidPressure(fluid_pressure=float(q))
    ns_to_stamp(t_ns, m.header.stamp)
    return m


# ----------------------------------------------------------------------------------- loss, restart
def test_missing_states_are_counted_by_the_recorder_and_the_monitor(tmp_path: Path) -> None:
    """702068a lost 735 of 41 023 states (1.8 %) under load without a word. Now the recorder and the
    monitor count missing states exactly from the fixed-period stamps (lock-step duplicates and a
    restart are not losses), report them on /diagnostics, and the recorder writes the count into
    the bag's metadata.yaml custom_data and its closing line."""
    ns = "/panel"
    with ros() as ctx:
        src = Peer(ctx, ns, "plant")
        rec = Recorder(context=ctx, output_dir=str(tmp_path), bag_name="loss", topics=["state"])
        mon = MonitorNode(context=ctx, parameter_overrides={"stale_timeout": 600.0})
        sp = Spinner(ctx, src, rec, mon)
        try:
            wait_for(lambda: src.state.get_subscription_count() >= 2, 30, "recorder and monitor subscribed")
            from panel_flutter_ros.ros.messages import StateMessage

            sm = StateMessage(LABELS)
            zero = np.zeros(MODEL.n_dof)
            lost = {17, 18, 19, 400, 999}
            stamps = [k * T for k in range(1200) if k not in lost]
            stamps[50:50] = [stamps[49]] * 3  # lock-step re-sends
            stamps += [k * T for k in range(300) if k != 100]  # a restarted plant; one more missing
            for i, t in enumerate(stamps):
                src.state.publish(sm.fill(t, zero, zero))
                if i % 100 == 0:
                    time.sleep(0.02)
            wait_for(lambda: rec.losses.get(f"{ns}/state") is not None
                     and rec.losses[f"{ns}/state"].received >= 1200 - 5 + 300 - 1, 30, "recorder got everything")
            # the monitor's reader rejects the first 19 stamps after the jump back before it resynchronizes
            wait_for(lambda: mon.pipeline.losses.received >= 1200 - 5 + 300 - 1 - 19, 30, "monitor got everything")
            assert rec.losses[f"{ns}/state"].missing == 6 and rec.losses[f"{ns}/state"].restarts == 1
            assert mon.pipeline.losses.missing == 6
            wait_for(lambda: rec.diag.count("state_loss") >= 1 and mon._diag.count("state_loss") >= 1, 10,
                     "loss reported on /diagnostics")
            path = rec.close()
        finally:
            sp.close()
    meta = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]["custom_data"]
    assert "missing=6" in meta[f"panel_flutter_ros.loss.{ns}/state"]
    assert "duplicates=3" in meta[f"panel_flutter_ros.loss.{ns}/state"]


def test_restarted_monitor_publishes_nothing_before_its_first_estimate() -> None:
    """702068a: a restarted monitor published OK ("monitor started: no estimate yet") on the latched
    warning topic before it had any estimate, replacing the latched WARN. Now the new monitor
    publishes nothing there until its first estimate (a late joiner gets no message)."""
    ns = "/panel"
    with ros() as ctx:
        from diagnostic_msgs.msg import DiagnosticStatus

        src = Peer(ctx, ns, "plant")
        mon = MonitorNode(context=ctx, parameter_overrides={"stale_timeout": 600.0, "data.enabled": False})
        sp = Spinner(ctx, src, mon)
        try:
            from sensor_msgs.msg import FluidPressure

            from panel_flutter_ros.ros.messages import StateMessage

            fl = src.create_publisher(FluidPressure, "dynamic_pressure", STATE_QOS)
            wait_for(lambda: src.state.get_subscription_count() >= 1 and fl.get_subscription_count() >= 1, 30, "up")
            sm, zero = StateMessage(LABELS), np.zeros(MODEL.n_dof)
            fl.publish(flight_msg(FlightSample(0, MODEL.flight(450.0).q)))  # angle ~21 deg: WARN
            for k in range(200):
                src.state.publish(sm.fill(k * T, zero, zero))
            wait_for(lambda: mon.level is Level.WARN, 30, "first monitor at WARN")
            sp.nodes.remove(mon)
            sp.ex.remove_node(mon)
            mon.destroy_node()
            mon2 = MonitorNode(context=ctx, parameter_overrides={"stale_timeout": 600.0, "data.enabled": False})
            sp.add(mon2)
            late = Node("late_joiner", namespace=ns, context=ctx)
            got: list = []
            late.create_subscription(DiagnosticStatus, "monitor/warning", got.append, LATCHED_QOS)
            sp.add(late)
            wait_for(lambda: late.count_publishers(f"{ns}/monitor/warning") >= 1, 20, "new monitor's publisher")
            time.sleep(2.0)
            assert got == [], f"the restarted monitor published {got[0].message!r} before any estimate"
            fl.publish(flight_msg(FlightSample(200 * T, MODEL.flight(450.0).q)))
            for k in range(200, 400):
                src.state.publish(sm.fill(k * T, zero, zero))
            wait_for(lambda: got, 30, "first estimate published")
            assert int(got[0].level[0]) == Level.WARN
        finally:
            sp.close()


# ----------------------------------------------------------------------------------- processes
def _start(args: list[str], **kw) -> subprocess.Popen:
    env = dict(os.environ, PYTHONUNBUFFERED="1", OPENBLAS_NUM_THREADS="1")
    return subprocess.Popen([sys.executable, "-m", "panel_flutter_ros.ros.entry", *args], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, **kw)


def _signal_and_wait(proc: subprocess.Popen, sig: signal.Signals, *, after_line: str | None = None,
                     after_s: float = 0.0) -> str:
    """Send ``sig`` once ``after_line`` was printed (or after ``after_s``); the whole output once it exited."""
    head: list[str] = []
    try:
        if after_line is not None:
            head = _wait_line(proc, after_line)
        else:
            time.sleep(after_s)
        proc.send_signal(sig)
        out, _ = proc.communicate(timeout=HANG_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return "".join(head) + out


def _wait_line(proc: subprocess.Popen, words: str, timeout: float = HANG_S) -> list[str]:
    lines: list[str] = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        if words in line:
            return lines
    raise AssertionError(f"no {words!r} (rc {proc.poll()}):\n{''.join(lines)[-3000:]}")


@pytest.mark.parametrize("node, sig, ready", [
    ("monitor", signal.SIGINT, "monitor on"),
    ("controller", signal.SIGTERM, "LQR on"),
])
def test_signal_during_start_up_exits_0_without_traceback(node: str, sig: signal.Signals, ready: str) -> None:
    """702068a: ``controller`` and ``monitor`` ignored SIGINT at start-up (minutes on a fine mesh), and a
    Ctrl-C while importing ended in a KeyboardInterrupt traceback with exit code -2. Now a signal
    during the model building / design ends the process at once: exit 0, no traceback, the node never
    reports ready. (Every node and stage: test_faults.py -m slow and the README's measurements.)"""
    proc = _start([node, "--ros-args", "-p", "mesh:=12x12", "-p", "predict_boundary:=false"]
                  if node == "controller" else [node, "--ros-args", "-p", "mesh:=12x12"])
    text = _signal_and_wait(proc, sig, after_line="starting: building the model")
    assert proc.returncode == 0, text
    assert "Traceback" not in text and ready not in text, text


@pytest.mark.slow
@pytest.mark.parametrize("node", ["plant", "monitor", "controller", "recorder"])
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
@pytest.mark.parametrize("delay", [0.8, 1.5, 3.0])
def test_signal_at_any_start_up_stage_slow(node: str, sig: signal.Signals, delay: float, tmp_path: Path) -> None:
    """Every node, SIGINT and SIGTERM at several moments of the start-up (import, model, design, spin)."""
    extra = ["-p", f"output_dir:={tmp_path}"] if node == "recorder" else ["-p", "mesh:=12x12"]
    proc = _start([node, "--ros-args", *extra])
    out = _signal_and_wait(proc, sig, after_s=delay)
    assert proc.returncode == 0 and "Traceback" not in out, out


def test_launch_style_ctrl_c_to_the_process_group_exits_0() -> None:
    """702068a: under ``ros2 launch``, Ctrl-C (SIGINT to the process group, then launch's own SIGINT to
    each child) made plant, monitor and controller print KeyboardInterrupt tracebacks and exit -2. Now
    the first signal ends each node cleanly and the second is ignored: exit 0, no traceback."""
    procs = [_start(["plant"], process_group=0)]  # a process group of its own, as launch's children share one
    pgid = procs[0].pid
    try:
        procs += [_start([n, "--ros-args", "-p", "predict_boundary:=false"] if n == "controller" else [n],
                         process_group=pgid) for n in ("monitor", "controller")]
        for p, words in zip(procs, ("piezo_command accepted from", "monitor on", "LQR on"), strict=True):
            _wait_line(p, words)
        time.sleep(1.0)  # spinning, exchanging states and commands
        os.killpg(pgid, signal.SIGINT)  # the terminal's Ctrl-C
        time.sleep(0.05)
        for p in procs:
            p.send_signal(signal.SIGINT)  # launch's own SIGINT to each child
        outs = [p.communicate(timeout=HANG_S)[0] for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.communicate()
    for p, out in zip(procs, outs, strict=True):
        assert p.returncode == 0 and "Traceback" not in out, out


def test_sigkill_of_the_controller_zeroes_the_command() -> None:
    """A SIGKILLed controller sends nothing more: the plant applies 0 V once the last command is
    ``command_timeout`` old by *receive* time (702068a kept a command with a forged echo stamp
    applied, also after the controller was SIGKILLed)."""
    ns = "/panel"
    with ros() as ctx:
        plant = PlantNode(namespace=ns, context=ctx, parameter_overrides={"lambda": 300.0})
        sp = Spinner(ctx, plant)
        proc = _start(["controller", "--ros-args", "-p", "predict_boundary:=false"])
        try:
            wait_for(lambda: plant.sim.commands.stats.received > 50 and not plant.sim.commands.stale, HANG_S,
                     "closed loop with the controller process")
            proc.kill()
            proc.communicate()
            wait_for(lambda: plant.sim.commands.stale and plant.diag.count("command_stale") >= 1, 20,
                     "plant fell back to 0 V")
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
            sp.close()


# ----------------------------------------------------------------------------------- SROS2
def _ros2() -> str | None:
    exe = Path(sys.executable).with_name("ros2")
    return str(exe) if exe.exists() else None


def test_sros2_policy_is_valid_and_generates_artifacts(tmp_path: Path) -> None:
    """config/sros2/policy.xml validates against the policy schema shipped in sros2, and
    ``ros2 security`` creates a keystore and signed permissions for every enclave from it."""
    os.environ.setdefault("AMENT_PREFIX_PATH", str(Path(sys.executable).parents[1]))  # sros2 finds its share/
    sros2 = pytest.importorskip("sros2.policy", reason="sros2 not installed (../../shared/ros2-tools/install.sh)")
    policy = REPO / "config" / "sros2" / "policy.xml"
    tree = sros2.load_policy(policy)  # XInclude + XMLSchema(policy.xsd).assertValid
    enclaves = [e.get("path") for e in tree.find("enclaves")]
    names = ("plant", "controller", "plant_controller", "monitor", "recorder", "operator")
    assert enclaves == [f"/panel_flutter_ros/{n}" for n in names]
    # (enclave, node) -> topics the node may publish; plant_controller: both nodes in one process
    publishers = {(e.get("path").rsplit("/", 1)[1], prof.get("node")):
                  [t.text for t in prof.iter("topic") if t.getparent().get("publish") == "ALLOW"]
                  for e in tree.iter("enclave") for prof in e.iter("profile")}
    assert [k for k, topics in publishers.items() if "piezo_command" in topics] == [
        ("controller", "controller"), ("plant_controller", "controller")]
    assert [k for k, topics in publishers.items() if "state" in topics] == [("plant", "plant"),
                                                                            ("plant_controller", "plant")]
    assert all("sensors" in publishers[k] and "applied_command" in publishers[k] for k in
               (("plant", "plant"), ("plant_controller", "plant")))
    ros2 = _ros2()
    if ros2 is None:
        pytest.skip("ros2 CLI not installed")
    env = dict(os.environ, AMENT_PREFIX_PATH=str(Path(sys.executable).parents[1]))
    ks = tmp_path / "keystore"
    subprocess.run([ros2, "security", "create_keystore", str(ks)], check=True, env=env, capture_output=True)
    r = subprocess.run([ros2, "security", "generate_artifacts", "-k", str(ks), "-p", str(policy)], env=env,
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    for n in names:
        d = ks / "enclaves" / "panel_flutter_ros" / n
        assert (d / "permissions.p7s").stat().st_size > 0 and (d / "cert.pem").exists() and (d / "key.pem").exists()
    perms = (ks / "enclaves" / "panel_flutter_ros" / "plant" / "permissions.xml").read_text()
    assert "rt/panel/state" in perms and "rt/panel/piezo_command" in perms


def test_suite_starts_with_security_off_and_enclave_arguments(tmp_path: Path) -> None:
    """With a keystore configured but ``ROS_SECURITY_ENABLE=false`` (the default; these wheels have no
    DDS-Security), nodes started with their ``--enclave`` run and talk as before."""
    ns = "/panel"
    env_extra = {"ROS_SECURITY_KEYSTORE": str(tmp_path / "keystore"), "ROS_SECURITY_ENABLE": "false"}
    old = {k: os.environ.get(k) for k in env_extra}
    os.environ.update(env_extra)
    try:
        proc = _start(["controller", "--ros-args", "--enclave", "/panel_flutter_ros/controller",
                       "-p", "predict_boundary:=false"])
        with ros() as ctx:
            plant = PlantNode(namespace=ns, context=ctx, parameter_overrides={"lambda": 300.0})
            sp = Spinner(ctx, plant)
            try:
                wait_for(lambda: plant.sim.commands.stats.received > 20, HANG_S, "commands from the enclave'd "
                         "controller process")
            finally:
                sp.close()
                proc.send_signal(signal.SIGINT)
                out, _ = proc.communicate(timeout=60)
        assert proc.returncode == 0 and "Traceback" not in out, out
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
