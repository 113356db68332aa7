"""Flutter of a lifting plate with doublet-lattice aerodynamics: FE modes + DLM + p-k.

For a cantilevered plate in low-speed flow (the swept plate of DESIGN §1.7) the panel formula of
DESIGN §1.2 is a wall-panel approximation; this is the lifting-surface answer:

1. the lowest ``modes`` in-vacuo modes of the finite-element plate (structural mass and stiffness
   only: the air's inertia, stiffness and damping all come from the DLM), with the configured
   structural modal damping ``zeta_s``;
2. a doublet-lattice grid of ``n_chord`` x ``n_span`` boxes over the same planform
   (:mod:`~..aero.dlm`), the root plane ``y = 0`` a wall (image wing) unless ``reflection`` is off;
3. splining by the element shape functions (:mod:`~..model.spline`): ``w`` and ``dw/dx`` of every
   mode at the boxes' 3/4-chord points, ``w`` at their 1/4-chord points;
4. generalized aerodynamic forces ``Q(k)`` tabulated on reduced frequencies ``k = omega b / U``
   (``b`` = half the streamwise chord) at the configured Mach number;
5. the p-k method (:mod:`.pk`) over a speed range, flutter and divergence located exactly, and the
   orientation angle between the eigenvectors of the two branches that flutter.

The air density is the config's ``aero.air_density`` (sea level 1.225 kg/m^3 by default).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..aero.dlm import (
    AeroGrid,
    DoubletLattice,
    GafTable,
    SampledModes,
    default_reduced_frequencies,
    gaf_table,
    planform_grid,
)
from ..model.panel import PanelModel
from ..model.spline import shape_matrices
from .pk import AeroelasticSystem, InstabilityPoint, PkResult, pk_sweep


@dataclass(frozen=True)
class DlmSettings:
    """Choices of a DLM flutter analysis (defaults documented in docs/swept_plate.md)."""

    n_chord: int = 8  # boxes along the chord
    n_span: int = 16  # boxes along the span
    modes: int = 6  # in-vacuo modes retained
    reflection: bool = True  # root plane y = 0 is a wall (wind-tunnel wall / splitter plate)
    k_max: float = 6.0  # largest reduced frequency omega b / U of the GAF table
    n_k: int = 16  # reduced frequencies in the table (log-spaced from 1e-3)
    speed_max: float | None = None  # [m/s]; default: see dlm_flutter
    n_speeds: int = 120
    kernel: str = "parabolic"  # panelaero DLM kernel integration

    def __post_init__(self) -> None:
        for name in ("n_chord", "n_span", "modes", "n_k", "n_speeds"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"DLM setting '{name}' must be a positive integer, got {v!r}")
        if self.n_k < 4 or self.n_speeds < 2:
            raise ValueError("DLM settings need n_k >= 4 and n_speeds >= 2")
        if not (math.isfinite(self.k_max) and self.k_max > 0.01):
            raise ValueError(f"DLM setting 'k_max' must be > 0.01, got {self.k_max!r}")
        if self.speed_max is not None and not (math.isfinite(self.speed_max) and self.speed_max > 0):
            raise ValueError(f"DLM setting 'speed_max' must be > 0 m/s, got {self.speed_max!r}")


@dataclass
class DlmFlutterResult:
    settings: DlmSettings
    grid: AeroGrid
    omega: np.ndarray  # in-vacuo [rad/s] of the retained modes
    b_ref: float  # [m]
    rho: float  # [kg/m^3]
    mach: float
    pk: PkResult
    gaf: GafTable
    lift_slope_vlm: float  # dC_L/d alpha [1/rad], steady vortex lattice (panelaero.VLM)
    lift_slope_dlm: float  # the DLM's real part at the table's smallest k (-> VLM as k -> 0)
    angle_pair: tuple[int, int] | None = None  # branches of the orientation angle
    angle_deg: np.ndarray | None = None  # along pk.speeds
    timings_s: dict[str, float] = field(default_factory=dict)

    @property
    def flutter(self) -> InstabilityPoint | None:
        return self.pk.first("flutter")

    @property
    def divergence(self) -> InstabilityPoint | None:
        return self.pk.first("divergence")

    def summary(self) -> dict[str, Any]:
        """JSON-ready numbers."""
        def point(pt: InstabilityPoint | None) -> dict[str, Any] | None:
            if pt is None:
                return None
            return {"speed_m_s": pt.speed, "frequency_hz": pt.frequency_hz, "branch_mode": pt.branch + 1,
                    "partner_mode": None if pt.partner is None else pt.partner + 1,
                    "reduced_frequency": pt.reduced_frequency, "dynamic_pressure_pa": pt.dynamic_pressure}

        s = self.settings
        ang = None
        if self.angle_deg is not None:
            ang = {"modes": [self.angle_pair[0] + 1, self.angle_pair[1] + 1],
                   "curve": [[float(u), float(a)] for u, a in zip(self.pk.speeds, self.angle_deg, strict=True)],
                   "at_flutter_deg": self.angle_at_flutter()}
        return {
            "method": "doublet lattice (panelaero) + p-k",
            "grid": f"{s.n_chord}x{s.n_span}", "reflection": s.reflection, "modes": s.modes, "mach": self.mach,
            "air_density": self.rho, "reference_semichord_m": self.b_ref,
            "lift_slope_vlm_per_rad": self.lift_slope_vlm, "lift_slope_dlm_k0_per_rad": self.lift_slope_dlm,
            "in_vacuo_frequencies_hz": [float(w / (2 * np.pi)) for w in self.omega],
            "speed_range_m_s": [float(self.pk.speeds[0]), float(self.pk.speeds[-1])],
            "flutter": point(self.flutter), "divergence": point(self.divergence),
            "unstable_at_lowest_speed": [j + 1 for j in self.pk.unstable_at_start],
            "orientation_angle": ang,
            "vg": {"speeds_m_s": self.pk.speeds.tolist(), "frequency_hz": self.pk.frequency_hz.T.tolist(),
                   "damping_g": [[None if not math.isfinite(x) else float(x) for x in row]
                                 for row in self.pk.damping_g.T]},
            "timings_s": {k: round(v, 3) for k, v in self.timings_s.items()},
        }

    def angle_at_flutter(self) -> float | None:
        """Orientation angle [deg] interpolated at the flutter speed (None without flutter)."""
        f = self.flutter
        if f is None or self.angle_deg is None:
            return None
        return float(np.interp(f.speed, self.pk.speeds, self.angle_deg))


def planform_of(model: PanelModel, n_chord: int, n_span: int) -> AeroGrid:
    """DLM grid over the model's planform (parallelogram or rectangle, root on ``y = 0``)."""
    g = model.config.geometry
    if g.shape == "parallelogram":
        return planform_grid(g.chord, g.span, g.sweep_deg, n_chord, n_span)
    return planform_grid(g.length_x, g.width_y, 0.0, n_chord, n_span)


def sample_modes(model: PanelModel, grid: AeroGrid, Phi: np.ndarray) -> SampledModes:
    """The FE modes ``Phi`` (n_dof, N) at the grid's points through the element shape functions."""
    Nw_j, Nx_j = shape_matrices(model, grid.downwash_points[:, :2])
    Nw_l, _ = shape_matrices(model, grid.force_points[:, :2])
    return SampledModes(np.asarray(Nw_j @ Phi), np.asarray(Nx_j @ Phi), np.asarray(Nw_l @ Phi))


def dlm_flutter(model: PanelModel, settings: DlmSettings | None = None, *,
                progress: Callable[[str, float], None] | None = None) -> DlmFlutterResult:
    """DLM p-k flutter analysis of ``model`` (see the module docstring).

    Speed range: from ``U_min = omega_N b / k_max`` (the highest retained mode stays inside the GAF
    table) to ``speed_max`` (default ``max(8 U_min, 60 omega_1 b)``, i.e. down to a reduced frequency of
    1/60 for the first mode), ``n_speeds`` points.
    """
    s = settings or DlmSettings()
    t0 = time.perf_counter()
    cfg = model.config
    if cfg.geometry.shape == "parallelogram":
        chord = cfg.geometry.chord
    else:
        chord = cfg.geometry.length_x
    b = 0.5 * chord
    mach = cfg.aero.mach if cfg.aero.mach < 1.0 else 0.0
    if cfg.aero.mach >= 1.0:
        raise ValueError(f"the doublet-lattice method is subsonic; the panel's Mach number is {cfg.aero.mach:g}")
    omega, Phi = model.lowest_modes(s.modes)
    if np.any(omega <= 0):
        raise ValueError("DLM flutter needs a restrained structure (a zero-frequency mode was found)")
    grid = planform_of(model, s.n_chord, s.n_span)
    dlm = DoubletLattice(grid, mach, reflection=s.reflection, method=s.kernel)
    t1 = time.perf_counter()
    modes = sample_modes(model, grid, Phi)
    timings = {"modes_and_spline": t1 - t0}
    t1 = time.perf_counter()
    ks = default_reduced_frequencies(s.k_max, s.n_k)
    table = gaf_table(dlm, modes, b, ks, progress=(lambda f: progress("DLM influence coefficients", f))
                      if progress else None)
    timings["gaf_table"] = time.perf_counter() - t1
    vlm = dlm.lift_slope().real
    dlm_k0 = dlm.lift_slope(dlm.pressure_matrix(ks[0] / b)).real
    zeta = cfg.structural_damping
    n = len(omega)
    sysm = AeroelasticSystem(np.eye(n), np.diag(2 * zeta * omega), np.diag(omega**2), table, b, cfg.aero.air_density,
                             labels=[f"mode {i + 1} ({w / (2 * np.pi):.3g} Hz)" for i, w in enumerate(omega)])
    u_min = float(omega[-1] * b / s.k_max)
    u_max = s.speed_max if s.speed_max is not None else max(8.0 * u_min, 60.0 * float(omega[0]) * b)
    if u_max <= u_min:
        raise ValueError(f"speed_max {u_max:g} m/s must exceed the lowest speed {u_min:.3g} m/s the GAF table "
                         f"allows (omega_N b / k_max); raise k_max or lower the mode count")
    speeds = np.linspace(u_min, u_max, s.n_speeds)
    t1 = time.perf_counter()
    res = pk_sweep(sysm, speeds, progress=(lambda f: progress("p-k sweep", f)) if progress else None)
    timings["pk"] = time.perf_counter() - t1
    out = DlmFlutterResult(s, grid, omega, b, cfg.aero.air_density, mach, res, table, vlm, dlm_k0,
                           timings_s=timings)
    f = out.flutter
    if f is not None and f.partner is not None:
        out.angle_pair = (f.branch, f.partner)
        out.angle_deg = res.orientation_angle(f.branch, f.partner)
    timings["total"] = time.perf_counter() - t0
    return out
