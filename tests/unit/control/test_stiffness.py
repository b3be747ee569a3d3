"""Stiffness detectors: convergence on known tissue, holding through dx = 0, finiteness under noise."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from adaptforce.control.stiffness import (
    ExponentialStiffness,
    FilteredStiffness,
    RawStiffness,
    RLSStiffness,
    StiffnessLimits,
    make_detector,
)
from adaptforce.tissue import TissueModel

LIMITS = StiffnessLimits(min_N_m=50.0, max_N_m=50_000.0, initial_N_m=1_000.0)
# forearm-like exponential tissue: s = 200·(f + 1.5) N/m, 300 N/m at contact, 4.3 N/mm at 20 N.
TISSUE = TissueModel(a=1.5, b=-200.0, c=-1.5)
STEP_M = 1e-4  # 10 mm/s at 100 Hz


def press(detector, model: TissueModel, steps: int, step_m: float = STEP_M, x0: float = 0.0):
    """Feed a noise-free constant-speed press; return (depths, estimates)."""
    xs, est = [], []
    x = x0
    for _ in range(steps):
        x += step_m
        xs.append(x)
        est.append(detector.update(x, float(model.force(x))))
    return np.array(xs), np.array(est)


def all_detectors() -> dict[str, object]:
    return {
        "raw": RawStiffness(LIMITS),
        "filtered": FilteredStiffness(LIMITS),
        "rls": RLSStiffness(LIMITS),
        "exponential": ExponentialStiffness(LIMITS, offset_N=1.5),
    }


def test_raw_is_the_papers_formula():
    d = RawStiffness(LIMITS)
    d.update(0.001, 2.0)
    # (f_c − f_l) / dx_l, exactly.
    assert d.update(0.0012, 2.5) == pytest.approx((2.5 - 2.0) / 0.0002, rel=1e-12)


@pytest.mark.parametrize("kind", ["raw", "filtered", "rls", "exponential"])
def test_exact_on_a_linear_spring(kind):
    # On f = k·x every ratio is exactly k, so every detector must converge to k. The
    # exponential detector models s = β(f + f₀): a linear spring is its limit f₀ → ∞, so it
    # gets a large offset here. RLS and the exponential detector start from a prior worth
    # about one step and forget it with the depth travelled: after 20 mm, e^(−20/0.5) of it
    # is left for RLS (nothing) and e^(−20/2) ≈ 5e-5 for the exponential detector, which
    # then errs by ≈ 5e-5·(1 − 1000/2500) ≈ 2e-6 of the prior's offset. Tolerance 1e-5.
    k = 2500.0
    d = make_detector(kind, LIMITS, offset_N=1e9) if kind == "exponential" else make_detector(kind, LIMITS)
    x = 0.0
    for _ in range(200):
        x += STEP_M
        s = d.update(x, k * x)
    assert s == pytest.approx(k, rel=1e-5)


def test_exponential_detector_is_exact_on_exponential_tissue():
    # df = β·(f_mid + f₀)·dx holds to second order in dx for f = a·e^{βx} − f₀: with
    # β·dx = 0.02 the relative error of one pair is about (β·dx)²/12 ≈ 3e-5; allow 1e-3.
    d = ExponentialStiffness(LIMITS, offset_N=1.5, memory_m=2e-3)
    xs, est = press(d, TISSUE, 120)
    truth = TISSUE.stiffness(xs)
    assert d.beta_per_m == pytest.approx(200.0, rel=1e-3)
    assert est[-1] == pytest.approx(truth[-1], rel=1e-3)


@pytest.mark.parametrize("kind", ["filtered", "rls"])
def test_direct_detectors_converge_on_exponential_tissue(kind):
    # A direct estimate of a stiffness that grows along the press lags it: the memory spans
    # a few 0.1 mm steps, over which s grows by e^{200·x}: ~2 % per step. The filtered one
    # averages ratios over ≥ 2 steps (min step 50 µm → 1 step here) with α = 0.2 (mean lag
    # ≈ 4 steps → ≈ 8 %); RLS forgets over 0.5 mm (5 steps → ≈ 10 %). Both must be within
    # 15 % once the transient from the prior is gone, and lag (never lead) the truth.
    d = make_detector(kind, LIMITS)
    xs, est = press(d, TISSUE, 150)
    truth = TISSUE.stiffness(xs)
    tail = slice(50, None)
    rel = (est[tail] - truth[tail]) / truth[tail]
    assert np.all(np.abs(rel) < 0.15), rel.min()
    assert np.all(rel < 0.0)


@pytest.mark.parametrize("kind", ["raw", "filtered", "rls"])
def test_holds_through_zero_displacement(kind):
    d = make_detector(kind, LIMITS)
    x = 0.0
    for _ in range(60):
        x += STEP_M
        d.update(x, 3000.0 * x)
    held = d.value
    # The probe stands still while the force drifts (relaxation) and is noisy: no division
    # by dx = 0, and the estimate does not move at all (RLS: a zero regressor carries no
    # information; filtered/raw: no ratio is taken).
    rng = np.random.default_rng(1)
    for i in range(200):
        s = d.update(x, 3000.0 * x - 0.01 * i + rng.normal(0.0, 0.1))
        assert s == held


def test_exponential_detector_holds_its_slope_through_zero_displacement():
    d = ExponentialStiffness(LIMITS, offset_N=1.5)
    xs, _ = press(d, TISSUE, 80)
    beta = d.beta_per_m
    for i in range(100):
        d.update(xs[-1], float(TISSUE.force(xs[-1])) - 0.01 * i)
    # β is held; the stiffness it reports follows the (relaxing) force, s = β·(f + f₀).
    assert d.beta_per_m == beta
    assert d.value == pytest.approx(beta * (float(TISSUE.force(xs[-1])) - 0.99 + 1.5), rel=1e-12)


def test_filtered_accumulates_short_steps():
    # Steps of 10 µm are below the 50 µm threshold: the ratio is taken over the accumulated
    # displacement, so a slow press still converges (exactly, on a linear spring).
    d = FilteredStiffness(LIMITS, min_step_m=5e-5)
    x = 0.0
    for _ in range(400):
        x += 1e-5
        d.update(x, 1800.0 * x)
    assert d.value == pytest.approx(1800.0, rel=1e-9)


def test_delay_alignment_pairs_force_with_the_right_position():
    # A varying-speed press on a linear spring whose force arrives one period late: with
    # delay_steps=1 the ratio is exact; without alignment it is not.
    k = 2000.0
    speeds = [1e-4, 3e-4, 0.5e-4, 2e-4] * 30
    aligned, naive = RawStiffness(LIMITS, delay_steps=1), RawStiffness(LIMITS)
    x, f_delayed = 0.0, 0.0
    for v in speeds:
        x += v
        aligned.update(x, f_delayed)
        naive.update(x, f_delayed)
        f_delayed = k * x  # the reading of the next period is this period's force
    assert aligned.value == pytest.approx(k, rel=1e-9)
    assert abs(naive.value - k) / k > 0.2


def test_learn_false_breaks_the_chain():
    # Skipped samples must not turn into one long step paired with an old force.
    d = RawStiffness(LIMITS)
    d.update(0.0, 0.0)
    d.update(1e-4, 0.2)  # 2000 N/m
    d.update(5e-4, 99.0, learn=False)  # skipped (for example: below the force gate)
    d.update(6e-4, 1.4)  # first sample of a new chain: no ratio yet
    assert d.value == pytest.approx(2000.0)
    d.update(7e-4, 1.7)
    assert d.value == pytest.approx(3000.0)


@pytest.mark.parametrize("kind", ["raw", "filtered", "rls", "exponential"])
def test_non_finite_samples_are_ignored(kind):
    d = make_detector(kind, LIMITS)
    x = 0.0
    for _ in range(30):
        x += STEP_M
        d.update(x, 2000.0 * x)
    before = d.value
    # Same force as the last sample (the exponential detector reports s at the current force).
    assert d.update(math.nan, 2000.0 * x) == before
    assert d.update(x, math.inf) == before
    assert d.update(x, math.nan) == before


@pytest.mark.parametrize("kind", ["raw", "filtered", "rls", "exponential"])
@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), noise=st.floats(0.0, 2.0), scale=st.sampled_from([0.0, 1e-9, 1e-6, 1e-4, 1e-3]))
def test_finite_and_in_range_under_noise(kind, seed, noise, scale):
    # Random steps (including exactly 0 and sub-nanometre ones), noisy forces: the estimate
    # and its upper bound stay finite and inside the physical range.
    rng = np.random.default_rng(seed)
    d = make_detector(kind, LIMITS)
    x = 0.0
    for _ in range(100):
        x += scale * rng.standard_normal()
        f = max(0.0, float(TISSUE.force(max(x, 0.0)))) + noise * rng.standard_normal()
        s = d.update(x, f)
        up = d.upper(2.0)
        assert math.isfinite(s) and LIMITS.min_N_m <= s <= LIMITS.max_N_m
        assert math.isfinite(up) and s <= up <= LIMITS.max_N_m


def test_upper_bound_shrinks_with_evidence():
    # The confidence bound starts wide (prior) and narrows as informative steps arrive.
    d = RLSStiffness(LIMITS, noise_std_N=0.1)
    wide = d.upper(1.0) - d.value
    rng = np.random.default_rng(0)
    x = 0.0
    for _ in range(50):
        x += STEP_M
        d.update(x, 2000.0 * x + rng.normal(0.0, 0.1))
    assert d.upper(1.0) - d.value < 0.5 * wide


def test_reset_returns_to_the_prior():
    d = FilteredStiffness(LIMITS)
    press(d, TISSUE, 40)
    d.reset()
    assert d.value == LIMITS.initial_N_m
    d.reset(2500.0)
    assert d.value == 2500.0


def test_invalid_settings_are_refused():
    with pytest.raises(ValueError):
        StiffnessLimits(min_N_m=100.0, max_N_m=10.0)
    with pytest.raises(ValueError):
        StiffnessLimits(min_N_m=0.0, initial_N_m=100.0)  # gains ∝ 1/s: zero would divide by zero
    with pytest.raises(ValueError):
        ExponentialStiffness(LIMITS, offset_N=0.0)  # s = β·(f + f₀) would be 0 at f = 0
    with pytest.raises(ValueError):
        FilteredStiffness(LIMITS, alpha=0.0)
    with pytest.raises(ValueError):
        RLSStiffness(LIMITS, memory_m=0.0)
    with pytest.raises(ValueError):
        make_detector("bogus", LIMITS)  # type: ignore[arg-type]
