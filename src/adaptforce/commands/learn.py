"""`adaptforce learn --out learned_gain.json`: train the learned controller in closed loop."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape

from ..adaptation import ClosedLoopConfig
from ..config import load_scenario
from ..errors import InputError
from ..pipeline.learn import check_output
from ..pipeline.learn import learn as run_learn
from ..progress import rich_progress
from ._common import AllowLargeOpt, ScenarioOpt, console
from .train import _check_jax

_EPILOG = (
    "Examples:\n\n"
    "  adaptforce learn --out learned_gain.json                      # ~20 s on two cores\n\n"
    "  adaptforce learn --scenario my_arm.toml --out learned_gain.json --iterations 150\n\n"
    "  adaptforce evaluate --module module.json --learned learned_gain.json --out eval_out\n\n"
    "  adaptforce run --gain learned:learned_gain.json --reference-N 15 --out run_out\n\n"
    "The network is trained on simulated presses of randomised tissue (very soft to bony, "
    "relaxation, breathing) and robots (delays, lag, speed scaling, noise), not on the scenario's "
    "zones: the scenario gives the controller settings (\\[controller]) and the control period. "
    "Writes learned_gain.json and, beside it, <stem>_learning.png (training curve) and <stem>_gain.png "
    "(the learned loop gain). Needs the 'train' extra (JAX): pip install 'adaptforce\\[train]'."
)


def register(app: typer.Typer) -> None:
    @app.command("learn", epilog=_EPILOG)
    def learn(
        out: Annotated[Path, typer.Option("--out", "-o", help="Where to write learned_gain.json.",
                                          show_default=False)],
        scenario: ScenarioOpt = None,
        iterations: Annotated[
            int | None, typer.Option(help=f"Evolution-strategy updates (default {ClosedLoopConfig().iterations}).",
                                     show_default=False)
        ] = None,
        seed: Annotated[int, typer.Option(help="Seeds the worlds, the noise and the network.")] = 0,
        quick: Annotated[bool, typer.Option("--quick", help="A few seconds' training: a first look, not a "
                                            "controller to use.")] = False,
        allow_large: AllowLargeOpt = False,
    ) -> None:
        """Train the learned controller: a loop-gain network on the delay state, in closed loop.

        The controller is the improved loop on the predicted error (a Smith predictor on force);
        the network sets its loop gain per period from dimensionless features (errors over the
        settling band, the force in flight, the detector's uncertainty, noise, latency), so that
        it transfers to tissue and robots it never saw. Training is evolution strategies on a
        batched JAX model of the controller and the simulator, validated against both.
        """
        if iterations is not None and iterations < 1:
            raise InputError(f"--iterations {iterations}: must be >= 1")
        check_output(out)  # bad inputs fail here, before the progress bar
        scen = load_scenario(scenario)
        cfg = ClosedLoopConfig.quick(seed=seed) if quick else ClosedLoopConfig(seed=seed)
        if iterations is not None:
            cfg = dataclasses.replace(cfg, iterations=iterations)
        _check_jax()
        with rich_progress("learning") as progress:
            run = run_learn(scen, out, cfg, progress=progress, allow_large=allow_large)
        res = run.result
        ev = res.evaluation or {}
        console.print(f"trained {'-'.join(map(str, res.policy.layer_sizes))} on "
                      f"{res.policy.training.get('presses_simulated')} simulated presses in "
                      f"{res.compile_s + res.run_s:.1f} s (compile {res.compile_s:.1f} s)")
        if ev.get("policy") and ev.get("best_constant"):
            mine, best = ev["policy"], ev["best_constant"]
            console.print(
                f"on {ev['worlds']} held-out worlds of the training model: median settle/t_lb "
                f"{mine['median_settle_ratio']:.2f} (best constant gain g = {ev['best_constant_gain']:g}: "
                f"{best['median_settle_ratio']:.2f}), p90 overshoot {mine['p90_overshoot_N']:.2f} N "
                f"({best['p90_overshoot_N']:.2f} N), median last-second RMS {mine['median_steady_rms_N']:.3f} N "
                f"({best['median_steady_rms_N']:.3f} N)")
        console.print(f"wrote [bold]{escape(str(run.policy_path))}[/]")
        for p in run.figures:
            console.print(f"wrote {escape(str(p))}")
