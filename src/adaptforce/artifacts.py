"""Atomic, schema-versioned reading and writing of the project's artifacts.

Every writer goes through a temporary file in the destination folder followed by
:func:`os.replace`, so a reader never sees a half-written file and an interrupted run leaves
the previous version intact. Every reader validates what it loads and raises
:class:`~adaptforce.errors.ArtifactError` with a message that names the file and the problem.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import tempfile
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np

from .errors import ArtifactError, InputError


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike[str], mode: str = "w") -> Iterator[IO[Any]]:
    """Open a temporary file beside ``path``; on success rename it onto ``path``.

    On an exception the temporary file is removed and ``path`` is left untouched.

    Parameters
    ----------
    path
        Destination. Parent folders are created.
    mode
        ``"w"`` (text, UTF-8) or ``"wb"``.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open mode must be 'w' or 'wb', not {mode!r}")
    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".tmp", dir=dest.parent)
    # mkstemp creates 0600 files; artifacts are ordinary shareable files.
    os.fchmod(fd, 0o644)
    try:
        kwargs: dict[str, Any] = {} if "b" in mode else {"encoding": "utf-8", "newline": ""}
        with os.fdopen(fd, mode, **kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, dest)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def check_output_file(path: str | os.PathLike[str], *, example: str,
                      figures: Sequence[str | os.PathLike[str]] = ()) -> Path:
    """An artifact's output path, checked before any work is done.

    Parameters
    ----------
    path : path
        Where the artifact goes (``--out``).
    example : str
        A good file name, for the message (``models.json``).
    figures : sequence of paths
        The figures the step writes beside it: none may be the artifact itself (``--out
        models.png`` would have the figure overwrite the models).

    Raises
    ------
    InputError
        If the path is a folder, lies under a file, or is one of the figures' paths.
    """
    out = Path(path)
    if out.is_dir():
        raise InputError(f"{out}: --out must be a file name such as {example}, not a folder")
    for parent in out.parents:
        if parent.exists():
            if not parent.is_dir():
                raise InputError(f"{parent}: not a folder, cannot write {out.name} under it")
            break
    for fig in figures:
        if Path(fig).resolve() == out.resolve():
            raise InputError(f"{out}: its figure would be written to the same file and replace it; "
                             f"name the output such as {example}")
    return out


def write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` to ``path`` atomically and return the path."""
    with atomic_open(path, "w") as fh:
        fh.write(text)
    return Path(path)


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"cannot write {type(obj).__name__} to JSON")


def _nan_to_none(obj: Any) -> Any:
    # JSON has no NaN/Infinity; a missing value is null so that any JSON reader can load it.
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, Mapping):
        return {k: _nan_to_none(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_nan_to_none(v) for v in obj]
    return obj


def write_json(path: str | os.PathLike[str], obj: Any) -> Path:
    """Write ``obj`` as indented JSON, atomically. NaN/inf become ``null``."""
    text = json.dumps(_nan_to_none(_to_plain(obj)), indent=2, default=_json_default)
    return write_text(path, text + "\n")


def _to_plain(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Mapping):
        return {k: _to_plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_to_plain(v) for v in obj]
    return obj


def read_json(
    path: str | os.PathLike[str],
    *,
    schema_version: int | None = None,
    kind: str = "JSON file",
) -> Any:
    """Read a JSON artifact, checking that it exists, parses, and has ``schema_version``.

    Parameters
    ----------
    path
        File to read.
    schema_version
        If given, the top level must be an object whose ``schema_version`` equals it.
    kind
        What the file is, for error messages (``"models.json"``, ``"module.json"``).
    """
    p = Path(path)
    if not p.is_file():
        raise ArtifactError(f"{p}: {kind} not found")
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ArtifactError(f"{p}: not valid JSON ({exc})") from None
    if schema_version is not None:
        if not isinstance(data, dict):
            raise ArtifactError(f"{p}: {kind} must be a JSON object")
        found = data.get("schema_version")
        if found is None:
            raise ArtifactError(f"{p}: {kind} has no schema_version (expected {schema_version})")
        if found != schema_version:
            raise ArtifactError(
                f"{p}: {kind} has schema_version {found!r}; this version of adaptforce "
                f"reads {schema_version}"
            )
    return data


def write_npz(path: str | os.PathLike[str], **arrays: Any) -> Path:
    """Write arrays to an uncompressed ``.npz`` atomically (``numpy.savez``)."""
    buf = io.BytesIO()
    np.savez(buf, **{k: np.asarray(v) for k, v in arrays.items()})
    with atomic_open(path, "wb") as fh:
        fh.write(buf.getvalue())
    return Path(path)


def read_npz(
    path: str | os.PathLike[str],
    *,
    required: Iterable[str],
    schema_version: int | None = None,
    kind: str = "NPZ file",
) -> dict[str, np.ndarray]:
    """Read an ``.npz`` artifact into a dict, checking required arrays and the schema version.

    Object arrays are refused (``allow_pickle=False``): an artifact must be plain data.
    """
    p = Path(path)
    if not p.is_file():
        raise ArtifactError(f"{p}: {kind} not found")
    try:
        with np.load(p, allow_pickle=False) as npz:
            data = {k: npz[k] for k in npz.files}
    except Exception as exc:  # zipfile.BadZipFile, ValueError, OSError, ...
        raise ArtifactError(f"{p}: cannot read {kind} ({type(exc).__name__}: {exc})") from None
    missing = [k for k in required if k not in data]
    if schema_version is not None and "schema_version" not in data:
        missing.insert(0, "schema_version")
    if missing:
        raise ArtifactError(f"{p}: {kind} is missing arrays: {', '.join(missing)}")
    if schema_version is not None:
        raw = np.asarray(data["schema_version"])
        if raw.size != 1 or raw.dtype.kind not in "iuf":
            raise ArtifactError(f"{p}: {kind} has a malformed schema_version (expected the number {schema_version})")
        found = int(raw.item())
        if found != schema_version:
            raise ArtifactError(
                f"{p}: {kind} has schema_version {found}; this version of adaptforce "
                f"reads {schema_version}"
            )
    return data


def write_csv(
    path: str | os.PathLike[str],
    columns: Sequence[str],
    rows: Iterable[Sequence[Any]],
    *,
    comments: Sequence[str] = (),
) -> Path:
    """Write a CSV with ``#`` comment lines on top, atomically.

    Floats are written with ``repr`` precision so that a round trip is exact.
    """
    with atomic_open(path, "w") as fh:
        for line in comments:
            fh.write(f"# {line}\n")
        fh.write(",".join(columns) + "\n")
        for row in rows:
            fh.write(",".join(_fmt(v) for v in row) + "\n")
    return Path(path)


def _fmt(v: Any) -> str:
    if isinstance(v, float | np.floating):
        return repr(float(v)) if math.isfinite(v) else "nan"
    return str(v)


def save_figure(fig: Any, path: str | os.PathLike[str], *, dpi: int = 120) -> Path:
    """Save a matplotlib figure as PNG atomically and close it."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    with atomic_open(path, "wb") as fh:
        fh.write(buf.getvalue())
    return Path(path)
