"""`adaptforce learn`, and the learned controller through evaluate and run, as a user runs them."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from .cli_helpers import assert_one_line_error, run_cli


@pytest.fixture(scope="module")
def learned(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A quick learned gain, trained once for this module's tests (a few seconds)."""
    from adaptforce.adaptation import ClosedLoopConfig
    from adaptforce.pipeline.learn import learn

    out = tmp_path_factory.mktemp("learn") / "learned_gain.json"
    run = learn(None, out, ClosedLoopConfig.quick())
    assert run.policy_path == out
    return out


@pytest.mark.slow
def test_learn_writes_the_policy_and_its_figures(learned: Path) -> None:
    doc = json.loads(learned.read_text())
    assert doc["schema_version"] == 1 and doc["kind"] == "adaptforce.learned_gain"
    # The training is recorded: how, on how many presses, and how it compares with constants.
    assert doc["training"]["presses_simulated"] > 0
    assert doc["evaluation"]["best_constant_gain"] > 0
    for fig in ("learned_gain_learning.png", "learned_gain_gain.png"):
        assert (learned.parent / fig).stat().st_size > 1000


@pytest.mark.slow
def test_the_learned_row_is_evaluated_beside_the_analytic_rules(learned: Path, tmp_path: Path, monkeypatch,
                                                                 capsys) -> None:
    from adaptforce.evaluation import QUICK_TUNING
    from adaptforce.pipeline.evaluate import evaluate

    res = evaluate(None, None, tmp_path / "ev", controllers=["smith", "learned"], seeds=[0], references_N=[10.0],
                   zone="wrist_dorsal", tuning=QUICK_TUNING, learned=learned, write_logs=False)
    rows = {r["controller"]: r for r in res.records}
    assert set(rows) == {"smith", "learned"}
    # The network decides: the safety bound is there, but a trained gain seldom meets it.
    assert rows["learned"]["regulate_periods"] > 100
    assert rows["learned"]["cap_periods"] <= rows["learned"]["regulate_periods"]
    assert rows["learned"]["settled"]
    headline = (tmp_path / "ev" / "summary.md").read_text()
    assert "learned" in headline and "the best analytic rule" in headline
    # The same through the CLI, and a run with --gain learned:FILE.
    code, out, err = run_cli(["run", "--gain", f"learned:{learned}", "--reference-N", "10", "--zone", "wrist_dorsal",
                              "--duration-s", "2", "--out", tmp_path / "run"], capsys, monkeypatch)
    assert code == 0, err
    assert "gain learned" in out


def test_learn_bad_inputs_are_one_line_errors(tmp_path: Path, monkeypatch, capsys) -> None:
    code, _, err = run_cli(["learn", "--out", tmp_path], capsys, monkeypatch)
    assert_one_line_error(code, err, "not a folder")
    code, _, err = run_cli(["learn", "--out", tmp_path / "x.json", "--iterations", "0"], capsys, monkeypatch)
    assert_one_line_error(code, err, "--iterations")
    bad = tmp_path / "learned_gain.json"
    bad.write_text('{"schema_version": 1, "kind": "adaptforce.learned_gain"}')
    code, _, err = run_cli(["run", "--gain", f"learned:{bad}", "--reference-N", "10", "--out", tmp_path / "r"],
                           capsys, monkeypatch)
    assert_one_line_error(code, err, "learned_gain.json")
    code, _, err = run_cli(["evaluate", "--module", bad, "--controllers", "learned", "--out", tmp_path / "e"],
                           capsys, monkeypatch)
    assert_one_line_error(code, err, "learned")
