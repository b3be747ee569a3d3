"""The solve step: ``models.json`` → ``policies.npz`` + Fig. 7 (the optimal Kp(x) policies)."""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass
from pathlib import Path

from ..artifacts import check_output_file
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


def solve_and_save(
    models_path: str | Path,
    out_path: str | Path,
    *,
    config: SolveConfig | str | Path | None = None,
    plot: bool = True,
    progress: ProgressFn | None = None,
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

    Raises
    ------
    InputError
        A missing or malformed ``models.json`` or config (naming the file and the key).
    """
    out = check_output_file(out_path, example="policies.npz",
                            figures=(Path(out_path).with_suffix(".png"),) if plot else ())
    cfg = config if isinstance(config, SolveConfig) else SolveConfig.load(config)
    zone_models = load_models(models_path)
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
