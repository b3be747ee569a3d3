"""value_iteration.policy_set: policies.npz round trip and its errors."""

from __future__ import annotations

import numpy as np
import pytest

from adaptforce.errors import ArtifactError
from adaptforce.value_iteration.policy_set import PolicySet, load_policies


def test_policy_set_round_trip(paper_policies, tmp_path) -> None:
    path = paper_policies.save(tmp_path / "policies.npz")
    back = load_policies(path)
    for name in ("x_m", "kp_grid", "references_N", "kp", "cost_to_go", "iterations", "converged", "reachable",
                 "bellman_residual"):
        np.testing.assert_array_equal(getattr(back, name), getattr(paper_policies, name))
    assert back.zones == paper_policies.zones and back.models == paper_policies.models
    assert back.settings["grid"]["x_points"] == 1001 and back.settings["solver"]["discount"] == 1.0
    # The interpolating lookup returns the table at the nodes.
    np.testing.assert_allclose(back.lookup_kp("upper_arm", 15.0, back.x_m), back.kp[2, 2])


def test_policies_missing_arrays_is_a_clear_error(policies: PolicySet, tmp_path) -> None:
    path = policies.save(tmp_path / "policies.npz")
    with np.load(path) as npz:
        arrays = {k: npz[k] for k in npz.files if k != "reachable"}
    np.savez(tmp_path / "broken.npz", **arrays)
    with pytest.raises(ArtifactError, match=r"broken\.npz.*missing arrays: reachable"):
        load_policies(tmp_path / "broken.npz")
