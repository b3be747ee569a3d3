"""adaptation.support: the training support (stiffness envelope, loop-gain floor) and its
place in module.json, on a synthetic data set whose support is known in closed form.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from adaptforce.adaptation.dataset import Dataset
from adaptforce.adaptation.module import AdaptationModule
from adaptforce.adaptation.support import TrainingSupport
from adaptforce.errors import ArtifactError

from .helpers import ZONES, linear_in_stiffness_module, loop_gain


def test_stiffness_envelope_is_the_span_of_the_zone_curves(support: TrainingSupport) -> None:
    # Known answer: at force f the zones' stiffnesses are β_z·(f + a_z); the envelope is their
    # min and max. Tolerance: a force bin spans Δf, over which a zone's s moves by β·Δf; the
    # bins (64 equal-count bins over ~36 000 rows) are < 1 N wide where tested, so 5 % of s.
    for f in (2.0, 5.0, 10.0, 17.0, 25.0):
        s = [float(m.stiffness(m.depth_at_force(f))) for m in ZONES.values()]
        lo, hi = support.stiffness_range(f)
        assert lo == pytest.approx(min(s), rel=0.05)
        assert hi == pytest.approx(max(s), rel=0.05)


def test_loop_gain_floor_is_the_policies_loop_gain(support: TrainingSupport) -> None:
    # Here every row's loop gain is loop_gain(|r − f|) exactly, an increasing function, so the
    # 1 % quantile in an error bin is loop_gain near the bin's low edge: never above the true
    # value, and below it by at most the bin's ratio of errors. 48 log-spaced bins over the
    # ~0.003-30 N of errors have a ratio of 10^(4/48) ≈ 1.21, and loop_gain grows at most in
    # proportion to e, so the floor lies within [λ(e)/1.25, λ(e)] (1.25: room for the
    # interpolation between bin centres).
    assert support.loop_gain_floor(0.0) == 0.0
    for e in (0.05, 0.2, 0.5, 1.0, 3.0, 8.0, 15.0):
        lam = float(loop_gain(np.array(e)))
        assert lam / 1.25 <= support.loop_gain_floor(e) <= lam * (1 + 1e-9)
        assert support.loop_gain_floor(-e) == support.loop_gain_floor(e)
    assert support.loop_gain_floor(1e-6) > 0.0  # zero only at the reference


def test_support_round_trips_and_old_files_load(dataset: Dataset, support: TrainingSupport, tmp_path) -> None:
    m = linear_in_stiffness_module(dataset, support)
    path = m.save(tmp_path / "module.json")
    back = AdaptationModule.load(path)
    np.testing.assert_array_equal(back.support.stiffness_max_N_m, support.stiffness_max_N_m)
    for args in ((20.0, 17.0, 9000.0), (10.0, 3.0, 800.0), (6.0, 6.0, 1200.0)):
        assert back.predict_guarded(*args) == m.predict_guarded(*args)
    doc = json.loads(path.read_text())
    del doc["support"]  # a module.json of the first version
    (tmp_path / "old.json").write_text(json.dumps(doc))
    assert AdaptationModule.load(tmp_path / "old.json").support is None
    doc["support"] = {**support.to_json(), "error_N": support.error_N[::-1].tolist()}
    (tmp_path / "bad.json").write_text(json.dumps(doc))
    with pytest.raises(ArtifactError, match=r"bad.json.*increasing"):
        AdaptationModule.load(tmp_path / "bad.json")
