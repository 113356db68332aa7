"""Wall-clock real time (``-m slow``: minutes, and the outcome depends on the machine's load): the default
deployment suppresses flutter up to >= 95 % of the boundary predicted for its measured loop delay, and
the monitor warns (WARN, then ERROR) before the plant diverges. ``bench/realtime_boundary.py`` prints
the same for every deployment."""

from __future__ import annotations

import importlib.util
import math
import os
from argparse import Namespace
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _bench():
    spec = importlib.util.spec_from_file_location("realtime_boundary", ROOT / "bench" / "realtime_boundary.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_default_deployment_holds_its_predicted_boundary_in_real_time():
    bench = _bench()
    args = Namespace(start=400.0, rate=20.0, max=1300.0, settle=2.0)
    r = bench.run("combined", args, int(os.environ.get("ROS_DOMAIN_ID", "66")) % 200 + 1)
    predicted = r["predicted_measured_delay"] if r["predicted_measured_delay"] else r["predicted_on_time"]
    assert r["observed_lambda"] is not None, r
    assert r["observed_lambda"] >= 0.95 * predicted, r
    warn = next((lam for lv, lam, _ in r["warnings"] if lv == 1), None)
    err = next((lam for lv, lam, _ in r["warnings"] if lv == 2), None)
    assert warn is not None and err is not None and math.isfinite(err), r["warnings"]
    assert warn < err < r["observed_lambda"], r["warnings"]
    assert r["loop_verdict_at_ramp"].startswith("closed loop"), r["loop_verdict_at_ramp"]
    # never OK while the panel flutters or is held diverged
    assert r["warnings"][-1][0] >= 2, r["warnings"]
    assert all(lv != 0 for lv, lam, _ in r["warnings"] if lam >= r["observed_lambda"]), r["warnings"]
