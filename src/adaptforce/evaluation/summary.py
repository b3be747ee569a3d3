"""The summary table and the goals of the experiments: aggregates of ``metrics.json`` records.

:func:`summarize` makes one :class:`SummaryRow` per controller and split of zones (``modeled``,
``unseen``, ``all``); :func:`summary_markdown` and :func:`goal_markdown` write them as the
``summary.md`` and ``goals.md`` tables; :data:`GOALS` are the goals of issue 5 (a benchmark,
not a test) and :func:`headline` the plain-language comparisons of the report.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

#: The splits of the summary table, in order.
SPLITS: tuple[str, ...] = ("modeled", "unseen", "all")


@dataclass(frozen=True)
class SummaryRow:
    """Aggregate of one controller on one split of zones (``modeled``, ``unseen``, ``all``).

    Settling statistics are over all episodes: an unsettled episode makes the worst case
    ``None`` (infinite) and counts in ``n_unsettled``; the median is ``None`` if half or more
    never settled.
    """

    controller: str
    split: str
    n_episodes: int
    n_unsettled: int
    settling_median_s: float | None
    settling_worst_s: float | None
    overshoot_worst_N: float
    steady_state_rmse_median_N: float
    steady_state_rmse_worst_N: float
    retract_count: int

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def _median_with_inf(values: Sequence[float | None]) -> float | None:
    arr = np.array([math.inf if v is None else float(v) for v in values])
    med = float(np.median(arr))
    return med if math.isfinite(med) else None


def summarize(records: Sequence[Mapping[str, Any]]) -> list[SummaryRow]:
    """The summary table: one row per (controller, split), controllers in first-seen order.

    Parameters
    ----------
    records : sequence of metrics.json records (dicts with the DESIGN.md §4.4 fields)
    """
    controllers: list[str] = []
    for rec in records:
        if rec["controller"] not in controllers:
            controllers.append(rec["controller"])
    rows = []
    for name in controllers:
        mine = [r for r in records if r["controller"] == name]
        for split in SPLITS:
            sel = [r for r in mine if split == "all" or bool(r["modeled"]) == (split == "modeled")]
            if not sel:
                continue
            settle = [r["settling_time_s"] if r["settled"] else None for r in sel]
            unsettled = sum(v is None for v in settle)
            rmse = np.array([float(r["steady_state_rmse_N"]) for r in sel])
            rows.append(
                SummaryRow(
                    controller=name,
                    split=split,
                    n_episodes=len(sel),
                    n_unsettled=unsettled,
                    settling_median_s=_median_with_inf(settle),
                    settling_worst_s=None if unsettled else max(float(v) for v in settle if v is not None),
                    overshoot_worst_N=max(float(r["overshoot_N"]) for r in sel),
                    steady_state_rmse_median_N=float(np.median(rmse)),
                    steady_state_rmse_worst_N=float(np.max(rmse)),
                    retract_count=sum(int(r["retract_count"]) for r in sel),
                )
            )
    return rows


def _fmt_s(v: float | None, n_unsettled: int = 0, n: int = 0) -> str:
    if v is None:
        return f"never ({n_unsettled}/{n})" if n else "never"
    return f"{v:.2f}"


def summary_markdown(rows: Sequence[SummaryRow], *, descriptions: Mapping[str, str] | None = None) -> str:
    """The summary table as GitHub Markdown (times in s, forces in N)."""
    lines = [
        "| controller | zones | episodes | settling median [s] | settling worst [s] | overshoot worst [N] "
        "| SS RMS median [N] | SS RMS worst [N] | retracts |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r.controller} | {r.split} | {r.n_episodes} | {_fmt_s(r.settling_median_s)} "
            f"| {_fmt_s(r.settling_worst_s, r.n_unsettled, r.n_episodes)} | {r.overshoot_worst_N:.2f} "
            f"| {r.steady_state_rmse_median_N:.3f} | {r.steady_state_rmse_worst_N:.3f} | {r.retract_count} |"
        )
    text = "\n".join(lines) + "\n"
    if descriptions:
        text += "\n" + "\n".join(f"- **{k}**: {v}" for k, v in descriptions.items()) + "\n"
    return text


# --------------------------------------------------------------------------------------
# The goals of issue 5 (a benchmark, not a test)
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Goal:
    """One goal on the ``all`` split of the summary: ``value <= limit``."""

    name: str
    limit: float
    unit: str

    def value(self, row: SummaryRow) -> float:
        if self.name == "settling median":
            return math.inf if row.settling_median_s is None else row.settling_median_s
        if self.name == "settling worst":
            return math.inf if row.settling_worst_s is None else row.settling_worst_s
        if self.name == "overshoot worst":
            return row.overshoot_worst_N
        if self.name == "SS RMS worst":
            return row.steady_state_rmse_worst_N
        if self.name == "retracts":
            return float(row.retract_count)
        raise ValueError(self.name)


#: Settling within 0.5 s median and 1.0 s worst, overshoot ≤ 1 N, steady-state RMS ≤ 0.3 N
#: (read as the worst episode), no RETRACT.
GOALS: tuple[Goal, ...] = (
    Goal("settling median", 0.5, "s"),
    Goal("settling worst", 1.0, "s"),
    Goal("overshoot worst", 1.0, "N"),
    Goal("SS RMS worst", 0.3, "N"),
    Goal("retracts", 0.0, ""),
)


def goal_table(rows: Sequence[SummaryRow]) -> list[dict[str, Any]]:
    """For every controller's ``all`` row: each goal's measured value and whether it passes."""
    out = []
    for row in rows:
        if row.split != "all":
            continue
        entry: dict[str, Any] = {"controller": row.controller}
        passes = []
        for g in GOALS:
            v = g.value(row)
            ok = v <= g.limit
            passes.append(ok)
            entry[g.name] = {"value": v if math.isfinite(v) else None, "limit": g.limit, "pass": ok}
        entry["all_pass"] = all(passes)
        out.append(entry)
    return out


def format_goal_value(goal_name: str, value: float | None) -> str:
    """A goal's measured value as shown in the goal tables: ``never`` (no settling), a count of
    retracts, or a number with two decimals (s or N)."""
    if value is None:
        return "never"
    return f"{value:.0f}" if goal_name == "retracts" else f"{value:.2f}"


def goal_markdown(rows: Sequence[SummaryRow]) -> str:
    """The goal table as Markdown: measured value and PASS/FAIL per goal and controller."""
    head = "| controller | " + " | ".join(f"{g.name} (≤ {g.limit:g} {g.unit})".replace(" )", ")") for g in GOALS)
    lines = [head + " | all |", "|---|" + "---:|" * (len(GOALS) + 1)]
    for entry in goal_table(rows):
        cells = []
        for g in GOALS:
            e = entry[g.name]
            cells.append(f"{format_goal_value(g.name, e['value'])} {'PASS' if e['pass'] else 'FAIL'}")
        verdict = "PASS" if entry["all_pass"] else "FAIL"
        lines.append(f"| {entry['controller']} | " + " | ".join(cells) + f" | {verdict} |")
    return "\n".join(lines) + "\n"


def headline(rows: Sequence[SummaryRow]) -> list[str]:
    """Plain-language comparisons that answer the issue's question, from the summary rows.

    The learned module (each preset) against the fixed-gain PI on worst-case settling on the
    unseen zones, and against the analytic stiffness scheduling on every goal.
    """
    by = {(r.controller, r.split): r for r in rows}
    out: list[str] = []

    def worst(r: SummaryRow) -> str:
        return "never settles" if r.settling_worst_s is None else f"{r.settling_worst_s:.2f} s"

    def val(r: SummaryRow) -> float:
        return math.inf if r.settling_worst_s is None else r.settling_worst_s

    base = by.get(("fixed_pi", "unseen"))
    for name in ("module", "module_paper"):
        mine = by.get((name, "unseen"))
        if mine is None or base is None:
            continue
        verdict = "beats" if val(mine) < val(base) else "does NOT beat"
        out.append(f"{name} {verdict} the fixed-gain PI on worst-case settling on the unseen zones "
                   f"({worst(mine)} vs {worst(base)}).")
    sched = by.get(("stiffness_sched", "all"))
    for name in ("module", "module_paper"):
        mine = by.get((name, "all"))
        if mine is None or sched is None:
            continue
        better = [g.name for g in GOALS if g.value(mine) < g.value(sched)]
        worse = [g.name for g in GOALS if g.value(mine) > g.value(sched)]
        out.append(f"{name} against analytic stiffness scheduling (all zones): better on "
                   f"{', '.join(better) or 'nothing'}; worse on {', '.join(worse) or 'nothing'}.")
    for entry in goal_table(rows):
        if entry["all_pass"]:
            out.append(f"{entry['controller']} meets every goal.")
    return out
