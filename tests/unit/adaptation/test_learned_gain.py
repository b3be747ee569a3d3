"""adaptation.learned_gain: the learned loop gain served in pure Python, and learned_gain.json.

Serving is checked against its definition (NumPy) and against the JAX forward pass and features
the training model uses (JAX: those tests skip without it); the artifact round trip and its
one-line errors; the gain policy the controller consumes.
"""

from __future__ import annotations

import itertools
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from adaptforce.adaptation.learned_gain import (
    LEARNED_FEATURES,
    N_LEARNED_FEATURES,
    LearnedGain,
    LearnedGainPolicy,
    band_N,
    learned_features,
    load_learned_gain,
)
from adaptforce.control import ControllerConfig, HybridController
from adaptforce.control.gains import GainState
from adaptforce.errors import ArtifactError, InputError

from .conftest import require_train_extra


def _policy(hidden: tuple[int, ...] = (8,), seed: int = 3, g_max: float = 1.2) -> LearnedGainPolicy:
    rng = np.random.default_rng(seed)
    sizes = (N_LEARNED_FEATURES, *hidden, 1)
    return LearnedGainPolicy(
        weights=tuple(rng.normal(size=(a, b)) / math.sqrt(a) for a, b in itertools.pairwise(sizes)),
        biases=tuple(rng.normal(size=b) * 0.3 for b in sizes[1:]),
        g_max=g_max, training={"config": {"seed": seed}, "method": "hand-made for the tests"})


def _states(n: int, seed: int = 0) -> list[GainState]:
    """Plausible delay states: forces, stiffness, in-flight depth and commands of a press."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        r = float(rng.uniform(5.0, 20.0))
        f = float(rng.uniform(-0.5, 25.0))
        s = float(np.exp(rng.uniform(np.log(200.0), np.log(20_000.0))))
        pending = float(rng.uniform(-1e-3, 4e-3))
        f_pred = f + s * pending
        T = float(rng.choice([0.002, 0.004, 0.01]))
        out.append(GainState(r, f, s, s * float(rng.uniform(1.0, 2.5)), pending, f_pred, T,
                             T * float(rng.uniform(1.5, 8.0)), float(rng.uniform(-0.05, 0.05))))
    return out


def _features(st: GainState, vmax: float = 0.05, sigma: float = 0.2) -> tuple[float, ...]:
    return learned_features(st.reference_N, st.force_N, st.predicted_force_N, st.stiffness_N_m,
                            st.stiffness_upper_N_m, st.velocity_m_s, st.period_s, st.latency_s, vmax, sigma,
                            st.pending_m)


def _reference_gain(p: LearnedGainPolicy, x: np.ndarray) -> np.ndarray:
    """The definition, written out: g_max·sigmoid(tanh-MLP(x))."""
    h = x
    for i, (w, b) in enumerate(zip(p.weights, p.biases, strict=True)):
        h = h @ w + b
        if i < len(p.weights) - 1:
            h = np.tanh(h)
    return p.g_max / (1.0 + np.exp(-h[:, 0]))


# ---------------------------------------------------------------------- the network


@pytest.mark.parametrize("hidden", [(8,), (6, 4), (1,)])
def test_gain_matches_the_definition(hidden: tuple[int, ...]) -> None:
    p = _policy(hidden)
    x = np.array([_features(st) for st in _states(300)])
    want = _reference_gain(p, x)
    got = np.array([p.gain(tuple(row)) for row in x])
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(p.gain_array(x), want, rtol=1e-12, atol=1e-15)
    assert np.all((got > 0.0) & (got < p.g_max))


def test_gain_is_safe_far_out() -> None:
    # Saturated inputs: the sigmoid neither overflows nor leaves (0, g_max].
    p = _policy()
    for scale in (1e3, -1e3, 1e300, -1e300):
        g = p.gain(tuple([scale] * N_LEARNED_FEATURES))
        assert 0.0 <= g <= p.g_max and math.isfinite(g)


def test_features_are_dimensionless() -> None:
    # The same press in other units of time and stiffness (T and T_d scaled by k, ŝ by 1/k,
    # speeds by 1/k... so that every product is unchanged) gives the same features.
    st = _states(1, seed=5)[0]
    base = _features(st, vmax=0.05, sigma=0.2)
    k = 3.0
    scaled = learned_features(st.reference_N, st.force_N, st.predicted_force_N, st.stiffness_N_m / k,
                              st.stiffness_upper_N_m / k, st.velocity_m_s, st.period_s * k, st.latency_s * k,
                              0.05, 0.2, st.pending_m * k)
    np.testing.assert_allclose(scaled, base, rtol=1e-12)
    assert [n for n, _ in LEARNED_FEATURES][:2] == ["e_pred", "e_meas"]
    assert band_N(5.0) == 0.5 and band_N(20.0) == 1.0


def test_serving_agrees_with_the_jax_training_forward() -> None:
    """The network and the features in JAX (float32, as trained) against serving (float64)."""
    require_train_extra()
    import jax.numpy as jnp

    from adaptforce.adaptation.closed_loop import jax_features, mlp_gain, policy_params

    p = _policy((8,))
    states = _states(400, seed=1)
    T = 0.01  # the JAX features take one period for the batch
    states = [GainState(s.reference_N, s.force_N, s.stiffness_N_m, s.stiffness_upper_N_m, s.pending_m,
                        s.predicted_force_N, T, s.latency_s / s.period_s * T, s.velocity_m_s) for s in states]
    col = lambda name: jnp.asarray([getattr(s, name) for s in states], dtype=jnp.float32)  # noqa: E731
    fx = jax_features(col("reference_N"), col("force_N"), col("predicted_force_N"), col("stiffness_N_m"),
                      col("stiffness_upper_N_m"), col("velocity_m_s"), T, col("latency_s"), jnp.float32(0.05),
                      jnp.float32(0.2), col("pending_m"))
    want_x = np.array([_features(s) for s in states])
    np.testing.assert_allclose(np.asarray(fx, dtype=float), want_x, rtol=2e-5, atol=2e-5)
    g_jax = np.asarray(mlp_gain(policy_params(p), jnp.asarray(want_x, dtype=jnp.float32), p.g_max), dtype=float)
    g_py = np.array([p.gain(tuple(x)) for x in want_x])
    # float32 weights and activations against float64: a few ulps of float32 after two layers.
    np.testing.assert_allclose(g_jax, g_py, rtol=1e-5, atol=1e-6)


def test_serving_never_imports_jax() -> None:
    code = ("import sys; import adaptforce.adaptation.learned_gain as m; "
            "assert 'jax' not in sys.modules, sorted(k for k in sys.modules if k.startswith('jax'))")
    subprocess.run([sys.executable, "-c", code], check=True)


# ---------------------------------------------------------------------- the gain policy


def test_kp_state_serves_the_loop_gain_over_stiffness_and_period() -> None:
    p = _policy()
    gain = LearnedGain(p, max_speed_m_s=0.05, noise_std_N=0.2)
    for st in _states(50, seed=2):
        kp = gain.kp_state(st)
        g = p.gain(_features(st))
        assert kp == pytest.approx(g / (st.stiffness_N_m * st.period_s), rel=1e-12)
        assert gain.last_gain == g


def test_kp_state_is_nan_for_an_impossible_state() -> None:
    gain = LearnedGain(_policy(), max_speed_m_s=0.05, noise_std_N=0.1)
    bad = [GainState(10.0, 5.0, 0.0, 1.0, 0.0, 5.0, 0.01, 0.045, 0.0),  # no stiffness
           GainState(10.0, 5.0, 1e3, 1e3, 0.0, 5.0, 0.0, 0.045, 0.0),  # no period
           GainState(math.nan, 5.0, 1e3, 1e3, 0.0, 5.0, 0.01, 0.045, 0.0)]
    for st in bad:
        assert math.isnan(gain.kp_state(st))


def test_the_controller_uses_the_predicted_error_and_the_delay_state() -> None:
    cfg = ControllerConfig().resolved(None)
    ctl = HybridController(LearnedGain.for_config(_policy(), cfg), cfg)
    # The network was trained on the predicted error: the controller turns it on.
    assert ctl.config.error_prediction
    served = LearnedGain.for_config(_policy(), cfg)
    assert (served.noise_std_N, served.max_speed_m_s) == (cfg.force_noise_std_N, cfg.max_velocity_m_s)
    with pytest.raises(InputError, match="delay state"):
        served.kp(10.0, 5.0, 1000.0)
    with pytest.raises(InputError, match="max_speed_m_s"):
        LearnedGain(_policy(), max_speed_m_s=0.0, noise_std_N=0.1)
    with pytest.raises(InputError, match="noise_std_N"):
        LearnedGain(_policy(), max_speed_m_s=0.05, noise_std_N=-1.0)


# ---------------------------------------------------------------------- learned_gain.json


def test_artifact_round_trip(tmp_path) -> None:
    p = _policy((6, 4))
    path = p.save(tmp_path / "learned_gain.json")
    q = load_learned_gain(path)
    assert q.layer_sizes == p.layer_sizes == (N_LEARNED_FEATURES, 6, 4, 1)
    assert q.g_max == p.g_max and q.training == p.training
    for st in _states(50):
        x = _features(st)
        assert q.gain(x) == p.gain(x)  # JSON floats round-trip exactly
    doc = json.loads(path.read_text())
    assert doc["schema_version"] == 1 and doc["kind"] == "adaptforce.learned_gain"
    assert [f["name"] for f in doc["features"]] == [n for n, _ in LEARNED_FEATURES]


def _broken(doc: dict, path: tuple, value: object) -> dict:
    d = json.loads(json.dumps(doc))
    node = d
    for key in path[:-1]:
        node = node[key]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return d


@pytest.mark.parametrize(("path", "value", "match"), [
    (("kind",), "adaptforce.adaptation_module", "kind"),
    (("schema_version",), 2, "schema_version"),
    (("features", 0, "name"), "force_N", "features"),
    (("output", "g_max"), 3.0, "g_max"),
    (("output", "g_max"), KeyError, "output.g_max"),
    (("architecture", "hidden_activation"), "relu", "architecture.hidden_activation"),
    (("architecture", "layer_sizes"), [9, 8, 2], "layer_sizes"),
    (("layers", 0, "weights"), [[1.0, 2.0]], r"layers\[0\].weights"),
    (("layers", 1, "bias"), [None], r"layers\[1\].bias"),
    (("layers",), [], "layers"),
    (("training",), {}, "training.config"),
])
def test_malformed_files_fail_with_one_line_naming_the_field(tmp_path, path: tuple, value: object,
                                                              match: str) -> None:
    good = _policy().to_json()
    f = tmp_path / "learned_gain.json"
    f.write_text(json.dumps(_broken(good, path, value)))
    with pytest.raises(ArtifactError, match=match) as info:
        LearnedGainPolicy.load(f)
    msg = str(info.value)
    assert "\n" not in msg and str(f) in msg


def test_not_json_and_missing_file(tmp_path) -> None:
    f = tmp_path / "learned_gain.json"
    with pytest.raises(ArtifactError, match="not found"):
        LearnedGainPolicy.load(f)
    f.write_text("{")
    with pytest.raises(ArtifactError, match="not valid JSON"):
        LearnedGainPolicy.load(f)
    with pytest.raises(ArtifactError, match="non-finite"):
        LearnedGainPolicy(weights=(np.full((N_LEARNED_FEATURES, 1), np.nan),), biases=(np.zeros(1),), g_max=1.0)
