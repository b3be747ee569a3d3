"""The controllers of the experiments (paper §III-C and the baselines), and how each is built.

:data:`CONTROLLERS` are the simulator's rows, in report order; :data:`HARDWARE_CONTROLLERS`
exist only on a real arm's backend. :func:`make_controller` builds a fresh controller of one
row for one press.
"""

from __future__ import annotations

from ..adaptation import AdaptationModule
from ..config import ScenarioConfig, ZoneConfig
from ..control import (
    ControllerConfig,
    FixedGain,
    HybridController,
    ModuleGain,
    StiffnessScheduledGain,
    TabularGain,
)
from ..control.force_mode import ForceModeBaseline
from ..errors import InputError
from ..robots.protocol import Robot
from ..value_iteration import PolicySet
from .baselines import TunedBaselines

#: Every controller ``evaluate`` knows, in report order.
CONTROLLERS: tuple[str, ...] = ("fixed_pi", "stiffness_sched", "oracle_vi", "module_paper", "module")

CONTROLLER_DESCRIPTIONS: dict[str, str] = {
    "fixed_pi": "fixed-gain PI: one (Kp, Ki) pair tuned once on the modeled zones by grid search, "
                "as a user without adaptation would",
    "stiffness_sched": "analytic stiffness scheduling Kp = 1/(T·ŝ) on the controller's own stiffness "
                       "estimate, T tuned by the same search",
    "oracle_vi": "tabular value-iteration policy solved on the TRUE tissue model of each zone "
                 "(an oracle: the upper bound of the paper's approach)",
    "module_paper": "the adaptation module with the paper-faithful controller preset",
    "module": "the adaptation module with the improved default controller",
    "ur_force_mode": "UR's own forceMode pressing with the reference in REGULATE (approach, retract and "
                     "safety of the hybrid controller); UR arms only",
}

#: Controllers that exist only on a real arm's backend (the backend each needs).
HARDWARE_CONTROLLERS: dict[str, str] = {"ur_force_mode": "ur"}

#: What ``evaluate`` runs on a real arm unless told otherwise: the paper's controller with the
#: improved preset. The baselines need tuning (many presses on a person) and the oracle needs the
#: true tissue model, which nobody has for a real arm.
HARDWARE_DEFAULT_CONTROLLERS: tuple[str, ...] = ("module",)


def make_controller(name: str, zone: ZoneConfig, scenario: ScenarioConfig, *, module: AdaptationModule | None,
                    tuned: TunedBaselines, oracle: PolicySet | None,
                    robot: Robot | None = None) -> HybridController | ForceModeBaseline:
    """A fresh controller of row ``name`` for one press on ``zone``.

    Parameters
    ----------
    module : AdaptationModule, optional
        The module of ``module``/``module_paper``.
    tuned : TunedBaselines
        The gains of ``fixed_pi``/``stiffness_sched``.
    oracle : PolicySet, optional
        The policies of ``oracle_vi`` (solved on the true models).
    robot : Robot, optional
        The connected arm (``ur_force_mode`` drives the UR's own force mode).

    Raises
    ------
    InputError
        If ``name`` is no known controller.
    """
    safety = scenario.safety
    if name == "fixed_pi":
        # A plain PI: no latency cap (that would make it adaptive); Ki = Kp/T_i fixed.
        ti = tuned.fixed_integral_time_s
        ki = tuned.fixed_kp_m_per_N_s / ti if ti > 0 else 0.0
        cfg = ControllerConfig.for_scenario(scenario, gain_margin=0.0, integral_time_s=0.0, ki_m_per_N_s2=ki)
        return HybridController(FixedGain(tuned.fixed_kp_m_per_N_s), cfg, safety)
    if name == "stiffness_sched":
        cfg = ControllerConfig.for_scenario(scenario, gain_margin=0.0,
                                            integral_time_s=tuned.schedule_integral_time_s)
        return HybridController(StiffnessScheduledGain(tuned.schedule_time_constant_s), cfg, safety)
    if name == "oracle_vi":
        return HybridController(TabularGain(oracle, zone.name), ControllerConfig.for_scenario(scenario), safety)
    if name == "module_paper":
        paper = ControllerConfig.preset_values("paper")
        return HybridController(ModuleGain(module), ControllerConfig.for_scenario(scenario, **paper), safety)
    if name == "module":
        return HybridController(ModuleGain(module), ControllerConfig.for_scenario(scenario), safety)
    if name == "ur_force_mode":
        return ForceModeBaseline(robot, ControllerConfig.for_scenario(scenario), safety)
    raise InputError(f"unknown controller {name!r} (choose from: {', '.join(CONTROLLERS)})")
