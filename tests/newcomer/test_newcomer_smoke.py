"""The newcomer's first runs: the smoke preset trains and evaluates, a too-small budget
says how to fix it, and the recipe writes nothing outside its run folder (no Hydra
output folders, no log file in the working directory)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
from _recipes import SHORT_EPISODES, load_recipe

from torchrl_teleop.trainers.config import compose_config, run_dir, validate

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def recipe():
    return load_recipe("bsac_freefloating")


def test_the_smoke_preset_is_small_and_keeps_the_learning_settings():
    cfg = validate(compose_config(["+preset=smoke"]))
    assert cfg.collector.total_frames <= 5000 and cfg.eval.final_episodes <= 5
    assert cfg.collector.init_random_frames < cfg.collector.total_frames
    # A disposable folder of its own, never a real run's (runs/<algorithm>-<scenario>-s<seed>).
    assert run_dir(cfg).as_posix() == "runs/smoke/c-6/bsac-s0"
    assert run_dir(validate(compose_config(["+preset=smoke", "algorithm=sacas", "delay=r-4"]))).as_posix() == "runs/smoke/r-4/sacas-s0"
    # What it does not touch: the algorithm's own settings.
    default = compose_config([])
    for key in ("gamma", "lr", "tau", "alpha_init", "utd"):
        assert cfg.optim[key] == default.optim[key]


def test_the_smoke_preset_trains_and_evaluates(recipe, tmp_path):
    out = tmp_path / "smoke"
    # The preset's own budget is checked above; here a third of it goes through the same path.
    final = recipe.main(["+preset=smoke", f"run.out_dir={out}", "collector.total_frames=1000", "eval.every=500"])
    assert final["frames"] == 1000 and final["updates"] > 0
    assert json.loads((out / "eval.json").read_text())["episodes"] == 4
    assert (out / "policy.pt").exists()
    # Rerunning the smoke command replaces its folder instead of refusing.
    assert recipe.main(["+preset=smoke", f"run.out_dir={out}", "collector.total_frames=200",
                        "collector.init_random_frames=100", "eval.every=100", SHORT_EPISODES])["frames"] == 200


@pytest.mark.parametrize("overrides, fix", [
    (["collector.total_frames=2000"], "Set collector.init_random_frames=500, or raise collector.total_frames to at least 5000, or use +preset=smoke"),
    (["collector.total_frames=200", "collector.init_random_frames=0"], "Set optim.batch_size=50, or raise collector.total_frames to at least 256"),
])
def test_a_budget_without_updates_says_the_fix(overrides, fix):
    with pytest.raises(ValueError, match="performs no gradient update") as e:
        validate(compose_config(overrides))
    assert fix in str(e.value)
    # The fix it names is a budget that trains.
    named = [o for o in str(e.value).split("Set ")[1].split(",")[0].split()]
    validate(compose_config([*overrides, *named]))


def test_the_recipe_writes_nothing_outside_its_run_folder(tmp_path):
    """Neither a refused nor a valid call leaves Hydra folders (runs/hydra/<timestamp>/) or
    a bsac_freefloating.log in the working directory."""
    proc = subprocess.run([sys.executable, str(ROOT / "recipes" / "bsac_freefloating.py"), "collector.total_frames=10",
                           f"run.out_dir={tmp_path / 'run'}"], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert proc.returncode != 0 and "use +preset=smoke" in proc.stderr + proc.stdout
    assert sorted(p.name for p in tmp_path.iterdir()) == []
