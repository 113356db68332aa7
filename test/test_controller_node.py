"""The ``controller`` node over real DDS (loopback only): one command per state (u = -G x, the
stamp echoed), zero volts when disabled (parameter and ~/enable), silent when the state is stale,
saturation counted, invalid parameters and failed designs rejected with reasons, bad states
reported on /diagnostics and never answered, latched JSON design summary, SIGINT shutdown."""

from __future__ import annotations

import os

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", "58")

import signal
import time

import numpy as np
import pytest
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool

# shared helpers (pytest puts test/ on sys.path)
from test_plant_node import Probe, Spinner, _spawn, ros, wait_for

from panel_flutter_ros.analysis.flutter import open_loop_stability_boundary
from panel_flutter_ros.interfaces.command import STAMP_LABEL_PREFIX
from panel_flutter_ros.interfaces.state import stamp_to_ns
from panel_flutter_ros.model.factory import build_model
from panel_flutter_ros.ros.controller import ControllerNode
from panel_flutter_ros.ros.messages import ns_to_stamp
from panel_flutter_ros.ros.params import ParameterError

MODEL = build_model("ss_square")
LABELS = list(MODEL.labels)


def state_msg(t_ns: int, x: np.ndarray, names: list[str] | None = None) -> JointState:
    m = JointState()
    ns_to_stamp(t_ns, m.header.stamp)
    m.name = list(LABELS if names is None else names)
    n = len(x) // 2
    m.position = [float(v) for v in x[:n]]
    m.velocity = [float(v) for v in x[n:]]
    return m


def echo(cmd) -> int | None:
    for d in cmd.layout.dim[1:]:
        if d.label.startswith(STAMP_LABEL_PREFIX):
            return int(d.label[len(STAMP_LABEL_PREFIX):])
    return None


def answers(probe: Probe) -> dict[int, np.ndarray]:
    return {echo(c): np.asarray(c.data) for c in list(probe.commands) if echo(c) is not None}


def start(ctx, ns: str, **over):
    probe = Probe(ctx, ns)
    # delay 0 unless a test asks: then u = -G x exactly (the delayed law is tested on its own below)
    ctl = ControllerNode(namespace=ns, context=ctx,
                         parameter_overrides={"predict_boundary": False, "delay_samples": 0, "state_source": "probe",
                                              **over})
    sp = Spinner(ctx, probe, ctl)
    wait_for(lambda: probe.state_pub.get_subscription_count() >= 1 and probe.designs
             and ctl.count_subscribers(f"{ns}/piezo_command") >= 1, 20, "discovery and design summary")
    return probe, ctl, sp


def small_state(seed: int, scale: float = 1e-7) -> np.ndarray:
    return np.random.default_rng(seed).standard_normal(2 * len(LABELS)) * scale


def test_feedback_enable_disable_and_stale_watchdog() -> None:
    ns = "/t_ctl_basic"
    with ros() as ctx:
        probe, ctl, sp = start(ctx, ns)
        try:
            summary = probe.designs[-1]
            G = np.asarray(summary["gain"])
            assert G.shape == (16, 128)
            assert summary["enabled"] is True and summary["layout"] == "all"
            assert summary["elements"] == list(range(1, 17))
            assert summary["patch_labels"] == [f"e{k}" for k in range(1, 17)]
            xs = {k * 500_000: small_state(k) for k in range(1, 6)}
            for t, x in xs.items():  # one at a time: the controller acts on the newest state only
                probe.state_pub.publish(state_msg(t, x))
                wait_for(lambda t=t: t in answers(probe), 10, f"answer to the state at {t} ns")
            for t, x in xs.items():
                u = answers(probe)[t]
                np.testing.assert_allclose(u, -G @ x, rtol=1e-12, atol=1e-12)
                assert np.any(u != 0)
            cmd = next(c for c in probe.commands if echo(c) == 500_000)
            assert cmd.layout.dim[0].label == "patch_voltage_V" and cmd.layout.dim[0].size == 16
            assert ctl.commands == 5  # exactly one command per state

            # disabled through the service: zero volts, still one answer per state
            res = probe.call(SetBool, "controller/enable", SetBool.Request(data=False))
            assert res.success and ctl.get_parameter("enabled").value is False
            wait_for(lambda: probe.designs[-1]["enabled"] is False, 10, "summary shows disabled")
            t = 10 * 500_000
            probe.state_pub.publish(state_msg(t, small_state(10)))
            wait_for(lambda: t in answers(probe), 10, "answer while disabled")
            assert not np.any(answers(probe)[t])
            # enabled again through the parameter
            assert ctl.set_parameters([Parameter("enabled", value=True)])[0].successful
            t = 11 * 500_000
            probe.state_pub.publish(state_msg(t, small_state(11)))
            wait_for(lambda: t in answers(probe), 10, "answer after enabling")
            np.testing.assert_allclose(answers(probe)[t], -G @ small_state(11), rtol=1e-12)

            # stale: no state for state_timeout -> reported, and no command that answers no state
            n = len(probe.commands)
            wait_for(lambda: any(int(d[3].get("state_stale_count", "0")) >= 1 for d in probe.diag_of("controller")),
                     10, "state_stale on /diagnostics")
            assert all(echo(c) is not None for c in list(probe.commands)[n:])
        finally:
            sp.close()


def test_invalid_parameters_and_failed_designs_rejected_with_reasons() -> None:
    ns = "/t_ctl_params"
    with ros() as ctx:
        probe, ctl, sp = start(ctx, ns)
        try:
            before = probe.designs[-1]
            cases = {
                "q": (-1.0, "> 0"), "r": (0.0, "> 0"), "lambda_design": (-5.0, ">= 0"),
                "modes": (5, "degenerate"), "weighting": ("bogus", "identity"),
                # protections and hardware are read-only at run time (issue 11: a peer set state_timeout 1e9)
                "actuators": ("end", "read-only"), "v_max": (1.0, "read-only"), "state_timeout": (1e9, "read-only"),
                "max_displacement": (1e300, "read-only"), "state_source": ("*", "read-only"),
            }
            for name, (value, words) in cases.items():
                r = ctl.set_parameters([Parameter(name, value=value)])[0]
                assert not r.successful, f"{name}={value!r} accepted"
                assert words in r.reason, f"{name}: reason {r.reason!r} lacks {words!r}"
            r = ctl.set_parameters([Parameter("q", value=float("inf"))])[0]
            assert not r.successful
            # a design that fails (all 64 modes, undamped design point: no stabilizing Riccati solution) is
            # designed off the control thread: the old gain stays active, the failure is reported with the
            # solver's reason, and the parameters revert to the active design's
            r = ctl.set_parameters_atomically([Parameter("modes", value=64), Parameter("lambda_design", value=0.0)])
            assert r.successful
            wait_for(lambda: ctl.diag.count("design_failed") == 1, 60, "design_failed event")
            assert "Riccati" in ctl.diag._last_reason["design_failed"], ctl.diag._last_reason
            wait_for(lambda: ctl.get_parameter("modes").value == before["modes"] == 8
                     and ctl.get_parameter("lambda_design").value == 410.0, 10, "parameters reverted")
            assert probe.designs[-1]["q"] == before["q"] and probe.designs[-1]["gain"] == before["gain"]
            assert probe.designs[-1]["generation"] == before["generation"]

            # a valid redesign is taken into use and re-published (latched)
            r = ctl.set_parameters_atomically([Parameter("q", value=1e5), Parameter("lambda_design", value=300.0)])
            assert r.successful, r.reason
            wait_for(lambda: probe.designs[-1]["q"] == 1e5 and probe.designs[-1]["lambda_design"] == 300.0, 10,
                     "new design summary")
            new = probe.designs[-1]
            assert new["generation"] == before["generation"] + 1 and new["gain"] != before["gain"]
            assert np.asarray(new["gain"]).shape == (16, 128)
            # an invalid layout is a start-up error with the reason
            for bad, words in (("17", "1..16"), ("front", "element number")):
                with pytest.raises(ParameterError, match=words):
                    ControllerNode(namespace=ns + "_bad", context=ctx, parameter_overrides={"actuators": bad})
        finally:
            sp.close()


def test_bad_states_reported_ignored_and_saturation_counted() -> None:
    ns = "/t_ctl_bad"
    with ros() as ctx:
        probe, ctl, sp = start(ctx, ns)
        try:
            G = np.asarray(probe.designs[-1]["gain"])
            x = small_state(1)
            probe.state_pub.publish(state_msg(10_000_000, x))
            wait_for(lambda: 10_000_000 in answers(probe), 10, "good state answered")
            short = state_msg(10_500_000, x[:-2], LABELS[:-1])
            unknown = state_msg(11_000_000, x, ["bogus.w", *LABELS[1:]])
            nan = state_msg(11_500_000, np.where(np.arange(x.size) == 3, np.nan, x))
            inf = state_msg(12_000_000, np.where(np.arange(x.size) == 70, np.inf, x))
            old = state_msg(5_000_000, x)  # older than the last accepted stamp

            def counts() -> dict[str, int]:
                out: dict[str, int] = {}
                for d in probe.diag_of("controller"):
                    for k, v in d[3].items():
                        if k.endswith("_count"):
                            out[k] = max(out.get(k, 0), int(v))
                return out

            # one at a time (the controller's state input keeps only the newest sample)
            for m, kind in ((short, "length"), (unknown, "names"), (nan, "nonfinite"), (inf, "nonfinite"),
                            (old, "stamp")):
                n = ctl.reader.rejected
                probe.state_pub.publish(m)
                wait_for(lambda n=n: ctl.reader.rejected > n, 10, f"rejection of the bad ({kind}) state")
                assert ctl.reader.error_kind == kind, (kind, ctl.reader.error)
            wanted = ("bad_state_length_count", "bad_state_names_count", "bad_state_nonfinite_count",
                      "bad_state_stamp_count")
            wait_for(lambda: all(counts().get(k, 0) >= 1 for k in wanted)
                     and counts()["bad_state_nonfinite_count"] >= 2, 10, f"{wanted} on /diagnostics")
            assert any(d[1] >= 1 for d in probe.diag_of("controller"))
            # names in another order are fine (reordered to the model's)
            perm = np.random.default_rng(0).permutation(len(LABELS))
            xp = np.concatenate([x[: len(LABELS)][perm], x[len(LABELS):][perm]])
            probe.state_pub.publish(state_msg(13_000_000, xp, [LABELS[i] for i in perm]))
            wait_for(lambda: 13_000_000 in answers(probe), 10, "permuted state answered")
            np.testing.assert_allclose(answers(probe)[13_000_000], -G @ x, rtol=1e-12)
            got = answers(probe)
            assert not any(t in got for t in (10_500_000, 11_000_000, 11_500_000, 12_000_000, 5_000_000))
            assert all(np.isfinite(c.data).all() for c in probe.commands)

            # saturation: a large state is clipped at v_max and counted
            big = small_state(2, scale=1e-2)
            probe.state_pub.publish(state_msg(14_000_000, big))
            wait_for(lambda: 14_000_000 in answers(probe), 10, "large state answered")
            u = answers(probe)[14_000_000]
            assert np.abs(u).max() == 200.0 and np.abs(-G @ big).max() > 200.0
            np.testing.assert_allclose(u, np.clip(-G @ big, -200.0, 200.0), rtol=1e-12)
            assert ctl.law.saturations == 1
            wait_for(lambda: probe.designs[-1]["saturations"] == 1, 10, "saturation count in the summary")
        finally:
            sp.close()


def test_latched_summary_with_predicted_boundaries() -> None:
    """A late subscriber gets the summary; the background prediction fills lambda_cr_open (equal to
    the analysis' open-loop stability boundary) and lambda_cr_closed (above it for the default)."""
    ns = "/t_ctl_latched"
    with ros() as ctx:
        ctl = ControllerNode(namespace=ns, context=ctx)
        sp = Spinner(ctx, ctl)
        try:
            wait_for(lambda: ctl.summary().prediction != "pending" and ctl.lambda_cr_open is not None, 90,
                     "boundary predictions")
            probe = Probe(ctx, ns)  # joins late
            sp.add(probe)
            wait_for(lambda: probe.designs and probe.designs[-1]["lambda_cr_closed"] is not None, 20,
                     "latched summary with the prediction")
            s = probe.designs[-1]
            for key in ("enabled", "lambda_design", "q", "r", "weighting", "modes", "elements", "lambda_cr_open",
                        "lambda_cr_closed", "gain", "state_labels", "saturations", "patch_labels", "v_max"):
                assert key in s, key
            assert s["state_labels"][:64] == LABELS and s["state_labels"][64] == LABELS[0] + "_dot"
            ref = open_loop_stability_boundary(MODEL).lam
            assert abs(s["lambda_cr_open"] - ref) < 1e-4 * ref
            assert s["lambda_cr_closed"] > 1.3 * s["lambda_cr_open"]
        finally:
            sp.close()


def test_controller_process_silent_without_state_and_sigint() -> None:
    ns = "/t_ctl_proc"
    proc = _spawn(["panel_flutter_ros.ros.controller", "--ros-args", "-r", f"__ns:={ns}",
                   "-p", "predict_boundary:=false", "-p", "state_source:=probe"])
    try:
        with ros() as ctx:
            probe = Probe(ctx, ns)
            sp = Spinner(ctx, probe)
            try:
                wait_for(lambda: probe.state_pub.get_subscription_count() >= 1 or proc.poll() is not None, 60,
                         "the controller process subscribed to state")
                assert proc.poll() is None, proc.communicate()[1]
                wait_for(lambda: any(d[1] == 1 and "waiting for state" in d[2] for d in probe.diag_of("controller")),
                         20, "WARN 'waiting for state' on /diagnostics")
                assert not probe.commands  # nothing answers no state
                probe.state_pub.publish(state_msg(500_000, small_state(3)))
                wait_for(lambda: 500_000 in answers(probe), 10, "answer from the process")
                assert np.any(answers(probe)[500_000])
            finally:
                sp.close()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert "Traceback" not in err, err


def test_stamp_helpers_roundtrip() -> None:
    for t in (0, 1, 999_999_999, 1_000_000_000, 123_456_789_012):
        assert stamp_to_ns(ns_to_stamp(t)) == t


def test_sampled_design_default_and_sample_time_parameter() -> None:
    """Default: discrete-time design for the plant's 2 kHz ZOH loop; sample_time validated, 0 =
    continuous-time design; a state period other than sample_time is reported on /diagnostics."""
    import pytest

    from panel_flutter_ros.control import design_lqr

    ns = "/t_ctl_sampled"
    with ros() as ctx:
        probe, ctl, sp = start(ctx, ns)
        try:
            s = probe.designs[-1]
            assert s["sample_time"] == 5e-4 and s["design_kind"].startswith("discrete-time")
            assert s["modes"] == 8 and s["q"] == 3e6 and "sampled-data" in s["boundary_kind"]
            ref = design_lqr(MODEL, "all", 410.0, 3e6, n_modes=8, sample_time=5e-4).require()
            np.testing.assert_allclose(np.asarray(s["gain"]), ref.gain, rtol=1e-12, atol=1e-12 * np.abs(ref.gain).max())
            for bad, words in ((-1e-4, ">= 0"), (float("nan"), "finite")):
                r = ctl.set_parameters([Parameter("sample_time", value=bad)])[0]
                assert not r.successful and words in r.reason, r.reason
            # states every 1 ms while the gain is designed for 0.5 ms: reported
            for k in range(1, 13):
                t = k * 1_000_000
                probe.state_pub.publish(state_msg(t, small_state(k)))
                wait_for(lambda t=t: t in answers(probe), 10, f"answer to the state at {t} ns")
            wait_for(lambda: ctl.diag.count("sample_time_mismatch") == 1, 10, "sample_time mismatch event")
            assert ctl.summary().state_period == pytest.approx(1e-3)
            r = ctl.set_parameters([Parameter("sample_time", value=0.0)])[0]
            assert r.successful, r.reason
            wait_for(lambda: probe.designs[-1]["sample_time"] == 0.0, 10, "continuous-time design summary")
            assert probe.designs[-1]["design_kind"] == "continuous-time"
            ref_c = design_lqr(MODEL, "all", 410.0, 3e6, n_modes=8).require()
            np.testing.assert_allclose(np.asarray(probe.designs[-1]["gain"]), ref_c.gain, rtol=1e-12,
                                       atol=1e-12 * np.abs(ref_c.gain).max())
        finally:
            sp.close()


def test_default_delay_compensated_law_and_controller_period() -> None:
    """The default design compensates one period of loop delay: u_k = -(G_x x_k + G_u u_{k-1}), exactly the
    control core's DelayedController; with controller_period_samples 2 only states stamped at multiples of
    1 ms are answered."""
    from panel_flutter_ros.control.delayed import DelayedController, LoopTiming, design_delayed_lqr

    ns = "/t_ctl_delay"
    with ros() as ctx:
        probe, _ctl, sp = start(ctx, ns, delay_samples=1)
        try:
            s = probe.designs[-1]
            assert s["delay_samples"] == 1 and s["controller_period"] == 1 and len(s["delay_gain"]) == 16
            ref = design_delayed_lqr(MODEL, "all", 410.0, 3e6, n_modes=8, timing=LoopTiming(5e-4, 1, 1))
            np.testing.assert_allclose(np.asarray(s["gain"]), ref.gain_x, rtol=1e-10, atol=1e-12)
            law = DelayedController(ref)
            for k in range(1, 6):
                t, x = k * 500_000, small_state(40 + k)
                probe.state_pub.publish(state_msg(t, x))
                wait_for(lambda t=t: t in answers(probe), 10, f"answer to the state at {t} ns")
                np.testing.assert_allclose(answers(probe)[t], law.step(x, sample=k), rtol=1e-9, atol=1e-12)
        finally:
            sp.close()
    with ros() as ctx:
        probe, _ctl, sp = start(ctx, "/t_ctl_period", delay_samples=1, controller_period_samples=2)
        try:
            for k in range(1, 7):
                t = k * 500_000
                probe.state_pub.publish(state_msg(t, small_state(60 + k)))
                if k % 2 == 0:
                    wait_for(lambda t=t: t in answers(probe), 10, f"answer to the state at {t} ns")
            assert sorted(answers(probe)) == [1_000_000, 2_000_000, 3_000_000]  # the odd stamps are not samples
        finally:
            sp.close()


def test_controller_answers_the_newest_state_not_a_queue() -> None:
    """A controller that could not keep up acts on the newest state (depth-1 input), never on queued old ones:
    states published while it was not spinning get one answer, to the last of them."""
    from rclpy.executors import SingleThreadedExecutor
    from test_plant_node import Probe

    ns = "/t_ctl_newest"
    with ros() as ctx:
        probe = Probe(ctx, ns)
        probe_spin = Spinner(ctx, probe)
        ctl = ControllerNode(namespace=ns, context=ctx,
                             parameter_overrides={"predict_boundary": False, "delay_samples": 0,
                                                  "state_source": "probe"})
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(ctl)
        try:
            wait_for(lambda: probe.state_pub.get_subscription_count() >= 1
                     and ctl.count_publishers(f"{ns}/state") >= 1, 20, "discovery")
            stamps = [k * 500_000 for k in range(1, 41)]
            for t in stamps:  # the controller is not spinning: these pile up in front of it
                probe.state_pub.publish(state_msg(t, small_state(t // 500_000)))
            wait_for(lambda: ctl.count_subscribers(f"{ns}/state") >= 1, 5, "graph")
            time.sleep(0.5)  # let DDS deliver everything to the controller's reader (depth 1 keeps the last)
            deadline = time.monotonic() + 10
            while ctl.commands == 0 and time.monotonic() < deadline:
                ex.spin_once(timeout_sec=0.05)
            for _ in range(20):
                ex.spin_once(timeout_sec=0.02)
            while stamps[-1] not in answers(probe) and time.monotonic() < deadline + 10:
                ex.spin_once(timeout_sec=0.02)
            got = sorted(answers(probe))
            # each answer is to the newest state delivered by then (on an idle machine: only the last one)
            assert got[-1] == stamps[-1] and len(got) < len(stamps) // 4, got
        finally:
            ex.remove_node(ctl)
            ctl.destroy_node()
            probe_spin.close()
