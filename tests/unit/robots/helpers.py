"""Shared by the robots unit tests: the UR example scenario and a fake UR controller on it."""

from __future__ import annotations

from pathlib import Path

from adaptforce.config import load_scenario
from adaptforce.robots.fake_ur.controller import FakeController, FakeURConfig

EXAMPLE = Path(__file__).parents[3] / "examples" / "ur_scenario.toml"


def _fake(**kw) -> FakeController:
    sc = load_scenario(EXAMPLE)
    return FakeController(sc, sc.zones[0], FakeURConfig(**kw))
