"""Range checks of the monitor's inputs where physics bounds them (ROS-free).

States are checked by :class:`~panel_flutter_ros.interfaces.state.StateReader` against
:func:`panel_flutter_ros.model.bounds.state_bounds`; the flight condition here: a dynamic pressure
must be finite, ``q >= 0`` and at most that of ``lambda_max`` (the plant's limit). A value outside
is a fault or a forgery: reported and not used — a ``lambda = 1e300`` or ``-1e9`` used to make the
warning flap between ERROR and OK.
"""

from __future__ import annotations

import math

from ..model.panel import PanelModel

__all__ = ["flight_problem"]


def flight_problem(model: PanelModel, q_pa: float, lambda_max: float) -> str | None:
    """Why a measured dynamic pressure ``q_pa`` [Pa] cannot be a flight condition of ``model``, or None."""
    if not math.isfinite(q_pa):
        return f"q = {q_pa!r} Pa is not finite"
    if q_pa < 0:
        return f"q = {q_pa:.6g} Pa is negative"
    lam = model.aero.parameter_from_q(q_pa)
    if not lam <= lambda_max * (1.0 + 1e-9):
        name = model.aero.parameter_name
        return (f"q = {q_pa:.6g} Pa ({name} = {lam:.6g}) is above lambda_max = {lambda_max:.6g} "
                f"(q = {model.flight(lambda_max).q:.6g} Pa)")
    return None
