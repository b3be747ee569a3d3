"""value_iteration.banded: the fast banded engine equals the plain full-table solver."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from adaptforce.value_iteration.reachability import UnreachableReferenceWarning
from adaptforce.value_iteration.solver import solve_policies

from .helpers import ZONES, _config

REDUCED_CASES = [
    ({"x_points": 201, "kp_points": 200}, {"references_N": [4.0, 9.0, 16.0, 24.0]}),
    ({"x_points": 151, "kp_points": 300}, {"references_N": [5.0, 20.0], "discount": 0.9, "tolerance": 1e-8}),
    ({"x_points": 201, "kp_points": 400, "kp_max": 0.2, "x_max_m": 0.015}, {"references_N": [5.0, 12.0, 20.0]}),
    ({"x_points": 101, "kp_points": 120}, {"references_N": [6.0, 18.0], "evaluation_sweeps": 0, "stable_sweeps": 4}),
]


def _assert_same_policies(a, b) -> None:
    # Both compute the same numbers in the same order; only a floating-point near-tie could
    # differ, so allow 0.1 % of nodes to differ, and never by more than one Kp step.
    step = a.kp_grid[1] - a.kp_grid[0]
    diff = np.abs(a.kp - b.kp)
    assert np.mean(diff > 0) <= 1e-3
    assert np.all(diff <= step * (1 + 1e-9))
    np.testing.assert_allclose(a.cost_to_go, b.cost_to_go, rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(a.converged, b.converged)


@pytest.mark.parametrize(("grid", "solver"), REDUCED_CASES)
def test_fast_solver_equals_full_table_solver(grid: dict, solver: dict) -> None:
    cfg = _config(grid=grid, solver=solver)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnreachableReferenceWarning)
        fast = solve_policies(ZONES, cfg)
        ref = solve_policies(ZONES, cfg, method="reference")
    _assert_same_policies(fast, ref)
    assert fast.converged.all()


def test_fast_solver_equals_full_table_solver_on_the_paper_grid() -> None:
    cfg = _config(solver={"references_N": [4.0, 14.5]})
    fast = solve_policies(ZONES[:1], cfg)
    ref = solve_policies(ZONES[:1], cfg, method="reference")
    _assert_same_policies(fast, ref)
