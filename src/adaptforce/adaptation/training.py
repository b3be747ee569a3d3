"""Training the adaptation module with JAX + optax (imported lazily, inside the calls).

Normalization, data-aware initialization, the jitted epoch, :func:`train_module`, the
leave-one-zone-out check and :func:`jax_predict` (the training forward pass, as a reference).

One run (:func:`_fit`) jits its epoch: shuffled gather, ``lax.scan`` over the batches, full-data
loss. Several runs on subsets of one data set (the leave-one-zone-out runs, and the main run
with them) train together (:func:`_fit_folds`): each fold keeps its own rows, statistics,
generator and Adam state, and one ``lax.scan`` updates all of them, the F networks stacked
into one block-diagonal network. A net this small is bound by the per-update overhead of the
scan, not by arithmetic, so F folds in one scan cost less than F scans (2–3× less for the
paper's net and 4 runs; measured in ``benchmarks/adaptation_training.py``). A ``jax.vmap`` of
the epoch over the folds computes the same but was slower here than the separate runs: XLA's
CPU backend runs batched small products and masked (padded) updates at several times the cost
of plain ones.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..config import to_dict
from ..errors import InputError
from ..progress import ProgressFn, no_progress
from ..value_iteration import PolicySet
from .config import TrainConfig
from .dataset import Dataset, build_dataset
from .module import AdaptationModule
from .quality import ZoneFit, evaluate_fit
from .support import TrainingSupport

# A hidden unit active on fewer than this fraction of the training inputs at initialization
# is treated as (nearly) dead and its layer is redrawn.
_MIN_ACTIVE_FRACTION = 0.05
_INIT_ATTEMPTS = 50
_INIT_SAMPLE_ROWS = 4096


@dataclass
class TrainResult:
    """A trained module and how training went.

    Attributes
    ----------
    module : AdaptationModule
    dataset : Dataset
        The rows it was trained on.
    config : TrainConfig
    loss_history : array (epochs,)
        Full-data MSE after each epoch, in the scaled label units (Kp / kp_scale)²; its square
        root is the RMSE relative to the RMS gain.
    batch_loss_history : array (epochs,)
        Mean mini-batch loss during each epoch (same units).
    epoch_time_s : array (epochs,)
        Wall time of each epoch [s]; the first includes JIT compilation.
    train_time_s : float
        Total wall time of training [s].
    zone_fits : list of ZoneFit
        Fit on the training data, per zone.
    dead_units : int
        Hidden or output units inactive on every training row after training.
    """

    module: AdaptationModule
    dataset: Dataset
    config: TrainConfig
    loss_history: NDArray[np.float64]
    batch_loss_history: NDArray[np.float64]
    epoch_time_s: NDArray[np.float64]
    train_time_s: float
    zone_fits: list[ZoneFit]
    dead_units: int

    @property
    def rmse_history(self) -> NDArray[np.float64]:
        """Full-data RMSE of Kp after each epoch [m/(N·s)]."""
        return np.sqrt(self.loss_history) * self.module.kp_scale

    @property
    def epoch_time_median_s(self) -> float:
        """Median epoch wall time without the first (compiling) epoch [s]."""
        t = self.epoch_time_s[1:] if len(self.epoch_time_s) > 1 else self.epoch_time_s
        return float(np.median(t))


@dataclass(frozen=True)
class Normalization:
    """Feature standardization and label scale used for training."""

    feature_mean: NDArray[np.float64]
    feature_std: NDArray[np.float64]
    kp_scale: float

    @classmethod
    def fit(cls, features: NDArray[np.float64], kp: NDArray[np.float64]) -> Normalization:
        """Mean/std of each feature (std of a constant feature is taken as 1) and RMS of Kp."""
        mean = features.mean(axis=0)
        std = features.std(axis=0)
        # A constant feature (one reference only) carries no information; scale 1 avoids 0/0.
        std = np.where(std > 1e-12 * np.maximum(np.abs(mean), 1.0), std, 1.0)
        rms = float(np.sqrt(np.mean(kp**2)))
        return cls(mean, std, rms if rms > 0 else 1.0)


def _init_params(
    rng: np.random.Generator, sizes: Sequence[int], xz: NDArray[np.float32], yz_mean: float
) -> list[tuple[NDArray[np.float32], NDArray[np.float32]]]:
    """He-normal weights, redrawn per hidden layer while a unit is (nearly) dead on the data."""
    sample = xz[: min(len(xz), _INIT_SAMPLE_ROWS)].astype(np.float64)
    h = sample
    params = []
    n_layers = len(sizes) - 1
    for i in range(n_layers):
        n_in, n_out = sizes[i], sizes[i + 1]
        last = i == n_layers - 1
        for _ in range(_INIT_ATTEMPTS):
            w = rng.standard_normal((n_in, n_out)) * math.sqrt(2.0 / n_in)
            if last:
                # Start the output unit alive and at the mean label.
                b = np.full(n_out, yz_mean - float(np.mean(h @ w)))
                break
            b = np.zeros(n_out)
            active = ((h @ w + b) > 0).mean(axis=0)
            if active.min() >= _MIN_ACTIVE_FRACTION:
                break
        params.append((w.astype(np.float32), b.astype(np.float32)))
        h = np.maximum(h @ w + b, 0.0)
    return params


def _jax_forward(params: Any, x: Any) -> Any:
    """The network in JAX: ``h = relu(h @ w + b)`` for every layer; returns the output (n,)."""
    import jax

    h = x
    for w, b in params:
        h = jax.nn.relu(h @ w + b)
    return h[..., 0]


def _step_fns(learning_rate: float, bs: int, m: int, mode: str) -> tuple[Callable[..., Any], Callable[..., Any], Any]:
    """One optimizer step on a batch, the full-data loss and the optimizer (shared by both programs)."""
    import jax
    import jax.numpy as jnp
    import optax

    opt = optax.adam(learning_rate)

    def loss_fn(params: Any, x: Any, y: Any) -> Any:
        return jnp.mean((_jax_forward(params, x) - y) ** 2)

    grad_fn = jax.value_and_grad(loss_fn)

    def update(params: Any, opt_state: Any, g: Any) -> tuple[Any, Any]:
        updates, opt_state = opt.update(g, opt_state, params)
        return optax.apply_updates(params, updates), opt_state

    def batch_step(carry: Any, batch: Any) -> tuple[Any, Any]:
        params, opt_state = carry
        xs, ys = batch  # (m, bs/m, 3), (m, bs/m)
        if mode == "accumulate":
            # The mean over micro-batches of their mean losses: by linearity its gradient is the
            # average of the micro-batch gradients (gradient accumulation), in one pass.
            loss, g = grad_fn(params, xs, ys)
            params, opt_state = update(params, opt_state, g)
            return (params, opt_state), loss

        def micro_step(c: Any, mb: Any) -> tuple[Any, Any]:
            p, s = c
            loss, g = grad_fn(p, mb[0], mb[1])
            return update(p, s, g), loss

        (params, opt_state), losses = jax.lax.scan(micro_step, (params, opt_state), (xs, ys))
        return (params, opt_state), losses.mean()

    return batch_step, loss_fn, opt


def _make_jax_fns(config: TrainConfig, n_rows: int) -> tuple[Callable[..., Any], Any]:
    """The jitted epoch and the optimizer, for ``n_rows`` training rows."""
    key = (config.layer_sizes, config.learning_rate, config.batch_size, config.micro_batches,
           config.micro_batch_mode, n_rows)
    return _jax_fns_cached(key)


@functools.lru_cache(maxsize=8)
def _jax_fns_cached(key: tuple[Any, ...]) -> tuple[Callable[..., Any], Any]:
    # Memoized on everything the compiled program depends on, so that runs of the same shape
    # compile once. The functions are pure.
    import jax

    _, learning_rate, bs, m, mode, n_rows = key
    n_batches = n_rows // bs
    batch_step, loss_fn, opt = _step_fns(learning_rate, bs, m, mode)

    @jax.jit
    def epoch(params: Any, opt_state: Any, perm: Any, x: Any, y: Any) -> tuple[Any, Any, Any, Any]:
        idx = perm[: n_batches * bs]
        xb = x[idx].reshape(n_batches, m, bs // m, x.shape[1])
        yb = y[idx].reshape(n_batches, m, bs // m)
        (params, opt_state), losses = jax.lax.scan(batch_step, (params, opt_state), (xb, yb))
        return params, opt_state, losses.mean(), loss_fn(params, x, y)

    return epoch, opt


def _block_diagonal(w: Any) -> Any:
    """Stacked weights ``w`` (F, n_in, n_out) as one block-diagonal (F·n_in, F·n_out) matrix."""
    import jax.numpy as jnp

    f, n_in, n_out = w.shape
    return (w[:, :, None, :] * jnp.eye(f, dtype=w.dtype)[:, None, :, None]).reshape(f * n_in, f * n_out)


@functools.cache
def _block_matmul() -> Callable[[Any, Any], Any]:
    """``x @ block_diagonal(w)`` with a hand-written gradient (built once: JAX is imported lazily).

    The gradient w.r.t. ``w`` keeps the diagonal blocks only (the off-diagonal ones are not
    parameters). Both backward products get an explicitly transposed operand behind an
    optimization barrier: folded into the product's dimension numbers instead, the transpose
    sends it to XLA's generic dot kernel, and the epoch takes 1.5× as long (measured on 2 CPUs).
    """
    import jax
    import jax.numpy as jnp

    @jax.custom_vjp
    def matmul(x: Any, w: Any) -> Any:
        return x @ _block_diagonal(w)

    def fwd(x: Any, w: Any) -> tuple[Any, Any]:
        return x @ _block_diagonal(w), (x, w)

    def bwd(res: Any, g: Any) -> tuple[Any, Any]:
        x, w = res
        f, n_in, n_out = w.shape
        dx = g @ jax.lax.optimization_barrier(_block_diagonal(w).T)
        x_t = jax.lax.optimization_barrier(x.reshape(-1, f * n_in).T)
        dw_all = (x_t @ g.reshape(-1, f * n_out)).reshape(f, n_in, f, n_out)
        dw = jnp.sum(dw_all * jnp.eye(f, dtype=w.dtype)[:, None, :, None], axis=2)
        return dx, dw

    matmul.defvjp(fwd, bwd)
    return matmul


def _block_forward(params: Any, x: Any) -> Any:
    """F networks as one block-diagonal network: ``x`` (..., F, n_in) → outputs (..., F).

    Parameters are stacked per fold, ``w`` (F, n_in, n_out), ``b`` (F, n_out). Fold f's outputs
    depend on its inputs and its weights only: the off-diagonal blocks are exact zeros, which
    leave the sums unchanged (up to their order) and get no gradient.
    """
    import jax

    matmul = _block_matmul()
    h = x
    for w, b in params:
        f, n_in, n_out = w.shape
        h = jax.nn.relu(matmul(h.reshape(*h.shape[:-2], f * n_in), w) + b.reshape(f * n_out))
        h = h.reshape(*h.shape[:-1], f, n_out)
    return h[..., 0]


@functools.lru_cache(maxsize=8)
def _fused_fns_cached(key: tuple[Any, ...]) -> tuple[Callable[..., Any], Any]:
    # The epoch of F runs at once. Fold counts and row counts are read from the argument
    # shapes (jit compiles once per set of shapes), so one entry serves every data set.
    import jax
    import jax.numpy as jnp
    import optax

    learning_rate, bs, m, mode = key
    _, loss_fn, opt = _step_fns(learning_rate, bs, m, mode)

    def fold_losses(params: Any, x: Any, y: Any) -> tuple[Any, Any]:
        # Each fold's mean loss; the gradient of their sum w.r.t. fold f's weights is that of its own.
        sq = (_block_forward(params, x) - y) ** 2
        per_fold = jnp.mean(sq.reshape(-1, sq.shape[-1]), axis=0)
        return jnp.sum(per_fold), per_fold

    grad_fn = jax.value_and_grad(fold_losses, has_aux=True)

    def update(params: Any, opt_state: Any, g: Any) -> tuple[Any, Any]:
        # Adam per fold: its own moments and its own step count (the folds' counts differ
        # once a fold with more batches has run alone).
        updates, opt_state = jax.vmap(opt.update)(g, opt_state, params)
        return optax.apply_updates(params, updates), opt_state

    def batch_step(carry: Any, batch: Any) -> tuple[Any, Any]:
        params, opt_state = carry
        xs, ys = batch  # (m, bs/m, a, 3), (m, bs/m, a)
        if mode == "accumulate":
            (_, per_fold), g = grad_fn(params, xs, ys)
            return update(params, opt_state, g), per_fold

        def micro_step(c: Any, mb: Any) -> tuple[Any, Any]:
            (_, per_fold), g = grad_fn(c[0], mb[0], mb[1])
            return update(c[0], c[1], g), per_fold

        carry, per_fold = jax.lax.scan(micro_step, (params, opt_state), (xs, ys))
        return carry, per_fold.mean(axis=0)

    @jax.jit
    def epoch(params: Any, opt_state: Any, perms: Any, xs: Any, ys: Any) -> tuple[Any, Any, Any, Any]:
        # Tuples with one entry per fold, in decreasing order of batch count: ``perms`` (n_f,)
        # this epoch's shuffle, ``xs`` (n_f, 3) and ``ys`` (n_f,) the fold's training rows.
        n_folds = len(xs)
        n_batches = [x.shape[0] // bs for x in xs]
        xg = [x[p[: k * bs]] for x, p, k in zip(xs, perms, n_batches, strict=True)]
        yg = [y[p[: k * bs]] for y, p, k in zip(ys, perms, n_batches, strict=True)]
        batch_sum = jnp.zeros(n_folds, dtype=jnp.float32)
        start = 0
        # Batches start..end run the first ``active`` folds, those with at least ``end`` batches:
        # no fold ever waits on padding, so no state needs masking.
        for active in range(n_folds, 0, -1):
            end = n_batches[active - 1]
            if end == start:
                continue
            xb = jnp.stack([g[start * bs: end * bs] for g in xg[:active]], axis=-2)
            yb = jnp.stack([g[start * bs: end * bs] for g in yg[:active]], axis=-1)
            xb = xb.reshape(end - start, m, bs // m, active, xb.shape[-1])
            yb = yb.reshape(end - start, m, bs // m, active)
            sub = jax.tree_util.tree_map(lambda t, a=active: t[:a], (params, opt_state))
            (p_sub, s_sub), losses = jax.lax.scan(batch_step, sub, (xb, yb))
            params, opt_state = jax.tree_util.tree_map(
                lambda t, u, a=active: t.at[:a].set(u), (params, opt_state), (p_sub, s_sub)
            )
            batch_sum = batch_sum.at[:active].add(losses.sum(axis=0))
            start = end
        # Each fold's full-data loss on its own rows: the reference's forward pass and mean.
        full = jnp.stack([loss_fn(jax.tree_util.tree_map(lambda t, f=f: t[f], params), xs[f], ys[f])
                          for f in range(n_folds)])
        return params, opt_state, batch_sum / jnp.asarray(n_batches, dtype=jnp.float32), full

    return epoch, opt


@dataclass
class _Prepared:
    """One run before training: its rows standardized, its generator and initial weights."""

    dataset: Dataset
    norm: Normalization
    xz: NDArray[np.float32]
    yz: NDArray[np.float32]
    rng: np.random.Generator
    params: list[tuple[NDArray[np.float32], NDArray[np.float32]]]


def _prepare(dataset: Dataset, config: TrainConfig, normalization: Normalization | None = None,
             label: str = "") -> _Prepared:
    n = len(dataset)
    if n < config.batch_size:
        where = f" ({label})" if label else ""
        raise InputError(f"the dataset{where} has {n} rows, fewer than batch_size = {config.batch_size}")
    norm = normalization or Normalization.fit(dataset.features, dataset.kp)
    xz = ((dataset.features - norm.feature_mean) / norm.feature_std).astype(np.float32)
    yz = (dataset.kp / norm.kp_scale).astype(np.float32)
    # One generator per run, drawn in the same order whether the run is alone or fused with
    # others: the initialization first, then one permutation per epoch.
    rng = np.random.default_rng(config.seed)
    params = _init_params(rng, config.layer_sizes, xz, float(yz.mean()))
    return _Prepared(dataset, norm, xz, yz, rng, params)


def _check_finite(loss: float, epoch: int, config: TrainConfig, label: str) -> None:
    if not math.isfinite(loss):
        where = f" ({label})" if label else ""
        raise InputError(
            f"training{where} diverged at epoch {epoch} (the loss is not finite); "
            f"lower learning_rate (now {config.learning_rate:g})"
        )


def _fit(
    dataset: Dataset,
    config: TrainConfig,
    *,
    normalization: Normalization | None = None,
    progress: ProgressFn | None = None,
    progress_offset: int = 0,
    progress_total: int | None = None,
    label: str = "",
) -> TrainResult:
    """Train on ``dataset``, one run. ``normalization`` overrides the fitted statistics (tests use it).

    The reference that :func:`_fit_folds` reproduces fold by fold.
    """
    import jax
    import jax.numpy as jnp

    report = progress or no_progress
    prep = _prepare(dataset, config, normalization, label)
    n = len(dataset)
    rng = prep.rng
    total = progress_total if progress_total is not None else config.epochs
    prefix = f"{label}: " if label else ""

    # The CPU device: deterministic kernels, and no GPU start-up cost for a 49-parameter net.
    cpu = jax.devices("cpu")[0]
    loss_hist = np.empty(config.epochs)
    batch_hist = np.empty(config.epochs)
    times = np.empty(config.epochs)
    t_start = time.perf_counter()
    with jax.default_device(cpu):
        epoch, opt = _make_jax_fns(config, n)
        params = [(jnp.asarray(w), jnp.asarray(b)) for w, b in prep.params]
        opt_state = opt.init(params)
        x_dev, y_dev = jnp.asarray(prep.xz), jnp.asarray(prep.yz)
        for e in range(config.epochs):
            t0 = time.perf_counter()
            perm = jnp.asarray(rng.permutation(n).astype(np.int32))
            params, opt_state, batch_loss, full_loss = epoch(params, opt_state, perm, x_dev, y_dev)
            loss_hist[e] = float(full_loss)  # blocks until the epoch is done
            batch_hist[e] = float(batch_loss)
            times[e] = time.perf_counter() - t0
            _check_finite(loss_hist[e], e + 1, config, label)
            report(
                progress_offset + e + 1,
                total,
                f"{prefix}epoch {e + 1}/{config.epochs}  rel. RMSE {math.sqrt(max(loss_hist[e], 0.0)):.4f}",
            )
        final = [(np.asarray(w, dtype=np.float64), np.asarray(b, dtype=np.float64)) for w, b in params]
    train_time = time.perf_counter() - t_start
    return _result(prep, config, final, loss_hist, batch_hist, times, train_time)


# The widest block-diagonal layer worth fusing (folds × widest hidden layer). The block-
# diagonal products cost F² times one fold's, which is free while the per-update overhead
# dominates and not beyond. Measured for all zones + 3 LOZO runs (4 folds, 123k rows, 2 CPUs):
# hidden 6 → 2.3× faster than separate runs, 16 → 1.3×, 32 → 0.9× (and in pairs, 1.0×).
_FUSED_WIDTH_MAX = 64


def _fuses(config: TrainConfig, n_folds: int) -> bool:
    """Whether ``n_folds`` runs of this net train faster fused than one after the other."""
    return n_folds * max(config.hidden) <= _FUSED_WIDTH_MAX


def _fit_folds(
    dataset: Dataset,
    masks: Sequence[NDArray[np.bool_]],
    config: TrainConfig,
    *,
    progress: ProgressFn | None = None,
    progress_offset: int = 0,
    progress_total: int | None = None,
    label: str = "",
    labels: Sequence[str] | None = None,
) -> list[TrainResult]:
    """Train one run per mask (its training rows of ``dataset``), fused into one compiled program.

    Each fold is what ``_fit(dataset.subset(mask), config)`` computes: its own standardization
    statistics and label scale (from its rows only), its own generator seeded with
    ``config.seed`` (so the same initialization and the same shuffles, batch for batch), the
    same loss, the same Adam updates. The F networks run as one block-diagonal network of F
    times the width, with per-fold Adam states (``jax.vmap`` of the optimizer). A fold with
    fewer batches than another stops when its batches are done; the others go on. What
    differs from the separate runs is float32 round-off (the block-diagonal products sum in
    another order). Epoch and train times are those of the fused run, the same in every result.

    ``progress`` gets one call per fused epoch, ``progress_offset + done`` out of
    ``progress_total`` (default ``progress_offset + config.epochs``); ``labels`` name the folds
    in error messages.
    """
    names = list(labels) if labels is not None else [f"fold {k + 1}" for k in range(len(masks))]
    if not masks or len(names) != len(masks):
        raise ValueError("_fit_folds needs at least one mask, and one label per mask")
    preps = []
    for mask, name in zip(masks, names, strict=True):
        mask = np.asarray(mask, dtype=bool)
        preps.append(_prepare(dataset if mask.all() else dataset.subset(mask), config, label=name))
    # The program runs the folds in decreasing order of batch count (stable: ties keep mask order).
    order = sorted(range(len(preps)), key=lambda k: -(len(preps[k].dataset) // config.batch_size))
    total = progress_total if progress_total is not None else progress_offset + config.epochs
    runs = _train_fused([preps[k] for k in order], [names[k] for k in order], config, progress or no_progress,
                        progress_offset, total, f"{label}: " if label else "")
    results = dict(zip(order, runs, strict=True))
    return [results[k] for k in range(len(preps))]


def _fit_runs(
    dataset: Dataset,
    masks: Sequence[NDArray[np.bool_]],
    config: TrainConfig,
    labels: Sequence[str],
    *,
    progress: ProgressFn | None = None,
    progress_offset: int = 0,
    progress_total: int | None = None,
    label: str = "",
) -> list[TrainResult]:
    """The runs of :func:`_fit_folds`, fused when that is faster (:func:`_fuses`), else one
    :func:`_fit` after the other (progress then counts the epochs of every run)."""
    if _fuses(config, len(masks)):
        return _fit_folds(dataset, masks, config, progress=progress, progress_offset=progress_offset,
                          progress_total=progress_total, label=label, labels=labels)
    total = progress_total if progress_total is not None else progress_offset + config.epochs * len(masks)
    return [_fit(dataset if np.all(m) else dataset.subset(m), config, progress=progress,
                 progress_offset=progress_offset + k * config.epochs, progress_total=total, label=name)
            for k, (m, name) in enumerate(zip(masks, labels, strict=True))]


def _train_fused(
    preps: Sequence[_Prepared],
    names: Sequence[str],
    config: TrainConfig,
    report: ProgressFn,
    progress_offset: int,
    progress_total: int,
    prefix: str,
) -> list[TrainResult]:
    """One fused program: ``preps`` in decreasing order of batch count, trained together."""
    import jax
    import jax.numpy as jnp

    n_folds = len(preps)
    loss_hist = np.empty((n_folds, config.epochs))
    batch_hist = np.empty((n_folds, config.epochs))
    times = np.empty(config.epochs)
    t_start = time.perf_counter()
    with jax.default_device(jax.devices("cpu")[0]):
        key = (config.learning_rate, config.batch_size, config.micro_batches, config.micro_batch_mode)
        epoch, opt = _fused_fns_cached(key)
        params = [(jnp.asarray(np.stack([p.params[i][0] for p in preps])),
                   jnp.asarray(np.stack([p.params[i][1] for p in preps])))
                  for i in range(len(config.layer_sizes) - 1)]
        opt_state = jax.vmap(opt.init)(params)
        xs = tuple(jnp.asarray(p.xz) for p in preps)
        ys = tuple(jnp.asarray(p.yz) for p in preps)

        def shuffles() -> tuple[Any, ...]:
            return tuple(jnp.asarray(p.rng.permutation(len(p.dataset)).astype(np.int32)) for p in preps)

        perms = shuffles()
        for e in range(config.epochs):
            t0 = time.perf_counter()
            params, opt_state, batch_loss, full_loss = epoch(params, opt_state, perms, xs, ys)
            if e + 1 < config.epochs:
                # The next shuffles (same draws, same order) while the epoch runs: dispatch is
                # asynchronous, and drawing them takes ~7 ms per fold.
                perms = shuffles()
            loss_hist[:, e] = np.asarray(full_loss)  # blocks until the epoch is done
            batch_hist[:, e] = np.asarray(batch_loss)
            times[e] = time.perf_counter() - t0
            for k in range(n_folds):
                _check_finite(loss_hist[k, e], e + 1, config, names[k])
            rmse = np.sqrt(np.maximum(loss_hist[:, e], 0.0))
            spread = f"{rmse[0]:.4f}" if n_folds == 1 else f"{rmse.min():.4f}–{rmse.max():.4f}"
            report(progress_offset + e + 1, progress_total,
                   f"{prefix}epoch {e + 1}/{config.epochs}  rel. RMSE {spread}")
        stacked = [(np.asarray(w, dtype=np.float64), np.asarray(b, dtype=np.float64)) for w, b in params]
    train_time = time.perf_counter() - t_start
    return [_result(p, config, [(w[k], b[k]) for w, b in stacked], loss_hist[k], batch_hist[k], times.copy(),
                    train_time)
            for k, p in enumerate(preps)]


def _result(
    prep: _Prepared,
    config: TrainConfig,
    final: list[tuple[NDArray[np.float64], NDArray[np.float64]]],
    loss_hist: NDArray[np.float64],
    batch_hist: NDArray[np.float64],
    times: NDArray[np.float64],
    train_time: float,
) -> TrainResult:
    """The module and the report of a finished run."""
    import jax

    dataset, norm, n = prep.dataset, prep.norm, len(prep.dataset)
    # Dead units: inactive on every training row.
    h = prep.xz.astype(np.float64)
    dead = 0
    for w, b in final:
        h = np.maximum(h @ w + b, 0.0)
        dead += int(np.sum(~np.any(h > 0, axis=0)))
    settings = to_dict(config)
    training = {
        "settings": settings,
        "interpretation": (
            f"batch of {config.batch_size} rows per update, split into {config.micro_batches} micro-batches "
            + (
                "whose gradients are averaged (one Adam update per batch)"
                if config.micro_batch_mode == "accumulate"
                else "each giving one Adam update"
            )
        ),
        "precision": "float32 training, float64 inference",
        "zones": [dataset.zones[z] for z in dataset.present_zones],
        "n_rows": n,
        "skipped_policies": [dataclasses.asdict(s) for s in dataset.skipped],
        "epochs_run": config.epochs,
        "updates_per_epoch": (n // config.batch_size)
        * (config.micro_batches if config.micro_batch_mode == "sequential" else 1),
        "train_time_s": train_time,
        "epoch_time_median_s": float(np.median(times[1:] if len(times) > 1 else times)),
        "dead_units": dead,
        "final_losses": {
            "mse_scaled": float(loss_hist[-1]),
            "batch_mse_scaled": float(batch_hist[-1]),
            "rmse_kp_m_N_s": float(math.sqrt(max(loss_hist[-1], 0.0)) * norm.kp_scale),
        },
        "loss_history_mse_scaled": loss_hist.tolist(),
        "jax_version": jax.__version__,
    }
    module = AdaptationModule(
        weights=tuple(w for w, _ in final),
        biases=tuple(b for _, b in final),
        feature_mean=norm.feature_mean,
        feature_std=norm.feature_std,
        kp_scale=norm.kp_scale,
        kp_min=float(dataset.kp.min()),
        kp_max=float(dataset.kp.max()),
        feature_min=dataset.features.min(axis=0),
        feature_max=dataset.features.max(axis=0),
        training=training,
        support=TrainingSupport.from_dataset(dataset),
    )
    return TrainResult(
        module=module,
        dataset=dataset,
        config=config,
        loss_history=loss_hist,
        batch_loss_history=batch_hist,
        epoch_time_s=times,
        train_time_s=train_time,
        zone_fits=evaluate_fit(module, dataset),
        dead_units=dead,
    )


def train_module(
    policy_set: PolicySet, config: TrainConfig | None = None, progress: ProgressFn | None = None
) -> TrainResult:
    """Train the adaptation module on every usable policy of ``policy_set``.

    Parameters
    ----------
    policy_set : PolicySet
        Value-iteration policies and the tissue models they were solved for.
    config : TrainConfig, optional
        Architecture and optimizer settings; the paper's by default.
    progress : callable, optional
        ``(done_epochs, total_epochs, message)`` after every epoch.

    Returns
    -------
    TrainResult
        The module (with training settings and final losses), the loss history, timings and
        the per-zone fit on the training data.

    Notes
    -----
    Needs the ``train`` extra (JAX, optax), imported here and nowhere else.
    """
    return _fit(build_dataset(policy_set), config or TrainConfig(), progress=progress)


@dataclass
class LozoResult:
    """One leave-one-zone-out run: trained without ``held_out``, evaluated on it."""

    held_out: str
    train_zones: tuple[str, ...]
    fit: ZoneFit
    train_result: TrainResult

    def as_dict(self) -> dict[str, Any]:
        d = self.fit.as_dict()
        d["train_zones"] = list(self.train_zones)
        d["final_train_rmse_kp_m_N_s"] = float(self.train_result.rmse_history[-1])
        return d


def leave_one_zone_out(
    policy_set: PolicySet | Dataset,
    config: TrainConfig | None = None,
    progress: ProgressFn | None = None,
    *,
    progress_offset: int = 0,
    progress_total: int | None = None,
) -> list[LozoResult]:
    """For each zone, train on the other zones and predict the held-out one.

    This measures the paper's claim that one network serves zones it was never trained on.
    The held-out zone's features are not used for the standardization statistics either.
    The runs (one per zone) of a small net train together, in one compiled program; each is
    the run alone on its training rows up to float32 round-off (same initialization, same
    shuffles). Nets too wide for that to pay train one run after the other.

    Parameters
    ----------
    policy_set : PolicySet or Dataset
    config : TrainConfig, optional
    progress : callable, optional
        ``(progress_offset + done_epochs, progress_total, message)`` after every epoch: of the
        fused run (``progress_total`` defaults to ``progress_offset + config.epochs``), or of
        each run in turn when they do not fuse (default ``progress_offset`` + epochs × zones).
    progress_offset, progress_total : int, optional
        Where this call sits in a larger progress bar.

    Returns
    -------
    list of LozoResult, one per zone with data (empty when fewer than two zones have data).
    """
    cfg = config or TrainConfig()
    ds = policy_set if isinstance(policy_set, Dataset) else build_dataset(policy_set)
    zones = ds.present_zones
    if len(zones) < 2:
        return []
    masks = [ds.zone_index != z for z in zones]
    runs = _fit_runs(ds, masks, cfg, [f"without {ds.zones[z]}" for z in zones], progress=progress,
                     progress_offset=progress_offset, progress_total=progress_total,
                     label=f"{len(zones)} leave-one-zone-out runs")
    return _lozo_results(ds, runs)


def _lozo_results(ds: Dataset, runs: Sequence[TrainResult]) -> list[LozoResult]:
    """The runs trained without each present zone (in order), evaluated on it."""
    out = []
    for z, res in zip(ds.present_zones, runs, strict=True):
        out.append(
            LozoResult(
                held_out=ds.zones[z],
                train_zones=tuple(ds.zones[i] for i in res.dataset.present_zones),
                fit=evaluate_fit(res.module, ds.subset(ds.zone_index == z))[0],
                train_result=res,
            )
        )
    return out


def _fit_with_lozo(
    dataset: Dataset, config: TrainConfig, progress: ProgressFn | None = None
) -> tuple[TrainResult, list[LozoResult]]:
    """The run on every zone and the leave-one-zone-out runs, fused when that pays (:func:`_fit_runs`).

    What :func:`train_module` and :func:`leave_one_zone_out` compute separately, up to float32
    round-off. Fewer than two zones: the main run alone (:func:`_fit`) and no LOZO runs.
    """
    zones = dataset.present_zones
    if len(zones) < 2:
        return _fit(dataset, config, progress=progress, label="all zones"), []
    masks = [np.ones(len(dataset), dtype=bool), *(dataset.zone_index != z for z in zones)]
    runs = _fit_runs(dataset, masks, config, ["all zones", *(f"without {dataset.zones[z]}" for z in zones)],
                     progress=progress, label=f"all zones + {len(zones)} leave-one-zone-out runs")
    return runs[0], _lozo_results(dataset, runs[1:])


def jax_predict(module: AdaptationModule, reference_N: ArrayLike, force_N: ArrayLike, stiffness_N_m: ArrayLike) -> Any:
    """The module's Kp computed by the JAX forward pass used in training (float32).

    A reference for tests and benchmarks: standardize, run the un-folded layers, scale, clip.
    """
    import jax
    import jax.numpy as jnp

    r, f, s = np.broadcast_arrays(
        np.asarray(reference_N, dtype=float), np.asarray(force_N, dtype=float), np.asarray(stiffness_N_m, dtype=float)
    )
    x = np.stack([r.ravel(), f.ravel(), s.ravel()], axis=1)
    xz = ((x - module.feature_mean) / module.feature_std).astype(np.float32)
    with jax.default_device(jax.devices("cpu")[0]):
        params = [(jnp.asarray(w, dtype=jnp.float32), jnp.asarray(b, dtype=jnp.float32))
                  for w, b in zip(module.weights, module.biases, strict=True)]
        y = np.asarray(jax.jit(_jax_forward)(params, jnp.asarray(xz)), dtype=np.float64)
    return np.clip(y * module.kp_scale, module.kp_min, module.kp_max).reshape(r.shape)
