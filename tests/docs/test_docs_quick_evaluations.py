"""A documented evaluation command run as a quick check (``--episodes 5``) changes no tracked
file: where the command names committed results as its output it is refused before anything
runs, and every other documented output is a folder git ignores (``runs/``) or a temporary one."""

import argparse
import contextlib
import importlib.util
import io
import re
import subprocess
from pathlib import Path

import pytest
from _recipes import load_recipe

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("_docs_commands", Path(__file__).with_name("test_docs_commands.py"))
dc = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(dc)

#: script -> (the stage that evaluates, or None; the option of its output)
SCRIPTS = {"recipes/evaluate.py": (None, "json"), "recipes/teleop_live.py": (None, "json"),
           "recipes/evaluate_long_delay.py": ("evaluate", "out"), "recipes/evaluate_classical.py": ("evaluate", "out"),
           "recipes/evaluate_robustness.py": (None, "out"), "recipes/obstacle_variants.py": (None, "out")}


def _documented():
    out = []
    for path in dc.DOCS:
        for snippet in dc._snippets(path):
            for line in snippet.splitlines():
                for m in re.finditer(r"python (recipes/[a-z_]+\.py)", line):
                    if m.group(1) not in SCRIPTS:
                        continue
                    args = [a for a in dc._split(line[m.end():]) if a != "..."]
                    args = [dc.PLACEHOLDERS.get(a, a) for a in args]
                    stage = SCRIPTS[m.group(1)][0]
                    if stage and (not args or args[0] != stage) or args and args[0] in ("report", "make-trace"):
                        continue  # not the evaluating stage
                    out.append(pytest.param(m.group(1), args, id=f"{path.relative_to(ROOT)}:{m.group(1)[8:-3]}:"
                                                                   f"{' '.join(args)[:70]}"))
    return out


DOCUMENTED = _documented()


def _quick(args: list[str]) -> list[str]:
    """The command with ``--episodes 5``."""
    if "--episodes" in args:
        i = args.index("--episodes")
        return [*args[:i + 1], "5", *args[i + 2:]]
    return [*args, "--episodes", "5"]


class _Parsed(Exception):
    pass


def _output(script: str, args: list[str], monkeypatch):
    """The output the script's own parser reads from ``args`` (nothing runs)."""
    mod = load_recipe(script[len("recipes/"):-3], alias=f"_quick_{Path(script).stem}")
    original = argparse.ArgumentParser.parse_args

    def parse(self, argv=None, namespace=None):
        raise _Parsed(original(self, argv, namespace))

    with monkeypatch.context() as m:
        m.setattr(argparse.ArgumentParser, "parse_args", parse)
        with contextlib.redirect_stderr(io.StringIO()), pytest.raises(_Parsed) as e:
            mod.main(args)
    return mod, getattr(e.value.args[0], SCRIPTS[script][1])


def _status() -> str:
    return subprocess.run(["git", "status", "--porcelain", "--untracked-files=all"], capture_output=True, text=True,
                          cwd=ROOT, check=True).stdout


def _ignored(path) -> bool:
    return subprocess.run(["git", "check-ignore", "-q", str(path)], cwd=ROOT).returncode == 0


def test_the_docs_give_evaluation_commands():
    scripts = {p.values[0] for p in DOCUMENTED}
    assert set(SCRIPTS) <= scripts, set(SCRIPTS) - scripts
    assert sum(p.values[0] == "recipes/evaluate_long_delay.py" for p in DOCUMENTED) >= 3


@pytest.mark.parametrize("script, args", DOCUMENTED)
def test_a_quick_documented_evaluation_changes_no_tracked_file(script, args, monkeypatch):
    monkeypatch.chdir(ROOT)
    quick = _quick(args)
    mod, out = _output(script, quick, monkeypatch)
    if out is None:
        return  # prints only
    path = Path(out)
    if path.is_absolute() and not str(path.resolve()).startswith(str(ROOT)):
        return  # a temporary folder outside the checkout
    if subprocess.run(["git", "ls-files", "--", str(path)], capture_output=True, text=True,
                                      cwd=ROOT).stdout.strip():
        before = _status()
        with pytest.raises(SystemExit, match="quick check"):
            mod.main(quick)
        assert _status() == before
    else:
        assert _ignored(path), f"{script} {' '.join(args)}: writes {out}, which git neither tracks nor ignores"


def test_a_quick_evaluation_runs_and_writes_only_where_it_is_told(tmp_path, monkeypatch):
    """One documented command run for real, its output moved to a temporary folder."""
    monkeypatch.chdir(ROOT)
    before = _status()
    ev = load_recipe("evaluate", alias="_quick_evaluate_run")
    res = ev.main(["results/bsac_d6_policy.pt", "--delay", "4", "--obs-jitter", "2", "--episodes", "2", "--json", str(tmp_path / "e.json")])
    assert res["episodes"] == 2 and (tmp_path / "e.json").is_file()
    assert _status() == before
