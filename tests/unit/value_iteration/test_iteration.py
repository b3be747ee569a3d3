"""value_iteration.iteration: the stop rule (convergence although J drifts, the iteration cap)."""

from __future__ import annotations

import numpy as np

from adaptforce.value_iteration.iteration import STOP_MAX_ITERATIONS, STOP_POLICY_STABLE
from adaptforce.value_iteration.solver import solve_policies

from .helpers import VOLAR, ZONES, _config


def test_discount_one_stops_on_convergence_although_j_drifts() -> None:
    """On a coarse grid the drift per sweep exceeds the tolerance: a max-change rule never stops."""
    cfg = _config(grid={"x_points": 21, "kp_points": 60}, solver={"references_N": [10.0]})
    ps = solve_policies(ZONES[:1], cfg)
    x, ref, dt = ps.x_m, 10.0, cfg.solver.time_step_s
    node = int(np.argmin(np.abs(VOLAR.force(x) - ref)))
    drift = dt * (ref - float(VOLAR.force(x[node]))) ** 2  # paid every sweep at the node (Kp = 0)
    assert drift > 100 * cfg.solver.tolerance
    assert ps.kp[0, 0, node] == 0.0
    assert ps.converged[0, 0] and ps.stop_reason[0, 0] == STOP_POLICY_STABLE
    assert ps.bellman_residual[0, 0] <= cfg.solver.tolerance


def test_iteration_cap_is_respected_and_reported() -> None:
    cfg = _config(grid={"x_points": 101, "kp_points": 100}, solver={"references_N": [10.0], "max_iterations": 3})
    for method in ("fast", "reference"):
        ps = solve_policies(ZONES[:1], cfg, method=method)
        assert ps.iterations[0, 0] == 3
        assert not ps.converged[0, 0] and ps.stop_reason[0, 0] == STOP_MAX_ITERATIONS
