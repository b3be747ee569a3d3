"""An `--out` that a step's own figure would overwrite is refused before any work (issue 11):
`fit --out models.png` used to replace the models with Fig. 6, `solve --out policies.png` the
policies with Fig. 7."""

from __future__ import annotations

from pathlib import Path

import pytest

from .cli_helpers import assert_one_line_error, run_cli


# train and learn name their figures <stem>_<what>.png: never the output itself.
@pytest.mark.parametrize(("argv", "out_name"), [
    (["fit", "IN.csv"], "models.png"),
    (["solve", "IN.json"], "policies.png"),
])
def test_an_out_that_its_figure_would_overwrite_is_refused(argv: list[str], out_name: str, tmp_path: Path,
                                                           monkeypatch, capsys) -> None:
    # The input need not even exist: the output is checked first, before any input is read.
    out = tmp_path / out_name
    out.write_bytes(b"earlier work")
    args = [a.replace("IN", str(tmp_path / "input")) for a in argv]
    code, _, err = run_cli([*args, "--out", out], capsys, monkeypatch)
    assert_one_line_error(code, err, "same file", out.name)
    assert out.read_bytes() == b"earlier work"  # nothing damaged
    assert sorted(p.name for p in tmp_path.iterdir()) == [out.name]  # nothing written


def test_an_out_under_a_file_is_refused_before_the_work(tmp_path: Path, monkeypatch, capsys) -> None:
    blocker = tmp_path / "file.txt"
    blocker.write_text("x")
    code, _, err = run_cli(["solve", tmp_path / "models.json", "--out", blocker / "policies.npz"], capsys,
                           monkeypatch)
    assert_one_line_error(code, err, "not a folder")
