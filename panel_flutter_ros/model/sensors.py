"""Virtual sensors on the panel: accelerometers, velocity and displacement probes, strain gauges.

A sensor sits at a point ``(x, y)`` [m] of the panel's mid-plane. Its channel is a linear
functional of the free nodal DOFs, evaluated **exactly** through the shape functions of the
element that contains the point (BFS rectangles, Specht/BCIZ triangles): the point is located,
mapped to the element's reference coordinates and the shape functions (and their curvatures)
are evaluated there — no nearest-node approximation.

Channel kinds (SI units; name = the sensor's name):

=================  =========  ===============================================================
kind               unit       value
=================  =========  ===============================================================
``displacement``   m          transverse deflection ``w(x, y)``
``velocity``       m/s        ``dw/dt`` (laser vibrometer)
``accelerometer``  m/s^2      ``d^2 w/dt^2`` (transverse acceleration)
``strain``         m/m        surface strain along the gauge axis ``n = (cos a, sin a)``:
                              ``eps = -z kappa_nn``, ``kappa_nn = w_xx c^2 + w_yy s^2 + 2 w_xy c s``,
                              ``z = +h/2`` (``top``, the default) or ``-h/2`` (``bottom``)
=================  =========  ===============================================================

Kirchhoff kinematics: the in-plane displacement at height ``z`` is ``-z grad w``, so the
surface strain of the bending field is ``-(h/2) kappa`` on the top face (tension on top for a
downward curvature). The gauge's direction angle ``a`` is measured from +x (the flow) towards +y.

On the free DOFs ``W`` (``PanelModel.labels`` order) every channel is ``y = c^T W^(r)`` with ``r``
the time derivative order of its kind (0, 1, 2). :class:`SensorModel` holds the rows ``c`` and
gives ``C_d W + C_v W' + C_a W''``; :meth:`SensorModel.state_output` turns the acceleration part
into state-space form through the equations of motion (``W'' = M^-1 (E u + f - C W' - K W)``).

Points on an inter-element line: ``w`` and its slopes are continuous there (conforming BFS;
Specht's triangle is continuous in ``w``), but the curvatures are not; a sensor on such a line
reads the **mean** over the elements that contain it.

Layouts are YAML files (``config/sensors/*.yaml``, embedded in the package as
``panel_flutter_ros/data/sensors``), loaded by name with :func:`load_layout`::

    name: acc9
    description: ...
    avoid_nodal_lines: 6        # optional: reject sensors on a nodal line of the first 6 modes
    nodal_tolerance: 0.05       # ... i.e. where |mode| < 5 % of its peak over the panel
    sensors:
      - {name: a1, kind: accelerometer, x: 0.040, y: 0.040}       # [m]
      - {name: g1, kind: strain, x: 0.1, y: 0.1, direction_deg: 90.0, surface: top}

Validation (:class:`SensorLayoutError`, one line naming the sensor and the cause): unknown kind,
non-finite coordinates, duplicate names, duplicated sensors (same kind, same point, same gauge
direction), a point outside the panel, a channel that measures nothing (e.g. ``w`` on a supported
edge), and — when asked (``avoid_nodal_lines``) — a point on a nodal line of one of the first
modes. The reference modes for that check are the modes of the undamped aeroelastic problem at a
vanishing dynamic pressure (:func:`reference_modes`), so that degenerate in-vacuo pairs (the
(1,2)/(2,1) pair of a square panel) take the shapes the flow selects, the ones the monitor tracks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.linalg as sla

from ..config import ConfigError, read_yaml, resolve_embedded

if TYPE_CHECKING:  # pragma: no cover
    from .panel import PanelModel

# kind -> (unit, time-derivative order of w it measures)
SENSOR_KINDS: dict[str, tuple[str, int]] = {
    "displacement": ("m", 0),
    "velocity": ("m/s", 1),
    "accelerometer": ("m/s^2", 2),
    "strain": ("m/m", 0),
}
SURFACES = ("top", "bottom")
LAYOUT_DIR = "sensors"  # under panel_flutter_ros/data (a link to config/sensors)


class SensorLayoutError(ValueError):
    """A sensor layout that cannot be used; the message names the sensor (or field) and the cause."""


@dataclass(frozen=True)
class Sensor:
    """One sensor: ``kind`` from :data:`SENSOR_KINDS` at ``(x, y)`` [m].

    Strain gauges: ``direction_deg`` gauge axis from +x towards +y [deg]; ``surface`` ``top``
    (``z = +h/2``) or ``bottom``.
    """

    name: str
    kind: str
    x: float
    y: float
    direction_deg: float = 0.0
    surface: str = "top"

    @property
    def unit(self) -> str:
        return SENSOR_KINDS[self.kind][0]

    @property
    def order(self) -> int:
        """Time-derivative order of the measured field (0 w, 1 w', 2 w'')."""
        return SENSOR_KINDS[self.kind][1]


@dataclass(frozen=True)
class SensorLayout:
    """A named set of sensors (channel order = list order)."""

    name: str
    sensors: tuple[Sensor, ...]
    description: str = ""
    avoid_nodal_lines: int = 0  # > 0: reject points on a nodal line of the first n reference modes
    nodal_tolerance: float = 0.05  # ... where |mode| < tolerance * (its peak over the panel)
    source: str = "<memory>"

    @property
    def n_channels(self) -> int:
        return len(self.sensors)

    @property
    def channel_names(self) -> list[str]:
        return [s.name for s in self.sensors]

    @property
    def kinds(self) -> list[str]:
        return [s.kind for s in self.sensors]

    @property
    def units(self) -> list[str]:
        return [s.unit for s in self.sensors]

    @property
    def points(self) -> np.ndarray:
        """(n_channels, 2) sensor positions [m]."""
        return np.array([(s.x, s.y) for s in self.sensors], dtype=float).reshape(-1, 2)

    def to_dict(self) -> dict[str, Any]:
        """Plain mapping in the YAML file format (for writing layout files)."""
        out: dict[str, Any] = {"name": self.name}
        if self.description:
            out["description"] = self.description
        if self.avoid_nodal_lines:
            out["avoid_nodal_lines"] = int(self.avoid_nodal_lines)
            out["nodal_tolerance"] = float(self.nodal_tolerance)
        rows = []
        for s in self.sensors:
            r: dict[str, Any] = {"name": s.name, "kind": s.kind, "x": round(float(s.x), 6), "y": round(float(s.y), 6)}
            if s.kind == "strain":
                r["direction_deg"] = float(s.direction_deg)
                r["surface"] = s.surface
            rows.append(r)
        out["sensors"] = rows
        return out


# ------------------------------------------------------------------------------------ parsing


def _finite(v: Any, what: str) -> float:
    if isinstance(v, bool):
        raise SensorLayoutError(f"{what} must be a number, got {v!r}")
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise SensorLayoutError(f"{what} must be a number, got {v!r}") from None
    if not math.isfinite(f):
        raise SensorLayoutError(f"{what} must be finite, got {v!r}")
    return f


def parse_layout(raw: Any, source: str = "<dict>") -> SensorLayout:
    """Validate a layout mapping (the YAML file format, see the module docstring).

    Checks that need no panel (kinds, numbers, names, duplicates) happen here;
    :func:`sensor_matrices` checks the layout against a panel.
    """
    if not isinstance(raw, dict):
        raise SensorLayoutError(f"{source}: a sensor layout must be a YAML mapping, got {type(raw).__name__}")
    name = str(raw.get("name", Path(source).stem))
    items = raw.get("sensors")
    if not isinstance(items, list) or not items:
        raise SensorLayoutError(f"{source}: 'sensors' must be a non-empty list of sensors")
    sensors: list[Sensor] = []
    for i, it in enumerate(items):
        where = f"sensors[{i}]"
        if not isinstance(it, dict):
            raise SensorLayoutError(f"{source}: {where} must be a mapping with name, kind, x, y")
        sname = str(it.get("name", f"s{i + 1}"))
        where = f"sensor '{sname}'"
        kind = it.get("kind")
        if kind not in SENSOR_KINDS:
            raise SensorLayoutError(f"{source}: {where}: kind {kind!r} is unknown; kinds are "
                                    f"{', '.join(SENSOR_KINDS)}")
        for key in ("x", "y"):
            if key not in it:
                raise SensorLayoutError(f"{source}: {where}: missing coordinate '{key}' [m]")
        x = _finite(it["x"], f"{source}: {where}: 'x' [m]")
        y = _finite(it["y"], f"{source}: {where}: 'y' [m]")
        direction = _finite(it.get("direction_deg", 0.0), f"{source}: {where}: 'direction_deg'")
        surface = str(it.get("surface", "top"))
        if surface not in SURFACES:
            raise SensorLayoutError(f"{source}: {where}: surface must be top or bottom, got {surface!r}")
        if kind != "strain" and ("direction_deg" in it or "surface" in it):
            raise SensorLayoutError(f"{source}: {where}: direction_deg/surface apply to strain gauges only")
        sensors.append(Sensor(sname, kind, x, y, direction, surface))
    n_avoid = raw.get("avoid_nodal_lines", 0)
    if isinstance(n_avoid, bool) or not isinstance(n_avoid, int) or n_avoid < 0:
        raise SensorLayoutError(f"{source}: 'avoid_nodal_lines' must be a non-negative integer, got {n_avoid!r}")
    tol = _finite(raw.get("nodal_tolerance", 0.05), f"{source}: 'nodal_tolerance'")
    if not 0 < tol < 1:
        raise SensorLayoutError(f"{source}: 'nodal_tolerance' must be in (0, 1), got {tol:g}")
    layout = SensorLayout(name, tuple(sensors), str(raw.get("description", "")), n_avoid, tol, source)
    check_names_and_duplicates(layout)
    return layout


def check_names_and_duplicates(layout: SensorLayout, tol: float = 1e-9) -> None:
    """Unique names; no two sensors of the same kind (and gauge axis/surface) at the same point."""
    seen: dict[str, int] = {}
    for i, s in enumerate(layout.sensors):
        if s.name in seen:
            raise SensorLayoutError(f"{layout.source}: sensor name '{s.name}' is used twice "
                                    f"(sensors {seen[s.name] + 1} and {i + 1})")
        seen[s.name] = i
    pts = layout.points
    scale = max(1.0, float(np.abs(pts).max())) if len(pts) else 1.0
    for i, a in enumerate(layout.sensors):
        for b in layout.sensors[:i]:
            same_axis = a.kind != "strain" or (
                a.surface == b.surface and math.isclose(math.cos(math.radians(2 * (a.direction_deg - b.direction_deg))),
                                                        1.0, abs_tol=1e-12))
            if a.kind == b.kind and same_axis and math.hypot(a.x - b.x, a.y - b.y) <= tol * scale:
                raise SensorLayoutError(f"{layout.source}: sensors '{b.name}' and '{a.name}' are duplicated: "
                                        f"same {a.kind} at ({a.x:g}, {a.y:g}) m")


def embedded_layouts() -> list[str]:
    """Names of the layouts shipped with the package."""
    d = resources.files("panel_flutter_ros").joinpath("data", LAYOUT_DIR)
    if not d.is_dir():
        return []
    return sorted(p.name[:-5] for p in d.iterdir() if p.name.endswith(".yaml"))


def load_layout(path: str | Path) -> SensorLayout:
    """Load a layout YAML file, or an embedded layout by name (``acc4``, ``acc9``, ``acc16``, ``strain9``)."""
    p = Path(path)
    if not p.exists():
        emb = resolve_embedded(str(path), LAYOUT_DIR)
        if emb is None:
            raise SensorLayoutError(f"sensor layout not found: {path} (embedded layouts: "
                                    f"{', '.join(embedded_layouts()) or 'none'})")
        p = emb
    try:
        raw = read_yaml(p, "sensor layout")
    except ConfigError as exc:
        raise SensorLayoutError(str(exc)) from None
    return parse_layout(raw, str(p))


# ------------------------------------------------------------------------------------ evaluation


def _locate(model: PanelModel, points: np.ndarray, rel_tol: float = 1e-9) -> list[list[tuple[int, int, np.ndarray]]]:
    """For each point (P, 2) [m]: the (group, element-in-group, reference coordinates (2,)) containing it.

    BFS rectangles: ``((x - x0)/lx, (y - y0)/ly)`` in [0, 1]^2; triangles: ``(L2, L3)`` with all area
    coordinates >= 0. A tolerance of ``rel_tol`` (relative) keeps points on edges inside.
    """
    mesh = model.mesh
    out: list[list[tuple[int, int, np.ndarray]]] = [[] for _ in range(len(points))]
    for g, (group, el) in enumerate(zip(mesh.groups, model.assembler.elements, strict=True)):
        c = mesh.nodes[group.connectivity]  # (n_el, n_nodes, 2)
        if el.n_nodes == 4:
            x0, y0 = c[:, 0, 0], c[:, 0, 1]
            lx, ly = c[:, 1, 0] - x0, c[:, 3, 1] - y0
            s = (points[:, None, 0] - x0[None]) / lx[None]
            t = (points[:, None, 1] - y0[None]) / ly[None]
            local = np.stack([s, t], axis=-1)  # (P, n_el, 2)
            inside = (s >= -rel_tol) & (s <= 1 + rel_tol) & (t >= -rel_tol) & (t <= 1 + rel_tol)
        elif el.n_nodes == 3:
            e1, e2 = c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]
            det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
            d = points[:, None, :] - c[None, :, 0]
            L2 = (d[..., 0] * e2[None, :, 1] - d[..., 1] * e2[None, :, 0]) / det[None]
            L3 = (e1[None, :, 0] * d[..., 1] - e1[None, :, 1] * d[..., 0]) / det[None]
            local = np.stack([L2, L3], axis=-1)
            inside = (L2 >= -rel_tol) & (L3 >= -rel_tol) & (L2 + L3 <= 1 + rel_tol)
        else:  # pragma: no cover - no such element registered
            raise SensorLayoutError(f"sensors on {el.name} elements are not supported")
        for p, e in zip(*np.nonzero(inside), strict=True):
            out[p].append((g, int(e), np.clip(local[p, e], 0.0, 1.0)))
    return out


def _free_index(model: PanelModel) -> np.ndarray:
    idx = np.full(model.assembler.dofs.n_dofs, -1, dtype=int)
    idx[model.free] = np.arange(model.n_dof)
    return idx


def field_rows(model: PanelModel, points: np.ndarray, kinds: list[str], directions_deg: np.ndarray | None = None,
               z: np.ndarray | None = None, names: list[str] | None = None) -> np.ndarray:
    """Rows (P, n_dof) on the free DOFs giving the field of each point's kind from ``W``.

    ``kinds[i]`` in :data:`SENSOR_KINDS` (displacement/velocity/accelerometer -> ``w``; strain ->
    ``-z kappa_nn`` with ``directions_deg[i]`` and ``z[i]`` [m]). Raises :class:`SensorLayoutError`
    for a point outside the panel (``names`` label the points in the message).
    """
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    P = len(points)
    names = names or [f"point {i + 1}" for i in range(P)]
    directions = np.zeros(P) if directions_deg is None else np.asarray(directions_deg, float)
    zz = np.zeros(P) if z is None else np.asarray(z, float)
    hits = _locate(model, points)
    free = _free_index(model)
    rows = np.zeros((P, model.n_dof))
    mesh, asm = model.mesh, model.assembler
    lo, hi = mesh.nodes.min(axis=0), mesh.nodes.max(axis=0)
    for i, found in enumerate(hits):
        if not found:
            raise SensorLayoutError(
                f"sensor '{names[i]}' at ({points[i, 0]:.6g}, {points[i, 1]:.6g}) m lies outside the panel "
                f"(bounding box x {lo[0]:g}..{hi[0]:g} m, y {lo[1]:g}..{hi[1]:g} m)")
        a = math.radians(float(directions[i]))
        ca, sa = math.cos(a), math.sin(a)
        for g, e, loc in found:
            el = asm.elements[g]
            coords = mesh.nodes[mesh.groups[g].connectivity[e : e + 1]]
            f = el.fields_at(coords, loc[None, :])
            if kinds[i] == "strain":
                vals = -zz[i] * (f["Nxx"] * ca * ca + f["Nyy"] * sa * sa + 2.0 * f["Nxy"] * ca * sa)
            else:
                vals = f["N"]
            gdofs = asm.dofs.element_dofs[g][e]
            keep = free[gdofs] >= 0
            np.add.at(rows[i], free[gdofs[keep]], vals[0, 0, keep] / len(found))
    return rows


@dataclass
class SensorModel:
    """A layout bound to a panel: channel rows on the free DOFs (SI).

    ``rows`` (n_ch, n_dof): the measured field (``w`` or the gauge strain) per unit ``W``;
    ``order`` (n_ch,): which time derivative of that field the channel reads (0, 1, 2).
    Channel ``i`` = ``rows[i] @ d^order W / dt^order``.
    """

    layout: SensorLayout
    rows: np.ndarray
    order: np.ndarray
    n_dof: int
    notes: list[str] = field(default_factory=list)

    @property
    def n_channels(self) -> int:
        return len(self.order)

    @property
    def channel_names(self) -> list[str]:
        return self.layout.channel_names

    @property
    def units(self) -> list[str]:
        return self.layout.units

    def _part(self, r: int) -> np.ndarray:
        return self.rows * (self.order == r)[:, None]

    @property
    def C_d(self) -> np.ndarray:
        """(n_ch, n_dof) rows acting on W (displacement probes, strain gauges)."""
        return self._part(0)

    @property
    def C_v(self) -> np.ndarray:
        """(n_ch, n_dof) rows acting on W' (velocity probes)."""
        return self._part(1)

    @property
    def C_a(self) -> np.ndarray:
        """(n_ch, n_dof) rows acting on W'' (accelerometers)."""
        return self._part(2)

    def output(self, W: np.ndarray, Wdot: np.ndarray, Wddot: np.ndarray | None = None) -> np.ndarray:
        """Channel values ``C_d W + C_v W' + C_a W''`` for W, W', W'' (n_dof,) or (n_dof, k)."""
        y = self.C_d @ W + self.C_v @ Wdot
        if np.any(self.order == 2):
            if Wddot is None:
                raise ValueError("accelerometer channels need W''")
            y = y + self.C_a @ Wddot
        return y

    def state_output(self, M: np.ndarray, C: np.ndarray, K: np.ndarray,
                     inputs: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``y = C_x x + D w`` for state ``x = [W; W']`` (2 n_dof,) and generalized forces ``F w``.

        From the equations of motion ``M W'' + C W' + K W = F w`` (``inputs`` F (n_dof, m), e.g.
        ``[E, F_d]``): ``C_x = [C_d - C_a M^-1 K, C_v - C_a M^-1 C]`` (n_ch, 2 n_dof),
        ``D = C_a M^-1 F`` (n_ch, m). Exact at any instant where ``w`` is the input acting then.
        """
        Ca = self.C_a
        n = self.n_dof
        m = 0 if inputs is None else inputs.shape[1]
        if not np.any(Ca):
            return np.hstack([self.C_d, self.C_v]), np.zeros((self.n_channels, m))
        lu = sla.lu_factor(M)
        # C_a M^-1 = (M^-T C_a^T)^T
        CaMi = sla.lu_solve(lu, Ca.T, trans=1).T
        Cx = np.hstack([self.C_d - CaMi @ K, self.C_v - CaMi @ C])
        D = CaMi @ inputs if m else np.zeros((self.n_channels, 0))
        assert Cx.shape == (self.n_channels, 2 * n)
        return Cx, D

    def modal_rows(self, shapes: np.ndarray, s: np.ndarray | complex) -> np.ndarray:
        """Channel shape of modes ``W = shapes e^{s t}``: ``(C_d + s C_v + s^2 C_a) shapes``.

        ``shapes`` (n_dof, k) (complex allowed), ``s`` (k,) continuous eigenvalues [1/s];
        returns (n_ch, k).
        """
        s = np.broadcast_to(np.asarray(s, dtype=complex), (shapes.shape[1],))
        base = self.rows @ shapes
        factor = np.where(self.order[:, None] == 0, 1.0, np.where(self.order[:, None] == 1, s[None], s[None] ** 2))
        return base * factor


def sensor_matrices(model: PanelModel, layout: SensorLayout | str | Path, *,
                    avoid_nodal_lines: int | None = None, nodal_tolerance: float | None = None) -> SensorModel:
    """Bind a layout to a panel: locate every sensor, evaluate its row, validate.

    ``layout`` a :class:`SensorLayout`, a file or an embedded name. ``avoid_nodal_lines`` /
    ``nodal_tolerance`` override the layout's own settings (0: no nodal-line check).
    Raises :class:`SensorLayoutError` naming the sensor and the cause.
    """
    if not isinstance(layout, SensorLayout):
        layout = load_layout(layout)
    check_names_and_duplicates(layout)
    h = model.config.thickness
    z = np.array([(h / 2 if s.surface == "top" else -h / 2) for s in layout.sensors])
    rows = field_rows(model, layout.points, layout.kinds, np.array([s.direction_deg for s in layout.sensors]), z,
                      layout.channel_names)
    # Relative zero test: w rows are O(1) (shape functions); strain rows O(h / element size^2).
    size = min(np.ptp(model.mesh.nodes[:, 0]), np.ptp(model.mesh.nodes[:, 1])) / max(model.mesh.n_elements, 1) ** 0.5
    for i, s in enumerate(layout.sensors):
        scale = (h / 2) / size**2 if s.kind == "strain" else 1.0
        if np.abs(rows[i]).max() <= 1e-9 * scale:
            raise SensorLayoutError(f"sensor '{s.name}' ({s.kind}) at ({s.x:g}, {s.y:g}) m measures nothing: "
                                    f"the field is held at zero there (a supported or clamped edge)")
    sm = SensorModel(layout, rows, np.array([s.order for s in layout.sensors], dtype=int), model.n_dof)
    n_avoid = layout.avoid_nodal_lines if avoid_nodal_lines is None else int(avoid_nodal_lines)
    tol = layout.nodal_tolerance if nodal_tolerance is None else float(nodal_tolerance)
    if n_avoid > 0:
        check_nodal_lines(model, sm, n_avoid, tol)
    return sm


# ------------------------------------------------------------------------------------ reference modes


def reference_modes(model: PanelModel, n_modes: int, lam_fraction: float = 1e-3,
                    basis_modes: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The first ``n_modes`` modes the flow selects at vanishing dynamic pressure: (omega [rad/s], shapes (n_dof, n)).

    Real eigenvectors of the undamped aeroelastic problem ``(Omega^2 + lam_ref A_r) v = omega^2 v``
    in the basis of the first ``basis_modes`` (default ``2 n + 4``) in-vacuo modes, with ``lam_ref``
    such that the aerodynamic stiffness is ``lam_fraction`` of the first modal stiffness. Degenerate
    in-vacuo pairs (e.g. (1,2)/(2,1) of a square panel) are split by the coupling with the other
    modes, so their shapes are the physical ones (``sin(2 pi x/a) sin(pi y/b)``...), not a
    solver-dependent mix. Without an aerodynamic stiffness: the in-vacuo modes.
    """
    n_basis = min(model.n_dof, basis_modes or 2 * n_modes + 4)
    omega, Phi = model.lowest_modes(n_basis)
    P = model.aero_patterns.get("stiffness")
    if P is None:
        return omega[:n_modes], Phi[:, :n_modes]
    A = model.aero.coefficients(1.0)["stiffness"] * (Phi.T @ (P @ Phi))
    scale = lam_fraction * omega[0] ** 2 / max(np.abs(A).max(), 1e-300)
    mu, V = sla.eig(np.diag(omega**2) + scale * A)
    order = np.argsort(mu.real)[:n_modes]
    shapes = Phi @ V[:, order].real
    return np.sqrt(np.abs(mu[order].real)), shapes


def field_peaks(model: PanelModel, shapes: np.ndarray, kind: str = "displacement", direction_deg: float = 0.0,
                z: float = 0.0, n: int = 8) -> np.ndarray:
    """Peak over the panel of each mode's field (k,): ``|w|`` or, for ``kind='strain'``, ``|-z kappa_nn|``.

    Sampled on an ``n x n`` reference grid (vertices included) inside every element; ``shapes``
    (n_dof, k) real.
    """
    full = model.expand(np.asarray(shapes, dtype=float))
    a = math.radians(direction_deg)
    ca, sa = math.cos(a), math.sin(a)
    s = np.linspace(0.0, 1.0, n)
    U, V = np.meshgrid(s, s, indexing="ij")
    peak = np.zeros(shapes.shape[1])
    mesh = model.mesh
    for group, el, ed in zip(mesh.groups, model.assembler.elements, model.assembler.dofs.element_dofs, strict=True):
        m = np.ones(U.shape, bool) if el.n_nodes == 4 else (U + V) <= 1 + 1e-12
        loc = np.column_stack([U[m], V[m]])
        f = el.fields_at(mesh.nodes[group.connectivity], loc)
        F = f["N"] if kind != "strain" else -z * (f["Nxx"] * ca * ca + f["Nyy"] * sa * sa + 2 * f["Nxy"] * ca * sa)
        vals = np.einsum("epi,eik->epk", F, full[ed])
        peak = np.maximum(peak, np.abs(vals).max(axis=(0, 1)))
    return peak


def nodal_margins(model: PanelModel, sm: SensorModel, shapes: np.ndarray,
                  peaks: dict | None = None) -> np.ndarray:
    """(n_ch, k): ``|channel field of mode j at sensor i| / max over the panel of that field``.

    The field is ``w`` for displacement/velocity/accelerometer channels and the gauge's strain
    (same axis and surface) for strain channels; ``shapes`` (n_dof, k) real mode shapes.
    ``peaks`` an optional cache (dict) of :func:`field_peaks` reused between calls with the same shapes.
    """
    cache = {} if peaks is None else peaks
    out = np.zeros((sm.n_channels, shapes.shape[1]))
    at_sensor = np.abs(sm.rows @ shapes)
    h = model.config.thickness
    for i, s in enumerate(sm.layout.sensors):
        z = h / 2 if s.surface == "top" else -h / 2
        key = ("w",) if s.kind != "strain" else ("strain", round(s.direction_deg % 180.0, 9), z)
        if key not in cache:
            cache[key] = field_peaks(model, shapes, "displacement" if key[0] == "w" else "strain", s.direction_deg, z)
        out[i] = at_sensor[i] / np.maximum(cache[key], 1e-300)
    return out


def check_nodal_lines(model: PanelModel, sm: SensorModel, n_modes: int, tolerance: float = 0.05,
                      shapes: np.ndarray | None = None) -> np.ndarray:
    """Raise :class:`SensorLayoutError` if a sensor sits on a nodal line of one of the first ``n_modes`` modes.

    A sensor is on a nodal line of mode j when its channel's field there is below ``tolerance``
    times the field's peak over the panel (:func:`nodal_margins`). ``shapes`` default:
    :func:`reference_modes`. Returns the margins (n_ch, n_modes) when every sensor passes.
    """
    if shapes is None:
        _, shapes = reference_modes(model, n_modes)
    margins = nodal_margins(model, sm, shapes[:, :n_modes])
    bad = np.argwhere(margins < tolerance)
    if len(bad):
        i, j = bad[np.argmin(margins[bad[:, 0], bad[:, 1]])]
        s = sm.layout.sensors[i]
        raise SensorLayoutError(
            f"sensor '{s.name}' ({s.kind}) at ({s.x:g}, {s.y:g}) m lies on a nodal line of mode {j + 1}: "
            f"{100 * margins[i, j]:.1f} % of the mode's peak < {100 * tolerance:g} % (move it, or lower "
            f"avoid_nodal_lines / nodal_tolerance)")
    return margins


# ------------------------------------------------------------------------------------ grid design


def grid_layout(model: PanelModel, nx: int, ny: int, *, kind: str = "accelerometer", n_modes: int = 6,
                tolerance: float = 0.15, name: str | None = None, candidates: int = 25,
                directions_deg: tuple[float, ...] = (0.0,), margin: float = 0.08,
                target_margin: float = 0.3, sweeps: int = 4, starts_random: int = 5) -> SensorLayout:
    """A ``nx x ny`` tensor grid of sensors that avoids the nodal lines of the first ``n_modes`` modes.

    Rectangular panels: the grid lines ``x_i`` and ``y_j`` are chosen from ``candidates`` equally
    spaced positions between ``margin`` and ``1 - margin`` of the panel's size, by coordinate
    descent maximizing first the smallest nodal margin (:func:`nodal_margins` of the
    :func:`reference_modes`) over all sensors and modes up to ``target_margin`` (margins above it
    count alike), then the smallest relative singular value of the column-normalized mode-shape
    matrix at the sensors (independence of the modes as the sensors see them, cf. effective
    independence). ``tolerance`` is the nodal tolerance written
    into the layout (``avoid_nodal_lines = n_modes``). Strain grids cycle through ``directions_deg``
    in a checkerboard. Deterministic; used to generate the default layout files.
    """
    if model.config.geometry.shape != "rectangle":
        raise SensorLayoutError("grid_layout supports rectangular panels; list the points explicitly otherwise")
    if kind not in SENSOR_KINDS:
        raise SensorLayoutError(f"kind {kind!r} is unknown; kinds are {', '.join(SENSOR_KINDS)}")
    g = model.config.geometry
    a, b = g.length_x, g.width_y
    _, shapes = reference_modes(model, n_modes)
    cand = np.linspace(margin, 1 - margin, candidates)
    prefix = {"accelerometer": "a", "strain": "g", "displacement": "d", "velocity": "v"}[kind]

    def make(xs: np.ndarray, ys: np.ndarray) -> SensorLayout:
        sensors = []
        k = 0
        for j, yf in enumerate(ys):
            for i, xf in enumerate(xs):
                k += 1
                d = directions_deg[(i + j) % len(directions_deg)] if kind == "strain" else 0.0
                sensors.append(Sensor(f"{prefix}{k}", kind, float(xf * a), float(yf * b), d))
        return SensorLayout(name or f"{prefix}{nx * ny}", tuple(sensors), avoid_nodal_lines=n_modes,
                            nodal_tolerance=tolerance)

    peaks: dict = {}

    def score(xs: np.ndarray, ys: np.ndarray) -> tuple[float, float]:
        lay = make(xs, ys)
        sm = sensor_matrices(model, lay, avoid_nodal_lines=0)
        mg = nodal_margins(model, sm, shapes, peaks)
        S = sm.rows @ shapes
        S = S / np.maximum(np.abs(S).max(axis=0), 1e-300)
        k = min(S.shape)
        sv = np.linalg.svd(S, compute_uv=False)[:k]
        # margins beyond ``target_margin`` count alike: then the modes' independence decides
        return min(float(mg.min()), target_margin), float(sv[-1] / sv[0])

    def descend(xs: np.ndarray, ys: np.ndarray) -> tuple[tuple[float, float], np.ndarray, np.ndarray]:
        best = score(xs, ys)
        for _ in range(sweeps):
            improved = False
            for arr in (xs, ys):
                for i in range(len(arr)):
                    for c in cand:
                        if np.any(np.isclose(arr, c)):
                            continue
                        old = arr[i]
                        arr[i] = c
                        sc = score(np.sort(xs), np.sort(ys))
                        if sc > best:
                            best, improved = sc, True
                        else:
                            arr[i] = old
            xs.sort()
            ys.sort()
            if not improved:
                break
        return best, xs, ys

    def snap(v: np.ndarray) -> np.ndarray:
        return np.array([cand[np.argmin(np.abs(cand - u))] for u in v])

    # Multi-start coordinate descent (deterministic): the equally spaced grid, then seeded random ones.
    rng = np.random.default_rng(0)
    starts = [(snap(np.linspace(cand[0], cand[-1], nx + 2)[1:-1]), snap(np.linspace(cand[0], cand[-1], ny + 2)[1:-1]))]
    for _ in range(starts_random):
        starts.append((np.sort(rng.choice(cand, nx, replace=False)), np.sort(rng.choice(cand, ny, replace=False))))
    _, xs, ys = max((descend(x0.copy(), y0.copy()) for x0, y0 in starts), key=lambda r: r[0])
    lay = make(xs, ys)
    # raises if even the best grid touches a nodal line
    worst = nodal_margins(model, sensor_matrices(model, lay, nodal_tolerance=tolerance), shapes, peaks).min()
    return SensorLayout(lay.name, lay.sensors, f"{nx}x{ny} {kind} grid avoiding the nodal lines of the first "
                        f"{n_modes} modes (smallest margin {100 * worst:.0f} % of a mode's peak)",
                        n_modes, tolerance, lay.source)
