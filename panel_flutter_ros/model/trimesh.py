"""Triangle meshes: swept (parallelogram) and rectangular plates, cells split by a diagonal.

The plate is covered by ``nx`` (chordwise, along the flow +x) x ``ny`` (spanwise, y) cells;
each cell is split into two triangles. Node ``(i, j)`` (``i`` chordwise, ``j`` spanwise) has
index ``i (ny + 1) + j``, as in :func:`~panel_flutter_ros.model.mesh.rectangle_quads`.

Diagonal directions, for the cell with corners ``(i, j)`` (leading/root corner),
``(i+1, j)``, ``(i+1, j+1)``, ``(i, j+1)``:

* ``right``: from the leading/root corner ``(i, j)`` to the trailing/tip corner ``(i+1, j+1)``;
* ``left``: from the trailing/root corner ``(i+1, j)`` to the leading/tip corner ``(i, j+1)``;
* ``alternate``: ``right`` where ``i + j`` is even, ``left`` elsewhere.

On a swept-back parallelogram the ``left`` diagonal is the shorter one. Elements are
numbered cell by cell, ``k = 2 (i ny + j) + t`` (0-based, ``t`` the triangle in the cell),
so ``rows = i + 1`` (chordwise band counted from the leading edge) and ``cols = j + 1``.
Triangles are listed counter-clockwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .mesh import MESH_BUILDERS, ElementGroup, Mesh

DIAGONALS = ("right", "left", "alternate")


def _grid_triangles(nx: int, ny: int, diagonal: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Connectivity (2 nx ny, 3) and the (row, col) of each triangle."""
    if diagonal not in DIAGONALS:
        raise ValueError(f"diagonal must be one of {', '.join(DIAGONALS)}, got {diagonal!r}")
    tris, rows, cols = [], [], []
    for i in range(nx):
        for j in range(ny):
            n00 = i * (ny + 1) + j
            n10 = n00 + ny + 1
            n11 = n10 + 1
            n01 = n00 + 1
            right = diagonal == "right" or (diagonal == "alternate" and (i + j) % 2 == 0)
            if right:
                tris += [(n00, n10, n11), (n00, n11, n01)]
            else:
                tris += [(n00, n10, n01), (n10, n11, n01)]
            rows += [i + 1, i + 1]
            cols += [j + 1, j + 1]
    return np.array(tris, dtype=int), np.array(rows, dtype=int), np.array(cols, dtype=int)


def parallelogram_triangles(chord: float, span: float, sweep_deg: float, nx: int, ny: int,
                            diagonal: str = "right", element: str = "triangle") -> Mesh:
    """Swept plate: root on y = 0 from x = 0 to ``chord``; leading edge ``x = y tan(sweep)``.

    ``chord`` is streamwise, ``span`` normal to the root. Edges: ``root`` (y = 0), ``tip``
    (y = span), ``leading``, ``trailing``; tangents are unit vectors along each edge.
    """
    if nx < 1 or ny < 1:
        raise ValueError("a triangle mesh needs nx, ny >= 1")
    t = math.tan(math.radians(sweep_deg))
    i, j = np.divmod(np.arange((nx + 1) * (ny + 1)), ny + 1)
    y = span * j / ny
    x = y * t + chord * i / nx
    nodes = np.column_stack([x, y])
    conn, rows, cols = _grid_triangles(nx, ny, diagonal)
    edges = {"root": np.flatnonzero(j == 0), "tip": np.flatnonzero(j == ny),
             "leading": np.flatnonzero(i == 0), "trailing": np.flatnonzero(i == nx)}
    s = math.radians(sweep_deg)
    along = np.array([math.sin(s), math.cos(s)])
    tangents = {"root": np.array([1.0, 0.0]), "tip": np.array([1.0, 0.0]),
                "leading": along, "trailing": along.copy()}
    return Mesh(nodes=nodes, groups=[ElementGroup(element, conn)], edges=edges, edge_tangents=tangents,
                rows=rows, cols=cols)


def rectangle_triangles(length_x: float, width_y: float, nx: int, ny: int, diagonal: str = "right",
                        element: str = "triangle") -> Mesh:
    """[0, length_x] x [0, width_y] in triangles; edges ``x0``, ``xa``, ``y0``, ``yb`` as for BFS."""
    m = parallelogram_triangles(length_x, width_y, 0.0, nx, ny, diagonal, element)
    e = m.edges
    edges = {"x0": e["leading"], "xa": e["trailing"], "y0": e["root"], "yb": e["tip"]}
    tangents = {"x0": np.array([0.0, 1.0]), "xa": np.array([0.0, 1.0]),
                "y0": np.array([1.0, 0.0]), "yb": np.array([1.0, 0.0])}
    return Mesh(nodes=m.nodes, groups=m.groups, edges=edges, edge_tangents=tangents, rows=m.rows, cols=m.cols)


def mirrored(mesh: Mesh) -> Mesh:
    """The mirror image y -> -y of a mesh (same connectivity, so triangles turn clockwise).

    Edge tangents are mirrored too. Useful for symmetry checks: a left wing instead of a right one.
    """
    nodes = mesh.nodes * np.array([1.0, -1.0])
    tangents = {k: v * np.array([1.0, -1.0]) for k, v in mesh.edge_tangents.items()}
    return Mesh(nodes=nodes, groups=list(mesh.groups), edges=dict(mesh.edges), edge_tangents=tangents,
                rows=mesh.rows.copy(), cols=mesh.cols.copy())


def _parallelogram_builder(element: str):
    def build(config) -> Mesh:
        g, m = config.geometry, config.mesh
        return parallelogram_triangles(g.chord, g.span, g.sweep_deg, m.nx, m.ny, m.diagonal, element)

    return build


def _rectangle_builder(element: str):
    def build(config) -> Mesh:
        g, m = config.geometry, config.mesh
        return rectangle_triangles(g.length_x, g.width_y, m.nx, m.ny, m.diagonal, element)

    return build


for _el in ("triangle", "triangle_bciz"):
    MESH_BUILDERS[("parallelogram", _el)] = _parallelogram_builder(_el)
    MESH_BUILDERS[("rectangle", _el)] = _rectangle_builder(_el)


# ------------------------------------------------------------------------------ plotting support


def reference_grid(n_nodes: int, n_sub: int) -> tuple[np.ndarray, np.ndarray]:
    """Points (P, 2) and sub-triangles (T, 3) of a reference triangle (3 nodes) or unit square (4)."""
    pts, index = [], {}
    for a in range(n_sub + 1):
        for b in range(n_sub + 1):
            if n_nodes == 3 and a + b > n_sub:
                continue
            index[(a, b)] = len(pts)
            pts.append((a / n_sub, b / n_sub))
    tris = []
    for a in range(n_sub):
        for b in range(n_sub):
            p00, p10, p01 = index.get((a, b)), index.get((a + 1, b)), index.get((a, b + 1))
            p11 = index.get((a + 1, b + 1))
            if p00 is not None and p10 is not None and p01 is not None:
                tris.append((p00, p10, p01))
            if p10 is not None and p11 is not None and p01 is not None:
                tris.append((p10, p11, p01))
    return np.array(pts, dtype=float), np.array(tris, dtype=int)


@dataclass(frozen=True)
class SurfaceSampling:
    """The deflection ``w`` sampled inside every element: ``w_points = matrix @ w_all``.

    ``x``, ``y`` (P,) sample points [m] (each element has its own copies of shared edge points),
    ``triangles`` (T, 3) indices into them, ``matrix`` (P, n_dofs) sparse: the element shape
    functions at the points, so ``w`` is the finite-element field itself, not an interpolation
    of nodal values.
    """

    x: np.ndarray
    y: np.ndarray
    triangles: np.ndarray
    matrix: sp.csr_matrix

    def free_dof_matrix(self, free: np.ndarray) -> sp.csr_matrix:
        """The columns of the free DOFs (``w_points = m @ W`` for a free-DOF vector ``W``)."""
        return self.matrix[:, free].tocsr()


def surface_sampling(assembler, n_sub: int = 4) -> SurfaceSampling:
    """Sample points and sub-triangles of every element (``n_sub``-refined), with the linear map
    from all-DOF vectors to ``w`` there. Works for any mix of element groups (triangles, BFS)."""
    if n_sub < 1:
        raise ValueError(f"n_sub must be >= 1, got {n_sub}")
    xs, ys, ts, rows, cols, vals, start = [], [], [], [], [], [], 0
    mesh = assembler.mesh
    for g, el, ed in zip(mesh.groups, assembler.elements, assembler.dofs.element_dofs, strict=True):
        local, sub = reference_grid(el.n_nodes, n_sub)
        N, _, _, X, Y = el.evaluate(mesh.nodes[g.connectivity], local)  # N (n_el, P, n_el_dofs)
        n_el, P, k = N.shape
        point = start + np.arange(n_el * P).reshape(n_el, P)
        rows.append(np.broadcast_to(point[:, :, None], (n_el, P, k)).ravel())
        cols.append(np.broadcast_to(np.asarray(ed)[:, None, :], (n_el, P, k)).ravel())
        vals.append(N.ravel())
        xs.append(X.ravel())
        ys.append(Y.ravel())
        ts.append((start + P * np.arange(n_el)[:, None, None] + sub[None]).reshape(-1, 3))
        start += n_el * P
    matrix = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                           shape=(start, assembler.dofs.n_dofs))
    return SurfaceSampling(np.concatenate(xs), np.concatenate(ys), np.concatenate(ts), matrix)


def field_triangulation(assembler, w_all: np.ndarray, n_sub: int = 4) -> tuple[np.ndarray, ...]:
    """Sample the deflection ``w`` of an all-DOF vector inside every element, for plotting.

    Each element is cut into ``n_sub``-refined sub-triangles and its own shape functions give ``w``
    at their vertices (:func:`surface_sampling`). Returns ``x, y, triangles, w`` ready for
    ``matplotlib.tri.Triangulation(x, y, triangles)`` (``tricontourf``/``tripcolor``). ``w_all``
    (n_dofs,) is real (take ``.real`` of a complex mode); use :meth:`PanelModel.expand` to get it
    from a free-DOF vector.
    """
    s = surface_sampling(assembler, n_sub)
    return s.x, s.y, s.triangles, s.matrix @ np.asarray(w_all)
