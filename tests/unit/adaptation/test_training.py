"""adaptation.training: JAX + optax training, its determinism and correctness, leave-one-zone-out,
and the fused runs against the separate ones.

Training tests use small synthetic problems (a few thousand rows, a few epochs) so that the
whole file runs in well under a minute; JIT compilation dominates.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from adaptforce.adaptation.config import TrainConfig
from adaptforce.adaptation.dataset import Dataset, build_dataset
from adaptforce.adaptation.quality import evaluate_fit
from adaptforce.adaptation.training import (
    Normalization,
    TrainResult,
    _fit,
    _fit_folds,
    _fuses,
    _init_params,
    jax_predict,
    leave_one_zone_out,
    train_module,
)
from adaptforce.errors import InputError
from adaptforce.value_iteration.policy_set import PolicySet

from .helpers import QUICK

try:  # a test dependency: without it this file fails to collect, and the suite fails (never skips)
    import jax  # noqa: F401
    import optax  # noqa: F401
except ImportError as err:
    raise ImportError(f"{err.name} not installed: pip install 'adaptforce[train]' "
                      "(or '.[test]' for every test dependency)") from err


def test_training_is_deterministic_for_a_seed(policies: PolicySet, trained) -> None:
    again = train_module(policies, QUICK)
    for a, b in zip(trained.module.weights + trained.module.biases, again.module.weights + again.module.biases,
                    strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(trained.loss_history, again.loss_history)
    other = train_module(policies, dataclasses.replace(QUICK, seed=1))
    assert not np.array_equal(trained.module.weights[0], other.module.weights[0])


def test_numpy_inference_equals_the_jax_forward_pass(trained) -> None:
    m = trained.module
    ds = trained.dataset
    rng = np.random.default_rng(3)
    # Training rows plus inputs well outside the training range (an unseen, stiffer zone).
    extra = np.column_stack([rng.uniform(2, 40, 300), rng.uniform(0, 200, 300), rng.uniform(0, 60000, 300)])
    x = np.vstack([ds.features, extra])
    ours = m.predict(x[:, 0], x[:, 1], x[:, 2])
    ref = jax_predict(m, x[:, 0], x[:, 1], x[:, 2])
    # JAX runs float32 (eps 1.2e-7) over ~10 accumulated products of O(1..10) standardized
    # values: ~1e-6 relative error; 1e-5 of the Kp range is a generous bound that a wrong
    # normalization, layout or clip (errors of order the Kp range itself) cannot meet.
    np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-5 * m.kp_max)


def _teacher_problem(n: int = 4096, seed: int = 0) -> Dataset:
    """Features with the real problem's scales and a target that the 3-6-3-1 net can represent
    exactly: Kp = 0.02·(relu(1 + 0.8·z_r − 0.7·z_s) + 0.5·relu(z_f − 0.2)), z = standardized."""
    rng = np.random.default_rng(seed)
    feats = np.column_stack([rng.uniform(4, 24, n), rng.uniform(0, 30, n), rng.uniform(100, 20000, n)])
    z = (feats - feats.mean(0)) / feats.std(0)
    kp = 0.02 * (np.maximum(1 + 0.8 * z[:, 0] - 0.7 * z[:, 2], 0) + 0.5 * np.maximum(z[:, 1] - 0.2, 0))
    return Dataset(
        features=feats, kp=kp, zone_index=np.zeros(n, dtype=np.int64), reference_index=np.zeros(n, dtype=np.int64),
        x_m=np.zeros(n), zones=("synthetic",), references_N=np.array([1.0]),
    )


CORRECTNESS = TrainConfig(epochs=30, learning_rate=3e-3, leave_one_zone_out=False)


@pytest.mark.slow
def test_training_reaches_a_loss_only_a_correct_fit_reaches() -> None:
    ds = _teacher_problem()
    rel_rms_of_mean_predictor = float(ds.kp.std() / np.sqrt(np.mean(ds.kp**2)))
    assert rel_rms_of_mean_predictor > 0.5  # the threshold below needs real learning
    res = _fit(ds, CORRECTNESS)
    rel_rmse = math.sqrt(res.loss_history[-1])
    # A broken loss (e.g. a (n,1) − (n,) broadcast), a sign error in the update or a wrong
    # layout ends at or above the mean predictor's 0.5+; a correct fit gets far below 0.1.
    # (Seeds 0-3 give 0.04-0.06 here.)
    assert rel_rmse < 0.1, rel_rmse
    # The NumPy module, with its stored normalization, reproduces the fit (seeds 0-3: R² ≥ 0.989).
    assert evaluate_fit(res.module, ds)[0].r2 > 0.98
    # The same run without standardization (N/m features of ~10⁴ fed raw) must not get there
    # (seeds 0-3: 1.0 or diverging): the threshold detects a missing normalization ...
    raw = Normalization(np.zeros(3), np.ones(3), float(np.sqrt(np.mean(ds.kp**2))))
    bad = _fit(ds, CORRECTNESS, normalization=raw)
    assert not math.sqrt(bad.loss_history[-1]) < 0.1
    # ... and the R² check detects inference statistics that do not match training (R² ≈ −1.8).
    m = res.module
    swapped = dataclasses.replace(m, feature_mean=m.feature_mean[[0, 2, 1]], feature_std=m.feature_std[[0, 2, 1]])
    assert evaluate_fit(swapped, ds)[0].r2 < 0.5


@pytest.mark.slow
def test_accumulated_micro_batches_equal_one_batch_of_64() -> None:
    # The paper's "batch of 64 split into 4 mini-batches" (accumulate) is the batch-64 update:
    # same seed, same shuffles, so the weights agree up to float32 summation order.
    ds = _teacher_problem(n=1024)
    cfg = TrainConfig(epochs=3, learning_rate=1e-3, leave_one_zone_out=False)
    a = _fit(ds, cfg)
    b = _fit(ds, dataclasses.replace(cfg, micro_batches=1))
    seq = _fit(ds, dataclasses.replace(cfg, micro_batch_mode="sequential"))
    for wa, wb in zip(a.module.weights, b.module.weights, strict=True):
        # 48 Adam steps of size ≤ lr = 1e-3 each; float32 reorderings move them by ~1e-7 each.
        np.testing.assert_allclose(wa, wb, rtol=0, atol=1e-4)
    # The other reading really is different: 4 updates per batch.
    assert seq.module.training["updates_per_epoch"] == 4 * a.module.training["updates_per_epoch"]
    assert np.max(np.abs(seq.module.weights[0] - a.module.weights[0])) > 1e-3


def test_init_keeps_every_hidden_unit_alive() -> None:
    ds = _teacher_problem(n=2048)
    xz = ((ds.features - ds.features.mean(0)) / ds.features.std(0)).astype(np.float32)
    for seed in range(20):
        params = _init_params(np.random.default_rng(seed), (3, 6, 3, 1), xz, 1.0)
        h = xz.astype(float)
        for w, b in params:
            h = np.maximum(h @ w + b, 0.0)
            assert np.all((h > 0).mean(axis=0) >= 0.05), seed  # the output unit too (bias at mean label)


def test_too_few_rows_for_a_batch_is_an_input_error() -> None:
    with pytest.raises(InputError, match="fewer than batch_size"):
        _fit(_teacher_problem(n=40), QUICK)
    ds = _teacher_problem(n=200)
    with pytest.raises(InputError, match=r"\(small\) has 40 rows, fewer than batch_size"):
        _fit_folds(ds, [np.ones(200, dtype=bool), np.arange(200) < 40], QUICK, labels=["all", "small"])


def _max_abs_diff(a: TrainResult, b: TrainResult) -> float:
    """Largest difference between two runs' weights and biases."""
    pairs = zip(a.module.weights + a.module.biases, b.module.weights + b.module.biases, strict=True)
    return max(float(np.max(np.abs(x - y))) for x, y in pairs)


# Fused against separate runs. Both do the same arithmetic on bit-identical inputs (each fold's
# rows standardized with its own statistics, the same initialization, the same shuffles from
# the same seed); only the order of float32 summations differs (the block-diagonal products
# add exact zeros in between, the batch losses are summed per segment). Measured on this
# problem: weights within 4e-7, losses and predictions within 4e-7 relative. The bounds below
# are 25× that, and 1000× below what one real difference does here: statistics from other
# rows, or the same rows in another batch order, move the weights by 3e-2 to 3e-1 (checked
# in the test itself).
FUSED_WEIGHT_ATOL = 1e-5
FUSED_LOSS_RTOL = 1e-5


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["accumulate", "sequential"])
def test_fused_folds_reproduce_the_separate_runs(policies: PolicySet, mode: str) -> None:
    ds = build_dataset(policies)
    # Three folds of 37, 56 and 28 batches, not in size order: three segments, and the
    # program's fold order differs from the masks' order.
    masks = [ds.zone_index != 0, np.ones(len(ds), dtype=bool), ds.reference_index < 3]
    assert [int(m.sum()) // QUICK.batch_size for m in masks] == [37, 56, 28]
    cfg = dataclasses.replace(QUICK, epochs=3, micro_batch_mode=mode)
    fused = _fit_folds(ds, masks, cfg)
    separate = [_fit(ds.subset(m), cfg) for m in masks]
    for f, s in zip(fused, separate, strict=True):
        assert len(f.dataset) == len(s.dataset)
        np.testing.assert_array_equal(f.module.feature_mean, s.module.feature_mean)  # the fold's own rows
        assert f.module.kp_scale == s.module.kp_scale
        assert _max_abs_diff(f, s) < FUSED_WEIGHT_ATOL
        np.testing.assert_allclose(f.loss_history, s.loss_history, rtol=FUSED_LOSS_RTOL, atol=0)
        np.testing.assert_allclose(f.batch_loss_history, s.batch_loss_history, rtol=FUSED_LOSS_RTOL, atol=0)
        kp_f = f.module.predict(*ds.features.T)
        kp_s = s.module.predict(*ds.features.T)
        np.testing.assert_allclose(kp_f, kp_s, rtol=0, atol=FUSED_LOSS_RTOL * s.module.kp_max)
        assert f.module.training["updates_per_epoch"] == s.module.training["updates_per_epoch"]
    # The controls: the tolerance does tell apart a fold standardized over all rows ...
    sub = ds.subset(masks[0])
    all_rows_stats = Normalization.fit(ds.features, sub.kp)
    assert _max_abs_diff(fused[0], _fit(sub, cfg, normalization=all_rows_stats)) > 1000 * FUSED_WEIGHT_ATOL
    # ... and the same rows in another batch order (a different row order, same permutations).
    order = np.random.default_rng(5).permutation(len(sub))
    shuffled = dataclasses.replace(sub, features=sub.features[order], kp=sub.kp[order],
                                   zone_index=sub.zone_index[order], reference_index=sub.reference_index[order],
                                   x_m=sub.x_m[order])
    assert _max_abs_diff(fused[0], _fit(shuffled, cfg)) > 1000 * FUSED_WEIGHT_ATOL


@pytest.mark.slow
def test_leave_one_zone_out_holds_each_zone_out(policies: PolicySet) -> None:
    ps = dataclasses.replace(policies)
    calls: list[tuple[int, int]] = []
    runs = leave_one_zone_out(ps, dataclasses.replace(QUICK, epochs=2),
                              lambda done, total, _: calls.append((done, total)), progress_offset=5, progress_total=7)
    assert [r.held_out for r in runs] == list(ps.zones)
    # The three runs train together: one report per fused epoch.
    assert calls == [(6, 7), (7, 7)]
    ds = build_dataset(ps)
    for r in runs:
        assert r.held_out not in r.train_zones and len(r.train_zones) == 2
        assert r.fit.n_rows == int(np.sum(ds.zone_index == ps.zones.index(r.held_out)))
        # Normalization and Kp range come from the training zones only.
        train_rows = ds.zone_index != ps.zones.index(r.held_out)
        np.testing.assert_allclose(r.train_result.module.feature_mean, ds.features[train_rows].mean(0), rtol=1e-12)
    single = dataclasses.replace(
        ps, zones=ps.zones[:1], models=ps.models[:1], kp=ps.kp[:1], cost_to_go=ps.cost_to_go[:1],
        iterations=ps.iterations[:1], converged=ps.converged[:1], reachable=ps.reachable[:1],
        stop_reason=ps.stop_reason[:1],
    )
    assert leave_one_zone_out(single, QUICK) == []


@pytest.mark.slow
def test_wide_nets_train_their_runs_one_after_the_other(policies: PolicySet) -> None:
    # 3 runs × 32 units is past the width where fusing pays: separate runs, each reporting its epochs.
    cfg = dataclasses.replace(QUICK, epochs=1, hidden=(32, 32))
    assert not _fuses(cfg, 3) and _fuses(dataclasses.replace(cfg, hidden=(16, 16)), 3)
    calls: list[tuple[int, int, str]] = []
    runs = leave_one_zone_out(policies, cfg, lambda done, total, msg: calls.append((done, total, msg)))
    assert [(done, total) for done, total, _ in calls] == [(1, 3), (2, 3), (3, 3)]
    assert [msg.split(":")[0] for _, _, msg in calls] == [f"without {z}" for z in policies.zones]
    assert [r.held_out for r in runs] == list(policies.zones)
