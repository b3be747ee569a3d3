"""The exponential tissue model, its fit, trial averaging and models.json."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from adaptforce.errors import ArtifactError, InputError
from adaptforce.tissue import (
    TissueModel,
    ZoneModel,
    average_trials,
    fit_tissue_model,
    load_models,
    save_models,
)

# The three modeled zones of the default scenario (issue 2's table).
TRUE_MODELS = {
    "forearm_volar": TissueModel(1.0, -165.0, -1.0),
    "forearm_dorsal": TissueModel(1.5, -220.0, -1.5),
    "upper_arm": TissueModel(0.8, -175.0, -0.8),
}


# -- the model -------------------------------------------------------------------------------


@pytest.mark.parametrize("model", TRUE_MODELS.values())
def test_stiffness_is_the_derivative_and_depth_at_force_the_inverse(model: TissueModel) -> None:
    x = np.linspace(0.0005, 0.02, 50)
    h = 1e-7
    numeric = (model.force(x + h) - model.force(x - h)) / (2 * h)
    # Central differences err by ~h²·f'''/6 ≈ 1e-14·(b³·a·e^{-bx}): far below 1e-6 relative.
    np.testing.assert_allclose(model.stiffness(x), numeric, rtol=1e-6)
    np.testing.assert_allclose(model.stiffness_at_force(model.force(x)), model.stiffness(x), rtol=1e-12)
    np.testing.assert_allclose(model.depth_at_force(model.force(x)), x, rtol=1e-10)
    assert model.force(0.0) == pytest.approx(0.0, abs=1e-12)
    assert np.isnan(model.depth_at_force(model.c - 1.0))  # below the asymptote: unreachable


# -- the fit -----------------------------------------------------------------------------------


def synthetic(model: TissueModel, seed: int, *, n: int = 200, sigma: float = 0.1, x_max: float = 0.02):
    rng = np.random.default_rng(seed)
    x = np.linspace(0.0, x_max, n)
    return x, model.force(x) + rng.normal(0.0, sigma, n)


@pytest.mark.parametrize("name", sorted(TRUE_MODELS))
def test_fit_recovers_known_parameters_from_noisy_data(name: str) -> None:
    true = TRUE_MODELS[name]
    x_max = float(true.depth_at_force(25.0))  # the protocol's force limit
    x, f = synthetic(true, seed=11, x_max=x_max)
    fit = fit_tissue_model(x, f)
    est = fit.model
    # With Gaussian noise the least-squares estimate is ~Normal(true, stderr²): each
    # parameter lies within 4 standard errors except with probability 6e-5.
    for key, se in (("a", fit.a_stderr), ("b", fit.b_stderr), ("c", fit.c_stderr)):
        assert abs(getattr(est, key) - getattr(true, key)) <= 4 * se, (key, getattr(est, key), se)
    # ... and the standard errors are small enough for that to mean something.
    assert fit.b_stderr < 0.02 * abs(true.b)
    assert fit.a_stderr < 0.05 * true.a
    # The curve itself is pinned much better than a, b, c one by one (they are correlated):
    # within 0.05 N (half the noise σ) everywhere, as 200 points average the noise down.
    np.testing.assert_allclose(est.force(x), true.force(x), atol=0.05)
    assert fit.rmse_N == pytest.approx(0.1, rel=0.15)  # the noise σ, up to sampling (n = 200)
    assert fit.r2 > 0.999
    assert (fit.depth_min_m, fit.depth_max_m, fit.n_points) == (0.0, pytest.approx(x_max), 200)


def test_fit_standard_errors_are_calibrated() -> None:
    true = TRUE_MODELS["forearm_volar"]
    inside = 0
    seeds = range(60)
    for seed in seeds:
        fit = fit_tissue_model(*synthetic(true, seed))
        inside += abs(fit.model.b - true.b) <= 2 * fit.b_stderr
    # ±2 stderr should cover 95.4 %; with 60 fits the binomial std is 2.7 %, so a coverage
    # below 85 % (4σ) means the reported errors are too small.
    assert inside / len(seeds) >= 0.85


def test_fit_ignores_order_and_tolerates_duplicates() -> None:
    x, f = synthetic(TRUE_MODELS["upper_arm"], seed=2)
    ref = fit_tissue_model(x, f).model
    perm = np.random.default_rng(0).permutation(x.size)
    shuffled = fit_tissue_model(x[perm], f[perm]).model
    assert shuffled.a == pytest.approx(ref.a, rel=1e-6) and shuffled.b == pytest.approx(ref.b, rel=1e-6)
    doubled = fit_tissue_model(np.concatenate([x, x]), np.concatenate([f, f])).model
    assert doubled.b == pytest.approx(ref.b, rel=1e-6)


@pytest.mark.parametrize(
    ("x", "f", "match"),
    [
        ([0.0, 0.001, 0.002], [0.0, 0.1, 0.3], "at least 5 points"),
        (np.linspace(0, 0.01, 10), np.linspace(5, 0, 10), "does not increase"),
        (np.linspace(0, 0.01, 10), [0.0] * 9 + [math.nan], "finite"),
        (np.full(10, 0.005), np.linspace(0, 1, 10), "all depths are equal"),
        (np.linspace(0, 0.01, 10), np.linspace(0, 1, 9), "different lengths"),
    ],
)
def test_fit_rejects_bad_curves_naming_the_source(x, f, match: str) -> None:
    with pytest.raises(InputError, match=match) as err:
        fit_tissue_model(x, f, source="my.csv")
    assert str(err.value).startswith("my.csv:")


# -- averaging trials ----------------------------------------------------------------------------


def test_average_trials_on_the_common_depth_range() -> None:
    # Linear trials f = k·x over different ranges: the mean is mean(k)·x, the std std(k)·x.
    ks = np.array([800.0, 1000.0, 1200.0])
    trials = [(np.linspace(0.0, 0.010 + 0.001 * i, 50 + i), k * np.linspace(0.0, 0.010 + 0.001 * i, 50 + i))
              for i, k in enumerate(ks)]
    d, mean, std = average_trials(trials, n_points=101)
    assert d[0] == 0.0 and d[-1] == pytest.approx(0.010)  # what every trial covers
    np.testing.assert_allclose(mean, ks.mean() * d, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(std, ks.std() * d, rtol=1e-12, atol=1e-12)


def test_average_trials_sorts_and_merges_duplicate_depths() -> None:
    d = np.array([0.004, 0.0, 0.002, 0.002, 0.006])
    f = np.array([4.0, 0.0, 1.0, 3.0, 6.0])  # duplicate depth 0.002: mean force 2.0
    grid, mean, _ = average_trials([(d, f)], n_points=4)
    np.testing.assert_allclose(grid, [0.0, 0.002, 0.004, 0.006])
    np.testing.assert_allclose(mean, [0.0, 2.0, 4.0, 6.0])


def test_average_trials_without_overlap_is_an_input_error() -> None:
    with pytest.raises(InputError, match="no common depth range"):
        average_trials([(np.array([0.0, 0.001]), np.array([0.0, 1.0])),
                        (np.array([0.002, 0.003]), np.array([0.0, 1.0]))])


# -- models.json ---------------------------------------------------------------------------------


def test_models_json_round_trip(tmp_path: Path) -> None:
    fit = fit_tissue_model(*synthetic(TRUE_MODELS["forearm_dorsal"], seed=5))
    zones = [
        ZoneModel("forearm_dorsal", fit.model, fit, n_trials=10, metadata={"robot": "SimulatedArm"}),
        ZoneModel("hand_written", TissueModel(2.0, -100.0, -2.0)),
    ]
    path = save_models(tmp_path / "models.json", zones)
    data = json.loads(path.read_text())
    assert data["schema_version"] == 1
    for key in ("name", "a", "b", "c", "a_stderr", "b_stderr", "c_stderr", "rmse_N", "r2",
                "depth_min_m", "depth_max_m", "n_trials"):
        assert key in data["zones"][0]
    loaded = load_models(path)
    assert [z.name for z in loaded] == ["forearm_dorsal", "hand_written"]
    assert loaded[0].model == fit.model
    assert loaded[0].fit is not None and loaded[0].fit.rmse_N == fit.rmse_N
    assert loaded[0].n_trials == 10 and loaded[0].metadata == {"robot": "SimulatedArm"}
    assert loaded[1].fit is None


@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (lambda d: d.pop("schema_version"), "schema_version"),
        (lambda d: d.update(schema_version=99), "schema_version 99"),
        (lambda d: d["zones"][0].pop("b"), "missing field 'b'"),
        (lambda d: d["zones"][0].update(a="big"), "finite number"),
        (lambda d: d["zones"][0].update(b=100.0), "does not increase"),
        (lambda d: d["zones"].append(dict(d["zones"][0])), "duplicate zone"),
        (lambda d: d.update(zones=[]), "non-empty"),
    ],
)
def test_load_models_rejects_bad_files_naming_them(tmp_path: Path, mutate, match: str) -> None:
    path = save_models(tmp_path / "models.json", [ZoneModel("z", TissueModel(1.0, -150.0, -1.0))])
    data = json.loads(path.read_text())
    mutate(data)
    path.write_text(json.dumps(data))
    with pytest.raises(ArtifactError, match=match) as err:
        load_models(path)
    assert str(path) in str(err.value)


def test_load_models_keeps_exact_zeros_and_validates_counts(tmp_path: Path) -> None:
    # An exact fit has zero standard errors and RMSE: 0.0 must load as 0.0, not as "unknown".
    fit = fit_tissue_model(*synthetic(TRUE_MODELS["upper_arm"], seed=3))
    exact = type(fit)(**{**fit.__dict__, "a_stderr": 0.0, "b_stderr": 0.0, "c_stderr": 0.0, "r2": 0.0})
    path = save_models(tmp_path / "models.json", [ZoneModel("z", fit.model, exact, n_trials=4)])
    loaded = load_models(path)[0]
    assert loaded.fit is not None
    assert (loaded.fit.a_stderr, loaded.fit.b_stderr, loaded.fit.c_stderr, loaded.fit.r2) == (0.0, 0.0, 0.0, 0.0)
    assert loaded.n_trials == 4 and loaded.fit.n_points == fit.n_points
    for key, bad in (("n_trials", "ten"), ("n_trials", -1), ("n_points", 2.5), ("modeled", "no")):
        data = json.loads(path.read_text())
        data["zones"][0][key] = bad
        path.write_text(json.dumps(data))
        with pytest.raises(ArtifactError, match=key):
            load_models(path)
        save_models(path, [ZoneModel("z", fit.model, exact, n_trials=4)])


def test_stiffening_offset_is_the_median_minus_c_of_stiffening_models() -> None:
    from adaptforce.tissue import TissueModel, stiffening_offset_N

    models = [TissueModel(1.0, -165.0, -1.0), TissueModel(1.5, -220.0, -1.5), TissueModel(40.0, -30.0, -40.0)]
    assert stiffening_offset_N(models) == 1.5
    assert stiffening_offset_N(models[:2]) == 1.25
    # No stiffening law (b > 0), or a positive c: no offset to take, the caller keeps its default.
    assert stiffening_offset_N([TissueModel(-1.0, 165.0, 1.0)]) is None
    assert stiffening_offset_N([]) is None
