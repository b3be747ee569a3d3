"""The indentation CSV (DESIGN.md §4.2): writing the trials of one zone, and reading such a file back.

The reader also takes a user's own file, from a real robot.
"""

from __future__ import annotations

import csv
import datetime as _dt
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from .. import __version__
from ..artifacts import write_csv
from ..config import IndentationConfig
from ..errors import InputError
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
    """Write trials as ``trial,depth_m,force_N`` with ``# key: value`` comment lines on top."""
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
    comments = [f"{k}: {v}" for k, v in meta.items()]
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


def _meta_value(text: str) -> object:
    try:
        return float(text)
    except ValueError:
        return text


def read_indentation_csv(path: str | Path) -> IndentationData:
    """Read and validate an indentation CSV (DESIGN.md §4.2).

    Columns ``trial,depth_m,force_N`` in any order (other columns are ignored; without a
    ``trial`` column the whole file is one trial). ``#`` comment lines and blank lines are
    skipped; ``# key: value`` comments become metadata. Depths may be unsorted and
    repeated; rows with a negative depth (above the contact point) are ignored.

    Raises
    ------
    InputError
        Naming the file and the problem: not found, a missing column, a non-numeric or
        non-finite value, depths that look like millimetres, fewer than 5 distinct depths
        in a trial, or a trial whose force does not increase with depth.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: file not found")
    try:
        text = p.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{p}: cannot read as UTF-8 text ({exc})") from None
    meta: dict[str, object] = {}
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
                meta[key.strip()] = _meta_value(value.strip())
            continue
        fields = [c.strip() for c in next(csv.reader([line]))]
        if header is None:
            header, header_line = fields, lineno
        else:
            body.append((lineno, fields))
    if header is None:
        raise InputError(f"{p}: empty file: expected a header line {','.join(CSV_COLUMNS)}")
    lower = [h.lower() for h in header]
    cols: dict[str, int] = {}
    for name in CSV_COLUMNS:
        if name.lower() in lower:
            cols[name] = lower.index(name.lower())
    for name in ("depth_m", "force_N"):
        if name not in cols:
            hint = next((f" (found column {header[lower.index(k)]!r}: use {v})" for k, v in _UNIT_HINTS.items()
                         if k in lower and k.startswith(name.split("_")[0])), "")
            raise InputError(
                f"{p}: missing column {name!r} in the header on line {header_line} "
                f"(found: {', '.join(header)}; expected {','.join(CSV_COLUMNS)}){hint}"
            )
    trial_ids: list[int] = []
    depths: list[float] = []
    forces: list[float] = []
    for lineno, fields in body:
        if len(fields) < len(header):
            raise InputError(f"{p}: line {lineno}: expected {len(header)} values, found {len(fields)}")
        values = {}
        for name, idx in cols.items():
            cell = fields[idx]
            try:
                v = float(cell)
            except ValueError:
                raise InputError(f"{p}: line {lineno}: {name} value {cell!r} is not a number") from None
            if not math.isfinite(v):
                raise InputError(f"{p}: line {lineno}: {name} value {cell!r} is not a finite number")
            values[name] = v
        if "trial" in values:
            if values["trial"] != int(values["trial"]):
                raise InputError(f"{p}: line {lineno}: trial {fields[cols['trial']]!r} is not an integer")
            trial_ids.append(int(values["trial"]))
        else:
            trial_ids.append(0)
        depths.append(values["depth_m"])
        forces.append(values["force_N"])
    d_all = np.asarray(depths)
    f_all = np.asarray(forces)
    t_all = np.asarray(trial_ids, dtype=int)
    if d_all.size and float(np.max(np.abs(d_all))) > 0.5:
        raise InputError(
            f"{p}: depth_m reaches {float(np.max(np.abs(d_all))):g}, more than 0.5 m: depths must be in metres "
            "(is the file in millimetres?)"
        )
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
    zone = meta.get("zone")
    zone_name = zone if isinstance(zone, str) and zone else p.stem
    return IndentationData(path=p, zone=zone_name, trials=tuple(curves), metadata=meta, dropped_rows=dropped)
