"""The recipe end to end on a few hundred frames: log, checkpoint, resume, policy, evaluation."""

import csv
import importlib.util
import json
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]


def _recipe():
    spec = importlib.util.spec_from_file_location("bsac_freefloating", ROOT / "recipes" / "bsac_freefloating.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses resolve annotations through sys.modules
    spec.loader.exec_module(mod)
    return mod


SMALL = ["--num-envs", "2", "--frames-per-batch", "50", "--init-random-frames", "100", "--batch-size", "32",
         "--hidden", "32", "--eval-every", "150", "--eval-episodes", "2", "--final-eval-episodes", "3",
         "--checkpoint-every", "100", "--buffer-size", "2000"]


@pytest.mark.parametrize("algorithm", ["bsac", "mapping"])
def test_recipe_trains_resumes_and_evaluates(tmp_path, algorithm, capsys):
    recipe = _recipe()
    out = tmp_path / "run"
    final = recipe.main(["--algorithm", algorithm, "--total-frames", "300", "--out-dir", str(out), *SMALL])
    assert final["frames"] == 300 and final["episodes"] == 3
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    assert [int(r["frames"]) for r in rows] == [150, 300]
    for key in ("eval_success", "loss_qvalue", "loss_actor", "alpha", "fps", "ups"):
        assert rows[-1][key] != ""
    ckpt = torch.load(out / "checkpoint.pt", weights_only=False)
    assert ckpt["frames"] == 300 and len(ckpt["buffer"]) == 300
    # Updates start with the batch that completes init_random_frames (frames 51-100):
    # 5 batches of 50 frames at UTD 1.
    assert ckpt["updates"] == 250
    assert json.loads((out / "eval.json").read_text())["frames"] == 300
    assert (out / "policy_best.pt").exists()
    assert sorted(p.name for p in (out / "snapshots").glob("*.pt")) == ["policy_00000150.pt", "policy_00000300.pt"]

    # Resume: continues from the checkpoint (frames, updates, buffer, metrics), not from zero.
    final2 = recipe.main(["--resume", str(out), "--total-frames", "400"])
    assert final2["frames"] == 400 and final2["updates"] == 350
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    assert [int(r["frames"]) for r in rows] == [150, 300, 400]
    assert len(torch.load(out / "checkpoint.pt", weights_only=False)["buffer"]) == 400

    # Evaluate the final policy under the delay stored with it.
    capsys.readouterr()
    res = recipe.main(["--evaluate", str(out / "policy.pt"), "--episodes", "4", "--seed", "5", "--json", str(tmp_path / "ev.json")])
    printed = capsys.readouterr().out
    assert "success rate" in printed and "average steps" in printed
    stored = json.loads((tmp_path / "ev.json").read_text())
    assert stored["episodes"] == 4 and stored["seed"] == 5 and stored["algorithm"] == algorithm
    assert stored["delay"]["delay"] == 6 and stored["delay"]["obs_delay"] == 3
    assert 0.0 <= stored["success_rate"] <= 1.0 and stored["success_rate"] == res["success_rate"]
    # Same seed, same result; the delay can be overridden by flags.
    again = recipe.main(["--evaluate", str(out / "policy.pt"), "--episodes", "4", "--seed", "5"])
    assert again["steps_mean"] == res["steps_mean"]
    other = recipe.main(["--evaluate", str(out / "policy.pt"), "--episodes", "2", "--seed", "5", "--obs-delay", "1"])
    assert other["delay"]["obs_delay"] == 1 and other["delay"]["delay"] == 6


@pytest.mark.parametrize(
    "argv,name",
    [
        (["--algorithm", "ppo"], "--algorithm"),
        (["--logger", "tensorboard"], "--logger"),
        (["--num-envs", "3", "--frames-per-batch", "100"], "--frames-per-batch"),
        (["--delay", "-1"], "delay"),
        (["--delay", "4", "--obs-delay", "5"], "obs_delay"),
        (["--device", "tpu"], "--device"),
        (["--obstacles", "1", "--c-obs", "5"], "--c-obs"),
        (["--obstacles", "1", "--obstacle-layout", "ring"], "--obstacle-layout"),
    ],
)
def test_recipe_rejects_bad_flags(argv, name, tmp_path):
    recipe = _recipe()
    with pytest.raises(ValueError, match=name):
        recipe.main([*argv, "--out-dir", str(tmp_path / "x"), "--total-frames", "10"])


def test_recipe_obstacle_task_uses_c_obs(tmp_path):
    """--c-obs reaches the training env's reward and is stored with the policy."""
    recipe = _recipe()
    out = tmp_path / "obs"
    recipe.main(["--obstacles", "1", "--c-obs", "-7", "--total-frames", "150", "--out-dir", str(out), *SMALL])
    from torchrl_teleop.experiment import load_policy

    rows = list(csv.DictReader(open(out / "metrics.csv")))
    assert 0.0 <= float(rows[-1]["eval_collision"]) <= 1.0
    _, loaded = load_policy(out / "policy.pt")
    assert loaded["env_kwargs"] == {"obstacles": "side", "C_obs": -7.0}
