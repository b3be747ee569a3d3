"""The indentation CSV (DESIGN.md §4.2): writing the trials of one zone, and reading such a file back.

The reader also takes a user's own file, from a real robot.
"""

from __future__ import annotations

import csv
import datetime as _dt
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from .. import __version__
from ..artifacts import check_input_file, write_csv
from ..config import MAX_TISSUE_FORCE_N, IndentationConfig
from ..errors import InputError
from ..names import check_zone_name, quote
from .protocol import IndentationTrial

__all__ = ["CSV_COLUMNS", "IndentationData", "TrialCurve", "read_indentation_csv", "write_indentation_csv"]

CSV_COLUMNS = ("trial", "depth_m", "force_N")


def write_indentation_csv(
    path: str | Path,
    zone: str,
    trials: Sequence[IndentationTrial],
    *,
    robot: str = "unknown",
    config: IndentationConfig | None = None,
    extra: dict[str, object] | None = None,
) -> Path:
    """Write trials as ``trial,depth_m,force_N`` with ``# key: value`` comment lines on top.

    Raises
    ------
    InputError
        If ``zone`` breaks the zone-name rule (:data:`adaptforce.names.ZONE_NAME_RULE`).
    """
    check_zone_name(zone, where="indentation CSV")
    cfg = config or IndentationConfig()
    now = _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat()
    meta: dict[str, object] = {
        "zone": zone,
        "date": now,
        "robot": robot,
        "approach_speed_m_s": cfg.approach_speed_m_s,
        "press_speed_m_s": cfg.press_speed_m_s,
        "force_limit_N": cfg.force_limit_N,
        "trials": len(trials),
        "contact_point": "onset of the force rise (depth_m = 0)",
        "software": f"adaptforce {__version__}",
    }
    meta.update(extra or {})
    # One comment line each: a line break in a value would start a row of the table.
    comments = [" ".join(f"{k}: {v}".split()) for k, v in meta.items()]
    comments.append("columns: trial (0-based), depth_m [m] below the contact point, force_N [N] measured")
    rows = (
        (t.trial, float(d), float(f))
        for t in trials
        for d, f in zip(t.depth_m, t.force_N, strict=True)
    )
    return write_csv(path, CSV_COLUMNS, rows, comments=comments)


# Reading the CSV (also a user's own, from a real robot)

_MIN_POINTS = 5
_UNIT_HINTS = {
    "depth_mm": "depth_m (metres: divide by 1000)",
    "depth_cm": "depth_m (metres: divide by 100)",
    "depth_um": "depth_m (metres: divide by 1e6)",
    "depth": "depth_m (in metres)",
    "force_kn": "force_N (newtons: multiply by 1000)",
    "force_mn": "force_N (newtons: divide by 1000)",
    "force": "force_N (in newtons)",
}


@dataclass(frozen=True)
class TrialCurve:
    """One trial of an indentation file, sorted by depth (duplicates kept)."""

    trial: int
    depth_m: NDArray[np.float64]
    force_N: NDArray[np.float64]


@dataclass(frozen=True)
class IndentationData:
    """The contents of an indentation CSV.

    Attributes
    ----------
    path : Path
    zone : str
        From the ``# zone:`` comment, else the file name without ``.csv``.
    trials : tuple of TrialCurve
        In order of trial number.
    metadata : dict
        The ``# key: value`` comments (numbers converted to float).
    dropped_rows : int
        Rows with a negative depth (above the contact point), which are ignored.
    """

    path: Path
    zone: str
    trials: tuple[TrialCurve, ...]
    metadata: dict[str, object] = field(default_factory=dict)
    dropped_rows: int = 0

    @property
    def n_trials(self) -> int:
        return len(self.trials)


#: A number of the CSV: optional sign, digits with an optional decimal point, optional exponent.
#: Stricter than ``float()``, which also takes ``nan``, ``inf``, ``1_000`` and surrounding spaces.
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
#: Largest trial id (a whole number >= 0).
MAX_TRIAL_ID = 2**31 - 1


def _number(text: str) -> float | None:
    """The finite float ``text`` spells, or None (not a number, or it overflows)."""
    if not _NUMBER.fullmatch(text):
        return None
    v = float(text)
    return v if math.isfinite(v) else None


def _meta_value(text: str) -> object:
    v = _number(text)
    return text if v is None else v


def _cell(p: Path, lineno: int, name: str, cell: str) -> float:
    v = _number(cell)
    if v is not None:
        return v
    if _NUMBER.fullmatch(cell) or cell.strip().lower().lstrip("+-") in ("nan", "inf", "infinity"):
        raise InputError(f"{p}: line {lineno}: {name} value {quote(cell)} is not a finite number")
    raise InputError(f"{p}: line {lineno}: {name} value {quote(cell)} is not a number")


def _check_repeated_trials(p: Path, rows: Sequence[tuple[int, int, float, float]]) -> None:
    """Refuse a trial id used for two presses: its rows come back over depths it already had.

    A run is a stretch of consecutive rows of one trial. In a file laid out by trial (runs of a
    median length of at least 5 rows: each press written in one piece), a trial whose rows come
    back after another trial's, reaching below the depth it already got to with rows that are
    not exact copies of earlier ones, is a second press with the same number (two files pasted
    together, an edited copy). A file whose rows are shuffled or sorted by depth across trials
    (short runs) is read as it is: its order tells nothing.
    """
    runs: list[tuple[int, int, int]] = []  # (trial, first row index, end index)
    start = 0
    for k in range(1, len(rows) + 1):
        if k == len(rows) or rows[k][1] != rows[start][1]:
            runs.append((rows[start][1], start, k))
            start = k
    if len(runs) < 2 or float(np.median([b - a for _, a, b in runs])) < _MIN_POINTS:
        return
    seen: dict[int, tuple[float, set[tuple[float, float]], int, int]] = {}  # deepest, rows, first, last line
    for tid, a, b in runs:
        block = rows[a:b]
        if tid in seen:
            deepest, known, first, last = seen[tid]
            for lineno, _, d, f in block:
                if d < deepest and (d, f) not in known:
                    raise InputError(
                        f"{p}: line {lineno}: trial {tid} appears again (lines {first}–{last}, then from line "
                        f"{block[0][0]}) with different data over the same depths: two presses with one trial "
                        "number? give each press its own trial number")
        deepest, known, first, _ = seen.get(tid, (-math.inf, set(), block[0][0], block[-1][0]))
        known.update((d, f) for _, _, d, f in block)
        seen[tid] = (max(deepest, max(d for _, _, d, _ in block)), known, first, block[-1][0])


def read_indentation_csv(path: str | Path) -> IndentationData:
    """Read and validate an indentation CSV (DESIGN.md §4.2).

    Columns ``trial,depth_m,force_N`` in any order (other columns are ignored; without a
    ``trial`` column the whole file is one trial). ``#`` comment lines and blank lines are
    skipped; ``# key: value`` comments become metadata. Depths may be unsorted and
    repeated; rows with a negative depth (above the contact point) are ignored.

    Raises
    ------
    InputError
        Naming the file and the problem: not found or a folder, a missing or repeated column,
        a row with too few or too many values, a value that is not a plain finite number
        (``nan``, ``inf``, ``1e400``), a trial id that is not a whole number in [0, 2³¹ − 1],
        a force beyond ±1e5 N, depths that look like millimetres, a trial id used for two
        presses, a zone name (``# zone:`` comment, else the file name) that breaks the
        zone-name rule (:data:`adaptforce.names.ZONE_NAME_RULE`), fewer than 5 distinct
        depths in a trial, or a trial whose force does not increase with depth.
    """
    p = check_input_file(path, kind="indentation CSV file", error=InputError)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(f"{p}: cannot read as UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except OSError as exc:
        raise InputError(f"{p}: cannot read ({exc.strerror or exc})") from None
    if "\x00" in text:
        raise InputError(f"{p}: holds NUL bytes: not a text CSV file")
    meta: dict[str, object] = {}
    zone_comment: tuple[int, str] | None = None
    header: list[str] | None = None
    header_line = 0
    body: list[tuple[int, list[str]]] = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        if line.startswith("#"):
            key, sep, value = line.lstrip("#").partition(":")
            if sep and key.strip() and " " not in key.strip() and header is None:
                key, value = key.strip(), value.strip()
                if key == "zone":  # a name, never a number; one zone per file
                    if zone_comment is not None and zone_comment[1] != value:
                        raise InputError(f"{p}: line {lineno}: a second '# zone:' comment ({quote(value)}, "
                                         f"line {zone_comment[0]} says {quote(zone_comment[1])}); one zone per file")
                    zone_comment = (lineno, value)
                    meta[key] = value
                else:
                    meta[key] = _meta_value(value)
            continue
        try:
            fields = [c.strip() for c in next(csv.reader([line]))]
        except csv.Error as exc:
            raise InputError(f"{p}: line {lineno}: not a CSV row ({exc})") from None
        if header is None:
            header, header_line = fields, lineno
        else:
            body.append((lineno, fields))
    if header is None:
        raise InputError(f"{p}: empty file: expected a header line {','.join(CSV_COLUMNS)}")
    lower = [h.lower() for h in header]
    cols: dict[str, int] = {}
    for name in CSV_COLUMNS:
        if lower.count(name.lower()) > 1:
            raise InputError(f"{p}: column {name!r} appears {lower.count(name.lower())} times in the header "
                             f"on line {header_line}")
        if name.lower() in lower:
            cols[name] = lower.index(name.lower())
    for name in ("depth_m", "force_N"):
        if name not in cols:
            hint = next((f" (found column {header[lower.index(k)]!r}: use {v})" for k, v in _UNIT_HINTS.items()
                         if k in lower and k.startswith(name.split("_")[0])), "")
            raise InputError(
                f"{p}: missing column {name!r} in the header on line {header_line} "
                f"(found: {', '.join(quote(h, 20) for h in header[:12])}; expected {','.join(CSV_COLUMNS)}){hint}"
            )
    rows: list[tuple[int, int, float, float]] = []  # (line, trial, depth [m], force [N])
    for lineno, fields in body:
        if len(fields) != len(header):
            raise InputError(f"{p}: line {lineno}: expected {len(header)} values, found {len(fields)}")
        values = {name: _cell(p, lineno, name, fields[idx]) for name, idx in cols.items()}
        tid = 0
        if "trial" in values:
            t = values["trial"]
            if t != int(t):
                raise InputError(f"{p}: line {lineno}: trial {fields[cols['trial']]!r} is not an integer")
            if not 0 <= t <= MAX_TRIAL_ID:
                raise InputError(f"{p}: line {lineno}: trial {quote(fields[cols['trial']])} is out of range "
                                 f"(a trial id is a whole number from 0 to {MAX_TRIAL_ID})")
            tid = int(t)
        force = values["force_N"]
        if abs(force) > MAX_TISSUE_FORCE_N:
            raise InputError(f"{p}: line {lineno}: force_N value {quote(fields[cols['force_N']])} is beyond "
                             f"±{MAX_TISSUE_FORCE_N:g} N (forces must be in newtons)")
        rows.append((lineno, tid, values["depth_m"], force))
    d_all = np.asarray([r[2] for r in rows], dtype=float)
    f_all = np.asarray([r[3] for r in rows], dtype=float)
    t_all = np.asarray([r[1] for r in rows], dtype=np.int64)
    if d_all.size and float(np.max(np.abs(d_all))) > 0.5:
        raise InputError(
            f"{p}: depth_m reaches {float(np.max(np.abs(d_all))):g}, more than 0.5 m: depths must be in metres "
            "(is the file in millimetres?)"
        )
    _check_repeated_trials(p, rows)
    keep = d_all >= 0.0
    dropped = int(np.count_nonzero(~keep))
    d_all, f_all, t_all = d_all[keep], f_all[keep], t_all[keep]
    if d_all.size < _MIN_POINTS:
        raise InputError(f"{p}: too few points: {d_all.size} rows with depth_m >= 0 (need at least {_MIN_POINTS})")
    curves = []
    for tid in np.unique(t_all):
        sel = t_all == tid
        order = np.argsort(d_all[sel], kind="stable")
        d, f = d_all[sel][order], f_all[sel][order]
        n_distinct = np.unique(d).size
        if n_distinct < _MIN_POINTS:
            raise InputError(
                f"{p}: too few points in trial {tid}: {n_distinct} distinct depths (need at least {_MIN_POINTS})"
            )
        third = max(1, d.size // 3)
        if not f[-third:].mean() > f[:third].mean():
            raise InputError(
                f"{p}: trial {tid}: force does not increase with depth "
                f"(mean {f[:third].mean():.3g} N in the shallowest third, {f[-third:].mean():.3g} N in the deepest); "
                "not an indentation curve"
            )
        curves.append(TrialCurve(int(tid), d, f))
    if zone_comment is not None:
        zone_name = check_zone_name(zone_comment[1], where=f"{p}: line {zone_comment[0]}: '# zone:' comment")
    else:
        zone_name = check_zone_name(p.stem, where=f"{p}: the file name (no '# zone: NAME' comment names the zone)")
    return IndentationData(path=p, zone=zone_name, trials=tuple(curves), metadata=meta, dropped_rows=dropped)
