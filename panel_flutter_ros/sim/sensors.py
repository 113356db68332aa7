"""Measurements from simulated states: virtual sensor channels with noise, anti-alias filter, sampling.

Channel values come from the plant state ``x = [W; W']`` and the inputs acting at the sample
instant through :meth:`~panel_flutter_ros.model.sensors.SensorModel.state_output`::

    y = C_x x + D_u u + D_f d,     C_x = [C_d - C_a M^-1 K(lam), C_v - C_a M^-1 C(lam)],
                                   D_u = C_a M^-1 E,  D_f = C_a M^-1 F_d

**Acceleration** (``W''``) is taken from the equations of motion at the sample instant,
``M W'' = -C W' - K W + E u + F_d d`` — exact for the zero-order-hold plant (the state equation
holds at every instant; the piecewise-constant inputs make ``W''`` jump at step boundaries). The
convention: a sample at ``t_k`` sees the inputs that were acting just **before** ``t_k`` (the
command and disturbance held over the step ending at ``t_k``, the left limit), as a real
acquisition samples before the controller answers — so an output-feedback controller that answers
``y_k`` with ``u_k`` has no algebraic loop. Displacement, velocity and strain channels have no
feedthrough.

Noise: white Gaussian, independent per channel, seeded (``numpy.random.default_rng(seed)``),
added to the **sampled** output (sensor and converter noise after the anti-alias filter). Its
standard deviation is either ``noise_fraction`` times the channel's RMS response
(``reference_rms``; :func:`measure` uses the RMS of the clean record) or absolute (``noise_std``,
SI units per channel).

Anti-alias filter (optional): a Butterworth low-pass of ``antialias_order`` at
``antialias_hz``, applied causally at the state rate before sampling (``scipy.signal`` SOS form,
filter state kept across calls). Sampling: every ``rate_divisor``-th state sample (an integer
divisor of the state rate).
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.signal as ss

from ..analysis.statespace import discretize, state_matrices
from ..control.lqg import AntiAlias
from ..interfaces.sensors import NOISE_KINDS, SensorDescription
from ..model.panel import PanelModel
from ..model.sensors import SensorLayoutError, SensorModel, sensor_matrices
from ..settings import Setting


@dataclass(frozen=True)
class SensorOutput:
    """``y = Cx x + Du u + Df d`` at one flight condition (see the module docstring)."""

    Cx: np.ndarray  # (n_ch, 2 n_dof)
    Du: np.ndarray  # (n_ch, n_u)
    Df: np.ndarray  # (n_ch, n_d)
    lam: float

    def __call__(self, X: np.ndarray, U: np.ndarray | None = None, D: np.ndarray | None = None) -> np.ndarray:
        """Clean channels (k, n_ch) for states X (k, 2 n_dof) and held inputs U (k, n_u), D (k, n_d)."""
        Y = np.asarray(X) @ self.Cx.T
        if U is not None and self.Du.shape[1]:
            Y = Y + np.asarray(U) @ self.Du.T
        if D is not None and self.Df.shape[1]:
            Y = Y + np.asarray(D) @ self.Df.T
        return Y


def sensor_output(model: PanelModel, sensors: SensorModel, lam: float, E: np.ndarray | None = None,
                  F_d: np.ndarray | None = None) -> SensorOutput:
    """Output matrices at ``lam`` for patch loads ``E`` (n_dof, n_u) and disturbance loads ``F_d`` (n_dof, n_d)."""
    n = model.n_dof
    E = np.zeros((n, 0)) if E is None else np.asarray(E, float)
    F_d = np.zeros((n, 0)) if F_d is None else np.asarray(F_d, float)
    M, C, K = model.matrices(lam)
    Cx, D = sensors.state_output(M, C, K, np.hstack([E, F_d]))
    return SensorOutput(Cx, D[:, : E.shape[1]], D[:, E.shape[1] :], float(lam))


class VirtualSensors:
    """Streaming measurement chain: clean channels -> anti-alias filter -> sampling -> noise.

    ``state_rate_hz`` rate of the states passed to :meth:`process`; ``rate_divisor`` keeps every
    k-th one (output rate ``state_rate_hz / rate_divisor``). Noise per channel: ``noise_std`` (SI)
    or ``noise_fraction`` x ``reference_rms`` (set it with :meth:`calibrate`). ``seed`` fixes the noise.
    """

    def __init__(self, sensors: SensorModel, output: SensorOutput, state_rate_hz: float, *, rate_divisor: int = 1,
                 noise_fraction: float = 0.0, noise_std: np.ndarray | None = None,
                 reference_rms: np.ndarray | None = None, antialias_hz: float | None = None,
                 antialias_order: int = 4, seed: int = 0):
        if not (np.isfinite(state_rate_hz) and state_rate_hz > 0):
            raise ValueError(f"state rate must be positive [Hz], got {state_rate_hz}")
        if isinstance(rate_divisor, bool) or int(rate_divisor) != rate_divisor or rate_divisor < 1:
            raise ValueError(f"rate_divisor must be an integer >= 1 (output rate = state rate / divisor), "
                             f"got {rate_divisor!r}")
        if not (np.isfinite(noise_fraction) and noise_fraction >= 0):
            raise ValueError(f"noise_fraction must be >= 0, got {noise_fraction}")
        self.sensors = sensors
        self.output = output
        self.n = sensors.n_channels
        self.state_rate_hz = float(state_rate_hz)
        self.rate_divisor = int(rate_divisor)
        self.noise_fraction = float(noise_fraction)
        self.noise_std = None if noise_std is None else self._per_channel(noise_std, "noise_std")
        self.reference_rms = None if reference_rms is None else self._per_channel(reference_rms, "reference_rms")
        self.seed = int(seed)
        self.sos = None
        if antialias_hz is not None:
            nyq = self.state_rate_hz / 2
            if not 0 < antialias_hz < nyq:
                raise ValueError(f"anti-alias cutoff must be in (0, {nyq:g}) Hz (the state rate's Nyquist), "
                                 f"got {antialias_hz}")
            self.sos = ss.butter(int(antialias_order), antialias_hz, fs=self.state_rate_hz, output="sos")
        self.antialias_hz = antialias_hz
        self.reset()

    def _per_channel(self, v: np.ndarray | float, what: str) -> np.ndarray:
        a = np.broadcast_to(np.asarray(v, dtype=float), (self.n,)).copy()
        if not np.all(np.isfinite(a)) or np.any(a < 0):
            raise ValueError(f"{what} must be finite and >= 0 per channel")
        return a

    @property
    def output_rate_hz(self) -> float:
        return self.state_rate_hz / self.rate_divisor

    def reset(self) -> None:
        """Restart: filter state, sampling phase and noise generator (re-seeded)."""
        self._zi = None if self.sos is None else np.zeros((self.sos.shape[0], 2, self.n))
        self._phase = 0
        self._count = 0
        self.rng = np.random.default_rng(self.seed)

    def calibrate(self, rms: np.ndarray) -> None:
        """Set the per-channel RMS response [SI] that ``noise_fraction`` refers to."""
        self.reference_rms = self._per_channel(rms, "reference_rms")

    def set_output(self, output: SensorOutput) -> None:
        """New output matrices (a new flight condition: accelerations depend on K(lam), C(lam))."""
        if output.Cx.shape[0] != self.n:
            raise ValueError("output matrices for a different number of channels")
        self.output = output

    def noise_levels(self) -> np.ndarray:
        """Noise standard deviation per channel [SI]."""
        if self.noise_std is not None:
            return self.noise_std
        if self.noise_fraction == 0:
            return np.zeros(self.n)
        if self.reference_rms is None:
            raise ValueError("relative noise needs the channels' RMS response: call calibrate(rms) first")
        return self.noise_fraction * self.reference_rms

    def filtered(self, X: np.ndarray, U: np.ndarray | None = None, D: np.ndarray | None = None) -> np.ndarray:
        """Clean channels through the anti-alias filter at the state rate (k, n_ch); advances the filter state."""
        Y = self.output(X, U, D)
        if self.sos is not None:
            Y, self._zi = ss.sosfilt(self.sos, Y, axis=0, zi=self._zi)
        return Y

    def process(self, X: np.ndarray, U: np.ndarray | None = None,
                D: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """States (k, 2 n_dof) at the state rate and held inputs -> (state-sample indices (j,), channels (j, n_ch)).

        Indices count states since :meth:`reset` (the stamp is ``index / state_rate_hz``).
        """
        X = np.atleast_2d(np.asarray(X, float))
        k = X.shape[0]
        Y = self.filtered(X, None if U is None else np.atleast_2d(U), None if D is None else np.atleast_2d(D))
        idx = np.arange(self._count, self._count + k)
        keep = (idx % self.rate_divisor) == 0
        self._count += k
        Ys = Y[keep]
        sigma = self.noise_levels()
        if np.any(sigma > 0):
            Ys = Ys + self.rng.standard_normal(Ys.shape) * sigma
        return idx[keep], Ys


@dataclass
class Measurement:
    """A sampled record: ``t`` (k,) [s], ``y`` (k, n_ch) noisy channels, ``clean`` without noise (same
    samples, after the filter), ``noise_std`` (n_ch,), names and SI units."""

    t: np.ndarray
    y: np.ndarray
    clean: np.ndarray
    noise_std: np.ndarray
    names: list[str]
    units: list[str]

    @property
    def rate_hz(self) -> float:
        return 1.0 / float(self.t[1] - self.t[0]) if len(self.t) > 1 else float("nan")


def measure(sensors: SensorModel, output: SensorOutput, X: np.ndarray, state_rate_hz: float, *,
            U: np.ndarray | None = None, D: np.ndarray | None = None, noise_fraction: float = 0.0,
            noise_std: np.ndarray | None = None, rate_divisor: int = 1, antialias_hz: float | None = None,
            antialias_order: int = 4, seed: int = 0) -> Measurement:
    """Measure a whole record: relative noise refers to the RMS of the record's clean (filtered, sampled) channels."""
    vs = VirtualSensors(sensors, output, state_rate_hz, rate_divisor=rate_divisor, noise_fraction=noise_fraction,
                        noise_std=noise_std, antialias_hz=antialias_hz, antialias_order=antialias_order, seed=seed)
    Y = vs.filtered(X, U, D)
    idx = np.arange(len(Y))
    keep = idx % vs.rate_divisor == 0
    clean = Y[keep]
    if noise_std is None:
        vs.calibrate(np.sqrt(np.mean(clean**2, axis=0)))
    sigma = vs.noise_levels()
    y = clean + vs.rng.standard_normal(clean.shape) * sigma
    return Measurement(idx[keep] / state_rate_hz, y, clean, sigma, sensors.channel_names, sensors.units)


# --------------------------------------------------------------------------------------------- record


@dataclass
class Record:
    """A simulated run sampled every ``dt`` [s]: states ``x`` (k, 2 n_dof) at ``t`` (k,), the held
    inputs acting just before each sample ``u`` (k, n_u) [V] and ``d`` (k, n_d), and the commands
    the controller issued ``command`` (k, n_u) (None open loop)."""

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    d: np.ndarray
    command: np.ndarray | None = None
    # where the run ends (sample n_samples): state and held inputs, to continue it (e.g. on a lambda ramp)
    x_end: np.ndarray | None = None
    u_end: np.ndarray | None = None
    d_end: np.ndarray | None = None


def simulate(model: PanelModel, lam: float, E: np.ndarray, F_d: np.ndarray, disturbance: Callable[[int], np.ndarray],
             n_samples: int, dt: float, n_sub: int = 1, *, x0: np.ndarray | None = None,
             controller: Callable[[np.ndarray], np.ndarray] | None = None,
             measure_fn: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray] | None = None,
             delay: int = 0, intensity: float = 1.0, u_held0: np.ndarray | None = None,
             d_held0: np.ndarray | None = None) -> Record:
    """Exact ZOH simulation of ``M W'' + C W' + K W = E u + F_d (intensity d)`` at ``lam`` (test and study helper).

    Sample period ``dt`` [s] split into ``n_sub`` internal steps (the disturbance changes every
    internal step: ``disturbance(n_sub)`` returns the next (n_sub, n_d) values, unit variance; the
    command is held over the whole sample period). Closed loop: ``controller(y_k) -> u_k`` with
    ``y_k = measure_fn(x_k, u_held, d_held)`` (default: the state itself); ``u_k`` is applied from
    sample ``k + delay`` on (a loop delay of ``delay`` samples; 0 V before). Returns the record of
    the samples ``0 .. n_samples - 1``; ``x_end``, ``u_end``, ``d_end`` continue it (pass them as
    ``x0``, ``u_held0``, ``d_held0`` — the held disturbance in unit-variance units — of the next run).
    """
    n2 = 2 * model.n_dof
    nu, nd = E.shape[1], F_d.shape[1]
    S, B = state_matrices(model, lam, np.hstack([E, intensity * F_d]))
    Ad, Bd = discretize(S, B, dt / n_sub)
    Bu, Bf = Bd[:, :nu], Bd[:, nu:]
    # one sample period: x+ = A_N x + B_uN u + sum_j A^(N-1-j) Bf d_j
    A_N = np.linalg.matrix_power(Ad, n_sub)
    B_uN = sum(np.linalg.matrix_power(Ad, j) @ Bu for j in range(n_sub))
    Bf_j = np.hstack([np.linalg.matrix_power(Ad, n_sub - 1 - j) @ Bf for j in range(n_sub)])
    x = np.zeros(n2) if x0 is None else np.asarray(x0, float).copy()
    X = np.empty((n_samples, n2))
    Uh = np.zeros((n_samples, nu))
    Dh = np.zeros((n_samples, nd))
    cmds = np.zeros((n_samples, nu)) if controller is not None else None
    pipe = [np.zeros(nu) for _ in range(delay)]
    u_held = np.zeros(nu) if u_held0 is None else np.asarray(u_held0, float).copy()
    d_held = np.zeros(nd) if d_held0 is None else np.asarray(d_held0, float).copy()
    for k in range(n_samples):
        X[k], Uh[k], Dh[k] = x, u_held, d_held * intensity
        if controller is not None:
            y = x if measure_fn is None else measure_fn(x, u_held, d_held * intensity)
            cmd = np.asarray(controller(y), float)
            cmds[k] = cmd
            pipe.append(cmd)
            u = pipe.pop(0)
        else:
            u = np.zeros(nu)
        d = disturbance(n_sub) if nd else np.zeros((n_sub, 0))
        x = A_N @ x + B_uN @ u + Bf_j @ d.reshape(-1)
        u_held, d_held = u, d[-1] if nd else d_held
        if not np.all(np.isfinite(x)):
            raise FloatingPointError(f"simulation diverged to a non-finite state at sample {k + 1}")
    return Record(np.arange(n_samples) * dt, X, Uh, Dh, cmds, x, u_held, d_held)


# --------------------------------------------------------------------------------------------- plant chain

#: ``sensors.layout`` value that switches the virtual sensors off
NO_SENSORS = "none"


def sensor_settings() -> dict[str, Setting]:
    """The plant's sensor settings (ROS parameters ``sensors.*`` of the ``plant`` node; fixed at start:
    sensors are glued to the panel)."""
    return {
        "sensors.layout": Setting("acc9", "sensor layout: an embedded name (acc4, acc9, acc16, strain9), a layout "
                                  f"YAML file, or '{NO_SENSORS}' (no sensors topic)", read_only=True),
        "sensors.noise": Setting(0.05, "sensor noise: a fraction of each channel's RMS response (noise_kind "
                                 "relative) or the standard deviation in SI channel units (absolute)", lo=0.0,
                                 read_only=True),
        "sensors.noise_kind": Setting("relative", "how sensors.noise is given", choices=NOISE_KINDS, read_only=True),
        "sensors.calibration_time": Setting(1.0, "relative noise: the channels' RMS response is measured over this "
                                            "first part of the run (sim time, running estimate until then), then "
                                            "fixed", "s", lo=0.0, lo_open=True, hi=3600.0, read_only=True),
        "sensors.antialias_hz": Setting(0.0, "cutoff of the analog Butterworth anti-alias low-pass before sampling, "
                                        "simulated exactly with the plant (0: none)", "Hz", lo=0.0, hi=1e6,
                                        read_only=True),
        "sensors.antialias_order": Setting(4, "order of the anti-alias low-pass", lo=1, hi=8, read_only=True),
        "sensors.rate_divisor": Setting(1, "sample the sensors at every k-th state (stamps multiple of k state "
                                        "periods; rate = publish_rate / k)", lo=1, hi=1000, read_only=True),
        "sensors.seed": Setting(0, "seed of the sensor noise (re-seeded on reset)", lo=0, read_only=True),
    }


def sensors_enabled(p: Mapping[str, Any]) -> bool:
    return str(p["sensors.layout"]).strip().lower() != NO_SENSORS


def bind_layout(model: PanelModel, p: Mapping[str, Any]) -> SensorModel | None:
    """The settings' layout bound to the panel (None: sensors off); raises SensorLayoutError."""
    if not sensors_enabled(p):
        return None
    return sensor_matrices(model, str(p["sensors.layout"]).strip())


def check_sensor_settings(model: PanelModel, merged: Mapping[str, Any], changed: Mapping[str, Any]) -> str | None:
    """Reason the sensor settings are invalid for this panel, or None."""
    if "sensors.layout" in changed:
        try:
            bind_layout(model, merged)
        except SensorLayoutError as exc:
            return f"sensors.layout: {exc}"
    if merged["sensors.noise_kind"] == "relative" and merged["sensors.noise"] >= 10.0:
        return f"sensors.noise: a relative noise of {merged['sensors.noise']:g} x the RMS response is not a sensor"
    return None


class SensorChain:
    """The virtual sensors of a running plant: channel outputs, an exact analog anti-alias filter, sampling
    by stamp, seeded noise with a running calibration.

    Channels: ``y = C_x(lam) x + D_u u + D_f d`` at the sample instant (inputs held over the step ending
    there, :func:`sensor_output`), or, with the filter, ``y = C_F f``: the filter states ``f`` are
    driven by those channels in continuous time and integrated **exactly** with the plant —
    :meth:`augment` gives the augmented continuous system (the plant's discretizer takes the matrix
    exponential of it, so ``[x; f]`` advance together, zero-order hold on the inputs, nothing
    approximated). This is the filter :class:`~panel_flutter_ros.control.lqg.AntiAlias` an LQG design
    assumes. A sample is taken at the states stamped at multiples of ``rate_divisor`` state periods
    (aligned with controller samples whose period is a multiple of it). Noise: white, Gaussian,
    per channel (``numpy.random.default_rng(seed)``, re-seeded by :meth:`reset`); ``relative``:
    ``noise`` x the RMS of each clean channel over the samples of the first ``calibration_s`` of the
    run (a running estimate until then, fixed after; :attr:`calibrated`), ``absolute``: ``noise`` [SI].
    """

    def __init__(self, model: PanelModel, sensors: SensorModel, E: np.ndarray, F_d: np.ndarray, *,
                 state_period_ns: int, rate_divisor: int = 1, noise_kind: str = "relative", noise: float = 0.0,
                 calibration_s: float = 1.0, antialias_hz: float = 0.0, antialias_order: int = 4, seed: int = 0):
        if noise_kind not in NOISE_KINDS:
            raise ValueError(f"noise_kind must be one of {', '.join(NOISE_KINDS)}, got {noise_kind!r}")
        if not (math.isfinite(noise) and noise >= 0):
            raise ValueError(f"sensor noise must be >= 0, got {noise!r}")
        self.model, self.sensors, self.E, self.F_d = model, sensors, np.asarray(E), np.asarray(F_d)
        self.l = sensors.n_channels
        self.n2 = 2 * model.n_dof
        self.state_period_ns = int(state_period_ns)
        self.rate_divisor = int(rate_divisor)
        self.noise_kind, self.noise = noise_kind, float(noise)
        self.calibration_s = float(calibration_s)
        self.filter = AntiAlias(float(antialias_hz), int(antialias_order), self.l) if antialias_hz > 0 else None
        self.n_filter = 0 if self.filter is None else self.filter.n_states
        self._outputs: OrderedDict[float, SensorOutput] = OrderedDict()
        m, r = self.E.shape[1], self.F_d.shape[1]
        if self.filter is None:
            out0 = self.output(0.0)
        else:  # the samples are the filter outputs: y = C_F f on [x; f]
            out0 = SensorOutput(np.hstack([np.zeros((self.l, self.n2)), self.filter.output(self.n_filter)]),
                                np.zeros((self.l, m)), np.zeros((self.l, r)), math.nan)
        rate = 1e9 / (self.state_period_ns * self.rate_divisor)
        absolute = noise_kind == "absolute"
        self._vs = VirtualSensors(sensors, out0, rate, noise_fraction=0.0 if absolute else self.noise,
                                  noise_std=np.full(self.l, self.noise) if absolute else None, seed=int(seed))
        self._sum_sq = np.zeros(self.l)
        self._n_cal = 0
        self._t_first: int | None = None
        self.calibrated = absolute or self.noise == 0.0
        if not absolute:
            self._vs.calibrate(np.zeros(self.l))
        self.samples = 0

    # ..................................................................... matrices
    def output(self, lam: float) -> SensorOutput:
        """Unfiltered channel matrices at ``lam`` (cached: accelerations depend on K(lam), C(lam))."""
        out = self._outputs.get(lam)
        if out is None:
            out = sensor_output(self.model, self.sensors, lam, self.E, self.F_d)
            self._outputs[lam] = out
            while len(self._outputs) > 64:
                self._outputs.popitem(last=False)
        return out

    def augment(self, S: np.ndarray, B: np.ndarray, lam: float) -> tuple[np.ndarray, np.ndarray]:
        """The plant's continuous ``(S, B)`` (inputs ``[u; d]``) with the filter states appended."""
        if self.filter is None:
            return S, B
        out = self.output(lam)
        return self.filter.augment(S, B, out.Cx, np.hstack([out.Du, out.Df]))

    # ..................................................................... sampling
    def is_sample(self, t_ns: int) -> bool:
        return t_ns % (self.state_period_ns * self.rate_divisor) == 0

    def reset(self) -> None:
        """Re-seed the noise (a plant reset); the calibration of a relative noise is kept (same sensors)."""
        self._vs.rng = np.random.default_rng(self._vs.seed)

    def sample(self, t_ns: int, x: np.ndarray, f: np.ndarray, u_held: np.ndarray, d_held: np.ndarray,
               lam: float) -> np.ndarray | None:
        """The channels (l,) [SI] at the state stamped ``t_ns`` (None: not a sensor sample). ``x`` the
        state, ``f`` the filter states, ``u_held``/``d_held`` the inputs held over the step ending at
        ``t_ns``, ``lam`` the lambda of the dynamics over that step."""
        if not self.is_sample(t_ns):
            return None
        if self.filter is not None:
            X = np.concatenate([x, f])[None]
            clean = self._vs.output(X)[0]
        else:
            self._vs.set_output(self.output(lam))
            X = x[None]
            clean = self._vs.output(X, u_held[None], d_held[None])[0]
        if not self.calibrated:
            if self._t_first is None:
                self._t_first = t_ns
            if (t_ns - self._t_first) * 1e-9 >= self.calibration_s and self._n_cal:
                self.calibrated = True  # fixed from here on
            else:
                self._sum_sq += clean * clean
                self._n_cal += 1
                self._vs.calibrate(np.sqrt(self._sum_sq / self._n_cal))
        y = clean + self._vs.rng.standard_normal(self.l) * self._vs.noise_levels()
        self.samples += 1
        return y

    @property
    def noise_std(self) -> np.ndarray:
        """Noise standard deviation per channel now in effect [SI]."""
        return self._vs.noise_levels().copy()

    def description(self, panel: str, generation: int = 0) -> SensorDescription:
        layout = self.sensors.layout
        return SensorDescription(
            panel=panel, layout=layout.to_dict(), units=list(layout.units),
            rate_hz=1e9 / (self.state_period_ns * self.rate_divisor), rate_divisor=self.rate_divisor,
            state_period_s=self.state_period_ns * 1e-9, noise_kind=self.noise_kind, noise=self.noise,
            noise_std=[float(v) for v in self.noise_std], calibrated=bool(self.calibrated),
            calibration_s=self.calibration_s, antialias_hz=0.0 if self.filter is None else self.filter.cutoff_hz,
            antialias_order=4 if self.filter is None else int(self.filter.order), seed=int(self._vs.seed),
            generation=int(generation))


def sensor_chain(model: PanelModel, p: Mapping[str, Any], E: np.ndarray, F_d: np.ndarray,
                 state_period_ns: int) -> SensorChain | None:
    """The chain the settings ``p`` ask for (None: sensors off); raises SensorLayoutError / ValueError."""
    sm = bind_layout(model, p)
    if sm is None:
        return None
    return SensorChain(model, sm, E, F_d, state_period_ns=state_period_ns, rate_divisor=int(p["sensors.rate_divisor"]),
                       noise_kind=str(p["sensors.noise_kind"]), noise=float(p["sensors.noise"]),
                       calibration_s=float(p["sensors.calibration_time"]),
                       antialias_hz=float(p["sensors.antialias_hz"]), antialias_order=int(p["sensors.antialias_order"]),
                       seed=int(p["sensors.seed"]))
