"""`adaptforce demo --quick`: the whole pipeline end to end, and the report it writes."""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import pytest

from adaptforce.evaluation import CONTROLLERS


def _cli(monkeypatch: pytest.MonkeyPatch, *args: str) -> int:
    from adaptforce import cli

    monkeypatch.setattr(sys, "argv", ["adaptforce", *args])
    with pytest.raises(SystemExit) as exc:
        cli.main()
    return int(exc.value.code or 0)


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("demo") / "demo_out"
    mp = pytest.MonkeyPatch()
    try:
        code = _cli(mp, "demo", "--out", str(out), "--quick")
    finally:
        mp.undo()
    assert code == 0
    return out


@pytest.mark.slow
def test_demo_quick_writes_every_artifact(demo_dir: Path) -> None:
    for name in ("models.json", "policies.npz", "module.json", "metrics.json", "summary.md", "goals.md",
                 "evaluation.json", "report.md"):
        assert (demo_dir / name).is_file(), name
    assert sorted(p.stem for p in (demo_dir / "indentation").glob("*.csv")) == [
        "forearm_dorsal", "forearm_volar", "upper_arm"]  # the modeled zones of the default scenario
    records = json.loads((demo_dir / "metrics.json").read_text())
    # --quick: every controller × 5 zones × 2 references × 1 seed.
    assert len(records) == len(CONTROLLERS) * 5 * 2
    assert {r["controller"] for r in records} == set(CONTROLLERS)
    assert {r["modeled"] for r in records if r["zone"] in ("wrist_dorsal", "elbow_lateral")} == {False}


@pytest.mark.slow
def test_report_embeds_every_figure_and_the_table(demo_dir: Path) -> None:
    text = (demo_dir / "report.md").read_text()
    embedded = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    pngs = {p.relative_to(demo_dir).as_posix() for p in demo_dir.rglob("*.png")}
    assert set(embedded) == pngs  # every PNG is shown, every image link resolves
    assert len(embedded) == len(set(embedded))  # none twice
    names = {Path(e).name for e in embedded}
    # Fig. 6 (tissue fits), the training curves, Fig. 9 of every controller, the comparison.
    assert "models.png" in names
    assert any("train" in n for n in names)
    assert {f"fig9_{c}.png" for c in CONTROLLERS} <= names
    assert "comparison_boxplots.png" in names
    for section in ("## Results at a glance", "## Tissue models", "## Experiments", "## Comparison"):
        assert section in text, section
    assert "| module | all |" in text  # the summary table row of the learned controller
    for png in pngs:
        assert (demo_dir / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_report_command_regenerates_the_same_report(demo_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    before = (demo_dir / "report.md").read_text()
    (demo_dir / "report.md").unlink()
    assert _cli(monkeypatch, "report", str(demo_dir)) == 0
    assert (demo_dir / "report.md").read_text() == before


def test_report_of_an_empty_folder_is_an_input_error(tmp_path: Path) -> None:
    from adaptforce.errors import InputError
    from adaptforce.report import write_report

    with pytest.raises(InputError, match="nothing to report"):
        write_report(tmp_path)
    with pytest.raises(InputError, match="not a folder"):
        write_report(tmp_path / "missing")
