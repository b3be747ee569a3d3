"""`adaptforce fit`: indentation CSVs → models.json (+ the Fig. 6 plot beside it)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.table import Table

from ..errors import InputError
from ..pipeline.fit import fit_and_save
from ..progress import rich_progress
from ._common import console

HELP = (
    "Fit f(x) = a·exp(−b·x) + c to each zone's mean indentation curve (paper eq. 3, Fig. 6).\n\n"
    "The trials of a file are averaged on the depth range they all cover, then fitted by nonlinear "
    "least squares. Writes models.json (a, b, c with standard errors, RMSE, R², depth range, trials) "
    "and, beside it, a PNG of the data (solid) and the fits (dashed)."
)

EPILOG = (
    "[b]Examples[/b]\n\n"
    "  adaptforce fit runs/arm/indentation/*.csv --out runs/arm/models.json\n\n"
    "  adaptforce fit lab/forearm.csv lab/biceps.csv --out lab/models.json\n\n"
    "A CSV has the columns [b]trial,depth_m,force_N[/b] (SI units; depth below the contact point), "
    "one file per zone, with '#' comment lines allowed on top ('# zone: NAME' names the zone, else "
    "the file name does). Depths may be unsorted or repeated; without a trial column the whole file "
    "is one trial."
)


def register(app: typer.Typer) -> None:
    @app.command("fit", help=HELP, epilog=EPILOG)
    def fit(
        csv_files: Annotated[
            list[Path], typer.Argument(metavar="CSV", help="Indentation CSVs, one per zone.", show_default=False)
        ],
        out: Annotated[Path, typer.Option("--out", help="models.json to write; the plot goes beside it (.png).")],
        plot: Annotated[bool, typer.Option("--plot/--no-plot", help="Also write the force-depth figure.")] = True,
    ) -> None:
        if out.is_dir():
            raise InputError(f"{out}: --out must be a file such as models.json, not a folder")
        with rich_progress("fit", transient=True) as progress:
            result = fit_and_save(csv_files, out, plot=plot, progress=progress)

        trials = sorted({zm.n_trials for zm in result.zone_models})
        table = Table(
            title=f"Tissue models f(x) = a·exp(−b·x) + c (± standard error; {'/'.join(map(str, trials))} trials)",
            title_justify="left", box=None, padding=(0, 1, 0, 0), header_style="bold underline",
        )
        for col in ("zone", "a [N]", "b [1/m]", "c [N]", "RMSE [N]", "R²", "depth [mm]"):
            table.add_column(escape(col), justify="left" if col == "zone" else "right", no_wrap=True,
                             min_width=len(col))
        for zm in result.zone_models:
            f = zm.fit
            assert f is not None  # fitted models always carry their statistics
            m = zm.model
            table.add_row(
                zm.name,
                _pm(m.a, f.a_stderr),
                _pm(m.b, f.b_stderr),
                _pm(m.c, f.c_stderr),
                f"{f.rmse_N:.3f}",
                f"{f.r2:.5f}",
                f"{f.depth_min_m * 1e3:.1f}–{f.depth_max_m * 1e3:.1f}",
            )
        console.print(table)
        console.print(f"wrote {result.models_path}", highlight=False)
        if result.figure_path is not None:
            console.print(f"wrote {result.figure_path}", highlight=False)


def _pm(value: float, err: float) -> str:
    """``value±err`` with the error to one significant digit and the value to the same place."""
    if not (math.isfinite(err) and err > 0):
        return f"{value:.4g}"
    decimals = min(max(0, -math.floor(math.log10(err))), 6)
    return f"{value:.{decimals}f}±{err:.{decimals}f}"
