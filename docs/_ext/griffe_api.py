"""Griffe extension for the API reference (``mkdocs.yml`` loads it; it never changes ``src``).

1. **A package's re-exports are its public API.** A package ``__init__`` of adaptforce
   re-exports the public names of its submodules (``from .solver import solve_policies``).
   Griffe treats an imported name as private unless the package lists it in ``__all__``, so a
   package without ``__all__`` would render as an empty page. Such a re-export is marked public
   when its module is a package ``__init__`` without ``__all__`` (where ``__all__`` exists, it
   alone decides, as in Python), its name does not start with an underscore (private names
   that tests import, such as ``_fit``, stay out) and it points inside the same package
   (``from ..errors import InputError`` is documented on its own page, not here). The API pages
   reference packages only (``::: adaptforce.value_iteration``), never submodules, so the build
   does not depend on how a package is split into modules.

2. **The docstrings' reStructuredText reads as Markdown.** The docstrings are numpy style with
   Sphinx roles, simple tables and definition lists; mkdocstrings renders Markdown. Before
   griffe parses a docstring, and outside the numpy sections it parses itself (Parameters,
   Returns, Attributes, ...):

   - ``:func:`name``` (and ``:class:``, ``:meth:``, ``:mod:``, ...) becomes ```name```;
   - a line ending in ``::`` ends in ``:`` (the indented block after it is code in Markdown too);
   - a simple table (``====  ====`` borders) becomes a Markdown table (a ``Modules`` header
     right above one becomes ``Modules:``, so that griffe does not read the table as items);
   - a term with its text indented right below it becomes a bullet ``- **term**: text``.

   Every rewrite keeps the number of lines, so griffe's warnings still name the right line.

3. **A configuration field reads as one.** The config dataclasses declare their fields with
   ``adaptforce.config.param(default, doc=..., gt=..., le=...)``. Such a field is documented
   as an attribute whose value is the default and whose docstring is ``doc`` with its bounds,
   and the class signature shows the default instead of the ``param(...)`` call.
"""

from __future__ import annotations

import ast
import re
from typing import Any

import griffe

_ROLE = re.compile(r":(?:py:)?(?:func|class|meth|mod|attr|data|exc|obj|const|term|ref):`(~?)\.*([^`]+)`")
_BORDER = re.compile(r"^\s*=+(?:\s+=+)+\s*$")
_LIST_ITEM = re.compile(r"^(?:[*+-]|\d+[.)]|\|)\s")
# The numpy sections griffe parses itself (their lines are left as they are).
_NUMPY_SECTIONS = {
    "deprecated", "parameters", "other parameters", "type parameters", "returns", "yields", "receives",
    "raises", "warns", "examples", "attributes", "functions", "methods", "classes", "type aliases", "modules",
}


def _is_dashes(line: str) -> bool:
    return len(line.strip()) >= 3 and set(line.strip()) == {"-"}


def _is_header(lines: list[str], i: int) -> bool:
    return i + 1 < len(lines) and bool(lines[i].strip()) and _is_dashes(lines[i + 1])


def _cells(line: str, starts: list[int]) -> list[str]:
    return [line[a:b].strip() for a, b in zip(starts, [*starts[1:], None], strict=True)]


def _tables(lines: list[str]) -> list[str]:
    # Simple table: border, header row, border, rows..., border -> the same number of lines.
    out = list(lines)
    i = 0
    while i + 2 < len(lines):
        end = None
        if _BORDER.match(lines[i]) and _BORDER.match(lines[i + 2]):
            end = next((j for j in range(i + 3, len(lines)) if _BORDER.match(lines[j])), None)
        if end is None:
            i += 1
            continue
        starts = [m.start() for m in re.finditer(r"=+", lines[i])]
        indent = " " * starts[0]
        header = _cells(lines[i + 1], starts)
        out[i] = ""
        out[i + 1] = indent + "| " + " | ".join(header) + " |"
        out[i + 2] = indent + "|" + "---|" * len(header)
        for j in range(i + 3, end):
            out[j] = indent + "| " + " | ".join(_cells(lines[j], starts)) + " |" if lines[j].strip() else ""
        out[end] = ""
        # A numpy section header right above the table would make griffe read it as items.
        above = [k for k in range(i) if lines[k].strip()][-2:]
        if len(above) == 2 and _is_dashes(lines[above[1]]) and lines[above[0]].strip().lower() in _NUMPY_SECTIONS:
            out[above[0]] = lines[above[0]].rstrip() + ":"
        i = end + 1
    return out


def _definitions(lines: list[str]) -> list[str]:
    # "Term\n    text" (no blank line between), outside griffe's sections -> "- **Term**: text".
    out = list(lines)
    section = ""
    for i, line in enumerate(lines):
        if _is_header(lines, i):
            section = line.strip().lower()
            continue
        if section in _NUMPY_SECTIONS or i + 1 >= len(lines) or not line.strip() or line[0] == " ":
            continue
        if _LIST_ITEM.match(line) or _is_dashes(line) or _BORDER.match(line) or line.rstrip().endswith(":"):
            continue
        prev, nxt = (lines[i - 1] if i else ""), lines[i + 1]
        starts_item = not prev.strip() or prev.startswith("    ") or _is_dashes(prev)
        if starts_item and nxt.startswith("    ") and nxt[4:5] not in (" ", ""):
            out[i] = f"- **{line.strip()}**:"
    return out


def rst_to_markdown(text: str) -> str:
    """The docstring ``text`` with its roles, ``::``, tables and definition lists as Markdown."""
    lines = _definitions(_tables(text.split("\n")))
    lines = [line if line.lstrip().startswith(">>>") else re.sub(r"(\S)::$", r"\1:", line) for line in lines]
    return _ROLE.sub(_role, "\n".join(lines))


def _role(m: re.Match[str]) -> str:
    # :func:`~a.b.name` shows ``name`` (Sphinx's ~); :mod:`.fit` shows ``fit``.
    target = m[2].rsplit(".", 1)[-1] if m[1] else m[2]
    return f"`{target}`"


_BOUNDS = (("gt", ">"), ("ge", "≥"), ("lt", "<"), ("le", "≤"))


def _param_fields(cls: griffe.Class) -> None:
    # Fields declared as ``name: type = param(default, doc=..., gt=...)``.
    defaults: dict[str, Any] = {}
    for name, attr in cls.members.items():
        call = attr.value if not attr.is_alias and attr.is_attribute else None
        if not isinstance(call, griffe.ExprCall) or str(call.function).rsplit(".", 1)[-1] != "param":
            continue
        kwargs = {a.name: a.value for a in call.arguments if isinstance(a, griffe.ExprKeyword)}
        positional = [a for a in call.arguments if not isinstance(a, griffe.ExprKeyword)]
        default = positional[0] if positional else kwargs.get("default")
        if default is None and "default_factory" in kwargs:
            default = f"{kwargs['default_factory']}()"
        try:
            doc = str(ast.literal_eval(str(kwargs.get("doc", "''"))))
        except (ValueError, SyntaxError):
            doc = str(kwargs.get("doc", ""))
        bounds = ", ".join(f"{sym} {kwargs[key]}" for key, sym in _BOUNDS if key in kwargs)
        text = (doc[:1].upper() + doc[1:]).rstrip(".") + "." if doc else ""
        if bounds:
            text += f" Bounds: {bounds}."
        if attr.docstring is None and text:
            attr.docstring = griffe.Docstring(text.strip(), parent=attr)
        if default is not None:
            attr.value = default
            defaults[name] = default
    init = cls.members.get("__init__")
    if defaults and init is not None and not init.is_alias and init.is_function:
        for p in init.parameters:
            if p.name in defaults:
                p.default = defaults[p.name]


class ApiReference(griffe.Extension):
    """Re-exports as the public API, reST docstrings as Markdown, param fields as attributes."""

    def on_package(self, *, pkg: griffe.Module, **kwargs: Any) -> None:
        self._walk(pkg)

    def _walk(self, obj: griffe.Object) -> None:
        doc = obj.docstring
        if doc is not None and not getattr(doc, "_adaptforce_markdown", False):
            doc.value = rst_to_markdown(doc.value)
            doc._adaptforce_markdown = True  # type: ignore[attr-defined]
        if obj.is_class:
            _param_fields(obj)
        if obj.is_module and obj.is_init_module and obj.exports is None:
            prefix = obj.path + "."
            for name, member in obj.members.items():
                if member.is_alias and not name.startswith("_") and member.target_path.startswith(prefix):
                    member.public = True
        for member in obj.members.values():
            if not member.is_alias:
                self._walk(member)
