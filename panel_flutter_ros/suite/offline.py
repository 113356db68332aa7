"""Plant + controller + monitor, lock-step, without ROS (see the package docstring).

Per state period, as the nodes do in lock-step: the plant's state at ``t_k`` (and its sensor sample,
when the plant has sensors) goes to the controller (a command if ``t_k`` is a controller sample,
answering that stamp, received at ``t_k``: a state-feedback law on the state, an output-feedback
(LQG) law on the sensor sample with the lambda in effect) and to the monitor pipeline with the
flight condition (at ``pressure_rate``), the sensors' description and what the plant applied (at
``applied_rate``); then the plant advances one period. The results are the monitor's outputs and
the plant's response, in sim time.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..control.delayed import DelayedGain
from ..control.feedback import FeedbackLaw, summarize
from ..control.output_feedback import OutputFeedback, OutputFeedbackLaw, summarize_lqg
from ..interfaces.command import AppliedCommand
from ..interfaces.flight import FlightSample
from ..model.panel import PanelModel
from ..monitoring.pipeline import MonitorPipeline, PipelineOutput
from ..settings import check_values
from ..sim.plant import PlantSimulator, plant_settings

__all__ = ["OfflineSuite", "SuiteRecord"]


@dataclass
class SuiteRecord:
    """What a run produced: the monitor's output, and per state period the sim time [s], lambda and max |w| [m]."""

    output: PipelineOutput = field(default_factory=PipelineOutput)
    t: list[float] = field(default_factory=list)
    lam: list[float] = field(default_factory=list)
    w_max: list[float] = field(default_factory=list)
    held_at: float | None = None

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return np.asarray(self.t), np.asarray(self.lam), np.asarray(self.w_max)


class OfflineSuite:
    """One panel, optionally a controller, a monitor; :meth:`run` advances and records.

    ``plant``: plant settings (defaults :func:`~panel_flutter_ros.sim.plant.plant_settings`; the
    loop timing ``controller_period_samples`` / ``delay_samples`` is taken from ``gain`` or ``lqg``
    when given); ``gain``: a state-feedback design, ``lqg``: an output-feedback design on the plant's
    sensors (at most one; None: open loop, no controller); ``monitor``: monitor settings (None: no
    monitor). ``controller_enabled`` false: the controller answers with 0 V. The plant's sensors
    (``sensors.*`` plant settings, default ``acc9``) feed the LQG and the monitor's sensors estimator;
    ``monitor_states`` false: the monitor gets no state, only the sensors (a test article).
    """

    def __init__(self, model: PanelModel, *, plant: Mapping[str, Any] | None = None, gain: DelayedGain | None = None,
                 monitor: Mapping[str, Any] | None = None, controller_enabled: bool = True, v_max: float | None = None,
                 lqg: OutputFeedback | None = None, monitor_states: bool = True):
        if gain is not None and lqg is not None:
            raise ValueError("give a state-feedback gain or an output-feedback (lqg) design, not both")
        values = dict(plant or {})
        timing = gain.timing if gain is not None else lqg.timing if lqg is not None else None
        if timing is not None:
            values.setdefault("controller_period_samples", timing.controller_period_samples)
            values.setdefault("delay_samples", timing.delay_samples)
        values.setdefault("lock_step", True)
        values.setdefault("real_time_factor", 0.0)
        self.model = model
        self.sim = PlantSimulator(model, check_values(plant_settings(model), values))
        self.law = None if gain is None else FeedbackLaw(gain, enabled=controller_enabled, v_max=v_max)
        self.output_law = None if lqg is None else OutputFeedbackLaw(lqg, enabled=controller_enabled, v_max=v_max)
        if lqg is not None:
            ch = self.sim.sensors
            if ch is None:
                raise ValueError("an output-feedback controller needs the plant's sensors (sensors.layout)")
            if ch.sensors.channel_names != lqg.sensors.channel_names:
                raise ValueError(f"the LQG is designed for the channels {lqg.sensors.channel_names}, the plant "
                                 f"measures {ch.sensors.channel_names}")
        self.pipeline = None if monitor is None else MonitorPipeline(model, monitor)
        if self.pipeline is not None and self.law is not None:
            self.pipeline.set_design(summarize(model, gain, enabled=controller_enabled, v_max=self.law.v_max,
                                               generation=0))
        if self.pipeline is not None and self.output_law is not None:
            self.pipeline.set_design(summarize_lqg(model, lqg, enabled=controller_enabled,
                                                   v_max=self.output_law.v_max, generation=0))
        self.monitor_states = bool(monitor_states)
        self._generation = 0
        self._calibrated = None
        self.sensor_samples = 0
        self.commands: list[tuple[int, np.ndarray]] = []  # (stamp, voltages) of the output-feedback law
        p = self.sim.p
        self._next_flight = 0
        self._next_applied = 0
        self._flight_ns = int(1e9 / float(p["pressure_rate"]))
        self._applied_ns = int(1e9 / float(p["applied_rate"])) if float(p["applied_rate"]) > 0 else 0

    def run(self, seconds: float, *, block: int = 200, on_block: Callable[[SuiteRecord], bool] | None = None,
            record: SuiteRecord | None = None) -> SuiteRecord:
        """Advance ``seconds`` of sim time (the monitor processes in blocks of ``block`` states);
        ``on_block(record) -> True`` stops early."""
        rec = SuiteRecord() if record is None else record
        sim, pipe, law, olaw = self.sim, self.pipeline, self.law, self.output_law
        n = self.model.n_dof
        wmask = self.model.translation_mask
        steps = round(seconds * 1e9 / sim.period_ns)
        T: list[int] = []
        X: list[np.ndarray] = []
        TS: list[int] = []
        Y: list[np.ndarray] = []
        for _ in range(steps):
            t = sim.t_ns
            x = sim.x.copy()
            y = sim.sensor_sample()
            sim.commands.published(t)
            if pipe is not None and t >= self._next_flight:
                pipe.add_flight(FlightSample(t, float(self.model.flight(sim.lambda_at(t)).q)))
                self._next_flight = t + self._flight_ns
            ch = sim.sensors
            if pipe is not None and ch is not None and self._calibrated is not ch.calibrated:
                if TS:  # samples before the new description belong to the old one
                    pipe.feed_sensors(TS, np.asarray(Y))
                    TS, Y = [], []
                pipe.set_sensors(ch.description(self.model.config.name, self._generation))
                self._generation += 1
                self._calibrated = ch.calibrated
            if law is not None:
                u = law.command(x, t)
                if u is not None:
                    sim.commands.submit(u, t, t)
            if olaw is not None and y is not None:
                u = olaw.command(y, t, sim.lambda_at(t))
                if u is not None:
                    sim.commands.submit(u, t, t)
                    self.commands.append((t, u))
            T.append(t)
            X.append(x)
            if y is not None:
                TS.append(t)
                Y.append(y)
                self.sensor_samples += 1
            rec.t.append(t * 1e-9)
            rec.lam.append(sim.lam)
            rec.w_max.append(float(np.max(np.abs(x[:n][wmask]))))
            sim.advance()
            if pipe is not None and self._applied_ns and sim.applied_ns >= self._next_applied:
                pipe.add_applied(AppliedCommand(sim.applied_ns, sim.applied.copy()))
                self._next_applied = sim.applied_ns + self._applied_ns
            if sim.held and rec.held_at is None:
                rec.held_at = sim.t_ns * 1e-9
            if len(T) >= block:
                if pipe is not None:
                    self._feed(T, X, TS, Y)
                    rec.output.extend(pipe.process())
                T, X, TS, Y = [], [], [], []
                if on_block is not None and on_block(rec):
                    break
        if T and pipe is not None:
            self._feed(T, X, TS, Y)
            rec.output.extend(pipe.process())
        return rec

    def _feed(self, T: list[int], X: list[np.ndarray], TS: list[int], Y: list[np.ndarray]) -> None:
        pipe = self.pipeline
        if self.monitor_states:
            pipe.feed(T, np.asarray(X))
        if TS:
            pipe.feed_sensors(TS, np.asarray(Y))
