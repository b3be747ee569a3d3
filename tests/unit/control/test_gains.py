"""control.gains: ModuleGain serves a module through its guard unless told not to."""

from __future__ import annotations

import dataclasses

from adaptforce.adaptation.dataset import Dataset
from adaptforce.adaptation.support import TrainingSupport
from adaptforce.control.gains import ModuleGain

from ..adaptation.helpers import linear_in_stiffness_module


def test_module_gain_uses_the_guard_unless_told_not_to(dataset: Dataset, support: TrainingSupport) -> None:
    m = linear_in_stiffness_module(dataset, support)
    args = (20.0, 17.0, 9000.0)
    assert ModuleGain(m).kp(*args) == m.predict_guarded(*args) > 0.0
    assert ModuleGain(m, guarded=False).kp(*args) == m.predict(*args) == 0.0

    class Bare:  # any object with predict() still works, unguarded
        def predict(self, r: float, f: float, s: float) -> float:
            return 0.01

    g = ModuleGain(Bare())
    assert not g.guarded and g.kp(*args) == 0.01
    assert dataclasses.replace(m, support=None).support is None
