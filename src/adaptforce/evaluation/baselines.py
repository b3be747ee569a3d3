"""The two non-learning baselines' gains: the documented search that tunes them, its outcome,
and reading that outcome back from a previous evaluation.

``fixed_pi`` (one PI gain pair) and ``stiffness_sched`` (Kp = 1/(T·ŝ)) are tuned once, by grid
search on the modeled zones (:class:`TuningConfig`, :func:`tune_baselines`); the winners are a
:class:`TunedBaselines`, recorded in ``evaluation.json`` (:func:`baseline_parameters`) and read
back by :func:`load_tuned_baselines` (to run the baselines on a real arm without tuning there).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..artifacts import read_json
from ..config import ScenarioConfig
from ..control import ControllerConfig, FixedGain, HybridController, StiffnessScheduledGain
from ..errors import InputError
from ..robots.protocol import Robot
from .metrics import EpisodeMetrics
from .press import run_press


@dataclass(frozen=True)
class TuningConfig:
    """The documented search that tunes the two non-learning baselines.

    A user without adaptation tunes one gain on the zones they have: here, every modeled
    zone at the smallest and largest test reference, on tuning seeds that are not test
    seeds. Each candidate is scored by its worst press (a gain must be safe on every zone):

        J = max over presses of [settling time (2·duration if never settled)
                                 + overshoot_weight_s_per_N · overshoot
                                 + retract_penalty_s · retracts]

    and the candidate with the smallest J wins.

    Attributes
    ----------
    kp_min, kp_max : float
        Range of the fixed Kp grid [m/(N·s)], log-spaced with ``kp_points`` points.
    integral_times_s : tuple of float
        Candidate integral times T_i [s] (Ki = Kp/T_i; 0 = no integral term), for both baselines.
    time_constant_min_s, time_constant_max_s : float
        Range of the log-spaced T grid [s] of the stiffness scheduling, ``time_constant_points``.
    seeds : tuple of int
        Simulator seeds of the tuning presses (kept apart from the test seeds).
    overshoot_weight_s_per_N, retract_penalty_s : float
        Weights of the score [s/N], [s].
    """

    kp_min: float = 2e-4
    kp_max: float = 2e-2
    kp_points: int = 9
    integral_times_s: tuple[float, ...] = (0.0, 0.05, 0.2, 1.0)
    time_constant_min_s: float = 0.03
    time_constant_max_s: float = 0.6
    time_constant_points: int = 9
    seeds: tuple[int, ...] = (1000,)
    overshoot_weight_s_per_N: float = 1.0
    retract_penalty_s: float = 5.0

    def kp_grid(self) -> NDArray[np.float64]:
        return np.geomspace(self.kp_min, self.kp_max, self.kp_points)

    def time_constant_grid(self) -> NDArray[np.float64]:
        return np.geomspace(self.time_constant_min_s, self.time_constant_max_s, self.time_constant_points)

    def press_score(self, m: EpisodeMetrics, duration_s: float) -> float:
        settle = m.settling_time_s if m.settling_time_s is not None else 2.0 * duration_s
        return settle + self.overshoot_weight_s_per_N * m.overshoot_N + self.retract_penalty_s * m.retract_count


QUICK_TUNING = TuningConfig(kp_points=5, integral_times_s=(0.2,), time_constant_points=5)


@dataclass(frozen=True)
class TunedBaselines:
    """The outcome of the baseline search (kept in ``evaluation.json``).

    Attributes
    ----------
    fixed_kp_m_per_N_s, fixed_integral_time_s : float
        The fixed-gain PI's pair: Kp [m/(N·s)] and T_i [s] (Ki = Kp/T_i; 0 = no integral).
    schedule_time_constant_s, schedule_integral_time_s : float
        The stiffness scheduling's T [s] and T_i [s].
    fixed_score_s, schedule_score_s : float
        The winning worst-press scores J [s] (see :class:`TuningConfig`).
    fixed_candidates, schedule_candidates : list of dict
        Every candidate with its score, for the record.
    """

    fixed_kp_m_per_N_s: float = math.nan
    fixed_integral_time_s: float = 0.0
    fixed_score_s: float = math.nan
    schedule_time_constant_s: float = math.nan
    schedule_integral_time_s: float = 0.0
    schedule_score_s: float = math.nan
    fixed_candidates: tuple[dict[str, float], ...] = ()
    schedule_candidates: tuple[dict[str, float], ...] = ()


def load_tuned_baselines(path: str | Path) -> TunedBaselines:
    """The baseline gains of a previous evaluation: its ``evaluation.json`` (or its folder).

    Use it to run ``fixed_pi``/``stiffness_sched`` on a real arm with the gains a simulator
    evaluation tuned, instead of tuning on the arm (many presses on a person).

    Raises
    ------
    InputError
        If the file is missing or malformed, or holds neither baseline's gains.
    """
    p = Path(path)
    if p.is_dir():
        p = p / "evaluation.json"
    data = read_json(p, schema_version=1, kind="evaluation.json")
    ctl = data.get("controllers") if isinstance(data, dict) else None
    if not isinstance(ctl, dict):
        raise InputError(f"{p}: evaluation.json has no 'controllers' table")
    fixed, sched = ctl.get("fixed_pi") or {}, ctl.get("stiffness_sched") or {}
    if not fixed and not sched:
        raise InputError(f"{p}: this evaluation ran neither fixed_pi nor stiffness_sched: no tuned gains in it")

    def num(table: Mapping[str, Any], key: str, default: float) -> float:
        v = table.get(key, default)
        if v is None:
            return math.nan
        if not isinstance(v, int | float) or isinstance(v, bool):
            raise InputError(f"{p}: controllers.{key} = {v!r} is not a number")
        return float(v)

    return TunedBaselines(
        fixed_kp_m_per_N_s=num(fixed, "kp_m_per_N_s", math.nan),
        fixed_integral_time_s=num(fixed, "integral_time_s", 0.0),
        fixed_score_s=num(fixed, "tuning_score_s", math.nan),
        schedule_time_constant_s=num(sched, "time_constant_s", math.nan),
        schedule_integral_time_s=num(sched, "integral_time_s", 0.0),
        schedule_score_s=num(sched, "tuning_score_s", math.nan),
    )


def baseline_parameters(names: Sequence[str], tuned: TunedBaselines) -> dict[str, dict[str, Any]]:
    """The gains of the baselines among ``names``, as ``evaluation.json`` records them under
    ``controllers`` (what :func:`load_tuned_baselines` reads back)."""
    out: dict[str, dict[str, Any]] = {}
    if "fixed_pi" in names:
        ti = tuned.fixed_integral_time_s
        out["fixed_pi"] = {"kp_m_per_N_s": tuned.fixed_kp_m_per_N_s, "integral_time_s": ti,
                           "ki_m_per_N_s2": tuned.fixed_kp_m_per_N_s / ti if ti > 0 else 0.0,
                           "tuning_score_s": tuned.fixed_score_s}
    if "stiffness_sched" in names:
        out["stiffness_sched"] = {"time_constant_s": tuned.schedule_time_constant_s,
                                  "integral_time_s": tuned.schedule_integral_time_s,
                                  "tuning_score_s": tuned.schedule_score_s}
    return out


def _no_tick(message: str) -> None:
    """The default per-press observer of the search: report nothing."""


def tune_baselines(scenario: ScenarioConfig, tuning: TuningConfig, which: Sequence[str], *,
                   robot: Robot | None = None, tick: Callable[[str], None] = _no_tick) -> TunedBaselines:
    """Grid search of the two baselines on the modeled zones (see :class:`TuningConfig`).

    Parameters
    ----------
    scenario : ScenarioConfig
    tuning : TuningConfig
    which : sequence of str
        The controllers to tune: ``fixed_pi`` and/or ``stiffness_sched`` (others are ignored).
    robot : Robot, optional
        Press with this connected arm instead of a fresh simulator per press.
    tick : callable (message), optional
        Called after every press (:func:`tuning_presses` of them) with ``"tuning <candidate>"``.
    """
    zones = scenario.modeled_zones or scenario.zones  # no modeled zone: tune on what there is
    refs = sorted({min(scenario.test.references_N), max(scenario.test.references_N)})
    duration = scenario.test.duration_s

    def score(make: Callable[[], HybridController], label: str) -> float:
        worst = -math.inf
        for zone in zones:
            for r in refs:
                for seed in tuning.seeds:
                    ctl = make()
                    _, m = run_press(scenario, zone, r, seed, ctl, robot=robot)
                    worst = max(worst, tuning.press_score(m, duration))
                    tick(f"tuning {label}")
        return worst

    fixed: list[dict[str, float]] = []
    for kp in tuning.kp_grid() if "fixed_pi" in which else ():
        for ti in tuning.integral_times_s:
            ki = kp / ti if ti > 0 else 0.0
            cfg = ControllerConfig.for_scenario(scenario, gain_margin=0.0, integral_time_s=0.0, ki_m_per_N_s2=ki)
            j = score(lambda kp=kp, cfg=cfg: HybridController(FixedGain(float(kp)), cfg, scenario.safety),
                      f"fixed-gain PI Kp={kp:.2g} Ti={ti:g}")
            fixed.append({"kp_m_per_N_s": float(kp), "integral_time_s": float(ti), "score_s": j})
    sched: list[dict[str, float]] = []
    for tc in tuning.time_constant_grid() if "stiffness_sched" in which else ():
        for ti in tuning.integral_times_s:
            cfg = ControllerConfig.for_scenario(scenario, gain_margin=0.0, integral_time_s=float(ti))
            j = score(lambda tc=tc, cfg=cfg: HybridController(StiffnessScheduledGain(float(tc)), cfg,
                                                              scenario.safety),
                      f"stiffness scheduling T={tc:.2g} Ti={ti:g}")
            sched.append({"time_constant_s": float(tc), "integral_time_s": float(ti), "score_s": j})
    nan = {"kp_m_per_N_s": math.nan, "time_constant_s": math.nan, "integral_time_s": 0.0, "score_s": math.nan}
    bf = min(fixed, key=lambda c: c["score_s"]) if fixed else nan
    bs = min(sched, key=lambda c: c["score_s"]) if sched else nan
    return TunedBaselines(
        fixed_kp_m_per_N_s=bf["kp_m_per_N_s"], fixed_integral_time_s=bf["integral_time_s"],
        fixed_score_s=bf["score_s"], schedule_time_constant_s=bs["time_constant_s"],
        schedule_integral_time_s=bs["integral_time_s"], schedule_score_s=bs["score_s"],
        fixed_candidates=tuple(fixed), schedule_candidates=tuple(sched),
    )


def tuning_presses(scenario: ScenarioConfig, tuning: TuningConfig, controllers: Sequence[str]) -> int:
    """How many presses :func:`tune_baselines` makes for ``controllers``."""
    zones = len(scenario.modeled_zones or scenario.zones)
    refs = len({min(scenario.test.references_N), max(scenario.test.references_N)})
    per = zones * refs * len(tuning.seeds) * len(tuning.integral_times_s)
    n = 0
    if "fixed_pi" in controllers:
        n += per * tuning.kp_points
    if "stiffness_sched" in controllers:
        n += per * tuning.time_constant_points
    return n
