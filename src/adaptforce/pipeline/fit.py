"""Pipeline step: indentation CSVs → ``models.json`` + Fig. 6 (the tissue fits)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from ..artifacts import check_output_file
from ..indentation.fit import AveragedCurve, average_indentation, fit_zone_model, read_indentation_files
from ..plots.tissue import plot_tissue_fits
from ..progress import ProgressFn, no_progress
from ..tissue import ZoneModel, save_models

__all__ = ["FitOutput", "fit_and_save"]


@dataclass(frozen=True)
class FitOutput:
    """What :func:`fit_and_save` wrote."""

    zone_models: list[ZoneModel]
    curves: list[AveragedCurve]
    models_path: Path
    figure_path: Path | None


def fit_and_save(
    csv_paths: Sequence[str | Path],
    out_path: str | Path,
    *,
    plot: bool = True,
    n_points: int = 200,
    progress: ProgressFn | None = None,
) -> FitOutput:
    """Fit every CSV, write ``models.json`` to ``out_path`` and the Fig. 6 plot beside it.

    The figure goes to ``out_path`` with the suffix ``.png`` (``models.json`` → ``models.png``).
    """
    report = progress or no_progress
    out = check_output_file(out_path, example="models.json",
                            figures=(Path(out_path).with_suffix(".png"),) if plot else ())
    datas = read_indentation_files(csv_paths)
    models, curves = [], []
    report(0, len(datas), "")
    for i, d in enumerate(datas):
        curve = average_indentation(d, n_points=n_points)
        models.append(fit_zone_model(d, curve))
        curves.append(curve)
        report(i + 1, len(datas), d.zone)
    save_models(out, models)
    fig_path = None
    if plot:
        fig_path = plot_tissue_fits(curves, models, out.with_suffix(".png"))
    return FitOutput(models, curves, out, fig_path)
