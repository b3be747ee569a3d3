"""The Markdown report of a run folder: every figure and table it holds, with short explanations.

:func:`write_report` reads what a run folder contains (any of: ``models.json``,
``policies.npz``, ``module.json``, ``metrics.json``, ``summary.json``, ``evaluation.json`` and
the PNG figures under ``figures/``) and writes ``report.md`` beside them. It needs no
computation, so ``adaptforce report DIR`` regenerates the report in a moment, for example
after a figure was redrawn. Sections whose artifacts are missing are left out; every PNG found
is embedded, the ones it does not recognise under "Other figures".
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from .artifacts import write_text
from .errors import InputError
from .evaluation import SummaryRow, headline
from .evaluation.summary import HEADLINE_MARKER

REPORT_NAME = "report.md"

# (title, file-name keywords, explanation): a figure belongs to the first section whose
# keyword its file name contains.
_FIGURE_SECTIONS: tuple[tuple[str, tuple[str, ...], str], ...] = (
    (
        "Tissue models (paper Fig. 6)",
        ("fig6", "tissue", "indentation", "force_depth", "models"),
        "Indentation trials on the modeled zones (solid: mean of the trials) and the fitted "
        "exponential f(x) = a·exp(−b·x) + c (dashed). The fit quality is in the table above.",
    ),
    (
        "Gain policies by value iteration (paper Fig. 7)",
        ("fig7", "polic", "value", "kp_x"),
        "The optimal Kp(x) of each modeled zone for references from 5 to 20 N: large gains far "
        "from the target depth, falling to small gains near it; flatter for larger references.",
    ),
    (
        "Training the adaptation module",
        ("train", "loss", "learning", "lozo"),
        "The adaptation module (3 → 6 → 3 → 1 MLP on [r, f, df/dx]): its loss during training, its Kp "
        "against the value-iteration policies it learned from, and (leave-one-zone-out) how well a module "
        "trained without a zone predicts that zone: the paper's claim that the policies generalize.",
    ),
    (
        "The learned controller",
        ("learned_gain",),
        "The learned controller (`adaptforce learn`): the mean closed-loop cost of each training update "
        "(fresh randomised tissue and robots every update), and the loop gain per period g = Kp·ŝ·T its "
        "network asks for against the predicted error, at rest and arriving at full speed, at two noise "
        "levels; g = 1 is deadbeat, the `smith` rule is one constant g.",
    ),
    (
        "Experiments (paper Fig. 9)",
        ("fig9", "force_time", "response"),
        "True contact force (what the person feels) against time, one panel per zone, one line "
        "per reference (dashed), first seed. The probe starts above the surface, approaches, "
        "and regulates. Faint lines are the noisy measurement the controller sees.",
    ),
    (
        "Comparison of the controllers",
        ("overlay", "compar", "box"),
        "All controllers on the same trials: the force traces at one reference, and the "
        "distribution of settling time, overshoot and steady-state error over every trial.",
    ),
)


def _rel(path: Path, root: Path) -> str:
    return path.relative_to(root).as_posix()


def _load_json(path: Path) -> Any | None:
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None


def _num(v: Any, fmt: str) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return format(v, fmt)


def _models_table(models: Any) -> str:
    zones = models.get("zones") if isinstance(models, dict) else None
    if not isinstance(zones, list) or not zones:
        return ""
    lines = [
        "| zone | a [N] | b [1/m] | c [N] | RMSE [N] | R² | depth range [mm] | trials |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for z in zones:
        if not isinstance(z, dict):
            continue
        lo, hi = z.get("depth_min_m"), z.get("depth_max_m")
        rng = f"{lo * 1e3:.1f}–{hi * 1e3:.1f}" if isinstance(lo, int | float) and isinstance(hi, int | float) else "–"
        lines.append(
            f"| {z.get('name', '?')} | {_num(z.get('a'), '.4g')} | {_num(z.get('b'), '.4g')} "
            f"| {_num(z.get('c'), '.4g')} | {_num(z.get('rmse_N'), '.3f')} | {_num(z.get('r2'), '.4f')} "
            f"| {rng} | {z.get('n_trials', '–')} |"
        )
    return "\n".join(lines) + "\n"


def _caption(path: Path) -> str:
    stem = path.stem
    if stem.startswith("fig9_"):
        return f"Fig. 9: {stem[5:]}"
    return stem.replace("_", " ")


def _figure_block(paths: Sequence[Path], root: Path, notes: Mapping[str, str] | None = None) -> list[str]:
    out = []
    for p in paths:
        note = (notes or {}).get(p.stem)
        if note:
            out += [note, ""]
        out += [f"![{_caption(p)}]({_rel(p, root)})", ""]
    return out


def _classify(figures: Sequence[Path]) -> tuple[dict[str, list[Path]], list[Path]]:
    by_section: dict[str, list[Path]] = {title: [] for title, _, _ in _FIGURE_SECTIONS}
    other: list[Path] = []
    # The experiment figures have fixed names (fig9_<controller>, comparison_*) that may contain
    # another section's keyword (fig9_module): match them first.
    priority = sorted(_FIGURE_SECTIONS, key=lambda sec: not sec[0].startswith(("Experiments", "Comparison",
                                                                                "The learned")))
    for p in figures:
        name = p.name.lower()
        for title, keys, _ in priority:
            if any(k in name for k in keys):
                by_section[title].append(p)
                break
        else:
            other.append(p)
    return by_section, other


def write_report(run_dir: str | Path) -> Path:
    """Write ``run_dir/report.md`` embedding every figure and table found in ``run_dir``.

    Parameters
    ----------
    run_dir : path
        A folder written by ``adaptforce demo`` or ``adaptforce evaluate`` (or one a user
        assembled from the pipeline's commands).

    Returns
    -------
    Path of the report.

    Raises
    ------
    InputError
        If ``run_dir`` is not a folder or holds nothing to report.
    """
    root = Path(run_dir)
    if not root.is_dir():
        raise InputError(f"{root}: not a folder (expected the output folder of demo or evaluate)")
    figures = sorted({p for p in root.rglob("*.png") if not p.name.startswith(".")})
    models = _load_json(root / "models.json")
    evaluation = _load_json(root / "evaluation.json")
    summary_md = root / "summary.md"
    if not figures and models is None and evaluation is None and not summary_md.is_file():
        raise InputError(f"{root}: nothing to report (no figures, models.json, metrics.json or summary.md)")

    lines: list[str] = ["# adaptforce report", ""]
    demo = _load_json(root / "demo.json")
    if isinstance(demo, dict):
        kind = ("the quick demo (`adaptforce demo --quick`: fewer trials, coarse value-iteration grid, "
                "2 references × 1 seed; run without --quick for the full experiment)" if demo.get("quick")
                else "the full demo (`adaptforce demo`)")
        times = demo.get("step_times_s") if isinstance(demo.get("step_times_s"), dict) else {}
        total = sum(v for v in times.values() if isinstance(v, int | float))
        lines += [f"This folder is {kind}; it took {total:.0f} s "
                  f"({', '.join(f'{k} {v:.1f} s' for k, v in times.items())}).", ""]
    if isinstance(evaluation, dict):
        scen = evaluation.get("scenario", {})
        lines += [
            f"Scenario: **{scen.get('name', '?')}** — {scen.get('n_zones', '?')} zones "
            f"({scen.get('n_modeled', '?')} modeled), references {scen.get('references_N', '?')} N, "
            f"seeds {scen.get('seeds', '?')}, {scen.get('duration_s', '?')} s per press; "
            f"sensor noise σ = {scen.get('noise_std_N', '?')} N, {scen.get('command_delay_steps', '?')} period(s) "
            f"of command delay, {scen.get('tracking_time_constant_s', '?')} s tracking lag.",
            "",
        ]
    measured = isinstance(evaluation, dict) and (evaluation.get("metrics") or {}).get("force_source") == "measured"
    force_text = (
        f"Every metric, and every force in the figures, is the **MEASURED** force of the "
        f"{evaluation.get('backend', 'real')} arm (sensor noise included): the true contact force of a real arm "
        "is unknown." if measured else
        "Every metric is computed on the **true** contact force of the simulator (what the person "
        "feels), not on the noisy measurement."
    )
    lines += [
        force_text + " Settling: from contact (force first ≥ f_min) until the "
        "force stays within ±max(5 % of r, 0.5 N) of the reference r for the rest of the press; a press "
        "counts as settled only if that final stretch in band lasts at least 1 s.",
        "",
    ]

    headline_lines = _headline_lines(root) if (root / "goals.md").is_file() else []
    lines += _glance(root, headline_lines)
    by_section, other = _classify(figures)
    order = list(evaluation.get("controllers", {})) if isinstance(evaluation, dict) else []
    for title in by_section:
        by_section[title].sort(key=lambda p: _figure_rank(p, order))
    for title, _, explanation in _FIGURE_SECTIONS:
        figs = by_section[title]
        table = _models_table(models) if title.startswith("Tissue") and models is not None else ""
        if not figs and not table and not (title.startswith("Comparison") and summary_md.is_file()):
            continue
        lines += [f"## {title}", ""]
        if table:
            lines += [table]
        if figs:
            if measured and title.startswith("Experiments"):
                # A real arm: the traces are the measured force; there is no true force to show.
                explanation = explanation.replace(
                    "True contact force (what the person feels)", "Measured contact force (no true force on a real arm)"
                ).replace(" Faint lines are the noisy measurement the controller sees.", "")
            lines += [explanation, ""]
            lines += _figure_block(figs, root, _fig9_notes(evaluation))
        if title.startswith("Comparison"):
            lines += _comparison_text(root, evaluation, headline_shown=bool(headline_lines))
    if other:
        lines += ["## Other figures", "", *_figure_block(other, root)]
    lines += _artifact_list(root)
    return write_text(root / REPORT_NAME, "\n".join(lines).rstrip() + "\n")


def _fig9_notes(evaluation: Any) -> dict[str, str]:
    """``fig9_<controller>`` → a one-line description of that controller."""
    ctrl = evaluation.get("controllers") if isinstance(evaluation, dict) else None
    if not isinstance(ctrl, dict):
        return {}
    return {f"fig9_{k}": f"**{k}**: {v.get('description', '')}." for k, v in ctrl.items() if isinstance(v, dict)}


def _figure_rank(path: Path, controllers: Sequence[str]) -> tuple[int, str]:
    # Fig. 9 panels in the evaluation's controller order, then overlays before box plots;
    # training: the loss curves first.
    stem = path.stem
    if "train" in stem:
        return (0 if "loss" in stem else 1 if "kp" in stem else 2, stem)
    for i, name in enumerate(controllers):
        if stem == f"fig9_{name}":
            return (i, stem)
    return (len(controllers) + (0 if "overlay" in stem else 1), stem)


def _headline_lines(root: Path) -> list[str]:
    """The headline comparisons from ``summary.json`` (none if it is missing or unreadable)."""
    summary = _load_json(root / "summary.json")
    if not (isinstance(summary, dict) and isinstance(summary.get("rows"), list)):
        return []
    try:
        rows = [SummaryRow(**r) for r in summary["rows"]]
    except TypeError:
        return []
    return headline(rows)


def _glance(root: Path, headline_lines: Sequence[str]) -> list[str]:
    """The answer first: the goal table and the headline comparisons."""
    goals = root / "goals.md"
    if not goals.is_file():
        return []
    out = ["## Results at a glance", "",
           "The issue's goals on every press of this run (settling median ≤ 0.5 s and worst ≤ 1 s, "
           "overshoot ≤ 1 N, steady-state RMS ≤ 0.3 N, no RETRACT; **all** is over these five), then "
           "informative limits outside **all**:", "",
           goals.read_text(encoding="utf-8").strip(), "",
           "**settle/t_lb** is the settling time over the physical limit t_lb, the time from contact to the "
           "band at the arm's full speed on the zone's elastic law, so 1 is as fast as the arm allows "
           "(n/a on a real arm, whose tissue law is unknown). **overridden** is the share of REGULATE "
           "periods in which the latency cap, the module's gain floor or its output clip, not the gain "
           "policy itself, set Kp.", ""]
    if headline_lines:
        out += ["Against the strongest rule (all zones; lower is better on every metric):", ""]
        out += [f"- {line}" for line in headline_lines]
        out += [""]
    return out


def _params_text(params: dict[str, Any]) -> str:
    shown = {k: v for k, v in params.items() if k != "description" and not k.endswith("score_s")}
    if not shown:
        return ""
    return " (" + ", ".join(f"{k} = {v:.4g}" if isinstance(v, float) else f"{k} = {v}"
                            for k, v in shown.items()) + ")"


def _comparison_text(root: Path, evaluation: Any, *, headline_shown: bool = False) -> list[str]:
    out: list[str] = []
    if isinstance(evaluation, dict):
        desc = evaluation.get("controllers", {})
        if isinstance(desc, dict) and desc:
            out += ["The controllers (all run on the same trials, same seeds):", ""]
            out += [f"- **{k}**: {v.get('description', '')}{_params_text(v)}" if isinstance(v, dict)
                    else f"- **{k}**: {v}" for k, v in desc.items()]
            tuning = evaluation.get("tuning")
            if isinstance(tuning, dict) and tuning.get("tuning_presses"):
                out += ["", f"The two baselines were tuned by grid search on the modeled zones at the smallest "
                        f"and largest reference ({tuning['tuning_presses']} presses on tuning seeds "
                        f"{tuning.get('seeds')}, not the test seeds), minimizing the worst press's settling "
                        f"time + {tuning.get('overshoot_weight_s_per_N')} s per N of overshoot + "
                        f"{tuning.get('retract_penalty_s')} s per retract (all candidates and scores are in "
                        f"`evaluation.json`)."]
            out += [""]
    summary_md = root / "summary.md"
    if summary_md.is_file():
        text = summary_md.read_text(encoding="utf-8")
        if headline_shown:  # already at the top of the report
            text = text.split(HEADLINE_MARKER, 1)[0]
        out += [
            "Summary per controller, split into the modeled zones (seen in training) and the unseen "
            "ones; \"never (k/n)\" means k of n presses never settled, so the worst case is unbounded; "
            "overridden and cap / floor / clip are shares of the REGULATE periods in %.",
            "",
            text.strip(),
            "",
        ]
    return out


def _artifact_list(root: Path) -> list[str]:
    known = (
        ("indentation", "indentation trials per zone (CSV: trial, depth_m, force_N)"),
        ("models.json", "fitted tissue models"),
        ("policies.npz", "value-iteration gain policies"),
        ("module.json", "the trained adaptation module"),
        ("metrics.json", "one record per controller × zone × reference × seed"),
        ("summary.json", "the summary table as JSON"),
        ("evaluation.json", "settings of the evaluation and the tuned baseline gains"),
        ("demo.json", "settings and step times of the demo"),
        ("logs", "one CSV per press: time, mode, reference, forces, position, stiffness, Kp, command"),
    )
    present = [(name, what) for name, what in known if (root / name).exists()]
    if not present:
        return []
    return ["## Files in this folder", ""] + [f"- `{name}`: {what}" for name, what in present] + [""]
