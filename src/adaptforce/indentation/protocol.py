"""One indentation press on any robot backend (steps 1–3 of the protocol, then its contact point).

The protocol and its safety rules are described in the :mod:`adaptforce.indentation` docstring.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..config import IndentationConfig
from ..errors import InputError, RobotError
from ..robots.protocol import Robot
from .contact import ContactEstimate, locate_contact

__all__ = ["IndentationTrial", "check_speeds", "indent_once"]


@dataclass(frozen=True)
class IndentationTrial:
    """One press, as written to the CSV.

    Attributes
    ----------
    trial : int
        Trial number within its zone (0-based).
    seed : int
        Seed handed to the robot factory (simulator: noise and surface phase).
    depth_m : array (n,)
        Depth below the contact point [m], in time order (≥ 0).
    force_N : array (n,)
        Measured force [N] at those depths.
    contact : ContactEstimate
    threshold_N : float
        Contact-detection threshold used [N].
    noise_std_N : float
        Sensor noise measured at rest after taring [N].
    reached_limit : bool
        Whether the force limit was reached (False: stopped at ``max_depth_m``).
    """

    trial: int
    seed: int
    depth_m: NDArray[np.float64]
    force_N: NDArray[np.float64]
    contact: ContactEstimate
    threshold_N: float
    noise_std_N: float
    reached_limit: bool

    @property
    def max_depth_m(self) -> float:
        return float(self.depth_m.max()) if self.depth_m.size else 0.0

    @property
    def max_force_N(self) -> float:
        return float(self.force_N.max()) if self.force_N.size else 0.0


def _periods(duration_s: float, period_s: float) -> int:
    return max(1, math.ceil(duration_s / period_s - 1e-9))


def _read_finite(robot: Robot, what: str) -> tuple[float, float]:
    obs = robot.read()
    if not (math.isfinite(obs.force_N) and math.isfinite(obs.position_m)):
        # Never "assume zero": a failed sensor ends the trial (and the caller retracts).
        raise RobotError(f"non-finite reading during {what} (position {obs.position_m!r}, force {obs.force_N!r})")
    return obs.position_m, obs.force_N


def _retract(robot: Robot, target_m: float, speed_m_s: float) -> None:
    """Move up to ``target_m`` (or at most its time budget), then stop."""
    try:
        pos = robot.read().position_m
        budget = _periods(2.0 * max(pos - target_m, 0.0) / speed_m_s + 1.0, robot.period_s)
        for _ in range(budget):
            if not (robot.read().position_m > target_m):
                break
            robot.command_velocity(-speed_m_s)
            robot.wait()
    finally:
        robot.stop()


def check_speeds(config: IndentationConfig, max_speed_m_s: float, *, f_max_N: float | None = None) -> None:
    """Refuse protocol speeds that the robot would clamp (the press would not be steady), and
    a force limit at or above the safety limit ``f_max_N`` (when given).

    Raises
    ------
    InputError
        Naming the ``[indentation]`` key and the limit it breaks.
    """
    if f_max_N is not None and config.force_limit_N >= f_max_N:
        raise InputError(
            f"[indentation] force_limit_N = {config.force_limit_N:g} must be below the safety limit "
            f"[safety] f_max_N = {f_max_N:g}"
        )
    for key in ("approach_speed_m_s", "press_speed_m_s", "retract_speed_m_s"):
        if getattr(config, key) > max_speed_m_s * (1 + 1e-9):
            raise InputError(
                f"[indentation] {key} = {getattr(config, key):g} exceeds the robot's speed limit "
                f"max_speed_m_s = {max_speed_m_s:g}"
            )


def indent_once(robot: Robot, config: IndentationConfig | None = None, *, trial: int = 0,
                seed: int = 0) -> IndentationTrial:
    """One indentation press on ``robot`` (the protocol in the :mod:`adaptforce.indentation` docstring).

    The robot must stand still above the tissue, out of contact. It is back at its starting
    position and stopped when this returns, and also when it raises.

    Raises
    ------
    InputError
        A configured speed exceeds the robot's speed limit.
    RobotError
        No contact within ``max_travel_m``, or a non-finite reading.
    """
    cfg = config or IndentationConfig()
    T = robot.period_s
    check_speeds(cfg, robot.max_speed_m_s)
    positions: list[float] = []
    forces: list[float] = []
    start_m = robot.read().position_m
    try:
        # 1. Stand still, tare out of contact, measure the noise at rest.
        robot.command_velocity(0.0)
        for _ in range(_periods(cfg.settle_s, T)):
            robot.wait()
        robot.zero_force()
        rest = []
        for _ in range(cfg.noise_periods):
            robot.wait()
            rest.append(_read_finite(robot, "taring")[1])
        noise = float(np.std(rest))
        threshold = max(cfg.contact_threshold_N, cfg.contact_threshold_sigmas * noise)
        if threshold >= cfg.force_limit_N:
            raise RobotError(
                f"sensor noise {noise:.3g} N at rest puts the contact threshold ({threshold:.3g} N) at or "
                f"above the force limit ({cfg.force_limit_N:g} N)"
            )
        start_m = robot.read().position_m

        # 2. Approach until `contact_confirm_periods` readings in a row exceed the threshold.
        # Both moves are bounded in time too (twice their nominal duration, + 1 s): a position
        # reading that stops advancing must not let the probe travel on unchecked.
        budget = _periods(2.0 * cfg.max_travel_m / cfg.approach_speed_m_s + 1.0, T)
        above = 0
        contact_index = -1
        while True:
            budget -= 1
            if budget < 0:
                raise RobotError("the approach took twice as long as max_travel_m at approach_speed_m_s allows "
                                 "(is the position reading stale?)")
            p, f = _read_finite(robot, "the approach")
            positions.append(p)
            forces.append(f)
            above = above + 1 if f > threshold else 0
            if above >= cfg.contact_confirm_periods:
                contact_index = len(positions) - 1
                break
            if p - start_m > cfg.max_travel_m:
                raise RobotError(
                    f"no contact within {cfg.max_travel_m * 1e3:g} mm of travel (threshold {threshold:.3g} N)"
                )
            robot.command_velocity(cfg.approach_speed_m_s)
            robot.wait()

        # 3. Press at a steady speed until the force limit (or the depth limit).
        p_threshold = positions[contact_index]
        reached = False
        budget = _periods(2.0 * cfg.max_depth_m / cfg.press_speed_m_s + 1.0, T)
        while True:
            budget -= 1
            if budget < 0:
                raise RobotError("the press took twice as long as max_depth_m at press_speed_m_s allows "
                                 "(is the position reading stale?)")
            robot.command_velocity(cfg.press_speed_m_s)
            robot.wait()
            p, f = _read_finite(robot, "the press")
            positions.append(p)
            forces.append(f)
            if f >= cfg.force_limit_N:
                reached = True
                break
            if p - p_threshold > cfg.max_depth_m:
                break
        robot.stop()
    finally:
        # Also on errors and Ctrl-C: never leave the probe pressing on a person.
        _retract(robot, start_m, cfg.retract_speed_m_s)

    pos = np.asarray(positions)
    frc = np.asarray(forces)
    # A noisier sensor needs more of the curve to see the onset: at least 4 thresholds.
    fit_max = min(max(cfg.onset_fit_max_N, 4.0 * threshold), cfg.force_limit_N)
    contact = locate_contact(pos, frc, contact_index, fit_max_N=fit_max)
    keep = pos >= contact.position_m
    return IndentationTrial(
        trial=trial,
        seed=seed,
        depth_m=pos[keep] - contact.position_m,
        force_N=frc[keep],
        contact=contact,
        threshold_N=threshold,
        noise_std_N=noise,
        reached_limit=reached,
    )
