"""The contact point of one press: the onset of the force rise (step 4 of the protocol).

Pure numerics on the recorded positions and forces of a press; no robot is involved.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

__all__ = ["ContactEstimate", "locate_contact"]


@dataclass(frozen=True)
class ContactEstimate:
    """Where the probe met the tissue, along the probe axis.

    Attributes
    ----------
    position_m : float
        Probe position of the contact point (depth 0) [m].
    method : str
        ``"onset_fit"`` (the onset of the force rise, fitted) or ``"threshold"`` (the
        threshold crossing, used when the onset cannot be fitted).
    """

    position_m: float
    method: str


def locate_contact(
    position_m: NDArray[np.float64],
    force_N: NDArray[np.float64],
    threshold_index: int,
    *,
    fit_max_N: float,
) -> ContactEstimate:
    """The contact point of one press: the onset of the force rise.

    Fits ``f(p) = (s0/k)·(exp(k·(p − p0)) − 1)`` for ``p > p0`` and 0 above, with
    s0 > 0 (the initial slope, N/m), k ≥ 0 [1/m] (k → 0 is a linear toe) and p0 at most a
    few toe lengths above the threshold crossing (and not after it), to the readings up to
    the first one above ``fit_max_N``. The free-space readings pin the zero level and the
    stiffer part pins the curvature, so the onset is found inside the soft toe, where a
    threshold alone would place it millimetres too deep. A coarse grid search over (p0, k)
    (s0 by linear least squares) starts a bounded nonlinear least-squares refinement.

    Parameters
    ----------
    position_m, force_N : arrays (n,)
        Probe positions [m] (+ into the tissue) and measured forces [N] from the start of the
        approach, in time order.
    threshold_index : int
        Index of the reading that confirmed contact (the fallback contact point).
    fit_max_N : float
        Readings up to this force [N] take part in the fit.

    Returns
    -------
    ContactEstimate
    """
    p = np.asarray(position_m, dtype=float)
    f = np.asarray(force_N, dtype=float)
    fallback = ContactEstimate(float(p[threshold_index]), "threshold")
    above = np.nonzero(f > fit_max_N)[0]
    above = above[above > threshold_index]
    end = int(above[0]) if above.size else p.size
    hi = float(p[threshold_index])
    # The onset lies in the toe just before the threshold crossing: search a few toe lengths
    # above it (long free-space approaches add nothing but work).
    toe = max(float(p[end - 1]) - hi, 0.0)
    lo = max(float(p[:end].min()), hi - max(0.005, 3.0 * toe))
    sel = np.arange(end)[p[:end] >= lo]
    pp, ff = p[sel], f[sel]
    in_contact = pp > hi
    if pp.size < 10 or hi - lo <= 0 or np.count_nonzero(in_contact) < 3:
        return fallback
    span = max(float(pp.max()) - lo, 1e-6)

    def shape(p0: NDArray[np.float64], k: NDArray[np.float64]) -> NDArray[np.float64]:
        # (exp(k·s) − 1)/k, which tends to s as k → 0; broadcast over (p0, k, samples).
        s = np.maximum(pp - p0, 0.0)
        ks = k * s
        with np.errstate(over="ignore", invalid="ignore"):
            g = np.where(k > 0, np.expm1(np.minimum(ks, 50.0)) / np.where(k > 0, k, 1.0), s)
        return g

    # Coarse search: for every (p0, k) on a grid the best s0 is linear least squares.
    p0_grid = np.linspace(lo, hi, 61)[:, None, None]
    k_grid = np.concatenate([[0.0], np.geomspace(1.0, 60.0, 15)])[None, :, None] / span
    g = shape(p0_grid, k_grid)
    gg = np.sum(g * g, axis=-1)
    s0 = np.where(gg > 0, np.sum(g * ff, axis=-1) / np.where(gg > 0, gg, 1.0), 0.0)
    s0 = np.maximum(s0, 0.0)
    sse = np.sum((s0[..., None] * g - ff) ** 2, axis=-1)
    i, j = np.unravel_index(int(np.argmin(sse)), sse.shape)
    start = np.array([max(float(s0[i, j]), 1e-6), float(k_grid[0, j, 0]), float(p0_grid[i, 0, 0])])

    # Refine (s0 in N/m and p0 in m are scaled to comparable sizes for the solver).
    scale = np.array([max(start[0], 1.0), 1.0 / span, span])

    def residual(theta: NDArray[np.float64]) -> NDArray[np.float64]:
        s0_, k_, p0_ = theta * scale
        return s0_ * shape(np.asarray(p0_), np.asarray(k_)) - ff

    x0 = start / scale
    lower = np.array([0.0, 0.0, lo / scale[2]])
    upper = np.array([np.inf, 200.0, hi / scale[2]])
    x0 = np.clip(x0, lower, np.where(np.isfinite(upper), upper, x0 + 1.0))
    try:
        sol = least_squares(residual, x0, bounds=(lower, upper), method="trf", x_scale="jac", max_nfev=200)
    except (ValueError, np.linalg.LinAlgError):
        return fallback
    theta = sol.x * scale if sol.success else start
    p0 = float(theta[2])
    if not (math.isfinite(p0) and lo <= p0 <= hi and theta[0] > 0):
        return fallback
    return ContactEstimate(p0, "onset_fit")
