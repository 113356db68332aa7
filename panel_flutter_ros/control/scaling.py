"""Units of the LQR design state: SI or the plate's nondimensional variables.

``Q = q I`` weights every state component equally, so the number ``q`` means something only
together with the units of the state. The reference paper writes its equations in the classical
nondimensional panel-flutter variables; its numeric q values belong to them. Two conventions:

* ``si`` — the design state as it is: nodal ``[W; W']`` (m, rad, 1/m and per second) or modal
  ``[eta; eta']`` (mass-normalized, eta in sqrt(kg) m); time in seconds.
* ``nondimensional`` — lengths over the panel length ``a``, deflection over the thickness ``h``,
  time ``tau = omega_0 t`` with ``omega_0 = sqrt(D / (rho h a^4))`` [rad/s]:

  - nodal: ``W_bar = W / s`` per DOF kind, ``s = h`` (w), ``h / a`` (w_x, w_y), ``h / a^2`` (w_xy);
    state ``[W_bar; dW_bar/dtau] = [W / s; W' / (s omega_0)]``;
  - modal: modes normalized on the nondimensional mass ``M_bar = S^T M S / (rho h^3 a^2)``, which
    gives ``eta_bar = eta / sqrt(rho h^3 a^2)`` whatever the DOF kinds; state
    ``[eta_bar; d eta_bar/dtau]``.

  The input stays the patch voltage [V] (``R = r I``), the cost is ``∫ (z^T Q z + u^T R u) dtau``.

* ``nondimensional_input`` — as ``nondimensional``, and the input is the piezo moment over the
  plate's moment scale, ``u_bar = M_p / (D h / a^2) = V / V_ref`` with
  ``V_ref = D h / (a^2 |c_p|)`` [V] (90.7 V for the 4x4 square panel), so ``R = r I`` weights ``u_bar``.

In either case the design is the LQR of the scaled system ``z_bar' = A_bar z_bar + B_bar u`` with
``z_bar = T z`` (``T`` diagonal), ``u = V_u u_bar``, ``A_bar = T A T^-1 / omega_t``,
``B_bar = T B V_u / omega_t`` (``omega_t = omega_0`` for nondimensional time, 1 for SI; ``V_u = V_ref``
for ``nondimensional_input``, else 1). The gain on the SI state, in volts, is ``G = V_u G_bar T``: the
controller is the same kind of physical law, only the meaning of ``q`` and ``r`` changes.
"""

from __future__ import annotations

import numpy as np

from ..model.panel import PanelModel

UNITS = ("si", "nondimensional", "nondimensional_input")

# derivative order of each DOF kind (w, w_x, w_y, w_xy): the length power in its scale h / a^order
_DERIVATIVE_ORDER = {"w": 0, "wx": 1, "wy": 1, "wxy": 2}


def reference_scales(model: PanelModel) -> dict[str, float]:
    """``a`` (panel length along the flow) [m], ``h`` [m], ``omega_0 = sqrt(D/(rho h a^4))`` [rad/s] and
    ``v_ref = D h / (a^2 |c_p|)`` [V] (the voltage whose piezo moment is the plate's moment scale)."""
    from .actuators import piezo_coefficient

    c = model.config
    a = c.geometry.reference_length
    D = c.bending_rigidity
    return {"a": a, "h": c.thickness, "omega_0": float(np.sqrt(D / (c.mass_per_area * a**4))),
            "v_ref": float(D * c.thickness / (a**2 * abs(piezo_coefficient(c))))}


def state_scaling(model: PanelModel, units: str, basis: str, n_states: int) -> tuple[np.ndarray, float, float]:
    """``(T, omega_t, V_u)``: diagonal of ``T`` (n_states,) with ``z_bar = T z``, the time scale ``omega_t``
    [rad/s] and the input scale ``V_u`` [V] (``u = V_u u_bar``); ``(1, 1, 1)`` for SI.

    ``basis`` ``modal`` (``n_states = 2 N``) or ``nodal`` (``n_states = 2 n_dof``). Raises ValueError
    for unknown units or basis.
    """
    if units not in UNITS:
        raise ValueError(f"unknown design units {units!r}; choose one of {', '.join(UNITS)}")
    if units == "si":
        return np.ones(n_states), 1.0, 1.0
    sc = reference_scales(model)
    a, h, w0 = sc["a"], sc["h"], sc["omega_0"]
    if basis == "modal":
        n = n_states // 2
        c = np.sqrt(model.config.material.rho * h**3 * a**2)  # eta = c eta_bar [sqrt(kg) m]
        disp = np.full(n, 1.0 / c)
    elif basis == "nodal":
        if n_states != 2 * model.n_dof:
            raise ValueError(f"a nodal state has {2 * model.n_dof} components, got {n_states}")
        order = np.array([_DERIVATIVE_ORDER[k] for k in model.dof_kind], dtype=float)
        disp = 1.0 / (h / a**order)
    else:
        raise ValueError(f"unknown design basis {basis!r}")
    v_u = sc["v_ref"] if units == "nondimensional_input" else 1.0
    return np.concatenate([disp, disp / w0]), w0, v_u


def scaled_system(A: np.ndarray, B: np.ndarray, T: np.ndarray, omega_t: float,
                  v_u: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """``(T A T^-1 / omega_t, T B V_u / omega_t)`` for a diagonal ``T`` given as a vector."""
    return (T[:, None] * A / T[None, :]) / omega_t, (T[:, None] * B) * (v_u / omega_t)
