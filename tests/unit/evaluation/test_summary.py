"""evaluation.summary: the summary table's splits and worst cases, the goal table, the markdown."""

from __future__ import annotations

import pytest

from adaptforce.evaluation.summary import goal_table, summarize, summary_markdown


def _rec(controller: str, modeled: bool, settle: float | None, overshoot: float = 0.1, rmse: float = 0.1,
         retracts: int = 0) -> dict:
    return {
        "controller": controller, "zone": "z", "modeled": modeled, "reference_N": 5.0, "seed": 0,
        "contact_time_s": 0.5, "settling_time_s": settle, "overshoot_N": overshoot,
        "steady_state_rmse_N": rmse, "peak_force_N": 5.0 + overshoot, "retract_count": retracts,
        "settled": settle is not None,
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
