"""robots.fake_ur.controller: the fake UR controller's script protocol (no network)."""

from __future__ import annotations

import math

import pytest

from adaptforce.config import load_scenario
from adaptforce.robots.fake_ur.controller import DONE, READY

from ..helpers import EXAMPLE, _fake


def test_fake_runs_the_ready_done_handshake():
    ctl = _fake()
    ctl.run_script("def rtde_control():\n  pass\nend\n")
    assert ctl.program_running and ctl.out_int[0] == READY
    ctl.write_inputs({"input_int_register_0": 8})  # zeroFtSensor: a regular command
    ctl.tick()
    assert ctl.out_int[0] == DONE and ctl.summary.zero_count == 1
    ctl.tick()
    assert ctl.summary.zero_count == 1  # runs once until the client clears the command
    ctl.write_inputs({"input_int_register_0": 0})
    ctl.tick()
    assert ctl.out_int[0] == READY
    ctl.write_inputs({"input_int_register_0": 255})
    ctl.tick()
    assert not ctl.program_running and ctl.summary.script_stopped


def test_fake_servol_moves_the_tool_along_the_axis_only():
    ctl = _fake()
    ctl.run_script("def rtde_control():\nend\n")
    target = 0.002  # 2 mm down, still above the 5 mm surface: no contact
    pose = [0.4, -0.1, 0.3 - target, 0.0, math.pi, 0.0]
    regs = {f"input_double_register_{i}": v for i, v in enumerate(pose)}
    regs.update({"input_int_register_0": 24, "input_double_register_8": 0.01})
    ctl.write_inputs(regs)
    for _ in range(250):  # 0.5 s; the scenario's lag is 20 ms, so the residual is ~e^-24
        ctl.tick()
    assert ctl.out_int[0] == READY  # real-time commands keep the script ready
    assert ctl.tcp_pose() == pytest.approx(pose, abs=1e-6)
    assert ctl.summary.max_off_axis_m == 0.0 and ctl.summary.commands["servoL"] == 1


def test_fake_force_is_the_external_force_on_the_tool():
    ctl = _fake(seed=3)
    ctl.run_script("def rtde_control():\nend\n")
    depth = 0.004
    pose = [0.4, -0.1, 0.3 - 0.005 - depth, 0.0, math.pi, 0.0]  # surface 5 mm below the start
    regs = {f"input_double_register_{i}": v for i, v in enumerate(pose)}
    regs.update({"input_int_register_0": 24, "input_double_register_8": 0.01})
    ctl.write_inputs(regs)
    for _ in range(2000):  # 4 s: Fung relaxation (τ = 0.5 s) settles to g∞·f_e
        ctl.tick()
    out = ctl.outputs()
    fz = out["actual_TCP_force"][2]
    zone = load_scenario(EXAMPLE).zones[0]
    fm = zone.force_model
    x = ctl.arm.ground_truth().depth_m  # the surface moves a little
    expected = zone.g_inf * (fm.a * math.exp(-fm.b * x) + fm.c) + load_scenario(EXAMPLE).sensor.bias_N
    # Probe axis = -z and the tissue pushes back up: F_z = +force. 0.5 N = 5σ of the noise,
    # plus the residual relaxation e^-8 of the relaxing part.
    assert fz == pytest.approx(expected, abs=0.5)
    assert out["actual_TCP_force"][:2] == [pytest.approx(0.0, abs=1e-12)] * 2
