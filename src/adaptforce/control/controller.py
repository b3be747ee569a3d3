"""The hybrid adaptive force controller (paper §II-A, §II-E): modes, PID, gain cap, detector, safety.

System state
    mode (APPROACH / REGULATE / RETRACT / STOP), the PID's integral and derivative filter,
    the stiffness detector, the safety monitor's memory of the last reading.
Input
    one :class:`~adaptforce.robots.protocol.Observation` per period, the reference force r [N]
    and the measured period dt [s].
Output
    a probe velocity [m/s] (+ into the tissue), with the mode, the gain and the stiffness
    estimate it used (:class:`ControlOutput`).
Parameters
    a :class:`GainPolicy` (Kp from [r, f, ŝ]), a :class:`ControllerConfig`, a
    :class:`~adaptforce.config.SafetyConfig`.

Presets
-------
``paper``
    The paper's controller as published: eq. 2's raw stiffness ratio, the policy's Kp straight
    into a P controller (Ki = Kd = 0), no latency model.
``improved`` (default)
    The same loop with the robot's latency designed in. Everything the paper computes is
    kept (its stiffness feature, its Kp from the gain policy); what changes is a cap on the
    gain, a robust stiffness detector and a banded integral term.

    *The cap.* The probe's depth is an integrator of the commanded velocity behind a total
    latency T_d ≈ (command delay + sensor delay + ½)·period + tracking lag (from the
    scenario's ``[robot]`` and ``[sensor]``, or ``loop_latency_s`` for a real arm). A delayed
    integrator ẋ = −K·x(t − T_d) is non-oscillatory for K·T_d ≤ 1/e and stable for
    K·T_d < π/2. The controller therefore caps the velocity at ``gain_margin · Δx / T_d``,
    where Δx is the *depth* error that the force error r − f stands for, i.e. it caps
    ``Kp ≤ gain_margin / (T_d · s_sec)`` with s_sec = e/Δx the secant stiffness between f and
    r. For exponential tissue (s = β·(f + f₀)) the secant is the log-mean of s over [f, r]:
    far below r it lets the probe move fast, near r it becomes the local stiffness. The
    stiffness is an upper confidence bound (estimate + ``stiffness_confidence`` standard
    errors), so the realised loop gain is below the nominal one; ``gain_margin = 0.5`` was
    measured best across delay, noise and tissue variations (0.6 starts to overshoot).
    The policy's Kp is used whenever it is below the cap.

    *The detector.* ``exponential`` (RLS on df = β·(f + f₀)·dx, forgetting by depth) has no
    lag while the stiffness grows along a press and predicts the stiffness at r.

    *The integral.* Viscoelastic relaxation makes the force sag after a fast press and the
    moving surface disturbs it; a PI term Ki = Kp/T_i with T_i = 5·T_d, integrating only
    within ``integral_band_N`` of the reference (so that it cannot wind up during the rise),
    bounded and reset on every transition, removes both without adding overshoot.

    *The predicted error* (``error_prediction = true``, and for any policy that sets
    ``predicts_error``, such as :class:`~adaptforce.control.gains.SmithGain` or the learned
    gain). Every period the controller keeps the depth in flight — moved since the force reading
    was taken, or commanded and not yet realised (:class:`~.prediction.MotionPredictor`) — and
    the force once it has arrived, f_pred (:func:`~.prediction.predicted_force_N`). The P term
    then acts on r − f_pred: a Smith predictor on force. The delay no longer bounds the gain,
    so the latency cap gives way to a bound on the per-period loop gain,
    Kp·ŝ_upper·T ≤ ``prediction_gain_limit`` (1 = deadbeat). Policies that implement
    ``kp_state`` get the whole :class:`~adaptforce.control.gains.GainState`.

    *Who decided.* :attr:`HybridController.override_periods` counts the REGULATE periods in
    which the cap (or the bound), a module's floor or its clip, not the policy, set Kp.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from .._compat import moved_names
from ..config import RobotConfig, SafetyConfig
from ..errors import InputError
from ..robots.protocol import Observation
from .config import INTEGRAL_TIME_PER_LATENCY, PRESETS, ControllerConfig, PresetName, estimate_loop_latency_s
from .gains import FixedGain, GainPolicy, GainState, ModuleGain, StiffnessScheduledGain, TabularGain
from .modes import Mode, ModeConfig, ModeMachine, Transition
from .pid import PID, PIDGains
from .prediction import MotionPredictor, predicted_force_N
from .safety import SafetyMonitor
from .stiffness import StiffnessDetector, StiffnessLimits, make_detector

# The names that lived here before the split keep their old path, adaptforce.control.controller.
__all__ = [
    "INTEGRAL_TIME_PER_LATENCY", "PRESETS", "ControlOutput", "ControllerConfig", "FixedGain", "GainPolicy",
    "HybridController", "ModuleGain", "PresetName", "StiffnessScheduledGain", "TabularGain",
    "estimate_loop_latency_s",
]
__getattr__ = moved_names(__name__, {"gain_from_spec": "adaptforce.pipeline.gains"})


@dataclass(slots=True)
class ControlOutput:
    """What the controller decided for one period.

    Attributes
    ----------
    velocity_m_s : float
        Probe velocity command [m/s] (+ into the tissue).
    mode : Mode
        The mode after this period's transitions.
    kp : float
        The gain used [m/(N·s)] (NaN outside REGULATE).
    stiffness_N_m : float
        The stiffness estimate [N/m].
    transition_reason : str or None
        Why the mode changed this period (None if it did not).
    fault : str or None
        The safety fault seen this period, if any.
    """

    velocity_m_s: float
    mode: Mode
    kp: float
    stiffness_N_m: float
    transition_reason: str | None = None
    fault: str | None = None


class HybridController:
    """APPROACH → REGULATE ⇄ RETRACT → STOP around a PID whose Kp comes from a gain policy.

    Parameters
    ----------
    gain : GainPolicy
        Kp from [r, f, ŝ].
    config : ControllerConfig
        Use :meth:`ControllerConfig.for_scenario` to fill the robot-derived keys; unresolved
        keys take the default robot's values.
    safety : SafetyConfig
        Hard limits (the safety layer).
    """

    def __init__(self, gain: GainPolicy, config: ControllerConfig | None = None,
                 safety: SafetyConfig | None = None) -> None:
        if not callable(getattr(gain, "kp", None)):
            raise InputError(f"{type(gain).__name__} is not a gain policy (needs kp(reference_N, force_N, "
                             "stiffness_N_m))")
        cfg = (config or ControllerConfig())
        sc = self.safety_config = safety or SafetyConfig()
        if cfg.max_approach_travel_m is None:  # as resolved(), with these safety limits
            cfg = replace(cfg, max_approach_travel_m=RobotConfig().start_height_m + sc.max_depth_m)
        if None in (cfg.period_s, cfg.loop_latency_s, cfg.detector_delay_steps, cfg.force_noise_std_N,
                    cfg.integral_time_s, cfg.command_delay_steps, cfg.tracking_time_constant_s):
            cfg = cfg.resolved(None)
        if getattr(gain, "predicts_error", False) and not cfg.error_prediction:
            # A policy designed for the predicted error (such as SmithGain) is unstable on the
            # measured one: the loop it needs is part of it.
            cfg = replace(cfg, error_prediction=True)
        self.gain = gain
        self.config = cfg
        f_gate = cfg.f_max_N if cfg.f_max_N is not None else sc.f_max_N
        if cfg.f_min_N >= f_gate:
            raise InputError(f"f_min_N ({cfg.f_min_N:g}) must be below the force gate f_max_N ({f_gate:g})")
        self._vmax = min(cfg.max_velocity_m_s, sc.max_speed_m_s)
        self._v_approach = min(cfg.approach_speed_m_s, self._vmax)
        self._v_retract = min(cfg.retract_speed_m_s, self._vmax)
        self.modes = ModeMachine(ModeConfig(
            f_min_N=cfg.f_min_N, contact_lost_N=cfg.contact_lost_N, f_max_N=f_gate,
            retract_hysteresis_N=min(cfg.retract_hysteresis_N, 0.5 * f_gate),
            retract_height_m=sc.retract_height_m, retract_speed_m_s=self._v_retract,
            max_retracts=sc.max_retracts, max_approach_travel_m=cfg.max_approach_travel_m,
        ))
        self.safety = SafetyMonitor(sc, cfg.period_s)
        self.pid = PID(PIDGains(
            ki_m_per_N_s2=cfg.ki_m_per_N_s2,
            integral_time_s=cfg.integral_time_s if cfg.integral_time_s else None,
            kd_m_per_N=cfg.kd_m_per_N, derivative_filter_s=cfg.derivative_filter_s,
            output_limit_m_s=self._vmax, integral_limit_m_s=cfg.integral_limit_m_s,
            integral_band_N=cfg.integral_band_N,
        ))
        self.limits = StiffnessLimits(cfg.stiffness_min_N_m, cfg.stiffness_max_N_m, cfg.initial_stiffness_N_m)
        self.detector: StiffnessDetector = make_detector(
            cfg.detector, self.limits, delay_steps=cfg.detector_delay_steps or 0,
            min_step_m=cfg.detector_min_step_m, alpha=cfg.detector_alpha, memory_m=cfg.detector_memory_m,
            offset_N=cfg.stiffening_offset_N, noise_std_N=cfg.force_noise_std_N or 0.0)
        self._cap_gain = cfg.gain_margin / cfg.loop_latency_s if cfg.gain_margin > 0 else 0.0
        # The delay state, for the predicted error and for policies that read it.
        self.predictor = MotionPredictor(cfg.period_s, cfg.command_delay_steps, cfg.detector_delay_steps or 0,
                                         cfg.tracking_time_constant_s)
        self._predict_error = cfg.error_prediction
        self._prediction_cap = cfg.prediction_gain_limit / cfg.period_s
        kp_state, kp_source = getattr(gain, "kp_state", None), getattr(gain, "kp_source", None)
        self._kp_state = kp_state if callable(kp_state) else None
        self._kp_source = kp_source if callable(kp_source) else None
        self._needs_prediction = self._predict_error or self._kp_state is not None
        # Hot-path copies of config values (attribute lookups on a frozen dataclass add up).
        self._f0, self._f_floor = cfg.stiffening_offset_N, cfg.f_min_N
        self._z, self._prediction = cfg.stiffness_confidence, cfg.stiffness_prediction
        self.reset()

    # -- public ------------------------------------------------------------------------------

    @property
    def mode(self) -> Mode:
        return self.modes.mode

    @property
    def transitions(self) -> list[Transition]:
        """Every mode change since :meth:`reset`, with its reason."""
        return self.modes.transitions

    @property
    def retract_count(self) -> int:
        return self.modes.retract_count

    @property
    def contact_position_m(self) -> float | None:
        return self.modes.contact_position_m

    def reset(self) -> None:
        """Start over: APPROACH, empty PID, prior stiffness, fresh safety memory."""
        self.modes.reset()
        self.safety.reset()
        self.pid.reset()
        self.detector.reset()
        self.predictor.reset()
        self._last_time: float | None = None
        self._mode_time_s: float | None = None  # the mode machine's clock (see step)
        self._last_pos = 0.0
        self._last_v = 0.0
        #: REGULATE periods since reset.
        self.regulate_periods = 0
        #: REGULATE periods in which something other than the policy set Kp: the latency cap
        #: (``cap``), a module's no-stall floor (``floor``) or its trained-range clip (``clip``).
        self.override_periods: dict[str, int] = {"cap": 0, "floor": 0, "clip": 0}

    @property
    def cap_bound_periods(self) -> int:
        """REGULATE periods in which the cap lowered the policy's Kp (``override_periods["cap"]``)."""
        return self.override_periods["cap"]

    @property
    def finish_timeout_s(self) -> float:
        """Longest end-of-run retract [s] before the loop gives up on it."""
        return self.modes.config.retract_timeout_s

    def finish(self, time_s: float, position_m: float, reason: str = "end of run") -> str | None:
        """Request the end-of-run retract (to the retract height, then STOP)."""
        t = self._mode_time_s if self._mode_time_s is not None else time_s
        r = self.modes.retract(t, position_m, "finish", reason)
        if r is not None:
            self.pid.reset()
        return r

    def step(self, obs: Observation, reference_N: float, dt_s: float) -> ControlOutput:
        """One control period.

        Parameters
        ----------
        obs : Observation
            The latest reading.
        reference_N : float
            Reference force for this period [N].
        dt_s : float
            Measured period [s] since the previous reading (0 if the reading did not advance).
        """
        cfg = self.config
        modes = self.modes
        t, x, f = obs.time_s, obs.position_m, obs.force_N
        fault = self.safety.check_reading(obs, dt_s, modes.contact_position_m)
        if fault is None and not (math.isfinite(reference_N) and 0.0 < reference_N < modes.config.f_max_N):
            fault_kind, fault_msg = "command", f"reference {reference_N!r} N outside (0, {modes.config.f_max_N:g})"
        elif fault is not None:
            fault_kind, fault_msg = fault.kind, fault.message
        else:
            fault_kind, fault_msg = None, ""
        # The mode machine's deadlines (the retract timeout, the holds) run on a clock that a
        # rejected reading cannot move: the reading's time while it advances, one nominal period
        # per call while it is NaN, frozen (stale) or went backwards. Else a timestamp that jumps
        # back would shorten a retract's timeout and a NaN one would make it never expire.
        last_t = self._mode_time_s
        t_modes = t if math.isfinite(t) and (last_t is None or t > last_t) else (last_t or 0.0) + cfg.period_s
        self._mode_time_s = t_modes
        reason = modes.update(t_modes, x, f, fault_kind, fault_msg)
        if reason is not None:
            self.pid.reset()
        det = self.detector
        # The detector sees every healthy in-contact sample, also while approaching (the
        # approach press is informative: a steady, known speed); others break its chain.
        learn = fault_kind is None and f >= cfg.detector_min_force_N and modes.mode is not Mode.STOP
        s_hat = det.update(x, f, learn)
        pending = self.predictor.observe(x)
        mode = modes.mode
        kp = math.nan
        if mode is Mode.REGULATE:
            step = dt_s if dt_s > 0.0 else cfg.period_s
            # On the detector's own law: on stiffening tissue the tangent line f + ŝ·pending
            # under-predicts (and overshoots) by the curvature. Only its readers pay for the exp.
            f_pred = predicted_force_N(f, s_hat, pending, self._f0) if self._needs_prediction else f
            kp = self._gain(reference_N, f, s_hat, det, pending, f_pred)
            self.regulate_periods += 1
            v = self.pid.step(reference_N, f, kp, step,
                              reference_N - f_pred if self._predict_error else None)
        elif mode is Mode.APPROACH:
            v = self._v_approach
        elif mode is Mode.RETRACT:
            v = -self._v_retract
        else:
            v = 0.0
        cmd_fault = self.safety.check_command(v)
        if cmd_fault is not None:
            r2 = modes.retract(t_modes, x, "fault", f"safety: {cmd_fault.message}")
            if r2 is not None:
                reason = r2 if reason is None else f"{reason}; {r2}"
                self.pid.reset()
            mode = modes.mode
            v = -self._v_retract if mode is Mode.RETRACT else 0.0
            fault_kind = fault_kind or cmd_fault.kind
            fault_msg = fault_msg or cmd_fault.message
        self.predictor.command(v)
        self._last_v = v
        return ControlOutput(v, mode, kp, s_hat, reason, fault_msg if fault_kind is not None else None)

    # -- internals ---------------------------------------------------------------------------

    def _gain(self, r: float, f: float, s_hat: float, det: StiffnessDetector, pending: float,
              f_pred: float) -> float:
        source = None
        if self._kp_state is not None:
            cfg = self.config
            kp = self._kp_state(GainState(r, f, s_hat, det.upper(self._z), pending, f_pred, cfg.period_s,
                                          cfg.loop_latency_s, self._last_v))
        elif self._kp_source is not None:
            kp, source = self._kp_source(r, f, s_hat)
        else:
            kp = self.gain.kp(r, f, s_hat)
        if not kp >= 0.0:
            return math.nan  # a NaN or negative gain is a broken policy: the safety layer acts
        if source is not None:
            self.override_periods[source] += 1
        if self._predict_error:
            # With the motion in flight predicted, the delay no longer bounds the gain; the
            # per-period loop gain on the (upper-bound) stiffness does: beyond 1 the predicted
            # error overshoots, from 2 on it diverges.
            kmax = self._prediction_cap / det.upper(self._z)
            if kp > kmax:
                kp = kmax
                self._count_cap(source)
            return kp
        cap = self._cap_gain
        if cap > 0.0:
            f0 = self._f0
            f_now = f if f > self._f_floor else self._f_floor
            s_up = det.upper(self._z)
            pred = self._prediction
            if pred == "secant":
                # Depth error for exponential tissue (s ∝ f + f₀): Δx = ln((r+f₀)/(f+f₀))/β, so
                # e/Δx is the log-mean of s over [f, r]. Capping Kp·e at κ·Δx/T_d makes the
                # *depth* loop (a delayed integrator) non-oscillatory.
                a_, b_ = f_now + f0, (r if r > 0.0 else 0.0) + f0
                ratio = (b_ - a_) / (a_ * math.log(b_ / a_)) if abs(b_ - a_) > 1e-9 * a_ else 1.0
                s_cons = s_up * ratio
            elif pred == "reference" and r > f_now:
                s_cons = s_up * (r + f0) / (f_now + f0)
            else:
                s_cons = s_up
            kmax = cap / s_cons
            if kp > kmax:
                kp = kmax
                self._count_cap(source)
        return kp

    def _count_cap(self, source: str | None) -> None:
        # One decider per period: the cap, applied last, replaces a floor or clip count.
        counts = self.override_periods
        if source is not None:
            counts[source] -= 1
        counts["cap"] += 1
