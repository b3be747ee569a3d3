"""The safety layer: every trigger, apart from and through the controller."""

from __future__ import annotations

import math

import pytest

from adaptforce.config import SafetyConfig
from adaptforce.control import ControllerConfig, FixedGain, HybridController, Mode, SafetyMonitor
from adaptforce.control.safety import MEASURED_SPEED_MARGIN
from adaptforce.errors import InputError
from adaptforce.robots.protocol import Observation

T = 0.01
SAFE = SafetyConfig(f_max_N=30.0, max_depth_m=0.03, max_speed_m_s=0.05, stale_after_s=0.05, max_overrun_s=0.03,
                    retract_height_m=0.01, max_retracts=3)


def monitor_after(*obs: Observation) -> SafetyMonitor:
    m = SafetyMonitor(SAFE, T)
    for o in obs:
        assert m.check_reading(o, T, None) is None
    return m


def test_a_healthy_reading_passes():
    m = monitor_after(Observation(0.0, 0.0, 0.0))
    assert m.check_reading(Observation(T, 1e-4, 10.0), T, 0.0) is None
    assert m.check_command(0.05) is None and m.check_command(-0.05) is None


@pytest.mark.parametrize("field", ["time_s", "position_m", "force_N"])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_reading(field, bad):
    values = {"time_s": T, "position_m": 1e-4, "force_N": 5.0, field: bad}
    fault = monitor_after(Observation(0.0, 0.0, 0.0)).check_reading(Observation(**values), T, None)
    assert fault is not None and fault.kind == "nonfinite" and field in fault.message


def test_clock_going_backwards():
    fault = monitor_after(Observation(1.0, 0.0, 0.0)).check_reading(Observation(0.5, 0.0, 0.0), -0.5, None)
    assert fault is not None and fault.kind == "clock"


def test_stale_reading_after_stale_after_s():
    m = monitor_after(Observation(0.0, 0.0, 1.0))
    # The same time_s again and again: tolerated for stale_after_s (counted in nominal periods).
    n_ok = int(SAFE.stale_after_s / T)
    for _ in range(n_ok):
        assert m.check_reading(Observation(0.0, 0.0, 1.0), 0.0, None) is None
    fault = m.check_reading(Observation(0.0, 0.0, 1.0), 0.0, None)
    assert fault is not None and fault.kind == "stale"
    # A fresh reading clears it.
    assert m.check_reading(Observation(T, 0.0, 1.0), T, None) is None


def test_loop_overrun():
    m = monitor_after(Observation(0.0, 0.0, 0.0))
    dt = T + SAFE.max_overrun_s + 1e-3
    fault = m.check_reading(Observation(dt, 0.0, 0.0), dt, None)
    assert fault is not None and fault.kind == "overrun"
    assert m.check_reading(Observation(dt + T, 0.0, 0.0), T, None) is None


def test_force_above_f_max():
    fault = monitor_after(Observation(0.0, 0.0, 0.0)).check_reading(Observation(T, 0.0, 30.01), T, None)
    assert fault is not None and fault.kind == "force"


def test_depth_beyond_max_depth_relative_to_contact():
    contact = 0.005
    m = monitor_after(Observation(0.0, contact + 0.0299, 5.0))
    assert m.check_reading(Observation(T, contact + 0.0299, 5.0), T, contact) is None
    fault = m.check_reading(Observation(2 * T, contact + 0.0301, 5.0), T, contact)
    assert fault is not None and fault.kind == "depth"
    # Before contact there is no depth to check.
    assert monitor_after(Observation(0.0, 0.05, 0.0)).check_reading(Observation(T, 0.05, 0.0), T, None) is None


def test_measured_speed_beyond_limit():
    limit = SAFE.max_speed_m_s * MEASURED_SPEED_MARGIN
    m = monitor_after(Observation(0.0, 0.0, 0.0))
    assert m.check_reading(Observation(T, 0.99 * limit * T, 0.0), T, None) is None
    fault = m.check_reading(Observation(2 * T, 0.99 * limit * T + 1.01 * limit * T, 0.0), T, None)
    assert fault is not None and fault.kind == "speed"


@pytest.mark.parametrize("v", [math.nan, math.inf, 0.0501, -0.06])
def test_bad_commands(v):
    fault = SafetyMonitor(SAFE, T).check_command(v)
    assert fault is not None and fault.kind == "command"


# -- through the controller: each trigger forces RETRACT, repeated triggers STOP ---------------


def make_controller() -> HybridController:
    cfg = ControllerConfig(period_s=T, loop_latency_s=0.045, detector_delay_steps=0, force_noise_std_N=0.1)
    return HybridController(FixedGain(0.001), cfg, SAFE)


def in_contact(c: HybridController) -> float:
    """Approach, touch at x = 1 mm; return the time of the last step."""
    c.step(Observation(0.0, 0.0009, 0.0), 10.0, T)
    c.step(Observation(T, 0.001, 1.0), 10.0, T)
    assert c.mode is Mode.REGULATE
    return T


BAD = {
    "nonfinite": lambda t: (Observation(t + T, 0.001, math.nan), T),
    "stale": None,  # handled below: needs repeats
    "overrun": lambda t: (Observation(t + 0.05, 0.001, 5.0), 0.05),
    "force": lambda t: (Observation(t + T, 0.001, 31.0), T),
    "depth": lambda t: (Observation(t + T, 0.0315, 5.0), T),
    "speed": lambda t: (Observation(t + T, 0.001 + 0.1 * T, 5.0), T),
}


@pytest.mark.parametrize("kind", sorted(BAD))
def test_each_trigger_forces_retract(kind):
    c = make_controller()
    t = in_contact(c)
    if kind == "stale":
        out = None
        for _ in range(int(SAFE.stale_after_s / T) + 1):
            out = c.step(Observation(t, 0.001, 5.0), 10.0, 0.0)
    else:
        obs, dt = BAD[kind](t)
        out = c.step(obs, 10.0, dt)
    assert out is not None and out.mode is Mode.RETRACT, kind
    assert out.velocity_m_s < 0.0
    assert c.transitions[-1].reason.startswith("safety:")


@pytest.mark.parametrize("bad_kp", [math.nan, -0.001])
def test_a_broken_gain_policy_is_a_command_fault(bad_kp):
    class BrokenGain:
        def kp(self, reference_N: float, force_N: float, stiffness_N_m: float) -> float:
            return bad_kp

    cfg = ControllerConfig(period_s=T, loop_latency_s=0.045, detector_delay_steps=0, force_noise_std_N=0.1)
    c = HybridController(BrokenGain(), cfg, SAFE)
    c.step(Observation(0.0, 0.0009, 0.0), 10.0, T)
    out = c.step(Observation(T, 0.001, 1.0), 10.0, T)
    assert out.mode is Mode.RETRACT and out.velocity_m_s < 0.0
    assert "non-finite command" in out.fault


def test_repeated_faults_stop_the_run():
    # Force excursions above f_max: each one retracts (and, the force being back under the
    # gate, regulates again); the max_retracts-th retracts to the retract height and STOPs.
    c = make_controller()
    t, x = in_contact(c), 0.001
    for i in range(SAFE.max_retracts):
        t += T
        c.step(Observation(t, x, 31.0), 10.0, T)
        assert c.mode is Mode.RETRACT and c.retract_count == i + 1
        while c.mode is Mode.RETRACT:
            t += T
            x -= 0.02 * T  # the retract speed
            c.step(Observation(t, x, 5.0), 10.0, T)
        if i < SAFE.max_retracts - 1:
            assert c.mode is Mode.REGULATE
    assert c.mode is Mode.STOP
    assert x <= 0.001 - SAFE.retract_height_m + 1e-9  # it went up to the retract height first
    assert c.step(Observation(t + T, x, 0.0), 10.0, T).velocity_m_s == 0.0


def test_a_non_force_fault_retracts_to_the_height_and_approaches_again():
    c = make_controller()
    t, x = in_contact(c), 0.001
    c.step(Observation(t + 0.05, x, 5.0), 10.0, 0.05)  # loop overrun
    assert c.mode is Mode.RETRACT
    t += 0.05
    while c.mode is Mode.RETRACT:
        t += T
        x -= 0.02 * T
        c.step(Observation(t, x, 0.0), 10.0, T)
    assert c.mode is Mode.APPROACH and x <= 0.001 - SAFE.retract_height_m + 1e-9


def test_reference_beyond_the_gate_is_refused_as_a_fault():
    c = make_controller()
    in_contact(c)
    out = c.step(Observation(2 * T, 0.001, 5.0), 40.0, T)
    assert out.mode is Mode.RETRACT and "reference" in out.fault


@pytest.mark.parametrize("key", ["stiffness_min_N_m", "stiffening_offset_N"])
def test_settings_that_would_divide_by_zero_in_the_loop_are_refused(key):
    # Kp ∝ 1/ŝ (the latency cap, stiffness scheduling) and ŝ ∝ f + f₀: a zero here used to
    # crash the control loop mid-press with ZeroDivisionError instead of failing up front.
    with pytest.raises(InputError, match=key):
        ControllerConfig.from_table({key: 0.0})
