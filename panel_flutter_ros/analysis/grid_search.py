"""Fixed-step grid search for a stability boundary: the reference paper's method, beside the exact one.

The reference paper (Wang, Qin & Yang 2012) reports boundaries found on a lambda grid of step
``Δλ = 40``: its uncontrolled value 480 is the last stable grid point below the exact coalescence
508.61 of the same 4x4 model (the next grid point, 520, is unstable). A grid search can only say
that the boundary lies in ``(last_stable, first_unstable]``; :mod:`~.flutter` locates it exactly.
Both grid values are reported so a comparison can say which convention a published number follows.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from .flutter import GROWTH_TOL, max_relative_growth


@dataclass(frozen=True)
class GridBoundary:
    """Result of :func:`grid_boundary`.

    ``last_stable``: the largest grid point below ``first_unstable`` (None: unstable already at the
    first point); ``first_unstable``: the first grid point with growth above the tolerance (None: stable
    on the whole grid up to ``lam_max``); ``evaluations``: growth evaluations made.
    """

    step: float
    lam_lo: float
    lam_max: float
    last_stable: float | None
    first_unstable: float | None
    evaluations: int
    tol: float

    @property
    def stable_on_grid(self) -> bool:
        return self.first_unstable is None


def grid_boundary(growth: Callable[[float], float], step: float, lam_max: float, *, lam_lo: float = 0.0,
                  tol: float = GROWTH_TOL) -> GridBoundary:
    """Scan ``lam = lam_lo + i step`` (i = 0, 1, ...) up to ``lam_max`` for the first ``growth(lam) > tol``.

    ``growth`` is e.g. ``max Re(s)/|s|`` of a state matrix (:func:`state_growth`). The number of
    evaluations is bounded by ``floor((lam_max - lam_lo) / step) + 1``. Raises ValueError for a
    non-positive step or an empty range.
    """
    if not (math.isfinite(step) and step > 0):
        raise ValueError(f"grid step must be a finite number > 0, got {step!r}")
    if not (math.isfinite(lam_max) and lam_max >= lam_lo):
        raise ValueError(f"grid range must satisfy lam_lo <= lam_max (finite), got {lam_lo!r} .. {lam_max!r}")
    n = math.floor((lam_max - lam_lo) / step + 1e-9) + 1
    last = None
    for i in range(n):
        lam = lam_lo + i * step
        if growth(lam) > tol:
            return GridBoundary(step, lam_lo, lam_max, last, lam, i + 1, tol)
        last = lam
    return GridBoundary(step, lam_lo, lam_max, last, None, n, tol)


def state_growth(state_matrix: Callable[[float], object]) -> Callable[[float], float]:
    """``lam -> max Re(s)/|s|`` over the eigenvalues of ``state_matrix(lam)`` (see :func:`max_relative_growth`)."""
    return lambda lam: max_relative_growth(state_matrix(lam))  # type: ignore[arg-type]
