"""The solve step: ``models.json`` → ``policies.npz`` + Fig. 7 (the optimal Kp(x) policies)."""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass
from pathlib import Path

from ..artifacts import check_output_file
from ..budget import Estimate
from ..plots.policies import plot_policies
from ..progress import ProgressFn
from ..tissue import load_models
from ..value_iteration import PolicySet, SolveConfig, UnreachableReferenceWarning, solve_policies


@dataclass
class SolveOutput:
    """What :func:`solve_and_save` produced.

    Attributes
    ----------
    policy_set : PolicySet
    policies_path : Path
        The ``policies.npz`` written.
    figure_path : Path or None
        The Fig. 7 PNG beside it (``policies.npz`` → ``policies.png``).
    warnings : list of str
        One message per zone that cannot reach some references, with the fix.
    elapsed_s : float
        Wall time of the solve alone [s].
    """

    policy_set: PolicySet
    policies_path: Path
    figure_path: Path | None
    warnings: list[str]
    elapsed_s: float


# Measured on the default and a 4001 × 4001 grid (two cores): about 1.1 ns per grid cell and
# Bellman sweep, and 56 bytes per cell at the peak; rounded up.
SWEEP_COST_S_PER_CELL = 1.5e-9
MEMORY_BYTES_PER_CELL = 64.0


def estimate_solve(config: SolveConfig, n_zones: int) -> Estimate:
    """The size of a solve, before it runs: wall time at ``max_iterations`` sweeps, and memory.

    Parameters
    ----------
    config : SolveConfig
    n_zones : int
        Zones to solve (one problem per zone and reference).

    Returns
    -------
    Estimate
        ``wall_s`` is the worst case (every problem runs ``max_iterations`` sweeps; a solve
        usually converges in tens of sweeps); ``memory_bytes`` the peak of the solver's arrays.
    """
    g, s = config.grid, config.solver
    cells = float(g.x_points) * float(g.kp_points)
    problems = n_zones * len(s.references_N)
    wall = problems * s.max_iterations * cells * SWEEP_COST_S_PER_CELL
    return Estimate(f"solve of {n_zones} zone(s) × {len(s.references_N)} references on a {g.x_points} × "
                    f"{g.kp_points} grid, up to {s.max_iterations} sweeps each", wall_s=wall,
                    memory_bytes=cells * MEMORY_BYTES_PER_CELL,
                    fix="[grid] x_points/kp_points or [solver] max_iterations")


def solve_and_save(
    models_path: str | Path,
    out_path: str | Path,
    *,
    config: SolveConfig | str | Path | None = None,
    plot: bool = True,
    progress: ProgressFn | None = None,
    allow_large: bool = False,
) -> SolveOutput:
    """Load ``models.json``, solve every policy, write ``policies.npz`` and the Fig. 7 PNG beside it.

    Parameters
    ----------
    models_path : str or Path
        ``models.json`` from ``adaptforce fit`` (DESIGN.md §4.5).
    out_path : str or Path
        ``policies.npz`` to write (atomically).
    config : SolveConfig, or the path of a solve TOML, optional
        Default: the paper's settings.
    plot : bool
        Also draw Fig. 7 (``out_path`` with the suffix ``.png``).
    progress : callable ``(done, total, message)``, optional
    allow_large : bool
        Run a solve above :data:`~adaptforce.budget.DEFAULT_BUDGET` (:func:`estimate_solve`).

    Raises
    ------
    InputError
        A missing or malformed ``models.json`` or config (naming the file and the key), or a
        solve above the budget without ``allow_large``.
    """
    out = check_output_file(out_path, example="policies.npz",
                            figures=(Path(out_path).with_suffix(".png"),) if plot else ())
    cfg = config if isinstance(config, SolveConfig) else SolveConfig.load(config)
    zone_models = load_models(models_path)
    estimate_solve(cfg, len(zone_models)).check(allow=allow_large)
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UnreachableReferenceWarning)  # reported in the output instead
        policy_set = solve_policies(zone_models, cfg, progress)
    elapsed = time.perf_counter() - start
    policy_set.save(out)
    figure = None
    if plot:
        figure = plot_policies(policy_set, out.with_suffix(".png"))
    return SolveOutput(policy_set, out, figure, policy_set.unreachable_messages(), elapsed)
