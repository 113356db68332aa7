"""LoopCheck: is the controller's loop verifiably closed? (evidence: the plant's applied voltages
against the design's feedback of the measured states; ROS-free)."""

from __future__ import annotations

import numpy as np
import pytest

from panel_flutter_ros.interfaces.command import AppliedCommand
from panel_flutter_ros.monitoring.loop_check import LoopCheck

PERIOD = 500_000  # ns: the plant's state period
N, M = 12, 4  # state size, patches


@pytest.fixture
def run():
    """States of a vibrating panel (decorrelated from period to period, like the 400-650 Hz flutter modes
    sampled at 2 kHz) and the commands -G x applied one period later (every 10th: 200 Hz)."""
    rng = np.random.default_rng(3)
    gain = rng.standard_normal((M, N))
    t = np.arange(1, 2001) * PERIOD  # 1 s: longer than the check's history (0.5 s)
    X = rng.standard_normal((len(t), N)) * 0.1  # commands ~0.3 V RMS
    applied = [AppliedCommand(int(t[k]), -gain @ X[k - 1]) for k in range(1, len(t), 10)]
    return gain, t, X, applied


def check(t, X, applied, *, keep=None, block=None) -> LoopCheck:
    lc = LoopCheck(window_s=0.05, max_lag=4)
    mask = np.ones(len(t), bool) if keep is None else keep
    for a in applied:
        lc.add_applied(a)
    if block is None:
        lc.add_states(t[mask], X[mask])
    else:
        for i in range(0, len(t), block):
            sl = slice(i, i + block)
            lc.add_states(t[sl][mask[sl]], X[sl][mask[sl]])
    return lc


def test_applied_voltages_following_the_gain_are_closed_at_their_lag(run):
    gain, t, X, applied = run
    v = check(t, X, applied).verdict(gain, int(t[-1]))
    assert v.state == "closed" and v.lag_periods == 1 and v.similarity == pytest.approx(1.0)


def test_zero_or_foreign_voltages_are_open(run):
    gain, t, X, applied = run
    zeros = [AppliedCommand(a.stamp_ns, np.zeros(M)) for a in applied]
    v = check(t, X, zeros).verdict(gain, int(t[-1]))
    assert v.state == "open" and "dead, disabled or its commands stale" in v.reason
    other = np.random.default_rng(9).standard_normal((M, N))
    foreign = [AppliedCommand(a.stamp_ns, -other @ X[a.stamp_ns // PERIOD - 2]) for a in applied]
    v = check(t, X, foreign).verdict(gain, int(t[-1]))
    assert v.state == "open" and "do not follow" in v.reason


def test_no_evidence_is_unverified(run):
    gain, t, X, applied = run
    assert check(t, X, []).verdict(gain, int(t[-1])).state == "unverified"
    rest = np.zeros_like(X)
    at_rest = [AppliedCommand(a.stamp_ns, np.zeros(M)) for a in applied]
    v = check(t, rest, at_rest).verdict(gain, int(t[-1]))
    assert v.state == "unverified" and "at rest" in v.reason


def test_lost_states_judged_on_the_rest_until_too_few(run):
    gain, t, X, applied = run
    rng = np.random.default_rng(5)
    some = rng.random(len(t)) > 0.3  # 30 % of the states lost on the way
    assert check(t, X, applied, keep=some).verdict(gain, int(t[-1])).state == "closed"
    most = rng.random(len(t)) > 0.9  # 90 % lost: too little evidence, never "closed"
    v = check(t, X, applied, keep=most).verdict(gain, int(t[-1]))
    assert v.state == "unverified" and "states lost" in v.reason


def test_verdicts_do_not_depend_on_how_states_are_batched(run):
    """A monitor catching up on a backlog feeds large batches: the verdict at an earlier time must
    still see the states of that time (pruning follows the verdicts, not the newest state)."""
    gain, t, X, applied = run
    t_mid = int(t[200])
    small = check(t, X, applied, block=5)
    big = check(t, X, applied, block=len(t))
    assert small.verdict(gain, t_mid) == big.verdict(gain, t_mid)
    assert big.verdict(gain, t_mid).state == "closed"


def test_the_delay_compensated_law_is_followed_through_its_own_past_commands(run):
    """u_k = -G x_k - G_u u_{k-1} (one period of delay, compensated): the check runs the same recursion
    on the states; -G x alone (the design without its delay part) does not match."""
    gain, t, X, _ = run
    rng = np.random.default_rng(8)
    gain_u = 0.6 * rng.standard_normal((M, M)) / np.sqrt(M)  # a stable recursion, like the designs' (rho 0.4)
    u, U = np.zeros(M), []
    for x in X:
        u = -gain @ x - gain_u @ u
        U.append(u)
    applied = [AppliedCommand(int(t[k]), U[k - 1]) for k in range(1, len(t), 10)]
    lc = check(t, X, applied)
    v = lc.verdict(gain, int(t[-1]), delay_gain=gain_u)
    assert v.state == "closed" and v.lag_periods == 1 and v.similarity == pytest.approx(1.0, abs=1e-9)
    assert check(t, X, applied).verdict(gain, int(t[-1])).similarity < 0.99


def test_a_closed_verdict_is_held_over_lost_states_but_not_over_zeros(run):
    """States lost after a closed verdict: held while the plant applies live voltages (up to ``hold``);
    zeros (a dead or disabled controller) are evidence enough and are not held."""
    gain, t, X, applied = run
    lc = LoopCheck(window_s=0.05, max_lag=4, hold_s=0.2)
    for a in applied:
        lc.add_applied(a)
    upto = 1000  # states received until 0.5 s, then lost
    lc.add_states(t[:upto], X[:upto])
    assert lc.verdict(gain, int(t[upto - 1])).state == "closed"
    v = lc.verdict(gain, int(t[upto + 200]))  # 0.1 s later, no states: held
    assert v.state == "closed" and "held from" in v.reason
    assert lc.verdict(gain, int(t[upto + 600])).state == "unverified"  # 0.3 s > hold
    zeros = LoopCheck(window_s=0.05, max_lag=4, hold_s=0.2)
    for a in applied:
        zeros.add_applied(a if a.stamp_ns <= t[upto - 1] else AppliedCommand(a.stamp_ns, np.zeros(M)))
    zeros.add_states(t[:upto], X[:upto])
    assert zeros.verdict(gain, int(t[upto - 1])).state == "closed"
    assert zeros.verdict(gain, int(t[upto + 200])).state == "unverified"
