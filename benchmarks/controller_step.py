"""Cost of one controller period: detector + gain policy + PID + mode logic + safety.

The goal is < 50 µs at p99 so that 1 kHz loops are possible. Observations are replayed from a
closed-loop press on the simulator (approach, contact, regulation), so every branch a real
run takes is timed. Each configuration is timed per call with ``perf_counter_ns``; the
reference in the same run is one step of the built-in simulator (its physics per period),
and the last column is the CPU-time p99 as a ratio to the 50 µs budget.

    python benchmarks/controller_step.py [--repeats 20] [--module module.json] [--learned learned_gain.json]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from adaptforce.config import load_scenario
from adaptforce.control import (
    ControllerConfig,
    FixedGain,
    HybridController,
    ModuleGain,
    StiffnessScheduledGain,
)
from adaptforce.control.gains import SmithGain
from adaptforce.loop import run_episode
from adaptforce.robots.protocol import Observation
from adaptforce.robots.sim import SimulatedArm

BUDGET_US = 50.0


class _StandInModule:
    """A 3 → 6 → 3 → 1 ReLU network in plain Python (the adaptation module's size and path)."""

    def __init__(self, seed: int = 0) -> None:
        rng = np.random.default_rng(seed)
        self.l1 = [(float(rng.normal()), *(float(v) for v in rng.normal(size=3) * 1e-3)) for _ in range(6)]
        self.l2 = [(float(rng.normal()), tuple(float(v) for v in rng.normal(size=6))) for _ in range(3)]
        self.l3 = (float(rng.normal()), tuple(float(v) for v in rng.normal(size=3)))

    def predict(self, r: float, f: float, s: float) -> float:
        h = []
        for b, w0, w1, w2 in self.l1:
            z = b + w0 * r + w1 * f + w2 * s
            h.append(z if z > 0 else 0.0)
        h2 = []
        for b, w in self.l2:
            z = b + sum(wi * hi for wi, hi in zip(w, h, strict=True))
            h2.append(z if z > 0 else 0.0)
        z = self.l3[0] + sum(wi * hi for wi, hi in zip(self.l3[1], h2, strict=True))
        return min(max(z * 1e-3, 0.0), 0.1)


def replay_observations(scenario) -> list[Observation]:
    """The observations of one 5 s press at 10 N on the stiffest zone."""
    arm = SimulatedArm.from_scenario(scenario, "wrist_dorsal", seed=0)
    seen: list[Observation] = []
    inner = HybridController(FixedGain(1.0), ControllerConfig.for_scenario(scenario), scenario.safety)

    class Recorder:
        transitions = inner.transitions
        retract_count = 0

        def reset(self) -> None:
            inner.reset()

        def step(self, obs, r, dt):
            seen.append(obs)
            return inner.step(obs, r, dt)

    run_episode(arm, Recorder(), 10.0, 5.0)
    return seen


def time_steps(ctl: HybridController, obs: list[Observation], repeats: int, *,
               clock=time.perf_counter_ns) -> np.ndarray:
    """Per-call time [µs]: wall clock by default, or ``time.thread_time_ns`` (CPU time of this
    thread: on a loaded machine the wall p99 also measures the scheduler, not the code)."""
    out = np.empty(repeats * len(obs))
    k = 0
    for _ in range(repeats):
        ctl.reset()
        last = None
        for o in obs:
            dt = o.time_s - last if last is not None else 0.01
            last = o.time_s
            t0 = clock()
            ctl.step(o, 10.0, dt)
            out[k] = clock() - t0
            k += 1
    return out / 1e3  # µs


def time_sim(scenario, n: int) -> np.ndarray:
    arm = SimulatedArm.from_scenario(scenario, "wrist_dorsal", seed=0)
    out = np.empty(n)
    clock = time.perf_counter_ns
    for i in range(n):
        arm.command_velocity(0.001 if i % 200 < 100 else -0.001)
        t0 = clock()
        arm.wait()
        out[i] = clock() - t0
    return out / 1e3


def step_p99_us(repeats: int = 10, module_path: str | None = None) -> float:
    """p99 [µs] of one period of the default controller (improved preset) with a module gain.

    For other benchmarks (``benchmarks/closed_loop.py``): a stand-in 3-6-3-1 network unless
    ``module_path`` names a module.json.
    """
    sc = load_scenario()
    if module_path:
        from adaptforce.adaptation import AdaptationModule

        module = AdaptationModule.load(module_path)
    else:
        module = _StandInModule()
    ctl = HybridController(ModuleGain(module), ControllerConfig.for_scenario(sc), sc.safety)
    return float(np.percentile(time_steps(ctl, replay_observations(sc), repeats, clock=time.thread_time_ns), 99))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--module", default=None, help="a module.json to time instead of a stand-in network")
    ap.add_argument("--learned", default=None, help="a learned_gain.json to time the learned controller with")
    args = ap.parse_args()
    sc = load_scenario()
    obs = replay_observations(sc)
    if args.module:
        from adaptforce.adaptation import AdaptationModule

        module, mname = AdaptationModule.load(args.module), "module"
    else:
        module, mname = _StandInModule(), "stand-in 3-6-3-1 net"
    configs = {
        f"improved + {mname}": (ModuleGain(module), {}),
        f"paper + {mname}": (ModuleGain(module), {"preset": "paper"}),
        "improved + fixed gain": (FixedGain(1.0), {}),
        "smith (predicted error)": (SmithGain(0.4), {"error_prediction": True}),
        "improved + scheduled, rls": (StiffnessScheduledGain(0.05), {"detector": "rls"}),
        "improved + fixed, filtered": (FixedGain(1.0), {"detector": "filtered"}),
    }
    if args.learned:
        from adaptforce.adaptation import LearnedGain, load_learned_gain

        lcfg = ControllerConfig.for_scenario(sc, error_prediction=True)
        configs["learned (predicted error)"] = (LearnedGain.for_config(load_learned_gain(args.learned), lcfg),
                                                {"error_prediction": True})
    sim = time_sim(sc, len(obs) * args.repeats)
    ref = float(np.percentile(sim, 99))
    print(f"{len(obs)} replayed periods x {args.repeats} repeats; reference: one simulator period "
          f"p50 {np.percentile(sim, 50):.1f} µs, p99 {ref:.1f} µs")
    print("wall = perf_counter; cpu = this thread's CPU time (immune to other processes on a shared machine)")
    print(f"{'configuration':30s} {'wall p50':>8s} {'wall p99':>8s} {'cpu p50':>8s} {'cpu p99':>8s} "
          f"{'p99/sim':>8s} {'cpu p99/50µs':>12s}")
    for name, (gain, ov) in configs.items():
        ctl = HybridController(gain, ControllerConfig.for_scenario(sc, **ov), sc.safety)
        wall = time_steps(ctl, obs, args.repeats)
        cpu = time_steps(ctl, obs, args.repeats, clock=time.thread_time_ns)
        w99, c99 = float(np.percentile(wall, 99)), float(np.percentile(cpu, 99))
        print(f"{name:30s} {np.percentile(wall, 50):8.1f} {w99:8.1f} {np.percentile(cpu, 50):8.1f} {c99:8.1f} "
              f"{w99 / ref:8.2f} {c99 / BUDGET_US:12.2f}")


if __name__ == "__main__":
    main()
