"""`adaptforce train policies.npz --out module.json`: fit the adaptation module to the policies."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich import box
from rich.markup import escape
from rich.table import Table

from ..adaptation import load_train_config
from ..errors import InputError
from ..pipeline.train import train_from_file
from ..progress import rich_progress
from ..value_iteration import load_policies
from ._common import AllowLargeOpt, console

_EPILOG = (
    "Examples:\n\n"
    "  adaptforce train policies.npz --out module.json                 # the paper's 3-6-3-1 net, 200 epochs\n\n"
    "  adaptforce train policies.npz --out big/module.json --hidden 32,32 --epochs 400\n\n"
    "  adaptforce train policies.npz --out module.json --config train.toml --no-lozo\n\n"
    "Writes module.json and, beside it, <stem>_train_loss.png, <stem>_train_kp.png and (with --lozo) "
    "<stem>_train_lozo.png. Needs the 'train' extra (JAX, optax): pip install 'adaptforce\\[train]'."
)


def _parse_hidden(text: str) -> tuple[int, ...]:
    try:
        sizes = tuple(int(p) for p in text.replace(" ", "").split(",") if p)
    except ValueError:
        raise InputError(f"--hidden {text!r}: expected comma-separated layer widths such as 6,3") from None
    if not sizes:
        raise InputError(f"--hidden {text!r}: expected comma-separated layer widths such as 6,3")
    return sizes


def register(app: typer.Typer) -> None:
    @app.command("train", epilog=_EPILOG)
    def train(
        policies: Annotated[
            Path, typer.Argument(help="policies.npz from `adaptforce solve`.", show_default=False)
        ],
        out: Annotated[
            Path, typer.Option("--out", "-o", help="Where to write module.json.", show_default=False)
        ],
        config: Annotated[
            Path | None,
            typer.Option(
                "--config",
                help="TOML with any of: hidden, epochs, learning_rate, batch_size, micro_batches, "
                "micro_batch_mode, seed, leave_one_zone_out. Options below override it.",
                show_default=False,
            ),
        ] = None,
        epochs: Annotated[int | None, typer.Option(help="Epochs (paper: 200).", show_default=False)] = None,
        seed: Annotated[
            int | None, typer.Option(help="Seed of init and shuffling (default 0).", show_default=False)
        ] = None,
        hidden: Annotated[
            str | None,
            typer.Option(help="Hidden layer widths, e.g. 6,3 (the paper's, default) or 32,32.", show_default=False),
        ] = None,
        learning_rate: Annotated[
            float | None,
            typer.Option("--learning-rate", "--lr", help="Adam step size (paper: 1e-4).", show_default=False),
        ] = None,
        lozo: Annotated[
            bool | None,
            typer.Option(
                "--lozo/--no-lozo",
                help="Leave-one-zone-out check: train on n-1 zones, predict the held-out one "
                "(default on; costs one extra training per zone).",
                show_default=False,
            ),
        ] = None,
        allow_large: AllowLargeOpt = False,
    ) -> None:
        """Train the adaptation module (MLP \\[r, f, df/dx] → Kp) on value-iteration policies.

        Standardizes the features, trains with Adam on MSE (JAX, the whole epoch jitted), reports
        the fit per zone (R², MAE, worst point) and the leave-one-zone-out generalization, and
        writes module.json (weights, normalization, Kp range, settings, losses) plus figures.
        """

        overrides: dict[str, Any] = {}
        if epochs is not None:
            overrides["epochs"] = epochs
        if seed is not None:
            overrides["seed"] = seed
        if hidden is not None:
            overrides["hidden"] = list(_parse_hidden(hidden))
        if learning_rate is not None:
            overrides["learning_rate"] = learning_rate
        if lozo is not None:
            overrides["leave_one_zone_out"] = lozo
        cfg = load_train_config(config, overrides)
        _check_jax()
        policy_set = load_policies(policies)  # bad input fails here, before the progress bar
        with rich_progress("training") as progress:
            run = train_from_file(policy_set, out, cfg, progress=progress, source=policies.name,
                                  allow_large=allow_large)
        _summary(run)


def _check_jax() -> None:
    import importlib.util

    missing = [m for m in ("jax", "optax") if importlib.util.find_spec(m) is None]
    if missing:
        raise InputError(
            f"training needs {' and '.join(missing)}; install the 'train' extra: pip install 'adaptforce[train]'"
        )


def _summary(run: Any) -> None:
    res = run.result
    mod = res.module
    cfg = res.config
    t = mod.training
    console.print(
        f"trained [bold]{'-'.join(map(str, mod.layer_sizes))}[/] on {t['n_rows']} rows "
        f"({len(t['zones'])} zones, {len(t['skipped_policies'])} policies skipped) for {cfg.epochs} epochs "
        f"in {res.train_time_s:.1f} s ({res.epoch_time_median_s * 1e3:.0f} ms/epoch); "
        f"final RMSE {res.rmse_history[-1]:.3g} m/(N·s), Kp range [{mod.kp_min:.3g}, {mod.kp_max:.3g}]"
    )
    if res.dead_units:
        console.print(f"[yellow]warning:[/] {res.dead_units} unit(s) are inactive on every training row")

    def table(title: str, fits: list[Any], first: str) -> Table:
        tab = Table(
            title=title, title_justify="left", box=box.SIMPLE_HEAD, pad_edge=False,
            caption="Kp in m/(N·s). near x*: rows with |f − r| ≤ max(5 % of r, 0.5 N). worst: r, x: VI → net",
            caption_justify="left",
        )
        tab.add_column(first, no_wrap=True)
        for col in ("rows", "R²", "MAE", "MAE near x*"):
            tab.add_column(col, justify="right", no_wrap=True)
        tab.add_column("worst point")
        for f in fits:
            w = f.worst
            tab.add_row(
                escape(f.zone), str(f.n_rows), f"{f.r2:.3f}", f"{f.mae:.2g}", f"{f.mae_near_equilibrium:.2g}",
                f"{w.reference_N:g} N, {w.x_m * 1e3:.1f} mm: {w.kp_true:.3g} → {w.kp_pred:.3g}",
            )
        return tab

    console.print(table("Fit per zone (trained on all zones)", res.zone_fits, "zone"))
    if run.lozo:
        console.print(table("Leave-one-zone-out (trained without the zone, predicting it)", [r.fit for r in run.lozo],
                            "held out"))
    elif run.lozo_note:
        console.print(f"[yellow]note:[/] {run.lozo_note}")
    console.print(f"wrote [bold]{escape(str(run.module_path))}[/]")
    for p in run.figures:
        console.print(f"wrote {escape(str(p))}")
