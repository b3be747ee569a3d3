"""Options and output helpers shared by the CLI commands."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

console = Console()

ScenarioOpt = Annotated[
    Path | None,
    typer.Option(
        "--scenario",
        help="Scenario TOML (robot, sensor, zones, test; see examples/). Default: the built-in five-zone arm.",
        show_default=False,
    ),
]

RobotOpt = Annotated[str, typer.Option("--robot", help="Where to press: sim (the built-in simulator), ur or franka.")]

HostOpt = Annotated[
    str | None,
    typer.Option("--host", help="Robot address (ur, franka; default: the scenario's \\[backend] host).",
                 show_default=False),
]

AllowLargeOpt = Annotated[
    bool,
    typer.Option("--allow-large", help="Run the job even if its estimate is above the budget (2 h of wall "
                 "time or 4 GiB of memory); without it such a job is refused before it starts."),
]
