"""Closed-loop goals of issue 10, for every controller, per world (a benchmark, not a test).

All 5 zones × references {5, 10, 15, 20} N × 3 seeds, every controller of ``adaptforce evaluate``
on the same trials: the references ``fixed_pi`` and ``stiffness_sched``; the analytic rules with
the module's latency knowledge, detector and integral band, ``cap_only``, ``sched_cap`` and
``smith`` (each tuned by the same search); the value-iteration oracle; the paper's controller
(``module_paper``); the value-iteration module in the improved loop (``module``); and the
learned controller (``learned``: the smith loop with its loop gain from a network trained in
closed loop). ``smith`` is also the ablation of ``learned``: the same loop with the network
replaced by the best constant gain.

Per controller the goal table: settling median ≤ 0.5 s and worst ≤ 1.0 s, overshoot ≤ 1 N, SS
RMS ≤ 0.3 N, no retract, and beside them settle/t_lb (median ≤ 1.2, worst ≤ 2.5; t_lb the
full-speed travel time from contact to the band) and the share of REGULATE periods in which the
cap, a floor or a clip set Kp (≤ 20 %); then the headline: per metric the best controller, and
the learned rows against the best analytic rule. Last, the controller step of ``learned`` and
``module`` (wall and CPU time, p50/p99; goal p99 ≤ 50 µs).

Worlds (``--world``, or ``--scenario FILE``): see :data:`WORLD_NOTES`. The modules are trained
for the world's robot (collect → fit → solve → train, as ``adaptforce demo`` does) and the
learned controller by ``adaptforce learn`` (its worlds are randomised, not the benchmark's),
unless given.

Usage::

    python benchmarks/closed_loop.py                                   # default world
    python benchmarks/closed_loop.py --world noise
    python benchmarks/closed_loop.py --world all                       # every world, one after another
    python benchmarks/closed_loop.py --module demo_out/module_latency.json --paper-module demo_out/module.json \\
        --learned demo_out/learned_gain.json
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any


def _progress(label: str) -> Callable[[int, int, str], None]:
    last = [0.0]

    def report(done: int, total: int, message: str) -> None:
        now = time.perf_counter()
        if now - last[0] > 2.0 or done == total:
            last[0] = now
            print(f"  [{label}] {done}/{total} {message}", file=sys.stderr, flush=True)

    return report


WORLDS = ("default", "delay", "noise", "underestimate", "breathing", "misassumed", "unseen")
WORLD_NOTES = {
    "default": "the default scenario",
    "delay": "2 periods of command and 2 of sensor delay, 40 ms lag",
    "noise": "force noise σ = 0.3 N",
    "underestimate": "the arm travels 1.3× the commanded distance: the command path is 30 % stiffer than the "
                     "detector's ŝ (a stiffness under-estimate of 23 %)",
    "breathing": "1.5 mm of surface motion at 0.25 Hz on every zone",
    "misassumed": "more delay than the controller is told: the arm has 2+2 periods of delay and 40 ms lag, "
                  "the [controller] section still says 1+1 periods and 20 ms",
    "unseen": "other tissue (very soft to bony, two relaxation times, up to 45 % relaxing), 2+1 periods of "
              "delay, 30 ms lag, σ = 0.2 N with a 0.3 N bias, 1 mm breathing at 0.2 Hz",
}


def world(name: str, scenario: Path | None = None) -> Any:
    """The scenario of a named world (or of a file)."""
    import dataclasses

    from adaptforce.config import ForceModel, PronyTerm, SurfaceMotion, load_scenario
    from adaptforce.control import ControllerConfig

    base = load_scenario(scenario)
    rep = dataclasses.replace
    if name == "delay":
        return rep(base, robot=rep(base.robot, command_delay_steps=2, tracking_time_constant_s=0.04),
                   sensor=rep(base.sensor, delay_steps=2))
    if name == "noise":
        return rep(base, sensor=rep(base.sensor, noise_std_N=0.3))
    if name == "underestimate":
        return rep(base, robot=rep(base.robot, velocity_gain=1.3))
    if name == "breathing":
        return rep(base, zones=tuple(rep(z, surface_motion=SurfaceMotion(amplitude_m=0.0015, frequency_Hz=0.25))
                                     for z in base.zones))
    if name == "misassumed":
        told = {"command_delay_steps": base.robot.command_delay_steps, "detector_delay_steps": base.sensor.delay_steps,
                "tracking_time_constant_s": base.robot.tracking_time_constant_s}
        return rep(base, robot=rep(base.robot, command_delay_steps=2, tracking_time_constant_s=0.04),
                   sensor=rep(base.sensor, delay_steps=2), controller={**base.controller, **told,
                   "loop_latency_s": ControllerConfig.for_scenario(base).loop_latency_s})
    if name == "unseen":
        # Tissue none of the built-in zones has: from a soft belly to thin tissue on bone, with two
        # relaxation times; the modeled flags stay as in the base, so the modules train on the first three.
        laws = [(1.5, -120.0), (3.0, -420.0), (0.8, -150.0), (4.0, -520.0), (1.0, -300.0)]
        relax = [((0.30, 0.2), (0.15, 2.5)), ((0.2, 0.1), (0.1, 1.5)), ((0.35, 0.3), (0.1, 3.0)),
                 ((0.15, 0.15), (0.1, 1.0)), ((0.25, 0.5), (0.2, 2.0))]
        zones = tuple(rep(z, force_model=ForceModel(a=a, b=b, c=-a),
                          relaxation=tuple(PronyTerm(g=g, tau_s=t) for g, t in rl),
                          surface_motion=SurfaceMotion(amplitude_m=0.001, frequency_Hz=0.2))
                      for z, (a, b), rl in zip(base.zones, laws, relax, strict=False))
        return rep(base, zones=zones, robot=rep(base.robot, command_delay_steps=2, tracking_time_constant_s=0.03),
                   sensor=rep(base.sensor, noise_std_N=0.2, bias_N=0.3))
    return base


def train_modules(work: Path, scen: Any) -> tuple[Path, Path]:
    """collect → fit → solve (paper and latency-aware) → train, as `adaptforce demo` does.

    Returns (latency-aware module, paper module). Training without leave-one-zone-out.
    """
    from adaptforce.adaptation import TrainConfig, train_from_file
    from adaptforce.demo import FULL, _solve
    from adaptforce.indentation import collect_indentation, fit_and_save

    collected = collect_indentation(scen, work, trials=FULL.trials, seed=0, progress=_progress("collect"))
    fitted = fit_and_save(collected.csv_paths, work / "models.json", plot=False)
    cfg = TrainConfig(leave_one_zone_out=False)
    paper = _solve(fitted.zone_models, FULL.solve, work / "policies.npz", _progress("solve"))
    latency = _solve(fitted.zone_models, FULL.solve, work / "policies_latency.npz", _progress("solve latency"),
                     latency_from=scen)
    p = train_from_file(paper, work / "module.json", cfg, figures=False, progress=_progress("train paper"))
    q = train_from_file(latency, work / "module_latency.json", cfg, figures=False,
                        progress=_progress("train latency"))
    return q.module_path, p.module_path


def measure_step_us(module_path: Path, repeats: int = 20, *, kind: str = "module") -> dict[str, float]:
    """Per-period cost of HybridController.step (detector + module + PID + modes + safety) [µs].

    Records the observations of one press (forearm_volar, 15 N), then replays them ``repeats``
    times through a fresh controller, timing every step: wall clock and thread CPU time (on a
    shared machine the wall p99 also measures the scheduler). ``kind``: ``module`` (module.json,
    improved loop) or ``learned`` (learned_gain.json, the learned controller).
    """
    import numpy as np

    from adaptforce.adaptation import AdaptationModule, LearnedGain, load_learned_gain
    from adaptforce.config import load_scenario
    from adaptforce.control import ControllerConfig, HybridController, ModuleGain
    from adaptforce.robots.factory import make_robot

    scen = load_scenario(None)
    if kind == "learned":
        cfg = ControllerConfig.for_scenario(scen, error_prediction=True)
        policy = load_learned_gain(module_path)

        def gain() -> Any:
            return LearnedGain.for_config(policy, cfg)
    else:
        cfg = ControllerConfig.for_scenario(scen)
        module = AdaptationModule.load(module_path)

        def gain() -> Any:
            return ModuleGain(module)
    robot = make_robot(scen, "forearm_volar", seed=0)
    robot.zero_force()
    ctl = HybridController(gain(), cfg, scen.safety)
    obs_log = []
    for _ in range(int(scen.test.duration_s / scen.robot.period_s)):
        obs = robot.read()
        obs_log.append(obs)
        robot.command_velocity(ctl.step(obs, 15.0, scen.robot.period_s).velocity_m_s)
        robot.wait()
    wall, cpu = [], []
    dt = scen.robot.period_s
    for _ in range(repeats):
        ctl = HybridController(gain(), cfg, scen.safety)
        for obs in obs_log:
            t0, c0 = time.perf_counter_ns(), time.thread_time_ns()
            ctl.step(obs, 15.0, dt)
            c1, t1 = time.thread_time_ns(), time.perf_counter_ns()
            wall.append(t1 - t0)
            cpu.append(c1 - c0)
    w, c = np.array(wall) / 1e3, np.array(cpu) / 1e3
    return {"wall_p50": float(np.percentile(w, 50)), "wall_p99": float(np.percentile(w, 99)),
            "cpu_p50": float(np.percentile(c, 50)), "cpu_p99": float(np.percentile(c, 99)), "n": float(w.size)}


def run_world(name: str, args: argparse.Namespace, work: Path) -> None:
    """Train what is missing, evaluate every controller, print the tables of one world."""
    from adaptforce.adaptation import load_module
    from adaptforce.control import ControllerConfig
    from adaptforce.evaluation import evaluate, goal_markdown, headline
    from adaptforce.evaluation.grid import with_tissue_offset
    from adaptforce.pipeline.learn import learn

    scen = world(name, args.scenario)
    t0 = time.perf_counter()
    latency, paper = args.module, args.paper_module
    if latency is None or paper is None:
        latency, paper = train_modules(work / "pipeline", scen)
    learned = args.learned
    if learned is None:
        # As the demo: the learned controller's detector takes f₀ from the module's fitted tissue.
        learned = learn(with_tissue_offset(scen, load_module(latency)), work / "pipeline" / "learned_gain.json",
                        figures=False, progress=_progress("learn")).policy_path
    t_train = time.perf_counter() - t0
    t_d = ControllerConfig.for_scenario(scen).loop_latency_s
    print(f"\n## world {name!r}: {WORLD_NOTES.get(name, 'from ' + str(args.scenario))}")
    print(f"{len(scen.zones)} zones × references {list(scen.test.references_N)} N × seeds {list(scen.test.seeds)}; "
          f"σ = {scen.sensor.noise_std_N} N, {scen.robot.command_delay_steps} + {scen.sensor.delay_steps} periods "
          f"of command + sensor delay, {scen.robot.tracking_time_constant_s * 1e3:g} ms lag "
          f"(the controller's T_d = {t_d * 1e3:.1f} ms)\n")
    result = evaluate(scen, latency, work / name, paper_module=paper, learned=learned,
                      progress=_progress("evaluate"), write_logs=args.out is not None)
    print(goal_markdown(result.summary))
    for line in headline(result.summary):
        print(f"- {line}")
    print(f"\nwall time: modules {t_train:.1f} s, evaluation {result.wall_time_s:.1f} s "
          f"({len(result.records)} presses)", flush=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--world", choices=(*WORLDS, "all"), default="default",
                        help="built-in world, or all of them (default: default)")
    parser.add_argument("--scenario", type=Path, help="start from this scenario file instead of the default")
    parser.add_argument("--module", type=Path, help="latency-aware module.json (default: train one for the world)")
    parser.add_argument("--paper-module", type=Path, help="paper module.json (default: train one for the world)")
    parser.add_argument("--learned", type=Path, help="learned_gain.json (default: adaptforce learn)")
    parser.add_argument("--out", type=Path, help="keep the evaluations here (default: a temporary folder)")
    args = parser.parse_args(argv)

    names = WORLDS if args.world == "all" else (args.world,)
    with tempfile.TemporaryDirectory() as tmp:
        work = args.out or Path(tmp)
        for name in names:
            run_world(name, args, work)
        for label, path in (("learned", args.learned or work / "pipeline" / "learned_gain.json"),
                            ("module", args.module or work / "pipeline" / "module_latency.json")):
            if not Path(path).exists():
                continue
            st = measure_step_us(Path(path), kind=label)
            verdict = "PASS" if st["wall_p99"] <= 50 else ("PASS on CPU time" if st["cpu_p99"] <= 50 else "FAIL")
            print(f"controller step ({label}), {st['n']:.0f} steps: wall p50 {st['wall_p50']:.1f} µs, "
                  f"p99 {st['wall_p99']:.1f} µs; thread-CPU p50 {st['cpu_p50']:.1f} µs, p99 {st['cpu_p99']:.1f} µs "
                  f"(goal p99 ≤ 50 µs): {verdict}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
