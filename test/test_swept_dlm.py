"""The swept cantilever configs end to end: panel formula and doublet-lattice p-k in ``analyze``."""

from __future__ import annotations

import contextlib
import io
import json

import numpy as np
import pytest

from panel_flutter_ros.cli.main import main
from panel_flutter_ros.config import load_panel
from panel_flutter_ros.model import PanelModel

PAPER_FREQUENCIES_HZ = (2.17, 10.3, 14.8, 33.3, 41.8)  # the reference paper's FE, its swept plate


def analyze(*args: str) -> str:
    """``panel-flutter analyze ARGS`` in this process (the console script's ``main``), its stdout."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
        assert main(["analyze", *args]) == 0
    return out.getvalue()


def test_tested_plate_is_the_stated_planform_at_the_identified_thickness():
    stated = PanelModel.from_file("swept_cantilever")
    tested = PanelModel.from_file("swept_cantilever_tested")
    f_s = stated.lowest_modes(5)[0] / (2 * np.pi)
    f_t = tested.lowest_modes(5)[0] / (2 * np.pi)
    h_ratio = tested.config.thickness / stated.config.thickness
    assert tested.config.geometry == stated.config.geometry and tested.config.mesh == stated.config.mesh
    assert np.allclose(f_t / f_s, h_ratio, rtol=1e-9)  # plate frequencies scale with h at fixed planform
    # the paper's two lowest frequencies (same 6x7 mesh) within 0.5 %; its ratio f2/f1 within 0.2 %
    assert np.allclose(f_t[:2], PAPER_FREQUENCIES_HZ[:2], rtol=5e-3)
    assert f_s[1] / f_s[0] == pytest.approx(PAPER_FREQUENCIES_HZ[1] / PAPER_FREQUENCIES_HZ[0], rel=2e-3)
    assert load_panel("swept_cantilever_tested").thickness == pytest.approx(0.020 * 0.0254)


def test_analyze_tested_plate_reports_panel_formula_and_dlm(tmp_path):
    png = tmp_path / "vg.png"
    out = json.loads(analyze("swept_cantilever_tested", "--json", "--points", "10", "--dlm-grid", "4x8",
                             "--dlm-modes", "4", "--vg-plot", str(png)))
    dlm = out["dlm"]
    f = dlm["flutter"]
    # coarse grid (4x8 boxes): within a few % of the converged ~11.1 m/s, 7.1 Hz (docs/swept_plate.md)
    assert 9.5 < f["speed_m_s"] < 12.5 and 6.5 < f["frequency_hz"] < 8.0
    assert (f["branch_mode"], f["partner_mode"]) == (2, 1)
    assert out["flutter_speed_m_s"] == f["speed_m_s"] and "flutter of modes 2 and 1" in out["flutter_mechanism"]
    assert dlm["lift_slope_dlm_k0_per_rad"] == pytest.approx(dlm["lift_slope_vlm_per_rad"], rel=1e-5)
    pf = out["panel_formula"]
    assert pf["flutter_speed_m_s"] is None and "negative aerodynamic damping" in pf["stability"]
    assert pf["divergence_speed_m_s"] > 0
    curve = np.array(dlm["orientation_angle"]["curve"])
    assert curve[0, 1] > 70 and dlm["orientation_angle"]["at_flutter_deg"] < curve[0, 1] - 20
    assert png.stat().st_size > 10_000


def test_analyze_stated_plate_never_prints_a_bare_zero_flutter_speed():
    text = analyze("swept_cantilever", "--points", "10", "--no-dlm")
    assert "flutter speed: none" in text and "negative aerodynamic damping" in text
    assert "flutter speed (" not in text and " 0 m/s" not in text
    text = analyze("swept_cantilever", "--points", "10", "--dlm-grid", "3x6", "--dlm-modes", "3")
    line = next(ln for ln in text.splitlines() if ln.startswith("flutter speed:"))
    speed = float(line.split()[2])
    assert 30 < speed < 45 and "doublet-lattice p-k, zeta_s = 0" in line
    assert "doublet lattice + p-k (lifting surface; 3x6 boxes" in text
