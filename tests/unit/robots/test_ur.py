"""robots.ur without a network: URConfig (the scenario's [backend] table for a UR arm) and the
backend's logic over a stub ur_rtde driver.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from adaptforce.config import load_scenario
from adaptforce.errors import InputError, RobotError
from adaptforce.robots import ur
from adaptforce.robots.protocol import Robot
from adaptforce.robots.ur import URBackend, URConfig

from .helpers import EXAMPLE

# -- configuration --------------------------------------------------------------------------------


def test_example_scenario_configures_the_backend():
    cfg = URConfig.from_scenario(load_scenario(EXAMPLE))
    assert cfg.motion == "servoL" and cfg.force_source == "tcp" and cfg.force_sign == -1.0
    assert cfg.tool_axis_base == (0.0, 0.0, -1.0)
    assert cfg.watchdog_Hz == 0.0 and replace(cfg, motion="speedL").watchdog_Hz == 10.0


@pytest.mark.parametrize(("key", "value"), [
    ("servo_lookahead_s", 0.02), ("servo_lookahead_s", 0.25), ("servo_gain", 99.0), ("servo_gain", 2001.0),
    ("max_speed_m_s", 0.0), ("rtde_frequency_Hz", 600.0),
])
def test_out_of_range_settings_name_their_key(key, value):
    with pytest.raises(InputError, match=key):
        URConfig.from_table({key: value})


def test_documented_servo_ranges_are_accepted():
    for lookahead in (0.03, 0.2):
        for gain in (100.0, 2000.0):
            cfg = URConfig.from_table({"servo_lookahead_s": lookahead, "servo_gain": gain})
            assert (cfg.servo_lookahead_s, cfg.servo_gain) == (lookahead, gain)


def test_bad_tables_are_input_errors():
    with pytest.raises(InputError, match="force_sign"):
        URConfig.from_table({"force_sign": 0.5})
    with pytest.raises(InputError, match="tool_axis_base"):
        URConfig.from_table({"tool_axis_base": [0.0, 0.0, 0.0]})
    with pytest.raises(InputError, match="unknown key 'lookahead'"):
        URConfig.from_table({"lookahead": 0.1})
    with pytest.raises(InputError, match="not for a UR arm"):
        URConfig.from_table({"robot": "franka", "host": "x"})
    with pytest.raises(InputError, match="force_source"):
        URConfig.from_table({"force_source": "wrist"})


def test_backend_subtable_and_shared_table():
    assert URConfig.from_table({"ur": {"servo_gain": 500.0}, "franka": {"x": 1}}).servo_gain == 500.0
    assert URConfig.from_table({"robot": "ur", "servo_gain": 400.0}).servo_gain == 400.0


# -- the backend over a stub driver ---------------------------------------------------------------


class _StubReceive:
    def __init__(self, host: str, freq: float) -> None:
        self.pose = [0.4, -0.1, 0.3, 0.0, math.pi, 0.0]
        self.force = [0.0] * 6
        self.t = 0.0
        self.connected = True
        self.pstop = False

    def getTimestamp(self):
        self.t += 0.002
        return self.t

    def getActualTCPPose(self):
        return list(self.pose)

    def getActualTCPForce(self):
        return list(self.force)

    def isConnected(self):
        return self.connected

    def isProtectiveStopped(self):
        return self.pstop

    def isEmergencyStopped(self):
        return False

    def disconnect(self):
        self.connected = False


class _StubControl:
    def __init__(self, host: str, freq: float) -> None:
        self.calls: list[tuple] = []
        self.running = True
        self.refuse = False
        self.freq = freq

    def __getattr__(self, name):
        def call(*args):
            self.calls.append((name, *args))
            if name == "stopScript":
                self.running = False
            return not self.refuse
        return call

    def isConnected(self):
        return True

    def isProgramRunning(self):
        return self.running

    def initPeriod(self):
        import datetime

        return datetime.timedelta(seconds=time.monotonic())

    def waitPeriod(self, t):
        pass

    def disconnect(self):
        pass


@pytest.fixture
def stub(monkeypatch):
    made: dict[str, object] = {}

    def control(host, freq):
        made["c"] = _StubControl(host, freq)
        return made["c"]

    def receive(host, freq):
        made["r"] = _StubReceive(host, freq)
        return made["r"]

    monkeypatch.setattr(ur, "_import_rtde", lambda: (SimpleNamespace(RTDEControlInterface=control),
                                                     SimpleNamespace(RTDEReceiveInterface=receive)))
    monkeypatch.setattr(ur, "dashboard_query",
                        lambda host, cmds, **kw: {"PolyscopeVersion": "URSoftware 5.11.1.108318 (Mar 22 2021)"})
    return made


def test_backend_is_a_robot_and_projects_the_force(stub):
    robot = URBackend(URConfig(host="h"), period_s=0.01)
    assert isinstance(robot, Robot)
    # PolyScope 5 = e-Series: the full 500 Hz, and waitPeriod's deadline is offset by
    # T - 1/500 so that it paces our 10 ms period.
    assert stub["c"].freq == 500.0
    assert robot._wait_offset.total_seconds() == pytest.approx(0.008)
    stub["r"].force = [1.0, 2.0, 7.5, 0.1, 0.2, 0.3]  # the tissue pushes up (+z): 7.5 N
    assert robot.read().force_N == pytest.approx(7.5)
    stub["r"].pose = [0.4, -0.1, 0.297, 0.0, math.pi, 0.0]
    assert robot.read().position_m == pytest.approx(0.003)
    robot.close()


def test_tool_axis_from_the_tcp_z_axis(stub):
    robot = URBackend(URConfig(host="h", tool_axis_from_tcp=True), period_s=0.01)
    # The start pose's rotation (0, π, 0) points the TCP z axis down the base z axis.
    np.testing.assert_allclose(robot.tool_axis_base, [0.0, 0.0, -1.0], atol=1e-12)
    robot.close()


def test_commands_are_clamped_and_non_finite_refused(stub):
    cfg = URConfig(host="h", max_speed_m_s=0.02, max_travel_m=0.001)
    robot = URBackend(cfg, period_s=0.01)
    with pytest.raises(ValueError):
        robot.command_velocity(math.nan)
    for _ in range(20):
        robot.command_velocity(1.0)  # 50x the limit
    servo = [c for c in stub["c"].calls if c[0] == "servoL"]
    z = [c[1][2] for c in servo]
    # First step: the speed limit (0.02 m/s · 0.01 s = 0.2 mm); then the 1 mm travel window.
    assert 0.3 - z[0] == pytest.approx(0.0002)
    assert 0.3 - min(z) == pytest.approx(0.001)
    args = servo[0]
    assert args[1][3:] == [0.0, math.pi, 0.0]  # orientation held at the start pose
    assert args[4:] == (0.01, cfg.servo_lookahead_s, cfg.servo_gain)
    robot.close()


def test_servo_target_never_leads_an_obstructed_arm(stub):
    cfg = URConfig(host="h", max_lead_m=0.003)
    robot = URBackend(cfg, period_s=0.01)
    for _ in range(100):  # 100 periods at 50 mm/s would be 50 mm; the arm does not move
        robot.command_velocity(0.05)
    z = [c[1][2] for c in stub["c"].calls if c[0] == "servoL"]
    assert 0.3 - min(z) == pytest.approx(0.003)
    robot.close()


def test_refused_command_under_protective_stop_is_a_robot_error(stub):
    robot = URBackend(URConfig(host="h"), period_s=0.01)
    stub["c"].refuse = True
    stub["r"].pstop = True
    with pytest.raises(RobotError, match="protective stop"):
        robot.command_velocity(0.001)
    with pytest.raises(RobotError, match="protective stop"):
        robot.read()  # the backend stays failed
    robot.stop()  # idempotent, no exception
    robot.close()


def test_close_stops_the_motion_then_the_script(stub):
    robot = URBackend(URConfig(host="h"), period_s=0.01)
    robot.command_velocity(0.001)
    robot.close()
    names = [c[0] for c in stub["c"].calls]
    assert names[-2:] == ["servoStop", "stopScript"]
    with pytest.raises(RobotError, match="closed"):
        robot.command_velocity(0.0)
    robot.close()  # idempotent


def test_missing_host_is_an_input_error(stub):
    with pytest.raises(InputError, match="--host"):
        URBackend(URConfig(), period_s=0.01)
