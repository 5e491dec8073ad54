"""The package's layout rules (CONTRIBUTING.md): the library never imports the recipes, no
module takes a private name from another of this project's modules, and the library's
modules import each other without a circle."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
LIB = ROOT / "torchrl_teleop"
RECIPE_MODULES = {p.stem for p in (ROOT / "recipes").glob("*.py")}


def _module(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: Path):
    """(imported module, names, at module level) of every import in the file."""
    tree = ast.parse(path.read_text())
    package = _module(path) if path.name == "__init__.py" else _module(path).rpartition(".")[0]
    top = set(map(id, tree.body))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, [], id(node) in top
        elif isinstance(node, ast.ImportFrom):
            mod = node.module or ""
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join([*base, mod] if mod else base)
            yield mod, [a.name for a in node.names], id(node) in top


def _files(*folders):
    return [p for f in folders for p in sorted((ROOT / f).rglob("*.py"))]


def test_the_library_does_not_import_the_recipes():
    bad = []
    for path in _files("torchrl_teleop"):
        for mod, _, _ in _imports(path):
            if mod.split(".")[0] in RECIPE_MODULES | {"recipes"}:
                bad.append(f"{path.relative_to(ROOT)} imports {mod}")
    assert not bad, bad


def test_no_private_name_of_another_module():
    bad = []
    for path in _files("torchrl_teleop", "recipes", "benchmarks"):
        here = _module(path)
        for mod, names, _ in _imports(path):
            if not mod.startswith("torchrl_teleop") or mod == here:
                continue
            for name in names:
                if name.startswith("_") and not name.startswith("__"):
                    bad.append(f"{path.relative_to(ROOT)}: from {mod} import {name}")
    assert not bad, bad


def test_no_import_circle_in_the_library():
    graph = {}
    modules = {_module(p) for p in _files("torchrl_teleop")}
    for path in _files("torchrl_teleop"):
        here = _module(path)
        deps = set()
        for mod, names, top in _imports(path):
            if not mod.startswith("torchrl_teleop"):
                continue  # (imports inside functions count too: a lazy import hides a circle, it does not remove it)
            for target in [f"{mod}.{n}" for n in names] + [mod]:
                if target in modules and target != here:
                    deps.add(target)
                    break
        graph[here] = deps
    # A package's __init__ importing its own submodules is how packages work: not a circle.
    def edges(m):
        return {d for d in graph.get(m, ()) if not m.startswith(d + ".") and not d.startswith(m + ".")}

    state, cycle = {}, []

    def visit(m, stack):
        state[m] = 1
        for d in edges(m):
            if state.get(d) == 1:
                cycle.append(stack[stack.index(d):] + [d])
            elif d not in state:
                visit(d, stack + [d])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    assert not cycle, cycle
