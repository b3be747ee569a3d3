"""The robot protocol checker: a conforming robot passes, each kind of violation is caught."""

from __future__ import annotations

import math

import pytest

from adaptforce.config import load_scenario
from adaptforce.errors import ProtocolViolation
from adaptforce.robots.checker import CheckReport, Status, check_robot
from adaptforce.robots.protocol import Observation
from adaptforce.robots.sim import SimulatedArm


class GoodArm:
    """A minimal conforming velocity-controlled arm, out of contact (a sensor bias to tare)."""

    period_s = 0.01
    max_speed_m_s = 0.05

    def __init__(self) -> None:
        self.t = 0.0
        self.p = 0.0
        self.v = 0.0
        self.tare = 0.0
        self.bias = 3.0
        self.commands: list[float] = []
        self.stops = 0

    def read(self) -> Observation:
        return Observation(self.t, self.p, self.bias - self.tare)

    def command_velocity(self, velocity_m_s: float) -> None:
        if not math.isfinite(velocity_m_s):
            raise ValueError("velocity must be finite")
        self.commands.append(velocity_m_s)
        self.v = min(max(velocity_m_s, -self.max_speed_m_s), self.max_speed_m_s)

    def wait(self) -> None:
        self.p += self.v * self.period_s
        self.t += self.period_s

    def zero_force(self) -> None:
        self.tare = self.bias

    def stop(self) -> None:
        self.stops += 1
        self.v = 0.0


class AcceptsNaN(GoodArm):
    def command_velocity(self, velocity_m_s: float) -> None:
        self.v = velocity_m_s if math.isfinite(velocity_m_s) else 0.0


class WrongException(GoodArm):
    def command_velocity(self, velocity_m_s: float) -> None:
        if math.isnan(velocity_m_s):
            raise TypeError("nan")
        super().command_velocity(velocity_m_s)


class NoClamp(GoodArm):
    def command_velocity(self, velocity_m_s: float) -> None:
        super().command_velocity(velocity_m_s)
        self.v = velocity_m_s


class FrozenClock(GoodArm):
    def wait(self) -> None:
        self.p += self.v * self.period_s


class SlowClock(GoodArm):
    def wait(self) -> None:
        super().wait()
        self.t += self.period_s  # every wait takes two periods


class Drifts(GoodArm):
    def wait(self) -> None:
        super().wait()
        self.p += 1e-5  # 1 mm/s creep with a zero command


class StopDoesNotStop(GoodArm):
    def stop(self) -> None:
        self.stops += 1


class Inverted(GoodArm):
    def wait(self) -> None:
        self.p -= self.v * self.period_s
        self.t += self.period_s


class NoTare(GoodArm):
    def zero_force(self) -> None:
        pass


class NaNForce(GoodArm):
    def read(self) -> Observation:
        return Observation(self.t, self.p, math.nan)


class ZeroPeriod(GoodArm):
    period_s = 0.0


class NoStop(GoodArm):
    stop = None  # type: ignore[assignment]


class TupleReader(GoodArm):
    def read(self) -> Observation:
        return (self.t, self.p, 0.0)  # type: ignore[return-value]


def failed(report: CheckReport) -> set[str]:
    return {r.name for r in report.failures}


def test_a_conforming_arm_passes_and_is_stopped() -> None:
    arm = GoodArm()
    report = check_robot(arm, allow_motion=True)
    assert report.ok, report.summary()
    assert all(r.status is Status.PASS for r in report.results if r.required)
    assert report.status_of("ground_truth") is Status.SKIP  # optional: a real arm has none
    assert arm.stops >= 1 and arm.v == 0.0
    assert abs(arm.p) < 0.01 * 0.05 + 1e-12  # back at the start within one slow step
    assert "OK" in report.summary()


def test_without_allow_motion_nothing_moves() -> None:
    arm = GoodArm()
    report = check_robot(arm)
    assert report.ok
    assert set(arm.commands) == {0.0}
    assert arm.p == 0.0
    for name in ("moves_in_commanded_direction", "speed_clamped", "stop_while_moving"):
        assert report.status_of(name) is Status.SKIP


def test_the_simulator_passes_with_motion() -> None:
    scenario = load_scenario()
    arm = SimulatedArm.from_scenario(scenario, "upper_arm", seed=0)
    report = check_robot(arm, allow_motion=True, raise_on_failure=True)
    assert report.status_of("ground_truth") is Status.PASS
    assert abs(arm.read().position_m) < 2e-4


@pytest.mark.parametrize(
    ("robot", "expected"),
    [
        (AcceptsNaN(), {"rejects_non_finite"}),
        (WrongException(), {"rejects_non_finite"}),
        (NoClamp(), {"speed_clamped"}),
        (FrozenClock(), {"time_and_period"}),
        (SlowClock(), {"time_and_period"}),
        (Drifts(), {"still_at_zero_velocity", "stop_idempotent", "stop_while_moving", "rejects_non_finite"}),
        (StopDoesNotStop(), {"stop_while_moving"}),
        (Inverted(), {"moves_in_commanded_direction"}),
        (NoTare(), {"zero_force"}),
        (NaNForce(), {"force_finite", "zero_force"}),
        (ZeroPeriod(), {"period_s"}),
        (NoStop(), {"methods"}),
        (TupleReader(), {"read"}),
    ],
    ids=lambda v: type(v).__name__ if not isinstance(v, set) else "",
)
def test_each_violation_is_caught(robot: GoodArm, expected: set[str]) -> None:
    report = check_robot(robot, allow_motion=True)
    assert not report.ok
    assert expected <= failed(report), report.summary()
    with pytest.raises(ProtocolViolation, match=sorted(expected)[0]):
        check_robot(type(robot)(), allow_motion=True, raise_on_failure=True)


def test_a_fatal_failure_skips_the_rest_and_still_stops() -> None:
    arm = AcceptsNaN()
    report = check_robot(arm, allow_motion=True)
    names = [r.name for r in report.results]
    after = names[names.index("rejects_non_finite") + 1:]
    assert after and all(report.status_of(n) is Status.SKIP for n in after)
    assert arm.stops >= 1


def test_a_crashing_check_is_reported_not_raised() -> None:
    class Explodes(GoodArm):
        def zero_force(self) -> None:
            raise RuntimeError("sensor offline")

    report = check_robot(Explodes())
    result = next(r for r in report.results if r.name == "zero_force")
    assert result.status is Status.FAIL and "RuntimeError: sensor offline" in result.message
