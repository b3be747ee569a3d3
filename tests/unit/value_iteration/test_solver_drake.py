"""Cross-check against Drake's FittedValueIteration (systems/controllers/dynamic_programming.cc).

Drake tabulates the next states by simulating every (state, input) pair for one time step. At its
default integrator accuracy (RK3, 1e-4) those next states are off by up to a few grid steps; at
1e-8 they agree with our closed-form flow, and the policies must then agree.

Why a discount below 1: with discount 1 the node nearest the equilibrium pays a positive cost
every sweep, so J drifts by that cost per sweep. Drake stops when the largest change of J falls
below its tolerance, which on a reduced grid (coarse cells, larger drift) never happens; with
γ = 0.9 value iteration is a contraction, Drake's rule means convergence, and both solvers reach
the same unique fixed point.
"""

from __future__ import annotations

import numpy as np
import pytest

from adaptforce.config import from_mapping
from adaptforce.tissue import TissueModel, ZoneModel
from adaptforce.value_iteration import SolveConfig, solve_policies

try:  # a test dependency: without it this file fails to collect, and the suite fails (never skips)
    import pydrake  # noqa: F401
except ImportError as err:
    raise ImportError("pydrake not installed: pip install 'adaptforce[drake]' "
                      "(or '.[test]' for every test dependency)") from err

pytestmark = pytest.mark.drake


def drake_policy(model: TissueModel, reference_N: float, x: np.ndarray, kp: np.ndarray, *, dt: float,
                 a_e: float, b_u: float, discount: float, tol: float, accuracy: float):
    """Drake's FittedValueIteration on dx/dt = Kp·(f_r − f(x)); returns (Kp at the nodes, J)."""
    from pydrake.symbolic import Variable, exp
    from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorConfig
    from pydrake.systems.controllers import DynamicProgrammingOptions, FittedValueIteration
    from pydrake.systems.primitives import SymbolicVectorSystem

    xs, us = Variable("x"), Variable("kp")
    plant = SymbolicVectorSystem(
        state=[xs], input=[us], dynamics=[us * (reference_N - (model.a * exp(-model.b * xs) + model.c))]
    )
    simulator = Simulator(plant)
    ApplySimulatorConfig(SimulatorConfig(integration_scheme="runge_kutta3", accuracy=accuracy), simulator)
    port = plant.get_input_port()

    def cost(context) -> float:
        depth = context.get_continuous_state_vector().GetAtIndex(0)
        gain = port.Eval(context)[0]
        error = reference_N - float(model.force(depth))
        return a_e * error * error + b_u * gain * gain

    options = DynamicProgrammingOptions()
    options.discount_factor = discount
    options.convergence_tol = tol
    policy, J = FittedValueIteration(simulator, cost, [set(x)], [set(kp)], dt, options)
    context = policy.CreateDefaultContext()
    out = []
    for depth in x:
        policy.get_input_port().FixValue(context, [depth])
        out.append(policy.get_output_port().Eval(context)[0])
    return np.array(out), np.asarray(J).ravel()


@pytest.mark.parametrize(("model", "reference_N"), [(TissueModel(1.0, -165.0, -1.0), 10.0),
                                                    (TissueModel(1.5, -220.0, -1.5), 6.0)])
def test_same_policy_as_drake_at_high_integrator_accuracy(model: TissueModel, reference_N: float) -> None:
    grid = {"x_points": 61, "kp_points": 51}
    solver = {"references_N": [reference_N], "discount": 0.9, "tolerance": 1e-10}
    cfg = from_mapping(SolveConfig, {"grid": grid, "solver": solver})
    ours = solve_policies([ZoneModel("zone", model)], cfg)
    x, kp = ours.x_m, ours.kp_grid
    drake_kp, drake_J = drake_policy(model, reference_N, x, kp, dt=0.03, a_e=1.0, b_u=40.0, discount=0.9,
                                     tol=1e-10, accuracy=1e-8)
    step = kp[1] - kp[0]
    within_one_step = np.abs(drake_kp - ours.kp[0, 0]) <= step * (1 + 1e-9)
    assert within_one_step.mean() >= 0.99, np.flatnonzero(~within_one_step)
    # Drake's next states carry an integration error near its 1e-8 accuracy and its stop rule
    # leaves J within tol·γ/(1 − γ) ≈ 1e-9 of the fixed point: J agrees to 1e-6 relative.
    np.testing.assert_allclose(ours.cost_to_go[0, 0], drake_J, rtol=1e-6, atol=1e-6 * drake_J.max())
