"""Is the controller's loop verifiably closed? Evidence from what the plant applied and the measured states.

The model estimator analyses the closed loop ``S - B G`` of a controller design only while the
loop is verifiably closed — a design message says what a controller *intends*; whether its
commands reach the plant, fresh and from that gain, is what the panel's safety rests on. The
evidence (both measured, both stamped and recorded, so the check gives the same verdict online
and offline):

* the plant's ``applied_command`` samples: the patch voltages it actually applied over each
  sampled state period (zero when no command, a stale one or a disabled controller);
* the measured states, through the design's law: a shadow of the controller,
  ``u_k = clip(-G x_k - G_u [u_{k-1}; ...; u_{k-d}])`` run on the received states (the delay-compensated
  law feeds back its own commands in flight; ``-G x`` alone misses that part).

Verdict over the last ``window_s`` of applied samples: **closed** when the applied voltages follow
the design's state feedback — cosine similarity of the stacked applied vectors with the stacked
predictions, at the best loop lag of 0..``max_lag`` state periods (the command answers a state a
few periods old) — at least ``min_similarity``; **open** when the prediction is clearly nonzero
(RMS above ``min_rms_v``) but the applied voltages are not (controller dead, disabled, commands
stale) or do not follow it (another gain); **unverified** when there is no evidence (no applied
samples, a panel at rest). Only **closed** selects the closed-loop model; the others fall back to
the open loop, which has the lower boundary (the safe side).
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from ..interfaces.command import AppliedCommand

__all__ = ["LoopCheck", "LoopVerdict"]

#: fraction of the window's applied samples whose answered state must have been received
MIN_COVERAGE = 0.5
#: controller samples the shadow recursion runs before its commands are compared
SHADOW_WARMUP = 64


def _floor(t_ns: int, step_ns: int) -> int:
    return t_ns - t_ns % step_ns


@dataclass(frozen=True)
class LoopVerdict:
    state: str  # 'closed' | 'open' | 'unverified'
    reason: str
    similarity: float = math.nan
    lag_periods: int = -1


class LoopCheck:
    """Recent states and applied commands, and the verdict on a gain (see the module docstring)."""

    #: states kept when no verdict prunes them (a 10 s backlog at 2 kHz, 64 DOFs: 20 MB)
    MAX_BACKLOG_NS = 10_000_000_000

    def __init__(self, *, window_s: float = 0.1, max_lag: int = 8, min_similarity: float = 0.8,
                 min_rms_v: float = 0.01, history_s: float = 0.5, hold_s: float = 0.5):
        self.window_ns = int(window_s * 1e9)
        self.max_lag = int(max_lag)
        self.min_similarity = float(min_similarity)
        self.min_rms_v = float(min_rms_v)
        self.history_ns = int(max(history_s, 2 * window_s) * 1e9)
        self.hold_ns = int(hold_s * 1e9)
        self._closed_at: int | None = None  # stamp of the last "closed" verdict
        self._t: deque[int] = deque()
        self._x: deque[np.ndarray] = deque()
        self._applied: deque[AppliedCommand] = deque()
        self.period_ns: int | None = None

    def clear(self) -> None:
        self._t.clear()
        self._x.clear()
        self._applied.clear()
        self._closed_at = None

    @property
    def newest_applied_ns(self) -> int | None:
        return self._applied[-1].stamp_ns if self._applied else None

    def add_states(self, t_ns: np.ndarray, X: np.ndarray) -> None:
        """States are pruned by the verdicts (relative to the time checked), like the applied samples, so
        a batch of any size (a monitor catching up on a backlog) gives the verdicts of state-by-state
        feeding; without verdicts the history is bounded at ``MAX_BACKLOG_NS``."""
        for t, x in zip(t_ns, X, strict=True):
            t = int(t)
            if self._t and t <= self._t[-1]:
                continue
            if self._t and (self.period_ns is None or t - self._t[-1] < self.period_ns):
                self.period_ns = t - self._t[-1]
            self._t.append(t)
            self._x.append(x)
        while self._t and self._t[-1] - self._t[0] > self.MAX_BACKLOG_NS:
            self._t.popleft()
            self._x.popleft()

    def add_applied(self, sample: AppliedCommand) -> None:
        """Applied samples may run ahead of the states checked so far (they arrive in their own stream):
        they are pruned by the verdicts, relative to the time checked, not to the newest sample."""
        if self._applied and sample.stamp_ns <= self._applied[-1].stamp_ns:
            return
        self._applied.append(sample)
        if len(self._applied) > 100_000:  # no verdicts asked for a long time: keep a bounded history
            self._applied.popleft()

    def _state_at(self, t_ns: int) -> np.ndarray | None:
        k = bisect.bisect_left(self._t, t_ns)
        if k < len(self._t) and self._t[k] == t_ns:
            return self._x[k]
        return None

    def _shadow(self, gain: np.ndarray, delay_gain: np.ndarray | None, sample_ns: int, v_max: float,
                t_from: int, t_to: int) -> dict[int, np.ndarray]:
        """The design's commands from the received states: ``{state stamp: u}`` at the controller samples
        (stamps multiple of ``sample_ns``) in ``[t_from, t_to]``. The delay-compensated law feeds back its
        own past commands; the recursion is stable (spectral radius 0.42 for the default design), so it
        is run from zero commands in flight and used after ``SHADOW_WARMUP`` samples; a missing sample
        restarts it."""
        m = gain.shape[0]
        d = 0 if delay_gain is None else delay_gain.shape[1] // m
        k0, k1 = bisect.bisect_left(self._t, t_from), bisect.bisect_right(self._t, t_to)
        idx = [i for i in range(k0, k1) if self._t[i] % sample_ns == 0]
        if not idx:
            return {}
        stamps = [self._t[i] for i in idx]
        feedback = -(np.asarray([self._x[i] for i in idx]) @ gain.T)  # the state part, for all samples at once
        if not d:
            return dict(zip(stamps, np.clip(feedback, -v_max, v_max), strict=True))
        past = np.zeros((d, m))
        out: dict[int, np.ndarray] = {}
        prev, warm = None, 0
        for t, f in zip(stamps, feedback, strict=True):
            if prev is not None and t - prev != sample_ns:
                past[:] = 0.0
                warm = 0
            u = np.clip(f - delay_gain @ past.ravel(), -v_max, v_max)  # the saturated command is in flight
            past[1:] = past[:-1]
            past[0] = u
            warm += 1
            if warm > SHADOW_WARMUP:
                out[t] = u
            prev = t
        return out

    def verdict(self, gain: np.ndarray, t_ns: int, v_max: float = np.inf, *, delay_gain: np.ndarray | None = None,
                controller_period: int = 1) -> LoopVerdict:
        """Is the design's law — ``u_k = clip(-gain x_k - delay_gain [u_{k-1}; ...; u_{k-d}], +-v_max)`` on
        every ``controller_period``-th state — what the plant applied over ``(t - window, t]``?"""
        while self._applied and self._applied[0].stamp_ns <= t_ns - self.history_ns:
            self._applied.popleft()
        lag_ns = self.max_lag * (self.period_ns or 0)
        while self._t and self._t[0] <= t_ns - self.history_ns - lag_ns:
            self._t.popleft()
            self._x.popleft()
        samples = [a for a in self._applied if t_ns - self.window_ns < a.stamp_ns <= t_ns]
        if not samples:
            return LoopVerdict("unverified", "no applied-command samples from the plant in the last "
                               f"{self.window_ns * 1e-9:g} s")
        if len(samples) < 3:
            return LoopVerdict("unverified", f"only {len(samples)} applied-command sample(s) from the plant in the "
                               f"last {self.window_ns * 1e-9:g} s: not enough evidence yet")
        if self.period_ns is None:
            return LoopVerdict("unverified", "state period not known yet")
        m = gain.shape[0]
        U = np.asarray([a.voltages for a in samples], dtype=float)
        if U.shape[1] != m:
            return LoopVerdict("open", f"the plant applies {U.shape[1]} patch voltages, the design has {m}")
        sample_ns = int(controller_period) * self.period_ns
        reach = self.max_lag * self.period_ns + sample_ns
        shadow = self._shadow(gain, delay_gain, sample_ns, v_max,
                              samples[0].stamp_ns - reach - (SHADOW_WARMUP + 1) * sample_ns, samples[-1].stamp_ns)
        best = (-math.inf, -1, 0.0, 0.0)
        need = max(3, math.ceil(MIN_COVERAGE * len(samples)))
        for lag in range(self.max_lag + 1):
            # the command applied at t_a answers the newest controller sample at or before t_a - lag
            pairs = [(u, k) for k, a in enumerate(samples)
                     if (u := shadow.get(_floor(a.stamp_ns - lag * self.period_ns, sample_ns))) is not None]
            if len(pairs) < need:  # states lost on the way (counted by the monitor): judge on the rest
                continue
            Uk = U[[k for _, k in pairs]]
            P = np.asarray([u for u, _ in pairs])
            p_rms = float(np.sqrt(np.mean(P * P)))
            den = float(np.linalg.norm(P) * np.linalg.norm(Uk))
            sim = float(np.sum(P * Uk) / den) if den > 0 else 0.0
            if sim > best[0]:
                best = (sim, lag, p_rms, float(np.sqrt(np.mean(Uk * Uk))))
        sim, lag, p_rms, u_rms = best
        if lag < 0:
            lost = f"fewer than {need} of the {len(samples)} states the applied commands answer were received"
            u_rms = float(np.sqrt(np.mean(U * U)))
            if (self._closed_at is not None and t_ns - self._closed_at <= self.hold_ns and u_rms >= self.min_rms_v):
                # no contrary evidence: the plant keeps applying live voltages (a dead or disabled controller
                # shows as zeros, which needs no states); states lost on the way are not an open loop
                return LoopVerdict("closed", f"held from {self._closed_at * 1e-9:.3f} s: {lost}; the plant applies "
                                   f"{u_rms:.3g} V RMS")
            return LoopVerdict("unverified", f"{lost} (states lost)")
        if p_rms < self.min_rms_v:
            return LoopVerdict("unverified", f"the design would command only {p_rms:.3g} V RMS (panel at rest): "
                               "the loop cannot be checked", sim, lag)
        if u_rms < 0.1 * p_rms:
            return LoopVerdict("open", f"the plant applied {u_rms:.3g} V RMS where the design commands {p_rms:.3g} V "
                               "(controller dead, disabled or its commands stale)", sim, lag)
        if sim < self.min_similarity:
            return LoopVerdict("open", f"the applied voltages do not follow the design's gain (similarity "
                               f"{sim:.2f} < {self.min_similarity:g})", sim, lag)
        self._closed_at = t_ns
        return LoopVerdict("closed", f"applied voltages follow the design (similarity {sim:.3f} at a lag of {lag} "
                           "state periods)", sim, lag)
