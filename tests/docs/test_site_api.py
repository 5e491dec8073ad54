"""The API reference of the documentation site (docs/api/*.rst) lists every public name of
the package once: a package's ``__all__``, and for each public module the names of its own
``__all__`` (else its public top-level definitions) that its package does not export. A new
public name that no page lists fails here, before it goes missing from the site. Reads the
pages' text and imports the package; builds nothing."""

import ast
import importlib
import pkgutil
import re
from collections import Counter
from pathlib import Path

import torchrl_teleop

ROOT = Path(__file__).resolve().parents[2]
API = ROOT / "docs" / "api"
#: The reference's pages: one per area, each opening with its package or module.
AREAS = {
    "transforms": "torchrl_teleop.transforms",
    "envs": "torchrl_teleop.envs",
    "objectives": "torchrl_teleop.objectives",
    "modules": "torchrl_teleop.modules",
    "trainers": "torchrl_teleop.trainers",
    "link": "torchrl_teleop.link",
    "policies": "torchrl_teleop.policies",
    "algorithms": "torchrl_teleop.algorithms",
    "scenarios": "torchrl_teleop.scenarios",
    "env_factory": "torchrl_teleop.env_factory",
    "evaluation": "torchrl_teleop.evaluation",
    "files": "torchrl_teleop.files",
}


def public_names(modname: str) -> list[str]:
    """``__all__``, else the public classes, functions and assigned names the module defines."""
    module = importlib.import_module(modname)
    if hasattr(module, "__all__"):
        return list(module.__all__)
    names = []
    for node in ast.parse(Path(module.__file__).read_text()).body:
        if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            names.append(node.name)
        elif isinstance(node, ast.Assign):
            names += [t.id for t in node.targets if isinstance(t, ast.Name)]
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            names.append(node.target.id)
    return [n for n in dict.fromkeys(names) if not n.startswith("_")]


def expected(package: str) -> list[str]:
    """The documented names of an area: the package's, then each public module's own."""
    out = [f"{package}.{n}" for n in public_names(package)]
    module = importlib.import_module(package)
    exported = set(public_names(package))
    for info in pkgutil.iter_modules(getattr(module, "__path__", []), prefix=package + "."):
        if not info.name.rpartition(".")[2].startswith("_"):
            out += [f"{info.name}.{n}" for n in public_names(info.name) if n not in exported]
    return out


def listed(page: Path) -> list[str]:
    """The full names of the autosummary entries of a page (under its ``currentmodule``)."""
    names, module, in_summary = [], None, False
    for line in page.read_text().splitlines():
        if m := re.match(r"\.\. currentmodule:: (\S+)", line):
            module = m.group(1)
        if line.startswith(".. autosummary::"):
            in_summary = True
            continue
        if in_summary:
            if line.strip() and not line.startswith("   "):
                in_summary = False
            elif (entry := line.strip()) and not entry.startswith(":"):
                names.append(f"{module}.{entry}")
    return names


def test_every_area_has_a_page_in_the_index():
    index = (API / "index.rst").read_text()
    assert {p.stem for p in API.glob("*.rst")} - {"index"} == set(AREAS)
    for page in AREAS:
        assert f"\n   {page}\n" in index, page


def test_each_page_lists_every_public_name_of_its_area_once():
    problems = {}
    for page, package in AREAS.items():
        names = listed(API / f"{page}.rst")
        want = expected(package)
        twice = [n for n, c in Counter(names).items() if c > 1]
        missing = sorted(set(want) - set(names))
        extra = sorted(set(names) - set(want))
        if twice or missing or extra:
            problems[page] = {"twice": twice, "missing": missing, "not public": extra}
    assert not problems, problems


def test_the_areas_cover_the_package():
    """Every public module of the package belongs to one area."""
    modules = {info.name for info in pkgutil.walk_packages(torchrl_teleop.__path__, prefix="torchrl_teleop.")
               if not any(part.startswith("_") for part in info.name.split(".")[1:])}
    covered = {m for m in modules if any(m == p or m.startswith(p + ".") for p in AREAS.values())}
    assert modules == covered, sorted(modules - covered)
