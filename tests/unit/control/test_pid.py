"""The velocity-output force PID: closed forms on a linear spring, anti-windup, reset."""

from __future__ import annotations

import math

import numpy as np
import pytest

from adaptforce.control.pid import PID, PIDGains

T = 0.01  # control period [s]
K_SPRING = 2000.0  # linear spring f = k·x [N/m]


def spring_run(pid: PID, kp: float, r: float, n: int, f0: float = 0.0) -> np.ndarray:
    """Delay-free position-controlled probe on a linear spring: x += v·T, f = k·x."""
    x = f0 / K_SPRING
    forces = []
    for _ in range(n):
        f = K_SPRING * x
        forces.append(f)
        x += pid.step(r, f, kp, T) * T
    return np.array(forces)


def test_p_control_on_a_spring_is_geometric():
    # f[n+1] = f[n] + k·T·Kp·(r − f[n])  ⇒  f[n] = r − (r − f0)·(1 − k·Kp·T)^n, exactly.
    # Kp small enough that the output never saturates (|v| ≤ Kp·r = 5 mm/s < 50 mm/s).
    kp, r, f0 = 0.0005, 10.0, 1.0
    f = spring_run(PID(PIDGains()), kp, r, 80, f0=f0)
    n = np.arange(80)
    expected = r - (r - f0) * (1.0 - K_SPRING * kp * T) ** n
    np.testing.assert_allclose(f, expected, rtol=1e-12, atol=1e-12)  # float round-off only


def test_pi_control_on_a_spring_matches_the_state_space_closed_form():
    # With I[n+1] = I[n] + e[n]·T and v[n] = Kp·e[n] + Ki·I[n+1] the loop is linear:
    #   [f, I][n+1] = A·[f, I][n] + b·r,  A = [[1 − c(Kp + Ki·T), c·Ki], [−T, 1]],  c = k·T.
    # The PID must reproduce A^n applied to the start (no band, no limits active).
    kp, ki, r = 0.0005, 0.002, 10.0
    pid = PID(PIDGains(ki_m_per_N_s2=ki, integral_limit_m_s=1.0))
    f = spring_run(pid, kp, r, 60)
    c = K_SPRING * T
    a = np.array([[1 - c * (kp + ki * T), c * ki], [-T, 1.0]])
    b = np.array([c * (kp + ki * T), T])
    state = np.zeros(2)
    expected = []
    for _ in range(60):
        expected.append(state[0])
        state = a @ state + b * r
    np.testing.assert_allclose(f, expected, rtol=1e-10, atol=1e-10)


def test_integral_time_follows_the_scheduled_kp():
    # Ki = Kp/T_i: one step with constant error e gives v = Kp·e + (Kp/T_i)·e·T.
    pid = PID(PIDGains(integral_time_s=0.2, integral_limit_m_s=1.0))
    v = pid.step(10.0, 8.0, 0.001, T)
    assert v == pytest.approx(0.001 * 2.0 + 0.001 / 0.2 * 2.0 * T, rel=1e-12)


def test_output_limits():
    pid = PID(PIDGains(output_limit_m_s=0.02))
    assert pid.step(20.0, 0.0, 1.0, T) == 0.02
    assert pid.step(0.0, 20.0, 1.0, T) == -0.02


def test_anti_windup_freezes_the_integral_while_saturated():
    pid = PID(PIDGains(ki_m_per_N_s2=0.01, output_limit_m_s=0.01, integral_limit_m_s=1.0))
    # Large positive error: P alone saturates, so the integral must not grow at all.
    for _ in range(100):
        assert pid.step(20.0, 0.0, 0.01, T) == 0.01
    assert pid.integral_N_s == 0.0
    # The error changes sign: the output leaves saturation at once (no wound-up integral
    # keeps pushing into the tissue).
    assert pid.step(5.0, 6.0, 0.001, T) < 0.0


def test_integral_contribution_is_bounded():
    pid = PID(PIDGains(ki_m_per_N_s2=1.0, output_limit_m_s=1.0, integral_limit_m_s=0.003))
    for _ in range(500):
        pid.step(10.0, 9.9, 0.0, T)
    _, i_term = pid.last_terms_m_s
    assert i_term == pytest.approx(0.003)
    assert pid.integral_N_s == pytest.approx(0.003 / 1.0)


def test_integral_band_stops_integration_far_from_the_reference():
    pid = PID(PIDGains(ki_m_per_N_s2=0.01, integral_limit_m_s=1.0, integral_band_N=1.0))
    pid.step(10.0, 5.0, 0.001, T)  # |e| = 5 N > 1 N: no integration
    assert pid.integral_N_s == 0.0
    pid.step(10.0, 9.5, 0.001, T)  # |e| = 0.5 N: integrates e·T
    assert pid.integral_N_s == pytest.approx(0.5 * T)


def test_derivative_acts_on_the_filtered_measurement_not_the_reference():
    kd, tf = 1e-4, 0.02
    pid = PID(PIDGains(kd_m_per_N=kd, derivative_filter_s=tf))
    pid.step(5.0, 5.0, 0.0, T)
    # A reference step gives no derivative kick (Kp = 0 here: the output is the D term only).
    assert pid.step(15.0, 5.0, 0.0, T) == 0.0
    # A measurement ramp of slope m: the first-order filter's output ramps at m after its
    # transient (error ∝ e^(−t/τ)), so v → −Kd·m. After 100 periods the transient is e^-40.
    m = 50.0  # N/s
    v = 0.0
    for i in range(1, 101):
        v = pid.step(15.0, 5.0 + m * i * T, 0.0, T)
    # Discrete filter y[n] = y[n−1] + a·(u[n] − y[n−1]), a = T/(τ + T): its steady ramp
    # slope is m exactly; the remaining transient is (1 − a)^100 ≈ 1e-18 of the start.
    assert v == pytest.approx(-kd * m, rel=1e-9)


def test_reset_clears_integral_and_filter():
    pid = PID(PIDGains(ki_m_per_N_s2=0.01, kd_m_per_N=1e-4, integral_limit_m_s=1.0))
    for i in range(20):
        pid.step(10.0, 9.5 + 0.01 * i, 0.001, T)
    assert pid.integral_N_s != 0.0
    pid.reset()
    assert pid.integral_N_s == 0.0
    # After a reset the first step is as from fresh: P + I of this step only, no D kick.
    fresh = PID(pid.gains)
    assert pid.step(10.0, 9.0, 0.001, T) == fresh.step(10.0, 9.0, 0.001, T)


def test_nan_gain_propagates_for_the_safety_layer():
    assert math.isnan(PID().step(10.0, 5.0, math.nan, T))


def test_invalid_gains_are_refused():
    with pytest.raises(ValueError):
        PIDGains(ki_m_per_N_s2=-1.0)
    with pytest.raises(ValueError):
        PIDGains(integral_time_s=0.0)
    with pytest.raises(ValueError):
        PIDGains(output_limit_m_s=0.0)


def test_integral_contribution_stays_bounded_when_the_scheduled_kp_grows():
    # Ki = Kp/T_i: an integral wound to the bound at a small Kp, then held (error outside the
    # band), must not contribute more than the bound when Kp grows tenfold.
    pid = PID(PIDGains(integral_time_s=0.1, integral_limit_m_s=0.002, integral_band_N=1.0))
    for _ in range(1000):
        pid.step(10.0, 9.5, 0.001, T)
    assert pid.last_terms_m_s[1] == pytest.approx(0.002)
    pid.step(10.0, 5.0, 0.01, T)  # |e| = 5 N: outside the band, the integral is held
    assert pid.last_terms_m_s[1] == pytest.approx(0.002)
