"""One place that turns a scenario (+ a backend choice) into a robot.

``make_robot(scenario, zone, seed=..., backend="sim")`` returns the built-in simulator of
that zone. Hardware backends (``"ur"``, ``"franka"``) are registered here by their modules
and import their drivers lazily, so the core install never needs them.

Every robot it returns is a context manager whose exit (and ``close()``) stops it and releases
it: a UR's control script ends with ``servoStop``/``stopScript``, a Franka frees its single
client slot, the simulator only stops. Use it as ``with make_robot(...) as robot:``.
"""

from __future__ import annotations

from typing import Literal, Protocol

from ..config import ScenarioConfig, ZoneConfig
from ..errors import InputError
from .franka import FrankaBackend  # imports franky lazily, when it connects
from .protocol import Robot
from .sim import SimulatedArm
from .ur import connect_ur  # imports ur_rtde lazily, when it connects

BackendName = Literal["sim", "ur", "franka"]
BACKENDS: tuple[str, ...] = ("sim", "ur", "franka")


class ClosableRobot(Robot, Protocol):
    """A :class:`~adaptforce.robots.protocol.Robot` that is also a context manager."""

    def close(self) -> None:
        """Stop and release the robot (disconnect). Idempotent."""
        ...

    def __enter__(self) -> ClosableRobot: ...

    def __exit__(self, *exc: object) -> None: ...


def make_robot(
    scenario: ScenarioConfig,
    zone: str | ZoneConfig | None = None,
    *,
    seed: int = 0,
    backend: str = "sim",
    host: str | None = None,
) -> ClosableRobot:
    """Build the robot backend named ``backend`` for ``scenario`` (close it: ``with make_robot(...)``).

    Parameters
    ----------
    scenario : ScenarioConfig
        Robot, sensor and backend settings (the ``[backend]`` table for hardware).
    zone : str or ZoneConfig, optional
        The simulated zone (``"sim"`` only; a real arm presses whatever is under it).
    seed : int
        Simulator seed.
    backend : {"sim", "ur", "franka"}
    host : str, optional
        Robot controller address (hardware backends).
    """
    if backend == "sim":
        if zone is None:
            zone = scenario.zones[0]
        return SimulatedArm.from_scenario(scenario, zone, seed=seed)
    elif backend == "franka":
        return FrankaBackend.from_scenario(scenario, host)
    elif backend == "ur":
        return _make_ur(scenario, host)
    if backend in ("ur", "franka"):
        raise InputError(f"robot backend {backend!r} is not available in this build")
    raise InputError(f"unknown robot backend {backend!r} (choose from: {', '.join(BACKENDS)})")


def _make_ur(scenario: ScenarioConfig, host: str | None) -> ClosableRobot:
    """A UR arm over RTDE (``ur_rtde`` is imported when it connects)."""
    return connect_ur(scenario, host=host)
