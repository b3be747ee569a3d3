"""Indentation trials then tissue fits: on the default scenario, on another backend, and on users' CSVs."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from adaptforce.config import IndentationConfig, ScenarioConfig, ZoneConfig, load_scenario
from adaptforce.errors import InputError, RobotError
from adaptforce.indentation import (
    collect_indentation,
    fit_and_save,
    fit_indentation,
    indent_once,
    read_indentation_csv,
)
from adaptforce.robots.protocol import Observation
from adaptforce.tissue import load_models


def fung_press_prediction(zone: ZoneConfig, x: np.ndarray, speed: float) -> np.ndarray:
    """The Fung (QLV) force at depth x [m] while pressing from the surface at a steady speed.

    With x = v·t and f_e = a·exp(−b·x) + c, df_e/dt = a·λ·exp(λt) with λ = −b·v, and each
    Prony state obeys dy/dt = df_e/dt − y/τ, y(0) = 0, so
    y(t) = a·λ·τ/(1 + λ·τ)·(exp(λt) − exp(−t/τ)) and F = g∞·f_e + Σ g_i·y_i.
    """
    fm = zone.force_model
    t = x / speed
    lam = -fm.b * speed
    force = zone.g_inf * (fm.a * np.exp(-fm.b * x) + fm.c)
    for term in zone.relaxation:
        tau = term.tau_s
        force = force + term.g * fm.a * lam * tau / (1 + lam * tau) * (np.exp(lam * t) - np.exp(-t / tau))
    return force


@pytest.fixture(scope="module")
def default_run(tmp_path_factory: pytest.TempPathFactory):
    scenario = load_scenario()
    out = tmp_path_factory.mktemp("collect")
    progress: list[tuple[int, int, str]] = []
    result = collect_indentation(scenario, out, seed=0, progress=lambda *a: progress.append(a))
    return scenario, result, fit_indentation(result.csv_paths), progress


# -- the default scenario ------------------------------------------------------------------------


@pytest.mark.slow
def test_collect_writes_one_csv_per_modeled_zone(default_run) -> None:
    scenario, result, _, progress = default_run
    assert [p.name for p in result.csv_paths] == [f"{z.name}.csv" for z in scenario.modeled_zones]
    assert all(p.parent == result.out_dir / "indentation" for p in result.csv_paths)
    assert progress[-1][:2] == (30, 30)
    text = result.csv_paths[0].read_text().splitlines()
    comments = [line for line in text if line.startswith("#")]
    for key in ("# zone: forearm_volar", "# date: ", "# robot: SimulatedArm", "# press_speed_m_s: 0.005"):
        assert any(line.startswith(key) for line in comments), key
    assert text[len(comments)] == "trial,depth_m,force_N"
    data = read_indentation_csv(result.csv_paths[0])
    assert [t.trial for t in data.trials] == list(range(10))
    for trial, collected in zip(data.trials, result.zones[0].trials, strict=True):
        assert trial.depth_m.min() >= 0.0 and trial.depth_m.min() < 1e-4  # starts at the contact point
        assert collected.reached_limit and collected.contact.method == "onset_fit"
        assert trial.force_N.max() >= 25.0  # pressed to the limit


@pytest.mark.slow
def test_fitted_curves_lie_between_relaxed_and_instantaneous_responses(default_run) -> None:
    scenario, _, models, _ = default_run
    assert [m.name for m in models] == [z.name for z in scenario.modeled_zones]
    for zm in models:
        zone = scenario.zone(zm.name)
        fm = zone.force_model
        x = np.linspace(0.002, float(zm.model.depth_at_force(20.0)), 200)
        instantaneous = fm.a * np.exp(-fm.b * x) + fm.c
        relaxed = zone.g_inf * instantaneous
        fitted = zm.model.force(x)
        # Slack of 0.1 N, the sensor noise σ: near 2 mm the band between the two responses
        # is itself only ~0.1 N wide (0.25–0.34 N on the upper arm), narrower than what ten
        # noisy presses on a moving surface can resolve; above a few newtons the band is
        # 1–5 N wide and the slack is immaterial.
        assert np.all(fitted >= relaxed - 0.1), zm.name
        assert np.all(fitted <= instantaneous + 0.1), zm.name
        assert zm.fit is not None and zm.fit.r2 > 0.999 and zm.n_trials == 10


def fung_band(zone: ZoneConfig, x: np.ndarray, speed: float, *, rel: float, shift_m: float, abs_N: float):
    """The Fung prediction widened by ±rel in force and ±shift_m in depth, plus ±abs_N."""
    lower = (1 - rel) * fung_press_prediction(zone, x - shift_m, speed) - abs_N
    upper = (1 + rel) * fung_press_prediction(zone, x + shift_m, speed) + abs_N
    return lower, upper


@pytest.mark.slow
def test_fitted_curves_follow_the_fung_prediction_at_the_pressing_speed(default_run) -> None:
    scenario, result, models, _ = default_run
    speed = result.config.press_speed_m_s
    for zm in models:
        zone = scenario.zone(zm.name)
        x = np.linspace(0.002, float(zm.model.depth_at_force(20.0)), 200)
        # Tolerance: 8 % in force, 0.3 mm in depth, 0.1 N. Error budget of the mean of 10
        # trials (1σ): the 3 % tissue jitter of each trial (a and b) moves the force at the
        # 20 N depth by ~3 %·√(1 + (b·x)²)/√10 ≈ 2.5 %, so 8 % is 3σ; the contact point is
        # found to ±0.25 mm per trial on a surface that moves ±0.2 mm (±0.08 mm for the mean),
        # and the one-period sensor delay shifts the curve 0.05 mm deeper: 0.3 mm is ~3σ;
        # 0.1 N is the noise σ, for the toe where the forces are a fraction of a newton.
        lower, upper = fung_band(zone, x, speed, rel=0.08, shift_m=0.0003, abs_N=0.1)
        fitted = zm.model.force(x)
        assert np.all((fitted >= lower) & (fitted <= upper)), zm.name
        # Not met by just any stiffening curve: the instantaneous response is outside.
        fm = zone.force_model
        assert np.any(fm.a * np.exp(-fm.b * x) + fm.c > upper)


@pytest.fixture(scope="module")
def jitter_free_run(tmp_path_factory: pytest.TempPathFactory):
    scenario = load_scenario()
    scenario = replace(scenario, indentation=replace(scenario.indentation, jitter_rel_std=0.0))
    result = collect_indentation(scenario, tmp_path_factory.mktemp("collect_nojitter"), seed=0)
    return scenario, result, fit_indentation(result.csv_paths)


@pytest.mark.slow
def test_without_tissue_jitter_the_protocol_resolves_the_relaxation(jitter_free_run) -> None:
    scenario, result, models = jitter_free_run
    speed = result.config.press_speed_m_s
    for zm in models:
        zone = scenario.zone(zm.name)
        fm = zone.force_model
        x = np.linspace(0.002, float(zm.model.depth_at_force(20.0)), 200)
        # Same tissue in every trial: only the sensor noise (σ 0.1 N), the surface motion
        # (±0.2 mm, ±0.08 mm on the mean contact point) and the sensor delay (0.05 mm) remain.
        # 3 % in force and 0.1 mm in depth (together ≈ 0.28 mm of depth at the 20 N end,
        # 3.5σ) + 0.1 N: a band narrow enough to exclude both limits of the Fung model,
        # the relaxed and the instantaneous response, so the measured curve is that of the
        # pressing speed and of nothing else.
        lower, upper = fung_band(zone, x, speed, rel=0.03, shift_m=0.0001, abs_N=0.1)
        fitted = zm.model.force(x)
        assert np.all((fitted >= lower) & (fitted <= upper)), zm.name
        instantaneous = fm.a * np.exp(-fm.b * x) + fm.c
        assert np.any(instantaneous > upper) and np.any(zone.g_inf * instantaneous < lower)


@pytest.mark.slow
def test_fit_and_save_writes_models_json_and_the_figure(default_run, tmp_path: Path) -> None:
    _, result, models, _ = default_run
    out = fit_and_save(result.csv_paths, tmp_path / "models.json")
    assert out.figure_path == tmp_path / "models.png" and out.figure_path.stat().st_size > 10_000
    loaded = load_models(out.models_path)
    assert [z.model for z in loaded] == [z.model for z in models]
    assert loaded[0].metadata["robot"] == "SimulatedArm"
    assert loaded[0].metadata["press_speed_m_s"] == 0.005
    assert loaded[0].metadata["source"] == "forearm_volar.csv"


# -- any backend -----------------------------------------------------------------------------


class ElasticPad:
    """A non-simulator backend: a rigid arm on a purely elastic exponential pad, noisy sensor."""

    name = "ElasticPad"
    period_s = 0.004
    max_speed_m_s = 0.02

    def __init__(self, seed: int, surface_m: float = 0.003, nan_after: int | None = None) -> None:
        self.rng = np.random.default_rng(seed)
        self.t = self.p = self.v = self.tare = 0.0
        self.surface = surface_m
        self.bias = 1.5
        self.nan_after = nan_after
        self.waits = 0
        self.stopped = 0

    def true_force(self) -> float:
        x = self.p - self.surface
        return 2.0 * math.expm1(120.0 * x) if x > 0 else 0.0

    def read(self) -> Observation:
        if self.nan_after is not None and self.waits > self.nan_after and self.true_force() > 1.0:
            return Observation(self.t, self.p, math.nan)
        return Observation(self.t, self.p, self.true_force() + self.bias - self.tare + self.rng.normal(0, 0.05))

    def command_velocity(self, v: float) -> None:
        if not math.isfinite(v):
            raise ValueError("finite")
        self.v = max(-self.max_speed_m_s, min(self.max_speed_m_s, v))

    def wait(self) -> None:
        self.waits += 1
        self.p += self.v * self.period_s
        self.t += self.period_s

    def zero_force(self) -> None:
        self.tare = self.bias

    def stop(self) -> None:
        self.stopped += 1
        self.v = 0.0


def test_collect_runs_on_any_backend_and_the_fit_recovers_its_tissue(tmp_path: Path) -> None:
    calls: list[tuple[str, int]] = []
    pads: list[ElasticPad] = []

    def factory(zone: ZoneConfig, seed: int) -> ElasticPad:
        calls.append((zone.name, seed))
        pads.append(ElasticPad(seed))
        return pads[-1]

    result = collect_indentation(factory, tmp_path, trials=4, seed=1, zones=["pad"])
    assert [c[0] for c in calls] == ["pad"] * 4 and len({c[1] for c in calls}) == 4
    assert all(p.stopped and p.p <= 1e-12 for p in pads)  # every trial ends retracted and stopped
    assert result.robot == "ElasticPad"
    (zm,) = fit_indentation(result.csv_paths)
    assert zm.metadata["robot"] == "ElasticPad"
    x = np.linspace(0.001, 0.012, 50)
    true = 2.0 * np.expm1(120.0 * x)
    # Elastic tissue, no delay, σ = 0.05 N: the contact point is found to ~0.05 mm, worth
    # ~120·0.05 mm = 0.6 % of the force, so 3 % (+0.05 N) is a safe bound.
    np.testing.assert_allclose(zm.model.force(x), true, rtol=0.03, atol=0.05)


def test_a_sensor_failure_mid_press_retracts_and_stops(tmp_path: Path) -> None:
    pad = ElasticPad(0, nan_after=200)
    with pytest.raises(RobotError, match="non-finite"):
        indent_once(pad)
    assert pad.p <= 1e-12 and pad.v == 0.0 and pad.stopped


def test_no_contact_within_the_travel_limit_is_a_robot_error() -> None:
    pad = ElasticPad(0, surface_m=0.5)
    with pytest.raises(RobotError, match="no contact within 10 mm"):
        indent_once(pad, IndentationConfig(max_travel_m=0.01))
    assert pad.p <= 1e-12 and pad.v == 0.0


def test_speeds_beyond_the_robot_limit_are_refused() -> None:
    with pytest.raises(InputError, match=r"press_speed_m_s = 0\.03 exceeds the robot's speed limit"):
        indent_once(ElasticPad(0), IndentationConfig(press_speed_m_s=0.03))


def test_collect_is_deterministic_under_its_seed(tmp_path: Path) -> None:
    scenario = load_scenario()
    quick = replace(scenario.indentation, force_limit_N=5.0)

    def rows(seed: int, where: str) -> list[str]:
        r = collect_indentation(scenario, tmp_path / where, trials=2, seed=seed, zones=["forearm_dorsal"],
                                config=quick)
        return [line for line in r.csv_paths[0].read_text().splitlines() if not line.startswith("#")]

    assert rows(5, "a") == rows(5, "b")
    assert rows(5, "a") != rows(6, "c")


def test_collect_refuses_bad_requests(tmp_path: Path) -> None:
    scenario = load_scenario()
    with pytest.raises(InputError, match="no zone named 'knee'"):
        collect_indentation(scenario, tmp_path, zones=["knee"])
    for trials in (0, 1001):  # the bounds of [indentation] trials, whatever sets the count
        with pytest.raises(InputError, match="1 to 1000"):
            collect_indentation(scenario, tmp_path, trials=trials)
    unmodeled = ScenarioConfig(zones=tuple(replace(z, modeled=False) for z in scenario.zones))
    with pytest.raises(InputError, match="no modeled zone"):
        collect_indentation(unmodeled, tmp_path)
    with pytest.raises(InputError, match="name the zones"):
        collect_indentation(lambda zone, seed: ElasticPad(seed), tmp_path)


# -- users' own CSVs ----------------------------------------------------------------------------


def exp_rows(trial: int, n: int = 30, scale: float = 1.0) -> list[tuple[int, float, float]]:
    x = np.linspace(0.0, 0.015, n)
    return [(trial, float(d), float(scale * (np.exp(150.0 * d) - 1.0))) for d in x]


def test_a_users_csv_with_comments_unsorted_duplicates_and_extra_columns(tmp_path: Path) -> None:
    rows = exp_rows(0) + exp_rows(1, scale=1.1) + exp_rows(1, scale=1.1)[:5]  # duplicates
    order = np.random.default_rng(3).permutation(len(rows))
    lines = ["# exported from our UR5 on 2024-05-01", "# zone: biceps_left", "", "time_s, trial ,depth_m,force_N"]
    lines += [f"{i * 0.01:.2f},{rows[i][0]},{rows[i][1]!r},{rows[i][2]!r}" for i in order]
    path = tmp_path / "lab export.csv"
    path.write_text("\n".join(lines) + "\n")
    data = read_indentation_csv(path)
    assert data.zone == "biceps_left" and data.n_trials == 2
    assert all(np.all(np.diff(t.depth_m) >= 0) for t in data.trials)
    (zm,) = fit_indentation([path])
    x = np.linspace(0.0, 0.015, 30)
    np.testing.assert_allclose(zm.model.force(x), 1.05 * (np.exp(150.0 * x) - 1.0), rtol=1e-3, atol=1e-3)


def test_a_csv_without_trial_column_is_one_trial_and_named_after_the_file(tmp_path: Path) -> None:
    path = tmp_path / "forearm.csv"
    path.write_text("depth_m,force_N\n" + "".join(f"{d!r},{f!r}\n" for _, d, f in exp_rows(0)))
    data = read_indentation_csv(path)
    assert data.zone == "forearm" and data.n_trials == 1


def test_negative_depths_are_ignored(tmp_path: Path) -> None:
    path = tmp_path / "z.csv"
    rows = [(0, -0.001, 0.0), (0, -0.0005, 0.01), *exp_rows(0)]
    path.write_text("trial,depth_m,force_N\n" + "".join(f"{t},{d!r},{f!r}\n" for t, d, f in rows))
    data = read_indentation_csv(path)
    assert data.dropped_rows == 2 and data.trials[0].depth_m.min() == 0.0


@pytest.mark.parametrize(
    ("content", "match"),
    [
        ("trial,depth,force_N\n0,0.001,1\n", "missing column 'depth_m'"),
        ("trial,depth_mm,force_N\n0,1,1\n", "found column 'depth_mm': use depth_m \\(metres: divide by 1000\\)"),
        ("trial,depth_m\n0,0.001\n", "missing column 'force_N'"),
        ("trial,depth_m,force_N\n0,0.001,abc\n", "line 2: force_N value 'abc' is not a number"),
        ("trial,depth_m,force_N\n0,0.001,nan\n", "not a finite number"),
        ("trial,depth_m,force_N\n0.5,0.001,1\n", "trial '0.5' is not an integer"),
        ("trial,depth_m,force_N\n0,0.001\n", "line 2: expected 3 values, found 2"),
        ("# only a comment\n", "empty file"),
        ("trial,depth_m,force_N\n" + "".join(f"0,{i * 1e-3},{i}\n" for i in range(4)), "too few points"),
        ("trial,depth_m,force_N\n" + "".join(f"0,{i * 1e-3},{i}\n" for i in range(9))
         + "".join(f"1,{i * 1e-3},1\n" for i in (0, 0, 1, 1)), "too few points in trial 1"),
        ("trial,depth_m,force_N\n" + "".join(f"0,{i * 1e-3},{10 - i}\n" for i in range(10)),
         "force does not increase with depth"),
        ("trial,depth_m,force_N\n" + "".join(f"0,{i},{i}\n" for i in range(10)), "millimetres"),
    ],
)
def test_bad_csvs_are_input_errors_naming_the_file(tmp_path: Path, content: str, match: str) -> None:
    path = tmp_path / "bad_zone.csv"
    path.write_text(content)
    with pytest.raises(InputError, match=match) as err:
        fit_indentation([path])
    assert str(err.value).startswith(str(path)) and "\n" not in str(err.value)


def test_missing_files_and_duplicate_zones(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="file not found"):
        read_indentation_csv(tmp_path / "nope.csv")
    body = "# zone: same\ntrial,depth_m,force_N\n" + "".join(f"{t},{d!r},{f!r}\n" for t, d, f in exp_rows(0))
    (tmp_path / "a.csv").write_text(body)
    (tmp_path / "b.csv").write_text(body)
    with pytest.raises(InputError, match="zone 'same' is also in"):
        fit_indentation([tmp_path / "a.csv", tmp_path / "b.csv"])
    with pytest.raises(InputError, match="no indentation CSV"):
        fit_indentation([])


def test_a_frozen_position_reading_cannot_make_the_press_endless() -> None:
    # The arm moves but reports a stale position and no force: neither the depth limit nor
    # the force limit can trigger, so the time budget of the move must end the trial.
    class FrozenPad(ElasticPad):
        def read(self) -> Observation:
            return Observation(self.t, 0.0, self.rng.normal(0, 0.05))

    pad = FrozenPad(0)
    with pytest.raises(RobotError, match="stale"):
        indent_once(pad, IndentationConfig(max_travel_m=0.01))
    # Settle 0.2 s and 50 noise periods at rest, then an approach of at most its budget,
    # 2 × 10 mm at 2 mm/s + 1 s (the retract then sees the frozen start position: no waits).
    cfg = IndentationConfig()
    rest_s = cfg.settle_s + cfg.noise_periods * pad.period_s
    assert pad.waits * pad.period_s <= rest_s + 2 * 0.01 / cfg.approach_speed_m_s + 1.0 + pad.period_s
    assert pad.v == 0.0 and pad.stopped
