"""`adaptforce solve` as a user runs it: the happy path, an unreachable reference, and bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from adaptforce.tissue import TissueModel, ZoneModel, save_models
from adaptforce.value_iteration import load_policies

from .cli_helpers import assert_one_line_error, run_cli

SMALL = "[grid]\nx_points = 201\nkp_points = 200\n[solver]\nreferences_N = [5.0, 10.0, 15.0, 20.0]\n"


@pytest.fixture
def models_json(tmp_path: Path) -> Path:
    zones = [ZoneModel("forearm_volar", TissueModel(1.0, -165.0, -1.0)),
             ZoneModel("forearm_dorsal", TissueModel(1.5, -220.0, -1.5)),
             ZoneModel("upper_arm", TissueModel(0.8, -175.0, -0.8))]
    return save_models(tmp_path / "models.json", zones)


def test_solve_writes_policies_figure_and_summary(tmp_path, models_json, capsys, monkeypatch) -> None:
    config = tmp_path / "solve.toml"
    config.write_text(SMALL)
    out = tmp_path / "run" / "policies.npz"
    code, stdout, _ = run_cli(["solve", models_json, "--out", out, "--config", config], capsys, monkeypatch)
    assert code == 0
    ps = load_policies(out)
    assert ps.zones == ("forearm_volar", "forearm_dorsal", "upper_arm")
    assert ps.kp.shape == (3, 4, 201) and ps.converged.all() and ps.reachable.all()
    png = out.with_suffix(".png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for needle in ("forearm_volar", "upper_arm", "4/4", "none", str(out), str(png)):
        assert needle in stdout, needle
    assert "warning" not in stdout


def test_latency_aware_solve_uses_the_scenarios_robot(tmp_path, models_json, capsys, monkeypatch) -> None:
    config = tmp_path / "solve.toml"
    config.write_text(SMALL)
    scenario = tmp_path / "slow_robot.toml"  # 2 + 2 periods of delay and a 40 ms lag: T_d = 85 ms
    scenario.write_text("[robot]\ncommand_delay_steps = 2\ntracking_time_constant_s = 0.04\n"
                        "[sensor]\ndelay_steps = 2\n[[zones]]\nname = \"z\"\n"
                        "force_model = { a = 1.0, b = -165.0, c = -1.0 }\n")
    out = tmp_path / "policies_latency.npz"
    code, _, _ = run_cli(["solve", models_json, "--out", out, "--config", config, "--latency-aware",
                          "--scenario", scenario, "--no-plot"], capsys, monkeypatch)
    assert code == 0
    ps = load_policies(out)
    solver = ps.settings["solver"]
    assert solver["transition"] == "euler"
    assert solver["time_step_s"] == pytest.approx(0.085 / 0.5)  # h = T_d / gain_margin
    assert ps.kp_grid[-1] == pytest.approx(0.05) and ps.kp.shape == (3, 4, 201)
    # --scenario alone would be silently ignored: refuse it.
    code, _, err = run_cli(["solve", models_json, "--out", out, "--scenario", scenario], capsys, monkeypatch)
    assert_one_line_error(code, err, "--latency-aware")


def test_unreachable_reference_is_a_warning_with_the_fix(tmp_path, models_json, capsys, monkeypatch) -> None:
    config = tmp_path / "shallow.toml"
    config.write_text(SMALL.replace("[grid]\n", "[grid]\nx_max_m = 0.015\n"))  # f(0.015 m) ≈ 10–28 N
    out = tmp_path / "policies.npz"
    code, stdout, _ = run_cli(["solve", models_json, "--out", out, "--config", config, "--no-plot"],
                              capsys, monkeypatch)
    assert code == 0
    ps = load_policies(out)
    expected = np.array([[m.force(0.015) >= r for r in ps.references_N] for m in ps.models])
    np.testing.assert_array_equal(ps.reachable, expected)
    assert not expected.all()
    text = " ".join(stdout.split())  # the console may wrap long lines
    assert "warning: zone 'forearm_volar': reference(s) 15, 20 N cannot be reached" in text
    assert "x_max_m >= 0.021" in text
    assert not out.with_suffix(".png").exists()


def test_bad_models_json_is_a_one_line_error(tmp_path, capsys, monkeypatch) -> None:
    out = tmp_path / "policies.npz"
    bad = tmp_path / "models.json"
    bad.write_text(json.dumps({"schema_version": 1, "zones": [{"name": "volar", "a": 1.0, "b": -165.0}]}))
    assert_one_line_error(*run_cli(["solve", bad, "--out", out], capsys, monkeypatch)[::2],
                          "models.json", "volar", "'c'")
    bad.write_text("{not json")
    assert_one_line_error(*run_cli(["solve", bad, "--out", out], capsys, monkeypatch)[::2],
                          "models.json", "not valid JSON")
    assert_one_line_error(*run_cli(["solve", tmp_path / "missing.json", "--out", out], capsys, monkeypatch)[::2],
                          "missing.json", "not found")
    assert not out.exists()


def test_bad_config_key_is_a_one_line_error(tmp_path, models_json, capsys, monkeypatch) -> None:
    config = tmp_path / "solve.toml"
    out = tmp_path / "policies.npz"
    config.write_text("[grid]\nxmax_m = 0.03\n")
    assert_one_line_error(*run_cli(["solve", models_json, "--out", out, "--config", config], capsys,
                                   monkeypatch)[::2], "solve.toml", "[grid]", "xmax_m")
    config.write_text("[solver]\ntime_step_s = -0.03\n")
    assert_one_line_error(*run_cli(["solve", models_json, "--out", out, "--config", config], capsys,
                                   monkeypatch)[::2], "solve.toml", "time_step_s", "out of range")
    assert not out.exists()


def test_help_teaches_with_examples(capsys, monkeypatch) -> None:
    code, stdout, _ = run_cli(["solve", "--help"], capsys, monkeypatch)
    assert code == 0
    text = " ".join(stdout.split())
    for needle in ("Examples", "adaptforce solve", "--config", "[grid]", "x_max_m", "references_N", "tolerance"):
        assert needle in text, needle
