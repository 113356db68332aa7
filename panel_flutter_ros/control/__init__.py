"""Piezoelectric actuation and LQR flutter suppression (DESIGN §1.5, §1.6).

For a controller (e.g. the ROS node)::

    from panel_flutter_ros.control import design_lqr
    d = design_lqr(model, actuators="all", lambda_design=400.0, q=1e6, r=1.0)
    d.require()                        # raises LqrError with the Riccati failure reason
    u, sat = d.command(W, Wdot)        # volts per patch (d.layout.labels), clipped at d.v_max

A real-time loop with its latency (``control.delayed``; timing in its docstring)::

    g = design_delayed_lqr(model, "all", 410.0, 3e6, n_modes=8, timing=LoopTiming(5e-4, 1, 1))
    ctl = DelayedController(g)         # ctl.step(x_k, sample=k) -> u_k, never NaN, saturated
"""

from .actuators import (
    LAYOUTS,
    ActuatorLayout,
    actuator_layout,
    input_matrix,
    layout_elements,
    parse_layout,
    patch_load_vectors,
    piezo_coefficient,
)
from .delayed import (
    CommandSchedule,
    DelayedController,
    DelayedGain,
    LoopTiming,
    critical_pair_tracker,
    delayed_closed_loop_boundary,
    delayed_stability_range,
    design_delayed_lqr,
    uncompensated_gain,
)
from .lqr import (
    ControllerDesign,
    DesignEvaluation,
    Impulse,
    ImpulseResponse,
    LqrError,
    closed_loop_boundary,
    closed_loop_matrix,
    closed_loop_sweep,
    design_lqr,
    evaluate_design,
    impulse_response,
    predict_boundary,
    reduced_closed_loop_matrix,
)

__all__ = [
    "LAYOUTS", "ActuatorLayout", "CommandSchedule", "ControllerDesign", "DelayedController", "DelayedGain",
    "DesignEvaluation", "Impulse", "ImpulseResponse", "LoopTiming", "LqrError", "actuator_layout",
    "closed_loop_boundary", "closed_loop_matrix", "closed_loop_sweep", "critical_pair_tracker",
    "delayed_closed_loop_boundary", "delayed_stability_range", "design_delayed_lqr", "design_lqr",
    "evaluate_design", "impulse_response", "input_matrix", "layout_elements", "parse_layout",
    "patch_load_vectors", "piezo_coefficient", "predict_boundary", "reduced_closed_loop_matrix",
    "uncompensated_gain",
]
