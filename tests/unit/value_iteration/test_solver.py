"""value_iteration.solver: known answers (exact and Euler transitions), the policies on the
paper grid, the latency-aware policies and bad input.

Every tolerance is written next to the assertion with the reason for its size.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from adaptforce.config import load_scenario
from adaptforce.errors import InputError
from adaptforce.tissue import TissueModel, ZoneModel
from adaptforce.value_iteration.config import SolveConfig
from adaptforce.value_iteration.iteration import STOP_POLICY_STABLE
from adaptforce.value_iteration.policy_set import load_policies
from adaptforce.value_iteration.solver import solve_policies, value_iteration, value_iteration_reference

from .helpers import DORSAL, UPPER, VOLAR, ZONES, _config

SOLVERS = [value_iteration, value_iteration_reference]


# --------------------------------------------------------------------------------------
# Known answers
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("n_inputs", [3, 201])
def test_minimum_time_single_integrator(solver, n_inputs: int) -> None:
    """Drake's dynamic_programming_test.cc: ẋ = u, cost 1 away from 0, dt = 1 → J(x) = |x|."""
    x = np.arange(-4.0, 5.0)
    u = np.linspace(-1.0, 1.0, n_inputs)  # {-1, 0, 1}, or 201 inputs (exercises the band bounds)
    state_cost = np.where(np.abs(x) > 0.1, 1.0, 0.0)
    res = solver(x, u, state_cost, np.zeros_like(u), lambda xx, uu: xx + uu * 1.0)
    assert res.converged and res.stop_reason == STOP_POLICY_STABLE
    # Integer costs on integer nodes: exact up to floating point summation.
    np.testing.assert_allclose(res.cost_to_go, np.abs(x), atol=1e-12)
    np.testing.assert_array_equal(res.policy, -np.sign(x))


@pytest.mark.parametrize("solver", SOLVERS)
def test_discrete_lqr_on_a_linear_force_model(solver) -> None:
    """Linear tissue f = k·x, the probe velocity u as input: exactly a discrete LQR problem.

    x⁺ = x + u·dt, stage cost dt·(a_e·(f_r − f(x))² + b_u·u²) = dt·a_e·k²·(x − x*)² + dt·b_u·u².
    """
    dt, k, a_e, b_u = 0.03, 10.0, 1.0, 1.0
    x_star = 0.0  # f_r = k·x*; a grid node, so the equilibrium costs nothing (no drift)
    x = np.linspace(-1.0, 1.0, 401)
    u = np.linspace(-20.0, 20.0, 801)
    Q, R, B = dt * a_e * k**2, dt * b_u, dt
    # Scalar discrete Riccati equation P = Q + P − P²B²/(R + B²P), positive root.
    P = (Q * B**2 + math.sqrt(Q**2 * B**4 + 4 * B**2 * Q * R)) / (2 * B**2)
    K = B * P / (R + B**2 * P)
    res = solver(x, u, Q * (x - x_star) ** 2, R * u**2, lambda xx, uu: xx + uu * dt)
    assert res.converged
    J_lqr = P * (x - x_star) ** 2
    h, du = x[1] - x[0], u[1] - u[0]
    # Per step the grid adds at most P·h²/4 (linear interpolation of the convex quadratic J) plus
    # (R + B²P)·(Δu/2)² (the optimal input rounded to the input grid). The closed loop contracts
    # by |1 − K·dt| ≈ 0.74 per step, so from |x| ≤ 1 the state is within a cell of x* after
    # ln(h)/ln(0.74) ≈ 18 steps; allow 30 steps of excess. Both effects can only add cost.
    eps = P * h**2 / 4 + (R + B**2 * P) * du**2 / 4
    assert 1 - K * dt == pytest.approx(0.742, abs=1e-3)
    assert np.all(res.cost_to_go >= J_lqr - 1e-12)
    assert np.all(res.cost_to_go <= J_lqr + 30 * eps)
    # Q(x, ·) is a parabola of curvature R + B²P; a cost error ≤ 30·eps moves its minimum by at
    # most sqrt(2·30·eps/(R + B²P)), plus half an input step of rounding.
    shift = math.sqrt(2 * 30 * eps / (R + B**2 * P)) + du / 2
    assert np.all(np.abs(res.policy - (-K * (x - x_star))) <= shift)


def test_ties_go_to_the_smallest_input() -> None:
    x = np.linspace(0.0, 1.0, 11)
    u = np.linspace(-1.0, 1.0, 41)
    for solver in SOLVERS:
        # Every input gives the same Q (no motion; discounted, since every node keeps its cost).
        res = solver(x, u, x**2, np.zeros_like(u), lambda xx, uu: xx + 0.0 * uu, discount=0.5)
        assert res.converged
        np.testing.assert_array_equal(res.policy, np.full(x.size, -1.0))
        # ±u tie (same cost, same next state): the negative one wins.
        res = solver(x, u, x**2, np.abs(u) * 0.01, lambda xx, uu: xx - np.abs(uu) * 0.1)
        assert np.all(res.policy <= 0.0)


# --------------------------------------------------------------------------------------
# Known answers with the Euler transition
# --------------------------------------------------------------------------------------


def linear_tissue(k_N_m: float) -> TissueModel:
    """f(x) = (k/ε)·(exp(ε·x) − 1) with ε = 1e-3 1/m: linear to 1e-5 relative over 20 mm."""
    eps = 1e-3
    return TissueModel(k_N_m / eps, -eps, -k_N_m / eps)


def _linear_problem(gain_weight: float) -> tuple[SolveConfig, TissueModel, float, float]:
    k, h = 1000.0, 0.1
    model = linear_tissue(k)
    x = np.linspace(0.0, 0.02, 201)
    r = float(model.force(x[100]))  # the equilibrium is a grid node (10 mm, ≈ 10 N)
    cfg = _config(grid={"x_points": 201, "kp_max": 0.02, "kp_points": 401},
                  cost={"gain_weight": gain_weight},
                  solver={"transition": "euler", "time_step_s": h, "references_N": [r]})
    return cfg, model, k, h


@pytest.mark.parametrize("method", ["fast", "reference"])
def test_linear_force_without_gain_cost_is_deadbeat(method: str) -> None:
    """x⁺ = x + h·Kp·k·(x* − x): Kp = 1/(k·h) lands on x* from every depth in one step.

    (The discrete LQR of x⁺ = x + h·u with a vanishing input weight has the same answer,
    u = −(x − x*)/h, i.e. Kp = 1/(k·h).)
    """
    cfg, model, k, h = _linear_problem(gain_weight=0.0)
    ps = solve_policies([ZoneModel("linear", model)], cfg, method=method)
    assert ps.converged.all()
    kp = ps.kp[0, 0]
    x = ps.x_m
    dkp = ps.kp_grid[1] - ps.kp_grid[0]
    away = np.abs(x - x[100]) > 1e-12  # at x* the error is 0 and every gain ties (→ Kp = 0)
    # The best candidate lands nearest x*: within one gain step of 1/(k·h) = 0.01 (a 0.5 % grid).
    np.testing.assert_array_less(np.abs(kp[away] - 1.0 / (k * h)), dkp + 1e-12)
    assert kp[100] == 0.0


def test_linear_force_with_gain_cost_stays_at_or_below_deadbeat() -> None:
    # With b_u = 40 the gain costs h·b_u·Kp² = 4e-4 N²·s per step at Kp = 0.01: a larger gain
    # (overshoot) costs more and leaves an error, so no policy exceeds deadbeat by more than one
    # gain step; far from x* (|e| ≥ 1 N, error cost ≥ 0.1 per step) it is deadbeat to within
    # two steps (the optimal undershoot δ ≈ b_u·Kp²/e² ≤ 0.4 % is below one 0.5 % step).
    cfg, model, k, h = _linear_problem(gain_weight=40.0)
    ps = solve_policies([ZoneModel("linear", model)], cfg)
    kp, x = ps.kp[0, 0], ps.x_m
    dkp = ps.kp_grid[1] - ps.kp_grid[0]
    e = np.abs(ps.references_N[0] - model.force(x))
    assert np.all(kp <= 1.0 / (k * h) + dkp + 1e-12)
    far = e >= 1.0
    np.testing.assert_array_less(np.abs(kp[far] - 1.0 / (k * h)), 2 * dkp + 1e-12)


def test_exponential_tissue_policy_is_the_secant_deadbeat_gain() -> None:
    # Nonlinear closed form: the Euler step lands on x* iff Kp = (x* − x)/(h·e(x)) = 1/(h·s_sec).
    h = 0.12
    cfg = _config(grid={"x_points": 201, "kp_max": 0.05, "kp_points": 1000},
                  solver={"transition": "euler", "time_step_s": h, "references_N": [10.0]})
    ps = solve_policies([ZoneModel("volar", VOLAR)], cfg)
    x, kp = ps.x_m, ps.kp[0, 0]
    xs = float(VOLAR.depth_at_force(10.0))
    e = 10.0 - VOLAR.force(x)
    with np.errstate(divide="ignore", invalid="ignore"):
        deadbeat = (xs - x) / (h * e)
    dkp = ps.kp_grid[1] - ps.kp_grid[0]
    dx = x[1] - x[0]
    ok = (np.abs(e) >= 1.0) & (deadbeat < ps.kp_grid[-1])
    # Landing anywhere in the grid cell around x* changes Kp by dx/(h·|e|); plus one gain step
    # of rounding and a small undershoot for the gain cost (≤ 1 % here, as in the linear case).
    tol = dx / (h * np.abs(e[ok])) + dkp + 0.01 * deadbeat[ok]
    np.testing.assert_array_less(np.abs(kp[ok] - deadbeat[ok]), tol)


# --------------------------------------------------------------------------------------
# Policies on the paper grid
# --------------------------------------------------------------------------------------


def test_paper_grid_policy_shape(paper_policies) -> None:
    ps = paper_policies
    assert ps.converged.all() and ps.reachable.all()
    assert set(ps.stop_reason.ravel()) == {STOP_POLICY_STABLE}
    assert np.all(ps.kp >= 0.0)
    for z, model in enumerate(ps.models):
        for r, ref in enumerate(ps.references_N):
            node = int(np.argmin(np.abs(model.force(ps.x_m) - ref)))  # nearest the equilibrium
            assert ps.kp[z, r, node] == 0.0
            assert np.all(ps.kp[z, r, :node] > 0.0)  # below it the policy presses on
        # Fig. 7: the smaller the reference, the higher Kp starts at small depth.
        assert np.all(np.diff(ps.kp[z, :, 0]) < 0.0)
        assert np.all(np.diff(ps.kp[z, :, :50].mean(axis=1)) < 0.0)
    # With discount 1 the cost-to-go is relative to its minimum, which is at the equilibrium node.
    assert np.allclose(ps.cost_to_go.min(axis=-1), 0.0)


# --------------------------------------------------------------------------------------
# Latency-aware policies
# --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def latency_policies():
    cfg = SolveConfig.latency_aware(load_scenario(), base=_config(
        grid={"x_points": 201, "x_max_m": 0.022}, solver={"references_N": [5.0, 10.0, 15.0, 20.0]}))
    zones = [ZoneModel("forearm_volar", VOLAR), ZoneModel("forearm_dorsal", DORSAL), ZoneModel("upper_arm", UPPER)]
    return cfg, solve_policies(zones, cfg)


def test_latency_aware_policies_respect_the_latency(latency_policies) -> None:
    """Kp·s·h ≤ 1: with s the secant stiffness to the equilibrium (no step lands past x*), and
    with the local stiffness below x*, where the local stiffness is the smaller (convex tissue)."""
    cfg, ps = latency_policies
    h = cfg.solver.time_step_s
    assert ps.converged.all() and ps.reachable.all()
    x = ps.x_m
    dkp = ps.kp_grid[1] - ps.kp_grid[0]
    dx = x[1] - x[0]
    for z, model in enumerate(ps.models):
        s = model.stiffness(x)
        for k, r in enumerate(ps.references_N):
            kp = ps.kp[z, k]
            xs = float(model.depth_at_force(r))
            e = r - model.force(x)
            away = np.abs(x - xs) > dx  # the nodes next to x* can land anywhere within the cell
            s_sec = e[away] / (xs - x[away])
            # Allowance: one gain step, and landing up to one depth cell past x*.
            tol = dkp * s_sec * h + dx / np.abs(xs - x[away])
            assert np.all(kp[away] * s_sec * h <= 1.0 + tol), (ps.zones[z], r)
            below = away & (x < xs)
            assert np.all(kp[below] * s[below] * h <= 1.0 + dkp * s[below] * h + dx / (xs - x[below]))


def test_latency_aware_settings_are_recorded(latency_policies, tmp_path) -> None:
    _, ps = latency_policies
    back = load_policies(ps.save(tmp_path / "policies.npz"))
    assert back.settings["solver"]["transition"] == "euler"
    assert "Euler" in back.settings["method"]["next_state"]


# --------------------------------------------------------------------------------------
# Bad input
# --------------------------------------------------------------------------------------


def test_bad_zone_models_are_input_errors() -> None:
    with pytest.raises(InputError, match="no zone models"):
        solve_policies([], SolveConfig())
    with pytest.raises(InputError, match="duplicate"):
        solve_policies([ZONES[0], ZONES[0]], SolveConfig())
    with pytest.raises(InputError, match="increase with depth"):
        solve_policies([ZoneModel("flat", TissueModel(1.0, 100.0, 0.0))], SolveConfig())
