"""The readers' defences, one function at a time: the zone-name rule, strict JSON, the TOML value
checks, the plausibility of a tissue law, Markdown escaping, the NPZ schema version. The same
classes through the CLI are in ``tests/integration/test_hostile_files_cli.py``."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from adaptforce import config
from adaptforce.artifacts import check_input_file, parse_json_text, read_json, read_npz, write_npz
from adaptforce.config import (
    MAX_TISSUE_FORCE_N,
    ScenarioConfig,
    ZoneConfig,
    force_law_problem,
    from_mapping,
    join_where,
    load_scenario,
)
from adaptforce.errors import ArtifactError, InputError
from adaptforce.names import MAX_ZONE_NAME_CHARS, ZONE_NAME_RULE, check_zone_name, quote, zone_name_problem
from adaptforce.report import md_text
from adaptforce.value_iteration import GridConfig, SolveConfig

# -- the zone-name rule ---------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["forearm_volar", "a", "Z9", "upper-arm.left", "x" * MAX_ZONE_NAME_CHARS,
                                  "_hidden_not", "1", "console", "com10", "nul_zone"])
def test_good_zone_names_pass(name: str) -> None:
    assert zone_name_problem(name) is None
    assert check_zone_name(name, where="test") == name


@pytest.mark.parametrize(
    ("name", "reason"),
    [
        ("", "empty"),
        ("x" * (MAX_ZONE_NAME_CHARS + 1), "longer than 64"),
        (".", "starts with '.'"),
        ("..", "starts with '.'"),
        (".z", "starts with '.'"),
        ("a/b", "'/'"),
        ("a\\b", "'\\\\'"),
        ("a b", "' '"),
        ("a\x00b", "'\\x00'"),
        ("a\nb", "'\\n'"),
        ("a\rb", "'\\r'"),
        ("a\u202eb", "U+202E"),
        ("a\u2066b", "U+2066"),
        ("a\u200db", "U+200D"),  # a format character (Cf)
        ("a\u0085b", "U+0085"),  # a control character (Cc) beyond ASCII
        ("caf\u00e9", "U+00E9"),
        ("a:b", "':'"),
        ("a*b", "'*'"),
        ("CON", "Windows"),
        ("nul.csv", "Windows"),
        ("Lpt9", "Windows"),
        (None, "must be a string"),
        (3, "must be a string"),
    ],
)
def test_bad_zone_names_are_refused_with_the_reason_and_the_rule(name: object, reason: str) -> None:
    problem = zone_name_problem(name)
    assert problem is not None and reason in problem
    with pytest.raises(ArtifactError) as err:
        check_zone_name(name, where="f.json: zones[0].name", error=ArtifactError)
    message = str(err.value)
    assert message.startswith("f.json: zones[0].name: ") and "\n" not in message
    if isinstance(name, str):
        assert ZONE_NAME_RULE in message
        assert not any(ch in message for ch in "\x00\r\u202e\u2066\u200d\u0085")  # escaped, not raw


def test_quote_escapes_and_cuts() -> None:
    assert quote("a\u202eb") == "'a\\u202eb'"
    long = quote("z" * 300)
    assert long.endswith("(300 characters)") and len(long) < 70
    assert quote(10**400).endswith("characters)") and len(quote(10**400)) < 200


def test_the_scenario_zone_lookup_checks_the_name_first() -> None:
    scen = load_scenario()
    with pytest.raises(InputError, match="--zone: zone name 'a/b' contains '/'"):
        scen.zone("a/b")
    with pytest.raises(InputError, match="no zone named 'knee'"):
        scen.zone("knee")


def test_zone_config_refuses_a_bad_name_also_from_python() -> None:
    good = load_scenario().zones[0]
    with pytest.raises(InputError, match=r"zone name '\.\.'"):
        dataclasses.replace(good, name="..")


def test_scenario_zone_names_may_not_differ_only_in_case() -> None:
    scen = load_scenario()
    other = dataclasses.replace(scen.zones[0], name=scen.zones[0].name.upper())
    with pytest.raises(InputError, match="differ only in case"):
        dataclasses.replace(scen, zones=(*scen.zones, other))


# -- strict JSON -----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "where", "reason"),
    [
        ('{"a": NaN}', "a:", "NaN is not a number"),
        ('{"a": [1, {"b": Infinity}]}', "a[1].b:", "Infinity"),
        ('[-Infinity]', "[0]:", "-Infinity"),
        ('{"a": 1e400}', "a:", "overflows a float"),
        ('{"a": -1e309}', "a:", "overflows a float"),
        ('{"a": ' + "1" + "0" * 400 + "}", "a:", "401 digits"),
        ('{"a": 9223372036854775808}', "a:", "64 bits"),
        ('{"a": ' + "9" * 5000 + "}", "a:", "5000 digits"),  # beyond Python's int-string limit too
        ('{"a": 1, "a": 2}', "a:", "appears twice"),
        ('NaN', "the top level:", "NaN"),
    ],
)
def test_strict_json_refuses_what_python_accepts_naming_the_path(text: str, where: str, reason: str) -> None:
    with pytest.raises(ArtifactError) as err:
        parse_json_text(text, source="x.json")
    message = str(err.value)
    assert message.startswith(f"x.json: {where} ") and reason in message and "\n" not in message
    assert len(message) < 300


@pytest.mark.parametrize("text", ['{"a": 9223372036854775807, "b": -9223372036854775808}', '{"x": 1e308, "y": -0.0}',
                                  '{"s": "NaN", "t": "1e400"}', "[]"])
def test_strict_json_keeps_what_is_valid(text: str) -> None:
    import json

    assert parse_json_text(text, source="x.json") == json.loads(text)


def test_strict_json_refuses_absurd_nesting_in_one_line() -> None:
    with pytest.raises(ArtifactError, match="nested too deeply"):
        parse_json_text("[" * 100_000 + "]" * 100_000, source="x.json")


@pytest.mark.parametrize(("value", "needle"), [("1.7", "1.7"), ("1.0", "1.0"), ("true", "True"), ('"1"', "'1'"),
                                               ("null", "no schema_version"), ("NaN", "NaN")])
def test_json_schema_version_must_be_the_integer(tmp_path: Path, value: str, needle: str) -> None:
    path = tmp_path / "thing.json"
    path.write_text(f'{{"schema_version": {value}}}')
    with pytest.raises(ArtifactError, match="schema_version") as err:
        read_json(path, schema_version=1, kind="thing.json")
    assert needle in str(err.value) and str(path) in str(err.value)


@pytest.mark.parametrize(("value", "needle"), [(np.float64(1.7), "1.7"), (np.float64(1.0), "1.0"),
                                               (np.float64(np.nan), "nan"), (np.bool_(True), "True"),
                                               (np.array([1, 1]), "2 values")])
def test_npz_schema_version_must_be_one_integer(tmp_path: Path, value: object, needle: str) -> None:
    path = write_npz(tmp_path / "p.npz", schema_version=value, kp=np.zeros(1))
    with pytest.raises(ArtifactError, match="schema_version") as err:
        read_npz(path, required=["kp"], schema_version=1, kind="policies.npz")
    assert needle in str(err.value)


def test_a_folder_or_a_missing_file_is_said_to_be_so(tmp_path: Path) -> None:
    with pytest.raises(ArtifactError, match=r"is a folder, not a models\.json"):
        read_json(tmp_path, kind="models.json")
    with pytest.raises(ArtifactError, match=r"models\.json not found"):
        read_json(tmp_path / "nope.json", kind="models.json")
    with pytest.raises(InputError, match="is a folder, not a TOML file"):
        check_input_file(tmp_path, kind="TOML file", error=InputError)


# -- TOML values -------------------------------------------------------------------------------------


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf, 10**400, -(10**400)])
def test_config_numbers_refuse_nan_inf_and_huge_integers(value: float) -> None:
    for data, key in (({"grid": {"x_max_m": value}}, "x_max_m"), ({"solver": {"max_iterations": value}},
                                                                    "max_iterations"),
                      ({"solver": {"references_N": [5.0, value]}}, "references_N[1]")):
        with pytest.raises(InputError) as err:
            from_mapping(SolveConfig, data, where="solve.toml:")
        message = str(err.value)
        assert message.startswith("solve.toml: [") and key in message and "\n" not in message
        assert len(message) < 200


def test_an_integer_field_without_upper_bound_still_refuses_one_beyond_64_bits() -> None:
    with pytest.raises(InputError, match=r"seeds\[0\] = an integer of about 401 digits .* fit in 64 bits"):
        from_mapping(config.TestConfig, {"seeds": [10**400]}, where="[test]")
    assert from_mapping(config.TestConfig, {"seeds": [2**62]}).seeds == (2**62,)


@pytest.mark.parametrize(
    ("where", "message", "joined"),
    [
        ("solve.toml: [grid]", "[grid] x_max_m = 0.1 must be", "solve.toml: [grid] x_max_m = 0.1 must be"),
        ("solve.toml: [grid]", "x_max_m = 0.1", "solve.toml: [grid] x_max_m = 0.1"),
        ("solve.toml:", "[solver] references_N", "solve.toml: [solver] references_N"),
        ("", "[grid] x", "[grid] x"),
        ("a.toml: [robot]", "a.toml: [robot] period_s", "a.toml: [robot] period_s"),
    ],
)
def test_join_where_says_a_section_once(where: str, message: str, joined: str) -> None:
    assert join_where(where, message) == joined


def test_a_section_check_through_from_mapping_names_the_section_once() -> None:
    with pytest.raises(InputError) as err:
        from_mapping(SolveConfig, {"grid": {"x_min_m": 0.5, "x_max_m": 0.1}}, where="solve.toml:")
    assert str(err.value).count("[grid]") == 1
    with pytest.raises(InputError, match=r"^\[grid\] x_max_m"):  # from Python, alone, it still names it
        GridConfig(x_min_m=0.5, x_max_m=0.1)


# -- the plausibility of a tissue law ------------------------------------------------------------


@pytest.mark.parametrize(("a", "b", "c"), [(1.0, -165.0, -1.0), (1.5, -220.0, -1.5), (0.17, -1000.0, -0.17)])
def test_tissue_laws_of_arms_and_gels_are_plausible(a: float, b: float, c: float) -> None:
    assert force_law_problem(a, b, c, 0.005, max_force_N=MAX_TISSUE_FORCE_N) is None


@pytest.mark.parametrize(
    ("a", "b", "c", "depth", "starts"),
    [
        (math.nan, -165.0, -1.0, 0.02, "a = nan"),
        (1.0, math.inf, -1.0, 0.02, "b = inf"),
        (1.0, 165.0, -1.0, 0.02, "a, b"),
        (1e300, -165.0, -1.0, 0.02, "a = 1e+300"),
        (-1.0, 165.0, 1e300, 0.02, "c = 1e+300"),
        (1.0, -1e5, -1.0, 0.02, "b = -100000"),
        (1e308, -165.0, -1e308, 0.02, "a = 1e+308"),
        (1e300, -165.0, -1e300, 0.02, "a = 1e+300"),
        (1e-300, -165.0, 0.0, 0.02, "a = 1e-300"),
        (1e-13, -165.0, 7.0, 0.02, "a = 1e-13"),
        (1.0, -165.0, -1.0, 0.2, "b = -165"),  # fine to 20 mm, 1e14 N at 20 cm
    ],
)
def test_implausible_tissue_laws_name_the_field_to_fix(a: float, b: float, c: float, depth: float,
                                                       starts: str) -> None:
    problem = force_law_problem(a, b, c, depth, max_force_N=MAX_TISSUE_FORCE_N)
    assert problem is not None and problem.startswith(starts), problem


def test_scenario_zones_are_checked_on_the_depths_the_simulator_presses() -> None:
    scen = load_scenario()
    steep = dataclasses.replace(scen.zones[0], force_model=dataclasses.replace(scen.zones[0].force_model, b=-3e4))
    with pytest.raises(InputError, match=r"zone 'forearm_volar'\): force_model\.b = -30000: exp"):
        ScenarioConfig(zones=(steep,), safety=scen.safety, indentation=scen.indentation)
    assert isinstance(scen.zones[0], ZoneConfig)


# -- Markdown escaping -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "shown"),
    [
        ("forearm_volar", "forearm_volar"),
        ("a|b", "a\\|b"),
        ("<script>", "&lt;script&gt;"),
        ("a & b", "a &amp; b"),
        ("*x*", "\\*x\\*"),
        ("_x_", "\\_x\\_"),
        ("[l](u)", "\\[l\\](u)"),
        ("`code`", "\\`code\\`"),
        ("line\nbreak", "line\\\\u000abreak"),  # shown as line\u000abreak
        ("bidi\u202ex", "bidi\\\\u202ex"),
        ("back\\slash", "back\\\\slash"),
    ],
)
def test_md_text_escapes_markdown_and_html(text: str, shown: str) -> None:
    assert md_text(text) == shown


def test_md_text_keeps_a_table_row_one_row() -> None:
    cell = md_text("a|b\n|c|")
    assert "\n" not in cell and cell.count("|") == cell.count("\\|")


# -- the module: the folded layers -------------------------------------------------------------------


def test_a_module_whose_folded_weights_overflow_is_refused() -> None:
    from adaptforce.adaptation import AdaptationModule

    kwargs = dict(weights=(np.ones((3, 1)),), biases=(np.ones(1),), feature_mean=np.zeros(3),
                  feature_std=np.ones(3), kp_scale=0.002, kp_min=0.0, kp_max=0.02, feature_min=np.zeros(3),
                  feature_max=np.full(3, 1e4), training={"settings": {}, "final_losses": {"mse": 0.0}})
    AdaptationModule(**kwargs)
    with pytest.raises(ArtifactError, match="layer 0: folding the normalization"):
        AdaptationModule(**{**kwargs, "feature_std": np.array([1e-320, 1.0, 1.0])})
    with pytest.raises(ArtifactError, match=r"kp_scale must be"):
        AdaptationModule(**{**kwargs, "kp_scale": 1e300})


# -- the solve config: a law that is fine on its fit but not on the grid -------------------------------


def test_solve_config_refuses_a_model_that_overflows_on_its_depth_grid() -> None:
    from adaptforce.tissue import TissueModel, ZoneModel

    zones = [ZoneModel("steep", TissueModel(0.01, -720.0, -0.01))]  # 1.4e4 N at 20 mm: a stiff gel
    SolveConfig().check_models(zones)
    far = from_mapping(SolveConfig, {"grid": {"x_max_m": 1.0}})
    with pytest.raises(InputError, match=r"zone 'steep': b = -720: exp.*x_max_m = 1 m"):
        far.check_models(zones)
