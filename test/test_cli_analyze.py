"""``panel-flutter analyze`` end to end."""

import json
import subprocess
import sys

import pytest


def analyze(*args):
    r = subprocess.run([sys.executable, "-m", "panel_flutter_ros.cli.main", "analyze", *args],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return r.stdout


def test_json_output_keys_and_values():
    out = json.loads(analyze("config/panels/ss_square.yaml", "--json"))
    for key in ("lambda_cr", "lambda_stability", "flutter_frequency_hz", "frequencies_hz", "angle_curve",
                "metric", "mesh", "n_dof", "q_cr_pa", "coalescing_modes"):
        assert key in out
    assert out["mesh"] == "4x4" and out["n_dof"] == 64 and out["metric"] == "mass"
    assert out["frequencies_hz"] == sorted(out["frequencies_hz"])
    assert 500 < out["lambda_cr"] < 512.65 and out["lambda_stability"] > out["lambda_cr"]
    curve = out["angle_curve"]
    assert curve[0] == [0.0, pytest.approx(90.0)]
    assert min(a for _, a in curve) < 1.0


def test_refined_mesh_converges():
    """8x8 (256 DOFs) is within 0.1 % of the converged 512.6 (README: -0.045 %)."""
    out = json.loads(analyze("ss_square", "--mesh", "8x8", "--json", "--points", "10"))
    assert out["mesh"] == "8x8"
    assert abs(out["lambda_cr"] / 512.6 - 1) < 1e-3


@pytest.mark.slow
def test_refined_mesh_converges_12x12_slow():
    out = json.loads(analyze("ss_square", "--mesh", "12x12", "--json", "--points", "10"))
    assert out["mesh"] == "12x12"
    assert abs(out["lambda_cr"] / 512.6 - 1) < 1e-4


def test_human_report_and_plot(tmp_path):
    png = tmp_path / "a.png"
    out = analyze("ss_square", "--plot", str(png), "--metric", "euclidean")
    assert "coalescence boundary" in out and "stability boundary" in out and "euclidean metric" in out
    for pct in ("0", "25", "50", "75", "90", "95", "99"):
        assert f"\n  {pct:>8} " in out
    assert png.stat().st_size > 20_000
