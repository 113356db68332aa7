"""The ``model`` estimator — the reference paper's method: eigen-analysis of the panel model at the
measured dynamic pressure, open loop or closed by the controller's design.

From the panel model and the measured ``lambda``: the two lowest oscillatory modes of the
open-loop state matrix ``S(lambda)`` — or of the closed loop ``S - B G`` while a controller
design with a gain is active (:meth:`ModelEstimator.closed_loop`) — their mass-metric orientation
angle (DESIGN §1.4), frequencies and damping ratios; the predicted boundary (the damped
open-loop stability boundary of the configured model, or the closed-loop one), the margin to it,
and the lead time ``(lambda_cr - lambda) / rate`` from a least-squares line through the recent
``(t, lambda)`` history. One evaluation is a dense eigen-decomposition of the 2n x 2n state matrix
(~5-10 ms for the 4x4 panel); results are cached per ``lambda`` within ``lambda_tolerance``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..analysis.flutter import (
    SCAN_RANGE_FACTOR,
    coalescence_boundary,
    damping_description,
    modal_aero_estimate,
    stability_boundary,
)
from ..analysis.orientation import lowest_state_modes, metric_weight, orientation_angle
from ..analysis.statespace import state_matrices
from ..control.delayed import critical_pair_tracker, delayed_stability_range
from ..control.feedback import gain_from_summary
from ..control.lqr import feedback_matrix
from ..interfaces.design import DesignSummary
from ..model.panel import PanelModel
from .estimates import LambdaTrend, ModalEstimate

__all__ = ["LoopModel", "ModelEstimator"]


@dataclass(frozen=True)
class LoopModel:
    """The state matrix the ``model`` estimator uses and its predicted boundary.

    ``state_matrix(lam)`` (2n, 2n); ``lambda_cr`` the stability boundary (inf if stable up to
    the scan limit ``lambda_scan_max``); ``boundary`` its description; ``loop`` ``open``/``closed``.
    """

    loop: str
    state_matrix: Callable[[float], np.ndarray]
    lambda_cr: float
    boundary: str
    lambda_scan_max: float = math.inf
    design: DesignSummary | None = None
    #: lambda -> (angle [deg], frequencies [Hz] (2,), damping ratios (2,), extra numbers); None: the
    #: two lowest modes of ``state_matrix``
    evaluate: Callable[[float], tuple[float, tuple[float, float], tuple[float, float], dict[str, float]]] | None = None


class ModelEstimator:
    """The reference paper's estimator: eigen-analysis of the panel model at the measured lambda.

    ``metric``: orientation-angle inner product (``mass`` default, ``euclidean``, ``translation``).
    ``lambda_tolerance``: reuse the last eigen-analysis while |lambda - cached| <= this.
    The open-loop boundary (damped stability of the model as configured) and the coalescence
    boundary are located once at construction (~0.5 s on the 4x4 panel).
    """

    def __init__(self, model: PanelModel, *, metric: str = "mass", lambda_tolerance: float = 0.05,
                 trend_window_s: float = 2.0):
        if not lambda_tolerance >= 0:
            raise ValueError(f"lambda_tolerance must be >= 0, got {lambda_tolerance}")
        self.model = model
        self.metric = metric
        self.weight = metric_weight(model, metric)
        self.lambda_tolerance = float(lambda_tolerance)
        self.trend = LambdaTrend(trend_window_s)
        self._scan_guess = modal_aero_estimate(model)
        self.lambda_scan_max = SCAN_RANGE_FACTOR * self._scan_guess
        try:
            self.coalescence = coalescence_boundary(model).lam
        except (ValueError, RuntimeError):
            self.coalescence = math.nan
        b = stability_boundary(lambda x: state_matrices(model, x)[0], self._scan_guess,
                               lam_max=self.lambda_scan_max, damping=damping_description(model),
                               parameter_name=model.aero.parameter_name)
        self.open_loop = LoopModel(
            loop="open", state_matrix=lambda x: state_matrices(model, x)[0],
            lambda_cr=math.inf if b is None else b.lam,
            boundary=f"open-loop stability ({damping_description(model)})", lambda_scan_max=self.lambda_scan_max)
        self.loop = self.open_loop
        self._cache: tuple[float, float, tuple[float, float], tuple[float, float]] | None = None
        self.evaluations = 0

    # ..................................................................... loop selection
    def closed_loop(self, design: DesignSummary, *, compute_boundary: bool = True) -> LoopModel:
        """The closed loop of a controller design (``controller/design``), analysed here.

        The gain must act on this panel's DOFs (``state_labels``) through the named elements. The
        boundary is computed on the full model from the gain itself — the monitor does not take the
        controller's prediction on trust: for a discrete-time design that of the sampled, delayed loop
        it runs in (``delay_samples``, ``controller_period``: spectral radius of the loop's transition
        reaching 1, :func:`~panel_flutter_ros.control.delayed.delayed_stability_range`), else the
        continuous ``S - B G``. The angle is that of the **critical mode** — the one that crosses at
        the boundary, tracked across lambda — against its adjoint (mirror) image, which vanishes at
        the boundary (:mod:`panel_flutter_ros.analysis.critical_pair`); frequencies and damping
        ratios are those of the critical mode and its coalescence partner. ``compute_boundary=False``
        leaves the boundary unknown (nan) and uses the two lowest modes. Raises ValueError with the
        reason for an unusable design. Takes a few seconds on the 4x4 panel (once per design).
        """
        model = self.model
        gain = gain_from_summary(model, design)
        E, G = gain.layout.E, gain.gain_x

        def S_cl(lam: float) -> np.ndarray:
            return feedback_matrix(model, E, G, lam)

        t = gain.timing
        sampled = design.sample_time > 0
        kind = (f"sampled closed-loop stability (ZOH {1e3 * t.controller_period:g} ms, command {t.delay_samples} "
                f"period(s) late)" if sampled else "closed-loop stability")
        desc = f"{kind} (LQR q={design.q:g}, lambda_d={design.lambda_design:g}, {gain.layout.describe()})"
        if not compute_boundary:
            return LoopModel(loop="closed", state_matrix=S_cl, lambda_cr=math.nan, boundary=desc,
                             lambda_scan_max=self.lambda_scan_max, design=design)
        evaluate = None
        if sampled:
            rng = delayed_stability_range(model, gain, lam_max=self.lambda_scan_max)
            lam_cr = (math.inf if rng.hi is None else rng.hi) if rng.from_zero else 0.0
            if math.isfinite(lam_cr) and lam_cr > 0:
                tracker, matrix = critical_pair_tracker(model, gain, boundary=lam_cr, metric=self.metric)
                evaluate = _pair_evaluator(tracker, matrix)
        else:
            b = stability_boundary(S_cl, self._scan_guess, lam_max=self.lambda_scan_max,
                                   damping=damping_description(model))
            lam_cr = math.inf if b is None else (0.0 if b.unstable_at_start else b.lam)
        return LoopModel(loop="closed", state_matrix=S_cl, lambda_cr=float(lam_cr), boundary=desc,
                         lambda_scan_max=self.lambda_scan_max, design=design, evaluate=evaluate)

    def set_loop(self, loop: LoopModel | None) -> None:
        """Use ``loop`` (None: back to the open loop); clears the cache."""
        self.loop = self.open_loop if loop is None else loop
        self._cache = None

    # ..................................................................... evaluation
    def modes(self, lam: float) -> tuple[float, tuple[float, float], tuple[float, float], dict[str, float]]:
        """(angle [deg], frequencies [Hz], damping ratios, extra) of the loop's pair at ``lam`` (cached): the two
        lowest modes (open loop), or the critical mode and its partner (closed loop)."""
        c = self._cache
        if c is not None and abs(lam - c[0]) <= self.lambda_tolerance:
            return c[1], c[2], c[3], c[4]
        if self.loop.evaluate is not None:
            angle, f, z, extra = self.loop.evaluate(lam)
        else:
            pair = lowest_state_modes(self.loop.state_matrix(lam))
            angle = orientation_angle(pair.shapes[:, 0], pair.shapes[:, 1], self.weight)
            f, z, extra = pair.frequencies_hz, pair.damping_ratios, {}
        out = (angle, (float(f[0]), float(f[1])), (float(z[0]), float(z[1])), extra)
        self._cache = (float(lam), *out)
        self.evaluations += 1
        return out

    def observe_lambda(self, t: float, lam: float) -> None:
        """Feed the measured lambda at sim time ``t`` into the trend."""
        self.trend.add(t, lam)

    def estimate(self, lam: float, stamp: float) -> ModalEstimate:
        angle, f, z, extra = self.modes(lam)
        loop = self.loop
        lam_cr = loop.lambda_cr
        margin = lam_cr - lam if math.isfinite(lam_cr) else (math.inf if lam_cr == math.inf else math.nan)
        frac = margin / lam_cr if math.isfinite(lam_cr) and lam_cr > 0 else (
            1.0 if lam_cr == math.inf else math.nan)
        if math.isfinite(lam_cr):
            lead = 0.0 if lam >= lam_cr else self.trend.time_to(lam_cr)
        else:
            lead = math.inf if lam_cr == math.inf else math.nan
        info = {"lambda_coalescence_open_loop": self.coalescence,
                "lambda_cr_open_loop": self.open_loop.lambda_cr, **extra}
        return ModalEstimate("model", stamp, angle, f, z, lam=lam, lambda_cr=lam_cr, boundary=loop.boundary,
                             margin=margin, margin_fraction=frac, lead_time_s=lead, lambda_rate=self.trend.rate,
                             loop=loop.loop, info=info)


def _pair_evaluator(tracker, matrix):
    """The closed-loop pair at lambda: mirror angle of the critical mode, (critical, partner) frequencies and
    damping ratios, the pair angle as an extra number."""
    def evaluate(lam: float) -> tuple[float, tuple[float, float], tuple[float, float], dict[str, float]]:
        ps = tracker.evaluate(lam, matrix(lam))
        f, z = ps.frequencies_hz, ps.damping_ratios
        angle = ps.pair_angle_deg if ps.mirror_angle_deg is None else ps.mirror_angle_deg
        return (float(angle), (float(f[0]), float(f[1])), (float(z[0]), float(z[1])),
                {"pair_angle_deg": float(ps.pair_angle_deg), "critical_damping_ratio": float(z[0])})
    return evaluate
