"""Sensors on the ROS graph (issue 12) over real DDS (loopback only), in-process nodes:

* the ``plant`` publishes ``sensors`` (JointState: channel names, SI values, the state stamps) and the
  latched ``sensors/layout``; a sample is exactly the layout's output of the published state; ``none``
  switches them off; a bad layout is rejected with the reason, the sensor parameters are read-only;
* the ``monitor``'s ``sensors`` estimator identifies from the channels alone (``monitor/angle_sensors``,
  its /diagnostics status); samples before the description, with a wrong count, unknown channel names
  or NaN are counted and ignored, and nothing non-finite is published;
* the ``controller`` with ``feedback: lqg``: bad parameters rejected with reasons; it answers every
  sensor sample (stamp echoed) with exactly the LQG's command; it sends nothing for sensors other than
  those it was designed for; in the combined deployment (``plant_controller``, lock-step, sim time) its
  commands are those of the offline suite.
"""

from __future__ import annotations

import os

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", "61")

import math

import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import Float64, String

# shared helpers (pytest puts test/ on sys.path)
from test_plant_node import Probe, Spinner, ros, wait_for

from panel_flutter_ros.control.feedback import controller_settings
from panel_flutter_ros.control.output_feedback import OutputFeedbackLaw, lqg_settings, output_feedback_from_settings
from panel_flutter_ros.interfaces.command import STAMP_LABEL_PREFIX
from panel_flutter_ros.interfaces.flight import FlightSample
from panel_flutter_ros.interfaces.sensors import SensorDescription
from panel_flutter_ros.interfaces.state import stamp_to_ns
from panel_flutter_ros.model.factory import build_model
from panel_flutter_ros.ros.controller import ControllerNode
from panel_flutter_ros.ros.messages import SensorMessage, flight_msg, sensor_description_msg
from panel_flutter_ros.ros.monitor import MonitorNode
from panel_flutter_ros.ros.params import ParameterError
from panel_flutter_ros.ros.plant import PlantNode
from panel_flutter_ros.ros.qos import LATCHED_QOS, STATE_QOS
from panel_flutter_ros.settings import check_values
from panel_flutter_ros.sim.plant import PlantSimulator, plant_settings
from panel_flutter_ros.sim.sensors import sensor_output
from panel_flutter_ros.sim.turbulence import disturbance_matrix
from panel_flutter_ros.suite import OfflineSuite

MODEL = build_model("ss_square")
BOUNDARY = 545.453258
DEEP = QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE)


class SensorProbe(Probe):
    """The plant probe plus the sensor topics and the monitor's sensors angle."""

    def __init__(self, ctx, ns: str):
        super().__init__(ctx, ns)
        self.samples: list[JointState] = []
        self.layouts: list[SensorDescription] = []
        self.angles: list[float] = []
        self.create_subscription(JointState, "sensors", self.samples.append, DEEP)
        self.create_subscription(String, "sensors/layout",
                                 lambda m: self.layouts.append(SensorDescription.from_json(m.data)), LATCHED_QOS)
        self.create_subscription(Float64, "monitor/angle_sensors", lambda m: self.angles.append(m.data), 1000)
        self.pub_samples = self.create_publisher(JointState, "sensors", STATE_QOS)
        self.pub_layout = self.create_publisher(String, "sensors/layout", LATCHED_QOS)
        self.pub_flight = self.create_publisher(FluidPressure, "dynamic_pressure", STATE_QOS)


def raw_sample(names: list[str], t_ns: int, values: np.ndarray) -> JointState:
    """A sensors message with any values (the suite's builder refuses non-finite ones, a faulty source does not)."""
    msg = JointState(name=list(names), position=[float(v) for v in values])
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(t_ns), 1_000_000_000)
    return msg


def echo(cmd) -> int | None:
    for d in cmd.layout.dim[1:]:
        if d.label.startswith(STAMP_LABEL_PREFIX):
            return int(d.label[len(STAMP_LABEL_PREFIX):])
    return None


def chain_description(**plant) -> tuple[PlantSimulator, SensorDescription]:
    sim = PlantSimulator(MODEL, check_values(plant_settings(MODEL), plant))
    return sim, sim.sensors.description(MODEL.config.name)


def lqg_values(**kw):
    p = {**check_values(controller_settings(MODEL, 508.6), {}), **check_values(lqg_settings(MODEL), {})}
    p.update(kw)
    return p


# ------------------------------------------------------------------------------------------ plant
def test_plant_publishes_exact_sensor_channels_and_their_description() -> None:
    ns = "/t_sens_plant"
    with ros() as ctx:
        probe = SensorProbe(ctx, ns)
        plant = PlantNode(namespace=ns, context=ctx, start=False, parameter_overrides={
            "lambda": 300.0, "turbulence_intensity": 0.0, "real_time_factor": 0.0, "stop_time": 0.05,
            "sensors.noise": 0.0})
        plant._request("impulse")  # a free response: u = 0, d = 0, so y = C_x(lambda) x exactly
        sp = Spinner(ctx, probe, plant)
        try:
            wait_for(lambda: plant.count_subscribers(f"{ns}/sensors") >= 1 and probe.layouts, 20, "subscription")
            plant.start()
            wait_for(lambda: len(probe.samples) >= 100 and len(probe.states) >= 100, 60, "100 samples")
            desc = probe.layouts[-1]
            assert desc.layout_name == "acc9" and desc.channel_names == [f"a{i}" for i in range(1, 10)]
            assert desc.units == ["m/s^2"] * 9 and desc.rate_hz == 2000.0 and desc.antialias_hz == 0.0
            states = {stamp_to_ns(m.header.stamp): m for m in probe.states}
            out = sensor_output(MODEL, plant.sim.sensors.sensors, 300.0, plant.sim.layout.E, plant.sim.struct.F_d)
            checked = 0
            for m in probe.samples:
                assert list(m.name) == desc.channel_names and not len(m.velocity) and not len(m.effort)
                s = states[stamp_to_ns(m.header.stamp)]  # sensor samples share the state stamps
                x = np.concatenate([s.position, s.velocity])
                expect = out(x[None])[0]
                np.testing.assert_allclose(m.position, expect, rtol=1e-9, atol=1e-12 * np.abs(expect).max())
                checked += np.abs(expect).max() > 0
            assert checked >= 99
            # the sensor parameters are fixed at start
            res = plant.set_parameters([Parameter("sensors.noise", value=0.1)])[0]
            assert not res.successful
        finally:
            sp.close()
            probe.destroy_node()


def test_plant_sensor_layout_checked_and_none_switches_them_off() -> None:
    with ros() as ctx:
        with pytest.raises(ParameterError, match=r"sensors\.layout.*not found.*acc9"):
            PlantNode(namespace="/t_sens_bad", context=ctx, start=False,
                      parameter_overrides={"sensors.layout": "acc99"})
        with pytest.raises(ParameterError, match=r"sensors\.noise_kind"):
            PlantNode(namespace="/t_sens_bad", context=ctx, start=False,
                      parameter_overrides={"sensors.noise_kind": "loud"})
        plant = PlantNode(namespace="/t_sens_none", context=ctx, start=False,
                          parameter_overrides={"sensors.layout": "none"})
        try:
            assert plant.sim.sensors is None and plant.count_publishers("/t_sens_none/sensors") == 0
        finally:
            plant.destroy_node()


# ------------------------------------------------------------------------------------------ monitor
LOST = range(3150, 3152)  # sensor samples the monitor test does not send (after the estimates it checks)


def test_monitor_sensors_estimator_and_bad_sensor_input() -> None:
    ns = "/t_sens_mon"
    lam = 0.6 * BOUNDARY
    sim, desc = chain_description(**{"lambda": lam, "sensors.calibration_time": 0.1})
    T, Y = [], []
    for _ in range(3200):
        y = sim.sensor_sample()
        T.append(sim.t_ns)
        Y.append(y)
        sim.advance()
    desc = sim.sensors.description(MODEL.config.name)  # calibrated
    with ros() as ctx:
        probe = SensorProbe(ctx, ns)
        mon = MonitorNode(namespace=ns, context=ctx, parameter_overrides={
            "stale_timeout": 600.0, "sensors.window": 0.5, "warning_source": "all", "state_source": "probe"})
        sp = Spinner(ctx, probe, mon)
        try:
            wait_for(lambda: mon.count_subscribers(f"{ns}/sensors") >= 1, 20, "monitor subscription")
            sm = SensorMessage(desc.channel_names)
            probe.pub_samples.publish(sm.fill(0, Y[0]))  # before the description: ignored, counted
            wait_for(lambda: mon._sensors_early == 1, 20, "the early sample")
            probe.pub_layout.publish(sensor_description_msg(desc))
            wait_for(lambda: mon._sensor_reader is not None, 20, "the description")
            bad = SensorMessage(["a1", "a2", "a3", "a4", "a5", "a6", "a7", "a8", "zz"])
            for k, (t, y) in enumerate(zip(T, Y, strict=True)):
                if k == 500:
                    probe.pub_samples.publish(SensorMessage(desc.channel_names[:-1]).fill(t, y[:-1]))  # length
                    probe.pub_samples.publish(bad.fill(t, y))  # unknown channel name
                    probe.pub_samples.publish(raw_sample(desc.channel_names, t, np.full(9, np.nan)))  # NaN
                    probe.pub_samples.publish(sm.fill(t, np.full(9, 1e30)))  # beyond any panel's response
                if k % 20 == 0 or k == len(T) - 1:  # the stamped flight condition, as the plant at 100 Hz
                    probe.pub_flight.publish(flight_msg(FlightSample(t, float(MODEL.flight(lam).q))))
                if k in LOST:
                    continue  # lost in transport: counted, not silent
                probe.pub_samples.publish(sm.fill(t, y))
                if k % 400 == 399:
                    wait_for(lambda k=k: mon._sensor_samples >= k - 50, 30, "the monitor to keep up")
            wait_for(lambda: mon._sensor_samples >= len(T) - len(LOST) and mon.pipeline.pending == 0, 60,
                     "every sample")
            wait_for(lambda: len(mon.history("sensors")) >= 8, 60, "sensors estimates")
            reader = mon._sensor_reader
            assert reader.rejected_by_kind == {"length": 1, "names": 1, "nonfinite": 1, "range": 1}, \
                reader.rejected_by_kind
            assert mon.pipeline.sensor_losses.missing == len(LOST) and mon.pipeline.sensor_losses.gaps == 1
            est = mon.history("sensors")
            angles = [e.angle_deg for e in est]
            model_angle = mon.last_estimate("model").angle_deg
            assert abs(np.median(angles) - model_angle) < 4.0, (angles, model_angle)
            assert mon.data_estimator.samples == 0  # no state: sensors only
            wait_for(lambda: len(probe.angles) >= 8, 20, "monitor/angle_sensors")
            assert all(math.isfinite(a) for a in probe.angles)
            wait_for(lambda: any(d[0] == f"{ns}/monitor: sensors estimator"
                                 and d[-1].get("samples_missing") == str(len(LOST)) for d in list(probe.diag)), 30,
                     "the sensors estimator status with the loss")
            *_, values = [d for d in probe.diag if d[0] == f"{ns}/monitor: sensors estimator"][-1]
            assert values["rejected_names"] == "1" and values["samples_before_layout"] == "1"
            assert values["rejected_range"] == "1" and values["samples_missing"] == str(len(LOST))
            assert "acc9" in values["sensors"] and min(abs(float(values["angle_deg"]) - a) for a in angles) < 1e-3
        finally:
            sp.close()
            probe.destroy_node()


# ------------------------------------------------------------------------------------------ controller
def test_lqg_controller_parameters_rejected_with_reasons() -> None:
    with ros() as ctx:
        for over, word in (({"feedback": "kalman"}, "feedback"), ({"feedback": "lqg", "lqg.sensors": "acc99"},
                                                                  r"lqg\.sensors.*not found"),
                           ({"feedback": "lqg", "lqg.antialias_hz": 0.0}, "anti-alias"),
                           ({"feedback": "lqg", "lqg.modes": 0}, r"lqg\.modes")):
            with pytest.raises(ParameterError, match=word):
                ControllerNode(namespace="/t_lqg_bad", context=ctx, parameter_overrides={"predict_boundary": False,
                                                                                         **over})
        ctl = ControllerNode(namespace="/t_lqg_bad", context=ctx,
                             parameter_overrides={"predict_boundary": False, "feedback": "lqg", "lqg.schedule": False})
        try:
            for name, value in (("lqg.modes", 1000), ("lqg.noise_fraction", 0.0), ("feedback", "state"),
                                ("lqg.sensors", "strain9")):
                res = ctl.set_parameters([Parameter(name, value=value)])[0]
                assert not res.successful and res.reason, name
        finally:
            ctl.destroy_node()


def test_lqg_controller_answers_every_sensor_sample_exactly() -> None:
    ns = "/t_lqg_ans"
    over = {"predict_boundary": False, "feedback": "lqg", "lqg.schedule": False, "state_source": "probe"}
    _, desc = chain_description(**{"sensors.antialias_hz": 400.0})
    wrong = SensorDescription.from_json(desc.to_json().replace('"antialias_hz": 400.0', '"antialias_hz": 0.0'))
    fb = output_feedback_from_settings(MODEL, lqg_values(**over), disturbance_matrix(MODEL, 4))
    law = OutputFeedbackLaw(fb)
    rng = np.random.default_rng(3)
    Y = rng.normal(0.0, 1.0, (60, 9))
    with ros() as ctx:
        probe = SensorProbe(ctx, ns)
        ctl = ControllerNode(namespace=ns, context=ctx, parameter_overrides=over)
        sp = Spinner(ctx, probe, ctl)
        try:
            wait_for(lambda: ctl.count_subscribers(f"{ns}/sensors") >= 1 and probe.designs, 30, "subscription")
            d = probe.designs[-1]
            assert d["feedback"] == "lqg" and d["sensors"] == "acc9" and d["antialias_hz"] == 400.0
            topics_in = {sub.topic_name for sub in ctl.subscriptions}
            assert f"{ns}/sensors" in topics_in and f"{ns}/state" not in topics_in  # sensors only
            sm = SensorMessage(desc.channel_names)
            probe.pub_layout.publish(sensor_description_msg(wrong))  # not the sensors it was designed for
            wait_for(lambda: "anti-alias" in ctl._sensor_problem, 20, "the mismatch")
            probe.pub_samples.publish(sm.fill(0, Y[0]))
            wait_for(lambda: ctl.sensor_reader.accepted == 1, 20, "the sample")
            assert not probe.commands
            probe.pub_layout.publish(sensor_description_msg(desc))
            wait_for(lambda: not ctl._sensor_problem, 20, "the matching description")
            period = 500_000
            expect = {}
            for k in range(1, len(Y)):
                t = k * period
                if k == 30:
                    probe.pub_samples.publish(raw_sample(desc.channel_names, t, np.full(9, np.inf)))  # not answered
                    probe.pub_samples.publish(sm.fill(t, np.full(9, 1e30)))  # beyond physical bounds: neither
                probe.pub_samples.publish(sm.fill(t, Y[k]))
                expect[t] = law.command(Y[k], t)
                wait_for(lambda t=t: any(echo(c) == t for c in list(probe.commands)), 20, f"the answer to {t}")
            got = {echo(c): np.asarray(c.data) for c in probe.commands}
            assert sorted(got) == sorted(expect)
            for t, u in expect.items():
                np.testing.assert_allclose(got[t], u, rtol=0, atol=1e-9 * max(1.0, np.abs(u).max()))
            assert ctl.sensor_reader.rejected_by_kind == {"nonfinite": 1, "range": 1}
            # a missing sample restarts the estimate (the recursion keeps the commands in flight)
            t = (len(Y) + 5) * period
            probe.pub_samples.publish(sm.fill(t, Y[1]))
            wait_for(lambda: ctl.output_law.gaps == 1, 20, "the gap")
        finally:
            sp.close()
            probe.destroy_node()


def test_plant_controller_lqg_lock_step_equals_the_offline_suite() -> None:
    """The combined deployment with feedback lqg (the default scheduled design) in lock-step, sim time: the
    plant hands each sensor sample to the LQG in-process; its commands are those of OfflineSuite."""
    from panel_flutter_ros.ros.plant_controller import build

    ns = "/t_lqg_pc"
    plant = {"lambda": 400.0, "lock_step": True, "real_time_factor": 0.0, "stop_time": 0.15,
             "sensors.antialias_hz": 400.0, "turbulence_seed": 5}
    ctl_over = {"predict_boundary": False, "feedback": "lqg"}
    fb = output_feedback_from_settings(MODEL, lqg_values(**ctl_over), disturbance_matrix(MODEL, 4))
    suite = OfflineSuite(MODEL, plant=plant, lqg=fb)
    suite.run(0.15)
    expect = dict(suite.commands)
    with ros() as ctx:
        probe = SensorProbe(ctx, ns)
        ctl, pl = build(ns, plant, ctl_over, context=ctx)
        sp = Spinner(ctx, probe, ctl, pl)
        try:
            wait_for(lambda: pl.sim.finished, 120, "the run")
            wait_for(lambda: len({echo(c) for c in probe.commands}) >= len(expect), 30, "every command")
            got = {echo(c): np.asarray(c.data) for c in probe.commands}
            assert len(expect) == 300 and set(expect) <= set(got)
            worst = max(np.abs(got[t] - u).max() for t, u in expect.items())
            assert worst <= 1e-9 * max(np.abs(u).max() for u in expect.values()), worst
            assert pl.sim.commands.stats.late == 0 and pl.sim.commands.stats.rejected == 0
            wait_for(lambda: probe.designs, 20, "the design summary")
            d = probe.designs[-1]
            assert d["feedback"] == "lqg" and "scheduled" in d["filter_schedule"]
        finally:
            sp.close()
            probe.destroy_node()
