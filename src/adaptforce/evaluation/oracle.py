"""The ``oracle_vi`` controller's policies: value iteration on the TRUE tissue model of every zone.

Nobody has the true model of a person's tissue; the simulator does. The oracle is therefore
the upper bound of the paper's approach (a perfect tissue fit), not a controller a user can run.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from ..config import ScenarioConfig, from_mapping
from ..progress import ProgressFn
from ..tissue import TissueModel, ZoneModel
from ..value_iteration import PolicySet, SolveConfig, solve_policies

#: The oracle's value iteration: the paper's cost and time step on a coarser grid (401 depths,
#: 400 gains up to 0.1 m/(N·s), which covers every gain a delayed 100 Hz loop can use), solved
#: at exactly the test references so that no interpolation in r is needed. The depth range is
#: the paper's 20 mm, widened when a zone needs more to reach 1.25 × the largest reference
#: (never beyond the safety depth limit).
ORACLE_GRID: dict[str, Any] = {"x_min_m": 0.0, "x_max_m": 0.02, "x_points": 401,
                               "kp_min": 0.0, "kp_max": 0.1, "kp_points": 400}


def oracle_depth_m(scenario: ScenarioConfig, references_N: Sequence[float]) -> float:
    """The depth range [m] of the oracle's grid: 20 mm, or what the zones need (see :data:`ORACLE_GRID`)."""
    need = 0.0
    for z in scenario.zones:
        fm = z.force_model
        x = float(TissueModel(fm.a, fm.b, fm.c).depth_at_force(1.25 * max(references_N)))
        if math.isfinite(x):
            need = max(need, x)
    return float(min(max(ORACLE_GRID["x_max_m"], need), scenario.safety.max_depth_m))


def oracle_solve_grid(scenario: ScenarioConfig, references_N: Sequence[float],
                grid: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The ``[grid]`` table the oracle solves on: ``grid`` if given, else :data:`ORACLE_GRID`
    with its depth range widened to the world (:func:`oracle_depth_m`)."""
    return dict(grid) if grid is not None else {**ORACLE_GRID, "x_max_m": oracle_depth_m(scenario, references_N)}


def solve_oracle_policies(scenario: ScenarioConfig, references_N: Sequence[float], *,
                          grid: Mapping[str, Any] | None = None, progress: ProgressFn | None = None) -> PolicySet:
    """Value-iteration policies on the TRUE elastic response of every zone of ``scenario``.

    Parameters
    ----------
    scenario : ScenarioConfig
    references_N : sequence of float
        References to solve for [N].
    grid : mapping, optional
        The ``[grid]`` table of the solve config (default :data:`ORACLE_GRID`, depth range
        widened to the world).

    Returns
    -------
    PolicySet
    """
    models = [
        ZoneModel(name=z.name, model=TissueModel(z.force_model.a, z.force_model.b, z.force_model.c),
                  modeled=z.modeled, metadata={"source": "scenario (true elastic response)"})
        for z in scenario.zones
    ]
    cfg = from_mapping(
        SolveConfig,
        {"grid": oracle_solve_grid(scenario, references_N, grid),
         "solver": {"references_N": sorted({float(r) for r in references_N})}},
        where="oracle solve config:",
    )
    return solve_policies(models, cfg, progress=progress)
