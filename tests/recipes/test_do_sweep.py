"""recipes/paper/do_sweep.py (Fig. 7): picks each run's policy, evaluates it under its own split."""

import csv
from pathlib import Path

import pytest
import torch

from torchrl_teleop.env_factory import POLICY_KEY, DelayConfig, make_env

from torchrl_teleop.evaluation import evaluate

from torchrl_teleop.policies import load_policy, save_policy
from torchrl_teleop.modules import make_actor
from _recipes import load_recipe

ROOT = Path(__file__).resolve().parents[2]


def _sweep():
    return load_recipe("paper/do_sweep")


def _fake_run(root: Path, obs_delay: int, delay: int = 6, seed: int = 0) -> Path:
    """A run folder as the recipe leaves it: a snapshot at 100 frames, policy.pt at 200."""
    run = root / f"do{obs_delay}-d{delay}"
    (run / "snapshots").mkdir(parents=True)
    cfg = DelayConfig(delay, obs_delay)
    env = make_env("bsac", cfg, num_envs=1)
    in_dim = env.observation_spec[POLICY_KEY["bsac"]].shape[-1]
    env.close()
    for frames, path in ((100, run / "snapshots" / "policy_00000100.pt"), (200, run / "policy.pt")):
        torch.manual_seed(seed + frames + obs_delay)
        actor = make_actor(POLICY_KEY["bsac"], in_dim, make_env("sac", cfg).action_spec, hidden=(16, 16))
        save_policy(path, actor, algorithm="bsac", delay=cfg, hidden=(16, 16), in_dim=in_dim,
                    extra={"frames": frames, "seed": seed})
    with open(run / "metrics.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["frames", "wall_s", "eval_return"])
        w.writeheader()
        w.writerows([{"frames": 100, "wall_s": 60, "eval_return": -10.0}, {"frames": 200, "wall_s": 120, "eval_return": 5.0}])
    return run


def test_sweep_evaluates_each_split_at_the_requested_frames(tmp_path):
    mod = _sweep()
    runs = [_fake_run(tmp_path, 4), _fake_run(tmp_path, 1)]
    rows = mod.main([*map(str, runs), "--frames", "100", "--episodes", "3", "--seed", "5", "--out", str(tmp_path / "out")])
    assert [r["obs_delay"] for r in rows] == [1, 4] and [r["action_delay"] for r in rows] == [5, 2]
    assert all(r["policy"].endswith("policy_00000100.pt") and r["frames"] == 100 for r in rows)
    assert all(r["train_minutes"] == 1.0 for r in rows)
    # The numbers are those of evaluating the policy under its own split with the same seed.
    actor, meta = load_policy(runs[1] / "snapshots" / "policy_00000100.pt")
    direct = evaluate(actor, DelayConfig(**meta["delay"]), "bsac", episodes=3, seed=5)
    assert rows[0]["steps_mean"] == direct["steps_mean"] and rows[0]["return_mean"] == direct["return_mean"]
    written = list(csv.DictReader(open(tmp_path / "out" / "do_sweep.csv")))
    assert [int(r["obs_delay"]) for r in written] == [1, 4]
    md = (tmp_path / "out" / "do_sweep.md").read_text()
    assert "| 1 | 5 |" in md and "| 4 | 2 |" in md and "about 75" in md
    assert (tmp_path / "out" / "do_sweep.png").stat().st_size > 1000
    # Without --frames: the final policy.pt of each run.
    rows = mod.sweep(runs, None, 2, 5)
    assert all(r["policy"].endswith("policy.pt") and r["frames"] == 200 for r in rows)


def test_sweep_rejects_inconsistent_runs(tmp_path):
    mod = _sweep()
    a, b = _fake_run(tmp_path / "a", 2), _fake_run(tmp_path / "b", 2)
    with pytest.raises(ValueError, match="distinct observation delays"):
        mod.sweep([a, b], None, 1, 0)
    c = _fake_run(tmp_path / "c", 3, delay=4)
    with pytest.raises(ValueError, match="round-trip delay"):
        mod.sweep([a, c], None, 1, 0)
    with pytest.raises(ValueError, match="frames=150"):
        mod.sweep([a], 150, 1, 0)
    with pytest.raises(ValueError, match="--episodes"):
        mod.main([str(a), "--episodes", "0", "--out", str(tmp_path / "o")])
