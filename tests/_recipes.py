"""Loading the scripts under recipes/ as modules in the tests."""

import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def load_recipe(name: str, alias: str | None = None):
    """``recipes/<name>.py`` as a module, registered in sys.modules (its dataclasses look
    their module up there)."""
    spec = importlib.util.spec_from_file_location(alias or name, ROOT / "recipes" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod
