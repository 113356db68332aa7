"""Physical bounds of a measured panel state ``x = [W; W']``: what a state beyond them means is a
sensor or transport fault (or a forgery), not a vibration — consumers report it and do not use it.

The scale is a displacement ``L`` (:data:`MAX_DISPLACEMENT`, default 0.1 m: ten times the plant's
default divergence limit, so a diverged-and-held state still passes, and ~40 % of the reference
panel's side). Every other DOF kind is bounded by the same amplitude at the highest wave number
the mesh resolves, ``k = K_MARGIN pi / h_e`` (``h_e`` the smaller cell side), and every velocity
by that times the Kirchhoff-plate flexural frequency at that wave number, ``omega = k^2
sqrt(D / (rho h))``::

    |w| <= L,  |w_x|, |w_y| <= L k,  |w_xy| <= L k^2,  |d/dt| <= (same) * omega

Sensor channels (:func:`sensor_bounds`, kinds of :mod:`panel_flutter_ros.model.sensors`) by the same
scale: displacement ``L``, velocity ``L omega``, acceleration ``L omega^2``, surface strain
``(h/2) L k^2`` (the curvature bound at the surface).

Generous by construction: the highest finite-element frequency is 9.4 (BFS, 4x4 and 8x8) to 11.9
(triangles, swept panel) times ``(pi / h_e)^2 sqrt(D / (rho h))`` (scipy ``eigh(K, M)``), so with
``K_MARGIN`` = 10 (100 on the frequency) the velocity bound lies ~10x above any mode at amplitude
``L``. The bounds only reject what no panel state can be — ``1e30``, ``+-1e308`` (whose
products overflow to inf and NaN in any estimator) — never a real vibration.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ..settings import Setting
from .panel import PanelModel

__all__ = ["K_MARGIN", "MAX_DISPLACEMENT", "sensor_bounds", "state_bounds"]

K_MARGIN = 10.0  # wave-number margin over the mesh's resolution limit

#: the setting every state consumer (controller, monitor) declares
MAX_DISPLACEMENT = Setting(0.1, "states with a displacement beyond this (or other DOFs/velocities beyond the same "
                           "scale: model.bounds) are rejected as faults and reported; set at start", "m",
                           lo=0.0, lo_open=True, read_only=True)

_WAVE_POWER = {"w": 0, "wx": 1, "wy": 1, "wxy": 2}


def _scales(model: PanelModel, max_displacement: float) -> tuple[float, float]:
    """``(k [1/m], omega [rad/s])``: the bounding wave number and flexural frequency (module doc)."""
    if not (math.isfinite(max_displacement) and max_displacement > 0):
        raise ValueError(f"max_displacement must be finite and > 0 [m], got {max_displacement!r}")
    cfg = model.config
    g = cfg.geometry
    width = g.width_y if g.shape == "rectangle" else g.span
    h_e = min(g.reference_length / cfg.mesh.nx, width / cfg.mesh.ny)
    k = K_MARGIN * math.pi / h_e
    return k, k * k * math.sqrt(cfg.bending_rigidity / cfg.mass_per_area)


def state_bounds(model: PanelModel, max_displacement: float = MAX_DISPLACEMENT.default) -> np.ndarray:
    """Upper bounds of ``|x|`` (2 n_dof,) for states ``[W; W']`` of ``model`` (see the module doc)."""
    k, omega = _scales(model, max_displacement)
    powers = np.array([_WAVE_POWER.get(str(kind), 2) for kind in model.dof_kind])
    b = max_displacement * k ** powers.astype(float)
    return np.concatenate([b, b * omega])


def sensor_bounds(model: PanelModel, kinds: Sequence[str], max_displacement: float = MAX_DISPLACEMENT.default
                  ) -> np.ndarray:
    """Upper bounds of ``|y|`` per sensor channel of the given ``kinds`` (SI; see the module doc); raises
    ValueError for an unknown kind."""
    k, omega = _scales(model, max_displacement)
    L = max_displacement
    per_kind = {"displacement": L, "velocity": L * omega, "accelerometer": L * omega ** 2,
                "strain": 0.5 * model.config.thickness * L * k ** 2}
    try:
        return np.array([per_kind[str(kind)] for kind in kinds], dtype=float)
    except KeyError as exc:
        raise ValueError(f"sensor kind {exc.args[0]!r} has no physical bound; kinds are {', '.join(per_kind)}") \
            from None
