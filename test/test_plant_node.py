"""The ``plant`` node over real DDS (loopback only): rate, DOF names and SI values, lock-step
closed loop versus an offline simulation, bad and stale commands, divergence guard, runtime
parameters (accepted and rejected with reasons), namespace remap and SIGINT/SIGTERM shutdown."""

from __future__ import annotations

import os

# DDS must stay on loopback; the per-run domain (conftest) keeps this run apart from others.
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", "57")

import json
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import Float64, Float64MultiArray, String
from std_srvs.srv import Trigger

from panel_flutter_ros.analysis.statespace import discretize, state_matrices
from panel_flutter_ros.interfaces.command import PiezoCommand
from panel_flutter_ros.interfaces.state import stamp_to_ns
from panel_flutter_ros.interfaces.topics import split_status_name
from panel_flutter_ros.ros.controller import ControllerNode
from panel_flutter_ros.ros.messages import command_msg
from panel_flutter_ros.ros.plant import PlantNode
from panel_flutter_ros.ros.qos import COMMAND_QOS, DIAG_QOS, LATCHED_QOS, STATE_QOS
from panel_flutter_ros.sim.turbulence import Turbulence

REPO = Path(__file__).resolve().parents[1]


def make_command(u: np.ndarray, stamp_ns: int | None = None) -> Float64MultiArray:
    return command_msg(PiezoCommand(np.asarray(u, float), stamp_ns))


# ----------------------------------------------------------------------------------- helpers
def wait_for(cond: Callable[[], bool], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.005)


@contextmanager
def ros() -> Iterator[Context]:
    ctx = Context()
    rclpy.init(context=ctx)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)


class Spinner:
    """Spins nodes in a background executor; ``close`` destroys them and joins the thread."""

    def __init__(self, ctx: Context, *nodes: Node):
        self.ex = SingleThreadedExecutor(context=ctx)
        self.nodes = list(nodes)
        for n in nodes:
            self.ex.add_node(n)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        try:
            self.ex.spin()
        except Exception:  # context shut down
            pass

    def add(self, node: Node) -> None:
        self.nodes.append(node)
        self.ex.add_node(node)

    def close(self) -> None:
        for n in self.nodes:
            if isinstance(n, PlantNode):
                n.stop()
        self.ex.shutdown(timeout_sec=2.0)
        self.thread.join(timeout=5.0)
        for n in self.nodes:
            n.destroy_node()


class Probe(Node):
    """Records what the suite publishes in a namespace and offers publishers/clients."""

    def __init__(self, ctx: Context, ns: str):
        super().__init__("probe", namespace=ns, context=ctx)
        self.ns = ns
        self.states: list[JointState] = []
        self.commands: list[Float64MultiArray] = []
        self.lambdas: list[float] = []
        self.flights: list[tuple[int, float]] = []
        self.clock: list[int] = []
        self.diag: list = []
        self.designs: list[dict] = []
        deep = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)  # absorb CI scheduling stalls
        self.create_subscription(JointState, "state", self.states.append, deep)
        self.create_subscription(Float64MultiArray, "piezo_command", self.commands.append, COMMAND_QOS)
        self.create_subscription(Float64, "lambda", lambda m: self.lambdas.append(m.data), STATE_QOS)
        self.create_subscription(FluidPressure, "dynamic_pressure",
                                 lambda m: self.flights.append((stamp_to_ns(m.header.stamp), m.fluid_pressure)),
                                 STATE_QOS)
        self.create_subscription(Clock, "/clock", lambda m: self.clock.append(stamp_to_ns(m.clock)), deep)
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, DIAG_QOS)
        self.create_subscription(String, "controller/design", lambda m: self.designs.append(json.loads(m.data)),
                                 LATCHED_QOS)
        self.cmd_pub = self.create_publisher(Float64MultiArray, "piezo_command", COMMAND_QOS)
        self.state_pub = self.create_publisher(JointState, "state", STATE_QOS)

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for s in msg.status:
            node, part = split_status_name(s.name)  # 'panel_flutter_ros: /ns/plant' -> '/ns/plant'
            if node.startswith(self.ns + "/"):
                name = f"{node}: {part}" if part else node
                self.diag.append((name, s.level[0] if isinstance(s.level, bytes) else s.level, s.message,
                                  {kv.key: kv.value for kv in s.values}))

    def diag_of(self, node: str) -> list:
        return [d for d in list(self.diag) if d[0] == f"{self.ns}/{node}"]

    def call(self, srv_type, name: str, request, timeout: float = 10.0):
        cli = self.create_client(srv_type, name)
        assert cli.wait_for_service(timeout_sec=timeout), f"service {name} not available"
        fut = cli.call_async(request)
        wait_for(fut.done, timeout, f"response of {name}")
        self.destroy_client(cli)
        return fut.result()


def unique_states(msgs: list[JointState]) -> list[JointState]:
    """States in stamp order without the re-sent duplicates of lock-step mode."""
    out, seen = [], set()
    for m in msgs:
        t = stamp_to_ns(m.header.stamp)
        if t not in seen:
            seen.add(t)
            out.append(m)
    return out


def xvec(m: JointState) -> np.ndarray:
    return np.concatenate([np.asarray(m.position), np.asarray(m.velocity)])


# ----------------------------------------------------------------------------------- tests
def test_rate_names_units_clock_and_impulse() -> None:
    """Real-time state on simulation-time stamps (time_base sim) with the model's DOF labels; stamps
    exactly 0.5 ms of sim time apart; the stamped flight condition, lambda and /clock published; an
    impulse gives exactly W' = M^-1 f (SI, m/s) on a resting panel. (Achieved wall-clock rates:
    bench/realtime.py, not a test.)"""
    ns = "/t_plant_rate"
    with ros() as ctx:
        probe = Probe(ctx, ns)
        plant = PlantNode(namespace=ns, context=ctx, parameter_overrides={
            "lambda": 0.0, "turbulence_intensity": 0.0, "real_time_factor": 1.0, "time_base": "sim"})
        sp = Spinner(ctx, probe, plant)
        try:
            wait_for(lambda: len(probe.states) > 200, 20, "first states")
            n0 = len(probe.states)
            wait_for(lambda: len(probe.states) > n0 + 1000 and len(probe.clock) > 100, 60, "1000 more states")
            msgs = list(probe.states)
            n1 = len(msgs)
            model = plant.structure.model
            assert msgs[-1].name == model.labels and len(msgs[-1].name) == 64
            assert all(lbl.split(".")[1] in ("w", "wx", "wy", "wxy") for lbl in msgs[-1].name)
            stamps = np.array([stamp_to_ns(m.header.stamp) for m in msgs[n0:n1]])
            assert np.all(np.diff(stamps) == 500_000), "state stamps are not 0.5 ms of sim time apart"
            assert probe.lambdas and all(v == 0.0 for v in probe.lambdas)
            assert probe.flights and all(q == 0.0 for _, q in probe.flights)
            assert all(t % 500_000 == 0 for t, _ in probe.flights)  # stamped on the state grid
            clock = np.array(probe.clock)
            assert len(clock) > 100 and np.all(np.diff(clock) == 10_000_000), "/clock not at 100 Hz of sim time"
            assert np.all(clock % 500_000 == 0)  # /clock carries state instants
            # at rest (no turbulence, no command) the panel stays exactly at zero
            assert all(not np.any(xvec(m)) for m in msgs)

            # impulse: first nonzero state is [0; M^-1 f] exactly
            k0 = len(probe.states)
            res = probe.call(Trigger, "plant/impulse", Trigger.Request())
            assert res.success and "impulse" in res.message
            wait_for(lambda: any(np.any(xvec(m)) for m in probe.states[k0:]), 5, "post-impulse state")
            first = next(m for m in probe.states[k0:] if np.any(xvec(m)))
            f = np.zeros(model.n_dof)
            nodes = model.mesh.nodes
            lo, hi = nodes.min(axis=0), nodes.max(axis=0)
            target = lo + 0.25 * (hi - lo)
            wdofs = np.flatnonzero(model.translation_mask)
            j = wdofs[np.argmin(np.linalg.norm(nodes[model.dof_node[wdofs]] - target, axis=1))]
            f[j] = 0.01  # N s (default impulse_magnitude)
            dv = np.linalg.solve(model.M, f)
            assert np.array_equal(np.asarray(first.position), np.zeros(model.n_dof))
            np.testing.assert_allclose(np.asarray(first.velocity), dv, rtol=1e-12, atol=1e-15)
            assert model.labels[j].endswith(".w")
            # 0.01 N s on one node of a 0.45 kg panel: about 1 m/s locally (m/s, not mm/s or in/s)
            assert 0.3 < np.abs(first.velocity[j]) < 3.0
        finally:
            sp.close()


def test_real_time_stamps_are_ros_time_and_echoes_map_back() -> None:
    """Real time without lock-step (time_base auto -> ros): state, dynamic_pressure and /diagnostics
    stamps are ROS time (uniform 0.5 ms apart, near the wall clock), the frame is the namespace, no
    /clock is published, a command echoing a ROS-time stamp is accepted (mapped back to sim time),
    and a change to a speed that would break the time base is rejected with the reason."""
    ns = "/t_plant_rostime"
    with ros() as ctx:
        probe = Probe(ctx, ns)
        plant = PlantNode(namespace=ns, context=ctx, parameter_overrides={"lambda": 100.0, "command_source": "probe"})
        sp = Spinner(ctx, probe, plant)
        try:
            assert plant.time_base == "ros" and plant.frame_id == "t_plant_rostime"
            wait_for(lambda: len(probe.states) > 400 and probe.flights, 30, "states")
            now = time.time_ns()
            msgs = list(probe.states)
            stamps = np.array([stamp_to_ns(m.header.stamp) for m in msgs])
            assert np.all(np.diff(stamps) == 500_000)
            assert abs(stamps[-1] - now) < 30e9, "state stamps are not ROS (wall) time"
            assert all(m.header.frame_id == "t_plant_rostime" for m in msgs[:5])
            assert all(abs(t - now) < 30e9 and (t - stamps[0]) % 500_000 == 0 for t, _ in probe.flights)
            assert probe.clock == [], "a plant on ROS time must not publish /clock"
            # an answer to a published state, echoing its ROS-time stamp, is accepted
            received = plant.sim.commands.stats.received
            probe.cmd_pub.publish(make_command(np.full(16, 1.0), int(stamps[-1])))
            wait_for(lambda: plant.sim.commands.stats.received > received, 10, "the echoed command accepted")
            assert plant.sim.commands.stats.rejected == 0
            wait_for(lambda: any("time_base" in d[3] for d in probe.diag_of("plant")), 20, "plant diagnostics")
            kv = next(d[3] for d in reversed(probe.diag_of("plant")) if "time_base" in d[3])
            assert kv["time_base"] == "ros" and float(kv["stamp_lag_s"]) < 30.0
            res = plant.set_parameters([Parameter("real_time_factor", value=0.0)])[0]
            assert not res.successful and "time_base is 'ros'" in res.reason
            res = plant.set_parameters([Parameter("lock_step", value=True)])[0]
            assert not res.successful and "lock_step false" in res.reason
        finally:
            sp.close()


def test_configured_rate_and_runtime_parameters() -> None:
    """publish_rate is honoured; a lambda ramp stops at lambda_max; invalid values are rejected
    with a reason (in-process and through the ROS parameter service); read-only panel."""
    ns = "/t_plant_params"
    with ros() as ctx:
        probe = Probe(ctx, ns)
        plant = PlantNode(namespace=ns, context=ctx, parameter_overrides={
            "publish_rate": 500.0, "turbulence_cutoff": 100.0, "real_time_factor": 0.0, "lambda": 100.0,
            "lambda_max": 200.0})
        sp = Spinner(ctx, probe, plant)
        try:
            wait_for(lambda: len(probe.states) > 50, 20, "states")
            stamps = np.array([stamp_to_ns(m.header.stamp) for m in list(probe.states)[-40:]])
            assert np.all(np.diff(stamps) == 2_000_000)

            bad = {
                "lambda": -1.0, "mach": 1.0, "turbulence_cutoff": 600.0, "real_time_factor": float("nan"),
                "turbulence_modes": 0,
            }
            for name, value in bad.items():
                r = plant.set_parameters([Parameter(name, value=value)])[0]
                assert not r.successful, f"{name}={value} was accepted"
                assert r.reason, f"{name}: no reason given"
            # protections, hardware and what the loop design assumes are read-only at run time
            for name, value in {"publish_rate": 1000.0, "dt": 5e-5, "actuators": "end", "divergence_limit": 1e9,
                                "command_timeout": 1e9, "lambda_max": 1e5, "delay_samples": 200,
                                "controller_period_samples": 10,
                                "command_source": "*"}.items():
                r = plant.set_parameters([Parameter(name, value=value)])[0]
                assert not r.successful and "read-only" in r.reason, (name, r.reason)
            r = plant.set_parameters([Parameter("mach", value=1.0)])[0]
            assert "Mach" in r.reason
            r = plant.set_parameters([Parameter("lambda", value=2.0e6)])[0]
            assert "lambda_max" in r.reason
            r = plant.set_parameters([Parameter("lambda", value=300)])[0]  # integer for a double
            assert not r.successful and "type" in r.reason.lower()
            r = plant.set_parameters([Parameter("panel", value="swept_cantilever")])[0]
            assert not r.successful and "read-only" in r.reason
            # through the ROS service, as `ros2 param set` does
            req = SetParameters.Request(parameters=[ParameterMsg(
                name="turbulence_cutoff", value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                                               double_value=900.0))])
            res = probe.call(SetParameters, "plant/set_parameters", req)
            assert not res.results[0].successful and "Nyquist" in res.results[0].reason
            assert plant.get_parameter("turbulence_cutoff").value == 100.0

            # a valid ramp: lambda rises at 2000 / s of sim time and stops at lambda_max
            ok = plant.set_parameters([Parameter("lambda_rate", value=2000.0)])
            assert all(r.successful for r in ok)
            wait_for(lambda: probe.lambdas and probe.lambdas[-1] == 200.0, 20, "lambda ramp to lambda_max")
            assert any(100.0 < v < 200.0 for v in probe.lambdas), "no intermediate ramp values"
            assert max(probe.lambdas) == 200.0
        finally:
            sp.close()


def test_lock_step_closed_loop_reproduces_offline_simulation() -> None:
    """plant (lock-step, as fast as possible, turbulence) + controller over DDS equals the offline
    closed loop x[j+1] = Ad x[j] + Bd [u_k; d_j], u_k = clip(-G x_k), to round-off; after ~/reset
    the run repeats bit for bit."""
    ns = "/t_plant_lockstep"
    lam, seed, intensity = 450.0, 7, 50.0
    K = 300
    with ros() as ctx:
        probe = Probe(ctx, ns)
        ctl = ControllerNode(namespace=ns, context=ctx, parameter_overrides={
            "predict_boundary": False, "modes": 4, "q": 1e6, "lambda_design": 410.0, "delay_samples": 0})
        plant = PlantNode(namespace=ns, context=ctx, start=False, parameter_overrides={
            "lambda": lam, "lock_step": True, "real_time_factor": 0.0, "turbulence_intensity": intensity,
            "delay_samples": 0,
            "turbulence_seed": seed, "lock_step_timeout": 0.2})
        sp = Spinner(ctx, probe, ctl, plant)
        try:
            wait_for(lambda: plant.count_subscribers(f"{ns}/state") >= 2
                     and plant.count_publishers(f"{ns}/piezo_command") >= 2, 20, "discovery")
            wait_for(lambda: probe.designs, 20, "design summary")
            plant.start()
            wait_for(lambda: len(unique_states(probe.states)) > K + 5, 60, f"{K} lock-step states")
            states = unique_states(probe.states)[: K + 1]
            by_stamp = {}
            for c in list(probe.commands):
                for d in c.layout.dim[1:]:
                    by_stamp.setdefault(int(d.label.split("=")[1]), np.asarray(c.data))

            # offline simulation with the same discretization (independent of the plant's code)
            model = plant.structure.model
            E, F_d = plant.structure.layout.E, plant.structure.F_d
            S, B = state_matrices(model, lam, np.hstack([E, F_d]))
            Ad, Bd = discretize(S, B, 1e-4)
            G = np.asarray(probe.designs[-1]["gain"])
            vmax = probe.designs[-1]["v_max"]
            turb = Turbulence(4, 400.0, 1e-4, seed)
            x = np.zeros(2 * model.n_dof)
            X_off, X_rec = [], []
            for k, msg in enumerate(states):
                assert stamp_to_ns(msg.header.stamp) == k * 500_000
                X_off.append(x.copy())
                X_rec.append(xvec(msg))
                u = np.clip(-G @ x, -vmax, vmax)
                t_k = k * 500_000
                if k < K:
                    np.testing.assert_allclose(by_stamp[t_k], u, rtol=1e-9, atol=1e-9 * vmax)
                d = turb.block(5) * intensity
                for j in range(5):
                    x = Ad @ x + Bd @ np.concatenate([u, d[j]])
            X_off, X_rec = np.array(X_off), np.array(X_rec)
            scale = np.abs(X_off).max(axis=0) + 1e-300
            err = np.abs(X_rec - X_off) / scale
            assert np.abs(X_off[:, : model.n_dof][:, model.translation_mask]).max() > 1e-8, "no motion"
            print(f"max relative deviation from the offline simulation: {err.max():.2e}")
            assert err.max() < 1e-9, f"lock-step run differs from offline simulation by {err.max():.2e}"
            # not saturated in this run: the comparison exercises the linear feedback
            assert ctl.law.saturations == 0

            # reset: the run repeats exactly (same seed, same controller)
            n_before = len(unique_states(probe.states))
            res = probe.call(Trigger, "plant/reset", Trigger.Request())
            assert res.success
            wait_for(lambda: len(unique_states(probe.states)) > n_before + K + 50, 60, "states after reset")
            after = unique_states(probe.states)[n_before:]
            k0 = next(i for i, m in enumerate(after) if not np.any(xvec(m)))
            rerun = np.array([xvec(m) for m in after[k0: k0 + K + 1]])
            assert np.array_equal(rerun, X_rec), "the run after ~/reset is not bit-identical"
        finally:
            sp.close()


def test_bad_and_stale_commands_reported_never_nan() -> None:
    """Wrong-length and NaN/inf commands are rejected and reported on /diagnostics; a stale command
    falls back to 0 V (reported); the plant keeps publishing finite states."""
    ns = "/t_plant_badcmd"
    with ros() as ctx:
        probe = Probe(ctx, ns)
        plant = PlantNode(namespace=ns, context=ctx, parameter_overrides={"lambda": 300.0, "command_source": "probe"})
        sp = Spinner(ctx, probe, plant)
        try:
            wait_for(lambda: plant.count_subscribers(f"{ns}/piezo_command") >= 1
                     and probe.cmd_pub.get_subscription_count() >= 1, 20, "discovery")
            wait_for(lambda: len(probe.states) > 100, 20, "states")
            probe.cmd_pub.publish(make_command(np.ones(3)))
            # a forger's NaN/inf (the suite's own builder refuses to make them)
            probe.cmd_pub.publish(Float64MultiArray(data=[float("nan")] * 16))
            probe.cmd_pub.publish(Float64MultiArray(data=[1.0] * 15 + [float("inf")]))
            wait_for(lambda: plant.sim.commands.stats.rejected >= 3, 10, "rejections")

            def diag_has(key: str, n: int) -> bool:
                return any(int(d[3].get(key, "0")) >= n for d in probe.diag_of("plant"))

            wait_for(lambda: diag_has("bad_command_count", 3), 10, "bad_command on /diagnostics")
            rec = [d for d in probe.diag_of("plant") if "bad_command_last" in d[3]]
            reasons = " ".join(d[3]["bad_command_last"] for d in rec) + " ".join(d[2] for d in rec)
            assert "NaN or inf" in reasons or "expected 16" in reasons
            assert any(d[1] >= 1 for d in rec), "bad commands did not raise the level to WARN"

            # a command that answers no state, and one echoing a state the plant never published: rejected
            n_rej = plant.sim.commands.stats.rejected
            probe.cmd_pub.publish(make_command(np.full(16, 20.0)))
            probe.cmd_pub.publish(make_command(np.full(16, 20.0), stamp_to_ns(probe.states[-1].header.stamp) + 250))
            wait_for(lambda: plant.sim.commands.stats.rejected >= n_rej + 2, 10, "rejection of unanswered/forged")
            # a valid command (answering a published state), then silence: 0 V after command_timeout, reported
            probe.cmd_pub.publish(make_command(np.full(16, 20.0), stamp_to_ns(probe.states[-1].header.stamp)))
            wait_for(lambda: plant.sim.commands.stats.received >= 1, 10, "valid command")
            wait_for(lambda: diag_has("command_stale_count", 1), 10, "command_stale on /diagnostics")
            assert plant.sim.commands.stats.stale_periods > 0
            n = len(probe.states)
            wait_for(lambda: len(probe.states) > n + 200, 10, "states keep flowing")
            assert all(np.isfinite(xvec(m)).all() for m in probe.states)
            assert np.any(xvec(probe.states[-1])), "the 20 V command / turbulence had no effect"
        finally:
            sp.close()


def test_divergence_guard_holds_reports_error_and_reset_recovers() -> None:
    ns = "/t_plant_diverge"
    with ros() as ctx:
        probe = Probe(ctx, ns)
        plant = PlantNode(namespace=ns, context=ctx, parameter_overrides={
            "lambda": 800.0, "real_time_factor": 0.0, "turbulence_intensity": 50.0, "divergence_limit": 0.01,
            "publish_rate": 500.0, "turbulence_cutoff": 100.0})
        sp = Spinner(ctx, probe, plant)
        try:
            wait_for(lambda: any(d[1] == 2 and "diverged" in d[2] for d in probe.diag_of("plant")), 30,
                     "ERROR 'diverged' on /diagnostics")
            assert plant.sim.held
            # the probe may still be reading states from before the hold (the plant runs as fast as possible)
            def held_tail() -> bool:
                tail = [xvec(m) for m in probe.states[-20:]]
                return len(tail) == 20 and all(np.array_equal(tail[0], x) for x in tail)

            wait_for(held_tail, 30, "the held state re-published")
            tail = [xvec(m) for m in probe.states[-20:]]
            assert all(np.isfinite(x).all() for m in probe.states for x in [xvec(m)])
            w = np.abs(tail[0][: plant.n][plant.structure.model.translation_mask]).max()
            assert 1e-6 < w < 1.0
            # a stable condition (divergence_limit is read-only: the 10 mm limit is out of the turbulence's reach
            # at lambda 100, while the flutter at 800 grows through it within a fraction of a second)
            assert plant.set_parameters([Parameter("lambda", value=100.0)])[0].successful
            res = probe.call(Trigger, "plant/reset", Trigger.Request())
            assert res.success
            wait_for(lambda: not plant.sim.held, 30, "reset clears the hold")
        finally:
            sp.close()


def _spawn(args: list[str]) -> subprocess.Popen:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, "-m", *args], env=env, cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def test_plant_controller_closes_the_loop_in_process_on_time() -> None:
    """The combined deployment: every controller slot gets its own command (the controller is called
    by the stepping thread, so process stalls cannot make a command late), the commands are
    published for observers, and a ``piezo_command`` from the network is not taken."""
    from panel_flutter_ros.ros.plant_controller import build

    ns = "/t_pc_inproc"
    with ros() as ctx:
        probe = Probe(ctx, ns)
        ctl, plant = build(ns, {"lambda": 700.0, "turbulence_intensity": 5.0}, {"predict_boundary": False},
                           context=ctx)
        sp = Spinner(ctx, probe, ctl, plant)
        try:
            stats = plant.sim.commands.stats
            wait_for(lambda: stats.on_time > 2000, 120, "2000 controller slots")
            assert stats.late == 0 and stats.rejected == 0 and stats.stale_periods == 0, stats
            assert stats.received >= stats.on_time
            # 700 is above the open-loop boundary (545): held only if the loop were not closed
            assert not plant.sim.held and np.any(plant.sim.applied)
            wait_for(lambda: len(probe.commands) > 100, 30, "piezo_command published for observers")
            # the plant does not subscribe piezo_command: only the probe does (graph discovery may lag)
            wait_for(lambda: plant.count_subscribers(f"{ns}/piezo_command") == 1, 20, "the probe's subscription")
            time.sleep(0.5)
            assert plant.count_subscribers(f"{ns}/piezo_command") == 1
        finally:
            sp.close()


@pytest.mark.parametrize(("module", "sig"), [("plant", signal.SIGINT), ("plant", signal.SIGTERM),
                                             ("plant_controller", signal.SIGINT)])
def test_process_namespace_remap_and_clean_signal_shutdown(module: str, sig: signal.Signals) -> None:
    """`__ns:=` remaps the default /panel namespace; SIGINT/SIGTERM: exit code 0, no traceback.

    ``plant_controller`` spins rclpy's EventsExecutor, whose ``spin()`` ignored SIGINT (the
    process kept running under ``ros2 launch``); the loop is closed here, so commands flow too.
    """
    ns = f"/t_wing_{module}_{sig.name.lower()}"
    proc = _spawn([f"panel_flutter_ros.ros.{module}", "--ros-args", "-r", f"__ns:={ns}",
                   "-p", "turbulence_intensity:=5.0"])
    try:
        with ros() as ctx:
            probe = Probe(ctx, ns)
            sp = Spinner(ctx, probe)
            try:
                wait_for(lambda: len(probe.states) > 20 or proc.poll() is not None, 60, f"states on {ns}/state")
                assert proc.poll() is None, proc.communicate()[1]
                # graph information arrives separately from data: wait for it too
                wait_for(lambda: ("plant", ns) in probe.get_node_names_and_namespaces(), 20,
                         f"node plant in {ns} in the ROS graph")
                if module == "plant_controller":
                    wait_for(lambda: len(probe.commands) > 20, 60, f"commands on {ns}/piezo_command")
            finally:
                sp.close()
        proc.send_signal(sig)
        _out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert "Traceback" not in err, err
