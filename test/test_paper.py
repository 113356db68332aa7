"""The paper-comparison switches and report (issue 14, part A): no aerodynamic damping, stability
tolerance, fixed-step grid search, nondimensional design units, reduced/full evaluation, findings."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg as sla

from panel_flutter_ros.analysis.grid_search import grid_boundary
from panel_flutter_ros.config import ConfigError, load_panel, panel_from_dict
from panel_flutter_ros.control import paper
from panel_flutter_ros.control.actuators import actuator_layout, piezo_coefficient
from panel_flutter_ros.control.lqr import (
    closed_loop_boundary,
    closed_loop_grid_boundary,
    design_lqr,
    modal_basis,
    modal_state_matrices,
)
from panel_flutter_ros.control.scaling import reference_scales, state_scaling
from panel_flutter_ros.model import PanelModel


@pytest.fixture(scope="module")
def undamped() -> PanelModel:
    return PanelModel.from_config(load_panel("ss_square").with_aerodynamic_damping(False))


def test_aero_damping_switch(undamped):
    assert undamped.pattern("damping") is None
    _, C, K = undamped.matrices(300.0)
    assert np.all(C == 0)
    damped = PanelModel.from_file("ss_square")
    assert damped.pattern("damping") is not None
    # the same stiffness: only the damping term goes
    assert np.allclose(damped.matrices(300.0)[2], K)
    # config key, validated
    raw = {"geometry": {"shape": "rectangle", "length_x": 1, "width_y": 1}, "thickness": 0.01,
           "material": {"E": 1e9, "nu": 0.3, "rho": 1000}, "mesh": {"element": "bfs", "nx": 2, "ny": 2},
           "boundary": {"x0": "ss", "xa": "ss", "y0": "ss", "yb": "ss"}, "aero": {"aerodynamic_damping": False}}
    assert panel_from_dict(raw).aero.aerodynamic_damping is False
    raw["aero"]["aerodynamic_damping"] = "no"
    with pytest.raises(ConfigError, match=r"aero\.aerodynamic_damping"):
        panel_from_dict(raw)


def test_undamped_open_loop_is_the_coalescence_and_the_grid_gives_the_papers_480(undamped):
    exact = closed_loop_boundary(undamped, None)
    assert exact.lam == pytest.approx(508.6087, abs=2e-3)  # the 4x4 coalescence (README)
    g = closed_loop_grid_boundary(undamped, None, 40.0)
    assert (g.last_stable, g.first_unstable) == (480.0, 520.0)  # the paper's uncontrolled 480
    assert g.evaluations == 14


def test_grid_boundary_bounds_and_conventions():
    calls = []

    def growth(lam: float) -> float:
        calls.append(lam)
        return lam - 100.5

    g = grid_boundary(growth, 40.0, 1000.0)
    assert (g.last_stable, g.first_unstable, g.evaluations) == (80.0, 120.0, 4)
    never = grid_boundary(lambda x: -1.0, 40.0, 100.0)
    assert never.first_unstable is None and never.last_stable == 80.0 and never.evaluations == 3
    at_start = grid_boundary(lambda x: 1.0, 40.0, 100.0)
    assert at_start.last_stable is None and at_start.first_unstable == 0.0
    for bad in (0.0, -1.0, math.inf):
        with pytest.raises(ValueError, match="step"):
            grid_boundary(growth, bad, 100.0)


def test_stability_tolerance_hides_slow_spillover(undamped):
    d = design_lqr(undamped, "all", 200.0, 1e6, n_modes=6)
    strict = closed_loop_boundary(undamped, d)
    loose = closed_loop_boundary(undamped, d, growth_tol=1e-3)
    reduced = closed_loop_boundary(undamped, d, reduced=True)
    assert strict.lam < loose.lam  # truncated design: slow growth on the full model
    assert reduced.lam > strict.lam


def test_nondimensional_units_are_the_si_lqr_with_scaled_weights(undamped):
    """Independent check: the nondimensional-input design equals the SI modal LQR with
    Q_si = q omega_0 T^2 and R_si = r omega_0 / V_ref^2 (cost in tau = omega_0 t), solved here by scipy."""
    q, r, N = 1e-3, 1.0, 6
    d = design_lqr(undamped, "all", 200.0, q, r, n_modes=N, units="nondimensional_input")
    assert d.ok and d.units == "nondimensional_input"
    _, Phi = modal_basis(undamped, N)
    E = actuator_layout(undamped, "all").E
    A, B = modal_state_matrices(undamped, 200.0, E, Phi)
    T, w0, vref = state_scaling(undamped, "nondimensional_input", "modal", 2 * N)
    sc = reference_scales(undamped)
    assert w0 == pytest.approx(np.sqrt(undamped.config.bending_rigidity
                                       / (undamped.config.mass_per_area * 0.254**4)))
    cfg = undamped.config
    assert vref == pytest.approx(cfg.bending_rigidity * cfg.thickness / (0.254**2 * abs(piezo_coefficient(cfg))))
    assert sc["v_ref"] == pytest.approx(90.75, rel=1e-3)
    Q = np.diag(q * w0 * T**2)
    R = (r * w0 / vref**2) * np.eye(B.shape[1])
    X = sla.solve_continuous_are(A, B, Q, R)
    G = np.linalg.solve(R, B.T @ X)
    assert np.allclose(d.modal_gain, G, rtol=1e-6, atol=1e-9 * np.abs(G).max())
    si = design_lqr(undamped, "all", 200.0, q, r, n_modes=N)
    assert not np.allclose(si.modal_gain, d.modal_gain)  # the units change what q means
    with pytest.raises(ValueError, match="units"):
        design_lqr(undamped, "all", 200.0, q, units="imperial")


def _paper_table() -> dict[str, list[paper.Cell]]:
    return {lay: [paper.Cell(lay, s, float(v), exact=float(v)) for s, v in zip(paper.SETTINGS,
                                                                               paper.PAPER_LAMBDA_CR[lay],
                                                                               strict=True)]
            for lay in paper.LAYOUTS}


def test_findings_hold_on_the_papers_own_table_and_fail_on_a_flat_one():
    fs = paper.findings(_paper_table())
    assert [f.verdict for f in fs] == ["agrees"] * 4
    flat = {lay: [paper.Cell(lay, s, float(v), exact=480.0) for s, v in zip(paper.SETTINGS,
                                                                         paper.PAPER_LAMBDA_CR[lay], strict=True)]
            for lay in paper.LAYOUTS}
    assert all(f.verdict == "disagrees" for f in paper.findings(flat))
    failed = _paper_table()
    failed["all"][0].error = "Riccati failed"
    assert paper.findings(failed)[0].verdict == "cannot tell"
    assert paper.fit([c for cells in _paper_table().values() for c in cells],
                     lambda c: c.exact)["mean_abs_rel_dev"] == 0.0
    assert paper.baseline_fit(480.0)["within_step"] == 6  # cells of the paper within 40 of 480


def test_one_interpretation_on_the_reduced_model():
    """A quick interpretation end to end (reduced-model evaluation only): every cell has exact and grid
    values, the grid value is the last stable point below the exact boundary, and the report renders."""
    interp = paper.Interpretation("t", "test", "test", aerodynamic_damping=False, modes=4)
    ev = paper.evaluations()[:1]
    res = paper.run_interpretation(interp, evaluations=ev)
    cells = res.cells["reduced"]
    assert len(cells) == 21 and all(c.error is None for c in cells)
    for c in cells:
        assert c.grid_value <= c.exact_value < c.grid_value + 40.0 + 1e-9
    unc = [c for c in cells if not c.setting.controlled]
    assert all(c.exact == pytest.approx(386.22, abs=0.01) for c in unc)  # the 4-mode model's own open loop
    cmp = paper.Comparison([res], paper.supersonic_check(), "ss_square")
    text = paper.markdown_report(cmp, "test")
    assert "| all |" in text and "Qualitative statements" in text and "480 / 520" in text
    js = paper.comparison_json(cmp)
    assert js["interpretations"][0]["evaluations"]["reduced"]["cells"][2]["exact"] == pytest.approx(386.22, abs=0.01)


@pytest.mark.slow
def test_reproduce_paper_cli_writes_the_report(tmp_path):
    """The command end to end on one (fast-failing) interpretation: report and JSON written, failures listed."""
    import json

    from panel_flutter_ros.cli.main import main

    md, js = tmp_path / "cmp.md", tmp_path / "cmp.json"
    assert main(["reproduce-paper", "--interpretation", "nodal-si", "--out", str(md), "--json", str(js),
                 "--quiet"]) == 0
    text = md.read_text()
    assert "### nodal-si" in text and "FAILED [1]" in text and "not stabilizable" in text
    data = json.loads(js.read_text())
    cells = data["interpretations"][0]["evaluations"]["full"]["cells"]
    assert sum(c["error"] is not None for c in cells) == 18 and len(cells) == 21
