"""adaptation.dataset: value-iteration policy points as training rows."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from adaptforce.adaptation.dataset import build_dataset
from adaptforce.adaptation.features import FEATURES
from adaptforce.errors import InputError
from adaptforce.value_iteration.policy_set import PolicySet


def test_dataset_features_are_reference_force_and_stiffness(policies: PolicySet) -> None:
    ds = build_dataset(policies)
    assert [f[0] for f in FEATURES] == ["reference_N", "force_N", "stiffness_N_m"]
    assert ds.features.shape == (len(ds), 3)
    for z, m in enumerate(policies.models):
        rows = ds.zone_index == z
        f = ds.features[rows]
        np.testing.assert_allclose(f[:, 0], policies.references_N[ds.reference_index[rows]], rtol=0, atol=0)
        np.testing.assert_allclose(f[:, 1], m.a * np.exp(-m.b * ds.x_m[rows]) + m.c, rtol=1e-12)
        # Closed form of the model's slope: df/dx = −b·(f − c).
        np.testing.assert_allclose(f[:, 2], -m.b * (f[:, 1] - m.c), rtol=1e-12)
        np.testing.assert_array_equal(ds.kp[rows & (ds.reference_index == 2)], policies.kp[z, 2])


def test_dataset_skips_unreachable_and_unconverged(policies: PolicySet) -> None:
    converged = policies.converged.copy()
    converged[1, 3] = False
    reachable = policies.reachable.copy()
    reachable[0, 0] = False
    stop = policies.stop_reason.astype("U32")
    stop[1, 3] = "max-iterations"
    ps = dataclasses.replace(policies, converged=converged, reachable=reachable, stop_reason=stop)
    ds = build_dataset(ps)
    n_x = len(ps.x_m)
    usable = int(np.sum(ps.converged & ps.reachable))
    assert len(ds) == usable * n_x
    assert not np.any((ds.zone_index == 1) & (ds.reference_index == 3))
    assert not np.any((ds.zone_index == 0) & (ds.reference_index == 0))
    reasons = {(s.zone, s.reference_N): s.reason for s in ds.skipped}
    assert "max-iterations" in reasons[("forearm_dorsal", float(ps.references_N[3]))]
    assert "unreachable" in reasons[("forearm_volar", float(ps.references_N[0]))]


def test_dataset_with_nothing_usable_is_an_input_error(policies: PolicySet) -> None:
    ps = dataclasses.replace(policies, converged=np.zeros_like(policies.converged))
    with pytest.raises(InputError, match="no usable policies"):
        build_dataset(ps)
