"""The documentation's examples run, and the README's links lead somewhere.

Every fenced ```python block of README.md and docs/**/*.md is executed, each in a fresh
namespace and in its own temporary working directory (a block that needs a file makes it, or
uses the package's built-in scenario). A block that cannot run here (it needs a real arm) is
marked explicitly, either in its info string (```python title="not run: ...") or with an
HTML comment ``<!-- no-test -->`` on the line before it. Such a block is not executed, but it
must compile and its imports must resolve; every one is listed in NOT_RUN below and reported
as a warning, so none is left out silently.
"""

from __future__ import annotations

import ast
import re
import unicodedata
import warnings
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / "docs"
README = ROOT / "README.md"

# Blocks that are marked not run, per file: adding one means adding it here (keep them rare:
# hardware only).
NOT_RUN = {"docs/robots.md": 1}

# The README's first two shell blocks: the two commands of the project, verbatim.
DEMO_COMMAND = (
    'python3 -m venv .venv && . .venv/bin/activate && pip install -e ".[train]" && adaptforce demo --out demo_out'
)
TEST_COMMAND = 'python3 -m venv .venv && . .venv/bin/activate && pip install -e ".[test]" && pytest'

_FENCE = re.compile(r"^(?P<indent>[ \t]*)(?P<fence>`{3,}|~{3,})\s*(?P<info>.*)$")
_NO_TEST = "<!-- no-test -->"


@dataclass(frozen=True)
class Block:
    path: str  # relative to the repository root
    line: int  # 1-based line of the opening fence
    lang: str
    info: str
    code: str
    not_run: bool

    @property
    def id(self) -> str:
        return f"{self.path}:{self.line}"


def markdown_files() -> list[Path]:
    return [README, *sorted(DOCS.rglob("*.md"))]


def fenced_blocks(path: Path) -> list[Block]:
    """Every fenced code block of a Markdown file (also inside admonitions and lists)."""
    lines = path.read_text(encoding="utf-8").splitlines()
    rel = path.relative_to(ROOT).as_posix()
    blocks: list[Block] = []
    i = 0
    while i < len(lines):
        m = _FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        indent, fence, info = m["indent"], m["fence"], m["info"].strip()
        body: list[str] = []
        j = i + 1
        while j < len(lines):
            close = lines[j].strip()
            if close.startswith(fence[0] * len(fence)) and not close.strip(fence[0]):
                break
            body.append(lines[j][len(indent):] if lines[j].startswith(indent) else lines[j].lstrip())
            j += 1
        lang = re.split(r"[\s{]", info.lstrip("{. "), maxsplit=1)[0].lower() if info else ""
        before = next((lines[k].strip() for k in range(i - 1, -1, -1) if lines[k].strip()), "")
        not_run = bool(re.search(r"title=\"not run", info)) or before == _NO_TEST
        blocks.append(Block(rel, i + 1, lang, info, "\n".join(body) + "\n", not_run))
        i = j + 1
    return blocks


def python_blocks() -> list[Block]:
    return [b for p in markdown_files() for b in fenced_blocks(p) if b.lang in ("python", "py")]


PYTHON_BLOCKS = python_blocks()


def test_docs_have_python_examples() -> None:
    assert len([b for b in PYTHON_BLOCKS if b.path == "README.md" and not b.not_run]) >= 1
    assert len([b for b in PYTHON_BLOCKS if not b.not_run]) >= 10


@pytest.mark.parametrize("block", PYTHON_BLOCKS, ids=[b.id for b in PYTHON_BLOCKS])
def test_python_block_runs(block: Block, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    code = compile(block.code, block.id, "exec")
    if block.not_run:
        # Not run (it needs a real arm): its imports must still resolve.
        tree = ast.parse(block.code)
        imports = [node for node in tree.body if isinstance(node, ast.Import | ast.ImportFrom)]
        exec(compile(ast.Module(body=imports, type_ignores=[]), block.id, "exec"), {"__name__": "__docs__"})
        return
    exec(code, {"__name__": "__docs__"})


def test_not_run_blocks_are_counted_and_reported() -> None:
    counts: dict[str, int] = {}
    for b in PYTHON_BLOCKS:
        if b.not_run:
            counts[b.path] = counts.get(b.path, 0) + 1
    listed = ", ".join(f"{b.id} ({b.info if 'title=' in b.info else _NO_TEST})" for b in PYTHON_BLOCKS if b.not_run)
    if listed:
        warnings.warn(f"{sum(counts.values())} python block(s) in the docs are not run: {listed}", stacklevel=1)
    assert counts == NOT_RUN, f"blocks marked not run changed: {counts} (expected {NOT_RUN}); update NOT_RUN"


def test_readme_starts_with_the_two_commands() -> None:
    shell = [b for b in fenced_blocks(README) if b.lang in ("bash", "sh", "shell", "console")]
    assert [b.code.strip() for b in shell[:2]] == [DEMO_COMMAND, TEST_COMMAND]
    first = next(b for b in fenced_blocks(README))
    assert first.lang == "bash" and first.code.strip() == DEMO_COMMAND


# --------------------------------------------------------------------------------------
# Links
# --------------------------------------------------------------------------------------

_LINK = re.compile(r"!?\[(?:[^\]\[]|\[[^\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
_HTML_LINK = re.compile(r"""(?:src|href)\s*=\s*["']([^"']+)["']""")
_HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$")


def _slug(text: str) -> str:
    # Python-Markdown's toc slugify (what MkDocs uses for heading anchors).
    text = re.sub(r"\{[^}]*\}\s*$", "", text)  # attr_list
    text = re.sub(r"`([^`]*)`", r"\1", text)
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", text)
    text = re.sub(r"<[^>]+>", "", text).replace("*", "")
    text = unicodedata.normalize("NFKD", text).encode("ascii", "ignore").decode("ascii")
    text = re.sub(r"[^\w\s-]", "", text).strip().lower()
    return re.sub(r"[-\s]+", "-", text)


def anchors(path: Path) -> set[str]:
    """The anchors of a Markdown file's headings (and explicit ``{#id}`` attributes)."""
    found: set[str] = set()
    in_code = False
    for line in path.read_text(encoding="utf-8").splitlines():
        if _FENCE.match(line):
            in_code = not in_code
            continue
        m = _HEADING.match(line) if not in_code else None
        if m:
            explicit = re.search(r"\{[^}]*#([\w-]+)[^}]*\}\s*$", m[2])
            found.add(explicit[1] if explicit else _slug(m[2]))
    return found


def _prose(path: Path) -> str:
    # The file without its code blocks and code spans (links in code are not links).
    keep: list[str] = []
    in_code = False
    for line in path.read_text(encoding="utf-8").splitlines():
        if _FENCE.match(line):
            in_code = not in_code
            continue
        if not in_code:
            keep.append(re.sub(r"`[^`]*`", "", line))
    return "\n".join(keep)


def relative_links(path: Path) -> list[str]:
    text = _prose(path)
    targets = _LINK.findall(text) + _HTML_LINK.findall(text)
    return [t for t in targets if not re.match(r"^[a-z][a-z0-9+.-]*:|^//|^#", t, re.I)]


def test_readme_links_point_to_existing_files_and_pages() -> None:
    links = relative_links(README)
    assert any(link.startswith("docs/") for link in links), "the README links to the docs"
    broken = []
    for link in links:
        target, _, anchor = link.partition("#")
        dest = (README.parent / target).resolve()
        if not dest.exists():
            broken.append(f"{link}: no such file")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            broken.append(f"{link}: no heading #{anchor} in {target}")
    assert not broken, "broken links in README.md:\n" + "\n".join(broken)

