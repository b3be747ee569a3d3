"""The ``adaptforce learn`` step: train the learned controller in closed loop → ``learned_gain.json``.

The learned controller is the improved loop with the predicted error (a Smith predictor on
force) whose per-period loop gain comes from a network trained on the closed loop itself, over
a broad distribution of simulated tissue and robots
(:func:`adaptforce.adaptation.closed_loop.train_closed_loop`). The scenario gives the
controller's settings (its ``[controller]`` section: detector, integral band, the safety bound)
and the control period; the worlds it trains on are drawn around them, not taken from the
scenario's zones, so that the policy is not tuned to any one tissue.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from ..adaptation.closed_loop import ClosedLoopConfig, ClosedLoopResult, ControllerConstants, train_closed_loop
from ..artifacts import check_output_file
from ..budget import Estimate
from ..config import ScenarioConfig, load_scenario
from ..control import ControllerConfig
from ..plots import learned as plots
from ..progress import ProgressFn

__all__ = ["LearnRun", "check_output", "learn"]


@dataclass
class LearnRun:
    """What :func:`learn` did.

    Attributes
    ----------
    result : ClosedLoopResult
        The policy, its training history and its check against constant gains.
    policy_path : Path
        ``learned_gain.json``.
    figures : list of Path
        ``<stem>_learning.png`` (training curve) and ``<stem>_gain.png`` (the learned loop gain).
    """

    result: ClosedLoopResult
    policy_path: Path
    figures: list[Path]


def check_output(out_path: str | Path, *, figures: bool = True) -> Path:
    """The output path of :func:`learn`, checked before any work: a file name in a folder that
    is (or can be) one, and not the name of one of its figures.

    Raises
    ------
    InputError
        If it is a folder, lies under a file, or would be overwritten by a figure.
    """
    stem = Path(out_path).with_suffix("")
    figs = (Path(f"{stem}_learning.png"), Path(f"{stem}_gain.png")) if figures else ()
    return check_output_file(out_path, example="learned_gain.json", figures=figs)


# Measured on the default network (two cores): about 0.8 µs of wall time per simulated world
# and control period of the batched closed-loop model. Rounded up.
WORLD_PERIOD_COST_S = 1.5e-6


def estimate_learning(config: ClosedLoopConfig, period_s: float) -> Estimate:
    """The wall time of :func:`learn` before it starts: every update simulates ``2·pairs × worlds``
    presses of ``duration_s``, and the final check ``eval_worlds`` presses per controller."""
    periods = config.duration_s / period_s
    presses = config.iterations * 2 * config.pairs * config.worlds + 2 * config.eval_worlds
    return Estimate(f"learning: {config.iterations} updates, {presses:,} simulated presses",
                    wall_s=presses * periods * WORLD_PERIOD_COST_S, fix="fewer --iterations")


def learn(scenario: ScenarioConfig | str | Path | None, out_path: str | Path,
          config: ClosedLoopConfig | None = None, *, figures: bool = True,
          progress: ProgressFn | None = None, allow_large: bool = False) -> LearnRun:
    """Train the learned controller for a scenario's controller and robot period; write it.

    Parameters
    ----------
    scenario : ScenarioConfig, path or None
        Its ``[controller]`` and ``[robot] period_s`` (None: the built-in default).
    out_path : path
        Where to write ``learned_gain.json`` (checked before any work).
    config : ClosedLoopConfig, optional
        Network, optimiser and world distribution (default :class:`ClosedLoopConfig`; its
        ``ranges.period_s`` is replaced by the scenario's control period).
    figures : bool
        Also draw the training curve and the learned gain beside the file.
    progress : callable (done, total, message), optional
    allow_large : bool
        Run a training above :data:`~adaptforce.budget.DEFAULT_BUDGET` (:func:`estimate_learning`).

    Raises
    ------
    InputError
        On a bad output path, a controller the model does not reproduce, or a training above
        the budget without ``allow_large``.
    """
    scen = scenario if isinstance(scenario, ScenarioConfig) else load_scenario(scenario)
    out = check_output(out_path, figures=figures)
    cfg = config or ClosedLoopConfig()
    cfg = dataclasses.replace(cfg, ranges=dataclasses.replace(cfg.ranges, period_s=scen.robot.period_s))
    estimate_learning(cfg, scen.robot.period_s).check(allow=allow_large)
    consts = ControllerConstants.from_config(ControllerConfig.for_scenario(scen, error_prediction=True))
    result = train_closed_loop(cfg, consts=consts, progress=progress)
    out.parent.mkdir(parents=True, exist_ok=True)
    path = result.policy.save(out)
    written: list[Path] = []
    if figures:
        stem = out.with_suffix("")
        written.append(plots.plot_learning_curve(result.loss_history, Path(f"{stem}_learning.png")))
        written.append(plots.plot_learned_gain(result.policy, Path(f"{stem}_gain.png"),
                                               period_s=scen.robot.period_s))
    return LearnRun(result=result, policy_path=path, figures=written)
