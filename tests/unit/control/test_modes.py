"""The hybrid mode machine: a table of transitions, RETRACT from every mode, resets."""

from __future__ import annotations

import math

import pytest

from adaptforce.config import SafetyConfig
from adaptforce.control import ControllerConfig, FixedGain, HybridController, Mode, ModeConfig, ModeMachine
from adaptforce.robots.protocol import Observation

CFG = ModeConfig(f_min_N=0.5, contact_lost_N=0.2, contact_lost_s=0.05, f_max_N=30.0, retract_hysteresis_N=2.0,
                 retract_hold_s=0.05, retract_height_m=0.01, retract_speed_m_s=0.02, max_retracts=3,
                 max_approach_travel_m=0.1)
T = 0.01


def machine_in(mode: Mode) -> ModeMachine:
    """A machine brought into ``mode`` by legal transitions (contact at x = 5 mm)."""
    m = ModeMachine(CFG)
    m.update(0.0, 0.0, 0.0, None)  # approach starts at x = 0
    if mode is Mode.APPROACH:
        return m
    m.update(0.0, 0.005, 1.0, None)
    assert m.mode is Mode.REGULATE
    if mode is Mode.RETRACT:
        m.update(0.01, 0.006, 31.0, None)
    elif mode is Mode.STOP:
        m.stop(0.01, "test")
    assert m.mode is mode
    return m


# (start mode, force [N], position [m], fault kind, expected mode, reason fragment)
TABLE = [
    (Mode.APPROACH, 0.1, 0.002, None, Mode.APPROACH, None),
    (Mode.APPROACH, 0.5, 0.003, None, Mode.REGULATE, "contact"),
    (Mode.APPROACH, 0.1, 0.2, None, Mode.STOP, "no contact"),
    (Mode.APPROACH, math.nan, 0.002, "nonfinite", Mode.RETRACT, "safety"),
    (Mode.APPROACH, 40.0, 0.002, "force", Mode.RETRACT, "safety"),
    (Mode.REGULATE, 10.0, 0.008, None, Mode.REGULATE, None),
    (Mode.REGULATE, 30.5, 0.008, None, Mode.RETRACT, "gate"),
    (Mode.REGULATE, 5.0, 0.008, "stale", Mode.RETRACT, "safety"),
    (Mode.REGULATE, 5.0, 0.008, "depth", Mode.RETRACT, "safety"),
    (Mode.REGULATE, 5.0, 0.008, "overrun", Mode.RETRACT, "safety"),
    (Mode.RETRACT, 29.0, 0.006, None, Mode.RETRACT, None),  # not yet below gate − hysteresis
    (Mode.RETRACT, 5.0, 0.006, "nonfinite", Mode.RETRACT, None),  # already retracting
    (Mode.STOP, 5.0, 0.006, None, Mode.STOP, None),
    (Mode.STOP, math.nan, 0.006, "nonfinite", Mode.STOP, None),  # STOP is terminal
]


@pytest.mark.parametrize(("start", "force", "pos", "fault", "expected", "why"), TABLE)
def test_transition_table(start, force, pos, fault, expected, why):
    m = machine_in(start)
    reason = m.update(1.0, pos, force, fault, "test fault")
    assert m.mode is expected
    if why is None:
        assert reason is None
    else:
        assert reason is not None and why in reason
        assert m.transitions[-1].to_mode is expected and m.transitions[-1].reason == reason


@pytest.mark.parametrize("start", [Mode.APPROACH, Mode.REGULATE, Mode.RETRACT])
def test_retract_reachable_from_every_active_mode(start):
    m = machine_in(start)
    m.retract(1.0, 0.006, "fault", "test")
    assert m.mode is Mode.RETRACT


def test_gate_retract_returns_to_regulate_after_hysteresis_and_hold():
    m = machine_in(Mode.RETRACT)
    t = 1.0
    assert m.update(t, 0.006, 28.5, None) is None  # 28.5 > 30 − 2: still retracting
    for _ in range(int(CFG.retract_hold_s / T)):
        t += T
        assert m.update(t, 0.006, 27.0, None) is None
        assert m.mode is Mode.RETRACT
    t += T
    reason = m.update(t, 0.006, 27.0, None)
    assert m.mode is Mode.REGULATE and "below" in reason


def test_fault_retract_goes_to_the_retract_height_then_approaches_again():
    m = machine_in(Mode.REGULATE)  # contact at 5 mm
    m.update(0.1, 0.008, 5.0, "depth", "too deep")
    target = 0.005 - CFG.retract_height_m
    assert m.update(0.2, target + 1e-4, 0.0, None) is None
    reason = m.update(0.3, target - 1e-4, 0.0, None)
    assert m.mode is Mode.APPROACH and "approaching again" in reason


def test_stop_after_max_retracts():
    m = machine_in(Mode.REGULATE)
    t = 0.0
    for i in range(CFG.max_retracts):
        t += 0.1
        m.update(t, 0.008, 5.0, "speed", "too fast")
        assert m.mode is Mode.RETRACT and m.retract_count == i + 1
        t += 0.1
        m.update(t, -0.01, 0.0, None)  # reached the retract height
        if i < CFG.max_retracts - 1:
            assert m.mode is Mode.APPROACH
            m.update(t + 0.05, 0.005, 1.0, None)
            assert m.mode is Mode.REGULATE
    assert m.mode is Mode.STOP
    assert "3 retracts" in m.transitions[-1].reason


def test_unhealthy_readings_end_a_retract_in_stop():
    m = machine_in(Mode.REGULATE)
    m.update(0.1, 0.008, math.nan, "nonfinite", "NaN force")
    m.update(0.2, -0.01, math.nan, "nonfinite", "NaN force")  # at the height, still unhealthy
    assert m.mode is Mode.STOP and "unhealthy" in m.transitions[-1].reason


def test_retract_that_never_arrives_times_out_into_stop():
    m = machine_in(Mode.REGULATE)
    m.update(0.0, 0.008, math.nan, "nonfinite", "NaN")
    m.update(CFG.retract_timeout_s + 0.01, math.nan, math.nan, "nonfinite", "NaN")  # position unknown too
    assert m.mode is Mode.STOP and "in time" in m.transitions[-1].reason


def test_contact_lost_falls_back_to_approach():
    m = machine_in(Mode.REGULATE)
    t = 0.0
    m.update(t, 0.004, 0.1, None)
    assert m.mode is Mode.REGULATE  # one low reading is not yet a lost contact
    t += CFG.contact_lost_s
    reason = m.update(t, 0.004, 0.1, None)
    assert m.mode is Mode.APPROACH and "contact lost" in reason


def test_finish_is_not_counted_and_ends_in_stop():
    m = machine_in(Mode.REGULATE)
    m.retract(1.0, 0.008, "finish", "end of run")
    assert m.retract_count == 0
    m.update(1.5, -0.01, 0.0, None)
    assert m.mode is Mode.STOP and "end of run" in m.transitions[-1].reason


# -- through the controller: commands, PID resets, non-finite force -------------------------


def controller() -> HybridController:
    cfg = ControllerConfig(period_s=T, loop_latency_s=0.045, detector_delay_steps=0, force_noise_std_N=0.1,
                           integral_time_s=0.2, integral_band_N=100.0)
    return HybridController(FixedGain(0.001), cfg, SafetyConfig())


def test_non_finite_force_means_retract_never_zero():
    c = controller()
    c.step(Observation(0.0, 0.0, 0.0), 10.0, T)
    c.step(Observation(T, 1e-4, 1.0), 10.0, T)
    assert c.mode is Mode.REGULATE
    out = c.step(Observation(2 * T, 1e-4, math.nan), 10.0, T)
    assert out.mode is Mode.RETRACT
    assert out.velocity_m_s < 0.0  # moving up, away from the person
    assert out.fault is not None and "non-finite" in out.fault


def test_commands_per_mode_and_pid_reset_on_every_transition():
    c = controller()
    out = c.step(Observation(0.0, 0.0, 0.0), 10.0, T)
    assert out.mode is Mode.APPROACH and out.velocity_m_s == c.config.approach_speed_m_s
    out = c.step(Observation(T, 1e-4, 1.0), 10.0, T)
    assert out.mode is Mode.REGULATE and out.transition_reason is not None
    for i in range(2, 10):
        c.step(Observation(i * T, 1e-4, 9.5), 10.0, T)
    assert c.pid.integral_N_s > 0.0
    out = c.step(Observation(10 * T, 1e-4, 35.0), 10.0, T)  # above f_max: gate + safety
    assert out.mode is Mode.RETRACT and out.velocity_m_s == -c.config.retract_speed_m_s
    assert c.pid.integral_N_s == 0.0  # integrators reset on the transition
    out = c.step(Observation(11 * T, 1e-4, 35.0), 10.0, T)
    assert out.transition_reason is None  # no transition, no reason


def test_stop_outputs_zero():
    c = controller()
    c.modes.stop(0.0, "test")
    out = c.step(Observation(0.0, 0.0, 5.0), 10.0, T)
    assert out.mode is Mode.STOP and out.velocity_m_s == 0.0


@pytest.mark.parametrize("force", [31.0, None])  # a gate retract, a fault retract
def test_finish_during_a_retract_makes_it_the_last_one(force):
    # The run ends while a retract is in progress: it must not return to REGULATE (gate) or
    # approach again (fault) but go on up to the retract height and STOP.
    m = machine_in(Mode.REGULATE)  # contact at 5 mm
    if force is None:
        m.update(0.1, 0.006, 5.0, "overrun", "late")
    else:
        m.update(0.1, 0.006, force, None)
    assert m.mode is Mode.RETRACT
    assert m.retract(0.11, 0.006, "finish", "end of run") is None  # no new transition
    t = 0.11
    for _ in range(20):  # force back to normal: a gate retract alone would regulate again
        t += T
        m.update(t, 0.004, 5.0, None)
    assert m.mode is Mode.RETRACT
    m.update(t + T, 0.005 - CFG.retract_height_m, 0.0, None)
    assert m.mode is Mode.STOP and "end of run" in m.transitions[-1].reason
