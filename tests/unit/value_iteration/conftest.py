"""Fixtures of the value-iteration unit tests."""

from __future__ import annotations

import pytest

from adaptforce.value_iteration.solver import solve_policies

from .helpers import ZONES, _config


@pytest.fixture(scope="module")
def paper_policies():
    return solve_policies(ZONES, _config(solver={"references_N": [5.0, 10.0, 15.0, 20.0]}))
