"""value_iteration.flow: the exact flow against tight numerical integration, the Euler step,
and both as grid positions.

Every tolerance is written next to the assertion with the reason for its size.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from adaptforce.tissue import TissueModel
from adaptforce.value_iteration.flow import _EulerFlow, _TissueFlow, euler_next_state, exact_next_state

from .helpers import DORSAL, VOLAR

# --------------------------------------------------------------------------------------
# The exact flow
# --------------------------------------------------------------------------------------


# (model, reference): reachable stiffening tissue, a reference beyond any depth of a saturating
# model (the state runs away), the same with z = b·g·Kp·dt up to 90 (the overflow-safe branch),
# f_r = c exactly (the g → 0 limit), and a saturating model with a reachable reference.
FLOW_CASES = [
    (VOLAR, 10.0),
    (DORSAL, 24.0),
    (TissueModel(-30.0, 60.0, 30.0), 20.0),
    (TissueModel(-30.0, 60.0, 30.0), 35.0),
    (TissueModel(-30.0, 600.0, 30.0), 35.0),
    (TissueModel(1.0, -165.0, -1.0), -1.0),
]


@pytest.mark.parametrize(("model", "ref"), FLOW_CASES)
def test_exact_flow_matches_tight_numerical_integration(model: TissueModel, ref: float) -> None:
    dt = 0.03
    for x0 in (0.0, 0.004, 0.013, 0.02):
        for kp in (0.0, 1e-3, 0.07, 1.0):
            sol = solve_ivp(lambda _t, x, kp=kp: kp * (ref - model.force(x)), (0.0, dt), [x0],
                            method="DOP853", rtol=1e-13, atol=1e-16)
            x_ivp = sol.y[0, -1]
            x_cf = float(exact_next_state(model, ref, x0, kp, dt))
            # DOP853 at rtol 1e-13 is good to ~1e-14 m on these O(1e-2 m) states; the closed form
            # is exact up to rounding. 1e-11 m (5e-7 of a paper grid step) leaves room for both.
            assert abs(x_cf - x_ivp) <= 1e-11 + 1e-11 * abs(x_ivp), (x0, kp, x_cf, x_ivp)


def test_solver_table_uses_the_same_flow() -> None:
    """The batched next-state positions of the solver equal exact_next_state."""
    x = np.linspace(0.0, 0.02, 201)
    kp = np.linspace(0.0, 1.0, 50)
    models = [m for m, _ in FLOW_CASES]
    refs = [r for _, r in FLOW_CASES]
    flow = _TissueFlow(models, refs, x, kp, 0.03)
    h = x[1] - x[0]
    for p, (m, r) in enumerate(FLOW_CASES):
        s = flow.frac(p, np.arange(x.size)[:, None], np.arange(kp.size)[None, :])
        direct = exact_next_state(m, r, x[:, None], kp[None, :], 0.03)
        # Same formula evaluated in grid steps: agreement to rounding (1e-9 of a step).
        assert np.allclose(x[0] + s * h, direct, rtol=1e-12, atol=1e-9 * h)


def test_flow_approaches_but_never_crosses_the_equilibrium() -> None:
    ref = 10.0
    x_eq = float(VOLAR.depth_at_force(ref))
    kp = np.linspace(0.0, 1.0, 1001)
    below = exact_next_state(VOLAR, ref, x_eq - 0.004, kp, 0.03)
    above = exact_next_state(VOLAR, ref, x_eq + 0.004, kp, 0.03)
    # Monotone in Kp and on its own side, up to rounding: a few ulps of x (one ulp ≈ 1.7e-18 m).
    ulps = 8 * np.spacing(x_eq)
    assert np.all(np.diff(below) >= -ulps) and np.all(below <= x_eq + ulps)
    assert np.all(np.diff(above) <= ulps) and np.all(above >= x_eq - ulps)
    # At Kp = 1 the error decays by exp(−Kp·stiffness·dt) ≈ e^−100: the state is at x* to rounding.
    assert abs(below[-1] - x_eq) < 1e-15 and abs(above[-1] - x_eq) < 1e-15
    assert float(exact_next_state(VOLAR, ref, x_eq, 0.5, 0.03)) == pytest.approx(x_eq, abs=1e-17)


# --------------------------------------------------------------------------------------
# The Euler (sampled-data) transition
# --------------------------------------------------------------------------------------


def test_euler_next_state_is_one_explicit_step() -> None:
    x = np.linspace(0.0, 0.02, 7)
    kp = np.array([0.0, 0.001, 0.01])[:, None]
    got = euler_next_state(VOLAR, 10.0, x, kp, 0.05)
    np.testing.assert_allclose(got, x + 0.05 * kp * (10.0 - VOLAR.force(x)), rtol=0, atol=1e-15)
    assert got.shape == (3, 7)
    np.testing.assert_array_equal(got[0], x)  # Kp = 0: no motion


def test_euler_flow_positions_are_the_euler_step_in_grid_units() -> None:
    x = np.linspace(0.0, 0.02, 101)
    kp = np.linspace(0.0, 0.05, 51)
    refs = [5.0, 20.0]
    flow = _EulerFlow([VOLAR, DORSAL], refs, x, kp, 0.1)
    h = x[1] - x[0]
    for p, (model, r) in enumerate(zip([VOLAR, DORSAL], refs, strict=True)):
        i, j = np.meshgrid(np.arange(x.size), np.arange(kp.size), indexing="ij")
        frac = flow.frac(np.full_like(i, p), i, j)
        expected = (euler_next_state(model, r, x[i], kp[j], 0.1) - x[0]) / h
        # Same arithmetic up to the order of operations: rounding at ~1e-16 relative of ~1e3 steps.
        np.testing.assert_allclose(frac, expected, rtol=1e-12, atol=1e-9)
