"""`adaptforce check-robot`: commissioning — connect, read the state, run the protocol checker."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.table import Table

from ..config import load_scenario
from ..errors import AdaptforceError
from ..progress import rich_progress
from ..robots.commissioning import commission_robot
from ._common import ScenarioOpt, console

_EPILOG = (
    "Examples:\n\n"
    "  adaptforce check-robot --robot ur --host 192.168.1.100 --scenario my_ur.toml          # reads only\n\n"
    "  adaptforce check-robot --robot ur --host 192.168.1.100 --scenario my_ur.toml --allow-motion\n\n"
    "  python -m adaptforce.robots.fake_ur &   # a fake UR controller on 127.0.0.1, then:\n\n"
    "  adaptforce check-robot --robot ur --host 127.0.0.1 --scenario examples/ur_scenario.toml --allow-motion\n\n"
    "Connects, prints the controller's identity and state, the start pose, the tool axis and the force "
    "convention, tares the sensor and listens at rest for --listen-s (force noise and range, measured "
    "period; press the probe by hand meanwhile and the force must go UP), then runs the "
    "protocol checker. Without --allow-motion nothing moves; with it the checker moves the probe a few "
    "millimetres: keep it OUT OF CONTACT. Exit status 0 when the checker passed, 1 otherwise."
)


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


def _print_check(check: Any) -> None:
    table = Table(title=f"protocol checker: {check.robot}")
    table.add_column("check")
    table.add_column("result")
    table.add_column("what it saw")
    style = {"pass": "[green]pass[/]", "fail": "[red]FAIL[/]", "skip": "[dim]skip[/]"}
    for r in check.results:
        status = getattr(r.status, "value", str(r.status))
        table.add_row(r.name, style.get(status, status) + ("" if r.required else " (optional)"), r.message)
    console.print(table)


def register(app: typer.Typer) -> None:
    @app.command("check-robot", epilog=_EPILOG)
    def check_robot(
        robot: Annotated[str, typer.Option("--robot", help="Backend: ur or franka.", show_default=False)],
        host: Annotated[
            str | None,
            typer.Option("--host", help="Controller address (default: the scenario's \\[backend] host).",
                         show_default=False),
        ] = None,
        scenario: ScenarioOpt = None,
        allow_motion: Annotated[
            bool, typer.Option("--allow-motion", help="Let the checker move the probe a little (out of contact!).")
        ] = False,
        no_zero: Annotated[
            bool, typer.Option("--no-zero", help="Do not tare the force sensor before listening.")
        ] = False,
        listen_s: Annotated[
            float, typer.Option("--listen-s", help="Seconds to listen at rest; press the probe by hand "
                                "meanwhile to check the force sign (the max must go up).", min=0.1, max=120.0)
        ] = 1.0,
    ) -> None:
        """Commission an arm: connect, read its state, listen at rest, run the protocol checker."""
        sc = load_scenario(Path(scenario) if scenario else None)
        with rich_progress("check-robot", transient=True) as progress:
            samples = max(2, round(listen_s / sc.robot.period_s))
            result = commission_robot(sc, robot, host, allow_motion=allow_motion, zero=not no_zero,
                                      samples=samples, progress=progress)
        console.print(f"[bold]{result.backend}[/] at [bold]{result.host}[/]", highlight=False)
        state = dict(result.state)
        controller = state.pop("controller", None)
        if isinstance(controller, dict):
            for k, v in controller.items():
                console.print(f"  {k}: {v}", highlight=False)
        for k, v in state.items():
            console.print(f"  {k}: {_fmt(v)}", highlight=False)
        if result.first is not None:
            o = result.first
            console.print(f"  first reading: position {o.position_m * 1e3:.3f} mm, force {o.force_N:.3f} N",
                          highlight=False)
        if not math.isnan(result.force_mean_N):
            console.print(f"  listening{' (tared)' if not no_zero else ''}: force {result.force_mean_N:.3f} ± "
                          f"{result.force_std_N:.3f} N (min {result.force_min_N:.3f}, max {result.force_max_N:.3f}); "
                          f"period {result.period_mean_s * 1e3:.1f} ms mean, {result.period_max_s * 1e3:.1f} ms max",
                          highlight=False)
        if result.check is not None:
            _print_check(result.check)
        if result.error:
            raise AdaptforceError(f"check-robot: {result.error}")
        if result.passed:
            console.print("[bold green]protocol checker passed[/]")
        else:
            console.print("[bold red]protocol checker FAILED[/]")
            raise typer.Exit(1)
