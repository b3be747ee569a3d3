"""`adaptforce report DIR`: (re)write DIR/report.md from the artifacts and figures in DIR."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ..report import write_report
from ._common import console


def register(app: typer.Typer) -> None:
    @app.command(
        "report",
        epilog=(
            "Example: adaptforce report demo_out    # after `adaptforce demo --out demo_out`\n\n"
            "Example: adaptforce report eval_out    # after `adaptforce evaluate ... --out eval_out`"
        ),
    )
    def report(
        run_dir: Annotated[
            Path,
            typer.Argument(help="Output folder of `adaptforce demo` or `adaptforce evaluate`.", show_default=False),
        ],
    ) -> None:
        """Write DIR/report.md: every figure in DIR (tissue fits, policies, training, Fig. 9) and the
        comparison table, with short explanations. Needs no computation; safe to re-run."""

        path = write_report(run_dir)
        console.print(f"wrote [bold]{path}[/]")
