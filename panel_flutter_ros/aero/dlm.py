"""Doublet-lattice unsteady aerodynamics on a lifting-surface planform (panelaero, DLR).

The doublet-lattice method (Albano & Rodden 1969; Rodden, Taylor & McIntosh 1998), the
industry standard for subsonic flutter (MSC Nastran SOL 145), divides the planform into
trapezoidal boxes with their edges along the flow. Each box carries an acceleration-potential
doublet line on its 1/4-chord line; the normalwash is satisfied at its 3/4-chord point. The
aerodynamic influence coefficients come from ``panelaero`` (Voß, DLR-IB-AE-GO-2020-137, 2020,
validated against MSC Nastran): ``panelaero.DLM.calc_Qjj(aerogrid, Ma, k)`` returns ``Q_jj`` with

    Delta c_p = Q_jj(k) w_j,     w_j = (normalwash at the 3/4-chord points) / U

for harmonic motion at ``k = omega / U`` [1/m] (panelaero's "classical" dimensional definition;
the reduced frequency is ``k_r = omega b_ref / U``). ``panelaero.VLM.calc_Qjj`` is the steady
vortex-lattice limit, which the DLM adds its oscillatory increment to.

Conventions (checked against Theodorsen's 2-D theory in the tests): ``z`` up, flow along ``+x``,
``Delta c_p > 0`` lifts the box (force ``q A Delta c_p`` along the box normal ``+z``, applied at
the 1/4-chord point, as Nastran does). A surface deflection ``w(x, y) e^{i omega t}`` (``+z``)
makes the flow meet the surface at the angle of attack

    w_j = -(dw/dx + (i omega / U) w)      at the 3/4-chord point of each box

(a nose-up pitch ``theta`` has ``dw/dx = -theta`` and gives ``w_j = theta``). The generalized
aerodynamic force on mode ``i`` from mode ``j`` per unit dynamic pressure ``q = rho U^2 / 2`` is

    Q_ij(k) = sum_boxes  w_i(l-point) A Delta c_p[mode j]

so the equations of motion in modal coordinates read ``M eta'' + C eta' + K eta = q Q(k) eta``.

Wall-mounted cantilevers: ``reflection=True`` adds the mirror image of the planform about the
root plane ``y = 0`` (a wind-tunnel wall or splitter plate is a symmetry plane of the flow), with
the same normalwash (symmetric motion); only the real half's loads do work on the structure.

Modes reach the aerodynamic grid as sampled arrays (``w`` and ``dw/dx`` at the 3/4-chord
points, ``w`` at the 1/4-chord points); :mod:`panel_flutter_ros.model.spline` samples them from
the finite-element shape functions, and any other structure (e.g. a beam) can provide its own.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import scipy.interpolate as si


class DlmError(RuntimeError):
    """The doublet-lattice computation cannot be done as asked (missing package, bad grid)."""


def _panelaero():
    saved = np.geterr()  # panelaero.DLM calls np.seterr(all="ignore") at import: keep it local
    try:
        from panelaero import DLM, VLM
    except ImportError as exc:  # pragma: no cover - install problem
        raise DlmError("the doublet-lattice method needs the 'panelaero' package (pip install panelaero)") from exc
    finally:
        np.seterr(**saved)
    return DLM, VLM


# ------------------------------------------------------------------------------ the aerodynamic grid


@dataclass(frozen=True)
class AeroGrid:
    """Trapezoidal boxes, corners (n, 4, 3) [m] ordered 1 = inboard leading, 2 = inboard trailing,
    3 = outboard trailing, 4 = outboard leading (panelaero/Nastran CAERO1 order, boxes defined from
    left to right so their normals point up). Edges 1-2 and 4-3 run along the flow (+x)."""

    corners: np.ndarray
    n_chord: int = 0
    n_span: int = 0

    def __post_init__(self) -> None:
        c = np.asarray(self.corners, dtype=float)
        if c.ndim != 3 or c.shape[1:] != (4, 3) or len(c) == 0:
            raise DlmError(f"aero grid corners must be (n, 4, 3), got {c.shape}")
        if not np.all(np.isfinite(c)):
            raise DlmError("aero grid corners must be finite")
        object.__setattr__(self, "corners", c)
        if np.any(self.chord <= 0) or np.any(self.area <= 0):
            raise DlmError("every box needs a positive chord and area (corners out of order?)")

    @property
    def n(self) -> int:
        return len(self.corners)

    @cached_property
    def _edges(self) -> tuple[np.ndarray, ...]:
        C = self.corners
        l1 = C[:, 1] - C[:, 0]  # inboard edge, along the flow
        l2 = C[:, 2] - C[:, 3]  # outboard edge
        b1 = C[:, 3] - C[:, 0]  # leading edge of the box
        b2 = C[:, 2] - C[:, 1]
        return l1, l2, b1, b2

    @cached_property
    def chord(self) -> np.ndarray:
        """Mean streamwise box chord [m]."""
        l1, l2, _, _ = self._edges
        return 0.5 * (l1[:, 0] + l2[:, 0])

    @cached_property
    def area(self) -> np.ndarray:
        l1, l2, b1, b2 = self._edges
        return np.linalg.norm(np.cross(0.5 * (l1 + l2), 0.5 * (b1 + b2)), axis=1)

    @cached_property
    def normal(self) -> np.ndarray:
        l1, _, b1, _ = self._edges
        n = np.cross(l1, b1)
        return n / np.linalg.norm(n, axis=1)[:, None]

    def _chord_point(self, fraction: float) -> np.ndarray:
        l1, l2, b1, _ = self._edges
        return self.corners[:, 0] + fraction * 0.5 * (l1 + l2) + 0.5 * b1

    @cached_property
    def force_points(self) -> np.ndarray:
        """1/4-chord points at mid-span of each box (n, 3): where the box's lift acts."""
        return self._chord_point(0.25)

    @cached_property
    def downwash_points(self) -> np.ndarray:
        """3/4-chord points at mid-span (n, 3): where the normalwash is imposed."""
        return self._chord_point(0.75)

    @property
    def planform_area(self) -> float:
        return float(self.area.sum())

    def panelaero(self) -> dict:
        """The ``aerogrid`` dictionary panelaero expects."""
        l1, l2, _, _ = self._edges
        return {"l": self.chord.copy(), "A": self.area.copy(), "N": self.normal.copy(),
                "offset_l": self.force_points.copy(), "offset_k": self._chord_point(0.5),
                "offset_j": self.downwash_points.copy(),
                "offset_P1": self.corners[:, 0] + 0.25 * l1, "offset_P3": self.corners[:, 3] + 0.25 * l2,
                "n": self.n}

    def mirrored(self) -> AeroGrid:
        """Image about ``y = 0``, corners re-ordered so the boxes are again defined left to right."""
        m = self.corners * np.array([1.0, -1.0, 1.0])
        return AeroGrid(m[:, [3, 2, 1, 0]], self.n_chord, self.n_span)


def planform_grid(chord: float, span: float, sweep_deg: float, n_chord: int, n_span: int,
                  x_leading_root: float = 0.0) -> AeroGrid:
    """Boxes on a parallelogram: root chord on ``y = 0`` from ``x_leading_root`` to ``+ chord``,
    leading edge ``x = x_leading_root + y tan(sweep)``, ``span`` normal to the root. Equal chordwise
    and spanwise divisions (``n_chord`` x ``n_span`` boxes), spanwise strips outermost last."""
    if chord <= 0 or span <= 0:
        raise DlmError(f"planform needs chord and span > 0, got {chord!r}, {span!r}")
    if int(n_chord) != n_chord or int(n_span) != n_span or n_chord < 1 or n_span < 1:
        raise DlmError(f"aero grid needs positive integer box counts, got {n_chord!r} x {n_span!r}")
    t = math.tan(math.radians(sweep_deg))
    xs = np.linspace(0.0, 1.0, n_chord + 1)
    ys = np.linspace(0.0, span, n_span + 1)
    boxes = []
    for j in range(n_span):
        ya, yb = ys[j], ys[j + 1]
        for i in range(n_chord):
            boxes.append([[x_leading_root + ya * t + xs[i] * chord, ya, 0.0],
                          [x_leading_root + ya * t + xs[i + 1] * chord, ya, 0.0],
                          [x_leading_root + yb * t + xs[i + 1] * chord, yb, 0.0],
                          [x_leading_root + yb * t + xs[i] * chord, yb, 0.0]])
    return AeroGrid(np.array(boxes), int(n_chord), int(n_span))


# ------------------------------------------------------------------------------ influence coefficients


@dataclass
class DoubletLattice:
    """Pressure influence coefficients of a grid at one Mach number, cached per reduced frequency.

    ``mach`` the flight Mach number (compressibility; 0 <= M < 1); ``reflection`` adds the image
    wing about ``y = 0`` (see the module docstring); ``method`` panelaero's kernel integration
    (``parabolic`` as Nastran, or ``quartic``).
    """

    grid: AeroGrid
    mach: float
    reflection: bool = True
    method: str = "parabolic"
    _cache: dict = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.mach) and 0.0 <= self.mach < 1.0):
            raise DlmError(f"the doublet-lattice method is subsonic: need 0 <= Mach < 1, got {self.mach!r}")
        if self.method not in ("parabolic", "quartic"):
            raise DlmError(f"unknown DLM kernel method {self.method!r}; choose parabolic or quartic")
        if self.reflection and np.any(self.grid.corners[:, :, 1] < -1e-12):
            raise DlmError("a reflected grid must lie in y >= 0 (the root on the symmetry plane y = 0)")

    @cached_property
    def _full(self) -> dict:
        g = self.grid
        if not self.reflection:
            return g.panelaero()
        both = AeroGrid(np.concatenate([g.corners, g.mirrored().corners]), g.n_chord, g.n_span)
        return both.panelaero()

    def _fold(self, Q: np.ndarray) -> np.ndarray:
        """Loads on the real half for a symmetric normalwash (the image has the same w_j)."""
        n = self.grid.n
        return Q if not self.reflection else Q[:n, :n] + Q[:n, n:]

    def pressure_matrix(self, k: float) -> np.ndarray:
        """``Q_jj`` (n, n) complex at ``k = omega / U`` [1/m] (``k = 0``: the steady vortex lattice)."""
        if not (math.isfinite(k) and k >= 0):
            raise DlmError(f"DLM frequency k = omega/U must be finite and >= 0, got {k!r}")
        key = float(k)
        if key not in self._cache:
            DLM, VLM = _panelaero()
            grid = copy.deepcopy(self._full)
            with np.errstate(all="ignore"):  # panelaero evaluates singular kernels it then masks
                if key == 0.0:
                    Q = VLM.calc_Qjj(grid, self.mach)[0]
                else:
                    Q = DLM.calc_Qjj(grid, self.mach, key, method=self.method)
            Q = self._fold(np.asarray(Q))
            if not np.all(np.isfinite(Q)):
                raise DlmError(f"panelaero returned non-finite influence coefficients at k = {key:g} 1/m")
            self._cache[key] = Q
        return self._cache[key]

    def steady_matrix(self) -> np.ndarray:
        """The vortex-lattice ``Q_jj`` (real, n x n) computed by ``panelaero.VLM`` directly."""
        _, VLM = _panelaero()
        with np.errstate(all="ignore"):
            Q = VLM.calc_Qjj(copy.deepcopy(self._full), self.mach)[0]
        return np.asarray(self._fold(Q), dtype=float)

    def lift_slope(self, Q: np.ndarray | None = None) -> complex:
        """``dC_L/d alpha`` [1/rad] of the (real half of the) planform for a uniform angle of attack."""
        Q = self.steady_matrix() if Q is None else Q
        cp = Q @ np.ones(self.grid.n)
        return complex(np.sum(cp * self.grid.area) / self.grid.planform_area)


# ------------------------------------------------------------------------------ generalized forces


@dataclass(frozen=True)
class SampledModes:
    """Mode shapes at the aerodynamic points: ``w_j``, ``wx_j`` (n_boxes, N) at the 3/4-chord points
    and ``w_l`` (n_boxes, N) at the 1/4-chord points (units of the structure's modal coordinates)."""

    w_j: np.ndarray
    wx_j: np.ndarray
    w_l: np.ndarray

    @property
    def n_modes(self) -> int:
        return self.w_j.shape[1]


def generalized_forces(dlm: DoubletLattice, modes: SampledModes, k: float) -> np.ndarray:
    """``Q(k)`` (N, N) complex per unit dynamic pressure at ``k = omega / U`` [1/m] (module docstring)."""
    n = dlm.grid.n
    for name in ("w_j", "wx_j", "w_l"):
        if getattr(modes, name).shape[0] != n:
            raise DlmError(f"sampled modes '{name}' has {getattr(modes, name).shape[0]} rows, the grid {n} boxes")
    w = -(modes.wx_j + 1j * k * modes.w_j)  # normalwash angle per unit modal amplitude
    cp = dlm.pressure_matrix(k) @ w
    return modes.w_l.T @ (dlm.grid.area[:, None] * cp)


@dataclass
class GafTable:
    """Generalized aerodynamic forces tabulated on reduced frequencies and interpolated between them.

    ``k`` (n_k,) ascending reduced frequencies ``omega b_ref / U`` (b_ref the reference semichord [m]),
    ``Q`` (n_k, N, N) per unit dynamic pressure. Between the points: cubic splines of the real
    parts and of ``Im Q / k`` (the aerodynamic damping per unit frequency, finite as k -> 0). Like a
    Nastran MKAERO list, the table is the model: ask for ``k`` beyond its last point and it raises.
    """

    k: np.ndarray
    Q: np.ndarray
    b_ref: float

    def __post_init__(self) -> None:
        k = np.asarray(self.k, float)
        if k.ndim != 1 or len(k) < 4 or np.any(np.diff(k) <= 0) or k[0] <= 0:
            raise DlmError("a GAF table needs at least 4 ascending reduced frequencies > 0")
        self.k = k
        self.Q = np.asarray(self.Q, complex)
        self._re = si.CubicSpline(k, self.Q.real, axis=0)
        self._im_k = si.CubicSpline(k, self.Q.imag / k[:, None, None], axis=0)

    @property
    def k_max(self) -> float:
        return float(self.k[-1])

    def __call__(self, k: float) -> np.ndarray:
        return self.real(k) + 1j * k * self.imag_over_k(k)

    def _check(self, k: float) -> float:
        if not math.isfinite(k) or k < 0 or k > self.k_max * (1 + 1e-9):
            raise DlmError(f"reduced frequency {k:g} outside the GAF table (0 .. {self.k_max:g}); "
                           "extend the table or raise the lowest speed")
        return max(float(k), float(self.k[0]))  # below the first point: the quasi-steady limit

    def real(self, k: float) -> np.ndarray:
        return self._re(self._check(k))

    def imag_over_k(self, k: float) -> np.ndarray:
        return self._im_k(self._check(k))


def gaf_table(dlm: DoubletLattice, modes: SampledModes, b_ref: float, k_values: Sequence[float],
              progress: Callable[[float], None] | None = None) -> GafTable:
    """:func:`generalized_forces` at reduced frequencies ``k_values`` (``omega b_ref / U``)."""
    ks = np.asarray(sorted(set(float(k) for k in k_values)))
    Q = []
    for i, kr in enumerate(ks):
        Q.append(generalized_forces(dlm, modes, kr / b_ref))
        if progress:
            progress((i + 1) / len(ks))
    return GafTable(ks, np.array(Q), b_ref)


def default_reduced_frequencies(k_max: float, n: int = 18, k_min: float = 1e-3) -> np.ndarray:
    """Reduced frequencies for a GAF table: log-spaced from ``k_min`` to ``k_max`` (dense where flutter lives)."""
    if k_max <= k_min:
        raise DlmError(f"k_max must exceed {k_min:g}, got {k_max!r}")
    return np.geomspace(k_min, k_max, n)
