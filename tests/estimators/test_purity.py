"""estimators/ is pure numerics (DESIGN.md): only the allowed imports, and no file or clock access."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import estimators

ALLOWED = {"__future__", "collections", "dataclasses", "math", "typing", "numpy", "scipy", "numba", "estimators"}
FORBIDDEN_CALLS = {"open", "print", "input", "exec", "eval"}
FILES = sorted(Path(estimators.__file__).parent.glob("*.py"))


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.name)
def test_only_numerical_imports_and_no_io(path: Path) -> None:
    tree = ast.parse(path.read_text(), filename=str(path))
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            imported.add(node.module.split(".")[0])
    assert imported <= ALLOWED, f"{path.name} imports {sorted(imported - ALLOWED)}"
    calls = {node.func.id for node in ast.walk(tree)
             if isinstance(node, ast.Call) and isinstance(node.func, ast.Name)}
    assert not calls & FORBIDDEN_CALLS, f"{path.name} calls {sorted(calls & FORBIDDEN_CALLS)}"
