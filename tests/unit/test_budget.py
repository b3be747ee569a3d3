"""Job budgets (issue 11): an estimate before a long or large job, a refusal above the limit that
gives the estimate and the option that allows it, and the estimates' arithmetic."""

from __future__ import annotations

import pytest

from adaptforce.budget import DEFAULT_BUDGET, Budget, Estimate, format_bytes, format_duration
from adaptforce.config import load_scenario
from adaptforce.errors import InputError
from adaptforce.pipeline.run import LOG_BYTES_PER_PERIOD, estimate_session
from adaptforce.pipeline.solve import MEMORY_BYTES_PER_CELL, SWEEP_COST_S_PER_CELL, estimate_solve
from adaptforce.value_iteration import SolveConfig


@pytest.mark.parametrize(("seconds", "text"), [(40, "40 s"), (600, "10 min"), (7200, "2.0 h"),
                                                (86400 * 30, "30 days"), (float("inf"), "forever")])
def test_format_duration(seconds: float, text: str) -> None:
    assert format_duration(seconds) == text


@pytest.mark.parametrize(("n", "text"), [(512, "512 B"), (3 * 2**20, "3.0 MiB"), (1.5 * 2**30, "1.5 GiB"),
                                          (2**41, "2.0 TiB")])
def test_format_bytes(n: float, text: str) -> None:
    assert format_bytes(n) == text


def test_a_job_within_the_budget_passes_and_one_above_it_is_refused_with_the_estimate() -> None:
    Estimate("small", wall_s=10.0, memory_bytes=1e6).check()
    with pytest.raises(InputError) as info:
        Estimate("big job", wall_s=3 * 3600.0, memory_bytes=8 * 2.0**30, fix="fewer seeds").check()
    message = str(info.value)
    assert message.startswith("big job: about 3.0 h and 8.0 GiB")
    assert "2.0 h of wall time and 4.0 GiB of memory" in message
    assert "--allow-large" in message and "fewer seeds" in message
    Estimate("big job", wall_s=3 * 3600.0).check(allow=True)  # asked for: it runs
    # A NaN estimate is never "within" a limit.
    with pytest.raises(InputError):
        Estimate("unknown", wall_s=float("nan")).check()
    with pytest.raises(InputError, match="limit of 60 s of wall time"):
        Estimate("one", wall_s=61.0).check(budget=Budget(max_wall_s=60.0))


def test_the_solve_estimate_is_cells_times_sweeps() -> None:
    cfg = SolveConfig()
    e = estimate_solve(cfg, n_zones=3)
    cells = cfg.grid.x_points * cfg.grid.kp_points
    problems = 3 * len(cfg.solver.references_N)
    assert e.wall_s == pytest.approx(problems * cfg.solver.max_iterations * cells * SWEEP_COST_S_PER_CELL)
    assert e.memory_bytes == pytest.approx(cells * MEMORY_BYTES_PER_CELL)
    e.check()  # the paper's default solve is within the budget
    assert e.wall_s < DEFAULT_BUDGET.max_wall_s


def test_the_run_estimate_grows_with_the_duration_and_is_real_time_on_an_arm() -> None:
    scen = load_scenario()
    periods = 60.0 / scen.robot.period_s
    sim = estimate_session(scen, 60.0)
    arm = estimate_session(scen, 60.0, backend="ur")
    assert sim.memory_bytes == pytest.approx(periods * LOG_BYTES_PER_PERIOD) == arm.memory_bytes
    assert arm.wall_s == 60.0 and sim.wall_s < arm.wall_s
    with pytest.raises(InputError, match="shorter --duration-s"):
        estimate_session(scen, 3 * 3600.0, backend="ur").check()
