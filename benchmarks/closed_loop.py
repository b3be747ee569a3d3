"""Closed-loop goals of issue 5, for every controller (a benchmark, not a test).

All 5 zones × references {5, 10, 15, 20} N × 3 seeds, every controller on the same trials:
fixed-gain PI (tuned on the modeled zones), analytic stiffness scheduling (tuned the same way),
the value-iteration oracle (true tissue model), the adaptation module trained on the paper's
value iteration with the paper preset (``module_paper``), and the module trained on
latency-aware value iteration (Euler steps of e·T_d for this world's robot) with the improved
controller (``module``). Two more rows, on the same trials, isolate what the learning adds:
``cap_only`` (the improved controller with an unbounded gain: the latency cap alone decides) and
``paper_vi_improved`` (the paper's module with the improved controller). For each module row it
prints how often the latency cap bound (lowered the policy's Kp) over all REGULATE periods.

Per controller, the measured value and PASS/FAIL of each goal:

* settling within 0.5 s median and 1.0 s worst;
* overshoot ≤ 1.0 N worst;
* steady-state RMS error ≤ 0.3 N (worst press);
* no RETRACT;

and the module's worst-case settling on the unseen zones as a ratio to the fixed-gain PI's
(the reference of the same run), and the controller step p99 (goal: < 50 µs).

Worlds: ``default`` (the default scenario), ``delay`` (2 periods of command and 2 of sensor
delay, 40 ms lag), ``noise`` (σ = 0.3 N), or ``--scenario FILE``. The modules are trained for
the world's robot (collect → fit → solve → train, as ``adaptforce demo`` does) unless given.

Usage::

    python benchmarks/closed_loop.py                                   # default world, trains both modules
    python benchmarks/closed_loop.py --world delay
    python benchmarks/closed_loop.py --module demo_out/module_latency.json --paper-module demo_out/module.json
    python benchmarks/closed_loop.py --world noise --out bench_out     # keep metrics, logs, figures
"""

from __future__ import annotations

import argparse
import math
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


WORLDS = ("default", "delay", "noise", "underestimate", "breathing", "unseen")
WORLD_NOTES = {
    "default": "the default scenario",
    "delay": "2 periods of command and 2 of sensor delay, 40 ms lag",
    "noise": "force noise σ = 0.3 N",
    "underestimate": "the arm travels 1.3× the commanded distance: the command path is 30 % stiffer than the "
                     "detector's ŝ (a stiffness under-estimate of 23 %)",
    "breathing": "1.5 mm of surface motion at 0.25 Hz on every zone",
    "unseen": "other tissue (very soft to bony, two relaxation times, up to 45 % relaxing), 2+1 periods of "
              "delay, 30 ms lag, σ = 0.2 N with a 0.3 N bias, 1 mm breathing at 0.2 Hz",
}


def world(name: str, scenario: Path | None = None) -> Any:
    """The scenario of a named world (or of a file)."""
    import dataclasses

    from adaptforce.config import ForceModel, PronyTerm, SurfaceMotion, load_scenario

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


def extra_rows(scen: Any, latency_module: Path, paper_module: Path) -> tuple[list[dict], dict[str, float]]:
    """``cap_only`` and ``paper_vi_improved`` on the evaluation's trials, and for every module row
    with the improved controller the fraction of REGULATE periods in which the latency cap bound."""
    from adaptforce.adaptation import AdaptationModule
    from adaptforce.control import ControllerConfig, FixedGain, HybridController, ModuleGain
    from adaptforce.evaluation import run_press

    cfg = ControllerConfig.for_scenario(scen)
    latency, paper = AdaptationModule.load(latency_module), AdaptationModule.load(paper_module)
    gains = {"module": lambda: ModuleGain(latency), "paper_vi_improved": lambda: ModuleGain(paper),
             "cap_only": lambda: FixedGain(1.0)}
    records, binding = [], {}
    for name, make in gains.items():
        bound = total = 0
        for zone in scen.zones:
            for r in scen.test.references_N:
                for seed in scen.test.seeds:
                    ctl = HybridController(make(), cfg, scen.safety)
                    _, m = run_press(scen, zone, r, seed, ctl)
                    bound, total = bound + ctl.cap_bound_periods, total + ctl.regulate_periods
                    if name != "module":  # the module row itself comes from evaluate()
                        records.append({"controller": name, "zone": zone.name, "modeled": zone.modeled,
                                        "reference_N": r, "seed": seed, **m.as_dict()})
        binding[name] = bound / max(total, 1)
    return records, binding


def controller_step_p99_us() -> float | None:
    """The control benchmark's controller-step p99 [µs], if it exposes one."""
    try:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        import controller_step  # type: ignore[import-not-found]
    except ImportError:
        return None
    fn = getattr(controller_step, "step_p99_us", None)
    return float(fn()) if callable(fn) else None


def measure_step_us(module_path: Path, repeats: int = 20) -> dict[str, float]:
    """Per-period cost of HybridController.step (detector + module + PID + modes + safety) [µs].

    Records the observations of one press (forearm_volar, 15 N, improved controller), then
    replays them ``repeats`` times through a fresh controller, timing every step: wall clock
    and thread CPU time (on a shared machine the wall p99 also measures the scheduler).
    """
    import numpy as np

    from adaptforce.adaptation import AdaptationModule
    from adaptforce.config import load_scenario
    from adaptforce.control import ControllerConfig, HybridController, ModuleGain
    from adaptforce.robots.factory import make_robot

    scen = load_scenario(None)
    module = AdaptationModule.load(module_path)
    cfg = ControllerConfig.for_scenario(scen)
    robot = make_robot(scen, "forearm_volar", seed=0)
    robot.zero_force()
    ctl = HybridController(ModuleGain(module), cfg, scen.safety)
    obs_log = []
    for _ in range(int(scen.test.duration_s / scen.robot.period_s)):
        obs = robot.read()
        obs_log.append(obs)
        robot.command_velocity(ctl.step(obs, 15.0, scen.robot.period_s).velocity_m_s)
        robot.wait()
    wall, cpu = [], []
    dt = scen.robot.period_s
    for _ in range(repeats):
        ctl = HybridController(ModuleGain(module), cfg, scen.safety)
        for obs in obs_log:
            t0, c0 = time.perf_counter_ns(), time.thread_time_ns()
            ctl.step(obs, 15.0, dt)
            c1, t1 = time.thread_time_ns(), time.perf_counter_ns()
            wall.append(t1 - t0)
            cpu.append(c1 - c0)
    w, c = np.array(wall) / 1e3, np.array(cpu) / 1e3
    return {"wall_p50": float(np.percentile(w, 50)), "wall_p99": float(np.percentile(w, 99)),
            "cpu_p50": float(np.percentile(c, 50)), "cpu_p99": float(np.percentile(c, 99)), "n": float(w.size)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--world", choices=WORLDS, default="default", help="built-in world (default: default)")
    parser.add_argument("--scenario", type=Path, help="start from this scenario file instead of the default")
    parser.add_argument("--module", type=Path, help="latency-aware module.json (default: train one for the world)")
    parser.add_argument("--paper-module", type=Path, help="paper module.json (default: train one for the world)")
    parser.add_argument("--out", type=Path, help="keep the evaluation here (default: a temporary folder)")
    args = parser.parse_args(argv)

    from adaptforce.control import ControllerConfig
    from adaptforce.evaluation import GOALS, evaluate, goal_markdown, headline, summarize, summary_markdown

    scen = world(args.world, args.scenario)
    with tempfile.TemporaryDirectory() as tmp:
        work = args.out or Path(tmp)
        t0 = time.perf_counter()
        if args.module is None or args.paper_module is None:
            latency, paper = train_modules(work / "pipeline", scen)
        latency = args.module or latency
        paper = args.paper_module or paper
        t_train = time.perf_counter() - t0
        t_d = ControllerConfig.for_scenario(scen).loop_latency_s
        print(f"world {args.world!r}: {len(scen.zones)} zones × references {list(scen.test.references_N)} N × "
              f"seeds {list(scen.test.seeds)}; σ = {scen.sensor.noise_std_N} N, "
              f"{scen.robot.command_delay_steps} + {scen.sensor.delay_steps} periods of command + sensor delay, "
              f"{scen.robot.tracking_time_constant_s * 1e3:g} ms lag (T_d = {t_d * 1e3:.1f} ms), moving surface")
        result = evaluate(scen, latency, work, paper_module=paper, progress=_progress("evaluate"),
                          write_logs=args.out is not None)
        extra, binding = extra_rows(scen, latency, paper)

    summary = summarize([*result.records, *extra])
    print()
    print("Goals (all 5 zones × 4 references × 3 seeds):")
    print(goal_markdown(summary))
    print("Per split:")
    print(summary_markdown(summary))
    print("Latency cap binding (share of REGULATE periods in which the cap lowered the policy's Kp):")
    for name, frac in binding.items():
        print(f"- {name}: {100 * frac:.1f} %")
    by = {(r.controller, r.split): r for r in summary}
    base = by.get(("fixed_pi", "unseen"))
    for name in ("module", "module_paper", "oracle_vi", "stiffness_sched", "cap_only", "paper_vi_improved"):
        mine = by.get((name, "unseen"))
        if mine is None or base is None:
            continue
        a = math.inf if mine.settling_worst_s is None else mine.settling_worst_s
        b = math.inf if base.settling_worst_s is None else base.settling_worst_s
        ratio = a / b if math.isfinite(a) and math.isfinite(b) and b > 0 else math.nan
        print(f"worst-case settling on unseen zones: {name} {a:.2f} s vs fixed_pi {b:.2f} s "
              f"→ ratio {ratio:.2f} ({'better' if a < b else 'NOT better'})")
    cap = by.get(("cap_only", "all"))
    mine = by.get(("module", "all"))
    if cap is not None and mine is not None:
        better = [g.name for g in GOALS if g.value(mine) < g.value(cap)]
        worse = [g.name for g in GOALS if g.value(mine) > g.value(cap)]
        print(f"module (latency-aware VI) against the cap alone (all zones): better on "
              f"{', '.join(better) or 'nothing'}; worse on {', '.join(worse) or 'nothing'}.")
    for line in headline(summary):
        print(f"- {line}")
    p99 = controller_step_p99_us()
    if p99 is not None:
        print(f"controller step p99 (controller benchmark): {p99:.1f} µs (goal < 50 µs): "
              f"{'PASS' if p99 < 50 else 'FAIL'}")
    else:
        st = measure_step_us(Path(latency))
        verdict = "PASS" if st["wall_p99"] < 50 else ("PASS on CPU time" if st["cpu_p99"] < 50 else "FAIL")
        print(f"controller step (module, improved preset), {st['n']:.0f} steps: wall p50 {st['wall_p50']:.1f} µs, "
              f"p99 {st['wall_p99']:.1f} µs; thread-CPU p50 {st['cpu_p50']:.1f} µs, p99 {st['cpu_p99']:.1f} µs "
              f"(goal p99 < 50 µs): {verdict}")
    print(f"goals checked: {', '.join(g.name for g in GOALS)}")
    print(f"wall time: modules {t_train:.1f} s, evaluation {result.wall_time_s:.1f} s "
          f"({len(result.records)} presses, + {len(extra)} extra)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
