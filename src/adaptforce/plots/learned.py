"""Figures of the learned controller: its training curve and the loop gain it learned.

Each function writes one PNG atomically and returns its path.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..adaptation.learned_gain import band_N, learned_features
from ..artifacts import save_figure

if TYPE_CHECKING:
    from ..adaptation.learned_gain import LearnedGainPolicy


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_learning_curve(loss_history: Sequence[float], path: str | Path, *, title: str = "") -> Path:
    """The mean closed-loop cost of each update (fresh worlds every update, so it is noisy)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7.0, 4.0))
    h = np.asarray(loss_history, dtype=float)
    ax.plot(np.arange(1, h.size + 1), h, color="k", lw=1.5)
    ax.set_xlabel("update")
    ax.set_ylabel("mean cost over the population (relative to the reference rule)")
    ax.set_title(title or "Closed-loop training of the learned gain", fontsize=10)
    ax.grid(alpha=0.3)
    return save_figure(fig, path)


def plot_learned_gain(policy: LearnedGainPolicy, path: str | Path, *, reference_N: float = 10.0,
                      stiffness_N_m: float = 2000.0, period_s: float = 0.01, latency_s: float = 0.045,
                      max_speed_m_s: float = 0.05, noise_std_N: Sequence[float] = (0.1, 0.3)) -> Path:
    """The loop gain g = Kp·ŝ·T the network asks for, against the predicted error.

    Curves for nothing in flight and for the probe arriving at full speed (the force of one
    latency at v_max in flight), at two sensor noise levels; the dotted line is deadbeat (g = 1).
    """
    plt = _pyplot()
    band = band_N(reference_N)
    e_pred = np.linspace(-4.0 * band, 12.0 * band, 161)
    fig, ax = plt.subplots(figsize=(7.0, 4.2))
    inflight_N = stiffness_N_m * max_speed_m_s * latency_s
    styles = {0: "-", 1: "--"}
    for k, sigma in enumerate(noise_std_N):
        for moving, ls in ((False, styles[0]), (True, styles[1])):
            g = []
            for ep in e_pred:
                f_pred = reference_N - ep
                f = f_pred - (inflight_N if moving else 0.0)
                v = max_speed_m_s if moving else 0.0
                pending = (f_pred - f) / stiffness_N_m
                x = learned_features(reference_N, f, f_pred, stiffness_N_m, 1.1 * stiffness_N_m, v, period_s,
                                     latency_s, max_speed_m_s, sigma, pending)
                g.append(policy.gain(x))
            label = f"σ = {sigma:g} N, " + ("arriving at v_max" if moving else "at rest")
            ax.plot(e_pred / band, g, color=f"C{k}", ls=ls, label=label)
    ax.axhline(1.0, color="0.5", ls=":", lw=1, label="deadbeat (g = 1)")
    ax.set_xlabel("predicted error (r − f_pred) / settling band")
    ax.set_ylabel("loop gain per period g = Kp·ŝ·T")
    ax.set_title(f"Learned gain at r = {reference_N:g} N, ŝ = {stiffness_N_m:g} N/m, T_d = {latency_s * 1e3:.0f} ms",
                 fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return save_figure(fig, path)
