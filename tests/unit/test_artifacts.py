"""Atomic writers and validating readers: an interrupted write leaves the old file, bad files name themselves."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from adaptforce.artifacts import atomic_open, read_json, read_npz, write_csv, write_json, write_npz
from adaptforce.errors import ArtifactError


def test_a_failed_write_leaves_the_previous_file_and_no_temporary(tmp_path: Path) -> None:
    path = write_json(tmp_path / "a.json", {"schema_version": 1, "x": 1})
    with pytest.raises(RuntimeError), atomic_open(path) as fh:
        fh.write('{"schema_version": 1, "x": ')  # half an object ...
        raise RuntimeError("interrupted")  # ... then the writer dies
    assert json.loads(path.read_text()) == {"schema_version": 1, "x": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json"]


def test_json_nan_becomes_null_and_files_are_shareable(tmp_path: Path) -> None:
    path = write_json(tmp_path / "sub" / "m.json", {"schema_version": 1, "v": [1.0, math.nan, np.float64(2.5)]})
    assert read_json(path, schema_version=1)["v"] == [1.0, None, 2.5]
    assert path.stat().st_mode & 0o777 == 0o644  # not mkstemp's private 0600


@pytest.mark.parametrize(("text", "needle"), [
    (None, "not found"),
    ("{not json", "not valid JSON"),
    ("[1, 2]", "must be a JSON object"),
    ('{"x": 1}', "no schema_version"),
    ('{"schema_version": 7}', "schema_version 7"),
])
def test_read_json_names_the_file_and_problem(tmp_path: Path, text: str | None, needle: str) -> None:
    path = tmp_path / "thing.json"
    if text is not None:
        path.write_text(text)
    with pytest.raises(ArtifactError, match=needle) as err:
        read_json(path, schema_version=1, kind="thing.json")
    assert str(path) in str(err.value)


def test_npz_round_trip_and_validation(tmp_path: Path) -> None:
    path = write_npz(tmp_path / "p.npz", schema_version=1, kp=np.arange(6.0).reshape(2, 3))
    data = read_npz(path, required=["kp"], schema_version=1)
    np.testing.assert_array_equal(data["kp"], np.arange(6.0).reshape(2, 3))
    with pytest.raises(ArtifactError, match="missing arrays: x_m"):
        read_npz(path, required=["kp", "x_m"], schema_version=1)
    with pytest.raises(ArtifactError, match="schema_version 1; this version"):
        read_npz(path, required=["kp"], schema_version=2)
    # A schema_version that is not a single number is a bad artifact, not a crash.
    for bad in ("one", [1, 2]):
        write_npz(path, schema_version=np.asarray(bad), kp=np.zeros(1))
        with pytest.raises(ArtifactError, match="malformed schema_version"):
            read_npz(path, required=["kp"], schema_version=1)
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ArtifactError, match="cannot read"):
        read_npz(tmp_path / "junk.npz", required=[])


def test_csv_floats_round_trip_exactly(tmp_path: Path) -> None:
    values = [0.1, 1 / 3, 2.5e-7, math.nan]
    path = write_csv(tmp_path / "c.csv", ["i", "v"], enumerate(values), comments=["zone: z"])
    lines = path.read_text().splitlines()
    assert lines[:2] == ["# zone: z", "i,v"]
    back = [float(line.split(",")[1]) for line in lines[2:]]
    assert back[:3] == values[:3] and math.isnan(back[3])  # repr precision: bit-exact


def test_check_output_file_refuses_folders_files_as_parents_and_figure_collisions(tmp_path) -> None:
    from adaptforce.artifacts import check_output_file
    from adaptforce.errors import InputError

    ok = tmp_path / "new" / "models.json"
    assert check_output_file(ok, example="models.json", figures=[ok.with_suffix(".png")]) == ok
    with pytest.raises(InputError, match="not a folder"):
        check_output_file(tmp_path, example="models.json")
    blocker = tmp_path / "f.txt"
    blocker.write_text("x")
    with pytest.raises(InputError, match="not a folder"):
        check_output_file(blocker / "m.json", example="models.json")
    png = tmp_path / "models.png"
    with pytest.raises(InputError, match="same file"):
        check_output_file(png, example="models.json", figures=[png.with_suffix(".png")])
