"""Figures of the adaptation module's training: loss curves, fit to the policies, LOZO check.

Each function writes one PNG atomically and returns its path. Depth is shown in mm and Kp in
m/(N·s); everything else stays SI.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..adaptation import evaluate_fit
from ..artifacts import save_figure

if TYPE_CHECKING:
    from ..adaptation import AdaptationModule, Dataset, LozoResult, TrainResult

_MAX_REFERENCES = 4


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def pick_references(dataset: Dataset, zone: int, n: int = _MAX_REFERENCES) -> list[int]:
    """Up to ``n`` reference indices of ``zone``: the ones nearest to the paper's 5, 10, 15 and
    20 N (Fig. 7) when the data covers them, else spread evenly over the ones with data."""
    have = np.unique(dataset.reference_index[dataset.zone_index == zone])
    if len(have) <= n:
        return [int(i) for i in have]
    refs = dataset.references_N[have]
    paper = [r for r in (5.0, 10.0, 15.0, 20.0) if refs[0] <= r <= refs[-1]]
    if len(paper) == n == 4:
        picks = [int(have[np.argmin(np.abs(refs - r))]) for r in paper]
        if len(set(picks)) == n:
            return picks
    pos = np.round(np.linspace(0, len(have) - 1, n)).astype(int)
    return [int(have[p]) for p in pos]


def _curve(dataset: Dataset, zone: int, ref: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    m = (dataset.zone_index == zone) & (dataset.reference_index == ref)
    order = np.argsort(dataset.x_m[m])
    return dataset.x_m[m][order], dataset.features[m][order], dataset.kp[m][order]


def _overlay(ax, module: AdaptationModule, dataset: Dataset, zone: int) -> None:
    for k, ref in enumerate(pick_references(dataset, zone)):
        x, feats, kp = _curve(dataset, zone, ref)
        pred = module.predict(feats[:, 0], feats[:, 1], feats[:, 2])
        c = f"C{k % 10}"
        ax.plot(x * 1e3, kp, color=c, lw=1.6, label=f"r = {dataset.references_N[ref]:g} N")
        ax.plot(x * 1e3, pred, color=c, lw=1.4, ls="--")
    ax.set_xlabel("depth x [mm]")
    ax.grid(alpha=0.3)


def _legend(fig, axes, net_label: str) -> None:
    """One legend for the figure: colours are references, solid is VI, dashed the network."""
    from matplotlib.lines import Line2D

    handles, labels = [], []
    for ax in axes:  # union of references, in order of first appearance
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    handles += [Line2D([], [], color="k", lw=1.6), Line2D([], [], color="k", lw=1.4, ls="--")]
    labels += ["value iteration", net_label]
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8, frameon=False,
               bbox_to_anchor=(0.5, -0.06))


def plot_loss_curves(result: TrainResult, lozo: Sequence[LozoResult], path: str | Path) -> Path:
    """Loss per epoch: full-data RMSE of Kp relative to its RMS, for the main and LOZO runs."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7.0, 4.2))
    epochs = np.arange(1, len(result.loss_history) + 1)
    ax.semilogy(epochs, np.sqrt(result.loss_history), color="k", lw=2, label="all zones (full data)")
    ax.semilogy(epochs, np.sqrt(result.batch_loss_history), color="k", lw=1, ls=":", label="all zones (mini-batches)")
    for k, run in enumerate(lozo):
        h = run.train_result.loss_history
        ax.semilogy(np.arange(1, len(h) + 1), np.sqrt(h), color=f"C{k}", lw=1.2, ls="--",
                    label=f"without {run.held_out}")
    cfg = result.config
    ax.set_title(
        f"Training loss — layers {'-'.join(map(str, result.module.layer_sizes))}, lr {cfg.learning_rate:g}, "
        f"batch {cfg.batch_size} ({cfg.micro_batches} × {cfg.batch_size // cfg.micro_batches}, "
        f"{cfg.micro_batch_mode})",
        fontsize=9,
    )
    ax.set_xlabel("epoch")
    ax.set_ylabel("RMSE of Kp / RMS of Kp")
    rmse = result.rmse_history[-1]
    ax.text(0.99, 0.97, f"final RMSE {rmse:.3g} m/(N·s)", transform=ax.transAxes, ha="right", va="top", fontsize=8)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    return save_figure(fig, path)


def plot_policy_fit(module: AdaptationModule, dataset: Dataset, path: str | Path) -> Path:
    """Network Kp(x) (dashed) over value-iteration Kp(x) (solid), a few references per zone."""
    plt = _pyplot()
    zones = dataset.present_zones
    fits = {f.zone: f for f in evaluate_fit(module, dataset)}
    fig, axes = plt.subplots(1, len(zones), figsize=(4.6 * len(zones), 4.0), squeeze=False, sharey=True)
    for ax, z in zip(axes[0], zones, strict=True):
        _overlay(ax, module, dataset, z)
        f = fits[dataset.zones[z]]
        ax.set_title(f"{dataset.zones[z]}: R² {f.r2:.3f}, MAE {f.mae:.2g}", fontsize=10)
    axes[0][0].set_ylabel("Kp [m/(N·s)]")
    _legend(fig, axes[0], "network")
    fig.suptitle(
        f"Adaptation module ({'-'.join(map(str, module.layer_sizes))}) vs value-iteration policies", fontsize=11
    )
    return save_figure(fig, path)


def plot_lozo(lozo: Sequence[LozoResult], dataset: Dataset, path: str | Path) -> Path:
    """Leave-one-zone-out: each held-out zone's VI Kp(x) and the network trained without it."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(lozo), figsize=(4.6 * len(lozo), 4.0), squeeze=False, sharey=True)
    for ax, run in zip(axes[0], lozo, strict=True):
        z = dataset.zones.index(run.held_out)
        _overlay(ax, run.train_result.module, dataset, z)
        f = run.fit
        ax.set_title(f"held out {run.held_out}: R² {f.r2:.3f}, MAE {f.mae:.2g}", fontsize=10)
    axes[0][0].set_ylabel("Kp [m/(N·s)]")
    _legend(fig, axes[0], "network trained without the zone")
    fig.suptitle("Leave-one-zone-out: trained on the other zones, predicting the held-out one", fontsize=11)
    return save_figure(fig, path)
