"""``panel-flutter demo --quick`` end to end (own process, DDS domain 63 on loopback)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("rclpy")

ROOT = Path(__file__).resolve().parents[1]


def _run_demo(out: Path, *extra: str):
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_DOMAIN_ID": "63", "MPLBACKEND": "Agg"}
    return subprocess.run([sys.executable, "-m", "panel_flutter_ros.cli.main", "demo", "--quick", "--out", str(out),
                           *extra], cwd=ROOT, env=env, capture_output=True, text=True, timeout=240)


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """Both runs (controller off, LQR): ``-m slow`` (the controller's effect in lock-step is also covered by
    test_suite_offline and the controller node tests)."""
    out = tmp_path_factory.mktemp("demo")
    return _run_demo(out), out


@pytest.fixture(scope="module")
def demo_run1(tmp_path_factory):
    """Run 1 only (controller off): what ``make test`` runs."""
    out = tmp_path_factory.mktemp("demo1")
    return _run_demo(out, "--runs", "1"), out


def test_demo_runs_and_reports(demo_run1):
    proc, out = demo_run1
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "ROS domain 63 on loopback" in proc.stdout
    for label in ("predicted boundary lambda_cr", "WARN  model estimator", "ERROR data estimator",
                  "observed flutter onset", "sim / wall / real-time factor"):
        assert label in proc.stdout, label
    for name in ("angle_vs_lambda.png", "frequencies_vs_lambda.png", "timeline.png", "summary.json"):
        assert (out / name).stat().st_size > 1000, name


@pytest.mark.slow
def test_demo_warnings_come_before_flutter_and_the_controller_moves_the_boundary(demo):
    _, out = demo
    s = json.loads((out / "summary.json").read_text())
    r1, r2 = s["runs"]
    lam_open = s["lambda_cr_open"]
    assert r1["spec"]["lam_cr"] == pytest.approx(lam_open)
    for run in (r1, r2):
        t_boundary = (run["spec"]["lam_cr"] - run["spec"]["lam_start"]) / run["spec"]["rate"]
        for key in ("first_warn_model", "first_error_model", "first_warn_data", "first_error_data"):
            e = run[key]
            assert e is not None, (run["index"], key)
            assert e["t"] < t_boundary, (run["index"], key, e["t"], t_boundary)
        assert run["first_warn_model"]["t"] < run["first_error_model"]["t"]
        assert next(c["level"] for c in run["combined"] if c["level"] != "OK") == "WARN"
        assert run["states"] > 5000 and not run["aborted"]
    # the panel really flutters near the predicted boundary (not before it, by more than the growth margin)
    assert r1["onset_lambda"] is not None and 0.97 * lam_open < r1["onset_lambda"] < 1.03 * lam_open
    # the controller shifts the boundary and the warnings
    assert r2["spec"]["lam_cr"] > 1.15 * lam_open
    assert r2["first_warn_model"]["lam"] > r1["first_warn_model"]["lam"]
    assert r2["onset_lambda"] is None or r2["onset_lambda"] > 1.1 * lam_open
    assert r2["design"]["enabled"] is True and r1["design"]["enabled"] is False
    assert r1["peak_voltage"] == 0.0 and r2["peak_voltage"] > 0.0


def test_demo_run1_warns_before_flutter_near_the_predicted_boundary(demo_run1):
    _, out = demo_run1
    s = json.loads((out / "summary.json").read_text())
    (r1,) = s["runs"]
    lam_open = s["lambda_cr_open"]
    t_boundary = (lam_open - r1["spec"]["lam_start"]) / r1["spec"]["rate"]
    for key in ("first_warn_model", "first_error_model", "first_warn_data", "first_error_data"):
        assert r1[key] is not None and r1[key]["t"] < t_boundary, (key, r1[key], t_boundary)
    assert r1["first_warn_model"]["t"] < r1["first_error_model"]["t"]
    assert next(c["level"] for c in r1["combined"] if c["level"] != "OK") == "WARN"
    assert r1["onset_lambda"] is not None and 0.97 * lam_open < r1["onset_lambda"] < 1.03 * lam_open
    assert r1["peak_voltage"] == 0.0 and not r1["aborted"]


def test_demo_bags_recorded(demo_run1):
    _, out = demo_run1
    s = json.loads((out / "summary.json").read_text())
    for run in s["runs"]:
        bag = Path(run["bag"])
        assert (bag / "metadata.yaml").exists(), run["bag"]
        assert any(bag.glob("*.mcap"))
