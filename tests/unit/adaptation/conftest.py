"""Fixtures of the adaptation tests: a trained module (JAX; its tests FAIL without it, never skip).

The synthetic policies and data set (``policies``, ``dataset``, ``support``) are in
``tests/unit/conftest.py``: the tests of the value-iteration and control packages use them too.
"""

from __future__ import annotations

import importlib.util

import pytest

from adaptforce.adaptation.training import train_module
from adaptforce.value_iteration.policy_set import PolicySet

from .helpers import QUICK


def require_train_extra() -> None:
    """Fail (never skip) when JAX or optax is missing: the test suite needs the 'train' extra."""
    missing = [m for m in ("jax", "optax") if importlib.util.find_spec(m) is None]
    if missing:
        pytest.fail(f"{' and '.join(missing)} not installed: pip install 'adaptforce[train]' "
                    "(or '.[test]' for every test dependency)", pytrace=False)


@pytest.fixture(scope="module")
def trained(policies: PolicySet):
    # Only the tests that use a trained module need JAX; the others in their files (NumPy
    # serving) run without it.
    require_train_extra()
    return train_module(policies, QUICK)
