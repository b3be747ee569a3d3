"""The demo's solve grid: widened so that every fitted zone reaches the largest reference."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from adaptforce.demo import _widened_grid
from adaptforce.tissue import TissueModel
from adaptforce.value_iteration import SolveConfig


@pytest.mark.parametrize("unreachable_first", [True, False])
def test_widening_ignores_a_zone_that_never_reaches_the_reference(unreachable_first: bool) -> None:
    soft = SimpleNamespace(model=TissueModel(1.0, -100.0, -1.0))  # 24 N at ln(25)/100 ≈ 32 mm
    never = SimpleNamespace(model=TissueModel(-1.0, 100.0, 5.0))  # saturates at 5 N: NaN depth
    zones = [never, soft] if unreachable_first else [soft, never]
    cfg = _widened_grid(zones, SolveConfig())
    need = float(soft.model.depth_at_force(24.0))
    # 5 % beyond the deepest equilibrium, rounded up to a whole node at the paper's 20 µm spacing.
    assert need * 1.05 <= cfg.grid.x_max_m < need * 1.05 + 20e-6 + 1e-12
    assert cfg.grid.x_max_m / (cfg.grid.x_points - 1) == pytest.approx(20e-6, rel=1e-9)
