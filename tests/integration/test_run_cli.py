"""`adaptforce run` as a user runs it: a press, a profile, the presets and the error paths."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from adaptforce.loop import EpisodeLog

from .cli_helpers import assert_one_line_error, run_cli


def test_a_press_on_the_simulator(tmp_path: Path, capsys, monkeypatch):
    out = tmp_path / "press"
    code, stdout, _ = run_cli(["run", "--gain", "fixed:1", "--reference-N", "8", "--zone", "wrist_dorsal",
                               "--duration-s", "2", "--out", out], capsys, monkeypatch)
    assert code == 0
    # Mode changes are printed as they happen, then a summary.
    assert "approach → regulate" in stdout and "contact" in stdout
    assert "regulate → retract" in stdout and "retract → stop" in stdout
    assert "settled after contact" in stdout
    log = EpisodeLog.load_csv(out / "episode.csv")
    assert log.mode[-1] == "stop" and np.all(np.isfinite(log.true_force_N))
    summary = json.loads((out / "run.json").read_text())
    assert summary["zone"] == "wrist_dorsal" and summary["controller"]["preset"] == "improved"
    assert summary["outcome"]["force_source"] == "true" and summary["outcome"]["settled"] is True
    assert [t["to"] for t in summary["transitions"]] == ["regulate", "retract", "stop"]
    assert (out / "force.png").stat().st_size > 10_000


def test_a_profile_with_the_paper_preset(tmp_path: Path, capsys, monkeypatch):
    prof = tmp_path / "steps.csv"
    prof.write_text("time_s,reference_N\n0,5\n1,5\n1,7\n1.5,7\n")
    out = tmp_path / "paper"
    code, _, _ = run_cli(["run", "--gain", "fixed:0.002", "--profile", prof, "--controller", "paper",
                          "--no-retract", "--out", out], capsys, monkeypatch)
    assert code == 0
    log = EpisodeLog.load_csv(out / "episode.csv")
    assert log.time_s[-1] == pytest.approx(1.5) and log.reference_N[-1] == 7.0
    assert "retract" not in set(log.mode)
    assert json.loads((out / "run.json").read_text())["controller"]["detector"] == "raw"


@pytest.mark.parametrize(("args", "needles"), [
    (["--reference-N", "8"], ["exactly one of --module"]),
    (["--gain", "fixed:1", "--module", "m.json", "--reference-N", "8"], ["exactly one of --module"]),
    (["--gain", "fixed:1"], ["exactly one of --reference-N"]),
    (["--gain", "fixed:abc", "--reference-N", "8"], ["not a number"]),
    (["--gain", "warp:3", "--reference-N", "8"], ["unknown kind"]),
    (["--gain", "fixed:1", "--reference-N", "8", "--zone", "knee"], ["no zone named 'knee'"]),
    (["--gain", "fixed:1", "--reference-N", "50"], ["not below the force gate"]),
    (["--gain", "fixed:1", "--reference-N", "8", "--controller", "fast"], ["choose from improved, paper"]),
    (["--module", "missing.json", "--reference-N", "8"], ["missing.json"]),
    (["--gain", "fixed:1", "--profile", "nope.csv"], ["nope.csv", "not found"]),
    (["--gain", "fixed:1", "--reference-N", "8", "--robot", "kuka"], ["unknown robot backend 'kuka'"]),
    (["--gain", "fixed:1", "--reference-N", "8", "--robot", "ur"], ["--host ADDR"]),
])
def test_bad_input_is_one_line(tmp_path: Path, capsys, monkeypatch, args, needles):
    code, out, err = run_cli(["run", *args, "--out", tmp_path / "o"], capsys, monkeypatch)
    assert_one_line_error(code, err, *needles)
    assert out == ""  # refused before anything is printed or any robot is built
    assert not (tmp_path / "o" / "episode.csv").exists()


def test_bad_controller_section_names_the_key(tmp_path: Path, capsys, monkeypatch):
    scen = tmp_path / "mine.toml"
    scen.write_text('[controller]\ngain_margin = 5.0\n\n[[zones]]\nname = "calf"\n'
                    'force_model = { a = 1.0, b = -200.0, c = -1.0 }\n')
    code, _, err = run_cli(["run", "--gain", "fixed:1", "--reference-N", "8", "--scenario", scen,
                            "--out", tmp_path / "o"], capsys, monkeypatch)
    assert_one_line_error(code, err, "mine.toml", "[controller] gain_margin")
