"""The package's layout rules (CONTRIBUTING.md): the library never imports the recipes, no
module takes a private name from another of this project's modules, the library's
modules import each other without a circle, no script imports another, nothing edits
``sys.path``, the held-out seed and the run folder's file names have one owner each, the
training entry point stays short and the package keeps few public flat modules."""

import ast
from pathlib import Path


ROOT = Path(__file__).resolve().parents[2]
LIB = ROOT / "torchrl_teleop"
#: Every script under recipes/ (its own folder and paper/).
SCRIPTS = sorted((ROOT / "recipes").rglob("*.py"))
RECIPE_MODULES = {p.stem for p in SCRIPTS}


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


def _constants(path: Path):
    """(line, value) of every constant in the file's code (docstrings and comments are prose)."""
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Constant):
            yield node.lineno, node.value


def test_no_script_imports_another_script():
    """What two scripts share lives in the package: a script imports the package, never a
    script beside it (nor one loaded from its path)."""
    assert {"evaluate_classical", "plot_run", "grid_status"} <= RECIPE_MODULES
    bad = []
    for path in SCRIPTS:
        for mod, _, _ in _imports(path):
            if mod.split(".")[0] in RECIPE_MODULES | {"recipes", "paper"}:
                bad.append(f"{path.relative_to(ROOT)} imports {mod}")
        text = path.read_text()
        if "spec_from_file_location" in text or "import_module(" in text:
            bad.append(f"{path.relative_to(ROOT)} loads a module from a path")
    assert not bad, bad


def test_nothing_edits_sys_path():
    """The package is installed (editable in a checkout); a script or a test finds it, and a
    test loads a script with tests/_recipes.py. Only tests/conftest.py puts tests/ on the path."""
    bad = []
    for path in _files("recipes", "benchmarks", "torchrl_teleop", "tests"):
        if path == ROOT / "tests" / "conftest.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Attribute) and (
                    (node.attr == "path" and isinstance(node.value, ast.Name) and node.value.id == "sys")
                    or node.attr == "syspath_prepend"):
                bad.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert not bad, bad


def test_the_held_out_seed_has_one_owner():
    owner = LIB / "scenarios.py"
    found = [(p, line) for p in _files("recipes", "torchrl_teleop") for line, v in _constants(p)
             if v == 31337 and not isinstance(v, bool)]
    assert [p for p, _ in found if p == owner] == [owner], "scenarios.HELD_OUT_SEED is the owner"
    assert [f"{p.relative_to(ROOT)}:{line}" for p, line in found if p != owner] == []


def test_the_run_folder_file_names_have_one_owner():
    """``"metrics.csv"`` is named in torchrl_teleop.trainers.run_folder only; the scripts and
    benchmarks name no run-folder file by its literal either."""
    owner = LIB / "trainers" / "run_folder.py"
    bad = [f"{p.relative_to(ROOT)}:{line}" for p in _files("recipes", "benchmarks", "torchrl_teleop")
           if p != owner for line, v in _constants(p) if v == "metrics.csv"]
    names = {"metrics.csv", "eval.json", "policy.pt", "checkpoint.pt"}
    bad += [f"{p.relative_to(ROOT)}:{line} {v}" for p in _files("recipes", "benchmarks")
            for line, v in _constants(p) if v in names]
    assert not bad, bad


def test_the_training_entry_point_is_short():
    """The training loop is the package's (torchrl_teleop.trainers); the recipe is a short main."""
    lines = (ROOT / "recipes" / "bsac_freefloating.py").read_text().splitlines()
    assert len(lines) <= 120, len(lines)


def test_few_public_flat_modules():
    flat = sorted(p.stem for p in LIB.glob("*.py") if not p.stem.startswith("_"))
    assert len(flat) <= 6, flat


def test_no_re_export_hub():
    """A module whose only code is imports of other modules' names (as ``experiment.py`` was) is
    a hub; a package's ``__init__`` exporting its own submodules is not."""
    hubs = []
    for path in LIB.rglob("*.py"):
        if path.name == "__init__.py" or path.stem == "_moved":
            continue
        body = [n for n in ast.parse(path.read_text()).body
                if not (isinstance(n, ast.Expr) and isinstance(n.value, ast.Constant))]  # the docstring
        code = [n for n in body if not isinstance(n, (ast.Import, ast.ImportFrom))
                and not (isinstance(n, ast.Assign) and any(getattr(t, "id", "") == "__all__" for t in n.targets))]
        imported = [n for n in body if isinstance(n, ast.ImportFrom) and (n.module or "").startswith("torchrl_teleop")]
        if imported and not code:
            hubs.append(str(path.relative_to(ROOT)))
    assert not hubs, hubs
