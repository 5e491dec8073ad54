"""Safe defaults: no file is unpickled with code execution (torch.load without weights_only), and every
script's output default lands under runs/ (untracked): committed results are written only
when a flag names their folder."""

import argparse
import pickle
import re
from pathlib import Path

import pytest
import torch
from _recipes import load_recipe
from test_newcomer_cli import SCRIPTS, _actions, parser_of

ROOT = Path(__file__).resolve().parents[2]
UNSAFE = re.compile(r"weights_only\s*=\s*" + "False")


def test_no_unsafe_load_anywhere():
    files = [p for d in ("torchrl_teleop", "recipes", "benchmarks", "hydra_plugins", "tests") for p in (ROOT / d).rglob("*.py")]
    files += [p for p in ROOT.glob("*.md")] + list((ROOT / "docs").glob("*.md"))
    assert len(files) > 50
    assert [str(p.relative_to(ROOT)) for p in files if UNSAFE.search(p.read_text())] == []


class _Payload:
    def __reduce__(self):
        return (print, ("this must never run",))


def test_do_sweep_reads_a_policy_without_running_its_pickle(tmp_path, capsys):
    ds = load_recipe("paper/do_sweep", "do_sweep_safety")
    run = tmp_path / "run"
    run.mkdir()
    torch.save({"meta": {"frames": 70000}, "x": _Payload()}, run / "policy.pt")
    with pytest.raises(pickle.UnpicklingError):
        ds.run_policy(run, 70000)
    assert "must never run" not in capsys.readouterr().out


def _path_defaults(name, monkeypatch):
    for flag, a in _actions(parser_of(name, monkeypatch)):
        if a.default not in (None, argparse.SUPPRESS) and isinstance(a.default, (str, Path)) and (
                "--out" in flag or "--root" in flag or flag.endswith("--json")):
            yield flag, str(a.default)


@pytest.mark.parametrize("name", SCRIPTS)
def test_output_defaults_are_under_runs(name, monkeypatch):
    bad = [(f, d) for f, d in _path_defaults(name, monkeypatch) if not d.startswith("runs")]
    assert bad == [], f"{name}: output defaults outside runs/: {bad}"


def test_the_scripts_that_wrote_committed_folders_by_default_now_write_runs(monkeypatch):
    got = {name: dict(_path_defaults(name, monkeypatch)) for name in
           ("delay_transfer", "obstacle_variants", "evaluate_robustness", "evaluate_classical")}
    assert got["delay_transfer"]["--out"] == "runs/delay_transfer"
    assert got["obstacle_variants"]["--out"] == "runs/obstacle_variants"
    assert got["evaluate_robustness"]["--out"] == "runs/robustness"
    assert {d for f, d in got["evaluate_classical"].items()} == {"runs/classical"}


def test_obstacle_variants_records_a_command_that_reruns_as_written(tmp_path, monkeypatch):
    """Labels with spaces are quoted in variants.md's command, so it parses back to the argv."""
    import shlex

    ov = load_recipe("obstacle_variants", "obstacle_variants_safety")
    monkeypatch.setattr(ov, "evaluate", lambda *a, **k: {"success_rate": 1.0, "steps_mean": 50.0, "collision_rate": 0.0,
                                                          "episodes": k["episodes"], "return_mean": 1.0,
                                                          "success_rate_stderr": 0.0, "steps_std": 0.0})
    argv = ["--variant", "direct transfer (no obstacles)=results/bsac_d6_policy.pt", "--layouts", "side", "--seeds", "0",
            "--episodes", "1", "--out", str(tmp_path / "v")]
    ov.main(argv)
    text = (tmp_path / "v" / "variants.md").read_text()
    cmd = text.split("Command: `python recipes/obstacle_variants.py ", 1)[1].split("`", 1)[0]
    assert shlex.split(cmd) == argv
