"""value_iteration.reachability: an unreachable reference is flagged, with the fix."""

from __future__ import annotations

import numpy as np
import pytest

from adaptforce.tissue import TissueModel, ZoneModel
from adaptforce.value_iteration.reachability import UnreachableReferenceWarning, reference_reachable
from adaptforce.value_iteration.solver import solve_policies

from .helpers import _config


def test_unreachable_reference_is_flagged_with_the_fix() -> None:
    soft = ZoneModel("soft", TissueModel(1.0, -100.0, -1.0))  # f(0.02 m) = e² − 1 ≈ 6.4 N
    cfg = _config(grid={"x_points": 101, "kp_points": 100}, solver={"references_N": [5.0, 10.0]})
    with pytest.warns(UnreachableReferenceWarning) as caught:
        ps = solve_policies([soft], cfg)
    np.testing.assert_array_equal(ps.reachable, [[True, False]])
    message = str(caught[0].message)
    needed = float(soft.model.depth_at_force(10.0))  # 0.0240 m
    assert "'soft'" in message and "10 N" in message and "x_max_m >= 0.027" in message
    assert needed < 0.027 <= 1.15 * needed
    # The unreachable policy presses towards the grid end everywhere but at the end node.
    assert np.all(ps.kp[0, 1, :-1] > 0)
    assert ps.unreachable_messages() == [message]
    assert reference_reachable(soft.model, [5.0, 6.5], 0.0, 0.02).tolist() == [True, False]
