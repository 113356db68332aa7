"""PanelModel: the finite-element aeroelastic panel on its free DOFs."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..aero import AeroTheory, FlightCondition, make_theory
from ..config import PanelConfig, load_panel
from . import forms
from .assembly import Assembler
from .boundary import constrained_dofs, rigid_body_modes
from .mesh import Mesh, build_mesh


@dataclass
class PanelModel:
    """Structural and aerodynamic matrices of a panel, reduced to the free DOFs.

    Equations of motion (DESIGN §1.3), ``lam`` the theory's dynamic-pressure parameter::

        M(lam) W'' + C(lam) W' + K(lam) W = E u + f

    All matrices are (n_dof, n_dof) in SI units; ``labels[i]`` names free DOF i (``n12.wx``).
    """

    config: PanelConfig
    mesh: Mesh
    assembler: Assembler
    aero: AeroTheory
    free: np.ndarray  # global indices of free DOFs
    K_s: sp.csr_matrix  # structural stiffness [N/m]
    M_s: sp.csr_matrix  # consistent mass [kg]
    aero_patterns: dict[str, sp.csr_matrix] = field(default_factory=dict)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_config(cls, config: PanelConfig) -> PanelModel:
        mesh = build_mesh(config)
        asm = Assembler(mesh)
        D, nu = config.bending_rigidity, config.material.nu
        rho_h = config.mass_per_area
        K = asm.matrix(lambda b: forms.bending_stiffness(b, D, nu))
        M = asm.matrix(lambda b: rho_h * forms.gram(b))
        fixed = constrained_dofs(mesh, asm.dofs, config.boundary)
        free = np.setdiff1d(np.arange(asm.dofs.n_dofs), fixed)
        theory = make_theory(config)
        patterns = {}
        for term in theory.terms():
            if term.kind == "damping" and not config.aero.aerodynamic_damping:
                continue  # the config drops the aerodynamic damping term (aero.aerodynamic_damping: false)
            P = asm.matrix(lambda b, t=term: forms.gram(b, "N", t.right, t.weight))
            patterns[term.kind] = P[free][:, free].tocsr()
        K_free, M_free = K[free][:, free].tocsr(), M[free][:, free].tocsr()
        return cls(config, mesh, asm, theory, free, K_free, M_free, patterns)

    @classmethod
    def from_file(cls, path: str | Path, mesh: tuple[int, int] | None = None,
                  structural_damping: float | None = None) -> PanelModel:
        cfg = load_panel(path)
        if mesh is not None:
            cfg = cfg.with_mesh(*mesh)
        if structural_damping is not None:
            cfg = cfg.with_damping(structural_damping)
        return cls.from_config(cfg)

    # ------------------------------------------------------------------ DOFs
    @property
    def n_dof(self) -> int:
        return len(self.free)

    @cached_property
    def labels(self) -> list[str]:
        return [self.assembler.dofs.labels[i] for i in self.free]

    @cached_property
    def dof_kind(self) -> np.ndarray:
        """DOF name ('w', 'wx', 'wy', 'wxy') of each free DOF."""
        return self.assembler.dofs.kind[self.free]

    @cached_property
    def dof_node(self) -> np.ndarray:
        return self.assembler.dofs.node[self.free]

    @cached_property
    def rigid_body_modes(self) -> int:
        """Rigid-body motions (0..3) the boundary conditions leave free: zero-frequency modes."""
        fixed = np.setdiff1d(np.arange(self.assembler.dofs.n_dofs), self.free)
        return rigid_body_modes(self.mesh, self.assembler.dofs, fixed)

    @property
    def translation_mask(self) -> np.ndarray:
        return self.dof_kind == "w"

    def expand(self, w_free: np.ndarray) -> np.ndarray:
        """Free-DOF vector(s) (n_dof, ...) -> all-DOF vector(s) with zeros at constraints."""
        out = np.zeros((self.assembler.dofs.n_dofs, *w_free.shape[1:]), dtype=w_free.dtype)
        out[self.free] = w_free
        return out

    def restrict(self, m: sp.spmatrix) -> sp.csr_matrix:
        """Rows of an all-DOF sparse matrix restricted to the free DOFs."""
        return sp.csr_matrix(m)[self.free]

    # ------------------------------------------------------------------ matrices
    @cached_property
    def K(self) -> np.ndarray:
        return self.K_s.toarray()

    @cached_property
    def M(self) -> np.ndarray:
        return self.M_s.toarray()

    @cached_property
    def in_vacuo_modes(self) -> tuple[np.ndarray, np.ndarray]:
        """All in-vacuo modes: omega [rad/s] ascending (n,), mass-normalized Phi (n, n)."""
        w2, Phi = sla.eigh(self.K, self.M)
        return np.sqrt(np.clip(w2, 0.0, None)), Phi

    def lowest_modes(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """The ``n`` lowest in-vacuo modes (omega [rad/s], mass-normalized Phi (n_dof, n)).

        Dense for small models, shift-invert Lanczos on the sparse matrices for large ones.
        """
        n = min(n, self.n_dof)
        if self.n_dof <= 400 or "in_vacuo_modes" in self.__dict__ or n > self.n_dof // 4:
            omega, Phi = self.in_vacuo_modes
            return omega[:n], Phi[:, :n]
        w2, Phi = spla.eigsh(self.K_s.tocsc(), k=n, M=self.M_s.tocsc(), sigma=0.0, which="LM")
        order = np.argsort(w2)
        return np.sqrt(np.clip(w2[order], 0.0, None)), Phi[:, order]

    @cached_property
    def C_structural(self) -> np.ndarray:
        """Modal damping ``M Phi diag(2 zeta omega) Phi^T M`` with zeta = config structural damping."""
        zeta = self.config.structural_damping
        if zeta == 0.0:
            return np.zeros((self.n_dof, self.n_dof))
        omega, Phi = self.in_vacuo_modes
        MPhi = self.M @ Phi
        return (MPhi * (2.0 * zeta * omega)) @ MPhi.T

    def pattern(self, kind: str) -> np.ndarray | None:
        P = self.aero_patterns.get(kind)
        return None if P is None else _dense_cache(self, kind, P)

    def matrices(self, lam: float, *, damping: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Dense (M, C, K) at dynamic-pressure parameter ``lam``; ``damping=False`` gives C = 0."""
        coef = self.aero.coefficients(lam)
        M, K = self.M.copy(), self.K.copy()
        C = self.C_structural.copy() if damping else np.zeros_like(M)
        for kind, target in (("mass", M), ("stiffness", K)):
            P = self.pattern(kind)
            if P is not None:
                target += coef[kind] * P
        if damping and self.pattern("damping") is not None:
            C += coef["damping"] * self.pattern("damping")
        return M, C, K

    def sparse_matrices(self, lam: float) -> tuple[sp.csr_matrix, sp.csr_matrix]:
        """Sparse (M, K) at ``lam`` without damping (for the coalescence problem on large meshes)."""
        coef = self.aero.coefficients(lam)
        M, K = self.M_s, self.K_s
        if "mass" in self.aero_patterns:
            M = M + coef["mass"] * self.aero_patterns["mass"]
        if "stiffness" in self.aero_patterns:
            K = K + coef["stiffness"] * self.aero_patterns["stiffness"]
        return M.tocsr(), K.tocsr()

    def flight(self, lam: float) -> FlightCondition:
        return self.aero.flight(lam)

    # ------------------------------------------------------------------ scales
    @property
    def frequency_scale(self) -> float:
        """omega_ref = sqrt(D / (rho h a^4)) [rad/s]: non-dimensional frequency = omega / omega_ref."""
        c = self.config
        a = c.geometry.reference_length
        return float(np.sqrt(c.bending_rigidity / (c.mass_per_area * a**4)))


def _dense_cache(model: PanelModel, kind: str, P: sp.spmatrix) -> np.ndarray:
    cache = model.__dict__.setdefault("_dense_patterns", {})
    if kind not in cache:
        cache[kind] = P.toarray()
    return cache[kind]
