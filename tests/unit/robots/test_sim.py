"""The built-in simulator: protocol, determinism, and its physics against closed forms."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from adaptforce.config import (
    ForceModel,
    PronyTerm,
    RobotConfig,
    SensorConfig,
    SurfaceMotion,
    ZoneConfig,
    load_scenario,
)
from adaptforce.robots.checker import Status, check_robot
from adaptforce.robots.protocol import HasGroundTruth, Robot
from adaptforce.robots.sim import SimulatedArm, jitter_zone

ZONE = ZoneConfig(
    name="test_zone",
    force_model=ForceModel(a=1.0, b=-165.0, c=-1.0),
    relaxation=(PronyTerm(g=0.25, tau_s=0.5),),
)
QUIET = SensorConfig(noise_std_N=0.0, bias_N=0.0, delay_steps=0)


def run(arm: SimulatedArm, velocities: list[float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Command each velocity for one period; positions, readings and true forces after each wait."""
    pos, reading, true = [], [], []
    for v in velocities:
        arm.command_velocity(v)
        arm.wait()
        obs = arm.read()
        pos.append(obs.position_m)
        reading.append(obs.force_N)
        true.append(arm.ground_truth().force_N)
    return np.array(pos), np.array(reading), np.array(true)


# -- protocol ---------------------------------------------------------------------------------


@pytest.mark.parametrize("allow_motion", [False, True])
def test_every_default_zone_passes_the_protocol_checker(allow_motion: bool) -> None:
    scenario = load_scenario()
    for zone in scenario.zones:
        arm = SimulatedArm.from_scenario(scenario, zone.name, seed=3)
        assert isinstance(arm, Robot) and isinstance(arm, HasGroundTruth)
        report = check_robot(arm, allow_motion=allow_motion)
        assert report.ok, report.summary()
        expected_skips = 0 if allow_motion else 3
        assert sum(r.status is Status.SKIP for r in report.results) == expected_skips
        assert report.status_of("ground_truth") is Status.PASS


def test_command_velocity_rejects_non_finite_values() -> None:
    arm = SimulatedArm(ZONE)
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(ValueError, match="finite"):
            arm.command_velocity(bad)


# -- determinism ---------------------------------------------------------------------------------


def test_same_seed_same_world_other_seed_other_noise_and_phase() -> None:
    scenario = load_scenario()
    zone = scenario.zone("forearm_volar")
    profile = [0.004] * 300 + [0.0] * 100 + [-0.004] * 300

    def trace(seed: int) -> tuple[np.ndarray, np.ndarray, list[float]]:
        arm = SimulatedArm(zone, scenario.robot, scenario.sensor, seed=seed)
        pos, reading, _ = run(arm, profile)
        return pos, reading, [arm.ground_truth().surface_m, arm.ground_truth().force_N]

    a, b, c = trace(7), trace(7), trace(8)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert a[2] == b[2]
    # Another seed: other sensor noise and another surface phase (so another true force).
    assert not np.allclose(a[1], c[1])
    assert a[2][0] != c[2][0]


# -- the arm: delay, lag, speed limit ------------------------------------------------------------


def test_first_order_lag_matches_its_step_response() -> None:
    tau = 0.05
    robot = RobotConfig(tracking_time_constant_s=tau, command_delay_steps=0, max_speed_m_s=1.0, start_height_m=0.1)
    arm = SimulatedArm(ZONE, robot, QUIET)
    T, step = robot.period_s, 0.001
    pos, _, _ = run(arm, [step / T] + [0.0] * 29)  # a 1 mm position step, then hold
    k = np.arange(1, 31)
    # The lag is discretised exactly for a target held over a period, so the step response
    # is exact up to rounding.
    np.testing.assert_allclose(pos, step * (1.0 - np.exp(-k * T / tau)), rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("delay", [0, 1, 3])
def test_command_delay_is_whole_periods(delay: int) -> None:
    robot = RobotConfig(tracking_time_constant_s=0.0, command_delay_steps=delay, max_speed_m_s=1.0,
                        start_height_m=0.1)
    arm = SimulatedArm(ZONE, robot, QUIET)
    step = 0.001
    pos, _, _ = run(arm, [step / robot.period_s] + [0.0] * 6)
    # Without lag, the step shows exactly `delay` periods late, in one period.
    expected = np.where(np.arange(1, 8) > delay, step, 0.0)
    np.testing.assert_allclose(pos, expected, rtol=0, atol=1e-15)


def test_speed_limit_caps_the_actual_motion() -> None:
    vmax = 0.02
    for tau in (0.0, 0.02):
        robot = RobotConfig(tracking_time_constant_s=tau, command_delay_steps=1, max_speed_m_s=vmax,
                            start_height_m=0.1)
        arm = SimulatedArm(ZONE, robot, QUIET)
        pos, _, _ = run(arm, [10 * vmax] * 50)  # ten times the limit
        speed = np.diff(np.concatenate([[0.0], pos])) / robot.period_s
        assert speed.max() <= vmax * (1 + 1e-12)
        assert speed[-1] > 0.99 * vmax
        if tau == 0.0:
            # Without lag the probe runs at exactly the limit once the delay has passed.
            np.testing.assert_allclose(speed[1:], vmax, rtol=1e-9)


# -- the sensor: noise, bias, delay ------------------------------------------------------------


def test_sensor_noise_and_bias_statistics_as_configured() -> None:
    sigma, bias, n = 0.2, 0.5, 20_000
    arm = SimulatedArm(ZONE, RobotConfig(start_height_m=0.05), SensorConfig(noise_std_N=sigma, bias_N=bias), seed=1)
    _, reading, true = run(arm, [0.0] * n)
    assert np.all(true == 0.0)  # out of contact: only the sensor speaks
    # Sample mean ~ N(bias, σ²/n) and sample std ~ N(σ, σ²/(2n)): 5 standard errors each.
    assert abs(reading.mean() - bias) < 5 * sigma / math.sqrt(n)
    assert abs(reading.std() - sigma) < 5 * sigma / math.sqrt(2 * n)
    # White: the lag-1 autocorrelation of independent draws is ~ N(0, 1/n).
    r1 = np.corrcoef(reading[:-1], reading[1:])[0, 1]
    assert abs(r1) < 5 / math.sqrt(n)
    # Taring removes the bias, up to the tare's own noise (σ/√50 by the sim's definition).
    arm.zero_force()
    _, after, _ = run(arm, [0.0] * n)
    assert abs(after.mean()) < 5 * sigma / math.sqrt(50) + 5 * sigma / math.sqrt(n)


@pytest.mark.parametrize("delay", [0, 2, 5])
def test_sensor_delay_is_whole_periods(delay: int) -> None:
    robot = RobotConfig(start_height_m=0.0, command_delay_steps=0)
    arm = SimulatedArm(ZONE, robot, SensorConfig(noise_std_N=0.0, delay_steps=delay))
    _, reading, true = run(arm, [0.005] * 200)
    assert true[-1] > 1.0  # pressing: the force changes every period
    # The reading after wait k is the true force after wait k − delay (exactly: no noise).
    np.testing.assert_array_equal(reading[delay:], true[: len(true) - delay])
    np.testing.assert_array_equal(reading[:delay], 0.0)


# -- the tissue: contact, surface motion, Fung relaxation ------------------------------------------


def test_contact_only_below_the_moving_surface() -> None:
    amp, freq = 0.0005, 0.7
    zone = replace(ZONE, surface_motion=SurfaceMotion(amplitude_m=amp, frequency_Hz=freq))
    robot = RobotConfig(start_height_m=0.003)
    arm = SimulatedArm(zone, robot, QUIET, seed=4)
    depth, force, surface, t = [], [], [], []
    for v in [0.002] * 400 + [-0.004] * 300:
        arm.command_velocity(v)
        arm.wait()
        gt = arm.ground_truth()
        depth.append(gt.depth_m)
        force.append(gt.force_N)
        surface.append(gt.surface_m)
        t.append(gt.time_s)
        assert math.isclose(gt.depth_m, arm.read().position_m - gt.surface_m, abs_tol=1e-15)
    depth, force, surface, t = map(np.array, (depth, force, surface, t))
    assert np.all(force[depth <= 0] == 0.0)  # never a force out of contact
    pressing = np.arange(depth.size) < 400
    assert np.all(force[pressing & (depth > 0)] > 0.0)
    assert np.any(depth > 0.001) and np.any(depth < 0)  # it did go in and came out
    # The surface is start + A·sin(2πft + φ): a least-squares sine fit is exact.
    w = 2 * math.pi * freq
    basis = np.stack([np.sin(w * t), np.cos(w * t)], axis=1)
    coef, *_ = np.linalg.lstsq(basis, surface - robot.start_height_m, rcond=None)
    np.testing.assert_allclose(np.hypot(*coef), amp, rtol=1e-9)
    np.testing.assert_allclose(basis @ coef, surface - robot.start_height_m, atol=1e-12)


def fung_ramp_hold(zone: ZoneConfig, v: float, t_ramp: float, t: np.ndarray) -> np.ndarray:
    """Closed form of F = g∞·f_e + Σ g_i·y_i for x = v·t up to t_ramp, then held.

    With f_e = a·exp(−b·x) + c and x = v·t, df_e/dt = a·λ·exp(λt) with λ = −b·v, so
    dy/dt = df_e/dt − y/τ, y(0) = 0 gives y(t) = a·λ·τ/(1 + λ·τ)·(exp(λt) − exp(−t/τ)) on the
    ramp, and y(t_ramp)·exp(−(t − t_ramp)/τ) during the hold.
    """
    fm = zone.force_model
    lam = -fm.b * v
    x = v * np.minimum(t, t_ramp)
    force = zone.g_inf * (fm.a * np.exp(-fm.b * x) + fm.c)
    for term in zone.relaxation:
        tau = term.tau_s
        tr = np.minimum(t, t_ramp)
        y = fm.a * lam * tau / (1 + lam * tau) * (np.exp(lam * tr) - np.exp(-tr / tau))
        y = y * np.exp(-np.maximum(t - t_ramp, 0.0) / tau)
        force = force + term.g * y
    return force


def ramp_and_hold(zone: ZoneConfig, v: float, t_ramp: float, t_hold: float) -> tuple[np.ndarray, np.ndarray]:
    # No lag or delay, the speed limit equal to the ramp speed, the surface at the start pose:
    # the probe then follows x = v·t exactly at every physics substep.
    robot = RobotConfig(tracking_time_constant_s=0.0, command_delay_steps=0, max_speed_m_s=v, start_height_m=0.0)
    arm = SimulatedArm(zone, robot, QUIET)
    n_ramp, n_hold = round(t_ramp / robot.period_s), round(t_hold / robot.period_s)
    _, _, true = run(arm, [v] * n_ramp + [0.0] * n_hold)
    t = robot.period_s * np.arange(1, n_ramp + n_hold + 1)
    return t, true


def test_fung_relaxation_matches_the_closed_form_for_ramp_and_hold() -> None:
    zone = replace(ZONE, relaxation=(PronyTerm(g=0.2, tau_s=0.3), PronyTerm(g=0.15, tau_s=1.5)))
    v, t_ramp = 0.005, 2.0
    t, force = ramp_and_hold(zone, v, t_ramp, t_hold=4.0)
    expected = fung_ramp_hold(zone, v, t_ramp, t)
    # The sim integrates each y_i exactly for f_e linear in time over a 2.5 ms substep; f_e
    # grows like exp(λt) with λ = 0.83 /s, so linear interpolation errs by ~(λh)²/8 ≈ 5e-7
    # of the force: 1e-5 is a comfortable bound that a wrong g, τ or sign would break.
    np.testing.assert_allclose(force, expected, rtol=1e-5, atol=1e-9)


def test_a_held_press_relaxes_to_g_inf_times_f_e_with_the_stated_time_constant() -> None:
    tau, g = 0.5, 0.25
    zone = replace(ZONE, relaxation=(PronyTerm(g=g, tau_s=tau),))
    v, t_ramp = 0.005, 2.0
    t, force = ramp_and_hold(zone, v, t_ramp, t_hold=10 * tau)
    x1 = v * t_ramp
    f_e = zone.force_model.a * math.exp(-zone.force_model.b * x1) + zone.force_model.c
    relaxed = (1 - g) * f_e
    hold = t >= t_ramp - 1e-12
    excess = force[hold] - relaxed
    assert excess[0] > 0.05 * relaxed  # a fast press feels more than the relaxed response
    # The excess decays as exp(−(t − t_ramp)/τ): its log is a line of slope −1/τ.
    slope = np.polyfit(t[hold] - t_ramp, np.log(excess), 1)[0]
    assert slope == pytest.approx(-1.0 / tau, rel=1e-6)
    # After 10 τ only e^-10 of the excess is left: the force is g∞·f_e(x).
    assert force[-1] == pytest.approx(relaxed, rel=math.exp(-10) * excess[0] / relaxed + 1e-9)
    assert force[-1] < f_e


def test_jitter_zone_perturbs_parameters_and_keeps_zero_force_at_contact() -> None:
    zone = load_scenario().zone("forearm_dorsal")
    rng = np.random.default_rng(0)
    jittered = [jitter_zone(zone, rng, rel_std=0.05) for _ in range(200)]
    b = np.array([z.force_model.b for z in jittered])
    assert abs(b.std() / abs(zone.force_model.b) - 0.05) < 0.015  # ~5 % spread (±3σ clipping)
    for z in jittered:
        assert z.force_model.a + z.force_model.c == pytest.approx(0.0, abs=1e-12)
        assert sum(t.g for t in z.relaxation) < 1.0
    assert jitter_zone(zone, rng, rel_std=0.0) == zone
