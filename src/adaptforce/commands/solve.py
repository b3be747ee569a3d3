"""`adaptforce solve models.json --out policies.npz`: optimal Kp(x) policies by value iteration."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.table import Table

from ..config import load_scenario
from ..errors import InputError
from ..pipeline.solve import solve_and_save
from ..progress import rich_progress
from ..value_iteration import SolveConfig
from ._common import AllowLargeOpt, ScenarioOpt, console

HELP = (
    "Learn the optimal gain policy Kp(x) of every zone and reference force by value iteration "
    "(paper §II-C, §III-B, Fig. 7).\n\n"
    "Dynamics dx/dt = Kp·(f_r − f(x)) with each zone's fitted model f, cost "
    "∫ a_e·(f_r − f)² + b_u·Kp² dt, exact one-step flow, paper settings by default: depth 0–0.02 m "
    "on 1001 nodes, Kp 0–1 m/(N·s) on 1000 values, a_e = 1, b_u = 40, time step 0.03 s, references "
    "4–24 N every 0.5 N. Writes policies.npz and, beside it, a PNG of the policies for 5–20 N."
)

EPILOG = (
    "[b]Examples[/b]\n\n"
    "  adaptforce solve runs/arm/models.json --out runs/arm/policies.npz\n\n"
    "  adaptforce solve models.json --out deep/policies.npz --config solve.toml\n\n"
    "  adaptforce solve models.json --out policies_latency.npz --latency-aware --scenario my_robot.toml\n\n"
    "A solve config is TOML; every key is optional (these are the defaults):\n\n"
    "  \\[grid]    x_min_m = 0.0, x_max_m = 0.02, x_points = 1001, kp_min = 0.0, kp_max = 1.0, kp_points = 1000\n\n"
    "  \\[cost]    error_weight = 1.0, gain_weight = 40.0\n\n"
    "  \\[solver]  time_step_s = 0.03, references_N = \\[4.0, 4.5, ..., 24.0], discount = 1.0, "
    "tolerance = 1e-4, max_iterations = 2000, stable_sweeps = 2, evaluation_sweeps = 50\n\n"
    "A solve stops when the span of the change of J is at most tolerance and the policy has not "
    "changed for stable_sweeps Bellman sweeps, or after max_iterations sweeps. A reference that a "
    "zone cannot reach inside the depth grid is reported with the fix (usually a larger x_max_m)."
)


def register(app: typer.Typer) -> None:
    @app.command("solve", help=HELP, epilog=EPILOG)
    def solve(
        models: Annotated[
            Path, typer.Argument(metavar="MODELS_JSON", help="models.json from `adaptforce fit`.", show_default=False)
        ],
        out: Annotated[
            Path, typer.Option("--out", "-o", help="policies.npz to write; the plot goes beside it (.png).",
                               show_default=False)
        ],
        config: Annotated[
            Path | None,
            typer.Option("--config", help="Solve TOML with \\[grid], \\[cost], \\[solver] (see below).",
                         show_default=False),
        ] = None,
        plot: Annotated[bool, typer.Option("--plot/--no-plot", help="Also write the Fig. 7 PNG.")] = True,
        latency_aware: Annotated[
            bool,
            typer.Option(
                "--latency-aware",
                help="Solve latency-feasible policies for the robot of --scenario: Euler steps of "
                "h = T_d/gain_margin and gains on [0, 0.05] m/(N·s) (on top of --config).",
            ),
        ] = False,
        scenario: ScenarioOpt = None,
        allow_large: AllowLargeOpt = False,
    ) -> None:
        if scenario is not None and not latency_aware:
            raise InputError("--scenario only matters with --latency-aware (it gives the robot's loop latency)")
        cfg = SolveConfig.load(config)
        if latency_aware:
            cfg = SolveConfig.latency_aware(load_scenario(scenario), base=cfg)
        with rich_progress("solve", transient=True) as progress:
            result = solve_and_save(models, out, config=cfg, plot=plot, progress=progress,
                                    allow_large=allow_large)

        ps = result.policy_set
        n_r = len(ps.references_N)
        refs = f"{ps.references_N[0]:g}–{ps.references_N[-1]:g} N" if n_r > 1 else f"{ps.references_N[0]:g} N"
        table = Table(
            title=f"Policies: {len(ps.zones)} zones × {n_r} references ({refs}) on "
                  f"{len(ps.x_m)} depths × {len(ps.kp_grid)} gains, solved in {result.elapsed_s:.2f} s",
            title_justify="left", box=None, padding=(0, 1, 0, 0), header_style="bold underline",
        )
        for col in ("zone", "converged", "sweeps", "Kp(0) [m/(N·s)]", "max Kp", "unreachable"):
            table.add_column(escape(col), justify="left" if col in ("zone", "unreachable") else "right",
                             no_wrap=col != "unreachable")
        for z, name in enumerate(ps.zones):
            ok = ps.reachable[z]
            kp0 = ps.kp[z, ok, 0] if ok.any() else ps.kp[z, :, 0]
            bad = ps.references_N[~ok]
            table.add_row(
                name,
                f"{int(ps.converged[z].sum())}/{n_r}",
                f"{int(ps.iterations[z].min())}–{int(ps.iterations[z].max())}",
                f"{kp0.min():.3f}–{kp0.max():.3f}",
                f"{(ps.kp[z, ok] if ok.any() else ps.kp[z]).max():.3f}",
                "none" if bad.size == 0 else ", ".join(f"{r:g}" for r in bad) + " N",
            )
        console.print(table)
        stuck = [(ps.zones[z], ps.references_N[r]) for z, r in zip(*((~ps.converged).nonzero()), strict=True)]
        if stuck:
            listed = ", ".join(f"{zn} {r:g} N" for zn, r in stuck[:8]) + (" ..." if len(stuck) > 8 else "")
            console.print(f"[yellow]warning:[/] {len(stuck)} policies hit max_iterations before converging "
                          f"({listed}); raise [solver] max_iterations or the tolerance.", highlight=False)
        for message in result.warnings:
            console.print(f"[yellow]warning:[/] {escape(message)}", highlight=False, soft_wrap=True)
        console.print(f"wrote {result.policies_path}", highlight=False)
        if result.figure_path is not None:
            console.print(f"wrote {result.figure_path}", highlight=False)
