"""`adaptforce collect` and `adaptforce fit` as a user runs them, including every error path."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from .cli_helpers import assert_one_line_error, run_cli

ZONES = """
[[zones]]
name = "calf"
force_model = { a = 1.2, b = -200.0, c = -1.2 }
relaxation = [ { g = 0.3, tau_s = 0.6 } ]

[[zones]]
name = "shin"
modeled = false
force_model = { a = 2.0, b = -300.0, c = -2.0 }
"""
SMALL_SCENARIO = "[indentation]\nforce_limit_N = 12.0\n" + ZONES


@pytest.fixture
def small_scenario(tmp_path: Path) -> Path:
    path = tmp_path / "legs.toml"
    path.write_text(SMALL_SCENARIO)
    return path


@pytest.mark.slow
def test_collect_then_fit_on_a_scenario_of_ones_own(tmp_path: Path, small_scenario: Path, capsys, monkeypatch):
    out = tmp_path / "run"
    code, stdout, _ = run_cli(["collect", "--scenario", small_scenario, "--out", out, "--trials", "3", "--seed", "4"],
                              capsys, monkeypatch)
    assert code == 0
    csv = out / "indentation" / "calf.csv"
    assert csv.is_file() and not (out / "indentation" / "shin.csv").exists()  # shin is not modeled
    assert "calf" in stdout and "adaptforce fit" in stdout
    text = csv.read_text()
    assert "# zone: calf" in text and "# force_limit_N: 12.0" in text
    assert {line.split(",")[0] for line in text.splitlines() if line[:1].isdigit()} == {"0", "1", "2"}

    code, stdout, _ = run_cli(["fit", csv, "--out", out / "models.json"], capsys, monkeypatch)
    assert code == 0
    doc = json.loads((out / "models.json").read_text())
    assert doc["schema_version"] == 1 and [z["name"] for z in doc["zones"]] == ["calf"]
    zone = doc["zones"][0]
    for key in ("a", "b", "c", "a_stderr", "b_stderr", "c_stderr", "rmse_N", "r2", "depth_min_m", "depth_max_m"):
        assert isinstance(zone[key], float), key
    assert zone["n_trials"] == 3
    assert (out / "models.png").stat().st_size > 10_000
    assert "calf" in stdout and "RMSE" in stdout and "models.png" in stdout


def test_help_teaches_with_examples(capsys, monkeypatch) -> None:
    for command in ("collect", "fit"):
        code, stdout, _ = run_cli([command, "--help"], capsys, monkeypatch)
        assert code == 0
        assert "Examples" in stdout and f"adaptforce {command} " in stdout


# -- fit: bad CSVs ---------------------------------------------------------------------------------

GOOD_ROWS = "".join(f"0,{i * 1e-3!r},{i * i * 0.1!r}\n" for i in range(10))


@pytest.mark.parametrize(
    ("content", "problem"),
    [
        (None, "file not found"),
        ("trial,force_N\n0,1\n", "missing column 'depth_m'"),
        ("trial,depth_m,force_N\n0,0.001,heavy\n", "is not a number"),
        ("trial,depth_m,force_N\n0,0.001,0.1\n0,0.002,0.2\n", "too few points"),
        ("trial,depth_m,force_N\n" + "".join(f"0,{i * 1e-3},{5 - 0.5 * i}\n" for i in range(10)),
         "does not increase"),
        ("# zone: x\ntrial,depth_m,force_N\n" + "".join(f"0,{i},{i}\n" for i in range(10)), "millimetres"),
    ],
)
def test_fit_bad_input_is_one_line_naming_the_file(tmp_path: Path, content, problem, capsys, monkeypatch) -> None:
    path = tmp_path / "my_zone.csv"
    if content is not None:
        path.write_text(content)
    code, _, err = run_cli(["fit", path, "--out", tmp_path / "models.json"], capsys, monkeypatch)
    assert_one_line_error(code, err, "my_zone.csv", problem)
    assert not (tmp_path / "models.json").exists()  # nothing half-written


def test_fit_refuses_a_folder_as_output(tmp_path: Path, capsys, monkeypatch) -> None:
    path = tmp_path / "z.csv"
    path.write_text("trial,depth_m,force_N\n" + GOOD_ROWS)
    code, _, err = run_cli(["fit", path, "--out", tmp_path], capsys, monkeypatch)
    assert_one_line_error(code, err, str(tmp_path), "not a folder")


# -- collect: bad scenarios and options --------------------------------------------------------------


@pytest.mark.parametrize(
    ("extra", "needles"),
    [
        ("[robot]\nspeed = 1.0\n", ["[robot]", "unknown key 'speed'"]),
        ("[sensor]\nnoise_std_N = 'low'\n", ["[sensor] noise_std_N", "must be a number"]),
        ("[robot]\nperiod_s = 0.5\n", ["[robot] period_s", "out of range"]),
        ("[indentation]\npress_speed_m_s = -0.001\n", ["[indentation] press_speed_m_s", "out of range"]),
        ("[indentation]\npress_speed_m_s = 0.04\n[robot]\nmax_speed_m_s = 0.02\n",
         ["press_speed_m_s", "speed limit"]),
        ("[[zones]]\nname = 'calf'\nforce_model = { a = 1.0, b = -100.0, c = -1.0 }\n", ["duplicate zone name"]),
        ("[indentation]\nforce_limit_N = 40.0\n", ["force_limit_N = 40", "[safety] f_max_N = 30"]),
        ("[robot\n", ["not valid TOML"]),
    ],
)
def test_collect_bad_scenario_names_the_file_and_key(tmp_path: Path, extra: str, needles, capsys, monkeypatch):
    path = tmp_path / "broken.toml"
    path.write_text(ZONES + extra)
    code, _, err = run_cli(["collect", "--scenario", path, "--out", tmp_path / "o", "--trials", "1"],
                           capsys, monkeypatch)
    assert_one_line_error(code, err, "broken.toml:", *needles)
    assert not (tmp_path / "o" / "indentation" / "calf.csv").exists()


@pytest.mark.parametrize(
    ("args", "needles"),
    [
        (["--scenario", "nowhere.toml"], ["nowhere.toml", "file not found"]),
        (["--trials", "0"], ["--trials", "1 to 1000"]),
        (["--seed", "-3"], ["--seed"]),
        (["--zone", "knee"], ["no zone named 'knee'", "built-in default scenario"]),
    ],
)
def test_collect_bad_options_are_one_line(tmp_path: Path, args, needles, capsys, monkeypatch) -> None:
    code, _, err = run_cli(["collect", "--out", tmp_path / "o", *args], capsys, monkeypatch)
    assert_one_line_error(code, err, *needles)


def test_the_console_script_exits_2_without_traceback(tmp_path: Path) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("trial,depth_m\n0,0.1\n")
    proc = subprocess.run([sys.executable, "-m", "adaptforce.cli", "fit", str(bad), "--out", str(tmp_path / "m.json")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and "bad.csv" in proc.stderr
    # Exactly one line: no blank line left above it by a progress bar on a non-terminal.
    assert proc.stderr.startswith("adaptforce: error:") and len(proc.stderr.splitlines()) == 1, proc.stderr
