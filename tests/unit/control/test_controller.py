"""The hybrid controller's gain path: the latency cap against its closed form, the predicted
error, and who decided Kp in each period."""

from __future__ import annotations

import math

import pytest

from adaptforce.config import load_scenario
from adaptforce.control import ControllerConfig, FixedGain, HybridController, ModuleGain
from adaptforce.control.gains import GainState, SmithGain
from adaptforce.errors import InputError
from adaptforce.evaluation import run_press


class _ExactExponential:
    """A detector that knows the tissue: s = β·(f + f₀) at the force it was last given."""

    def __init__(self, beta_per_m: float, offset_N: float) -> None:
        self.beta, self.f0, self.f = beta_per_m, offset_N, 0.0

    def upper(self, z: float) -> float:
        return self.beta * (self.f + self.f0)


@pytest.mark.parametrize(("r", "f"), [(20.0, 0.5), (10.0, 4.0), (5.0, 4.9), (15.0, 15.0 - 1e-12)])
def test_latency_cap_moves_the_depth_error_in_t_d_over_the_margin(r: float, f: float) -> None:
    """On exponential tissue f(x) = (f₀)·(exp(β·x) − 1) the depth still to go from f to r is
    Δx = ln((r + f₀)/(f + f₀))/β. The cap Kp ≤ κ/(T_d·s_sec) makes the command Kp·(r − f) equal
    κ·Δx/T_d: the delayed-integrator bound on the depth loop, whatever the force error."""
    beta, f0, margin = 165.0, 1.0, 0.5
    cfg = ControllerConfig(gain_margin=margin, stiffness_confidence=0.0, stiffening_offset_N=f0).resolved()
    ctl = HybridController(FixedGain(1.0), cfg)
    det = _ExactExponential(beta, f0)
    det.f = f
    kp = ctl._gain(r, f, det.upper(0.0), det, 0.0, f)
    dx = math.log((r + f0) / (f + f0)) / beta
    assert kp * (r - f) == pytest.approx(margin * dx / cfg.loop_latency_s, rel=1e-6)
    assert ctl.override_periods["cap"] == 1


def test_a_gain_below_the_cap_is_the_policys() -> None:
    cfg = ControllerConfig().resolved()
    ctl = HybridController(FixedGain(1e-6), cfg)
    det = _ExactExponential(165.0, 1.0)
    assert ctl._gain(10.0, 5.0, det.upper(0.0), det, 0.0, 5.0) == 1e-6
    assert ctl.override_periods == {"cap": 0, "floor": 0, "clip": 0}


class _FlooredModule:
    """A module stand-in whose guarded serving reports that its floor set the gain."""

    kp_min, kp_max = 0.0, 1.0

    def predict(self, r: float, f: float, s: float) -> float:
        return 1e-7

    def predict_guarded(self, r: float, f: float, s: float) -> float:
        return 2e-7

    def predict_guarded_source(self, r: float, f: float, s: float) -> tuple[float, str | None]:
        return 2e-7, "floor"


def test_overrides_are_counted_per_regulate_period_once() -> None:
    scen = load_scenario(None)
    zone = scen.zones[0]
    # The cap alone: every REGULATE period is the cap's.
    ctl = HybridController(FixedGain(1.0), ControllerConfig.for_scenario(scen), scen.safety)
    run_press(scen, zone, 10.0, 0, ctl)
    assert ctl.regulate_periods > 100
    assert ctl.override_periods == {"cap": ctl.regulate_periods, "floor": 0, "clip": 0}
    # A floor under the cap: the floor's.
    ctl = HybridController(ModuleGain(_FlooredModule()), ControllerConfig.for_scenario(scen), scen.safety)
    run_press(scen, zone, 10.0, 0, ctl)
    assert ctl.override_periods["floor"] + ctl.override_periods["cap"] == ctl.regulate_periods
    assert ctl.override_periods["floor"] > 0


def test_raw_module_output_at_the_trained_range_counts_as_a_clip() -> None:
    gain = ModuleGain(_FlooredModule(), guarded=False)
    assert gain.kp_source(10.0, 5.0, 1000.0) == (1e-7, None)
    gain._clip = (1e-7, 1.0)  # the network's output at the bottom of its range
    assert gain.kp_source(10.0, 5.0, 1000.0) == (1e-7, "clip")


def test_smith_gain_is_a_margin_of_deadbeat_per_period() -> None:
    state = GainState(10.0, 5.0, 2000.0, 2200.0, 1e-3, 7.0, 0.01, 0.045, 0.01)
    assert SmithGain(0.5).kp_state(state) == pytest.approx(0.5 / (2000.0 * 0.01))
    with pytest.raises(InputError):
        SmithGain(2.0)
    with pytest.raises(InputError):
        SmithGain(0.5).kp(10.0, 5.0, 2000.0)


def test_predicted_error_lets_smith_settle_near_the_speed_limit_without_overshoot() -> None:
    """The Smith predictor knows the motion in flight: on the default arm it reaches 20 N on the
    softest zone within 15 % of the full-speed travel time, with < 0.5 N overshoot, where the cap
    alone (same loop, no prediction) takes longer."""
    scen = load_scenario(None)
    zone = scen.zone("forearm_volar")
    fm = zone.force_model
    travel = (math.log((19.0 - fm.c) / fm.a) - math.log((0.5 - fm.c) / fm.a)) / -fm.b
    t_lb = travel / 0.05
    smith = HybridController(SmithGain(0.5), ControllerConfig.for_scenario(scen, error_prediction=True), scen.safety)
    _, m = run_press(scen, zone, 20.0, 0, smith)
    cap = HybridController(FixedGain(1.0), ControllerConfig.for_scenario(scen), scen.safety)
    _, m_cap = run_press(scen, zone, 20.0, 0, cap)
    assert m.settled and m.settling_time_s < 1.15 * t_lb
    assert m.overshoot_N < 0.5
    assert m_cap.settling_time_s > m.settling_time_s


def test_velocity_gain_scales_the_travel_but_not_past_the_speed_limit() -> None:
    import dataclasses

    from adaptforce.robots.sim import SimulatedArm

    scen = load_scenario(None)
    for gain, v, expect in ((1.3, 0.01, 0.013), (1.3, 0.05, 0.05), (0.8, 0.02, 0.016)):
        robot = dataclasses.replace(scen.robot, velocity_gain=gain, tracking_time_constant_s=0.0,
                                    command_delay_steps=0, start_height_m=0.2)
        arm = SimulatedArm(scen.zones[0], robot, scen.sensor)
        for _ in range(10):
            arm.command_velocity(v)
            arm.wait()
        assert arm.read().position_m == pytest.approx(expect * 0.1, rel=1e-9)
