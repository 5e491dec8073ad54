"""env.randomize_faults: the training robots draw weak actuators and joint failures; the
evaluations stay on the nominal robot; the run has a folder of its own."""

from __future__ import annotations

import pytest
import torch
from _recipes import load_recipe
from torchrl_teleop.scenarios import HELD_OUT_SEED

from torchrl_teleop.env_factory import DelayConfig

from torchrl_teleop.evaluation import evaluate

from torchrl_teleop.policies import load_policy
from torchrl_teleop.trainers.config import compose_config, run_dir

SMALL = ["env.num_envs=2", "collector.frames_per_batch=50", "collector.init_random_frames=200", "optim.batch_size=32",
         "network.hidden=32", "eval.every=200", "eval.episodes=2", "eval.final_episodes=2", "run.checkpoint_every=200",
         "buffer.size=1000", "logger.train_every=100", "collector.total_frames=200"]


def test_run_folder_of_its_own():
    cfg = compose_config(["env.randomize_faults=true", "delay=c-32", "+grid=long_delay"])
    assert run_dir(cfg).as_posix() == "results/long_delay/c-32/bsac-dr-s0"
    assert run_dir(compose_config(["env.randomize_faults=true"])).as_posix() == "runs/bsac-dr-c-6-s0"
    # friction added to the draws: a variant of its own (the long_delay_drf grid)
    cfg = compose_config(["delay=c-64", "+grid=long_delay_drf"])
    assert cfg.env.randomize_faults and cfg.env.randomize_friction
    assert run_dir(cfg).as_posix() == "results/long_delay/c-64/bsac-drf-s0"
    with pytest.raises(ValueError, match="env.randomize_friction=true needs env.randomize_faults=true"):
        run_dir(compose_config(["env.randomize_friction=true"]))


def test_training_robots_are_faulty_and_the_evaluation_is_not(tmp_path):
    recipe = load_recipe("bsac_freefloating")
    plain = recipe.main([*SMALL, f"run.out_dir={tmp_path / 'plain'}"])
    dr = recipe.main([*SMALL, "env.randomize_faults=true", f"run.out_dir={tmp_path / 'dr'}"])
    a = torch.load(tmp_path / "plain" / "checkpoint.pt", weights_only=True)["buffer"]
    b = torch.load(tmp_path / "dr" / "checkpoint.pt", weights_only=True)["buffer"]
    # the same random commands (same seed) moved other robots: the true states differ ...
    assert torch.equal(a["next"]["applied_action"], b["next"]["applied_action"])
    assert not torch.allclose(a["next"]["belief"], b["next"]["belief"])
    # ... while the evaluations run on the nominal robot: the final evaluation is that of
    # the policy on the fault-free env
    actor, meta = load_policy(tmp_path / "dr" / "policy.pt")
    ref = evaluate(actor, DelayConfig(delay=6), "bsac", episodes=2, seed=HELD_OUT_SEED, meta=meta)
    assert (ref["success_rate"], ref["steps_mean"], ref["return_mean"]) == \
        (dr["success_rate"], dr["steps_mean"], dr["return_mean"])
    assert plain["frames"] == dr["frames"] == 200
