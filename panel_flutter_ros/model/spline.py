"""Splining: the finite-element field ``w`` and its slope ``dw/dx`` at arbitrary points of the plate.

No surface fitting: each point is located in its element and that element's own shape functions
are evaluated there (BFS rectangles: the bicubic Hermite products; triangles: Specht's functions),
so the aerodynamic grid sees exactly the deflection the finite-element model has. The result is a
pair of sparse matrices on the free DOFs, ``w(points) = Nw @ W`` and ``dw/dx(points) = Nx @ W``; by
virtual work the transpose ``Nw^T`` maps point forces to consistent nodal loads.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .panel import PanelModel

LOCATE_TOL = 1e-9  # points this far (in reference coordinates) outside an element still belong to it


def _reference_coordinates(coords: np.ndarray, points: np.ndarray, n_nodes: int) -> np.ndarray:
    """Affine reference coordinates (P, n_el, 2) of every point in every element.

    Triangles: ``x = x0 + s (x1 - x0) + t (x2 - x0)`` (``s = L2``, ``t = L3``); BFS rectangles:
    ``x = x0 + s (x1 - x0) + t (x3 - x0)`` on the unit square.
    """
    third = 2 if n_nodes == 3 else 3
    o = coords[:, 0]
    e1 = coords[:, 1] - o
    e2 = coords[:, third] - o
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    d = points[:, None, :] - o[None, :, :]
    s = (d[..., 0] * e2[None, :, 1] - d[..., 1] * e2[None, :, 0]) / det[None, :]
    t = (e1[None, :, 0] * d[..., 1] - e1[None, :, 1] * d[..., 0]) / det[None, :]
    return np.stack([s, t], axis=-1)


def _inside(local: np.ndarray, n_nodes: int) -> np.ndarray:
    s, t = local[..., 0], local[..., 1]
    if n_nodes == 3:
        return (s >= -LOCATE_TOL) & (t >= -LOCATE_TOL) & (s + t <= 1 + LOCATE_TOL)
    return (s >= -LOCATE_TOL) & (t >= -LOCATE_TOL) & (s <= 1 + LOCATE_TOL) & (t <= 1 + LOCATE_TOL)


def shape_matrices(model: PanelModel, points: np.ndarray) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    """``(Nw, Nx)`` sparse (P, n_dof) on the free DOFs: ``w`` and ``dw/dx`` at ``points`` (P, 2) [m].

    Raises ValueError naming the first point that lies on no element.
    """
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2 or not np.all(np.isfinite(pts)):
        raise ValueError(f"points must be a finite (P, 2) array of x, y [m], got shape {pts.shape}")
    mesh, asm = model.mesh, model.assembler
    P = len(pts)
    found = np.zeros(P, bool)
    rows_w, cols, vals_w, vals_x = [], [], [], []
    for g, el, ed in zip(mesh.groups, asm.elements, asm.dofs.element_dofs, strict=True):
        coords = mesh.nodes[g.connectivity]
        if el.n_nodes not in (3, 4):
            raise ValueError(f"splining supports 3-node triangles and 4-node rectangles, not {el.name}")
        local = _reference_coordinates(coords, pts, el.n_nodes)
        inside = _inside(local, el.n_nodes) & ~found[:, None]
        for p in np.flatnonzero(inside.any(axis=1)):
            e = int(np.flatnonzero(inside[p])[0])
            N, Nx, _, _, _ = el.evaluate(coords[[e]], local[p, e][None, :])
            rows_w.append(np.full(ed.shape[1], p))
            cols.append(ed[e])
            vals_w.append(N[0, 0])
            vals_x.append(Nx[0, 0])
            found[p] = True
    if not found.all():
        bad = int(np.flatnonzero(~found)[0])
        raise ValueError(f"point {bad} at (x, y) = ({pts[bad, 0]:.6g}, {pts[bad, 1]:.6g}) m lies outside the plate")
    r, c = np.concatenate(rows_w), np.concatenate(cols)
    n_all = asm.dofs.n_dofs
    Nw = sp.csr_matrix((np.concatenate(vals_w), (r, c)), shape=(P, n_all))
    Nx = sp.csr_matrix((np.concatenate(vals_x), (r, c)), shape=(P, n_all))
    return Nw[:, model.free].tocsr(), Nx[:, model.free].tocsr()
