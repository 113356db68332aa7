"""The reference paper's Tables 4–6 side by side with this project's numbers (issue 14, part A).

Wang, Qin & Yang, J. Sound Vib. 331 (2012) 1469–1482, Tables 4–6: closed-loop boundaries
``lambda_cr`` of the simply supported 4x4 panel for three patch layouts and seven settings
(``lambda_d``, ``q``), found on a lambda grid of step 40. The paper's model, state units and
evaluation are not fully stated; an :class:`Interpretation` is one set of physical/numerical
choices (aerodynamic damping on or off, design basis and units, retained modes), stated before
anything is computed, and each is evaluated in every :class:`Evaluation` (reduced design model,
full model, full model with a stability tolerance), each both exactly and on the paper's grid.
The paper's numeric ``q`` values are used as they are in every interpretation: nothing is fitted.

Everything here is pure numpy/scipy (no ROS); :func:`run_comparison` computes, :func:`findings`
checks the paper's qualitative statements, :func:`markdown_report` writes ``docs/paper_comparison.md``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..analysis.flutter import GROWTH_TOL, coalescence_boundary
from ..analysis.grid_search import GridBoundary
from ..config import PanelConfig, load_panel
from ..model.panel import PanelModel
from .lqr import (
    ControllerDesign,
    admissible_mode_count,
    closed_loop_boundary,
    closed_loop_grid_boundary,
    default_scan,
    design_lqr,
)
from .scaling import reference_scales

PAPER = "Z. Wang, X. Qin, H.T.Y. Yang, J. Sound Vib. 331 (2012) 1469–1482, Tables 4–6"
PAPER_GRID_STEP = 40.0
# Trend checks: a change of less than 1 % of the boundary is "no change" (the paper's smallest reported
# change is one grid step, 40 of 480, i.e. 8 %; sub-percent shifts are not what its statements are about).
TREND_RTOL = 0.01
LAYOUTS = ("all", "end", "interior")


@dataclass(frozen=True)
class Setting:
    """One column of the paper's tables: a design (``lambda_d``, ``q``) or the uncontrolled panel."""

    label: str
    lambda_design: float | None = None  # None: uncontrolled
    q: float | None = None

    @property
    def controlled(self) -> bool:
        return self.lambda_design is not None


SETTINGS = (
    Setting("λd=0, q=0.03", 0.0, 0.03),
    Setting("λd=0, q=0.02", 0.0, 0.02),
    Setting("uncontrolled"),
    Setting("λd=200, q=1e-4", 200.0, 1e-4),
    Setting("λd=200, q=1e-3", 200.0, 1e-3),
    Setting("λd=300, q=1e-4", 300.0, 1e-4),
    Setting("λd=300, q=1e-3", 300.0, 1e-3),
)

# The paper's closed-loop lambda_cr (its grid, step 40), per layout, in the order of SETTINGS.
PAPER_LAMBDA_CR: dict[str, tuple[float, ...]] = {
    "all": (200, 360, 480, 560, 680, 600, 840),
    "end": (240, 400, 480, 520, 680, 560, 800),
    "interior": (400, 440, 480, 520, 560, 640, 760),
}


@dataclass(frozen=True)
class Interpretation:
    """One reconstruction of the paper's model and design conventions (chosen before computing)."""

    key: str
    title: str
    rationale: str
    aerodynamic_damping: bool
    basis: str = "modal"  # design basis (lqr.BASES)
    units: str = "si"  # design-state units (scaling.UNITS)
    modes: int | None = None  # retained in-vacuo modes; None = all


@dataclass(frozen=True)
class Evaluation:
    """Where and how a closed loop is judged stable."""

    key: str
    title: str
    reduced: bool  # True: on the N-mode design model; False: on the full finite-element model
    growth_tol: float = GROWTH_TOL  # relative growth max Re(s)/|s| treated as stable


PAPER_TOLERANCE = 1e-3  # default stability tolerance of the "full model, tolerance" evaluation


def evaluations(growth_tol: float = PAPER_TOLERANCE) -> tuple[Evaluation, ...]:
    """The three evaluations: reduced model, full model, full model with stability tolerance ``growth_tol``."""
    if not (math.isfinite(growth_tol) and growth_tol > 0):
        raise ValueError(f"stability tolerance must be a finite number > 0, got {growth_tol!r}")
    return (Evaluation("reduced", "reduced (design) model", True),
            Evaluation("full", "full model", False),
            Evaluation("full_tol", f"full model, tolerance {growth_tol:g}", False, growth_tol))


EVALUATIONS = evaluations()

INTERPRETATIONS = (
    Interpretation(
        "project", "This project's model (aerodynamic damping on), modal SI design, all 64 modes",
        "DESIGN §1.6 as built: piston theory with its aerodynamic damping, design on every in-vacuo mode "
        "(no truncation, no spillover), Q = q I on [eta; eta'] in SI modal units. The paper's uncontrolled "
        "480 says its model has no aerodynamic damping, so this is the reference, not a candidate.",
        aerodynamic_damping=True),
    Interpretation(
        "modal-si-6", "No aerodynamic damping, modal SI design, 6 modes",
        "The paper's undamped model; a small modal design model (the first six in-vacuo modes, the size "
        "typical of modal panel-flutter controllers); Q = q I in SI modal units (eta in sqrt(kg) m).",
        aerodynamic_damping=False, modes=6),
    Interpretation(
        "modal-si-17", "No aerodynamic damping, modal SI design, 17 modes",
        "As modal-si-6 with the smallest mode count whose design model reproduces the full model's "
        "uncontrolled boundary within 1 % (17 modes: 509.38 vs 508.61; 6 modes give 534.38).",
        aerodynamic_damping=False, modes=17),
    Interpretation(
        "modal-nd-6", "No aerodynamic damping, modal nondimensional design, 6 modes",
        "As modal-si-6, but Q = q I weights the classical nondimensional variables (w/h, x/a, "
        "tau = omega_0 t), the units a paper written in nondimensional form would put its q in; u in volts.",
        aerodynamic_damping=False, units="nondimensional", modes=6),
    Interpretation(
        "modal-nd-17", "No aerodynamic damping, modal nondimensional design, 17 modes",
        "As modal-nd-6 with 17 modes.", aerodynamic_damping=False, units="nondimensional", modes=17),
    Interpretation(
        "modal-ndu-6", "No aerodynamic damping, modal nondimensional design and input, 6 modes",
        "As modal-nd-6, and the input is also nondimensional: the piezo moment over D h / a^2 "
        "(u = V / V_ref, V_ref = 90.7 V), so R = I weights that instead of volts.",
        aerodynamic_damping=False, units="nondimensional_input", modes=6),
    Interpretation(
        "modal-ndu-17", "No aerodynamic damping, modal nondimensional design and input, 17 modes",
        "As modal-ndu-6 with 17 modes.", aerodynamic_damping=False, units="nondimensional_input", modes=17),
    Interpretation(
        "nodal-si", "No aerodynamic damping, nodal SI design (full order, Q = q I on [W; W'])",
        "A direct LQR on the finite-element state, as a paper without a modal reduction would do; "
        "W in m, rad, 1/m.", aerodynamic_damping=False, basis="nodal"),
    Interpretation(
        "nodal-ndu", "No aerodynamic damping, nodal nondimensional design and input (full order)",
        "The nodal design in the nondimensional variables (w/h, slopes a/h, tau, u = V/V_ref).",
        aerodynamic_damping=False, basis="nodal", units="nondimensional_input"),
)


# ------------------------------------------------------------------------------ results


@dataclass
class Cell:
    """One table entry under one interpretation and evaluation.

    ``exact``: the boundary located exactly (None: stable up to ``lam_max``; 0 with
    ``unstable_at_start``: unstable already at lambda = 0); ``grid``: the fixed-step search.
    ``error``: the design failure (then every number is None).
    """

    layout: str
    setting: Setting
    paper: float
    exact: float | None = None
    unstable_at_start: bool = False
    grid: GridBoundary | None = None
    error: str | None = None

    @property
    def grid_value(self) -> float | None:
        """The paper's convention: the last stable grid point (its uncontrolled 480 is one)."""
        if self.grid is None:
            return None
        return self.grid.last_stable if self.grid.first_unstable is not None else math.inf

    @property
    def exact_value(self) -> float | None:
        if self.error is not None:
            return None
        return math.inf if self.exact is None else self.exact


@dataclass
class InterpretationResult:
    interpretation: Interpretation
    cells: dict[str, list[Cell]]  # evaluation key -> cells (layout-major, SETTINGS order)
    lam_max: float
    evaluations: tuple[Evaluation, ...] = ()
    seconds: float = 0.0

    def table(self, evaluation: str) -> dict[str, list[Cell]]:
        out: dict[str, list[Cell]] = {lay: [] for lay in LAYOUTS}
        for c in self.cells[evaluation]:
            out[c.layout].append(c)
        return out


@dataclass
class SupersonicCheck:
    """Frequencies and uncontrolled boundaries of the 4x4 panel versus exact values and the paper."""

    frequencies_nd: list[float]  # omega a^2 sqrt(rho h / D), FE 4x4
    frequencies_exact: list[float]  # pi^2 (m^2 + n^2)
    mode_labels: list[str]
    coalescence: float  # exact, 4x4, undamped
    coalescence_grid_last_stable: float
    coalescence_grid_first_unstable: float
    damped_stability: float  # with piston-theory aerodynamic damping, exact
    damped_grid_last_stable: float
    converged_reference: float = 512.6  # DESIGN §1.4 (sine-series Galerkin: 512.65)
    paper_uncontrolled: float = 480.0


@dataclass
class Comparison:
    results: list[InterpretationResult]
    supersonic: SupersonicCheck
    panel: str
    notes: list[str] = field(default_factory=list)
    seconds: float = 0.0


# ------------------------------------------------------------------------------ computation


def paper_panel(aerodynamic_damping: bool, base: PanelConfig | None = None) -> PanelModel:
    """The 4x4 simply supported square panel of DESIGN §1.7 (``ss_square``), damping switched as asked."""
    cfg = load_panel("ss_square") if base is None else base
    return PanelModel.from_config(cfg.with_aerodynamic_damping(aerodynamic_damping))


def _evaluate(model: PanelModel, design: ControllerDesign | None, ev: Evaluation, step: float,
              lam_max: float) -> tuple[float | None, bool, GridBoundary]:
    reduced = ev.reduced and design is not None
    b = closed_loop_boundary(model, design, reduced=reduced, lam_max=lam_max, growth_tol=ev.growth_tol)
    g = closed_loop_grid_boundary(model, design, step, reduced=reduced, lam_max=lam_max, growth_tol=ev.growth_tol)
    if b is None:
        return None, False, g
    return b.lam, b.unstable_at_start, g


def _reduced_open_loop(model: PanelModel, modes: int, ev: Evaluation, step: float,
                       lam_max: float) -> tuple[float | None, bool, GridBoundary]:
    """Uncontrolled boundary of the N-mode design model (what a reduced-model evaluation compares with)."""
    from ..analysis.flutter import stability_boundary
    from ..analysis.grid_search import grid_boundary, state_growth
    from .actuators import actuator_layout
    from .lqr import modal_basis, modal_state_matrices

    E = actuator_layout(model, "all").E
    _, Phi = modal_basis(model, modes)
    fn = lambda x: modal_state_matrices(model, x, E, Phi)[0]  # noqa: E731
    guess, _ = default_scan(model, lam_max)
    b = stability_boundary(fn, guess, lam_max=lam_max, tol=ev.growth_tol)
    g = grid_boundary(state_growth(fn), step, lam_max, tol=ev.growth_tol)
    return (None, False, g) if b is None else (b.lam, b.unstable_at_start, g)


def run_interpretation(interp: Interpretation, *, step: float = PAPER_GRID_STEP, lam_max: float | None = None,
                       evaluations: Sequence[Evaluation] | None = None, base: PanelConfig | None = None,
                       progress: Callable[[str], None] | None = None) -> InterpretationResult:
    """Design every (layout, setting) of the paper under ``interp`` and evaluate each closed loop.

    ``evaluations`` default: :data:`EVALUATIONS`; a full-order design has no separate design model, so
    its reduced-model evaluation is dropped.
    ``lam_max`` default: 10x the two-mode coalescence estimate. Design failures are kept as cells
    with ``error`` set; nothing is dropped.
    """
    t0 = time.perf_counter()
    model = paper_panel(interp.aerodynamic_damping, base)
    _, lmax = default_scan(model, lam_max)
    modes = interp.modes
    if modes is not None and admissible_mode_count(model, modes) != modes:
        raise ValueError(f"interpretation {interp.key}: {modes} modes would split a degenerate pair")
    full_order = interp.basis == "nodal" or modes is None or modes == model.n_dof
    evs = tuple(EVALUATIONS if evaluations is None else evaluations)
    if full_order:
        evs = tuple(e for e in evs if not e.reduced)
    if not evs:
        raise ValueError(f"interpretation {interp.key}: no evaluation applies (a full-order design has no "
                         "reduced model)")
    cells: dict[str, list[Cell]] = {e.key: [] for e in evs}
    for layout in LAYOUTS:
        for setting, paper in zip(SETTINGS, PAPER_LAMBDA_CR[layout], strict=True):
            design = None
            error = None
            if setting.controlled:
                design = design_lqr(model, layout, setting.lambda_design, setting.q, n_modes=modes,
                                    basis=interp.basis, units=interp.units)
                error = design.error
            for ev in evs:
                cell = Cell(layout, setting, float(paper), error=error)
                if error is None:
                    if design is None and ev.reduced and modes is not None:
                        cell.exact, cell.unstable_at_start, cell.grid = _reduced_open_loop(model, modes, ev, step,
                                                                                           lmax)
                    else:
                        cell.exact, cell.unstable_at_start, cell.grid = _evaluate(model, design, ev, step, lmax)
                cells[ev.key].append(cell)
            if progress:
                progress(f"{interp.key}: {layout} {setting.label}")
    return InterpretationResult(interp, cells, lmax, evs, time.perf_counter() - t0)


def supersonic_check(base: PanelConfig | None = None, step: float = PAPER_GRID_STEP) -> SupersonicCheck:
    """The 4x4 panel's nondimensional frequencies against ``pi^2 (m^2 + n^2)`` and its uncontrolled boundaries."""
    undamped = paper_panel(False, base)
    damped = paper_panel(True, base)
    omega, _ = undamped.lowest_modes(6)
    nd = [float(w / undamped.frequency_scale) for w in omega]
    pairs = sorted((m * m + n * n, m, n) for m in range(1, 4) for n in range(1, 4))[:6]
    exact = [float(np.pi**2 * s) for s, _, _ in pairs]
    labels = [f"({m},{n})" for _, m, n in pairs]
    co = coalescence_boundary(undamped)
    g_un = closed_loop_grid_boundary(undamped, None, step)
    st = closed_loop_boundary(damped, None)
    g_da = closed_loop_grid_boundary(damped, None, step)
    return SupersonicCheck(nd, exact, labels, co.lam, float(g_un.last_stable), float(g_un.first_unstable),
                           float(st.lam), float(g_da.last_stable))


def run_comparison(interpretations: Sequence[Interpretation] = INTERPRETATIONS, *, step: float = PAPER_GRID_STEP,
                   growth_tol: float = PAPER_TOLERANCE, base: PanelConfig | None = None,
                   progress: Callable[[str], None] | None = None) -> Comparison:
    """Every interpretation, every evaluation, plus the supersonic check: what the report is made of."""
    t0 = time.perf_counter()
    evs = evaluations(growth_tol)
    res = [run_interpretation(i, step=step, evaluations=evs, base=base, progress=progress)
           for i in interpretations]
    sup = supersonic_check(base, step)
    name = (base or load_panel("ss_square")).name
    return Comparison(res, sup, name, seconds=time.perf_counter() - t0)


# ------------------------------------------------------------------------------ scoring


def fit(cells: Sequence[Cell], value: Callable[[Cell], float | None]) -> dict[str, Any]:
    """Agreement with the paper over a set of cells: mean |relative deviation| of the finite values,
    how many cells are within one grid step (40) of the paper, and how many have no finite value."""
    dev, within, missing = [], 0, 0
    for c in cells:
        v = value(c)
        if v is None or not math.isfinite(v):
            missing += 1
            continue
        dev.append(abs(v / c.paper - 1.0))
        within += abs(v - c.paper) <= PAPER_GRID_STEP + 1e-9
    return {"n": len(cells), "finite": len(dev), "missing": missing, "within_step": within,
            "mean_abs_rel_dev": float(np.mean(dev)) if dev else None}


def control_effect(cells: Sequence[Cell], value: Callable[[Cell], float | None]) -> dict[str, float | None]:
    """Largest gain of a lambda_d > 0 design over the uncontrolled boundary of the same layout, and the
    range of changes the lambda_d = 0 designs make (finite values only; None when there are none)."""
    unc = {c.layout: value(c) for c in cells if not c.setting.controlled}
    gains, zero = [], []
    for c in cells:
        v, u = value(c), unc.get(c.layout)
        if not c.setting.controlled or v is None or u is None or not (math.isfinite(v) and math.isfinite(u)):
            continue
        (gains if c.setting.lambda_design > 0 else zero).append(v - u)
    return {"max_gain": max(gains) if gains else None, "zero_min": min(zero) if zero else None,
            "zero_max": max(zero) if zero else None}


def baseline_fit(value: float) -> dict[str, Any]:
    """:func:`fit` of a table whose every cell is ``value`` (e.g. the uncontrolled 480: no control effect)."""
    cells = [Cell(lay, st, float(p)) for lay in LAYOUTS for st, p in zip(SETTINGS, PAPER_LAMBDA_CR[lay], strict=True)]
    return fit(cells, lambda c: value)


@dataclass(frozen=True)
class Finding:
    key: str
    statement: str
    verdict: str  # "agrees" | "disagrees" | "cannot tell"
    detail: str


def _vals(table: dict[str, list[Cell]], value: Callable[[Cell], float | None]) -> dict[str, list[float | None]]:
    return {lay: [value(c) for c in cells] for lay, cells in table.items()}


def findings(table: dict[str, list[Cell]], value: Callable[[Cell], float | None] | None = None) -> list[Finding]:
    """The paper's qualitative statements checked one by one on a table (layout -> cells in SETTINGS order).

    ``value`` default: the exact boundary; the paper's own trends are read off its grid, so the report
    checks both. Changes below :data:`TREND_RTOL` count as no change. A design failure makes a
    statement "cannot tell" for the cells it touches.
    """
    value = value or (lambda c: c.exact_value)
    v = _vals(table, value)
    i = {s.label: k for k, s in enumerate(SETTINGS)}
    out: list[Finding] = []

    def cmp(lay: str, a: str, b: str) -> str | None:
        x, y = v[lay][i[a]], v[lay][i[b]]
        if x is None or y is None:
            return None
        if x == y or (math.isfinite(x) and math.isfinite(y) and abs(x - y) <= TREND_RTOL * max(abs(x), abs(y))):
            return "eq"  # below the trend resolution: no change
        return "gt" if x > y else "lt"

    def show(lay: str, *labels: str) -> str:
        return f"{lay}: " + ", ".join(_fmt(v[lay][i[lb]]) for lb in labels)

    # 1. lambda_d = 0: the boundary rises as q decreases
    r = [cmp(lay, "λd=0, q=0.02", "λd=0, q=0.03") for lay in LAYOUTS]
    out.append(Finding("ld0_q", "λd = 0: the boundary rises as q decreases (q = 0.02 above q = 0.03)",
                       _verdict(r, "gt"), "; ".join(show(lay, "λd=0, q=0.03", "λd=0, q=0.02") for lay in LAYOUTS)))
    # 2. lambda_d = 200/300: the boundary rises as q increases
    r = [cmp(lay, f"λd={d}, q=1e-3", f"λd={d}, q=1e-4") for lay in LAYOUTS for d in (200, 300)]
    out.append(Finding("ld_q", "λd = 200 or 300: the boundary rises as q increases (q = 1e-3 above q = 1e-4)",
                       _verdict(r, "gt"),
                       "; ".join(show(lay, "λd=200, q=1e-4", "λd=200, q=1e-3", "λd=300, q=1e-4", "λd=300, q=1e-3")
                                 for lay in LAYOUTS)))
    # 3. only lambda_d = 200/300 lift the boundary above the uncontrolled value
    r = []
    for lay in LAYOUTS:
        for s in SETTINGS:
            if s.controlled:
                c = cmp(lay, s.label, "uncontrolled")
                r.append(None if c is None else ("ok" if (c == "gt") == (s.lambda_design > 0) else "no"))
    out.append(Finding("above_uncontrolled", "only λd = 200/300 lift the boundary above the uncontrolled value "
                       "(every λd = 0 design below it, every λd = 200/300 design above)", _verdict(r, "ok"),
                       "uncontrolled: " + ", ".join(f"{lay} {_fmt(v[lay][i['uncontrolled']])}" for lay in LAYOUTS)))
    # 4. all > end ≈ interior in effect (mean gain of the lambda_d = 200/300 designs over uncontrolled)
    gains = {}
    for lay in LAYOUTS:
        u0 = v[lay][i["uncontrolled"]]
        g = [v[lay][k] - u0 for k, s in enumerate(SETTINGS)
             if s.controlled and s.lambda_design > 0 and v[lay][k] is not None and u0 is not None]
        gains[lay] = float(np.mean(g)) if len(g) == 4 and all(map(math.isfinite, g)) else None
    if any(g is None for g in gains.values()):
        verdict = "cannot tell"
    else:
        close = abs(gains["end"] - gains["interior"]) <= 0.25 * max(abs(gains["end"]), abs(gains["interior"]), 1e-12)
        verdict = "agrees" if gains["all"] > max(gains["end"], gains["interior"]) and close else "disagrees"
    out.append(Finding("layouts", "all > end ≈ interior in effect (mean gain of the λd = 200/300 designs over the "
                       "uncontrolled boundary; ≈: within 25 %)", verdict,
                       ", ".join(f"{lay} {_fmt(g, signed=True)}" for lay, g in gains.items())))
    return out


def _verdict(results: list[str | None], want: str) -> str:
    if any(r is None for r in results):
        return "cannot tell"
    return "agrees" if all(r == want for r in results) else "disagrees"


def _fmt(x: float | None, signed: bool = False) -> str:
    if x is None:
        return "n/a"
    if not math.isfinite(x):
        return "stable"
    return f"{x:+.1f}" if signed else f"{x:.1f}"


# ------------------------------------------------------------------------------ report


def cell_text(c: Cell) -> str:
    """``grid (exact)``: the paper's method first. ``FAILED [n]`` is rendered by the caller."""
    g, e = c.grid_value, c.exact_value
    gs = "—" if g is None else ("stable" if not math.isfinite(g) else f"{g:.0f}")
    if e is None:
        es = "?"
    elif not math.isfinite(e):
        es = f"> {c.grid.lam_max:.0f}" if c.grid else "stable"
    elif c.unstable_at_start:
        es = "0⁺"
    else:
        es = f"{e:.1f}"
    return f"{gs} ({es})"


def markdown_report(cmp: Comparison, command: str) -> str:
    """``docs/paper_comparison.md``: every table, score and finding, with how it was made."""
    L: list[str] = []
    add = L.append
    add("# The reference paper's Tables 4–6, side by side")
    add("")
    add(f"Generated by `{command}` ({cmp.seconds:.0f} s on this machine). Do not edit by hand: rerun the "
        "command. Source of the paper's numbers: " + PAPER + ".")
    add("")
    add("Every number here is computed by this repository on the paper's 4x4 BFS mesh of the simply supported "
        "square panel (`ss_square`). The paper's numeric q values are used as they are under every "
        "interpretation: an interpretation is a physical/numerical choice stated before its results, and its "
        "results are reported whatever they are. Nothing is fitted to the paper's table.")
    add("")
    add("## The paper's table (its λ grid, step 40)")
    add("")
    add("| layout | " + " | ".join(s.label for s in SETTINGS) + " |")
    add("|---|" + "---|" * len(SETTINGS))
    for lay in LAYOUTS:
        add(f"| {lay} | " + " | ".join(f"{v:g}" for v in PAPER_LAMBDA_CR[lay]) + " |")
    add("")
    add("## How to read the tables below")
    add("")
    add("* A cell is `grid (exact)`: **grid** = the paper's method, the last stable point of the λ grid "
        "0, 40, 80, … (the paper's uncontrolled 480 is that for the exact 508.61); **exact** = the "
        "boundary located by a scan and Brent's method to 1e-8 (DESIGN §1.4). `—` on the grid: unstable "
        "already at λ = 0; `0⁺`: the exact boundary is at λ = 0 (unstable for every λ > 0); "
        f"`stable` / `> N`: stable up to the scan limit (10x the two-mode estimate, λ = "
        f"{cmp.results[0].lam_max:.0f}).")
    add("* Stable means `max Re(s)/|s| ≤ tol` over all eigenvalues of the closed loop with the gain fixed "
        "while λ varies; `tol` = 1e-7 (round-off on undamped modes) unless the evaluation says otherwise.")
    add("* Evaluations: **reduced** — the closed loop of the N-mode design model (its uncontrolled column is "
        "that model's own open loop); **full** — the full 64-DOF model with the fixed gain (spillover into "
        "unmodelled modes counts); **full, tolerance** — the same, relative growth below the tolerance "
        "(1e-3: a damping ratio of −0.1 %) ignored, as a time-domain check over a few cycles would miss it.")
    add("* `FAILED [n]`: the LQR design itself failed; reasons below each table.")
    add("")
    add("## Score: agreement with the paper")
    add("")
    add("Over the 21 cells (18 designs and the uncontrolled column) of each interpretation and evaluation: mean "
        "|relative deviation| of the grid values (the paper's method) from the paper's, cells within one grid "
        "step (±40) of the paper's value, cells without a finite value (failed design, or stable to the limit), "
        "and how many of the paper's four qualitative statements (below) hold on the grid values and on the "
        "exact values.")
    add("")
    add("| interpretation | evaluation | mean abs. rel. deviation (grid) | within ±40 | no value | "
        "statements agreeing (grid) | (exact) | largest gain, λd > 0 (exact) | change, λd = 0 (exact) |")
    add("|---|---|---|---|---|---|---|---|---|")
    scores = []
    for r in cmp.results:
        for ev in _evaluations_of(r):
            cells = r.cells[ev.key]
            fg = fit(cells, lambda c: c.grid_value)
            agree = sum(f.verdict == "agrees" for f in findings(r.table(ev.key), lambda c: c.grid_value))
            agree_x = sum(f.verdict == "agrees" for f in findings(r.table(ev.key)))
            dev = "n/a" if fg["mean_abs_rel_dev"] is None else f"{100 * fg['mean_abs_rel_dev']:.1f} %"
            eff = control_effect(cells, lambda c: c.exact_value)
            scores.append({"key": r.interpretation.key, "evaluation": ev.title, "fit": fg, "agree": agree,
                           "agree_exact": agree_x, "effect": eff})
            zero = ("n/a" if eff["zero_min"] is None
                    else f"{eff['zero_min']:+.0f} … {eff['zero_max']:+.0f}")
            add(f"| {r.interpretation.key} | {ev.title} | {dev} | {fg['within_step']}/{fg['n']} | "
                f"{fg['missing']} | {agree}/4 | {agree_x}/4 | {_fmt(eff['max_gain'], signed=True)} | {zero} |")
    base = baseline_fit(cmp.supersonic.coalescence_grid_last_stable)
    add(f"| *baseline: every cell = uncontrolled {cmp.supersonic.coalescence_grid_last_stable:g} (no control "
        f"effect at all)* | — | {100 * base['mean_abs_rel_dev']:.1f} % | {base['within_step']}/{base['n']} "
        "| 0 | — | — | — | — |")
    pe = control_effect([Cell(lay, st, float(p), exact=float(p)) for lay in LAYOUTS
                         for st, p in zip(SETTINGS, PAPER_LAMBDA_CR[lay], strict=True)], lambda c: c.exact)
    add(f"| *the paper* | — | 0 % | 21/21 | 0 | 4/4 | 4/4 | {pe['max_gain']:+.0f} | "
        f"{pe['zero_min']:+.0f} … {pe['zero_max']:+.0f} |")
    add("")
    complete = [sc for sc in scores if sc["fit"]["missing"] == 0]
    if complete:
        b = min(complete, key=lambda sc: (sc["fit"]["mean_abs_rel_dev"], -sc["fit"]["within_step"]))
        bd = b["fit"]["mean_abs_rel_dev"]
        verdict = ("better than" if bd < base["mean_abs_rel_dev"] else "no better than")
        add(f"**Best fit** among the interpretations with a value in every cell: **{b['key']}, {b['evaluation']}** "
            f"— mean deviation {100 * bd:.1f} %, {b['fit']['within_step']}/21 cells within ±40, "
            f"{b['agree']}/4 statements on the grid ({b['agree_exact']}/4 exact); that is {verdict} the "
            f"no-control baseline ({100 * base['mean_abs_rel_dev']:.1f} %).")
    gains = [sc["effect"]["max_gain"] for sc in scores if sc["effect"]["max_gain"] is not None]
    if gains:
        add(f"\nThe control effect of the paper's q values: the largest gain of any λd = 200/300 design in any "
            f"interpretation is {max(gains):+.1f} (exact), against the paper's {pe['max_gain']:+.0f}; the paper's "
            f"λd = 0 designs change the boundary by {pe['zero_min']:+.0f} … {pe['zero_max']:+.0f}.")
    for key, what in (("agree", "on the grid values"), ("agree_exact", "on the exact values")):
        most = max(sc[key] for sc in scores) if scores else 0
        best = [f"{sc['key']} / {sc['evaluation']}" for sc in scores if sc[key] == most]
        add(f"\nMost of the paper's four statements reproduced {what} by any interpretation and evaluation: "
            f"{most}/4" + (f" ({', '.join(best[:4])}{', …' if len(best) > 4 else ''})." if most else "."))
    add("")
    add("## Supersonic frequencies and the uncontrolled boundary")
    add("")
    sup = cmp.supersonic
    add("Nondimensional frequencies `omega a^2 sqrt(rho h / D)` of the 4x4 BFS model against the exact "
        "`pi^2 (m^2 + n^2)` (the paper's own frequency values are not in the material this project has; its "
        "mesh and element are the same, so a correct implementation gives these):")
    add("")
    add("| mode (m,n) | exact | this project, 4x4 BFS | difference |")
    add("|---|---|---|---|")
    for lab, fe, ex in zip(sup.mode_labels, sup.frequencies_nd, sup.frequencies_exact, strict=True):
        add(f"| {lab} | {ex:.4f} | {fe:.4f} | {100 * (fe / ex - 1):+.2f} % |")
    add("")
    add("| uncontrolled boundary | λ_cr |")
    add("|---|---|")
    add(f"| paper (4x4, grid step 40) | {sup.paper_uncontrolled:g} |")
    add(f"| this project, 4x4, no aerodynamic damping, exact (coalescence) | {sup.coalescence:.2f} |")
    add(f"| this project, 4x4, no aerodynamic damping, grid step 40: last stable / first unstable | "
        f"{sup.coalescence_grid_last_stable:g} / {sup.coalescence_grid_first_unstable:g} |")
    add(f"| this project, 4x4, with piston-theory aerodynamic damping (Mach 2), exact | {sup.damped_stability:.2f} |")
    add(f"| this project, 4x4, with aerodynamic damping, grid step 40, last stable | {sup.damped_grid_last_stable:g} |")
    add(f"| converged value (DESIGN §1.4; sine-series Galerkin 512.65) | {sup.converged_reference:g} |")
    add("")
    add("The paper's 480 is exactly what the undamped 4x4 model gives on the step-40 grid (last stable "
        "point); with the aerodynamic damping the same grid would report "
        f"{sup.damped_grid_last_stable:g}. So the paper's model has no aerodynamic damping, its uncontrolled "
        "value is the coalescence seen on its grid, and its numbers carry the grid's −0…−40 bias.")
    add("")
    add("## Each interpretation")
    for r in cmp.results:
        it = r.interpretation
        add("")
        add(f"### {it.key}: {it.title}")
        add("")
        add(f"*Choice:* {it.rationale}")
        add(f"*Settings:* aerodynamic damping {'on' if it.aerodynamic_damping else 'off'}, basis `{it.basis}`, "
            f"units `{it.units}`, modes {it.modes or 'all'}; computed in {r.seconds:.0f} s.")
        for ev in _evaluations_of(r):
            add("")
            add(f"**Evaluation: {ev.title}** — `grid (exact)`; paper's value below each")
            add("")
            add("| layout | " + " | ".join(s.label for s in SETTINGS) + " |")
            add("|---|" + "---|" * len(SETTINGS))
            notes: dict[str, int] = {}
            tab = r.table(ev.key)
            for lay in LAYOUTS:
                row = []
                for c in tab[lay]:
                    if c.error:
                        n = notes.setdefault(c.error, len(notes) + 1)
                        row.append(f"FAILED [{n}]")
                    else:
                        row.append(cell_text(c))
                add(f"| {lay} | " + " | ".join(row) + " |")
                add("| *paper* | " + " | ".join(f"*{v:g}*" for v in PAPER_LAMBDA_CR[lay]) + " |")
            for reason, n in notes.items():
                add(f"\n[{n}] {reason}")
            add("")
            add("Qualitative statements of the paper, checked on the grid values (the paper's method) and on the "
                "exact values (a change below 1 % counts as none):")
            add("")
            for fg, fx in zip(findings(tab, lambda c: c.grid_value), findings(tab), strict=True):
                add(f"* {fg.statement}: grid **{fg.verdict}** ({fg.detail}); exact **{fx.verdict}** ({fx.detail})")
    add("")
    return "\n".join(L) + "\n"


def _evaluations_of(r: InterpretationResult) -> list[Evaluation]:
    return list(r.evaluations)


def comparison_json(cmp: Comparison) -> dict[str, Any]:
    """JSON-ready form of a :class:`Comparison` (cells with grid and exact values)."""

    def num(x: float | None) -> float | str | None:
        return None if x is None else (x if math.isfinite(x) else "stable")

    out: dict[str, Any] = {"paper": PAPER, "grid_step": PAPER_GRID_STEP, "seconds": cmp.seconds,
                           "settings": [s.label for s in SETTINGS], "paper_lambda_cr": PAPER_LAMBDA_CR,
                           "interpretations": []}
    for r in cmp.results:
        evs = {}
        for ev in _evaluations_of(r):
            evs[ev.key] = {
                "title": ev.title, "growth_tol": ev.growth_tol,
                "cells": [{"layout": c.layout, "setting": c.setting.label, "paper": c.paper,
                           "grid_last_stable": num(c.grid_value), "exact": num(c.exact_value),
                           "unstable_at_start": c.unstable_at_start, "error": c.error} for c in r.cells[ev.key]],
                "fit_grid": fit(r.cells[ev.key], lambda c: c.grid_value),
                "findings_grid": [f.__dict__ for f in findings(r.table(ev.key), lambda c: c.grid_value)],
                "findings_exact": [f.__dict__ for f in findings(r.table(ev.key))]}
        it = r.interpretation
        out["interpretations"].append({"key": it.key, "title": it.title, "rationale": it.rationale,
                                       "aerodynamic_damping": it.aerodynamic_damping, "basis": it.basis,
                                       "units": it.units, "modes": it.modes, "lam_max": r.lam_max,
                                       "evaluations": evs})
    s = cmp.supersonic
    out["supersonic"] = dict(s.__dict__)
    out["reference_scales"] = reference_scales(paper_panel(False))
    return out
