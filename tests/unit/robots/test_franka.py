"""FrankaConfig: the scenario's [backend] table for a Franka arm (no franky needed)."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from adaptforce.config import load_scenario
from adaptforce.errors import InputError
from adaptforce.robots.franka import FrankaConfig

EXAMPLES = Path(__file__).resolve().parents[3] / "examples"


def scenario_with_backend(tmp_path: Path, backend: str, extra: str = "") -> object:
    path = tmp_path / "s.toml"
    path.write_text(textwrap.dedent(f"""
        [robot]
        period_s = 0.004
        max_speed_m_s = 0.03
        {extra}
        [backend]
        {backend}
        [[zones]]
        name = "z"
        force_model = {{ a = 1.0, b = -165.0, c = -1.0 }}
    """))
    return load_scenario(path)


def test_defaults_follow_the_scenario_robot_and_host_overrides(tmp_path):
    sc = scenario_with_backend(tmp_path, 'host = "10.0.0.2"')
    cfg = FrankaConfig.from_scenario(sc)
    assert cfg.period_s == 0.004 and cfg.max_speed_m_s == 0.03 and cfg.host == "10.0.0.2"
    assert FrankaConfig.from_scenario(sc, "192.168.1.5").host == "192.168.1.5"


def test_axis_is_normalised():
    cfg = FrankaConfig(host="x", tool_axis=(0.0, 3.0, 4.0))
    np.testing.assert_allclose(cfg.axis, [0.0, 0.6, 0.8], rtol=0, atol=1e-15)


@pytest.mark.parametrize(
    ("backend", "message"),
    [
        ('host = "h"\nwobble = 1', "unknown key 'wobble'"),
        ('host = "h"\nmax_lead_m = 0.5', "max_lead_m = 0.5 is out of range"),
        ('host = "h"\nforce_limit_N = 20.0', "force_limit_N = 20 must be above [safety] f_max_N = 30"),
        ('host = "h"\nreflex_force_N = 35.0', "reflex_force_N = 35 must be above force_limit_N = 40"),
        ('host = "h"\ntool_axis = [0.0, 0.0]', "tool_axis must be 3 finite numbers"),
        ('host = "h"\ntool_axis = [0.0, 0.0, 0.0]', "tool_axis must not be the zero vector"),
        ('host = "h"\nforce_sign = 0', "force_sign must be 1 or -1"),
        ('host = "h"\ntool_axis_frame = "tool"', "is not one of 'ee', 'base'"),
        ('robot = "ur"\nhost = "h"', "not for a Franka arm"),
        ("", "no Franka address"),
    ],
)
def test_bad_backend_tables_name_the_key(tmp_path, backend, message):
    sc = scenario_with_backend(tmp_path, backend)
    with pytest.raises(InputError) as err:
        FrankaConfig.from_scenario(sc)
    assert message in str(err.value)


@pytest.mark.parametrize(("host", "enforced"), [("127.0.0.1", False), ("127.3.0.9", False), ("localhost", False),
                                                 ("172.16.0.2", True), ("franka.lab", True)])
def test_realtime_auto_is_ignored_only_on_loopback(host, enforced):
    assert FrankaConfig(host=host).realtime_enforced is enforced
    assert FrankaConfig(host=host, realtime="enforce").realtime_enforced is True
    assert FrankaConfig(host=host, realtime="ignore").realtime_enforced is False


def test_example_scenario_is_valid():
    sc = load_scenario(EXAMPLES / "franka_sim_scenario.toml")
    cfg = FrankaConfig.from_scenario(sc)
    assert cfg.host == "127.0.0.1" and cfg.force_limit_N > sc.safety.f_max_N
    assert dataclasses.asdict(cfg)["tool_axis"] == (0.0, 0.0, 1.0)


def test_core_imports_never_import_franky():
    # The backend module and the factory import franky only when a backend is built.
    code = ("import sys, adaptforce.robots.franka, adaptforce.robots.factory, adaptforce.robots.franka_sim_shim; "
            "bad = [m for m in ('franky', 'franky_sim', 'mujoco') if m in sys.modules]; "
            "sys.exit(f'imported {bad}' if bad else 0)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr + res.stdout
