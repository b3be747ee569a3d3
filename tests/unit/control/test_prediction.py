"""The delay state (control.prediction): the in-flight depth against the simulator it models."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from adaptforce.config import RobotConfig, SensorConfig, ZoneConfig, load_scenario
from adaptforce.control.prediction import MotionPredictor, predicted_force_N
from adaptforce.robots.sim import SimulatedArm


def _zone() -> ZoneConfig:
    # Any zone: the probe starts 0.2 m above it and never reaches it (free-space motion).
    return load_scenario(None).zones[0]


@pytest.mark.parametrize(("n_c", "n_s", "tau"), [(0, 0, 0.0), (1, 1, 0.02), (2, 3, 0.04), (3, 0, 0.01)])
def test_pending_depth_is_exact_on_the_simulated_arm(n_c: int, n_s: int, tau: float) -> None:
    """pending_m at period k = (where the commands sent so far leave the probe) − (where it was when
    the force now read was taken). The simulator's lag is exact over a period for a held target,
    so without the speed limit the model matches it to round-off."""
    robot = RobotConfig(period_s=0.01, command_delay_steps=n_c, tracking_time_constant_s=tau, start_height_m=0.2)
    arm = SimulatedArm(_zone(), robot, SensorConfig(noise_std_N=0.0, delay_steps=n_s), seed=0)
    pred = MotionPredictor(0.01, n_c, n_s, tau)
    rng = np.random.default_rng(3)
    positions = []
    for _k in range(60):
        x = arm.read().position_m
        positions.append(x)
        pending = pred.observe(x)
        # Where the probe ends up with no further command: run a copy of the arm to rest.
        rest = copy.deepcopy(arm)
        for _ in range(200):
            rest.command_velocity(0.0)
            rest.wait()
        x_then = positions[max(0, len(positions) - 1 - n_s)]
        assert pending == pytest.approx(rest.read().position_m - x_then, abs=1e-12)
        v = float(rng.uniform(-0.02, 0.02))  # well inside the 0.05 m/s limit
        pred.command(v)
        arm.command_velocity(v)
        arm.wait()


def test_nothing_in_flight_after_reset_and_at_rest() -> None:
    pred = MotionPredictor(0.01, 2, 1, 0.02)
    for _ in range(3):
        pred.observe(0.0)
        pred.command(0.01)
    assert pred.observe(0.0) > 0
    pred.reset()
    assert pred.observe(0.0) == 0.0
    pred.command(0.0)
    assert pred.observe(0.0) == 0.0


def test_a_non_finite_command_is_not_taken_into_the_model() -> None:
    pred = MotionPredictor(0.01, 1, 0, 0.0)
    pred.observe(0.0)
    pred.command(math.nan)
    assert pred.observe(0.0) == 0.0


@pytest.mark.parametrize("bad", [dict(period_s=0.0), dict(command_delay_steps=-1), dict(tracking_time_constant_s=-1.0)])
def test_bad_parameters_are_refused(bad: dict) -> None:
    args = dict(period_s=0.01, command_delay_steps=1, sensor_delay_steps=1, tracking_time_constant_s=0.02)
    args.update(bad)
    with pytest.raises(ValueError):
        MotionPredictor(**args)


@pytest.mark.parametrize(("f", "pending"), [(5.0, 2e-3), (0.5, 8e-3), (15.0, -1e-3), (10.0, 0.0)])
def test_predicted_force_is_exact_on_exponential_tissue(f: float, pending: float) -> None:
    """f(x) = f₀·(exp(β·x) − 1): from a point at force f, a depth `pending` deeper the force is
    (f + f₀)·exp(β·pending) − f₀. With the true ŝ = β·(f + f₀) the prediction is that closed form;
    the tangent line under-predicts it whenever the probe is still going in."""
    beta, f0 = 165.0, 1.0
    s = beta * (f + f0)
    exact = (f + f0) * math.exp(beta * pending) - f0
    assert predicted_force_N(f, s, pending, f0) == pytest.approx(exact, rel=1e-12)
    if pending > 0:
        assert predicted_force_N(f, s, pending, f0) > f + s * pending


def test_predicted_force_tends_to_the_tangent_line_for_linear_tissue() -> None:
    # f₀ ≫ f: the law s = β·(f + f₀) is a constant stiffness.
    assert predicted_force_N(5.0, 2000.0, 1e-3, 1e6) == pytest.approx(5.0 + 2.0, rel=1e-5)
    assert math.isfinite(predicted_force_N(5.0, 1e9, 1.0, 1.0))  # a wild estimate stays finite
