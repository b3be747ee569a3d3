"""The learned loop gain against the Smith predictor, on the default world and where analytic rules break.

A benchmark, not a test. It trains the learned controller (:func:`~adaptforce.adaptation.closed_loop.train_closed_loop`,
default settings, unless ``--policy`` gives a ``learned_gain.json``), tunes the Smith predictor's
margin κ the way ``adaptforce evaluate`` tunes it (:func:`~adaptforce.evaluation.baselines.build_baseline`
and :meth:`~adaptforce.evaluation.baselines.TuningConfig.press_score`: worst press of settling
time + 1 s/N · overshoot + 5 s per retract, on the default world's modeled zones at every test
reference, on tuning seeds that are not test seeds), then runs both with the same controller
configuration (the improved preset with ``error_prediction``) on every zone × reference × seed
of each world, with :func:`~adaptforce.evaluation.run_press`.

Worlds
------
``default``       the default scenario
``delay``         2 periods of command and 2 of sensor delay, 40 ms tracking lag
``noise``         force noise σ = 0.3 N
``underestimate`` the arm travels 1.3× what it is commanded (``velocity_gain``): the command
                  path is 30 % stiffer than the detector sees
``breathing``     1.5 mm of surface motion at 0.25 Hz on every zone

Per world and controller it prints the median and worst settling time, the median and worst
settle / t_lb (t_lb: :func:`~adaptforce.evaluation.limits.press_lower_bound_s`), the worst
overshoot, the worst steady-state RMS, the retracts and the share of REGULATE periods in which
the safety bound (the cap) set Kp; then the goals, PASS/FAIL.

Usage::

    python benchmarks/learned_controller.py                        # train, tune, run all worlds
    python benchmarks/learned_controller.py --policy out/learned_gain.json --worlds default,noise
    python benchmarks/learned_controller.py --save out/learned_gain.json   # keep the trained policy
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

WORLDS = ("default", "delay", "noise", "underestimate", "breathing")
TUNING_SEEDS = (1000, 1001)
SMITH_MARGINS = (0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)


def world(name: str) -> Any:
    """The scenario of a named world: the worlds of ``benchmarks/closed_loop.py`` (one definition)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import closed_loop  # type: ignore[import-not-found]

    if name not in WORLDS:
        raise SystemExit(f"unknown world {name!r} (choose from {', '.join(WORLDS)})")
    return closed_loop.world(name)


def learned_controller(policy: Any, scenario: Any) -> Any:
    """The improved controller with error prediction and the learned loop gain."""
    from adaptforce.adaptation.learned_gain import LearnedGain
    from adaptforce.control import ControllerConfig, HybridController

    cfg = ControllerConfig.for_scenario(scenario, error_prediction=True)
    vmax = min(cfg.max_velocity_m_s, scenario.safety.max_speed_m_s)
    return HybridController(LearnedGain.for_config(policy, cfg, vmax), cfg, scenario.safety)


def smith_controller(margin: float, scenario: Any) -> Any:
    from adaptforce.evaluation.baselines import build_baseline

    return build_baseline("smith", {"margin": margin}, scenario)


def t_lb_s(scenario: Any, zone: Any, reference_N: float, controller: Any) -> float:
    """The physical limit of a press: full speed (the lowest of the speed limits) on the elastic law."""
    from adaptforce.evaluation.limits import press_lower_bound_s

    fm = zone.force_model
    vmax = min(scenario.robot.max_speed_m_s, scenario.safety.max_speed_m_s, controller.config.max_velocity_m_s)
    return press_lower_bound_s(fm.a, fm.b, fm.c, reference_N, controller.config.f_min_N, vmax)


def run_world(make: Any, scenario: Any, zones: Any, references: Any, seeds: Any) -> dict[str, Any]:
    """Every press of one controller on one world: metrics per press and the cap's share."""
    from adaptforce.evaluation import run_press

    rows = []
    reg = cap = 0
    for zone in zones:
        for r in references:
            for seed in seeds:
                ctl = make(scenario)
                _, m = run_press(scenario, zone, r, seed, ctl)
                lb = t_lb_s(scenario, zone, r, ctl)
                rows.append({"zone": zone.name, "reference_N": r, "seed": seed, "metrics": m, "t_lb_s": lb})
                reg += ctl.regulate_periods
                cap += ctl.override_periods["cap"]
    return {"rows": rows, "cap_share": cap / max(reg, 1)}


def summarise(res: dict[str, Any]) -> dict[str, float]:
    rows = res["rows"]
    settle = np.array([r["metrics"].settling_time_s if r["metrics"].settled else math.inf for r in rows])
    ratio = np.array([s / r["t_lb_s"] for s, r in zip(settle, rows, strict=True)])
    return {
        "median_settle_s": float(np.median(settle)), "worst_settle_s": float(np.max(settle)),
        "median_ratio": float(np.median(ratio)), "worst_ratio": float(np.max(ratio)),
        "worst_overshoot_N": max(r["metrics"].overshoot_N for r in rows),
        "worst_ss_rms_N": max(r["metrics"].steady_state_rmse_N for r in rows),
        "median_ss_rms_N": float(np.median([r["metrics"].steady_state_rmse_N for r in rows])),
        "retracts": sum(r["metrics"].retract_count for r in rows),
        "unsettled": int(np.sum(~np.isfinite(settle))), "cap_share": res["cap_share"],
    }


def tune_smith(margins: tuple[float, ...]) -> tuple[float, dict[float, float]]:
    """κ of least worst-press score on the default world's modeled zones, tuning seeds."""
    from adaptforce.evaluation import run_press
    from adaptforce.evaluation.baselines import TuningConfig

    scen = world("default")
    tuning = TuningConfig(seeds=TUNING_SEEDS)
    scores = {}
    for k in margins:
        worst = 0.0
        for zone in scen.modeled_zones:
            for r in scen.test.references_N:
                for seed in TUNING_SEEDS:
                    _, m = run_press(scen, zone, r, seed, smith_controller(k, scen))
                    worst = max(worst, tuning.press_score(m, scen.test.duration_s))
        scores[k] = worst
    best = min(scores, key=lambda k: scores[k])
    return best, scores


def step_timing(policy: Any) -> dict[str, float]:
    """Wall time of one kp_state call and of one controller step (p50, p99) on a default press [µs]."""
    from adaptforce.adaptation.learned_gain import LearnedGain, learned_features
    from adaptforce.control.gains import GainState
    from adaptforce.evaluation import run_press

    scen = world("default")
    gain = LearnedGain(policy, max_speed_m_s=0.05, noise_std_N=0.1)
    st = GainState(10.0, 9.0, 3000.0, 3300.0, 1e-4, 9.3, 0.01, 0.045, 0.01)
    n = 20000
    t0 = time.perf_counter()
    for _ in range(n):
        gain.kp_state(st)
    call = (time.perf_counter() - t0) / n * 1e6
    x = learned_features(10.0, 9.0, 9.3, 3000.0, 3300.0, 0.01, 0.01, 0.045, 0.05, 0.1, 1e-4)
    t0 = time.perf_counter()
    for _ in range(n):
        policy.gain(x)
    net = (time.perf_counter() - t0) / n * 1e6
    ctl = learned_controller(policy, scen)
    times: list[float] = []
    step = ctl.step

    def timed(obs: Any, r: float, dt: float) -> Any:
        t = time.perf_counter()
        out = step(obs, r, dt)
        times.append(time.perf_counter() - t)
        return out

    ctl.step = timed  # type: ignore[method-assign]
    for _ in range(3):
        run_press(scen, scen.zones[0], 15.0, 0, ctl)
    us = np.asarray(times) * 1e6
    return {"kp_state_us": call, "network_us": net, "step_p50_us": float(np.percentile(us, 50)),
            "step_p99_us": float(np.percentile(us, 99))}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--policy", help="a learned_gain.json to use instead of training one")
    ap.add_argument("--save", help="write the trained policy here")
    ap.add_argument("--worlds", default=",".join(WORLDS))
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--margin", type=float, help="Smith's κ (default: tuned)")
    ap.add_argument("--seed", type=int, default=0, help="training seed")
    args = ap.parse_args(argv)

    from adaptforce.adaptation.closed_loop import ClosedLoopConfig, train_closed_loop
    from adaptforce.adaptation.learned_gain import LearnedGainPolicy

    if args.policy:
        policy = LearnedGainPolicy.load(args.policy)
        print(f"policy: {args.policy}")
    else:
        t0 = time.perf_counter()
        res = train_closed_loop(ClosedLoopConfig(seed=args.seed))
        wall = time.perf_counter() - t0
        policy = res.policy
        ev = res.evaluation
        print(f"training: {wall:.1f} s wall (compile {res.compile_s:.1f} s, run {res.run_s:.1f} s), "
              f"final loss {res.loss_history[-1]:.2f}")
        if ev:
            p, c = ev["policy"], ev["best_constant"]
            print(f"held-out model worlds ({ev['worlds']}): loss {p['loss']:.2f} vs best constant g = "
                  f"{ev['best_constant_gain']:g}: {c['loss']:.2f}; worst settle/t_lb {p['worst_settle_ratio']:.1f} vs "
                  f"{c['worst_settle_ratio']:.1f}, p90 {p['p90_settle_ratio']:.2f} vs {c['p90_settle_ratio']:.2f}")
        if args.save:
            policy.save(args.save)
    timing = step_timing(policy)
    print("serving: kp_state {kp_state_us:.1f} µs (network {network_us:.1f} µs), controller step p50 "
          "{step_p50_us:.1f} µs, p99 {step_p99_us:.1f} µs".format(**timing))

    if args.margin is not None:
        kappa = args.margin
    else:
        kappa, scores = tune_smith(SMITH_MARGINS)
        print("smith κ tuned on default/modeled zones, seeds "
              f"{TUNING_SEEDS}: κ = {kappa:g} (worst score " + ", ".join(f"{k:g}: {s:.2f} s" for k, s in scores.items())
              + ")")
    seeds = tuple(int(s) for s in args.seeds.split(","))
    header = (f"{'world':13s} {'controller':8s} {'settle med/worst s':>19s} {'settle/t_lb med/worst':>22s} "
              f"{'os max N':>8s} {'SS RMS max':>10s} {'retr':>4s} {'unset':>5s} {'cap %':>6s}")
    print(header)
    summaries: dict[str, dict[str, dict[str, float]]] = {}
    for name in args.worlds.split(","):
        scen = world(name)
        zones, refs = scen.zones, scen.test.references_N
        out = {}
        for label, make in (("learned", lambda s: learned_controller(policy, s)),
                            ("smith", lambda s: smith_controller(kappa, s))):
            out[label] = summarise(run_world(make, scen, zones, refs, seeds))
            s = out[label]
            print(f"{name:13s} {label:8s} {s['median_settle_s']:8.3f} / {s['worst_settle_s']:8.3f} "
                  f"{s['median_ratio']:10.2f} / {s['worst_ratio']:9.2f} {s['worst_overshoot_N']:8.2f} "
                  f"{s['worst_ss_rms_N']:10.3f} {s['retracts']:4d} {s['unsettled']:5d} {100 * s['cap_share']:6.1f}",
                  flush=True)
        summaries[name] = out
    print("\ngoals (learned):")
    for name, out in summaries.items():
        ln, sm = out["learned"], out["smith"]
        checks = [("overshoot <= 1 N", ln["worst_overshoot_N"] <= 1.0), ("cap sets Kp <= 20 %", ln["cap_share"] <= 0.2)]
        if name == "default":
            checks += [("median settle/t_lb <= 1.2", ln["median_ratio"] <= 1.2),
                       ("worst settle/t_lb <= 2.5", ln["worst_ratio"] <= 2.5),
                       ("SS RMS <= 0.3 N", ln["worst_ss_rms_N"] <= 0.3)]
        else:
            checks += [("worst settle/t_lb <= 0.7 x smith", ln["worst_ratio"] <= 0.7 * sm["worst_ratio"])]
        if name == "breathing":
            checks += [("SS RMS <= 0.3 N", ln["worst_ss_rms_N"] <= 0.3),
                       ("SS RMS <= 0.6 x smith", ln["worst_ss_rms_N"] <= 0.6 * sm["worst_ss_rms_N"])]
        print(f"  {name:13s} " + "; ".join(f"{c}: {'PASS' if ok else 'FAIL'}" for c, ok in checks))
    return 0


if __name__ == "__main__":
    sys.exit(main())
