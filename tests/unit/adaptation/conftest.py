"""Fixtures of the adaptation tests: a trained module (JAX; skipped without it).

The synthetic policies and data set (``policies``, ``dataset``, ``support``) are in
``tests/unit/conftest.py``: the tests of the value-iteration and control packages use them too.
"""

from __future__ import annotations

import pytest

from adaptforce.adaptation.training import train_module
from adaptforce.value_iteration.policy_set import PolicySet

from .helpers import QUICK


@pytest.fixture(scope="module")
def trained(policies: PolicySet):
    # Training needs JAX: the tests that use a trained module skip without it (the others in
    # their files, NumPy serving, do not).
    pytest.importorskip("jax")
    pytest.importorskip("optax")
    return train_module(policies, QUICK)
