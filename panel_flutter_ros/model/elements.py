"""Plate bending elements behind one interface.

An element evaluates its shape functions and their physical derivatives at its
quadrature points, vectorized over all elements of a group. Everything else
(stiffness, mass, aerodynamic and piezo matrices) is written once, in
:mod:`panel_flutter_ros.model.forms`, in terms of the :class:`Basis` it returns.

Local DOF order is node-major: ``[n0.<dof0>, n0.<dof1>, ..., n1.<dof0>, ...]``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Basis:
    """Shape functions at quadrature points; arrays are (n_elements, n_points, n_element_dofs).

    ``dx`` holds quadrature weight times Jacobian [m^2], shape (n_elements, n_points);
    ``x``, ``y`` the physical point coordinates [m].
    """

    N: np.ndarray
    Nx: np.ndarray
    Ny: np.ndarray
    Nxx: np.ndarray
    Nyy: np.ndarray
    Nxy: np.ndarray
    dx: np.ndarray
    x: np.ndarray
    y: np.ndarray

    def field(self, name: str) -> np.ndarray:
        return getattr(self, name)


class Element(ABC):
    """A plate bending element type."""

    name: str
    n_nodes: int
    node_dofs: tuple[str, ...]

    @property
    def n_dofs(self) -> int:
        return self.n_nodes * len(self.node_dofs)

    @abstractmethod
    def basis(self, coords: np.ndarray) -> Basis:
        """Evaluate at quadrature points for elements with corner ``coords`` (n_el, n_nodes, 2) [m]."""

    def evaluate(self, coords: np.ndarray, local: np.ndarray) -> tuple[np.ndarray, ...]:
        """N, Nx, Ny at reference points ``local`` (n_pts, 2) of every element (for plotting/probing).

        Optional; elements that support it override.
        """
        raise NotImplementedError(f"{self.name} does not evaluate at arbitrary points")

    def fields_at(self, coords: np.ndarray, local: np.ndarray) -> dict[str, np.ndarray]:
        """N and its first and second physical derivatives (keys as :class:`Basis`) at reference
        points ``local`` (P, 2) of every element: arrays (n_el, P, n_element_dofs) (for sensors).

        Optional; elements that support it override.
        """
        raise NotImplementedError(f"{self.name} does not evaluate curvatures at arbitrary points")


def gauss_legendre_01(n: int) -> tuple[np.ndarray, np.ndarray]:
    """n-point Gauss rule on [0, 1]."""
    t, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * (t + 1.0), 0.5 * w


def hermite_1d(xi: np.ndarray, length: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cubic Hermite functions on an interval of ``length`` and their x-derivatives.

    ``xi`` (n_pts,) in [0, 1]; ``length`` (n_el,). Returns H, H', H'' of shape (n_el, n_pts, 4)
    ordered ``[value@0, slope@0, value@1, slope@1]`` (slope functions carry the length, so the
    DOFs are physical slopes).
    """
    n_el, n_pts = len(length), len(xi)
    L = np.broadcast_to(length[:, None], (n_el, n_pts))
    s = np.broadcast_to(xi[None, :], (n_el, n_pts))
    H = np.stack([1 - 3 * s**2 + 2 * s**3,
                  L * (s - 2 * s**2 + s**3),
                  3 * s**2 - 2 * s**3,
                  L * (-(s**2) + s**3)], axis=-1)
    dH = np.stack([(-6 * s + 6 * s**2) / L,
                   1 - 4 * s + 3 * s**2,
                   (6 * s - 6 * s**2) / L,
                   -2 * s + 3 * s**2], axis=-1)
    d2H = np.stack([(-6 + 12 * s) / L**2,
                    (-4 + 6 * s) / L,
                    (6 - 12 * s) / L**2,
                    (-2 + 6 * s) / L], axis=-1)
    return H, dH, d2H


class BFSRectangle(Element):
    """Bogner–Fox–Schmit conforming rectangle: 4 nodes x (w, w_x, w_y, w_xy).

    Shape functions are products of 1-D cubic Hermite polynomials; the 4x4 Gauss rule
    integrates stiffness, mass and aerodynamic integrands exactly. Corners are ordered
    counter-clockwise from the (x_min, y_min) corner; elements must be axis-aligned.
    """

    name = "bfs"
    n_nodes = 4
    node_dofs = ("w", "wx", "wy", "wxy")
    # corner k -> (end of the x interval, end of the y interval)
    _corner_ends = ((0, 0), (1, 0), (1, 1), (0, 1))

    def __init__(self, n_gauss: int = 4):
        self.n_gauss = n_gauss

    def _check(self, coords: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        x0, y0 = coords[:, 0, 0], coords[:, 0, 1]
        lx = coords[:, 1, 0] - x0
        ly = coords[:, 3, 1] - y0
        ok = (np.allclose(coords[:, 1, 1], y0) and np.allclose(coords[:, 2, 0], coords[:, 1, 0])
              and np.allclose(coords[:, 2, 1], coords[:, 3, 1]) and np.allclose(coords[:, 3, 0], x0))
        if not ok or np.any(lx <= 0) or np.any(ly <= 0):
            raise ValueError("BFS elements must be axis-aligned rectangles with counter-clockwise corners")
        return x0, y0, lx, ly

    def _tensor(self, coords: np.ndarray, sx: np.ndarray, sy: np.ndarray, grid: bool) -> tuple:
        x0, y0, lx, ly = self._check(coords)
        Hx = hermite_1d(sx, lx)
        Hy = hermite_1d(sy, ly)
        cols = []
        for ex, ey in self._corner_ends:
            ix = (2 * ex, 2 * ex + 1)  # value, slope functions at this end
            iy = (2 * ey, 2 * ey + 1)
            for fx, fy in ((ix[0], iy[0]), (ix[1], iy[0]), (ix[0], iy[1]), (ix[1], iy[1])):
                cols.append((fx, fy))
        fx = np.array([c[0] for c in cols])
        fy = np.array([c[1] for c in cols])

        def comb(dx: int, dy: int) -> np.ndarray:
            a = Hx[dx][:, :, fx]  # (ne, nx, 16)
            b = Hy[dy][:, :, fy]  # (ne, ny, 16)
            if grid:
                return (a[:, :, None, :] * b[:, None, :, :]).reshape(a.shape[0], -1, 16)
            return a * b

        if grid:
            X = (x0[:, None] + lx[:, None] * sx[None, :])[:, :, None] * np.ones(len(sy))[None, None, :]
            Y = (y0[:, None] + ly[:, None] * sy[None, :])[:, None, :] * np.ones(len(sx))[None, :, None]
            X = X.reshape(len(x0), -1)
            Y = Y.reshape(len(x0), -1)
        else:
            X = x0[:, None] + lx[:, None] * sx[None, :]
            Y = y0[:, None] + ly[:, None] * sy[None, :]
        return comb, X, Y, lx, ly

    def basis(self, coords: np.ndarray) -> Basis:
        s, w = gauss_legendre_01(self.n_gauss)
        comb, X, Y, lx, ly = self._tensor(coords, s, s, grid=True)
        dx = (w[:, None] * w[None, :]).reshape(-1)[None, :] * (lx * ly)[:, None]
        return Basis(N=comb(0, 0), Nx=comb(1, 0), Ny=comb(0, 1), Nxx=comb(2, 0), Nyy=comb(0, 2),
                     Nxy=comb(1, 1), dx=dx, x=X, y=Y)

    def plot_points(self, n: int = 7) -> tuple[np.ndarray, np.ndarray]:
        """Local sample points on the unit square and their triangles (for contour plots)."""
        s = np.linspace(0.0, 1.0, n)
        U, V = np.meshgrid(s, s, indexing="ij")
        pts = np.column_stack([U.ravel(), V.ravel()])
        i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
        a = (i * n + j).ravel()
        tris = np.vstack([np.column_stack([a, a + n, a + n + 1]), np.column_stack([a, a + n + 1, a + 1])])
        return pts, tris

    def evaluate(self, coords: np.ndarray, local: np.ndarray) -> tuple[np.ndarray, ...]:
        comb, X, Y, _, _ = self._tensor(coords, local[:, 0], local[:, 1], grid=False)
        return comb(0, 0), comb(1, 0), comb(0, 1), X, Y

    def fields_at(self, coords: np.ndarray, local: np.ndarray) -> dict[str, np.ndarray]:
        """All fields (N, Nx, Ny, Nxx, Nyy, Nxy) at reference points ``local`` (P, 2) in [0, 1]^2."""
        comb, _, _, _, _ = self._tensor(coords, local[:, 0], local[:, 1], grid=False)
        return {"N": comb(0, 0), "Nx": comb(1, 0), "Ny": comb(0, 1), "Nxx": comb(2, 0), "Nyy": comb(0, 2),
                "Nxy": comb(1, 1)}


ELEMENTS: dict[str, type[Element]] = {"bfs": BFSRectangle}


def register_element(cls: type[Element]) -> type[Element]:
    """Class decorator adding an element type to the registry used by panel configs."""
    ELEMENTS[cls.name] = cls
    return cls
