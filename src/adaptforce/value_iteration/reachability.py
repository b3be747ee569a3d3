"""Reachable references: whether a zone's equilibrium lies inside the depth grid, and the fix if not."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..tissue import TissueModel


def reference_reachable(
    model: TissueModel, reference_N: ArrayLike, x_min_m: float, x_max_m: float
) -> NDArray[np.bool_]:
    """Whether the equilibrium of ``f_r`` lies inside the depth grid ``[x_min_m, x_max_m]``.

    The model increases with depth, so that is ``f(x_min) ≤ f_r ≤ f(x_max)``.
    """
    fr = np.asarray(reference_N, dtype=float)
    return (fr >= model.force(x_min_m)) & (fr <= model.force(x_max_m))


class UnreachableReferenceWarning(UserWarning):
    """A zone cannot reach a reference force inside the depth grid of the solve."""


def _unreachable_message(name: str, model: TissueModel, refs: NDArray[np.float64], x_min: float, x_max: float) -> str:
    f_lo, f_hi = float(model.force(x_min)), float(model.force(x_max))
    listed = ", ".join(f"{r:g}" for r in refs)
    head = (
        f"zone {name!r}: reference(s) {listed} N cannot be reached inside the depth grid "
        f"[{x_min:g}, {x_max:g}] m (the model gives {f_lo:.3g} to {f_hi:.3g} N there); "
        "their policies only push to the grid edge and must not be used."
    )
    high = refs[refs > f_hi]
    low = refs[refs < f_lo]
    fixes = []
    if high.size:
        depth = float(model.depth_at_force(high.max()))
        if math.isfinite(depth):
            fixes.append(f"set x_max_m >= {_round_up(1.1 * depth):g} under [grid] in a solve config")
        else:
            fixes.append(f"drop references above {model.c:g} N (this model saturates there)")
    if low.size:
        depth = float(model.depth_at_force(low.min()))
        if math.isfinite(depth) and depth >= 0:
            fixes.append(f"set x_min_m <= {max(0.0, 0.9 * depth):.3g} under [grid] in a solve config")
        else:
            fixes.append(f"drop references below {f_lo:.3g} N (the force at the surface)")
    return head + " Fix: " + "; ".join(fixes) + " (adaptforce solve --config FILE)."


def _round_up(v: float) -> float:
    """Round a depth up to two significant digits (0.0312 → 0.032)."""
    if v <= 0:
        return v
    scale = 10.0 ** (math.floor(math.log10(v)) - 1)
    return math.ceil(v / scale) * scale
