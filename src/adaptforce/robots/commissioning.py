"""Commissioning a real arm: connect, read its state, listen at rest, run the protocol checker.

:func:`commission_robot` is what ``adaptforce check-robot`` runs. With ``allow_motion=False``
nothing moves (the checker then only reads and commands zero velocity); with
``allow_motion=True`` the checker makes its tiny motions. The robot is stopped and
disconnected at the end, whatever happens.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..config import ScenarioConfig
from ..errors import RobotError
from ..progress import ProgressFn, no_progress
from .checker import check_robot
from .factory import make_robot
from .protocol import Observation


@dataclass
class CommissionResult:
    """What commissioning found.

    Attributes
    ----------
    backend, host : str
    state : dict
        The backend's own description (controller identity, start pose, tool axis, force
        convention), when it offers one.
    first : Observation
        The first reading.
    force_mean_N, force_std_N, force_min_N, force_max_N : float
        Force while listening over ``samples`` periods (after taring when ``zero`` was asked).
        Press the probe by hand while it listens to check the force sign: the maximum must
        go up.
    period_mean_s, period_max_s : float
        Measured period between readings at rest.
    check : object or None
        The protocol checker's report (None when it did not run).
    passed : bool
        The checker passed (False when it did not run).
    error : str or None
        Why commissioning stopped early.
    """

    backend: str
    host: str
    state: dict[str, Any] = field(default_factory=dict)
    first: Observation | None = None
    force_mean_N: float = math.nan
    force_std_N: float = math.nan
    force_min_N: float = math.nan
    force_max_N: float = math.nan
    period_mean_s: float = math.nan
    period_max_s: float = math.nan
    check: Any = None
    passed: bool = False
    error: str | None = None


def commission_robot(
    scenario: ScenarioConfig,
    backend: str,
    host: str | None,
    *,
    allow_motion: bool = False,
    zero: bool = True,
    samples: int = 100,
    progress: ProgressFn | None = None,
) -> CommissionResult:
    """Connect to ``backend`` at ``host``, read its state, listen at rest, run the checker.

    Parameters
    ----------
    scenario : ScenarioConfig
        Its ``[backend]`` table configures the arm; ``[robot] period_s`` is the period.
    backend : {"ur", "franka"}
    host : str or None
        Controller address (overrides the scenario's ``[backend] host``).
    allow_motion : bool
        Let the protocol checker move the probe a little (out of contact!).
    zero : bool
        Tare the force sensor before listening (the probe must be out of contact).
    samples : int
        Periods to listen (the probe stands still; nothing moves).

    Raises
    ------
    InputError
        On a bad backend name or configuration.
    """
    report = progress or no_progress
    result = CommissionResult(backend=backend, host=host or str(scenario.backend.get("host", "")))
    report(0, 3, f"connecting to {backend} at {result.host}")
    try:
        robot = make_robot(scenario, backend=backend, host=host)
    except RobotError as exc:
        result.error = str(exc)
        return result
    try:
        describe = getattr(robot, "describe", None)
        if callable(describe):
            d = describe()
            result.state = dataclasses.asdict(d) if dataclasses.is_dataclass(d) else dict(d)
        result.first = robot.read()
        report(1, 3, "listening at rest")
        if zero:
            robot.zero_force()
        forces, times = [], []
        for _ in range(samples):
            obs = robot.read()
            forces.append(obs.force_N)
            times.append(obs.time_s)
            robot.command_velocity(0.0)
            robot.wait()
        f = np.asarray(forces, dtype=float)
        dt = np.diff(np.asarray(times, dtype=float))
        result.force_mean_N = float(np.mean(f))
        result.force_std_N = float(np.std(f))
        result.force_min_N, result.force_max_N = float(np.min(f)), float(np.max(f))
        if dt.size:
            result.period_mean_s, result.period_max_s = float(np.mean(dt)), float(np.max(dt))
        report(2, 3, "protocol checker" + (" (with motion)" if allow_motion else " (no motion)"))
        result.check = check_robot(robot, allow_motion=allow_motion)
        result.passed = bool(result.check.ok)
        report(3, 3, "done")
    except RobotError as exc:
        result.error = str(exc)
    finally:
        try:
            robot.stop()
        except RobotError:
            pass
        close = getattr(robot, "close", None)
        if callable(close):
            close()
    return result
