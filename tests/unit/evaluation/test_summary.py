"""evaluation.summary: the summary table's splits and worst cases, the goal table, the markdown, the headline."""

from __future__ import annotations

import math

import pytest

from adaptforce.evaluation.summary import (
    GOALS,
    HEADLINE_MARKER,
    LIMIT_GOALS,
    SummaryRow,
    goal_markdown,
    goal_table,
    headline,
    headline_markdown,
    summarize,
    summary_markdown,
)


def _rec(controller: str, modeled: bool, settle: float | None, overshoot: float = 0.1, rmse: float = 0.1,
         retracts: int = 0, t_lb: float | None = None, regulate: int = 0, cap: int = 0, floor: int = 0,
         clip: int = 0) -> dict:
    ratio = settle / t_lb if settle is not None and t_lb else None
    return {
        "controller": controller, "zone": "z", "modeled": modeled, "reference_N": 5.0, "seed": 0,
        "contact_time_s": 0.5, "settling_time_s": settle, "overshoot_N": overshoot,
        "steady_state_rmse_N": rmse, "peak_force_N": 5.0 + overshoot, "retract_count": retracts,
        "settled": settle is not None, "force_source": "true", "t_lb_s": t_lb, "settle_over_t_lb": ratio,
        "regulate_periods": regulate, "cap_periods": cap, "floor_periods": floor, "clip_periods": clip,
    }


def test_summary_splits_and_worst_cases() -> None:
    recs = [
        _rec("a", True, 0.2), _rec("a", True, 0.4, overshoot=0.8), _rec("a", False, 0.9, rmse=0.35),
        _rec("b", True, None, retracts=1), _rec("b", False, 0.3),
    ]
    rows = {(r.controller, r.split): r for r in summarize(recs)}
    a_all = rows[("a", "all")]
    assert a_all.n_episodes == 3 and a_all.settling_median_s == pytest.approx(0.4)
    assert a_all.settling_worst_s == pytest.approx(0.9)
    assert a_all.overshoot_worst_N == pytest.approx(0.8)
    assert rows[("a", "modeled")].settling_worst_s == pytest.approx(0.4)
    assert rows[("a", "unseen")].steady_state_rmse_worst_N == pytest.approx(0.35)
    b_all = rows[("b", "all")]
    assert b_all.settling_worst_s is None and b_all.n_unsettled == 1 and b_all.retract_count == 1
    assert b_all.settling_median_s is None  # one of two never settled: the median is infinite
    goals = {g["controller"]: g for g in goal_table(list(rows.values()))}
    assert not goals["a"]["SS RMS worst"]["pass"] and goals["a"]["settling worst"]["pass"]
    assert not goals["b"]["retracts"]["pass"] and not goals["b"]["all_pass"]
    md = summary_markdown(list(rows.values()))
    assert "never (1/2)" in md and md.count("\n") == 2 + len(rows)


def test_limit_row_counts_unsettled_as_infinite_and_skips_unknown_bounds() -> None:
    recs = [
        _rec("a", True, 0.3, t_lb=0.2),   # 1.5
        _rec("a", True, 0.5, t_lb=0.25),  # 2.0
        _rec("a", False, 0.2, t_lb=0.2),  # 1.0
        _rec("a", False, 0.1, t_lb=0.0),  # contact already in band: no ratio, left out
        _rec("b", True, None, t_lb=0.2), _rec("b", True, 0.4, t_lb=0.2), _rec("b", False, 0.3, t_lb=0.1),
        _rec("hw", True, 0.3),  # a real arm: no bound at all
    ]
    rows = {(r.controller, r.split): r for r in summarize(recs)}
    a = rows[("a", "all")]
    assert a.n_t_lb == 3
    assert a.settle_over_t_lb_median == pytest.approx(1.5) and a.settle_over_t_lb_worst == pytest.approx(2.0)
    b = rows[("b", "all")]
    # ratios {inf, 2.0, 3.0}: median 3.0, worst infinite (None).
    assert b.settle_over_t_lb_median == pytest.approx(3.0) and b.settle_over_t_lb_worst is None
    assert rows[("b", "modeled")].settle_over_t_lb_median is None  # {inf, 2.0}: median infinite
    hw = rows[("hw", "all")]
    assert hw.n_t_lb == 0 and hw.settle_over_t_lb_median is None
    goals = {g["controller"]: g for g in goal_table(list(rows.values()))}
    assert goals["a"]["settle/t_lb median"] == {"value": pytest.approx(1.5), "limit": 1.2, "pass": False}
    assert goals["a"]["settle/t_lb worst"]["pass"]  # 2.0 ≤ 2.5
    assert goals["b"]["settle/t_lb worst"] == {"value": None, "limit": 2.5, "pass": False}  # never
    assert goals["hw"]["settle/t_lb median"]["pass"] is None  # unknown: neither PASS nor FAIL
    md = summary_markdown(list(rows.values()))
    assert "| hw | all | 1 |" in md and "| – | – |" in md  # unknown bound shown as –, not "never"


def test_override_shares_per_split() -> None:
    recs = [_rec("m", True, 0.3, regulate=100, cap=10, floor=5), _rec("m", False, 0.3, regulate=300, clip=30),
            _rec("pi", True, 0.3)]  # no REGULATE periods counted
    rows = {(r.controller, r.split): r for r in summarize(recs)}
    m = rows[("m", "all")]
    assert m.regulate_periods == 400
    assert m.override_share == pytest.approx(45 / 400)
    assert (m.cap_share, m.floor_share, m.clip_share) == pytest.approx((10 / 400, 5 / 400, 30 / 400))
    assert rows[("m", "modeled")].override_share == pytest.approx(0.15)
    assert rows[("pi", "all")].override_share is None
    goals = {g["controller"]: g for g in goal_table(list(rows.values()))}
    assert goals["m"]["overridden"] == {"value": pytest.approx(11.25), "limit": 20.0, "pass": True}
    assert goals["pi"]["overridden"]["pass"] is None
    assert "| 11.2 | 2.5 / 1.2 / 7.5 |" in summary_markdown([m])


def test_limit_goals_are_outside_all_pass() -> None:
    # Meets the five goals but settles at 3× the physical limit with 50 % overrides: all_pass stays True.
    good = summarize([_rec("g", True, 0.3, t_lb=0.1, regulate=100, cap=50)])
    (entry,) = goal_table(good)
    assert all(entry[g.name]["pass"] for g in GOALS) and entry["all_pass"]
    assert not any(entry[g.name]["pass"] for g in LIMIT_GOALS)
    # Fails a goal (a retract) while within every limit: all_pass False.
    bad = summarize([_rec("f", True, 0.3, retracts=1, t_lb=0.3, regulate=100)])
    (entry,) = goal_table(bad)
    assert not entry["all_pass"] and all(entry[g.name]["pass"] for g in LIMIT_GOALS)
    md = goal_markdown([*good, *bad]).splitlines()
    head = [c.strip() for c in md[0].strip("|").split("|")]
    assert head[6] == "all" and head[7:] == ["settle/t_lb median (≤ 1.2)", "settle/t_lb worst (≤ 2.5)",
                                             "overridden (≤ 20 %)"]
    assert md[2].endswith("| PASS | 3.00 FAIL | 3.00 FAIL | 50.0 % FAIL |")
    assert md[3].endswith("| FAIL | 1.00 PASS | 1.00 PASS | 0.0 % PASS |")
    assert "n/a" in goal_markdown(summarize([_rec("hw", True, 0.3)]))


def test_old_summary_rows_still_load() -> None:
    # A summary.json row written before the extensions: the report rebuilds SummaryRow(**row).
    old = {"controller": "a", "split": "all", "n_episodes": 1, "n_unsettled": 0, "settling_median_s": 0.3,
           "settling_worst_s": 0.3, "overshoot_worst_N": 0.1, "steady_state_rmse_median_N": 0.1,
           "steady_state_rmse_worst_N": 0.1, "retract_count": 0}
    row = SummaryRow(**old)
    assert row.n_t_lb == 0 and row.override_share is None


# -- the headline: against the strongest rule ---------------------------------------------------------


def _world() -> list[SummaryRow]:
    # smith settles fastest at the median; fixed_pi is weak (the old headline's comparison);
    # module is second on settling median, best on overshoot; cap_only ties module on retracts.
    return summarize([
        _rec("fixed_pi", True, 0.60, overshoot=0.9, rmse=0.2, t_lb=0.2),
        _rec("smith", True, 0.21, overshoot=0.5, rmse=0.1, t_lb=0.2),
        _rec("cap_only", True, 0.30, overshoot=0.4, rmse=0.05, t_lb=0.2),
        _rec("module", True, 0.24, overshoot=0.2, rmse=0.08, t_lb=0.2),
        _rec("learned_x", True, None, overshoot=3.0, rmse=0.4, t_lb=0.2, retracts=2),
    ])


def test_headline_names_the_best_and_the_ratio_to_the_best_analytic_rule() -> None:
    lines = headline(_world())
    by = {ln.split(":")[0]: ln for ln in lines}
    # 0.24 / 0.21 = 1.142857: module loses to smith, and says so.
    assert by["best on settling median"] == ("best on settling median: smith (0.21 s); module 0.24 s "
                                            "(1.14× the best analytic rule, smith): worse.")
    # Overshoot: module best; its ratio is to the best analytic rule (cap_only 0.4 N), not fixed_pi.
    assert by["best on overshoot worst"] == ("best on overshoot worst: module (0.20 N); module 0.20 N "
                                            "(0.50× the best analytic rule, cap_only): better.")
    # Retracts: ties listed; a zero reference has no ratio.
    assert by["best on retracts"] == ("best on retracts: fixed_pi, smith, cap_only, module (0); module 0 "
                                     "(the best analytic rule, fixed_pi/smith/cap_only: 0): equal.")
    # settle/t_lb median: 0.24/0.2 = 1.2 against smith's 1.05.
    assert by["best on settle/t_lb median"].startswith("best on settle/t_lb median: smith (1.05); module 1.20 ")
    assert "module against the best analytic rule: better on overshoot worst; equal on retracts; worse on " \
           "settling median, settling worst, SS RMS worst, settle/t_lb median, settle/t_lb worst." in lines
    assert "a learned row is best on 2 of 7 metrics, an analytic rule on 6 (ties count for both)." in lines
    assert not any("meets every goal" in ln for ln in lines[:-3])


def test_headline_skips_absent_rows_and_unknown_metrics() -> None:
    # Only module, no analytic rule, no bounds: the best per metric, no comparison, no limit lines.
    lines = headline(summarize([_rec("module", True, 0.3)]))
    assert lines[0] == "best on settling median: module (0.30 s)."
    assert not any("settle/t_lb" in ln or "analytic rule:" in ln for ln in lines)
    assert lines[-1] == "module meets every goal."
    assert headline([]) == []


def test_headline_markdown_starts_at_the_marker() -> None:
    text = headline_markdown(_world())
    assert text.startswith(HEADLINE_MARKER + "\n") and text.count("\n- ") == len(headline(_world()))
    assert headline_markdown([]) == ""


def test_never_is_worse_than_any_value() -> None:
    rows = summarize([_rec("smith", True, 0.5), _rec("module", True, None)])
    line = next(ln for ln in headline(rows) if ln.startswith("best on settling worst"))
    assert line == ("best on settling worst: smith (0.50 s); module never "
                    "(the best analytic rule, smith: 0.50 s): worse.")
    assert math.isinf(GOALS[1].value(next(r for r in rows if r.controller == "module" and r.split == "all")))
