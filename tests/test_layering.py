"""The package layering of docs/architecture.md holds: no two packages of tubeloc import each other.

Imports are read with ``ast`` from ``src/tubeloc`` (module level and inside functions alike), so a
cycle comes back the moment someone writes one, whether or not it would fail at import time.
"""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "tubeloc"


def package_imports(root: Path = SRC) -> dict[str, set[str]]:
    """``{package: {other packages it imports}}``; a top-level module counts as a package."""
    graph: dict[str, set[str]] = defaultdict(set)
    for path in root.rglob("*.py"):
        package = path.relative_to(root).parts[0].removesuffix(".py")
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                parts = name.split(".")
                if parts[0] == "tubeloc" and len(parts) > 1 and parts[1] != package:
                    graph[package].add(parts[1])
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return [*stack[stack.index(nxt) :], nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (found := visit(node)):
            return found
    return None


def test_no_package_cycle() -> None:
    cycle = _cycle(package_imports())
    assert cycle is None, "package import cycle: " + " -> ".join(cycle or [])


def test_the_checker_finds_a_cycle(tmp_path: Path) -> None:
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "x.py").write_text("from tubeloc.b import y\n")
    (tmp_path / "b.py").write_text("def f():\n    import tubeloc.a.x\n")
    (tmp_path / "c.py").write_text("import tubeloc.b\nfrom . import d\n")
    graph = package_imports(tmp_path)
    assert graph == {"a": {"b"}, "b": {"a"}, "c": {"b"}}
    assert _cycle(graph) == ["a", "b", "a"]
    assert _cycle({"a": {"b"}, "b": {"c"}}) is None


def test_nn_does_not_import_describe() -> None:
    assert "describe" not in package_imports()["nn"]
