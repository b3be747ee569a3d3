"""The ``[controller]`` scenario section and the loop-latency model.

This is the one section several layers read (the controller, latency-aware value iteration,
the experiments), so it lives in its own low module. See :mod:`adaptforce.control.controller`
for what the presets and the keys mean.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any, Literal

from ..config import RobotConfig, SafetyConfig, ScenarioConfig, SensorConfig, from_mapping, param
from ..errors import InputError

PresetName = Literal["improved", "paper"]
# Default integral time as a multiple of the loop latency: slow enough not to erode the
# phase margin of the capped loop (K·T_d = 1/e), fast enough to follow relaxation.
INTEGRAL_TIME_PER_LATENCY = 5.0
PRESETS: tuple[str, ...] = ("improved", "paper")


@dataclass(frozen=True)
class ControllerConfig:
    """The ``[controller]`` section of a scenario file (all keys optional).

    ``preset`` chooses the base values (``improved`` or ``paper``); any other key overrides
    them. Keys left unset that describe the robot (``period_s``, ``loop_latency_s``,
    ``detector_delay_steps``, ``max_approach_travel_m``) are derived from the scenario's
    ``[robot]``, ``[sensor]`` and ``[safety]`` by :meth:`for_scenario`.
    """

    preset: PresetName = param("improved", doc="base values: 'improved' (default) or 'paper'")
    # Modes.
    f_min_N: float = param(0.5, doc="contact gate: APPROACH ends at this force", gt=0.0, le=20.0)
    contact_lost_N: float = param(0.2, doc="REGULATE falls back to APPROACH below this force", ge=0.0, le=20.0)
    approach_speed_m_s: float = param(0.01, doc="probe speed while approaching", gt=0.0, le=1.0)
    max_approach_travel_m: float | None = param(
        None, doc="approach travel without contact before STOP (default: [robot] start_height_m + "
        "[safety] max_depth_m: a sensor stuck at 0 N must not drive the probe on into the arm)", gt=0.0, le=1.0)
    retract_speed_m_s: float = param(0.02, doc="probe speed while retracting", gt=0.0, le=1.0)
    f_max_N: float | None = param(None, doc="force gate of RETRACT (default: [safety] f_max_N)", gt=0.0, le=200.0)
    retract_hysteresis_N: float = param(2.0, doc="a force retract ends this far below the gate", ge=0.0, le=100.0)
    # PID.
    ki_m_per_N_s2: float = param(0.0, doc="fixed integral gain Ki (used when integral_time_s = 0)", ge=0.0, le=100.0)
    integral_time_s: float | None = param(
        None, doc="T_i: integral gain Ki = Kp/T_i follows the scheduled Kp (0 = off; default 5·T_d)",
        ge=0.0, le=100.0)
    integral_band_N: float = param(
        1.0, doc="integrate only while |r − f| is within this band (no wind-up during the rise)", gt=0.0, le=100.0)
    kd_m_per_N: float = param(0.0, doc="derivative gain Kd on the filtered measurement", ge=0.0, le=1.0)
    derivative_filter_s: float = param(0.02, doc="measurement low-pass for the derivative", ge=0.0, le=1.0)
    max_velocity_m_s: float = param(0.05, doc="output limit of the PID", gt=0.0, le=1.0)
    integral_limit_m_s: float = param(0.005, doc="bound on the integral term's contribution", ge=0.0, le=1.0)
    # Stiffness detector.
    detector: Literal["raw", "filtered", "rls", "exponential"] = param(
        "exponential", doc="stiffness detector: raw (paper eq. 2), filtered, rls or exponential")
    detector_min_force_N: float = param(
        0.5, doc="the detector learns only from readings at or above this force", ge=0.0, le=50.0)
    detector_min_step_m: float = param(5e-5, doc="smallest step divided by (filtered)", gt=0.0, le=0.01)
    detector_alpha: float = param(0.2, doc="exponential filter weight (filtered)", gt=0.0, le=1.0)
    detector_memory_m: float = param(
        5e-4, doc="depth over which the rls detector forgets (exponential: 4x)", gt=0.0, le=0.05)
    detector_delay_steps: int | None = param(
        None, doc="periods between a position and its force (default: [sensor] delay_steps)", ge=0, le=50)
    stiffness_min_N_m: float = param(50.0, doc="physical range of the estimate: lower end (> 0: Kp ∝ 1/s)",
                                      gt=0.0, le=1e6)
    stiffness_max_N_m: float = param(50_000.0, doc="physical range of the estimate: upper end", gt=0.0, le=1e7)
    initial_stiffness_N_m: float = param(1_000.0, doc="stiffness assumed before any estimate", gt=0.0, le=1e7)
    # Latency-aware gain cap (improved).
    gain_margin: float = param(
        0.5, doc="cap the loop gain Kp·s·T_d at this (0 = no cap); 1/e: non-oscillatory, π/2: unstable",
        ge=0.0, le=1.5)
    loop_latency_s: float | None = param(
        None, doc="total loop latency T_d (default: from [robot] and [sensor])", gt=0.0, le=2.0)
    stiffness_prediction: Literal["secant", "reference", "current"] = param(
        "secant", doc="stiffness the cap assumes: the secant between f and r (default), at r, or at f")
    stiffness_confidence: float = param(
        1.0, doc="the gain cap uses ŝ + this many standard errors (an upper confidence bound)", ge=0.0, le=10.0)
    force_noise_std_N: float | None = param(
        None, doc="initial guess of the force noise for the detector (default: [sensor] noise_std_N)",
        ge=0.0, le=10.0)
    error_prediction: bool = param(
        False, doc="P term on the predicted error r − (f + ŝ·pending), pending = the depth in flight "
        "(a Smith predictor on force); the cap then bounds Kp·ŝ·T by prediction_gain_limit")
    prediction_gain_limit: float = param(
        1.0, doc="with error_prediction: cap on the per-period loop gain Kp·ŝ_upper·T (1 = deadbeat, 2 = unstable)",
        gt=0.0, le=2.0)
    command_delay_steps: int | None = param(
        None, doc="periods between a command and its effect, for the prediction (default: [robot])", ge=0, le=50)
    tracking_time_constant_s: float | None = param(
        None, doc="the arm's position-tracking lag, for the prediction (default: [robot])", ge=0.0, le=1.0)
    stiffening_offset_N: float = param(
        1.0, doc="f₀ of the stiffness prediction s ∝ f + f₀ (exponential tissue: −c of the fit; "
        "evaluate takes it from the module's fitted tissue when unset)", gt=0.0, le=100.0)
    period_s: float | None = param(None, doc="nominal control period (default: [robot] period_s)", gt=0.0, le=1.0)

    def __post_init__(self) -> None:
        if not self.contact_lost_N < self.f_min_N:
            raise InputError(f"contact_lost_N ({self.contact_lost_N:g}) must be below f_min_N ({self.f_min_N:g})")
        if not self.stiffness_min_N_m < self.stiffness_max_N_m:
            raise InputError("stiffness_min_N_m must be below stiffness_max_N_m")
        if not self.stiffness_min_N_m <= self.initial_stiffness_N_m <= self.stiffness_max_N_m:
            raise InputError("initial_stiffness_N_m must lie in [stiffness_min_N_m, stiffness_max_N_m]")

    # -- presets ---------------------------------------------------------------------------

    @staticmethod
    def preset_values(name: str) -> dict[str, Any]:
        """The base values of a preset (only the keys that differ from the field defaults)."""
        if name == "improved":
            return {"preset": "improved"}
        if name == "paper":
            return {"preset": "paper", "detector": "raw", "detector_delay_steps": 0, "gain_margin": 0.0,
                    "integral_time_s": 0.0, "ki_m_per_N_s2": 0.0, "kd_m_per_N": 0.0}
        raise InputError(f"unknown controller preset {name!r} (choose from: {', '.join(PRESETS)})")

    @classmethod
    def from_table(cls, table: Mapping[str, Any] | None = None, *, where: str = "[controller]",
                   **overrides: Any) -> ControllerConfig:
        """Validate a ``[controller]`` table: preset base values, then the table, then overrides."""
        data = dict(table or {})
        data.update(overrides)
        preset = data.get("preset", "improved")
        if preset not in PRESETS:
            raise InputError(f"{where} preset = {preset!r} is not one of {', '.join(map(repr, PRESETS))}")
        merged = {**cls.preset_values(preset), **data}
        return from_mapping(cls, merged, where=where)

    @classmethod
    def for_scenario(cls, scenario: ScenarioConfig, **overrides: Any) -> ControllerConfig:
        """The scenario's ``[controller]`` table (+ ``overrides``), robot-derived keys filled in."""
        cfg = cls.from_table(scenario.controller, **overrides)
        return cfg.resolved(scenario)

    def force_gate_N(self, safety: SafetyConfig) -> float:
        """The force [N] at which a press retracts: the controller's gate, never above the safety limit."""
        return min(self.f_max_N, safety.f_max_N) if self.f_max_N is not None else safety.f_max_N

    def resolved(self, scenario: ScenarioConfig | None = None) -> ControllerConfig:
        """Fill the robot-derived keys left unset (``period_s``, ``loop_latency_s``, ...) from a scenario.

        Without a scenario the defaults of :class:`~adaptforce.config.RobotConfig`,
        :class:`~adaptforce.config.SensorConfig` and :class:`~adaptforce.config.SafetyConfig`
        are used.
        """
        robot = scenario.robot if scenario is not None else RobotConfig()
        sensor = scenario.sensor if scenario is not None else SensorConfig()
        safety = scenario.safety if scenario is not None else SafetyConfig()
        period = self.period_s if self.period_s is not None else robot.period_s
        latency = self.loop_latency_s
        if latency is None:
            latency = estimate_loop_latency_s(period, robot.command_delay_steps, sensor.delay_steps,
                                              robot.tracking_time_constant_s)
        delay = self.detector_delay_steps if self.detector_delay_steps is not None else sensor.delay_steps
        noise = self.force_noise_std_N if self.force_noise_std_N is not None else sensor.noise_std_N
        ti = self.integral_time_s if self.integral_time_s is not None else INTEGRAL_TIME_PER_LATENCY * latency
        # Before contact the safety layer has no depth to check: the approach itself must end
        # where a press could at most have gone (the surface, then the depth limit).
        travel = self.max_approach_travel_m
        if travel is None:
            travel = robot.start_height_m + safety.max_depth_m
        n_c = self.command_delay_steps if self.command_delay_steps is not None else robot.command_delay_steps
        tau = (self.tracking_time_constant_s if self.tracking_time_constant_s is not None
               else robot.tracking_time_constant_s)
        return replace(self, period_s=period, loop_latency_s=latency, detector_delay_steps=delay,
                       force_noise_std_N=noise, integral_time_s=ti, max_approach_travel_m=travel,
                       command_delay_steps=n_c, tracking_time_constant_s=tau)


def estimate_loop_latency_s(period_s: float, command_delay_steps: int, sensor_delay_steps: int,
                            tracking_time_constant_s: float) -> float:
    """Total latency of the force loop [s]: whole-period delays, half a period of hold, the lag.

    A first-order lag of time constant τ behaves, below its corner frequency, like a delay τ;
    the zero-order hold of a sampled command adds half a period.
    """
    return (command_delay_steps + sensor_delay_steps + 0.5) * period_s + tracking_time_constant_s
