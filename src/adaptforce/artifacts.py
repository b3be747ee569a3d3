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

from .errors import ArtifactError, InputError, OutputError

RESCUE_FOLDER = "adaptforce-rescue"
"""Where an output that cannot be written to its place is kept instead: this folder in the
current folder, else in the system's temporary folder."""


def _rescue(dest: Path, content: bytes) -> Path | None:
    """Keep ``content`` of an unwritable ``dest`` somewhere that works; return where, or None."""
    for root in (Path.cwd(), Path(tempfile.gettempdir())):
        try:
            folder = root / RESCUE_FOLDER
            folder.mkdir(exist_ok=True)
            fd, name = tempfile.mkstemp(prefix=f"{dest.stem}.", suffix=dest.suffix, dir=folder)
            with os.fdopen(fd, "wb") as fh:
                fh.write(content)
            return Path(name)
        except OSError:
            continue
    return None


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike[str], mode: str = "w") -> Iterator[IO[Any]]:
    """Write to memory, then to a temporary file beside ``path``, then rename it onto ``path``.

    On an exception inside the block nothing is written and ``path`` is left untouched. If the
    file system refuses the write (folder gone, disk full, permissions changed) the content is
    not lost: it is kept in :data:`RESCUE_FOLDER` and :class:`~adaptforce.errors.OutputError`
    says where.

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
    buf: IO[Any] = io.BytesIO() if "b" in mode else io.StringIO(newline="")
    yield buf
    value = buf.getvalue()
    content = value if isinstance(value, bytes) else value.encode("utf-8")
    tmp: str | None = None
    try:
        dest.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".tmp", dir=dest.parent)
        # mkstemp creates 0600 files; artifacts are ordinary shareable files.
        os.fchmod(fd, 0o644)
        with os.fdopen(fd, "wb") as fh:
            fh.write(content)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, dest)
    except OSError as exc:
        if tmp is not None:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
        kept = _rescue(dest, content)
        where = f"its content is kept in {kept}" if kept is not None else "no folder could take its content"
        raise OutputError(f"{dest}: cannot write ({exc.strerror or exc}); {where}",
                          path=str(dest), rescued=None if kept is None else str(kept)) from None
    except BaseException:
        if tmp is not None:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
        raise


def _check_writable(folder: Path, target: Path) -> None:
    """Raise InputError unless a file can be made in ``folder``, or in its nearest existing ancestor."""
    for parent in (folder, *folder.parents):
        if parent.exists():
            if not parent.is_dir():
                raise InputError(f"{parent}: not a folder, cannot write {target.name} under it")
            try:  # the one true test of writability (permissions, read-only mounts, /proc)
                with tempfile.TemporaryFile(dir=parent):
                    pass
            except OSError as exc:
                raise InputError(f"{target}: cannot write there ({exc.strerror or exc})") from None
            return


def _is_earlier_artifact(path: Path, suffix: str) -> bool:
    """True if ``path`` looks like an earlier output of a step writing ``suffix`` files."""
    if path.suffix.lower() != suffix:
        return False
    try:
        if suffix == ".npz":
            with np.load(path, allow_pickle=False) as npz:
                return "schema_version" in npz.files
        head = json.loads(path.read_text(encoding="utf-8"))
        return isinstance(head, dict) and "schema_version" in head
    except Exception:  # unreadable, not JSON, not a zip: not ours to replace
        return False


def check_output_file(path: str | os.PathLike[str], *, example: str,
                      figures: Sequence[str | os.PathLike[str]] = ()) -> Path:
    """An artifact's output path, checked before any work is done.

    An existing file is replaced only if it is an earlier artifact of the same kind (same
    suffix as ``example``, with a ``schema_version``): ``fit --out README.md`` is refused.

    Parameters
    ----------
    path : path
        Where the artifact goes (``--out``).
    example : str
        A good file name, for the message (``models.json``); its suffix is the artifact's.
    figures : sequence of paths
        The figures the step writes beside it: none may be the artifact itself (``--out
        models.png`` would have the figure overwrite the models).

    Raises
    ------
    InputError
        If the path is a folder, lies under a file, cannot be written, is one of the figures'
        paths, or is an existing file that is not an earlier artifact of this kind.
    """
    out = Path(path)
    if out.is_dir():
        raise InputError(f"{out}: --out must be a file name such as {example}, not a folder")
    for fig in figures:
        if Path(fig).resolve() == out.resolve():
            raise InputError(f"{out}: its figure would be written to the same file and replace it; "
                             f"name the output such as {example}")
    if out.exists() and not _is_earlier_artifact(out, Path(example).suffix.lower()):
        raise InputError(f"{out}: exists and is not an earlier {example}; it would be replaced, "
                         "so remove it or choose another name")
    _check_writable(out.parent, out)
    return out


def check_output_dir(path: str | os.PathLike[str], *, what: str = "output folder") -> Path:
    """A command's output folder, checked before any work is done (it is not created here).

    Parameters
    ----------
    path : path
        ``--out``: an existing folder or one that can be created.
    what : str
        What the folder holds, for the message.

    Raises
    ------
    InputError
        If the path is an existing file, lies under a file, or cannot be written.
    """
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: is a file; --out must be a folder (the {what})")
    _check_writable(out, out)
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


#: Largest magnitude of a JSON integer an artifact may hold: it must fit in 64 bits.
JSON_INT_LIMIT = 2**63


class _Refused:
    """A value of a JSON document that a reader refuses, left in its place to find its path."""

    __slots__ = ("reason",)

    def __init__(self, reason: str) -> None:
        self.reason = reason


def _short(text: str, n: int = 24) -> str:
    return text if len(text) <= n else f"{text[:n]}… ({len(text)} characters)"


def _json_path(path: tuple[str | int, ...]) -> str:
    out = ""
    for key in path:
        out += f"[{key}]" if isinstance(key, int) else (f".{key}" if out else str(key))
    return out or "the top level"


def _find_refused(data: Any) -> tuple[tuple[str | int, ...], _Refused] | None:
    """The first refused value in document order, with its path (iterative: no recursion limit)."""
    stack: list[tuple[tuple[str | int, ...], Any]] = [((), data)]
    while stack:
        path, value = stack.pop()
        if isinstance(value, _Refused):
            return path, value
        if isinstance(value, dict):
            stack.extend(((*path, k), v) for k, v in reversed(value.items()))
        elif isinstance(value, list):
            stack.extend(((*path, i), v) for i, v in reversed(list(enumerate(value))))
    return None


def parse_json_text(text: str, *, source: str) -> Any:
    """Parse JSON strictly: what Python's :mod:`json` accepts beyond the standard is refused.

    Refused, with the path of the value (``zones[0].a``): the literals ``NaN``, ``Infinity``
    and ``-Infinity``; a number that overflows a float (``1e400``); an integer beyond 64 bits
    (``10**400`` written out, which ``float()`` cannot convert); a key that appears twice in
    one object (the first value would be silently dropped).

    Parameters
    ----------
    text : str
        The document.
    source : str
        What it is, for the message: a file name, or ``"policies.npz: settings_json"``.

    Raises
    ------
    ArtifactError
        One line: ``source``, then where and what is wrong.
    """
    refused: list[_Refused] = []

    def refuse(reason: str) -> _Refused:
        r = _Refused(reason)
        refused.append(r)
        return r

    def constant(name: str) -> Any:
        return refuse(f"{name} is not a number in JSON (write null for a missing value)")

    def floating(s: str) -> Any:
        v = float(s)
        return v if math.isfinite(v) else refuse(f"the number {_short(s)} overflows a float (|x| > 1.8e308)")

    def integer(s: str) -> Any:
        digits = len(s.lstrip("-"))
        v = int(s) if digits <= 20 else None
        if v is None or not -JSON_INT_LIMIT <= v < JSON_INT_LIMIT:
            shown = s if len(s) <= 24 else f"{s[:24]}…"
            return refuse(f"the integer {shown} ({digits} digits) is out of range (must fit in 64 bits)")
        return v

    def pairs(items: list[tuple[str, Any]]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for k, v in items:
            out[k] = refuse("the key appears twice in its object") if k in out else v
        return out

    try:
        data = json.loads(text, parse_constant=constant, parse_float=floating, parse_int=integer,
                          object_pairs_hook=pairs)
    except json.JSONDecodeError as exc:
        raise ArtifactError(f"{source}: not valid JSON ({exc})") from None
    except RecursionError:
        raise ArtifactError(f"{source}: not valid JSON (nested too deeply)") from None
    if refused:
        found = _find_refused(data)
        if found is not None:
            path, bad = found
            raise ArtifactError(f"{source}: {_json_path(path)}: {bad.reason}")
    return data


def check_input_file(path: str | os.PathLike[str], *, kind: str,
                     error: type[InputError] = ArtifactError) -> Path:
    """``path`` as a :class:`~pathlib.Path` if it is an existing regular file, else raise.

    Parameters
    ----------
    path : path
        The file to read.
    kind : str
        What it is, for the message (``"models.json"``, ``"indentation CSV"``).
    error : type
        The exception to raise (:class:`~adaptforce.errors.ArtifactError` by default).

    Raises
    ------
    InputError
        ``error``: not found, a folder, or not a regular file (a device, a socket).
    """
    p = Path(path)
    if p.is_dir():
        raise error(f"{p}: is a folder, not a {kind}")
    if not p.exists():
        raise error(f"{p}: {kind} not found")
    if not p.is_file():
        raise error(f"{p}: not a regular file (expected a {kind})")
    return p


def read_json(
    path: str | os.PathLike[str],
    *,
    schema_version: int | None = None,
    kind: str = "JSON file",
) -> Any:
    """Read a JSON artifact, checking that it exists, parses, and has ``schema_version``.

    Parsing is strict (:func:`parse_json_text`): NaN and infinity literals, numbers that
    overflow and integers beyond 64 bits are refused with the path of the value.

    Parameters
    ----------
    path
        File to read.
    schema_version
        If given, the top level must be an object whose ``schema_version`` is this integer
        (``1.0``, ``1.7`` or ``true`` are refused).
    kind
        What the file is, for error messages (``"models.json"``, ``"module.json"``).

    Raises
    ------
    ArtifactError
        One line naming the file and the problem.
    """
    p = check_input_file(path, kind=kind)
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ArtifactError(f"{p}: not valid JSON (not UTF-8 text: {exc.reason} at byte {exc.start})") from None
    except OSError as exc:
        raise ArtifactError(f"{p}: cannot read {kind} ({exc.strerror or exc})") from None
    data = parse_json_text(text, source=str(p))
    if schema_version is not None:
        if not isinstance(data, dict):
            raise ArtifactError(f"{p}: {kind} must be a JSON object, not {json_type_name(data)}")
        if "schema_version" not in data or data["schema_version"] is None:
            raise ArtifactError(f"{p}: {kind} has no schema_version (expected {schema_version})")
        found = data["schema_version"]
        if isinstance(found, bool) or not isinstance(found, int):
            raise ArtifactError(f"{p}: {kind} schema_version must be the integer {schema_version}, "
                                f"not {json_type_name(found)} {_short(repr(found), 40)}")
        if found != schema_version:
            raise ArtifactError(
                f"{p}: {kind} has schema_version {found!r}; this version of adaptforce "
                f"reads {schema_version}"
            )
    return data


def json_type_name(value: Any) -> str:
    """The JSON name of a parsed value's type, for messages (``"a number"``, ``"an array"``)."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, int | float):
        return "a number"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, list):
        return "an array"
    if isinstance(value, dict):
        return "an object"
    return type(value).__name__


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

    Object arrays are refused (``allow_pickle=False``): an artifact must be plain data. The
    ``schema_version`` array must hold one integer (a float such as ``1.7`` is refused, not
    truncated).
    """
    p = check_input_file(path, kind=kind)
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
        if raw.size != 1 or raw.dtype.kind not in "iu":
            shown = raw.ravel()[0].item() if raw.size == 1 else f"{raw.size} values"
            raise ArtifactError(f"{p}: {kind} has a malformed schema_version: must be the integer "
                                f"{schema_version}, got {shown!r} ({raw.dtype})")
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
