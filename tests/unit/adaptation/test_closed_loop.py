"""adaptation.closed_loop: the batched JAX model of the closed loop, validated against the real thing.

The model must be the loop the learned gain will run in: :class:`~adaptforce.control.HybridController`
(error prediction, the detector, the PI, the safety bound) on :class:`~adaptforce.robots.sim.SimulatedArm`.
The validation tests run both on the same worlds with the same policy plugged in: a network (the
learned gain's serving code in the controller, its JAX forward in the model) and the Smith rule
(:class:`~adaptforce.control.gains.SmithGain` against a constant loop gain). Then the metrics,
the world distribution, a quick training run, and the ablation: the trained network must beat
every constant loop gain on held-out worlds.

Everything here needs JAX (skipped without it).
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest

from adaptforce.adaptation.closed_loop import (
    ClosedLoopConfig,
    ControllerConstants,
    WorldRanges,
    Worlds,
    constant_gain,
    policy_gain_fn,
    policy_params,
    press_metrics,
    rollout,
    sample_worlds,
    train_closed_loop,
    world_from_zone,
)
from adaptforce.adaptation.learned_gain import N_LEARNED_FEATURES, LearnedGain, LearnedGainPolicy
from adaptforce.config import PronyTerm, SurfaceMotion, load_scenario
from adaptforce.control import ControllerConfig, HybridController
from adaptforce.control.gains import SmithGain
from adaptforce.errors import InputError
from adaptforce.evaluation import run_press
from adaptforce.evaluation.metrics import compute_metrics

STEPS = 501  # 5 s at 100 Hz: run_press's measured window, readings at t = 0 … 5 s


def _policy(seed: int = 11) -> LearnedGainPolicy:
    """A network of plausible loop gains (about 0.2-1.1), not trained: both sides must agree on any."""
    rng = np.random.default_rng(seed)
    sizes = (N_LEARNED_FEATURES, 8, 1)
    ws = [rng.normal(size=(a, b)) / math.sqrt(a) for a, b in itertools.pairwise(sizes)]
    bs = [rng.normal(size=8) * 0.3, np.array([0.0])]
    return LearnedGainPolicy(weights=tuple(ws), biases=tuple(bs), g_max=1.2, training={"config": {}})


def _simulator_draws(seed: int, noise_std_N: float) -> tuple[float, np.ndarray, float]:
    """SimulatedArm's random draws for a seed, in its order: surface phase, one block of 4096
    unit noise samples (reading k uses sample k), then the tare's noise (zero_force, after the block)."""
    rng = np.random.default_rng(seed)
    phase = float(rng.uniform(0.0, 2.0 * math.pi))
    z = rng.normal(0.0, 1.0, 4096)[:STEPS]
    tare = float(rng.normal(0.0, noise_std_N / math.sqrt(50.0)))
    return phase, z, tare


def _worlds_of(scenario, presses):
    """(Worlds, noise (n, STEPS)) of presses [(zone, reference, seed)] as the simulator would run them."""
    ws, zs = [], []
    for zone, r, seed in presses:
        phase, z, tare = _simulator_draws(seed, scenario.sensor.noise_std_N)
        ws.append(world_from_zone(zone, scenario.robot, scenario.sensor, r, phase_rad=phase, tare_offset_N=tare))
        zs.append(z)
    return Worlds.concatenate(ws), np.stack(zs)


def _real(scenario, presses, make):
    out = []
    for zone, r, seed in presses:
        ctl = make(scenario)
        log, m = run_press(scenario, zone, r, seed, ctl)
        out.append((log, m, ctl))
    return out


def _learned(policy):
    def make(scenario):
        cfg = ControllerConfig.for_scenario(scenario, error_prediction=True)
        return HybridController(LearnedGain.for_config(policy, cfg), cfg, scenario.safety)
    return make


def _smith(kappa):
    def make(scenario):
        cfg = ControllerConfig.for_scenario(scenario, error_prediction=True)
        return HybridController(SmithGain(kappa), cfg, scenario.safety)
    return make


def _scenarios():
    """The default world, and the same arm with more delay, a mis-scaled velocity interface,
    breathing, and a zone relaxing with two time constants (noise off: deterministic)."""
    base = load_scenario(None)
    rep = dataclasses.replace
    quiet = rep(base, sensor=rep(base.sensor, noise_std_N=0.0))
    volar, wrist = quiet.zones[0], quiet.zones[3]
    two = rep(volar, name="two_terms", relaxation=(PronyTerm(g=0.2, tau_s=0.15), PronyTerm(g=0.2, tau_s=2.0)))
    breath = SurfaceMotion(amplitude_m=0.0015, frequency_Hz=0.25)
    return [
        ("default", quiet, [(z, r, 0) for z in quiet.zones for r in (5.0, 20.0)]),
        ("delay", rep(quiet, robot=rep(quiet.robot, command_delay_steps=2, tracking_time_constant_s=0.04),
                      sensor=rep(quiet.sensor, delay_steps=2)), [(volar, 10.0, 0), (wrist, 15.0, 0)]),
        ("velocity_gain", rep(quiet, robot=rep(quiet.robot, velocity_gain=1.3)), [(volar, 5.0, 0), (wrist, 20.0, 0)]),
        ("breathing", quiet, [(rep(volar, surface_motion=breath), 10.0, 1),
                              (rep(wrist, surface_motion=breath), 5.0, 2)]),
        ("relaxation", quiet, [(two, 12.0, 0)]),
    ]


@pytest.fixture(scope="module")
def policy() -> LearnedGainPolicy:
    return _policy()


# ---------------------------------------------------------------------- validation


def _model(policy, rule: str, scen, worlds, z, *, float64: bool):
    consts = ControllerConstants.from_config(ControllerConfig.for_scenario(scen, error_prediction=True))
    if rule == "network":
        return rollout(policy_gain_fn(policy), policy_params(policy, float64=float64), worlds, z, consts=consts,
                       float64=float64)
    return rollout(constant_gain(0.6), None, worlds, z, consts=consts, float64=float64)


@pytest.mark.parametrize("rule", ["network", "smith"])
def test_model_is_the_controller_and_simulator(policy, rule: str) -> None:
    """Same worlds and seeds, same policy: in double precision the model *is* the real loop.

    Noise off (the delay, lag, speed-limit, velocity-gain, breathing and relaxation paths alone)
    and on (σ = 0.3 N, the model given the simulator's draws of each seed): the true force, the
    modes, Kp and the periods the safety bound set Kp agree to rounding (measured ≤ 1e-13 N).
    """
    base = load_scenario(None)
    noisy = dataclasses.replace(base, sensor=dataclasses.replace(base.sensor, noise_std_N=0.3))
    cases = [*_scenarios(), ("noise", noisy, [(noisy.zones[i], r, i) for i in (0, 3) for r in (5.0, 20.0)])]
    make = _learned(policy) if rule == "network" else _smith(0.6)
    for name, scen, presses in cases:
        real = _real(scen, presses, make)
        worlds, z = _worlds_of(scen, presses)
        ro = _model(policy, rule, scen, worlds, z, float64=True)
        for i, (log, _, ctl) in enumerate(real):
            where = f"{name}: {presses[i][0].name} at {presses[i][1]:g} N"
            true_f = np.asarray(log.true_force_N)[:STEPS]
            assert true_f.shape == (STEPS,)
            err = np.abs(ro.true_force_N[i] - true_f)
            assert err.max() < 1e-9, f"{where}: force differs by {err.max():.2e} N at period {err.argmax()}"
            np.testing.assert_array_equal(ro.regulate[i], np.asarray(log.mode)[:STEPS] == "regulate", err_msg=where)
            kp = np.asarray(log.kp)[:STEPS]
            reg = np.isfinite(kp)
            np.testing.assert_allclose(ro.kp[i][reg], kp[reg], rtol=1e-9, err_msg=where)
            assert int(ro.bound[i].sum()) == ctl.override_periods["cap"], where


def test_training_precision_keeps_the_statistics_of_the_noisy_loop(policy) -> None:
    """The float32 model that training runs against the real loop, with noise (σ = 0.3 N).

    Given the simulator's draws, most presses still match period by period (within 5 mN:
    float32 resolves a commanded position of 1 cm to 1 nm, and 500 rounded steps add up to
    ~1 µm, 1-2 mN on 2000 N/m); where rounding tips a speed-limit clip or a mode switch the two
    runs part as two noisy presses of the same world do (the loop is stable). So the check is on
    the statistics of 30 presses: the median settling time within two periods, the mean
    steady-state RMS within 5 % and the mean overshoot within 0.05 N.
    """
    base = load_scenario(None)
    scen = dataclasses.replace(base, sensor=dataclasses.replace(base.sensor, noise_std_N=0.3))
    presses = [(z, r, seed) for z in scen.zones for r in (5.0, 20.0) for seed in (0, 1, 2)]
    real = _real(scen, presses, _learned(policy))
    worlds, z = _worlds_of(scen, presses)
    ro = _model(policy, "network", scen, worlds, z, float64=False)
    m = press_metrics(ro, worlds)
    settle_real = np.array([r[1].settling_time_s if r[1].settled else np.inf for r in real])
    rms_real = np.array([r[1].steady_state_rmse_N for r in real])
    os_real = np.array([r[1].overshoot_N for r in real])
    settle_model = np.where(np.isfinite(m.settle_s), m.settle_s, np.inf)
    assert abs(np.median(settle_model) - np.median(settle_real)) <= 0.02 + 1e-9
    assert abs(m.steady_rms_N.mean() - rms_real.mean()) <= 0.05 * rms_real.mean()
    assert abs(m.overshoot_N.mean() - os_real.mean()) <= 0.05
    same = sum(np.abs(f - np.asarray(r[0].true_force_N)[:STEPS]).max() < 5e-3
               for f, r in zip(ro.true_force_N, real, strict=True))
    assert same >= 0.8 * len(presses)


def test_press_metrics_are_the_evaluation_metrics(policy) -> None:
    rng = np.random.default_rng(4)
    worlds = sample_worlds(WorldRanges(), 12, rng)
    ro = rollout(policy_gain_fn(policy), policy_params(policy), worlds, rng.standard_normal((12, 300)))
    m = press_metrics(ro, worlds)
    for i in range(worlds.n):
        ref = compute_metrics(ro.time_s, ro.true_force_N[i], float(worlds.reference_N[i]), 0.5)
        if ref.settled:
            assert m.settle_s[i] == pytest.approx(ref.settling_time_s, abs=1e-9)
        else:
            assert math.isnan(m.settle_s[i])
        assert m.overshoot_N[i] == pytest.approx(ref.overshoot_N, abs=1e-9)
        assert m.steady_rms_N[i] == pytest.approx(ref.steady_state_rmse_N, rel=1e-9)


# ---------------------------------------------------------------------- worlds


def test_sampled_worlds_cover_the_ranges_and_repeat_for_a_seed() -> None:
    ranges = WorldRanges()
    w = sample_worlds(ranges, 2000, np.random.default_rng(0))
    again = sample_worlds(ranges, 2000, np.random.default_rng(0))
    for k, v in w.arrays().items():
        np.testing.assert_array_equal(v, again.arrays()[k], err_msg=k)
    d20 = w.depth_at_force_m(np.full(w.n, 20.0))
    assert np.all((d20 >= ranges.depth_at_20N_m[0] - 1e-12) & (d20 <= ranges.depth_at_20N_m[1] + 1e-12))
    np.testing.assert_allclose(w.elastic_force_N(d20), 20.0, rtol=1e-9)
    assert 0.5 < w.law.mean() + 0.5 < 1.0  # both laws present
    assert set(np.unique(w.command_delay_steps)) == {0.0, 1.0, 2.0, 3.0}
    assert (w.command_delay_steps != w.command_delay_nominal_steps).any()  # the nominal model can be wrong
    assert w.speed_ratio.min() >= 0.75 and w.speed_ratio.max() <= 1.35
    assert w.prony_g.sum(axis=1).max() <= 0.45 and w.noise_std_N.max() <= 0.4
    assert w.amplitude_m.max() <= 0.002 and np.all(w.travel_time_s() > 0)
    with pytest.raises(InputError, match="delay_steps"):
        WorldRanges(delay_steps=(0, 9))


def test_world_from_zone_refuses_what_the_model_cannot_hold() -> None:
    scen = load_scenario(None)
    zone = dataclasses.replace(scen.zones[0], relaxation=tuple(PronyTerm(g=0.1, tau_s=t) for t in (0.1, 1.0, 3.0)))
    with pytest.raises(InputError, match="Prony"):
        world_from_zone(zone, scen.robot, scen.sensor, 10.0)
    with pytest.raises(InputError, match="command_delay_steps"):
        world_from_zone(scen.zones[0], dataclasses.replace(scen.robot, command_delay_steps=5), scen.sensor, 10.0)


# ---------------------------------------------------------------------- training


def test_quick_training_gives_a_servable_policy_with_its_provenance(tmp_path) -> None:
    cfg = ClosedLoopConfig.quick(seed=5)
    res = train_closed_loop(cfg)
    p = res.policy
    assert p.layer_sizes == (N_LEARNED_FEATURES, *cfg.hidden, 1)
    assert len(res.loss_history) == cfg.iterations and np.all(np.isfinite(res.loss_history))
    t = p.training
    assert t["config"]["seed"] == 5 and t["config"]["ranges"]["speed_ratio"] == [0.75, 1.35]
    assert t["compile_s"] > 0 and t["presses_simulated"] == cfg.iterations * cfg.rows
    assert {"policy", "best_constant", "constants"} <= set(res.evaluation)
    q = LearnedGainPolicy.load(p.save(tmp_path / "learned_gain.json"))
    x = (0.5, 1.0, 0.2, 0.3, 0.1, 0.2, 1.5, 0.2, 0.1)
    assert q.gain(x) == p.gain(x)


@pytest.mark.slow
def test_the_network_beats_every_constant_loop_gain_on_held_out_worlds() -> None:
    """The ablation: replace the network by any constant loop gain (the Smith rule's κ) and the
    loss on held-out worlds of the training distribution (another seed) is clearly worse.

    The loss is the mean log cost ratio to the constant 0.6 plus half its worst quarter: a margin
    of 0.1 is a cost about 10 % lower press for press than the best constant's (measured: 0.19).
    """
    res = train_closed_loop(ClosedLoopConfig(iterations=40, seed=0))
    ev = res.evaluation
    best = ev["best_constant"]
    assert ev["policy"]["loss"] < best["loss"] - 0.1, ev["constants"]
    # Faster on the typical world and gentler on the hard ones than the best constant.
    assert ev["policy"]["median_settle_ratio"] < best["median_settle_ratio"]
    assert ev["policy"]["p90_overshoot_N"] < best["p90_overshoot_N"]
    assert ev["policy"]["bound_share"] <= 0.2  # the network decides, not the safety bound
