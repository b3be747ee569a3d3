"""value_iteration.config: the paper's settings, solve.toml, the transition option and the latency preset."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from adaptforce.config import load_config, load_scenario
from adaptforce.control import ControllerConfig
from adaptforce.errors import InputError
from adaptforce.value_iteration.config import PAPER_REFERENCES_N, SolveConfig

from .helpers import _config


def test_defaults_are_the_paper_settings() -> None:
    cfg = SolveConfig()
    g, c, s = cfg.grid, cfg.cost, cfg.solver
    assert (g.x_min_m, g.x_max_m, g.x_points) == (0.0, 0.02, 1001)
    assert (g.kp_min, g.kp_max, g.kp_points) == (0.0, 1.0, 1000)
    assert (c.error_weight, c.gain_weight) == (1.0, 40.0)
    assert s.time_step_s == 0.03 and s.discount == 1.0
    assert s.references_N == PAPER_REFERENCES_N
    assert len(s.references_N) == 41 and s.references_N[0] == 4.0 and s.references_N[-1] == 24.0
    assert np.allclose(np.diff(s.references_N), 0.5)


def test_config_loads_toml_and_names_bad_keys(tmp_path) -> None:
    good = tmp_path / "solve.toml"
    good.write_text("[grid]\nx_max_m = 0.03\nx_points = 301\n[solver]\nreferences_N = [5, 10]\ndiscount = 0.9\n")
    cfg = load_config(SolveConfig, good)
    assert cfg.grid.x_max_m == 0.03 and cfg.grid.x_points == 301 and cfg.grid.kp_points == 1000
    assert cfg.solver.references_N == (5.0, 10.0) and cfg.solver.discount == 0.9

    cases = {
        "[grid]\nxmax_m = 0.03\n": ("bad.toml", "[grid]", "xmax_m"),
        "[solver]\ndiscount = 1.5\n": ("bad.toml", "[solver]", "discount"),
        "[solver]\nreferences_N = [10.0, 5.0]\n": ("bad.toml", "[solver]", "references_N"),
        "[grid]\nx_min_m = 0.02\nx_max_m = 0.01\n": ("bad.toml", "[grid]", "x_max_m"),
        "[costs]\nerror_weight = 1.0\n": ("bad.toml", "costs"),
    }
    bad = tmp_path / "bad.toml"
    for text, needles in cases.items():
        bad.write_text(text)
        with pytest.raises(InputError) as err:
            SolveConfig.load(bad)
        for needle in needles:
            assert needle in str(err.value), (text, str(err.value))


def test_transition_option_defaults_to_the_papers_exact_flow(tmp_path) -> None:
    assert SolveConfig().solver.transition == "exact"
    path = tmp_path / "solve.toml"
    path.write_text('[solver]\ntransition = "euler"\ntime_step_s = 0.1\n')
    assert load_config(SolveConfig, path).solver.transition == "euler"
    path.write_text('[solver]\ntransition = "rk4"\n')
    with pytest.raises(InputError, match="transition"):
        load_config(SolveConfig, path)


def test_latency_preset_uses_the_controllers_latency() -> None:
    scen = load_scenario()
    t_d = ControllerConfig.for_scenario(scen).loop_latency_s
    assert t_d == pytest.approx((1 + 1 + 0.5) * 0.01 + 0.02)  # the default robot: 45 ms
    cfg = SolveConfig.latency_aware(scen)
    assert cfg.solver.transition == "euler"
    # Default: h = T_d / gain_margin, the same margin as the controller's latency cap.
    margin = ControllerConfig.for_scenario(scen).gain_margin
    assert margin > 0
    assert cfg.solver.time_step_s == pytest.approx(t_d / margin)
    assert (cfg.grid.kp_min, cfg.grid.kp_max, cfg.grid.kp_points) == (0.0, 0.05, 1000)
    assert cfg.cost == SolveConfig().cost and cfg.solver.references_N == SolveConfig().solver.references_N
    slow = dataclasses.replace(scen, robot=dataclasses.replace(scen.robot, command_delay_steps=2,
                                                               tracking_time_constant_s=0.04),
                               sensor=dataclasses.replace(scen.sensor, delay_steps=2))
    assert SolveConfig.latency_aware(slow).solver.time_step_s == pytest.approx(0.085 / margin)
    real = dataclasses.replace(scen, controller={"loop_latency_s": 0.1})  # a measured real arm
    assert SolveConfig.latency_aware(real).solver.time_step_s == pytest.approx(0.1 / margin)
    no_cap = dataclasses.replace(scen, controller={"gain_margin": 0.0})  # cap off: the 1/e bound
    assert SolveConfig.latency_aware(no_cap).solver.time_step_s == pytest.approx(math.e * t_d)
    assert SolveConfig.latency_aware(scen, step_per_latency=math.e).solver.time_step_s == pytest.approx(math.e * t_d)
    base = _config(grid={"x_points": 301})
    assert SolveConfig.latency_aware(scen, base=base).grid.x_points == 301
    assert SolveConfig.latency_aware(scen, step_per_latency=2.0).solver.time_step_s == pytest.approx(2 * t_d)
    with pytest.raises(InputError, match="step_per_latency"):
        SolveConfig.latency_aware(scen, step_per_latency=0.0)
