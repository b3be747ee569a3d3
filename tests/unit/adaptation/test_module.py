"""adaptation.module: NumPy / pure-Python inference, module.json, and the guard that serves the
module outside its training data.

The module.json tests use a module trained on synthetic policies (JAX: they skip without it);
the guard tests use modules built by hand (no JAX).
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from adaptforce.adaptation.dataset import Dataset
from adaptforce.adaptation.module import AdaptationModule
from adaptforce.adaptation.support import TrainingSupport
from adaptforce.errors import ArtifactError

from .helpers import QUICK, linear_in_stiffness_module, synthetic_dataset

# ---------------------------------------------------------------------- inference module


def _tiny_module(**kw) -> AdaptationModule:
    rng = np.random.default_rng(7)
    sizes = (3, 6, 3, 1)
    base = dict(
        weights=tuple(rng.normal(size=(a, b)) for a, b in itertools.pairwise(sizes)),
        biases=tuple(np.abs(rng.normal(size=b)) for b in sizes[1:]),
        feature_mean=np.array([14.0, 10.0, 3000.0]),
        feature_std=np.array([6.0, 9.0, 2500.0]),
        kp_scale=0.02,
        kp_min=0.001,
        kp_max=0.05,
        feature_min=np.array([4.0, 0.0, 150.0]),
        feature_max=np.array([24.0, 30.0, 9000.0]),
        training={"settings": {}, "final_losses": {"mse_scaled": 0.1}},
    )
    base.update(kw)
    return AdaptationModule(**base)


def _reference_predict(m: AdaptationModule, x: np.ndarray) -> np.ndarray:
    """The definition, written out: clip(kp_scale · mlp((x − mean)/std), kp_range)."""
    h = (x - m.feature_mean) / m.feature_std
    for w, b in zip(m.weights, m.biases, strict=True):
        h = np.maximum(h @ w + b, 0.0)
    return np.clip(m.kp_scale * h[:, 0], m.kp_min, m.kp_max)


def test_predict_matches_the_definition_scalar_and_vectorized() -> None:
    m = _tiny_module()
    rng = np.random.default_rng(0)
    x = np.column_stack([rng.uniform(4, 24, 500), rng.uniform(0, 30, 500), rng.uniform(100, 9000, 500)])
    expected = _reference_predict(m, x)
    # Folding the normalization into the first layer only reorders float64 operations.
    np.testing.assert_allclose(m.predict(x[:, 0], x[:, 1], x[:, 2]), expected, rtol=1e-12, atol=1e-15)
    scalars = np.array([m.predict(float(r), float(f), float(s)) for r, f, s in x])
    np.testing.assert_allclose(scalars, expected, rtol=1e-12, atol=1e-15)
    assert isinstance(m.predict(10.0, 5.0, 2000.0), float)
    assert isinstance(m.predict(10, 5, 2000), float)  # ints take the scalar path too
    # Broadcasting: one reference against a vector of forces.
    out = m.predict(10.0, x[:5, 1], x[:5, 2])
    assert out.shape == (5,)
    # Both predictions stay inside the trained range, and the clip is active somewhere.
    assert expected.min() >= m.kp_min and expected.max() <= m.kp_max
    assert np.any(expected == m.kp_min) or np.any(expected == m.kp_max)


def test_numpy_path_equals_python_path() -> None:
    m = _tiny_module()
    object.__setattr__(m, "_use_py", False)
    rng = np.random.default_rng(1)
    for r, f, s in zip(rng.uniform(4, 24, 50), rng.uniform(0, 30, 50), rng.uniform(100, 9000, 50), strict=True):
        a = m.predict(float(r), float(f), float(s))
        object.__setattr__(m, "_use_py", True)
        b = m.predict(float(r), float(f), float(s))
        object.__setattr__(m, "_use_py", False)
        assert a == pytest.approx(b, rel=1e-12, abs=1e-15)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_input_gives_nan_not_a_gain(bad: float) -> None:
    m = _tiny_module()
    assert math.isnan(m.predict(10.0, bad, 2000.0))
    assert math.isnan(m.predict(bad, 5.0, 2000.0))
    out = m.predict(np.array([10.0, 10.0]), np.array([5.0, bad]), np.array([2000.0, 2000.0]))
    assert np.isfinite(out[0]) and math.isnan(out[1])


def test_in_training_range() -> None:
    m = _tiny_module()
    assert m.in_training_range(10.0, 5.0, 2000.0)
    assert not m.in_training_range(10.0, 5.0, 9001.0)  # stiffer than anything seen
    assert not m.in_training_range(30.0, 5.0, 2000.0)
    assert not m.in_training_range(10.0, math.nan, 2000.0)


def test_module_rejects_inconsistent_weights() -> None:
    with pytest.raises(ArtifactError, match="layer 1"):
        _tiny_module(weights=(np.ones((3, 6)), np.ones((5, 3)), np.ones((3, 1))))
    with pytest.raises(ArtifactError, match="feature_std"):
        _tiny_module(feature_std=np.array([1.0, 0.0, 1.0]))
    with pytest.raises(ArtifactError, match="Kp range"):
        _tiny_module(kp_min=0.1, kp_max=0.01)


# --------------------------------------------------------------------------- module.json


def test_round_trip_save_load_predict_identical(trained, tmp_path) -> None:
    m = trained.module
    path = m.save(tmp_path / "module.json")
    loaded = AdaptationModule.load(path)
    for a, b in zip(m.weights + m.biases, loaded.weights + loaded.biases, strict=True):
        np.testing.assert_array_equal(a, b)
    ds = trained.dataset
    np.testing.assert_array_equal(
        m.predict(ds.features[:, 0], ds.features[:, 1], ds.features[:, 2]),
        loaded.predict(ds.features[:, 0], ds.features[:, 1], ds.features[:, 2]),
    )
    for r, f, s in ds.features[::97]:
        assert m.predict(float(r), float(f), float(s)) == loaded.predict(float(r), float(f), float(s))
    doc = json.loads(path.read_text())
    assert doc["schema_version"] == 1
    assert [(f["name"], f["unit"]) for f in doc["features"]] == [("reference_N", "N"), ("force_N", "N"),
                                                                 ("stiffness_N_m", "N/m")]
    assert doc["architecture"]["layer_sizes"] == [3, 6, 3, 1]
    assert doc["kp_range_m_N_s"] == [float(ds.kp.min()), float(ds.kp.max())]
    assert doc["training"]["settings"]["learning_rate"] == QUICK.learning_rate
    assert doc["training"]["final_losses"]["rmse_kp_m_N_s"] > 0


def _corrupt(tmp_path, trained, edit) -> str:
    doc = trained.module.to_json()
    doc = json.loads(json.dumps(doc))
    edit(doc)
    p = tmp_path / "module.json"
    p.write_text(json.dumps(doc))
    return str(p)


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda d: d.update(schema_version=0), "schema_version 0"),
        (lambda d: d.pop("schema_version"), "no schema_version"),
        (lambda d: d.update(kind="something else"), "kind"),
        (lambda d: d["features"].reverse(), "features are"),
        (lambda d: d["features"][2].update(unit="N/mm"), "features are"),
        (lambda d: d["output"].update(unit="mm/(N*s)"), "output unit"),
        (lambda d: d["architecture"].update(layer_sizes=[3, 6, 1]), "layers for layer_sizes"),
        (lambda d: d["architecture"].update(output_activation="linear"), "output_activation"),
        (lambda d: d["layers"][1]["weights"].pop(), r"layers\[1\]\.weights has shape"),
        (lambda d: d["layers"][0]["bias"].__setitem__(0, None), r"layers\[0\]\.bias must contain only numbers"),
        (lambda d: d["layers"][0]["bias"].__setitem__(0, "1.0"), r"layers\[0\]\.bias must contain only numbers"),
        (lambda d: d["normalization"].update(feature_std=[1.0, 0.0, 1.0]), "feature_std must be > 0"),
        (lambda d: d.pop("kp_range_m_N_s"), "missing field 'kp_range_m_N_s'"),
        (lambda d: d["normalization"].pop("kp_scale_m_N_s"), "normalization.kp_scale_m_N_s is missing"),
        (lambda d: d["training"].pop("final_losses"), "final_losses"),
        (lambda d: d["training"].pop("settings"), "training.settings"),
    ],
)
def test_bad_module_json_is_a_clear_error(tmp_path, trained, edit, match: str) -> None:
    path = _corrupt(tmp_path, trained, edit)
    with pytest.raises(ArtifactError, match=match) as info:
        AdaptationModule.load(path)
    assert "module.json" in str(info.value) and "\n" not in str(info.value)


def test_truncated_or_missing_module_json(tmp_path, trained) -> None:
    p = trained.module.save(tmp_path / "module.json")
    p.write_text(p.read_text()[:200])
    with pytest.raises(ArtifactError, match="not valid JSON"):
        AdaptationModule.load(p)
    with pytest.raises(ArtifactError, match="not found"):
        AdaptationModule.load(tmp_path / "nope.json")


# --------------------------------------------------------------------------------- guard


def test_guard_is_the_network_inside_the_support(dataset: Dataset, support: TrainingSupport) -> None:
    m = linear_in_stiffness_module(dataset, support)
    rng = np.random.default_rng(0)
    rows = dataset.features[rng.choice(len(dataset), 300, replace=False)]
    raw = m.predict(rows[:, 0], rows[:, 1], rows[:, 2])
    guarded = m.predict_guarded(rows[:, 0], rows[:, 1], rows[:, 2])
    floor = np.array([support.loop_gain_floor(r - f) / s for r, f, s in rows])
    # On training rows nothing is clamped: the guard is the network, raised to the floor.
    np.testing.assert_allclose(guarded, np.clip(np.maximum(raw, floor), m.kp_min, m.kp_max), rtol=1e-12)
    assert isinstance(m.predict_guarded(10.0, 5.0, 1500.0), float)


def test_guard_keeps_the_loop_gain_for_stiffer_tissue(dataset: Dataset, support: TrainingSupport) -> None:
    m = linear_in_stiffness_module(dataset, support)
    r, f = 20.0, 17.0
    _, s_hi = support.stiffness_range(f)
    for s in (1.5 * s_hi, 2.0 * s_hi, 4.0 * s_hi):
        assert m.predict(r, f, s) == 0.0  # the premise: the raw network stalls here
        assert not m.in_support(r, f, s)
        kp = m.predict_guarded(r, f, s)
        expected = max(m.predict(r, f, s_hi) * s_hi, support.loop_gain_floor(r - f)) / s
        assert kp == pytest.approx(expected, rel=1e-12)
        assert kp > 0.0


def test_guard_clamps_force_and_reference_to_the_box(dataset: Dataset, support: TrainingSupport) -> None:
    m = linear_in_stiffness_module(dataset, support)
    lo, hi = m.feature_min, m.feature_max

    def expected(r_net: float, f_net: float, r: float, f: float, s: float) -> float:
        s_lo, s_hi = support.stiffness_range(f_net)
        sc = min(max(s, s_lo), s_hi)
        kp = max(m.predict(r_net, f_net, sc) * sc / s, support.loop_gain_floor(r - f) / s)
        return min(max(kp, m.kp_min), m.kp_max)

    # A reference beyond the trained ones is read as the largest; the floor uses the true error.
    r = float(hi[0]) + 10.0
    assert m.predict_guarded(r, 5.0, 1500.0) == pytest.approx(expected(float(hi[0]), 5.0, r, 5.0, 1500.0))
    # A negative measured force (noise at contact) is read as the smallest trained force.
    assert m.predict_guarded(10.0, -0.3, 200.0) == pytest.approx(expected(10.0, float(lo[1]), 10.0, -0.3, 200.0))
    assert math.isnan(m.predict_guarded(10.0, math.nan, 1500.0))


_SMALL = synthetic_dataset(n_x=100)
_MODULE = linear_in_stiffness_module(_SMALL, TrainingSupport.from_dataset(_SMALL))


@settings(max_examples=300, deadline=None)
@given(r=st.floats(0.5, 40.0), f=st.floats(-1.0, 60.0), s=st.floats(50.0, 50_000.0))
def test_guarded_gain_is_zero_only_at_the_reference(r: float, f: float, s: float) -> None:
    m = _MODULE
    kp = m.predict_guarded(r, f, s)
    assert m.kp_min <= kp <= m.kp_max
    if r != f:
        assert kp > 0.0



def test_module_without_support_is_guarded_by_its_box(dataset: Dataset) -> None:
    # An older module.json (no support): stiffness clamped to the marginal box, no floor.
    m = linear_in_stiffness_module(dataset, None)
    s_max = float(m.feature_max[2])
    assert m.predict_guarded(20.0, 17.0, 2 * s_max) == pytest.approx(m.predict(20.0, 17.0, s_max) / 2, rel=1e-12)


@pytest.mark.parametrize("s", [5e-324, 1e-310, 0.0, -100.0])
def test_guarded_gain_is_finite_and_floored_for_tiny_or_non_positive_stiffness(s: float) -> None:
    # A network that outputs exactly 0 (the stall the guard exists for). A subnormal stiffness
    # once gave 0·(sc/s = inf) = NaN on finite input; a non-positive one skipped the floor (Kp = 0).
    m = dataclasses.replace(_MODULE, weights=(np.zeros((3, 1)),), biases=(np.zeros(1),))
    kp = m.predict_guarded(10.0, 5.0, s)
    assert math.isfinite(kp) and m.kp_min <= kp <= m.kp_max
    assert kp > 0.0  # away from the reference
    assert m.predict_guarded(np.array([10.0]), 5.0, s)[0] == kp  # the array path is the scalar path
    assert m.predict_guarded(7.0, 7.0, s) == m.kp_min  # at the reference the floor is 0
