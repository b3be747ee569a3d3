"""Synthetic artifacts shared by the adaptation tests (and the tests of what serves a module).

- :func:`deadbeat_policies`: policies shaped like value iteration's, and :data:`QUICK`, a
  training configuration that fits in a few epochs;
- :func:`synthetic_dataset` and :func:`linear_in_stiffness_module`: a data set whose support
  and loop gains are known in closed form, and a hand-built module on it (no JAX).
"""

from __future__ import annotations

import numpy as np

from adaptforce.adaptation.config import TrainConfig
from adaptforce.adaptation.dataset import Dataset
from adaptforce.adaptation.module import AdaptationModule
from adaptforce.adaptation.support import TrainingSupport
from adaptforce.tissue import TissueModel
from adaptforce.value_iteration.policy_set import PolicySet

MODELS = {
    "forearm_volar": TissueModel(1.0, -165.0, -1.0),
    "forearm_dorsal": TissueModel(1.5, -220.0, -1.5),
    "upper_arm": TissueModel(0.8, -175.0, -0.8),
}


def deadbeat_policies(
    references_N: tuple[float, ...] = (4.0, 8.0, 12.0, 16.0, 20.0, 24.0),
    n_x: int = 201,
    models: dict[str, TissueModel] = MODELS,
    time_step_s: float = 0.03,
) -> PolicySet:
    """Policies shaped like value iteration's: Kp(x) ≈ |x* − x| / (Δt·|r − f(x)|), the gain that
    reaches the equilibrium x* (f(x*) = r) in one step, with a narrow notch to 0 at x* (where the
    gain cost outweighs a vanishing error), quantized to a 0.001 m/(N·s) grid."""
    x = np.linspace(0.0, 0.02, n_x)
    kp_grid = np.linspace(0.0, 1.0, 1001)
    refs = np.asarray(references_N)
    kp = np.zeros((len(models), len(refs), n_x))
    for z, m in enumerate(models.values()):
        for r, ref in enumerate(refs):
            e = ref - m.force(x)
            with np.errstate(divide="ignore", invalid="ignore"):
                k = np.abs(m.depth_at_force(ref) - x) / (time_step_s * np.abs(e)) * e**2 / (e**2 + 0.02**2)
            kp[z, r] = np.round(np.clip(np.nan_to_num(k), 0.0, 1.0), 3)
    shape = (len(models), len(refs))
    reachable = np.array([[m.force(x[-1]) >= ref for ref in refs] for m in models.values()])
    return PolicySet(
        zones=tuple(models),
        models=tuple(models.values()),
        x_m=x,
        kp_grid=kp_grid,
        references_N=refs,
        kp=kp,
        cost_to_go=np.zeros_like(kp),
        iterations=np.full(shape, 10, dtype=np.int64),
        converged=np.ones(shape, dtype=bool),
        reachable=reachable,
        stop_reason=np.full(shape, "policy-stable"),
        settings={"synthetic": "deadbeat"},
    )


# A quick configuration: larger steps than the paper so a few epochs fit.
QUICK = TrainConfig(epochs=4, learning_rate=3e-3, leave_one_zone_out=False)


# Three "modeled" zones: exponential tissue, stiffness s = β·(f + a) at force f.
ZONES = {
    "soft": TissueModel(1.0, -165.0, -1.0),
    "mid": TissueModel(0.8, -175.0, -0.8),
    "stiff": TissueModel(1.5, -220.0, -1.5),
}
REFS = np.arange(4.0, 24.5, 2.0)


def loop_gain(e: np.ndarray) -> np.ndarray:
    """The synthetic policies' loop gain Kp·s [1/s]: 0 at the reference, rising to 20/s."""
    e = np.abs(e)
    return 20.0 * e / (e + 1.0)


def synthetic_dataset(zones: dict[str, TissueModel] = ZONES, n_x: int = 400) -> Dataset:
    """Rows [r, f(x), s(x)] with label Kp = loop_gain(r − f)/s, as value iteration's policies
    (in force terms a gain schedule on the error) would give."""
    feats, kp, zi, ri, xs = [], [], [], [], []
    for z, m in enumerate(zones.values()):
        x = np.linspace(0.0, float(m.depth_at_force(30.0)), n_x)
        f, s = m.force(x), m.stiffness(x)
        for k, r in enumerate(REFS):
            feats.append(np.column_stack([np.full(n_x, r), f, s]))
            kp.append(loop_gain(r - f) / s)
            zi.append(np.full(n_x, z))
            ri.append(np.full(n_x, k))
            xs.append(x)
    return Dataset(np.concatenate(feats), np.concatenate(kp), np.concatenate(zi), np.concatenate(ri),
                   np.concatenate(xs), tuple(zones), REFS)


def linear_in_stiffness_module(ds: Dataset, support: TrainingSupport | None) -> AdaptationModule:
    """One ReLU unit Kp = relu(k0 − k1·s): the least-squares line through 0.05/(T·s) over the
    training stiffness range. It decreases with s like the real policies, and (as a ReLU net
    does) it extrapolates linearly: to exactly 0 for stiffer tissue."""
    s = ds.features[:, 2]
    target = 1.0 / (0.05 * s)
    k1, k0 = np.polyfit(s, target, 1)
    assert k1 < 0 < k0
    return AdaptationModule(
        weights=(np.array([[0.0], [0.0], [k1]]),), biases=(np.array([k0]),),
        feature_mean=np.zeros(3), feature_std=np.ones(3), kp_scale=1.0, kp_min=0.0, kp_max=float(target.max()),
        feature_min=ds.features.min(axis=0), feature_max=ds.features.max(axis=0),
        training={"settings": {}, "final_losses": {"mse_scaled": 0.0}}, support=support)
