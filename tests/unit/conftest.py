"""Fixtures shared by the unit tests of several packages: synthetic value-iteration policies
(adaptation, value_iteration) and a synthetic training set with its support (adaptation, control).
They are built in ``adaptation/helpers.py``.
"""

from __future__ import annotations

import pytest

from adaptforce.adaptation.dataset import Dataset
from adaptforce.adaptation.support import TrainingSupport
from adaptforce.value_iteration.policy_set import PolicySet

from .adaptation.helpers import deadbeat_policies, synthetic_dataset


@pytest.fixture(scope="module")
def policies() -> PolicySet:
    return deadbeat_policies()


@pytest.fixture(scope="module")
def dataset() -> Dataset:
    return synthetic_dataset()


@pytest.fixture(scope="module")
def support(dataset: Dataset) -> TrainingSupport:
    return TrainingSupport.from_dataset(dataset)
