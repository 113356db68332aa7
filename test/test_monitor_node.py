"""The ``monitor`` node with real rclpy on loopback (DDS domain 61; the SIGINT test uses 62).

States come from an in-test publisher driven by :class:`monitor_sim.PanelSim` (the plant's
own discretization and turbulence, offline), with back-pressure on the monitor's accepted
count so no sample is dropped: the data estimator's accuracy is then that of the method, not
of the machine's load. The full suite with the real plant and controller runs in
``test_demo.py``.

Tolerance of the data angle versus the model angle: 3 deg on the median over the run (and 5
deg on every single update) away from coalescence. Measured offline on the same excitation
(1 s window, rank 12, lag 2): bias < 1.5 deg and per-window scatter ~1 deg over 35-85 % of
the boundary, so 3 deg is the bias plus about two standard deviations.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from monitor_sim import PanelSim  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import FluidPressure, JointState  # noqa: E402
from std_msgs.msg import Float64, String  # noqa: E402

from panel_flutter_ros.analysis.orientation import state_orientation_angle  # noqa: E402
from panel_flutter_ros.analysis.statespace import state_matrices  # noqa: E402
from panel_flutter_ros.control.actuators import piezo_coefficient  # noqa: E402
from panel_flutter_ros.interfaces.command import AppliedCommand  # noqa: E402
from panel_flutter_ros.interfaces.flight import FlightSample  # noqa: E402
from panel_flutter_ros.interfaces.levels import Level  # noqa: E402
from panel_flutter_ros.ros.messages import AppliedMessage, StateMessage, flight_msg  # noqa: E402
from panel_flutter_ros.ros.monitor import MonitorNode  # noqa: E402
from panel_flutter_ros.ros.qos import DIAG_QOS, LATCHED_QOS, STATE_QOS  # noqa: E402

DOMAIN = 61
ROOT = Path(__file__).resolve().parents[1]
threadpool_limits(1)


class Harness:
    """One context on DOMAIN: the monitor, a driver node (publishes, records), an executor thread."""

    def __init__(self, overrides: dict | None = None):
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=DOMAIN)
        # the runs here are published in bursts: STALE (no state for stale_timeout) is tested elsewhere
        self.mon = MonitorNode(context=self.ctx, parameter_overrides={
            "stale_timeout": 600.0, "state_source": "monitor_test_driver", "design_source": "monitor_test_driver",
            **(overrides or {})})
        self.drv = Node("monitor_test_driver", namespace="/panel", context=self.ctx)
        self.pub_state = self.drv.create_publisher(JointState, "state", STATE_QOS)
        self.pub_lam = self.drv.create_publisher(FluidPressure, "dynamic_pressure", STATE_QOS)
        self.pub_design = self.drv.create_publisher(String, "controller/design", LATCHED_QOS)
        self.pub_applied = self.drv.create_publisher(JointState, "applied_command", STATE_QOS)
        # the angle topics carry radians (REP-103): ``raw`` as published, ``angles`` in degrees
        self.raw: dict[str, list[float]] = {"angle": [], "angle_model": [], "angle_data": []}
        self.angles: dict[str, list[float]] = {k: [] for k in self.raw}
        self.warnings: list[DiagnosticStatus] = []
        self.diags: list[DiagnosticArray] = []

        def on_angle(k: str):
            def cb(m: Float64) -> None:
                self.raw[k].append(m.data)
                self.angles[k].append(math.degrees(m.data))
            return cb

        for k in self.angles:
            self.drv.create_subscription(Float64, f"monitor/{k}", on_angle(k), 100)
        self.drv.create_subscription(DiagnosticStatus, "monitor/warning", self.warnings.append, LATCHED_QOS)
        self.drv.create_subscription(DiagnosticArray, "/diagnostics", self.diags.append, DIAG_QOS)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.mon)
        self.ex.add_node(self.drv)
        self._stop = False
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()
        self.sm = StateMessage(self.mon._model.labels)
        self.am = AppliedMessage([f"e{k}" for k in range(1, 17)], piezo_coefficient(self.mon._model.config))
        self.published = 0

    def _spin(self) -> None:
        while not self._stop and self.ctx.ok():
            try:
                self.ex.spin_once(timeout_sec=0.05)
            except Exception:  # context shut down under us
                break

    def flight(self, t_s: float, lam: float) -> FluidPressure:
        """The stamped flight condition (q [Pa]) of lambda, in effect from the state stamped ``t_s``."""
        return flight_msg(FlightSample(round(t_s * 1e9), float(self.mon._model.flight(lam).q)))

    def publish_run(self, T: np.ndarray, L: np.ndarray, X: np.ndarray, lam_every: int = 20, ahead: int = 800,
                    applied: np.ndarray | None = None, first: int = 0) -> None:
        """Publish states (and the stamped flight condition every ``lam_every`` samples), never more than
        ``ahead`` in front of the monitor. ``applied`` (a gain G): also what the plant applied, ``-G x`` of the
        previous state over each period (lock-step, no delay), every 10th period."""
        n = self.mon._n
        for k in range(len(T)):
            if k % lam_every == 0 or k == len(T) - 1:  # (the last one: the flight condition covers every state)
                self.pub_lam.publish(self.flight(T[k], L[k]))
            if applied is not None and k > 0 and (first + k) % 10 == 0:
                u = np.clip(-applied @ X[k - 1], -200.0, 200.0)
                self.pub_applied.publish(self.am.fill(AppliedCommand(round(T[k - 1] * 1e9), u)))
            self.pub_state.publish(self.sm.fill(round(T[k] * 1e9), X[k, :n], X[k, n:]))
            self.published += 1
            if self.published - self.mon._states > ahead:
                self.wait_for(lambda: self.published - self.mon._states < ahead // 4, 10.0)

    def wait_for(self, cond, timeout: float) -> bool:
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            if cond():
                return True
            time.sleep(0.002)
        return cond()

    def drain(self, timeout: float = 5.0) -> None:
        """Wait until the monitor has taken and processed everything published."""
        self.wait_for(lambda: self.mon._states >= self.published and not self.mon._inbox
                      and self.mon.pipeline.pending == 0, timeout)
        time.sleep(0.1)

    def diag_status(self, suffix: str) -> DiagnosticStatus | None:
        for arr in reversed(self.diags):
            for st in arr.status:
                if st.name.endswith(suffix):
                    return st
        return None

    def close(self) -> None:
        self._stop = True
        self.thread.join(timeout=5)
        self.ex.shutdown(timeout_sec=1.0)
        self.mon.destroy_node()
        self.drv.destroy_node()
        rclpy.shutdown(context=self.ctx)


def kv(status: DiagnosticStatus) -> dict[str, str]:
    return {v.key: v.value for v in status.values}


@pytest.fixture
def harness(request):
    h = Harness(getattr(request, "param", None))
    yield h
    h.close()


@pytest.fixture(scope="module")
def lam_cr() -> float:
    from panel_flutter_ros.analysis.flutter import open_loop_stability_boundary
    from panel_flutter_ros.model.panel import PanelModel

    return open_loop_stability_boundary(PanelModel.from_file("ss_square")).lam


def test_steady_half_boundary_model_exact_data_close_no_warning(harness, lam_cr):
    """Half the boundary for 8 s of sim time: model angle = analysis angle, data within 3 deg, never a warning."""
    h = harness
    model = h.mon._model
    lam = 0.5 * lam_cr
    ref = state_orientation_angle(state_matrices(model, lam)[0], model.M)
    sim = PanelSim(model, cutoff_hz=400.0, seed=5)
    T, L, X = sim.run(16000, lam)
    h.publish_run(T, L, X)
    h.drain()
    assert h.mon._states == 16000 and h.mon._reader.rejected == 0
    model_angles = np.array(h.angles["angle_model"])
    data_angles = np.array(h.angles["angle_data"])
    assert len(model_angles) >= 100 and len(data_angles) >= 50  # 20 Hz / 10 Hz of sim time after the window
    assert np.all(np.isfinite(model_angles)) and np.all(np.isfinite(data_angles))
    np.testing.assert_allclose(model_angles, ref, atol=1e-9)
    np.testing.assert_allclose(h.angles["angle"], ref, atol=1e-9)  # angle_source = model
    np.testing.assert_allclose(h.raw["angle"], math.radians(ref), rtol=1e-12)  # radians on the topic
    err = data_angles - ref
    assert abs(np.median(err)) < 3.0 and np.max(np.abs(err)) < 5.0, (np.median(err), np.max(np.abs(err)))
    # no warning: the first estimate's OK, latched, and nothing else
    assert h.mon.level == Level.OK and [lv for _, lv, _ in h.mon.level_changes] == [Level.OK]
    assert all(w.level == bytes([0]) for w in h.warnings) and len(h.warnings) == 1
    assert h.mon.data_estimator.gaps == 0 and h.mon.data_estimator.bridged == 0
    # /diagnostics carries both estimators' numbers
    h.wait_for(lambda: h.diag_status("data estimator") is not None
               and "angle_deg" in kv(h.diag_status("data estimator")), 3.0)
    m, d = kv(h.diag_status("model estimator")), kv(h.diag_status("data estimator"))
    for key in ("angle_deg", "frequency_1_hz", "frequency_2_hz", "damping_ratio_1", "damping_ratio_2", "lambda",
                "lambda_cr", "margin", "lead_time_s", "update_latency_ms_p50"):
        assert key in m and key in d, key
    assert float(m["angle_deg"]) == pytest.approx(ref, abs=1e-4)
    assert float(m["lambda_cr"]) == pytest.approx(lam_cr, rel=1e-5)
    assert float(m["margin_percent"]) == pytest.approx(50.0, abs=0.01)
    assert m["lead_time_s"] == "inf"  # steady: not approaching
    assert abs(float(d["angle_deg"]) - ref) < 5.0


def test_data_angle_agrees_at_80_percent(harness, lam_cr):
    h = harness
    model = h.mon._model
    lam = 0.8 * lam_cr
    ref = state_orientation_angle(state_matrices(model, lam)[0], model.M)
    sim = PanelSim(model, cutoff_hz=400.0, seed=6)
    T, L, X = sim.run(5000, lam)
    h.publish_run(T, L, X)
    h.drain()
    data = np.array(h.angles["angle_data"])
    assert len(data) >= 12  # 10 Hz over the 1.5 s after the 1 s window filled
    err = data - ref
    assert abs(np.median(err)) < 3.0 and np.max(np.abs(err)) < 5.0, (np.median(err), np.max(np.abs(err)))
    # 24 deg at 80 %: both estimators warn, the reason names the angle threshold
    assert h.mon.level == Level.WARN
    assert "below the WARN threshold 30 deg" in h.mon.warning_reason


@pytest.mark.slow
def test_ramp_raises_warn_and_error_before_the_boundary_slow(harness, lam_cr):
    _ramp(harness, lam_cr, rate=15.0)


def test_ramp_raises_warn_and_error_before_the_boundary(harness, lam_cr):
    _ramp(harness, lam_cr, rate=30.0)


def _ramp(h: Harness, lam_cr: float, rate: float) -> None:
    model = h.mon._model
    lam0 = 0.6 * lam_cr
    t_ramp = 1.2  # steady first: fills the data window
    sim = PanelSim(model, cutoff_hz=400.0, seed=7)
    t_end = t_ramp + (lam_cr - lam0) / rate
    n = int(t_end / sim.period)
    T, L, X = sim.run(n, lambda t: lam0 + rate * max(0.0, t - t_ramp))
    h.publish_run(T, L, X, lam_every=10, ahead=20)
    h.drain()
    t_cross = t_ramp + (lam_cr - lam0) / rate
    events = h.mon.estimator_events
    first = {}
    for e in events:
        first.setdefault((e.estimator, e.new), e)
    for est in ("model", "data"):
        w, err = first.get((est, Level.WARN)), first.get((est, Level.ERROR))
        assert w is not None and err is not None, (est, [(e.estimator, e.new, e.stamp) for e in events])
        assert w.stamp < err.stamp < t_cross
        assert w.estimate.lam < 0.8 * lam_cr  # WARN at 30 deg is ~74 % of the boundary
        assert t_cross - w.stamp > 0.2 * (lam_cr - lam0) / rate
    mw = first[("model", Level.WARN)]
    # the model's lead time at the WARN is the actual time left to the boundary (linear ramp)
    assert mw.estimate.lead_time_s == pytest.approx(t_cross - mw.stamp, abs=0.1)
    # the latched warning topic saw OK -> WARN -> ERROR, reasons in words
    levels = [w.level for w in h.warnings]
    assert levels[0] == bytes([0]) and bytes([1]) in levels and levels[-1] == bytes([2])
    assert "no estimate" not in h.warnings[0].message  # nothing published before the first estimate
    assert "ERROR threshold" in h.warnings[-1].message or "coalesced" in h.warnings[-1].message
    assert all(math.isfinite(a) for k in h.angles for a in h.angles[k])


@pytest.mark.parametrize("harness", [{"data.window": 0.1}], indirect=True)
def test_bad_messages_reported_and_ignored(harness, lam_cr):
    h = harness
    model = h.mon._model
    n = model.n_dof
    lam = 0.5 * lam_cr
    sim = PanelSim(model, seed=8)
    T, L, X = sim.run(600, lam)
    h.publish_run(T[:300], L[:300], X[:300])
    h.drain()
    good = h.mon._states

    def msg(names, pos, vel, t):
        m = JointState()
        m.name = list(names)
        m.position = [float(v) for v in pos]
        m.velocity = [float(v) for v in vel]
        m.header.stamp.sec, m.header.stamp.nanosec = int(t), round((t % 1) * 1e9)
        return m

    labels = model.labels
    bad = [
        msg(labels[:-1], X[300, : n - 1], X[300, n : 2 * n - 1], T[300]),  # wrong length
        msg(["bogus", *labels[1:]], X[300, :n], X[300, n:], T[300]),  # unknown name
        msg(labels, np.full(n, np.nan), X[300, n:], T[300]),  # NaN
        msg(labels, X[300, :n], np.r_[np.inf, X[300, n + 1 :]], T[300]),  # inf
        msg(labels, X[100, :n], X[100, n:], T[100]),  # out-of-order stamp
    ]
    for m in bad:
        h.pub_state.publish(m)
    for q in (float("nan"), float("inf"), -5.0):
        h.pub_lam.publish(FluidPressure(fluid_pressure=q))
    h.pub_design.publish(String(data="{not json"))
    h.pub_lam.publish(h.flight(T[300], lam))
    # names in another order are fine (reordered)
    perm = np.random.default_rng(0).permutation(n)
    h.pub_state.publish(msg([labels[i] for i in perm], X[300, :n][perm], X[300, n:][perm], T[300]))
    h.published += 1
    h.publish_run(T[301:], L[301:], X[301:])
    h.drain()
    assert h.mon._states == good + 300
    assert h.mon._reader.rejected == 5
    h.wait_for(lambda: h.diag_status("/panel/monitor") is not None
               and "bad_design_count" in kv(h.diag_status("/panel/monitor")), 3.0)
    st = h.diag_status("/panel/monitor")
    values = kv(st)
    for kind, count in (("length", 1), ("names", 1), ("nonfinite", 2), ("stamp", 1), ("bad_flight_condition", 3),
                        ("bad_design", 1)):
        assert int(values.get(f"{kind}_count", 0)) == count, (kind, values)
    assert "out-of-order" in values["stamp_last"] and "wrong length" in values["length_last"]
    for k, arr in h.angles.items():
        assert arr and all(math.isfinite(a) for a in arr), k
    assert h.mon.last_estimate("model").lam == pytest.approx(lam)  # the NaN lambda was ignored
    assert h.mon.data_estimator.gaps == 0


def test_parameters_validated_and_applied(harness):
    """Tuning settings are validated and applied at run time; the protections (thresholds, which
    estimators warn and how often, input range checks, stale timeout) are read-only: a peer cannot
    switch them off (issue 11: error_angle = 0, damping -1, coalescence_separation = 0, margins 0)."""
    mon = harness.mon
    res = mon.set_parameters([Parameter("data.rank", value=1000)])
    assert not res[0].successful and "state dimension" in res[0].reason
    res = mon.set_parameters([Parameter("data.window", value=-1.0)])
    assert not res[0].successful and "data.window" in res[0].reason
    res = mon.set_parameters([Parameter("metric", value="bogus")])
    assert not res[0].successful and "one of" in res[0].reason
    res = mon.set_parameters([Parameter("panel", value="swept_cantilever")])
    assert not res[0].successful  # read-only: set at start
    tamper = {"warn_angle": 25.0, "error_angle": 0.0, "warn_damping": -1.0, "error_damping": -1.0,
              "coalescence_separation": 0.0, "warn_margin": 0.0, "error_margin": 0.0, "model.enabled": False,
              "data.enabled": False, "warning_source": "data", "model.update_rate": 0.1, "stale_timeout": 1e9,
              "lambda_max": 1e300, "max_displacement": 1e300, "state_source": "*", "design_source": "*",
              "sensors.enabled": False, "sensors.update_rate": 0.1, "data.persistence": 100,
              "sensors.persistence": 100, "frozen_samples": 100000, "follow_controller": False,
              "closed_loop.min_similarity": 0.0, "closed_loop.hold": 10.0, "closed_loop.window": 10.0,
              "closed_loop.max_lag": 0}
    for name, value in tamper.items():
        res = mon.set_parameters([Parameter(name, value=value)])
        assert not res[0].successful and "read-only" in res[0].reason, (name, res[0].reason)
    assert mon.pipeline.logic["model"].thresholds.error_angle > 0
    assert mon.set_parameters([Parameter("data.window", value=0.5)])[0].successful
    assert harness.wait_for(lambda: mon.data_estimator.window_s == 0.5, 5.0)
    with pytest.raises(Exception, match="error_angle"):
        MonitorNode(context=harness.ctx, parameter_overrides={"warn_angle": 5.0})


def test_follows_the_controller_design_closed_loop(harness, lam_cr):
    """The model estimator analyses the design's closed loop only while the plant's applied commands show that the
    loop is closed with that gain; otherwise (no applied commands, zeros, another gain) the open loop."""
    from panel_flutter_ros import control
    from panel_flutter_ros.control.delayed import LoopTiming
    from panel_flutter_ros.control.feedback import summarize, uncompensated_gain

    h = harness
    model = h.mon._model
    d = control.design_lqr(model, "all", lambda_design=400.0, q=1e5, n_modes=4, sample_time=5e-4).require()
    gain = uncompensated_gain(d, LoopTiming(5e-4, 1, 0))
    design = summarize(model, gain, enabled=True, v_max=200.0, generation=0, lambda_cr_closed=5000.0)
    h.pub_design.publish(String(data=design.to_json()))
    lam = 0.5 * lam_cr
    assert h.wait_for(lambda: "until verified" in h.mon.pipeline.loop_note, 60.0), h.mon.pipeline.loop_note
    # closed-loop states, and what the plant applied (u_k = -G x_k over [t_k, t_k+1)) at 200 Hz
    sim = PanelSim(model, seed=9, gain=d.gain, v_max=200.0)
    T, L, X = sim.run(1200, lam)
    h.publish_run(T, L, X, applied=d.gain)
    h.drain()
    e = h.mon.last_estimate("model")
    assert h.mon.pipeline.verdict.state == "closed", h.mon.pipeline.verdict
    # the boundary is the monitor's own (from the gain: the sampled loop), not the controller's claimed 5000
    assert e.loop == "closed" and e.lambda_cr == pytest.approx(control.closed_loop_boundary(model, d).lam, rel=1e-6)
    # no applied commands any more (the controller died; the plant applies 0 V): open loop again
    T, L, X = PanelSim(model, seed=10).run(1200, lam)
    h.publish_run(T + T[-1], L, X, applied=np.zeros_like(d.gain), first=1200)
    h.drain()
    assert h.mon.pipeline.verdict.state == "open", h.mon.pipeline.verdict
    assert h.mon.last_estimate("model").loop == "open"
    # a disabled controller: open loop from the next states on
    design.enabled = False
    h.pub_design.publish(String(data=design.to_json()))
    T2, L2, X2 = PanelSim(model, seed=11).run(200, lam)
    h.publish_run(T2 + 2 * T[-1], L2, X2, applied=np.zeros_like(d.gain))  # the plant keeps reporting what it applies
    assert h.wait_for(lambda: h.mon.pipeline.loop_note.startswith("open loop (controller disabled"), 10.0), \
        h.mon.pipeline.loop_note


def test_sigint_clean_shutdown():
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_DOMAIN_ID": "62",
           "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "panel_flutter_ros.ros.monitor", "--ros-args",
                             "-p", "warn_angle:=28.0"], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        lines = []
        t0 = time.monotonic()
        while time.monotonic() - t0 < 60:
            line = proc.stdout.readline()
            if not line:
                break
            lines.append(line)
            if "monitor on" in line:
                break
        assert any("monitor on" in x and "WARN < 28 deg" in x for x in lines), "".join(lines)
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, out
    assert "Traceback" not in out, out


def test_bad_start_parameters_exit_2():
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_DOMAIN_ID": "62"}
    proc = subprocess.run([sys.executable, "-m", "panel_flutter_ros.ros.monitor", "--ros-args",
                           "-p", "error_angle:=50.0"], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert "error_angle" in proc.stderr and "Traceback" not in proc.stderr
