"""docs/design.md's module map names every module of backend/ and estimators/, and nothing that is gone."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("backend", "estimators")
ENTRY = re.compile(r"^( *)(\w+/|\w+\.py(?:, \w+\.py)*)(?: |$)")  # a map line: indent, a package or modules


def mapped_modules(design: str) -> set[str]:
    """Module paths (``backend/link/live.py``) of the module map: the code block after "## Module map", where
    ``name/`` opens a package at its indent and ``file.py`` lines (or comma-separated lists) name its modules."""
    block = design.split("## Module map", 1)[1].split("```")[1]
    stack: list[tuple[int, str]] = []
    found: set[str] = set()
    for line in block.splitlines():
        match = ENTRY.match(line)
        if not match:
            continue
        indent, names = len(match.group(1)), match.group(2)
        while stack and stack[-1][0] >= indent:
            stack.pop()
        if names.endswith("/"):
            stack.append((indent, names.rstrip("/")))
            continue
        parents = "/".join(part for _, part in stack)
        for name in names.split(", "):
            if parents.split("/")[0] in PACKAGES:
                found.add(f"{parents}/{name}")
    return found


def test_the_module_map_matches_the_tree() -> None:
    design = (ROOT / "docs" / "design.md").read_text()
    tree = {p.relative_to(ROOT).as_posix() for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")
            if p.name != "__init__.py" and "__pycache__" not in p.parts}
    mapped = mapped_modules(design)
    assert not tree - mapped, f"modules missing from docs/design.md's module map: {sorted(tree - mapped)}"
    assert not mapped - tree, f"docs/design.md's module map names modules that do not exist: {sorted(mapped - tree)}"


def test_the_notes_are_linked_from_the_index() -> None:
    index = (ROOT / "docs" / "README.md").read_text()
    for page in (ROOT / "docs").glob("*.md"):
        assert page.name == "README.md" or f"({page.name})" in index, f"docs/README.md does not link {page.name}"
