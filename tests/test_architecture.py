"""The package's layout rules (issue 10): data flows one way, so no module imports another that
(directly or through others) imports it back; no module grows past ~500 lines."""

from __future__ import annotations

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "sb_mitsuba"


def package_imports(pkg: Path = PKG) -> dict[str, set[str]]:
    """module name → names of the sb_mitsuba modules it imports anywhere in its body
    (function-local imports included: a cycle through one is still a cycle)."""
    mods = {p.stem for p in pkg.glob("*.py") if p.stem != "__init__"}
    graph: dict[str, set[str]] = {}
    for m in sorted(mods):
        deps: set[str] = set()
        for node in ast.walk(ast.parse((pkg / f"{m}.py").read_text())):
            if isinstance(node, ast.ImportFrom):
                if node.level == 1 and node.module:
                    deps.add(node.module.split(".")[0])
                elif node.level == 1:  # from . import x
                    deps.update(a.name for a in node.names)
                elif node.module and node.module.startswith("sb_mitsuba."):
                    deps.add(node.module.split(".")[1])
            elif isinstance(node, ast.Import):
                deps.update(a.name.split(".")[1] for a in node.names
                            if a.name.startswith("sb_mitsuba."))
        graph[m] = (deps & mods) - {m}
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle as [a, b, ..., a], or None."""
    state: dict[str, int] = {}  # 1 on the stack, 2 done
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        stack.append(n)
        for d in sorted(graph.get(n, ())):
            if state.get(d) == 1:
                return stack[stack.index(d):] + [d]
            if d not in state and (c := visit(d)):
                return c
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state and (c := visit(n)):
            return c
    return None


def test_cycle_finder_finds_a_planted_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None


def test_no_import_cycle_inside_the_package():
    graph = package_imports()
    assert len(graph) > 10 and graph["optimize"], graph  # the walk sees the imports
    cycle = find_cycle(graph)
    assert cycle is None, " → ".join(cycle)


def test_modules_stay_small():
    sizes = {p.name: len(p.read_text().splitlines()) for p in PKG.glob("*.py")}
    assert sizes["optimize.py"] <= 300, sizes["optimize.py"]
    big = {k: v for k, v in sizes.items() if v > 520}
    assert not big, big
