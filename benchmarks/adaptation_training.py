"""Epoch time of training the adaptation module: the jitted JAX epoch against plain NumPy, and
the fused leave-one-zone-out runs against the same runs one after the other.

The claims:

1. One JAX epoch (shuffle, ``lax.scan`` over every batch of 64, Adam) takes a fraction of a
   second on the paper-sized dataset (3 zones × 41 references × 1001 depths ≈ 123k rows), so
   the paper's 200 epochs take well under a minute. The reference in the same run is the same
   network, loss and Adam written in NumPy with hand-derived gradients, one Python iteration
   per batch (what a dependency-free implementation would do).
2. What ``adaptforce train`` runs with leave-one-zone-out (the run on all zones plus one run
   per held-out zone) trains faster fused into one program (``_fit_folds``) than as separate
   runs (``_fit`` per fold, the code it reproduces), and to the same weights up to float32
   round-off. The reference in the same run is the separate runs.

Usage::

    python benchmarks/adaptation_training.py                  # 123123 rows, paper net
    python benchmarks/adaptation_training.py --rows 20000 --hidden 32,32
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from adaptforce.adaptation import Dataset, TrainConfig, _fit, _init_params
from adaptforce.adaptation.training import _fit_folds, _fused_fns_cached, _fuses, _jax_fns_cached


def dataset(n: int, seed: int = 0, zones: int = 3) -> Dataset:
    """Random features with the real problem's scales and a smooth positive target, the rows
    split into ``zones`` equal zones (as the paper's three zones are)."""
    rng = np.random.default_rng(seed)
    feats = np.column_stack([rng.uniform(4, 24, n), rng.uniform(0, 120, n), rng.uniform(140, 27000, n)])
    kp = 0.09 / (1.0 + feats[:, 2] * 0.03 / (1.0 + feats[:, 0]))
    return Dataset(
        features=feats, kp=kp, zone_index=np.arange(n, dtype=np.int64) * zones // n,
        reference_index=np.zeros(n, dtype=np.int64), x_m=np.zeros(n),
        zones=tuple(f"zone {z}" for z in range(zones)), references_N=np.array([1.0]),
    )


def lozo_comparison(ds: Dataset, cfg: TrainConfig) -> None:
    """Claim 2: the run on all zones and the leave-one-zone-out runs, separate and fused."""
    masks = [np.ones(len(ds), dtype=bool), *(ds.zone_index != z for z in ds.present_zones)]
    # Both start uncompiled (claim 1 compiled the all-rows program).
    _jax_fns_cached.cache_clear()
    _fused_fns_cached.cache_clear()
    t0 = time.perf_counter()
    separate = [_fit(ds if m.all() else ds.subset(m), cfg) for m in masks]
    t_separate = time.perf_counter() - t0
    t0 = time.perf_counter()
    fused = _fit_folds(ds, masks, cfg)
    t_fused = time.perf_counter() - t0
    # Per epoch without the compiling first one: the separate runs' medians add up.
    sep_epoch = sum(float(np.median(r.epoch_time_s[1:])) for r in separate)
    fused_epoch = float(np.median(fused[0].epoch_time_s[1:]))
    dw = max(float(np.max(np.abs(a - b))) for f, s in zip(fused, separate, strict=True)
             for a, b in zip(f.module.weights + f.module.biases, s.module.weights + s.module.biases, strict=True))
    print(f"\nall zones + {len(masks) - 1} leave-one-zone-out runs ({len(masks)} runs), {cfg.epochs} epochs each")
    print(f"{'implementation':34s} {'s / epoch':>10s} {'total [s]':>10s} {'ratio':>7s}")
    print(f"{'separate runs (_fit, reference)':34s} {sep_epoch:10.3f} {t_separate:10.2f} {1.0:7.2f}")
    print(f"{'fused (_fit_folds, one program)':34s} {fused_epoch:10.3f} {t_fused:10.2f} {sep_epoch / fused_epoch:7.2f}")
    first = sum(float(r.epoch_time_s[0]) for r in separate)
    print(f"first epochs (compilation): separate {first:.2f} s, fused {fused[0].epoch_time_s[0]:.2f} s; "
          "totals include them")
    print(f"largest weight difference, fused against separate: {dw:.1e}")
    print(f"`adaptforce train` {'fuses' if _fuses(cfg, len(masks)) else 'does not fuse'} these runs "
          "(it fuses while runs × widest hidden layer ≤ 64)")


def numpy_epochs(ds: Dataset, cfg: TrainConfig, epochs: int) -> list[float]:
    """The same training in NumPy (manual backprop through ReLU layers, Adam), timed per epoch."""
    mean, std = ds.features.mean(0), ds.features.std(0)
    xz = ((ds.features - mean) / std).astype(np.float32)
    scale = float(np.sqrt(np.mean(ds.kp**2)))
    yz = (ds.kp / scale).astype(np.float32)
    rng = np.random.default_rng(cfg.seed)
    params = [[w.copy(), b.copy()] for w, b in _init_params(rng, cfg.layer_sizes, xz, float(yz.mean()))]
    m = [[np.zeros_like(w), np.zeros_like(b)] for w, b in params]
    v = [[np.zeros_like(w), np.zeros_like(b)] for w, b in params]
    b1, b2, eps, lr, step = 0.9, 0.999, 1e-8, cfg.learning_rate, 0
    n, bs = len(ds), cfg.batch_size
    times = []
    for _ in range(epochs):
        t0 = time.perf_counter()
        perm = rng.permutation(n)
        for k in range(n // bs):
            idx = perm[k * bs:(k + 1) * bs]
            x, y = xz[idx], yz[idx]
            acts = [x]
            for w, b in params:
                acts.append(np.maximum(acts[-1] @ w + b, 0.0))
            g = (2.0 / bs) * (acts[-1][:, 0] - y)[:, None]
            step += 1
            for i in range(len(params) - 1, -1, -1):
                g = g * (acts[i + 1] > 0)
                gw, gb = acts[i].T @ g, g.sum(0)
                g = g @ params[i][0].T
                for j, gr in enumerate((gw, gb)):
                    m[i][j] = b1 * m[i][j] + (1 - b1) * gr
                    v[i][j] = b2 * v[i][j] + (1 - b2) * gr * gr
                    mh = m[i][j] / (1 - b1**step)
                    vh = v[i][j] / (1 - b2**step)
                    params[i][j] -= lr * mh / (np.sqrt(vh) + eps)
        times.append(time.perf_counter() - t0)
    return times


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rows", type=int, default=3 * 41 * 1001)
    ap.add_argument("--hidden", default="6,3")
    ap.add_argument("--epochs", type=int, default=4, help="timed epochs per implementation (default 4)")
    ap.add_argument("--zones", type=int, default=3, help="zones of the leave-one-zone-out comparison (default 3)")
    args = ap.parse_args()
    cfg = TrainConfig(hidden=tuple(int(h) for h in args.hidden.split(",")), epochs=args.epochs + 1,
                      leave_one_zone_out=False)
    ds = dataset(args.rows, zones=args.zones)
    res = _fit(ds, cfg)
    jax_epoch = float(np.median(res.epoch_time_s[1:]))
    np_epoch = float(np.median(numpy_epochs(ds, cfg, max(1, args.epochs // 2))))
    print(f"adaptation module {'-'.join(map(str, cfg.layer_sizes))}, {args.rows} rows, batch {cfg.batch_size} "
          f"({args.rows // cfg.batch_size} updates per epoch)")
    print(f"{'implementation':34s} {'s / epoch':>10s} {'200 epochs [s]':>15s} {'ratio':>7s}")
    print(f"{'JAX (jitted epoch, lax.scan)':34s} {jax_epoch:10.3f} {200 * jax_epoch:15.1f} {1.0:7.2f}")
    print(f"{'NumPy (manual backprop + Adam)':34s} {np_epoch:10.3f} {200 * np_epoch:15.1f} {np_epoch / jax_epoch:7.2f}")
    print(f"JAX first epoch (includes compilation): {res.epoch_time_s[0]:.2f} s")
    if args.zones >= 2:
        lozo_comparison(ds, cfg)


if __name__ == "__main__":
    main()
