"""evaluation.limits: the physical limit t_lb against a hand-computed closed form and a root finder."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from adaptforce.evaluation.limits import elastic_depth_m, press_lower_bound_s
from adaptforce.evaluation.metrics import settle_band_N


def test_closed_form_of_the_soft_zone() -> None:
    # f_e(x) = exp(165·x) − 1 (a = 1, b = −165, c = −1): x_e(f) = ln(f + 1)/165. At r = 10 N the band is
    # 0.5 N, so t_lb = (ln 10.5 − ln 1.5)/165/0.05 = ln 7/8.25 = 0.2358679 s.
    t_lb = press_lower_bound_s(1.0, -165.0, -1.0, 10.0, 0.5, 0.05)
    assert t_lb == pytest.approx(math.log(7.0) / 8.25, rel=1e-12)
    assert t_lb == pytest.approx(0.2358679, abs=1e-7)


def f_e(x: float, a: float, b: float, c: float) -> float:
    return a * math.exp(-b * x) + c


@pytest.mark.parametrize(("a", "b", "c"), [(1.0, -165.0, -1.0), (2.5, -320.0, -2.5), (0.4, -90.0, -0.1)])
@pytest.mark.parametrize("r", [5.0, 12.0, 20.0])
def test_matches_a_root_finder_on_the_forward_model(a: float, b: float, c: float, r: float) -> None:
    f_min, v = 0.5, 0.04
    lo = r - settle_band_N(r)
    # The depths where the forward model reaches the band's edge and the contact force (brentq's
    # xtol 1e-15 m; a relative 1e-9 on t_lb is far looser than that).
    x_band = brentq(lambda x: f_e(x, a, b, c) - lo, 0.0, 0.2, xtol=1e-15)
    x_contact = brentq(lambda x: f_e(x, a, b, c) - f_min, 0.0, 0.2, xtol=1e-15)
    assert press_lower_bound_s(a, b, c, r, f_min, v) == pytest.approx((x_band - x_contact) / v, rel=1e-9)


def test_zero_when_contact_is_already_in_band() -> None:
    # r = 1 N: band 0.5 N, r − band = 0.5 N ≤ f_min = 0.5 N.
    assert press_lower_bound_s(1.0, -165.0, -1.0, 1.0, 0.5, 0.05) == 0.0


def test_nan_when_a_softening_law_never_reaches_the_band() -> None:
    # f_e(x) = 8 − 8·exp(−100·x) saturates at 8 N: r = 10 N needs 9.5 N.
    assert math.isnan(press_lower_bound_s(-8.0, 100.0, 8.0, 10.0, 0.5, 0.05))
    # ... and one it does reach: x_e(f) = −ln((8 − f)/8)/100.
    t = press_lower_bound_s(-8.0, 100.0, 8.0, 5.0, 0.5, 0.05)
    assert t == pytest.approx((math.log(8.0 / 3.5) - math.log(8.0 / 7.5)) / 100.0 / 0.05, rel=1e-12)


def test_depth_is_clipped_at_the_surface() -> None:
    # f_e(0) = a + c = 1 N: 0.5 N is there at the first touch (depth 0, not the negative −ln(1.5)/165).
    assert elastic_depth_m(0.5, 1.0, -165.0, 0.0) == 0.0
    x = elastic_depth_m(5.0, 1.0, -165.0, 0.0)
    assert f_e(x, 1.0, -165.0, 0.0) == pytest.approx(5.0, rel=1e-12)


def test_faster_arm_halves_the_bound() -> None:
    t1 = press_lower_bound_s(1.0, -165.0, -1.0, 15.0, 0.5, 0.025)
    t2 = press_lower_bound_s(1.0, -165.0, -1.0, 15.0, 0.5, 0.05)
    assert t1 == pytest.approx(2 * t2, rel=1e-12) and np.isfinite(t2)


@pytest.mark.parametrize(("a", "b", "v"), [(1.0, 165.0, 0.05), (1.0, -165.0, 0.0)])
def test_refuses_a_falling_law_or_no_speed(a: float, b: float, v: float) -> None:
    with pytest.raises(ValueError):
        press_lower_bound_s(a, b, -1.0, 10.0, 0.5, v)
