"""Hostile files through the real CLI: every file the package reads refuses bad content with one
line naming the file and the field (exit status 2), never a traceback, never silent acceptance.

One session fixture writes one small good artifact of every kind (hand-made or solved on a tiny
grid: about a second); each test copies one, breaks it in one way, and runs the command that
reads it. Every class is parametrized: NaN and infinity literals, overflowing numbers, integers
beyond 64 bits, wrong types, bad zone names, corrupt files, folders instead of files.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from adaptforce.adaptation import AdaptationModule
from adaptforce.adaptation.learned_gain import LearnedGainPolicy
from adaptforce.config import from_mapping
from adaptforce.errors import InputError
from adaptforce.tissue import TissueModel, ZoneModel, save_models
from adaptforce.value_iteration import SolveConfig, load_policies, solve_policies

from .cli_helpers import assert_one_line_error, run_cli

TINY_SOLVE = "[grid]\nx_points = 41\nkp_points = 20\n[solver]\nreferences_N = [5.0, 10.0]\n"
ZONES = [ZoneModel("soft", TissueModel(1.0, -165.0, -1.0)), ZoneModel("stiff", TissueModel(1.5, -220.0, -1.5))]
ONE_ZONE = 'name = "z"\nforce_model = { a = 1.0, b = -165.0, c = -1.0 }\n'
# Literals Python's json accepts (or turns into inf / a 400-digit int) that no artifact may hold.
BAD_JSON_NUMBERS = {
    "nan": "NaN",
    "inf": "Infinity",
    "-inf": "-Infinity",
    "overflow": "1e400",
    "int400": "1" + "0" * 400,
    "int25": "-" + "9" * 25,
}
# The same classes in TOML (its nan and inf are literals too; integers are unbounded in Python).
BAD_TOML_NUMBERS = {"nan": "nan", "inf": "inf", "-inf": "-inf", "int400": "1" + "0" * 400}


@dataclass(frozen=True)
class Good:
    """One good artifact of each kind, and the files that read them."""

    root: Path
    models: Path
    policies: Path
    module: Path
    learned: Path
    csv: Path
    solve_toml: Path
    report_dir: Path


def _exp_rows(trial: int, n: int = 30, scale: float = 1.0) -> list[str]:
    return [f"{trial},{float(d)!r},{float(scale * (np.exp(150.0 * d) - 1.0))!r}" for d in np.linspace(0.0, 0.015, n)]


def _report_folder(root: Path, models: Path) -> Path:
    """A small evaluation folder as `report` reads it (every JSON file it validates)."""
    out = root / "report"
    out.mkdir()
    shutil.copy(models, out / "models.json")
    row = {"controller": "module", "split": "all", "n_episodes": 2, "n_unsettled": 0, "settling_median_s": 0.4,
           "settling_worst_s": 0.5, "overshoot_worst_N": 0.2, "steady_state_rmse_median_N": 0.05,
           "steady_state_rmse_worst_N": 0.07, "retract_count": 0}
    (out / "summary.json").write_text(json.dumps({"schema_version": 1, "rows": [row], "goals": []}))
    record = {"controller": "module", "zone": "soft", "modeled": True, "reference_N": 5.0, "seed": 0,
              "contact_time_s": 0.3, "settling_time_s": 0.4, "overshoot_N": 0.2, "steady_state_rmse_N": 0.05,
              "peak_force_N": 5.2, "retract_count": 0, "settled": True, "force_source": "true", "t_lb_s": None,
              "settle_over_t_lb": None, "regulate_periods": 400, "cap_periods": 0, "floor_periods": 0,
              "clip_periods": 0}
    (out / "metrics.json").write_text(json.dumps([record]))
    evaluation = {"schema_version": 1, "backend": "sim", "host": None,
                  "scenario": {"name": "tiny", "n_zones": 2, "n_modeled": 2,
                               "zones": [{"name": "soft", "modeled": True}, {"name": "stiff", "modeled": True}],
                               "references_N": [5.0], "seeds": [0], "duration_s": 2.0, "noise_std_N": 0.1,
                               "command_delay_steps": 1, "tracking_time_constant_s": 0.02},
                  "controllers": {"module": {"description": "the adaptation module", "gain_margin": 0.5}},
                  "tuning": {"tuning_presses": 4, "seeds": [1000], "overshoot_weight_s_per_N": 1.0,
                             "retract_penalty_s": 5.0},
                  "metrics": {"force_source": "true"}}
    (out / "evaluation.json").write_text(json.dumps(evaluation))
    (out / "demo.json").write_text(json.dumps({"schema_version": 1, "quick": True,
                                                "step_times_s": {"fit": 1.0, "solve": 2.0}}))
    (out / "summary.md").write_text("| controller | split |\n|---|---|\n| module | all |\n")
    return out


@pytest.fixture(scope="session")
def good(tmp_path_factory: pytest.TempPathFactory) -> Good:
    root = tmp_path_factory.mktemp("hostile")
    models = save_models(root / "models.json", ZONES)
    cfg = from_mapping(SolveConfig, {"grid": {"x_points": 41, "kp_points": 20},
                                     "solver": {"references_N": [5.0, 10.0]}})
    policies = solve_policies(ZONES, cfg).save(root / "policies.npz")
    module = AdaptationModule(
        weights=(np.full((3, 1), 1e-4),), biases=(np.ones(1),), feature_mean=np.zeros(3), feature_std=np.ones(3),
        kp_scale=0.002, kp_min=0.0, kp_max=0.02, feature_min=np.zeros(3), feature_max=np.full(3, 1e4),
        training={"settings": {"note": "hand-made"}, "final_losses": {"train_mse": 0.0}, "zones": ["soft"],
                  "tissue_offset_N": 1.0},
        evaluation={"zones": [{"zone": "soft", "r2": 1.0}]},
    ).save(root / "module.json")
    learned = LearnedGainPolicy(weights=(np.zeros((9, 1)),), biases=(np.zeros(1),), g_max=1.0,
                                training={"config": {"note": "hand-made"}, "presses_simulated": 1}).save(
        root / "learned_gain.json")
    csv = root / "forearm.csv"
    csv.write_text("\n".join(["# zone: forearm", "trial,depth_m,force_N", *_exp_rows(0), *_exp_rows(1, scale=1.1)])
                   + "\n")
    solve_toml = root / "solve.toml"
    solve_toml.write_text(TINY_SOLVE)
    return Good(root, models, policies, module, learned, csv, solve_toml, _report_folder(root, models))


# -- helpers ----------------------------------------------------------------------------------------


def _set(doc: Any, path: tuple[Any, ...], value: Any) -> None:
    for key in path[:-1]:
        doc = doc[key]
    doc[path[-1]] = value


def write_json_with(src: Path, dest: Path, path: tuple[Any, ...], raw: str | None = None, value: Any = None) -> Path:
    """``src`` with the value at ``path`` replaced: by the raw JSON text ``raw``, else by ``value``."""
    doc = json.loads(src.read_text())
    _set(doc, path, "@@RAW@@" if raw is not None else value)
    text = json.dumps(doc)
    dest.write_text(text.replace('"@@RAW@@"', raw) if raw is not None else text)
    return dest


def _json_path(path: tuple[Any, ...]) -> str:
    out = ""
    for k in path:
        out += f"[{k}]" if isinstance(k, int) else (f".{k}" if out else k)
    return out


def solve_cmd(g: Good, models: Path, tmp: Path) -> list:
    return ["solve", models, "--out", tmp / "p.npz", "--config", g.solve_toml, "--no-plot"]


def run_module_cmd(g: Good, module: Path, tmp: Path) -> list:
    return ["run", "--module", module, "--reference-N", "5", "--duration-s", "0.2", "--out", tmp / "run"]


def run_learned_cmd(g: Good, learned: Path, tmp: Path) -> list:
    return ["run", "--gain", f"learned:{learned}", "--reference-N", "5", "--duration-s", "0.2", "--out", tmp / "run"]


def train_cmd(g: Good, policies: Path, tmp: Path) -> list:
    return ["train", policies, "--out", tmp / "m.json", "--epochs", "1"]


def fit_cmd(g: Good, csv: Path, tmp: Path) -> list:
    return ["fit", csv, "--out", tmp / "models.json", "--no-plot"]


def test_the_good_artifacts_are_accepted(good: Good, tmp_path: Path, capsys, monkeypatch) -> None:
    # Guards every test below: they fail on the broken field, not on an over-strict reader.
    for args in (solve_cmd(good, good.models, tmp_path), fit_cmd(good, good.csv, tmp_path),
                 ["report", good.report_dir]):
        code, _, err = run_cli(args, capsys, monkeypatch)
        assert code == 0, (args, err)
    from adaptforce.adaptation.learned_gain import load_learned_gain

    AdaptationModule.load(good.module)
    load_learned_gain(good.learned)
    load_policies(good.policies)


# -- 1. numbers that overflow or are not numbers, in every JSON artifact ------------------------

JSON_TARGETS = {
    # artifact: (attribute of Good, path of the number, command)
    "models.json a": ("models", ("zones", 0, "a"), solve_cmd),
    "models.json depth": ("models", ("zones", 1, "depth_max_m"), solve_cmd),
    "models.json n_trials": ("models", ("zones", 0, "n_trials"), solve_cmd),
    "models.json schema": ("models", ("schema_version",), solve_cmd),
    "module.json weight": ("module", ("layers", 0, "weights", 0, 0), run_module_cmd),
    "module.json kp_scale": ("module", ("normalization", "kp_scale_m_N_s"), run_module_cmd),
    "module.json schema": ("module", ("schema_version",), run_module_cmd),
    "learned_gain.json g_max": ("learned", ("output", "g_max"), run_learned_cmd),
    "learned_gain.json bias": ("learned", ("layers", 0, "bias", 0), run_learned_cmd),
    "learned_gain.json schema": ("learned", ("schema_version",), run_learned_cmd),
}


@pytest.mark.parametrize("literal", list(BAD_JSON_NUMBERS.values()), ids=list(BAD_JSON_NUMBERS))
@pytest.mark.parametrize("target", list(JSON_TARGETS), ids=[t.replace(" ", "-") for t in JSON_TARGETS])
def test_bad_numbers_in_json_artifacts_are_one_line_naming_file_and_field(
        good: Good, tmp_path: Path, target: str, literal: str, capsys, monkeypatch) -> None:
    attr, path, cmd = JSON_TARGETS[target]
    src: Path = getattr(good, attr)
    bad = write_json_with(src, tmp_path / src.name, path, raw=literal)
    code, _, err = run_cli(cmd(good, bad, tmp_path), capsys, monkeypatch)
    assert_one_line_error(code, err, src.name, _json_path(path))


REPORT_TARGETS = {
    "evaluation.json": ("scenario", "duration_s"),
    "summary.json": ("rows", 0, "settling_median_s"),
    "metrics.json": (0, "reference_N"),
    "demo.json": ("step_times_s", "fit"),
    "models.json": ("zones", 0, "c"),
}


def _report_copy(good: Good, tmp_path: Path) -> Path:
    folder = Path(shutil.copytree(good.report_dir, tmp_path / "folder"))
    (folder / "report.md").unlink(missing_ok=True)
    return folder


@pytest.mark.parametrize("literal", list(BAD_JSON_NUMBERS.values()), ids=list(BAD_JSON_NUMBERS))
@pytest.mark.parametrize("name", list(REPORT_TARGETS))
def test_report_refuses_bad_numbers_in_every_json_it_reads(good: Good, tmp_path: Path, name: str, literal: str,
                                                             capsys, monkeypatch) -> None:
    folder = _report_copy(good, tmp_path)
    write_json_with(folder / name, folder / name, REPORT_TARGETS[name], raw=literal)
    code, _, err = run_cli(["report", folder], capsys, monkeypatch)
    assert_one_line_error(code, err, name, _json_path(REPORT_TARGETS[name]))
    assert not (folder / "report.md").exists()


@pytest.mark.parametrize(("value", "needle"), [(1.7, "1.7"), (1.0, "1.0"), (True, "True"), ("1", "'1'")])
def test_a_schema_version_that_is_not_the_integer_1_is_refused(good: Good, tmp_path: Path, value: Any, needle: str,
                                                               capsys, monkeypatch) -> None:
    bad = write_json_with(good.models, tmp_path / "models.json", ("schema_version",), value=value)
    code, _, err = run_cli(solve_cmd(good, bad, tmp_path), capsys, monkeypatch)
    assert_one_line_error(code, err, "models.json", "schema_version", needle)


def test_duplicate_json_keys_are_refused(good: Good, tmp_path: Path, capsys, monkeypatch) -> None:
    text = good.models.read_text().replace('"a": 1.0,', '"a": 1.0, "a": 1e300,', 1)
    assert text != good.models.read_text()
    (tmp_path / "models.json").write_text(text)
    code, _, err = run_cli(solve_cmd(good, tmp_path / "models.json", tmp_path), capsys, monkeypatch)
    assert_one_line_error(code, err, "models.json", "zones[0].a", "twice")


# -- 1. physically implausible tissue laws --------------------------------------------------------


@pytest.mark.parametrize(
    ("a", "b", "c", "field"),
    [
        (1e300, -165.0, -1.0, "a = 1e+300"),  # the crash: an IndexError in solve
        (1e300, -165.0, -1e300, "a = 1e+300"),  # f(0) = 0, but 1e301 N at the end of the range
        (1e308, -165.0, -1e308, "a = 1e+308"),  # the force overflows
        (1.0, -1e5, -1.0, "b = -100000"),  # exp(−b·x) overflows
        (1e-300, -165.0, 0.0, "a = 1e-300"),  # no force at all
        (1e-12, -165.0, 5.0, "a = 1e-12"),  # flat against c in floating point
        (1.0, 165.0, -1.0, "does not increase"),
    ],
)
def test_models_json_refuses_implausible_tissue_laws_naming_the_field(good: Good, tmp_path: Path, a: float,
                                                                      b: float, c: float, field: str, capsys,
                                                                      monkeypatch) -> None:
    doc = json.loads(good.models.read_text())
    doc["zones"][0].update(a=a, b=b, c=c)
    (tmp_path / "models.json").write_text(json.dumps(doc))
    code, _, err = run_cli(solve_cmd(good, tmp_path / "models.json", tmp_path), capsys, monkeypatch)
    assert_one_line_error(code, err, "models.json", "zone 'soft'", field)


# -- 1. and 4. the indentation CSV ---------------------------------------------------------------


@pytest.mark.parametrize(
    ("row", "needles"),
    [
        ("1e20,0.001,0.2", ["line 3", "trial '1e20'", "out of range"]),
        ("-1,0.001,0.2", ["line 3", "trial '-1'", "out of range"]),
        ("0,nan,0.2", ["line 3", "depth_m", "not a finite number"]),
        ("0,0.001,inf", ["line 3", "force_N", "not a finite number"]),
        ("0,0.001,1e400", ["line 3", "force_N", "not a finite number"]),
        ("0,0.001," + "9" * 400, ["line 3", "force_N", "not a finite number"]),
        ("0,0.001,1_000", ["line 3", "force_N", "not a number"]),
        ("0,0.001,1e300", ["line 3", "force_N", "beyond"]),
        ("0,0.001,0.2,7", ["line 3", "expected 3 values, found 4"]),
    ],
)
def test_the_indentation_csv_refuses_bad_numbers_on_their_line(good: Good, tmp_path: Path, row: str,
                                                                needles: list[str], capsys, monkeypatch) -> None:
    lines = good.csv.read_text().splitlines()
    (tmp_path / "forearm.csv").write_text("\n".join([*lines[:2], row, *lines[2:]]) + "\n")
    code, _, err = run_cli(fit_cmd(good, tmp_path / "forearm.csv", tmp_path), capsys, monkeypatch)
    assert_one_line_error(code, err, "forearm.csv", *needles)


def test_a_trial_id_repeated_with_conflicting_data_is_refused(good: Good, tmp_path: Path, capsys,
                                                               monkeypatch) -> None:
    # Trial 0's press pasted again after trial 1, with other forces: two presses with one number.
    lines = good.csv.read_text().splitlines()
    again = _exp_rows(0, scale=1.3)
    (tmp_path / "forearm.csv").write_text("\n".join([*lines, *again]) + "\n")
    code, _, err = run_cli(fit_cmd(good, tmp_path / "forearm.csv", tmp_path), capsys, monkeypatch)
    first = len(lines) + 2  # the first row of the pasted block whose depth the trial already had
    assert_one_line_error(code, err, "forearm.csv", "trial 0", f"line {first}")


def test_a_trial_id_repeated_with_the_same_data_or_continuing_deeper_is_accepted(good: Good, tmp_path: Path) -> None:
    from adaptforce.indentation import read_indentation_csv

    lines = good.csv.read_text().splitlines()
    (tmp_path / "copy.csv").write_text("\n".join([*lines, *lines[2:32]]) + "\n")  # an exact copy of trial 0
    assert read_indentation_csv(tmp_path / "copy.csv").n_trials == 2
    deeper = [f"0,{0.015 + float(d)!r},{float(np.exp(150.0 * (0.015 + d)) - 1.0)!r}"
              for d in np.linspace(1e-4, 1e-3, 6)]
    (tmp_path / "deeper.csv").write_text("\n".join([*lines, *deeper]) + "\n")
    assert read_indentation_csv(tmp_path / "deeper.csv").trials[0].depth_m.size == 36


def test_a_folder_given_as_a_file_is_said_to_be_a_folder(good: Good, tmp_path: Path, capsys, monkeypatch) -> None:
    (tmp_path / "dir.csv").mkdir()
    (tmp_path / "dir.json").mkdir()
    (tmp_path / "dir.npz").mkdir()
    (tmp_path / "dir.toml").mkdir()
    for args, needle in ((fit_cmd(good, tmp_path / "dir.csv", tmp_path), "dir.csv"),
                         (solve_cmd(good, tmp_path / "dir.json", tmp_path), "dir.json"),
                         (train_cmd(good, tmp_path / "dir.npz", tmp_path), "dir.npz"),
                         (["solve", good.models, "--out", tmp_path / "p.npz", "--config", tmp_path / "dir.toml"],
                          "dir.toml")):
        code, _, err = run_cli(args, capsys, monkeypatch)
        assert_one_line_error(code, err, needle, "is a folder")


# -- 2. zone names ---------------------------------------------------------------------------------

BAD_NAMES = {
    "nul": "a\x00b",
    "newline": "fore\narm",
    "tab": "fore\tarm",
    "300-chars": "z" * 300,
    "dotdot": "..",
    "dot": ".",
    "hidden": ".zone",
    "slash": "fore/arm",
    "backslash": "fore\\arm",
    "space": "fore arm",
    "colon": "c:zone",
    "bidi-rlo": "arm\u202egpj",
    "bidi-lri": "arm\u2066x",
    "zero-width": "arm\u200bx",
    "non-ascii": "unterarm_\u00e4",
    "empty": "",
    "device": "NUL",
    "device-ext": "com1.left",
}


def _toml_string(s: str) -> str:
    return json.dumps(s)  # a JSON string is a TOML basic string (escapes included)


@pytest.mark.parametrize("name", list(BAD_NAMES.values()), ids=list(BAD_NAMES))
def test_bad_zone_names_are_refused_in_the_scenario(tmp_path: Path, name: str, capsys, monkeypatch) -> None:
    scen = tmp_path / "arm.toml"
    scen.write_text(f"[[zones]]\nname = {_toml_string(name)}\nforce_model = {{ a = 1.0, b = -165.0, c = -1.0 }}\n")
    code, _, err = run_cli(["collect", "--scenario", scen, "--out", tmp_path / "out", "--trials", "1"], capsys,
                           monkeypatch)
    assert_one_line_error(code, err, "arm.toml", "[[zones]] #1 name", "zone name")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("name", [n for n in BAD_NAMES.values() if "\x00" not in n and n],
                         ids=[k for k, n in BAD_NAMES.items() if "\x00" not in n and n])
def test_bad_zone_names_are_refused_as_zone_options(tmp_path: Path, name: str, capsys, monkeypatch) -> None:
    # (A NUL cannot be passed in argv.)
    for args in (["collect", "--out", tmp_path / "out", "--trials", "1", "--zone", name],
                 ["run", "--gain", "fixed:0.002", "--reference-N", "5", "--duration-s", "0.2", "--zone", name,
                  "--out", tmp_path / "run"]):
        code, _, err = run_cli(args, capsys, monkeypatch)
        assert_one_line_error(code, err, "--zone", "zone name")


@pytest.mark.parametrize("name", list(BAD_NAMES.values()), ids=list(BAD_NAMES))
def test_bad_zone_names_are_refused_in_models_json_and_module_json(good: Good, tmp_path: Path, name: str, capsys,
                                                                   monkeypatch) -> None:
    bad = write_json_with(good.models, tmp_path / "models.json", ("zones", 1, "name"), value=name)
    code, _, err = run_cli(solve_cmd(good, bad, tmp_path), capsys, monkeypatch)
    assert_one_line_error(code, err, "models.json", "zones[1].name", "zone name")
    bad = write_json_with(good.module, tmp_path / "module.json", ("training", "zones", 0), value=name)
    code, _, err = run_cli(run_module_cmd(good, bad, tmp_path), capsys, monkeypatch)
    assert_one_line_error(code, err, "module.json", "training.zones[0]", "zone name")


@pytest.mark.parametrize("name", [n for n in BAD_NAMES.values() if "\x00" not in n],
                         ids=[k for k, n in BAD_NAMES.items() if "\x00" not in n])
def test_bad_zone_names_are_refused_in_policies_npz(good: Good, tmp_path: Path, name: str, capsys,
                                                    monkeypatch) -> None:
    # (NumPy's fixed-width text cannot hold a trailing NUL: the array would read back without it.)
    with np.load(good.policies) as npz:
        arrays = {k: npz[k] for k in npz.files}
    arrays["zones"] = np.array(["soft", name])
    np.savez(tmp_path / "policies.npz", **arrays)
    code, _, err = run_cli(train_cmd(good, tmp_path / "policies.npz", tmp_path), capsys, monkeypatch)
    assert_one_line_error(code, err, "policies.npz", "zones[1]", "zone name")


@pytest.mark.parametrize(
    ("comment", "file_name", "needle"),
    [
        ("# zone: fore/arm", "forearm.csv", "'# zone:' comment"),
        ("# zone: arm\u202egpj", "forearm.csv", "'# zone:' comment"),
        ("# zone: " + "z" * 300, "forearm.csv", "300 characters"),
        ("# no zone comment", "my forearm.csv", "the file name"),
        ("# no zone comment", "...csv", "the file name"),
    ],
)
def test_bad_zone_names_are_refused_in_the_indentation_csv(good: Good, tmp_path: Path, comment: str, file_name: str,
                                                           needle: str, capsys, monkeypatch) -> None:
    lines = good.csv.read_text().splitlines()
    path = tmp_path / file_name
    path.write_text("\n".join([comment, *lines[1:]]) + "\n")
    code, _, err = run_cli(fit_cmd(good, path, tmp_path), capsys, monkeypatch)
    assert_one_line_error(code, err, file_name, needle, "zone name")


def test_zone_names_that_differ_only_in_case_are_refused(good: Good, tmp_path: Path, capsys, monkeypatch) -> None:
    scen = tmp_path / "arm.toml"
    scen.write_text("[[zones]]\n" + ONE_ZONE.replace('"z"', '"Arm"') + "[[zones]]\n" + ONE_ZONE.replace('"z"', '"arm"'))
    code, _, err = run_cli(["collect", "--scenario", scen, "--out", tmp_path / "out"], capsys, monkeypatch)
    assert_one_line_error(code, err, "arm.toml", "'Arm'", "'arm'", "case")
    bad = write_json_with(good.models, tmp_path / "models.json", ("zones", 1, "name"), value="SOFT")
    code, _, err = run_cli(solve_cmd(good, bad, tmp_path), capsys, monkeypatch)
    assert_one_line_error(code, err, "models.json", "'soft'", "'SOFT'", "case")


# -- 3. report: wrong types, corrupt files, escaping ---------------------------------------------


@pytest.mark.parametrize(
    ("name", "path", "value"),
    [
        ("evaluation.json", ("scenario", "n_zones"), "five"),
        ("evaluation.json", ("scenario",), [1, 2]),
        ("evaluation.json", ("controllers",), ["module"]),
        ("evaluation.json", ("controllers", "module", "description"), 3),
        ("evaluation.json", ("metrics", "force_source"), "guessed"),
        ("evaluation.json", ("scenario", "zones", 0, "name"), "a|b"),
        ("summary.json", ("rows", 0, "n_episodes"), "6"),
        ("summary.json", ("rows", 0, "controller"), 7),
        ("summary.json", ("rows",), {"controller": "module"}),
        ("summary.json", ("rows", 0, "no_such_field"), 1),
        ("metrics.json", (0, "settled"), "yes"),
        ("metrics.json", (0, "zone"), "<b>x</b>"),
        ("metrics.json", (0,), [1, 2]),
        ("demo.json", ("step_times_s",), [1.0, 2.0]),
        ("demo.json", ("quick",), "no"),
        ("models.json", ("zones", 0, "a"), "1.0"),
        ("models.json", ("zones", 0), ["soft"]),
        ("models.json", ("zones", 0, "metadata"), [1]),
    ],
)
def test_report_refuses_wrong_types_naming_the_file_and_field(good: Good, tmp_path: Path, name: str,
                                                               path: tuple[Any, ...], value: Any, capsys,
                                                               monkeypatch) -> None:
    folder = _report_copy(good, tmp_path)
    write_json_with(folder / name, folder / name, path, value=value)
    code, _, err = run_cli(["report", folder], capsys, monkeypatch)
    field = str(path[-1]) if not isinstance(path[-1], int) else ""
    assert_one_line_error(code, err, name, field)
    assert not (folder / "report.md").exists()


@pytest.mark.parametrize("name", ["evaluation.json", "summary.json", "metrics.json", "demo.json", "models.json"])
@pytest.mark.parametrize("content", [b'{"schema_version": 1, "rows": [', b"", b"\xff\xfe not text"],
                         ids=["truncated", "empty", "binary"])
def test_report_names_a_corrupt_json_file(good: Good, tmp_path: Path, name: str, content: bytes, capsys,
                                          monkeypatch) -> None:
    folder = _report_copy(good, tmp_path)
    (folder / name).write_bytes(content)
    code, _, err = run_cli(["report", folder], capsys, monkeypatch)
    assert_one_line_error(code, err, name, "not valid JSON")
    assert "nothing to report" not in err


def test_report_names_a_corrupt_file_even_when_it_is_the_only_one(tmp_path: Path, capsys, monkeypatch) -> None:
    (tmp_path / "models.json").write_text("{not json")
    code, _, err = run_cli(["report", tmp_path], capsys, monkeypatch)
    assert_one_line_error(code, err, "models.json", "not valid JSON")


def test_report_escapes_strings_from_the_files(good: Good, tmp_path: Path, capsys, monkeypatch) -> None:
    folder = _report_copy(good, tmp_path)
    hostile = "<script>alert(1)</script> | *bold* [link](http://x) \u202e\n# heading"
    write_json_with(folder / "evaluation.json", folder / "evaluation.json", ("scenario", "name"), value=hostile)
    write_json_with(folder / "evaluation.json", folder / "evaluation.json",
                    ("controllers", "module", "description"), value=hostile)
    figures = folder / "figures"
    figures.mkdir()
    (figures / "fig9_a|b<i>(x).png").write_bytes(b"\x89PNG\r\n\x1a\n")
    code, _, err = run_cli(["report", folder], capsys, monkeypatch)
    assert code == 0, err
    text = (folder / "report.md").read_text()
    assert "<script>" not in text and "&lt;script&gt;" in text
    assert "\u202e" not in text and "\\u202e" in text
    assert "\\| \\*bold\\* \\[link\\]" in text
    assert "\n# heading" not in text
    assert "](figures/fig9_a%7Cb%3Ci%3E%28x%29.png)" in text
    assert "a\\|b&lt;i&gt;" in text  # the caption
    table = [ln for ln in text.splitlines() if ln.startswith("| soft |")]
    assert len(table) == 1 and table[0].count("|") == 9  # the models table: 8 cells, unbroken


# -- 5. policies.npz ----------------------------------------------------------------------------------


def _npz_with(good: Good, dest: Path, **changes: Any) -> Path:
    with np.load(good.policies) as npz:
        arrays = {k: npz[k] for k in npz.files}
    for k, v in changes.items():
        if callable(v):
            arrays[k] = v(arrays[k])
        elif v is None:
            del arrays[k]
        else:
            arrays[k] = v
    np.savez(dest, **arrays)
    return dest


def _at(value: float, index: tuple[int, ...] = (0,)) -> Any:
    def change(a: np.ndarray) -> np.ndarray:
        a = a.astype(float).copy()
        a[index] = value
        return a
    return change


@pytest.mark.parametrize(
    ("changes", "needles"),
    [
        ({"model_a": _at(np.nan)}, ["'model_a'", "non-finite"]),
        ({"model_b": _at(np.inf, (1,))}, ["'model_b'", "non-finite"]),
        ({"model_a": _at(1e300)}, ["zone 'soft'", "model_a"]),
        ({"model_b": _at(-1e5)}, ["zone 'soft'", "model_b"]),
        ({"model_b": _at(165.0)}, ["zone 'soft'", "increase"]),
        ({"kp": _at(-0.5, (0, 0, 3))}, ["'kp'", "negative"]),
        ({"kp": _at(np.nan, (1, 1, 1))}, ["'kp'", "non-finite"]),
        ({"kp": _at(50.0, (0, 0, 0))}, ["'kp'", "outside kp_grid"]),
        ({"kp": lambda a: a[:, :, :-1]}, ["'kp'", "shape"]),
        ({"cost_to_go": _at(np.inf, (0, 1, 2))}, ["'cost_to_go'", "non-finite"]),
        ({"x_m": _at(np.nan, (3,))}, ["'x_m'", "non-finite"]),
        ({"x_m": lambda a: a[::-1].copy()}, ["'x_m'"]),
        ({"references_N": _at(-5.0)}, ["'references_N'"]),
        ({"references_N": lambda a: a.astype(complex)}, ["'references_N'", "complex"]),
        ({"iterations": lambda a: a.astype(float)}, ["'iterations'", "float64"]),
        ({"iterations": lambda a: -a}, ["'iterations'", "negative"]),
        ({"converged": lambda a: a.astype(float)}, ["'converged'"]),
        ({"stop_reason": lambda a: np.full(a.shape, "gave up")}, ["'stop_reason'", "'gave up'"]),
        ({"bellman_residual": _at(np.nan, (0, 0))}, ["'bellman_residual'", "non-finite"]),
        ({"settings_json": np.array('{"solver": {"time_step_s": NaN}}')}, ["settings_json", "solver.time_step_s"]),
        ({"settings_json": np.array('{"solver": {"time_step_s": "fast"}}')}, ["settings_json.solver.time_step_s"]),
        ({"settings_json": np.array("[1, 2]")}, ["settings_json", "object"]),
        ({"settings_json": np.array("{")}, ["settings_json", "not valid JSON"]),
        ({"schema_version": np.float64(1.7)}, ["schema_version", "1.7"]),
        ({"schema_version": np.float64(np.nan)}, ["schema_version", "nan"]),
        ({"schema_version": np.int64(2)}, ["schema_version 2"]),
        ({"model_c": None}, ["missing arrays: model_c"]),
        ({"zones": np.array(["soft", "soft"])}, ["'zones'", "twice"]),
        ({"zones": np.array([1, 2])}, ["'zones'", "zone names"]),
    ],
    ids=lambda v: "-".join(v) if isinstance(v, dict) else None,
)
def test_policies_npz_is_validated_on_load_naming_file_and_array(good: Good, tmp_path: Path, changes: dict,
                                                                   needles: list[str], capsys, monkeypatch) -> None:
    bad = _npz_with(good, tmp_path / "policies.npz", **changes)
    for args in (train_cmd(good, bad, tmp_path),
                 ["run", "--gain", f"tabular:{bad}", "--reference-N", "5", "--duration-s", "0.2",
                  "--out", tmp_path / "run"]):
        code, _, err = run_cli(args, capsys, monkeypatch)
        assert_one_line_error(code, err, "policies.npz", *needles)


def test_a_bad_zone_name_for_a_tabular_gain_is_one_line(good: Good, tmp_path: Path, capsys, monkeypatch) -> None:
    code, _, err = run_cli(["run", "--gain", f"tabular:{good.policies}@../x\u202e", "--reference-N", "5",
                            "--duration-s", "0.2", "--out", tmp_path / "run"], capsys, monkeypatch)
    assert_one_line_error(code, err, "'../x\\u202e'")
    with pytest.raises(InputError, match=r"zone name '\.\./x'"):
        load_policies(good.policies).zone_index("../x")


# -- 5. module.json and learned_gain.json: more than numbers -------------------------------------------


@pytest.mark.parametrize(
    ("path", "value", "needles"),
    [
        (("kp_range_m_N_s",), [-1.0, 0.02], ["kp_min"]),
        (("kp_range_m_N_s",), [0.0, 1e9], ["kp_max"]),
        (("normalization", "feature_std"), [1e-320, 1.0, 1.0], ["normalization"]),
        (("normalization", "kp_scale_m_N_s"), 1e308, ["kp_scale"]),
        (("feature_range", "min"), [1e5, 0.0, 0.0], ["feature range"]),
        (("training", "tissue_offset_N"), "1 N", ["training.tissue_offset_N"]),
        (("training", "tissue_offset_N"), -3.0, ["training.tissue_offset_N"]),
        (("training", "source"), ["x"], ["training.source"]),
        (("evaluation", "zones", 0, "zone"), "a/b", ["evaluation.zones[0].zone"]),
        (("layers",), {"weights": []}, ["layers"]),
        (("layers", 0, "weights"), "[[0.0]]", ["layers[0].weights"]),
    ],
)
def test_module_json_is_validated_naming_the_field(good: Good, tmp_path: Path, path: tuple[Any, ...], value: Any,
                                                   needles: list[str], capsys, monkeypatch) -> None:
    bad = write_json_with(good.module, tmp_path / "module.json", path, value=value)
    code, _, err = run_cli(run_module_cmd(good, bad, tmp_path), capsys, monkeypatch)
    assert_one_line_error(code, err, "module.json", *needles)


@pytest.mark.parametrize(
    ("path", "value", "needles"),
    [
        (("output", "g_max"), 5.0, ["g_max"]),
        (("output", "g_max"), "1", ["output.g_max"]),
        (("training", "presses_simulated"), -4, ["training.presses_simulated"]),
        (("training", "train_s"), "long", ["training.train_s"]),
        (("training", "config"), [], ["training.config"]),
        (("layers", 0, "bias"), [0.0, 1.0], ["layers[0].bias"]),
    ],
)
def test_learned_gain_json_is_validated_naming_the_field(good: Good, tmp_path: Path, path: tuple[Any, ...],
                                                         value: Any, needles: list[str], capsys,
                                                         monkeypatch) -> None:
    bad = write_json_with(good.learned, tmp_path / "learned_gain.json", path, value=value)
    code, _, err = run_cli(run_learned_cmd(good, bad, tmp_path), capsys, monkeypatch)
    assert_one_line_error(code, err, "learned_gain.json", *needles)


# -- 5. TOML: scenario, solve and train configs ----------------------------------------------------------

TOML_TARGETS = {
    # name: (file name, TOML text with {v} for the value, key named in the message, command)
    "scenario float": ("arm.toml", "[robot]\nperiod_s = {v}\n[[zones]]\n" + ONE_ZONE, "period_s", "collect"),
    "scenario int": ("arm.toml", "[sensor]\ndelay_steps = {v}\n[[zones]]\n" + ONE_ZONE, "delay_steps", "collect"),
    "scenario force_model": ("arm.toml", "[[zones]]\nname = \"z\"\nforce_model = { a = {v}, b = -165.0, c = -1.0 }\n",
                             "[force_model] a = ", "collect"),
    "scenario list": ("arm.toml", "[test]\nreferences_N = [5.0, {v}]\n[[zones]]\n" + ONE_ZONE, "references_N[1]",
                      "collect"),
    "scenario controller": ("arm.toml", "[controller]\nf_min_N = {v}\n[[zones]]\n" + ONE_ZONE, "f_min_N", "run"),
    "solve float": ("solve.toml", "[grid]\nx_max_m = {v}\n", "x_max_m", "solve"),
    "solve int": ("solve.toml", "[solver]\nmax_iterations = {v}\n", "max_iterations", "solve"),
    "solve list": ("solve.toml", "[solver]\nreferences_N = [5.0, {v}]\n", "references_N[1]", "solve"),
    "train float": ("train.toml", "learning_rate = {v}\n", "learning_rate", "train"),
    "train int": ("train.toml", "epochs = {v}\n", "epochs", "train"),
    "train list": ("train.toml", "hidden = [6, {v}]\n", "hidden[1]", "train"),
}


def _toml_cmd(kind: str, good: Good, path: Path, tmp: Path) -> list:
    if kind == "collect":
        return ["collect", "--scenario", path, "--out", tmp / "out", "--trials", "1"]
    if kind == "run":
        return ["run", "--scenario", path, "--gain", "fixed:0.002", "--reference-N", "5", "--duration-s", "0.2",
                "--out", tmp / "run"]
    if kind == "solve":
        return ["solve", good.models, "--out", tmp / "p.npz", "--config", path, "--no-plot"]
    return ["train", good.policies, "--out", tmp / "m.json", "--config", path]


@pytest.mark.parametrize("literal", list(BAD_TOML_NUMBERS.values()), ids=list(BAD_TOML_NUMBERS))
@pytest.mark.parametrize("target", list(TOML_TARGETS), ids=[t.replace(" ", "-") for t in TOML_TARGETS])
def test_bad_numbers_in_toml_configs_are_one_line_naming_file_and_key(good: Good, tmp_path: Path, target: str,
                                                                       literal: str, capsys, monkeypatch) -> None:
    name, text, key, kind = TOML_TARGETS[target]
    path = tmp_path / name
    path.write_text(text.replace("{v}", literal))
    code, _, err = run_cli(_toml_cmd(kind, good, path, tmp_path), capsys, monkeypatch)
    assert_one_line_error(code, err, name, key)
    assert "not valid TOML" not in err
    assert "digits" in err if literal.startswith("1000") else True, err
    assert "0" * 30 not in err  # a 400-digit integer is described, not printed


def test_an_integer_too_long_for_python_to_read_is_a_one_line_toml_error(good: Good, tmp_path: Path, capsys,
                                                                         monkeypatch) -> None:
    path = tmp_path / "solve.toml"
    path.write_text("[solver]\nmax_iterations = " + "9" * 5000 + "\n")
    code, _, err = run_cli(_toml_cmd("solve", good, path, tmp_path), capsys, monkeypatch)
    assert_one_line_error(code, err, "solve.toml", "not valid TOML")


def test_a_tissue_law_in_the_scenario_is_checked_for_plausibility(tmp_path: Path, capsys, monkeypatch) -> None:
    path = tmp_path / "arm.toml"
    path.write_text('[[zones]]\nname = "z"\nforce_model = { a = 1e300, b = -165.0, c = -1e300 }\n')
    code, _, err = run_cli(["collect", "--scenario", path, "--out", tmp_path / "out"], capsys, monkeypatch)
    assert_one_line_error(code, err, "arm.toml", "zone 'z'", "force_model.a")


# -- 6. a section's own check names the section once -------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "section", "needle"),
    [
        ("[grid]\nx_min_m = 0.5\nx_max_m = 0.1\n", "[grid]", "x_max_m = 0.1 must be greater"),
        ("[grid]\nkp_min = 0.5\nkp_max = 0.1\n", "[grid]", "kp_max = 0.1 must be greater"),
        ("[solver]\nreferences_N = [5.0, 4.0]\n", "[solver]", "strictly increasing"),
        ("[solver]\nreferences_N = []\n", "[solver]", "must not be empty"),
    ],
)
def test_a_section_check_names_its_section_once(good: Good, tmp_path: Path, text: str, section: str, needle: str,
                                                capsys, monkeypatch) -> None:
    path = tmp_path / "solve.toml"
    path.write_text(text)
    code, _, err = run_cli(_toml_cmd("solve", good, path, tmp_path), capsys, monkeypatch)
    assert_one_line_error(code, err, f"solve.toml: {section} ", needle)
    assert err.count(section) == 1, err


# -- the reference profile (`run --profile`) ------------------------------------------------------------


@pytest.mark.parametrize(
    ("row", "needle"),
    [("1,nan", "reference_N"), ("1,1e400", "reference_N"), ("1," + "9" * 400, "reference_N"), ("1e400,6", "time_s"),
     ("nan,6", "time_s"), ("1,heavy", "must be numbers")],
)
def test_the_reference_profile_refuses_bad_numbers(tmp_path: Path, row: str, needle: str, capsys,
                                                   monkeypatch) -> None:
    path = tmp_path / "steps.csv"
    path.write_text(f"time_s,reference_N\n0,5\n{row}\n")
    code, _, err = run_cli(["run", "--gain", "fixed:0.002", "--profile", path, "--duration-s", "0.2",
                            "--out", tmp_path / "run"], capsys, monkeypatch)
    assert_one_line_error(code, err, "steps.csv", needle)


def test_solve_refuses_a_model_that_overflows_on_the_grid_of_its_config(tmp_path: Path, capsys,
                                                                        monkeypatch) -> None:
    models = save_models(tmp_path / "models.json", [ZoneModel("steep", TissueModel(0.01, -720.0, -0.01))])
    config = tmp_path / "far.toml"
    config.write_text("[grid]\nx_max_m = 1.0\nx_points = 101\nkp_points = 50\n[solver]\nreferences_N = [5.0]\n")
    code, _, err = run_cli(["solve", models, "--out", tmp_path / "p.npz", "--config", config, "--no-plot"], capsys,
                           monkeypatch)
    assert_one_line_error(code, err, "zone 'steep'", "x_max_m")


def test_a_folder_given_as_the_reference_profile_says_so(tmp_path: Path, capsys, monkeypatch) -> None:
    folder = tmp_path / "steps.csv"
    folder.mkdir()
    code, _, err = run_cli(["run", "--gain", "fixed:0.002", "--profile", folder, "--out", tmp_path / "run"], capsys,
                           monkeypatch)
    assert_one_line_error(code, err, "steps.csv", "folder")


def test_baselines_from_an_evaluation_whose_controller_table_is_not_an_object(tmp_path: Path) -> None:
    from adaptforce.errors import InputError
    from adaptforce.evaluation import load_tuned_baselines

    ev = tmp_path / "evaluation.json"
    ev.write_text('{"schema_version": 1, "controllers": {"fixed_pi": "fast", "smith": {"margin": 1.0}}}')
    with pytest.raises(InputError, match=r"evaluation.json: controllers.fixed_pi must be an object, not str"):
        load_tuned_baselines(ev)


def test_a_path_with_a_newline_is_still_one_line(tmp_path: Path, capsys, monkeypatch) -> None:
    bad = tmp_path / "two\nlines.json"
    code, _, err = run_cli(["solve", bad, "--out", tmp_path / "p.npz"], capsys, monkeypatch)
    assert_one_line_error(code, err, "two\\nlines.json")
