"""Training the adaptation module with JAX + optax (imported lazily, inside the calls).

Normalization, data-aware initialization, the jitted epoch, :func:`train_module`, the
leave-one-zone-out check and :func:`jax_predict` (the training forward pass, as a reference).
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


def _make_jax_fns(config: TrainConfig, n_rows: int) -> tuple[Callable[..., Any], Any]:
    """The jitted epoch and the optimizer, for ``n_rows`` training rows."""
    key = (config.layer_sizes, config.learning_rate, config.batch_size, config.micro_batches,
           config.micro_batch_mode, n_rows)
    return _jax_fns_cached(key)


@functools.lru_cache(maxsize=8)
def _jax_fns_cached(key: tuple[Any, ...]) -> tuple[Callable[..., Any], Any]:
    # Memoized on everything the compiled program depends on, so that runs of the same shape
    # (the leave-one-zone-out runs usually are) compile once. The functions are pure.
    import jax
    import jax.numpy as jnp
    import optax

    _, learning_rate, bs, m, mode, n_rows = key
    n_batches = n_rows // bs
    opt = optax.adam(learning_rate)

    forward = _jax_forward

    def loss_fn(params: Any, x: Any, y: Any) -> Any:
        return jnp.mean((forward(params, x) - y) ** 2)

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

    @jax.jit
    def epoch(params: Any, opt_state: Any, perm: Any, x: Any, y: Any) -> tuple[Any, Any, Any, Any]:
        idx = perm[: n_batches * bs]
        xb = x[idx].reshape(n_batches, m, bs // m, x.shape[1])
        yb = y[idx].reshape(n_batches, m, bs // m)
        (params, opt_state), losses = jax.lax.scan(batch_step, (params, opt_state), (xb, yb))
        return params, opt_state, losses.mean(), loss_fn(params, x, y)

    return epoch, opt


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
    """Train on ``dataset``. ``normalization`` overrides the fitted statistics (tests use it)."""
    import jax
    import jax.numpy as jnp

    report = progress or no_progress
    n = len(dataset)
    if n < config.batch_size:
        raise InputError(f"the dataset has {n} rows, fewer than batch_size = {config.batch_size}")
    norm = normalization or Normalization.fit(dataset.features, dataset.kp)
    xz = ((dataset.features - norm.feature_mean) / norm.feature_std).astype(np.float32)
    yz = (dataset.kp / norm.kp_scale).astype(np.float32)
    rng = np.random.default_rng(config.seed)
    params_np = _init_params(rng, config.layer_sizes, xz, float(yz.mean()))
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
        params = [(jnp.asarray(w), jnp.asarray(b)) for w, b in params_np]
        opt_state = opt.init(params)
        x_dev, y_dev = jnp.asarray(xz), jnp.asarray(yz)
        for e in range(config.epochs):
            t0 = time.perf_counter()
            perm = jnp.asarray(rng.permutation(n).astype(np.int32))
            params, opt_state, batch_loss, full_loss = epoch(params, opt_state, perm, x_dev, y_dev)
            loss_hist[e] = float(full_loss)  # blocks until the epoch is done
            batch_hist[e] = float(batch_loss)
            times[e] = time.perf_counter() - t0
            if not math.isfinite(loss_hist[e]):
                raise InputError(
                    f"training diverged at epoch {e + 1} (the loss is not finite); "
                    f"lower learning_rate (now {config.learning_rate:g})"
                )
            report(
                progress_offset + e + 1,
                total,
                f"{prefix}epoch {e + 1}/{config.epochs}  rel. RMSE {math.sqrt(max(loss_hist[e], 0.0)):.4f}",
            )
        final = [(np.asarray(w, dtype=np.float64), np.asarray(b, dtype=np.float64)) for w, b in params]
    train_time = time.perf_counter() - t_start

    # Dead units: inactive on every training row.
    h = xz.astype(np.float64)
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

    Returns
    -------
    list of LozoResult, one per zone with data (empty when fewer than two zones have data).
    """
    cfg = config or TrainConfig()
    ds = policy_set if isinstance(policy_set, Dataset) else build_dataset(policy_set)
    zones = ds.present_zones
    if len(zones) < 2:
        return []
    total = progress_total if progress_total is not None else cfg.epochs * len(zones)
    out = []
    for k, z in enumerate(zones):
        train = ds.subset(ds.zone_index != z)
        held = ds.subset(ds.zone_index == z)
        res = _fit(
            train,
            cfg,
            progress=progress,
            progress_offset=progress_offset + k * cfg.epochs,
            progress_total=total,
            label=f"without {ds.zones[z]}",
        )
        out.append(
            LozoResult(
                held_out=ds.zones[z],
                train_zones=tuple(ds.zones[i] for i in train.present_zones),
                fit=evaluate_fit(res.module, held)[0],
                train_result=res,
            )
        )
    return out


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
