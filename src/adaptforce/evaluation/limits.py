"""The physical limit of one press: how fast any controller could settle on a zone (pure, numpy only).

:func:`press_lower_bound_s` is the time t_lb from contact to the settling band when the probe
goes at full speed the whole way, on the zone's instantaneous elastic law
f_e(x) = a·exp(−b·x) + c [N] (x the depth below the surface [m]):

    t_lb = (x_e(r − band) − x_e(f_min)) / v_max,    x_e(f) = −ln((f − c)/a) / b,

with band = :func:`~adaptforce.evaluation.metrics.settle_band_N` (r). The clock starts at
contact, the first force ≥ f_min, at depth x_e(f_min); settling needs at least the band's lower
edge r − band, at depth x_e(r − band). Relaxation only lowers the force at a depth (more travel
needed), and delay, lag and any slowing down before the band only add time: no controller
settles faster. Two things the bound ignores, both small on the simulator:
relaxation already under way at the contact instant (it starts the clock a little deeper) and
surface motion toward the probe.

``settle_over_t_lb`` of a ``metrics.json`` record is the settling time over this bound: 1 is
physically perfect, 2 took twice as long as the arm's speed limit allows.
"""

from __future__ import annotations

import math

from .metrics import settle_band_N


def elastic_depth_m(force_N: float, a_N: float, b_per_m: float, c_N: float) -> float:
    """Depth [m] at which the elastic law f_e(x) = a·exp(−b·x) + c reaches ``force_N``.

    Parameters
    ----------
    force_N : float
        The force [N].
    a_N, b_per_m, c_N : float
        The law's coefficients (a·b < 0: the force rises with depth).

    Returns
    -------
    float
        x_e(f) = −ln((f − c)/a)/b, clipped at 0 (a force at or below the surface's f_e(0) = a + c
        is there from the first touch); NaN if the law never reaches ``force_N`` (a softening law,
        a < 0 < b, saturates at c).
    """
    q = (float(force_N) - c_N) / a_N
    if q <= 0.0:
        # a > 0: f ≤ c lies below the whole law (f_e ≥ a + c > c), reached at the surface;
        # a < 0: f ≥ c is at or beyond the law's asymptote, never reached.
        return 0.0 if a_N > 0.0 else math.nan
    return max(0.0, -math.log(q) / b_per_m)


def press_lower_bound_s(force_model_a_N: float, b_per_m: float, c_N: float, reference_N: float,
                        f_min_N: float, v_max_m_s: float) -> float:
    """t_lb [s]: time from contact to the settling band at full speed on the instantaneous elastic law.

    Parameters
    ----------
    force_model_a_N, b_per_m, c_N : float
        The zone's elastic law f_e(x) = a·exp(−b·x) + c (``ZoneConfig.force_model``), a·b < 0.
    reference_N : float
        The reference r [N].
    f_min_N : float
        The contact threshold [N] (the controller's ``f_min_N``; contact starts the clock).
    v_max_m_s : float
        The fastest the probe may move [m/s] (> 0): the smallest of the controller's, the safety
        layer's and the robot's speed limits.

    Returns
    -------
    float
        (x_e(r − band) − x_e(f_min)) / v_max, band = max(0.05·r, 0.5 N); 0.0 if r − band ≤ f_min
        (contact is already in band); NaN if the law never reaches r − band.

    Raises
    ------
    ValueError
        If ``v_max_m_s`` is not positive or the law does not rise with depth (a·b ≥ 0).
    """
    if not v_max_m_s > 0.0:
        raise ValueError(f"v_max_m_s must be > 0, got {v_max_m_s!r}")
    if not force_model_a_N * b_per_m < 0.0:
        raise ValueError(f"the elastic law must rise with depth (a·b < 0), got a = {force_model_a_N!r}, "
                         f"b = {b_per_m!r}")
    low_N = float(reference_N) - settle_band_N(reference_N)
    if low_N <= f_min_N:
        return 0.0
    x_band = elastic_depth_m(low_N, force_model_a_N, b_per_m, c_N)
    x_contact = elastic_depth_m(f_min_N, force_model_a_N, b_per_m, c_N)
    return (x_band - x_contact) / float(v_max_m_s)  # NaN propagates: unreachable band
