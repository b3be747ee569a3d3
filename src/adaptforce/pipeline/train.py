"""The ``adaptforce train`` step: ``policies.npz`` → ``module.json`` + the training figures."""

from __future__ import annotations

import dataclasses
import itertools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..adaptation import LozoResult, TrainConfig, TrainResult, _fit, build_dataset
from ..adaptation.training import _fit_with_lozo
from ..artifacts import check_output_file
from ..budget import Estimate
from ..plots import training as plots
from ..progress import ProgressFn
from ..tissue import stiffening_offset_N
from ..value_iteration import PolicySet, load_policies


@dataclass
class TrainingRun:
    """What :func:`train_from_file` did: the result, LOZO runs, and the files it wrote."""

    result: TrainResult
    lozo: list[LozoResult]
    module_path: Path
    figures: list[Path]
    lozo_note: str | None = None


# Measured (two cores): about 0.3 µs per row and epoch on the default 3-6-3-1 network and 123k
# rows, and about 0.5 ms per update whatever the rows (small sets are dominated by it); a wider
# network costs more per parameter. Rounded up.
ROW_EPOCH_COST_S = 2e-7
ROW_EPOCH_COST_S_PER_PARAMETER = 4e-9
UPDATE_COST_S = 5e-4


def estimate_training(rows: int, config: TrainConfig, *, runs: int = 1) -> Estimate:
    """The wall time of a training before it starts.

    Parameters
    ----------
    rows : int
        Training rows (one per zone, reference and depth of the policies).
    config : TrainConfig
        Its ``epochs``, ``micro_batches`` (updates per epoch) and ``hidden`` widths set the cost.
    runs : int
        Trainings run together (1 + the leave-one-zone-out runs).
    """
    widths = (3, *config.hidden, 1)
    params = sum((a + 1) * b for a, b in itertools.pairwise(widths))
    per_epoch = (rows * (ROW_EPOCH_COST_S + ROW_EPOCH_COST_S_PER_PARAMETER * params)
                 + config.micro_batches * UPDATE_COST_S)
    return Estimate(f"training of {runs} network(s) of {params} parameters on {rows:,} rows for {config.epochs} "
                    "epochs", wall_s=per_epoch * config.epochs * runs, fix="fewer --epochs or a smaller --hidden")


def train_from_file(
    policies: str | Path | PolicySet,
    out_path: str | Path,
    config: TrainConfig | None = None,
    *,
    figures: bool = True,
    progress: ProgressFn | None = None,
    source: str | None = None,
    allow_large: bool = False,
) -> TrainingRun:
    """Load ``policies.npz`` (or take a loaded PolicySet), train, evaluate, and write
    ``module.json`` and figures beside it.

    Figures (PNG, named after ``out_path``'s stem): ``<stem>_train_loss.png`` (loss curves),
    ``<stem>_train_kp.png`` (network Kp(x) over the value-iteration Kp(x) for a few references
    per zone) and, with ``config.leave_one_zone_out``, ``<stem>_train_lozo.png``. ``source``
    names the policies in ``module.json`` (default: the file name). ``allow_large`` runs a
    training above :data:`~adaptforce.budget.DEFAULT_BUDGET` (:func:`estimate_training`).

    Raises
    ------
    InputError / ArtifactError
        On a bad policies file, an unusable output path, bad settings, or a training above the
        budget without ``allow_large``.
    """
    cfg = config or TrainConfig()
    stem = Path(out_path).with_suffix("")
    figs = [Path(f"{stem}_train_{kind}.png") for kind in ("loss", "kp", "lozo")] if figures else []
    out = check_output_file(out_path, example="module.json", figures=figs)
    policy_set = policies if isinstance(policies, PolicySet) else load_policies(policies)
    dataset = build_dataset(policy_set)
    with_lozo = cfg.leave_one_zone_out and len(dataset.present_zones) >= 2
    runs = 1 + (len(dataset.present_zones) if with_lozo else 0)
    estimate_training(len(dataset), cfg, runs=runs).check(allow=allow_large)
    lozo: list[LozoResult] = []
    note = None
    if with_lozo:
        # The main run and the leave-one-zone-out runs train together, in one program.
        result, lozo = _fit_with_lozo(dataset, cfg, progress)
    else:
        result = _fit(dataset, cfg, progress=progress, label="all zones")
        if cfg.leave_one_zone_out:
            note = "leave-one-zone-out needs at least two zones with usable policies"
    evaluation: dict[str, Any] = {"zones": [f.as_dict() for f in result.zone_fits]}
    if lozo:
        evaluation["leave_one_zone_out"] = [r.as_dict() for r in lozo]
    if source is None:
        source = "PolicySet" if isinstance(policies, PolicySet) else Path(policies).name
    training = {**result.module.training, "source": source}
    # The tissue the policies were solved on: the controller's detector assumes its stiffness law.
    training["tissue_offset_N"] = stiffening_offset_N(policy_set.models)
    module = dataclasses.replace(result.module, training=training, evaluation=evaluation)
    result.module = module
    module_path = module.save(out)
    written: list[Path] = []
    if figures:
        stem = out.with_suffix("")
        written.append(plots.plot_loss_curves(result, lozo, Path(f"{stem}_train_loss.png")))
        written.append(plots.plot_policy_fit(module, dataset, Path(f"{stem}_train_kp.png")))
        if lozo:
            written.append(plots.plot_lozo(lozo, dataset, Path(f"{stem}_train_lozo.png")))
    return TrainingRun(result=result, lozo=lozo, module_path=module_path, figures=written, lozo_note=note)
