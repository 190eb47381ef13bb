"""The synth modules import each other one way (no cycle, lazy imports included)."""

from __future__ import annotations

import ast
from graphlib import CycleError, TopologicalSorter
from pathlib import Path

import tubeloc.synth

SYNTH = Path(tubeloc.synth.__file__).parent


def _imports(path: Path) -> set[str]:
    """``tubeloc.synth.X`` modules imported anywhere in ``path`` (also inside functions)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        found |= {
            n
            for n in names
            if (SYNTH / f"{n.rsplit('.', 1)[-1]}.py").is_file() and n.startswith("tubeloc.synth.")
        }
    return {n.rsplit(".", 1)[-1] for n in found}


def test_no_import_cycle_between_synth_modules() -> None:
    graph = {p.stem: _imports(p) - {p.stem} for p in SYNTH.glob("*.py") if p.stem != "__init__"}
    assert "render" in graph["route"] and "conditions" in graph["render"]  # the graph is read
    assert "render" not in graph["conditions"]
    try:
        list(TopologicalSorter(graph).static_order())
    except CycleError as exc:  # pragma: no cover - the failure message
        raise AssertionError(f"import cycle among tubeloc.synth modules: {exc.args[1]}") from None
