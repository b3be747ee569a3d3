"""The tissue fit: average each file's trials onto a common depth grid and fit the exponential model."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..errors import InputError
from ..tissue import FitResult, ZoneModel, average_trials, check_zone_law, fit_tissue_model
from .csv_format import IndentationData, read_indentation_csv

__all__ = ["AveragedCurve", "average_indentation", "fit_indentation"]


@dataclass(frozen=True)
class AveragedCurve:
    """The mean indentation curve of one zone, on the depth range every trial covers.

    Attributes
    ----------
    zone : str
    depth_m, mean_force_N, std_force_N : arrays (n,)
        Common depth grid [m], mean force [N] and its standard deviation across trials [N].
    n_trials : int
    """

    zone: str
    depth_m: NDArray[np.float64]
    mean_force_N: NDArray[np.float64]
    std_force_N: NDArray[np.float64]
    n_trials: int


def average_indentation(data: IndentationData, *, n_points: int = 200) -> AveragedCurve:
    """Average the trials of a file onto a common depth grid (the paper's mean of 10 sets)."""
    try:
        d, m, s = average_trials([(t.depth_m, t.force_N) for t in data.trials], n_points=n_points)
    except InputError as exc:
        raise InputError(f"{data.path}: {exc}") from None
    return AveragedCurve(data.zone, d, m, s, data.n_trials)


def fit_zone_model(data: IndentationData, curve: AveragedCurve) -> ZoneModel:
    """The zone's tissue model fitted to its averaged curve, with the file's metadata."""
    fit: FitResult = fit_tissue_model(curve.depth_m, curve.mean_force_N, source=str(data.path))
    # What load_models would refuse is refused here, naming the CSV: a fit never writes a
    # models.json that solve cannot read.
    check_zone_law(fit.model, fit.depth_max_m, f"{data.path}: the fitted model", error=InputError)
    meta = {k: v for k, v in data.metadata.items() if k not in ("zone", "trials")}
    meta["source"] = data.path.name
    return ZoneModel(name=data.zone, model=fit.model, fit=fit, n_trials=data.n_trials, modeled=True, metadata=meta)


def read_indentation_files(csv_paths: Iterable[str | Path]) -> list[IndentationData]:
    """Read every indentation CSV; at least one file, and one file per zone.

    Raises
    ------
    InputError
        No file, a bad file (named), or two files of the same zone.
    """
    datas = [read_indentation_csv(p) for p in csv_paths]
    if not datas:
        raise InputError("no indentation CSV files given")
    seen: dict[str, Path] = {}
    for d in datas:
        if d.zone in seen:
            raise InputError(f"{d.path}: zone {d.zone!r} is also in {seen[d.zone]}; one file per zone")
        seen[d.zone] = d.path
    return datas


def fit_indentation(csv_paths: Iterable[str | Path], *, n_points: int = 200) -> list[ZoneModel]:
    """Fit one tissue model per indentation CSV (one file per zone).

    Each file's trials are averaged onto a common depth grid of ``n_points`` points
    (:func:`~adaptforce.tissue.average_trials`) and ``f(x) = a·exp(−b·x) + c`` is fitted to
    the mean curve (:func:`~adaptforce.tissue.fit_tissue_model`).

    Raises
    ------
    InputError
        Naming the file, on any problem with its contents or the fit.
    """
    return [fit_zone_model(d, average_indentation(d, n_points=n_points)) for d in read_indentation_files(csv_paths)]
