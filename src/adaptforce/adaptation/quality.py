"""How well a module reproduces the value-iteration gains: per-zone R², MAE, RMSE, worst point."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .dataset import Dataset
from .module import AdaptationModule


@dataclass(frozen=True)
class WorstPoint:
    """The row with the largest absolute Kp error."""

    reference_N: float
    x_m: float
    force_N: float
    stiffness_N_m: float
    kp_true: float
    kp_pred: float

    @property
    def error(self) -> float:
        """``kp_pred − kp_true`` [m/(N·s)]."""
        return self.kp_pred - self.kp_true


@dataclass(frozen=True)
class ZoneFit:
    """How well a module reproduces one zone's value-iteration gains.

    Attributes
    ----------
    zone : str
    n_rows : int
    r2 : float
        Coefficient of determination of Kp over the zone's rows (NaN if the labels are constant).
    mae : float
        Mean absolute error [m/(N·s)].
    rmse : float
        Root mean square error [m/(N·s)].
    kp_mean : float
        Mean label [m/(N·s)], to read the errors against.
    mae_near_equilibrium : float
        MAE over the rows whose force is within the settling band of the reference,
        ``|f − r| ≤ max(0.05·r, 0.5 N)`` (DESIGN §4.4), where value iteration's gains dip
        towards 0 [m/(N·s)]; NaN if no row is that close.
    n_near_equilibrium : int
        Rows in that band.
    worst : WorstPoint
    """

    zone: str
    n_rows: int
    r2: float
    mae: float
    rmse: float
    kp_mean: float
    mae_near_equilibrium: float
    n_near_equilibrium: int
    worst: WorstPoint

    def as_dict(self) -> dict[str, Any]:
        """JSON form, every field with its unit suffix (Kp and its errors: ``_m_N_s`` = m/(N·s))."""
        w = self.worst
        return {
            "zone": self.zone,
            "n_rows": self.n_rows,
            "r2": self.r2,
            "mae_m_N_s": self.mae,
            "rmse_m_N_s": self.rmse,
            "kp_mean_m_N_s": self.kp_mean,
            "mae_near_equilibrium_m_N_s": self.mae_near_equilibrium,
            "n_near_equilibrium": self.n_near_equilibrium,
            "worst": {
                "reference_N": w.reference_N,
                "x_m": w.x_m,
                "force_N": w.force_N,
                "stiffness_N_m": w.stiffness_N_m,
                "kp_true_m_N_s": w.kp_true,
                "kp_pred_m_N_s": w.kp_pred,
                "error_m_N_s": w.error,
            },
        }


def evaluate_fit(module: AdaptationModule, dataset: Dataset) -> list[ZoneFit]:
    """Per-zone R², MAE, RMSE and worst point of ``module`` on ``dataset``.

    Returns
    -------
    list of ZoneFit, one per zone present in ``dataset``, in zone order.
    """
    pred = module.predict(dataset.features[:, 0], dataset.features[:, 1], dataset.features[:, 2])
    fits = []
    for z in dataset.present_zones:
        m = dataset.zone_index == z
        y, p = dataset.kp[m], pred[m]
        err = p - y
        ss_tot = float(np.sum((y - y.mean()) ** 2))
        i = int(np.argmax(np.abs(err)))
        feats = dataset.features[m][i]
        r, f = dataset.features[m][:, 0], dataset.features[m][:, 1]
        near = np.abs(f - r) <= np.maximum(0.05 * r, 0.5)
        fits.append(
            ZoneFit(
                zone=dataset.zones[z],
                n_rows=int(m.sum()),
                r2=1.0 - float(np.sum(err**2)) / ss_tot if ss_tot > 0 else math.nan,
                mae=float(np.mean(np.abs(err))),
                rmse=float(np.sqrt(np.mean(err**2))),
                kp_mean=float(y.mean()),
                mae_near_equilibrium=float(np.mean(np.abs(err[near]))) if near.any() else math.nan,
                n_near_equilibrium=int(near.sum()),
                worst=WorstPoint(
                    reference_N=float(feats[0]),
                    x_m=float(dataset.x_m[m][i]),
                    force_N=float(feats[1]),
                    stiffness_N_m=float(feats[2]),
                    kp_true=float(y[i]),
                    kp_pred=float(p[i]),
                ),
            )
        )
    return fits
