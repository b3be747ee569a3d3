"""Shared by the value-iteration unit tests: the default scenario's zone models, a config builder."""

from __future__ import annotations

from adaptforce.config import from_mapping
from adaptforce.tissue import TissueModel, ZoneModel
from adaptforce.value_iteration.config import SolveConfig

# The default scenario's three modeled zones (true elastic responses).
VOLAR = TissueModel(1.0, -165.0, -1.0)
DORSAL = TissueModel(1.5, -220.0, -1.5)
UPPER = TissueModel(0.8, -175.0, -0.8)
ZONES = [ZoneModel("forearm_volar", VOLAR), ZoneModel("forearm_dorsal", DORSAL), ZoneModel("upper_arm", UPPER)]


def _config(**sections: dict) -> SolveConfig:
    return from_mapping(SolveConfig, sections, where="test config:")
