"""The package's layout rules: the folders are the pipeline's stages, in order, and data flows one
way: a stage imports only the top level's shared modules and the stages below it, no module
imports another that (directly or through others) imports it back, no module grows past ~520
lines, and every test file sits in the folder of what it tests."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "sb_mitsuba"

#: The pipeline's stages, bottom first: a stage may import only the stages before it.
STAGES = ["scene", "render", "flow", "guidance", "style", "evaluate", "optim", "outputs", "batch"]
#: Top-level modules every stage may use (they import no stage).
SHARED = {"errors", "config", "cache", "progress", "memory", "precision"}
#: Top-level modules above every stage.
ENTRY = {"cli", "display", "runs"}


def module_name(path: Path, pkg: Path = PKG) -> str:
    """'scene.imageio' for sb_mitsuba/scene/imageio.py, 'cli' for sb_mitsuba/cli.py."""
    rel = path.relative_to(pkg).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def _resolve(mod: str, node: ast.ImportFrom | ast.Import, is_pkg: bool) -> set[str]:
    """Dotted names (relative to the package) that one import statement of ``mod`` names."""
    if isinstance(node, ast.Import):
        return {a.name[len("sb_mitsuba."):] for a in node.names if a.name.startswith("sb_mitsuba.")}
    if node.level == 0:
        if node.module == "sb_mitsuba":
            return {a.name for a in node.names}
        if node.module and node.module.startswith("sb_mitsuba."):
            base = node.module[len("sb_mitsuba."):]
            return {base} | {f"{base}.{a.name}" for a in node.names}
        return set()
    here = mod.split(".") if mod else []
    if not is_pkg:
        here = here[:-1]
    base_parts = here[: len(here) - (node.level - 1)] if node.level > 1 else here
    base = ".".join(base_parts + ([node.module] if node.module else []))
    names = {f"{base}.{a.name}" if base else a.name for a in node.names}
    return ({base} if base else set()) | names


def package_imports(pkg: Path = PKG) -> dict[str, set[str]]:
    """module name → names of the sb_mitsuba modules it imports anywhere in its body
    (function-local imports included: a cycle through one is still a cycle). Package faces
    (``__init__.py``) are modules too, named after their folder."""
    files = {module_name(p, pkg): p for p in pkg.rglob("*.py")}
    files.pop("", None)  # the package's own __init__: the lazy public API
    mods = set(files)
    graph: dict[str, set[str]] = {}
    for m, p in sorted(files.items()):
        deps: set[str] = set()
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, ast.ImportFrom | ast.Import):
                deps |= _resolve(m, node, p.name == "__init__.py")
        graph[m] = (deps & mods) - {m}
    return graph


def stage_of(mod: str) -> str:
    return mod.split(".")[0]


def back_arrows(graph: dict[str, set[str]]) -> list[str]:
    """Imports that break the stage order, as 'a → b' lines."""
    rank = {s: i for i, s in enumerate(STAGES)}
    bad = []
    for m, deps in sorted(graph.items()):
        sm = stage_of(m)
        for d in sorted(deps):
            sd = stage_of(d)
            if sd == sm or sd in SHARED:
                continue
            if sm in ENTRY:  # the entry points (their own cycles: the cycle test)
                continue
            if sm in SHARED:
                bad.append(f"{m} → {d} (a shared module imports a stage)")
            elif sd in ENTRY:
                bad.append(f"{m} → {d} (imports the entry point)")
            elif rank[sd] > rank[sm]:
                bad.append(f"{m} → {d} ({sm} is below {sd})")
    return bad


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


def test_back_arrow_finder_finds_a_planted_arrow():
    assert back_arrows({"scene.scene": {"optim.optimize"}}) == [
        "scene.scene → optim.optimize (scene is below optim)"]
    assert back_arrows({"config": {"render.render"}})
    assert back_arrows({"optim.optimize": {"scene.scene", "config"}}) == []


def test_the_import_reader_sees_relative_and_absolute_imports(tmp_path):
    pkg = tmp_path / "sb_mitsuba"
    (pkg / "scene").mkdir(parents=True)
    (pkg / "optim").mkdir()
    (pkg / "scene" / "__init__.py").write_text('"""x"""\n')
    (pkg / "scene" / "a.py").write_text("def f():\n    from ..optim.b import g\n")
    (pkg / "optim" / "b.py").write_text("from sb_mitsuba.scene import a\nfrom . import c\n")
    (pkg / "optim" / "c.py").write_text("from ..config import X\n")
    (pkg / "config.py").write_text("")
    g = package_imports(pkg)
    assert g["scene.a"] == {"optim.b"}
    assert g["optim.b"] == {"scene", "scene.a", "optim.c"}
    assert g["optim.c"] == {"config"}


def test_stages_are_the_folders():
    folders = {p.name for p in PKG.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    assert folders == set(STAGES), folders
    top = {p.stem for p in PKG.glob("*.py")} - {"__init__"}
    assert top == SHARED | ENTRY, top


@pytest.mark.parametrize("stage", STAGES)
def test_each_stage_says_what_it_owns(stage):
    face = (PKG / stage / "__init__.py").read_text()
    doc = ast.get_docstring(ast.parse(face))
    assert doc and "must not" in doc, f"{stage}/__init__.py: say what it owns and must not import"
    assert len(face.splitlines()) < 40 and "def " not in face, "a stage's face only describes it"


def test_no_import_runs_back_up_the_pipeline():
    graph = package_imports()
    assert len(graph) > 30 and graph["optim.optimize"], graph  # the walk sees the imports
    bad = back_arrows(graph)
    assert not bad, "\n".join(bad)


def test_no_import_cycle_inside_the_package():
    cycle = find_cycle(package_imports())
    assert cycle is None, " → ".join(cycle)


def test_modules_stay_small():
    sizes = {str(p.relative_to(PKG)): len(p.read_text().splitlines()) for p in PKG.rglob("*.py")}
    assert sizes["optim/optimize.py"] <= 300, sizes["optim/optimize.py"]
    big = {k: v for k, v in sizes.items() if v > 520}
    assert not big, big


def test_tests_mirror_the_package():
    """A test named after a module sits in that module's stage folder."""
    where = {p.stem: module_name(p).rsplit(".", 1)[0] if "." in module_name(p) else ""
             for p in PKG.rglob("*.py") if p.name != "__init__.py"}
    misplaced = []
    for t in (ROOT / "tests").rglob("test_*.py"):
        name = t.stem[len("test_"):]
        if name in where:
            want = ROOT / "tests" / where[name] if where[name] else ROOT / "tests"
            if t.parent != want:
                misplaced.append(f"{t.relative_to(ROOT)} → {want.relative_to(ROOT)}")
    assert not misplaced, misplaced
