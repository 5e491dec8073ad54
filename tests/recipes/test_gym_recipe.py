"""Any Gymnasium or dm_control env through the recipe (env.name=gym | dm_control): the
env it builds (keys, specs), the training tuple on a Gymnasium env (the belief of a row
is the true state the applied command acted on), a few hundred frames of training on
each new env path, evaluate.py on a saved policy, and the FreeFloating default as it was."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from _recipes import load_recipe
from torchrl.collectors import Collector
from torchrl.envs import StepCounter
from torchrl.envs.utils import check_env_specs

from torchrl_teleop.env_factory import DelayConfig, env_action_spec, env_max_steps, make_env
from torchrl_teleop.policies import load_policy, policy_env
from torchrl_teleop.trainers.config import compose_config, run_dir, validate
from torchrl_teleop.transforms import ActionDelay, AugmentState, ObservationDelay

ROOT = Path(__file__).resolve().parents[2]
SMALL = ["env.num_envs=2", "collector.frames_per_batch=50", "collector.init_random_frames=150", "optim.batch_size=32",
         "network.hidden=32", "eval.every=100", "eval.episodes=2", "eval.final_episodes=2", "run.checkpoint_every=100",
         "buffer.size=1000", "logger.train_every=100"]


@pytest.fixture(scope="module")
def recipe():
    return load_recipe("bsac_freefloating")


@pytest.fixture(scope="module")
def evaluate_script():
    return load_recipe("evaluate")


def test_gym_env_keys_specs_and_the_belief_is_the_state_the_applied_command_acted_on():
    d_o, d_a = 2, 3
    env = make_env("bsac", DelayConfig(d_o + d_a, obs_delay=d_o), num_envs=2, seed=0, env_name="gym",
                   env_id="InvertedPendulum-v5", transforms_after=(StepCounter(),))
    check_env_specs(env)
    spec = env.observation_spec
    # 4 observed (qpos, qvel) + K = 5 commands of 1 + age; the belief is float32 (DoubleToFloat)
    assert spec["augmented"].shape == (2, 4 + 5 + 1) and spec["belief"].shape == (2, 4)
    assert spec["belief"].dtype == spec["observation"].dtype == torch.float32
    assert env.action_spec_unbatched.shape == (1,)
    # Random commands (the collector's random policy); 30 frames per batch cut episodes, and
    # the random pendulum falls in a few dozen steps: partial resets of each env.
    torch.manual_seed(0)
    collector = Collector(env, None, frames_per_batch=30, total_frames=30 * 8)
    data = torch.cat([b.clone() for b in collector], dim=1)
    collector.shutdown()
    sim = gym.make("InvertedPendulum-v5").unwrapped
    sim.reset(seed=0)
    n_rows = n_valid = n_resets = 0
    for b in range(2):
        eps = {}
        for i in range(data.shape[1]):
            eps.setdefault(int(data[b, i]["collector", "traj_ids"]), []).append(data[b, i])
        for rows in eps.values():
            if int(rows[0]["step_count"]) != 0:
                continue
            n_resets += 1
            for t, row in enumerate(rows):
                nxt = row["next"]
                n_rows += 1
                lag = int(nxt["applied_lag"])
                assert lag == d_a and bool(nxt["applied_valid"]) == (t >= d_a)
                if t >= d_a:
                    n_valid += 1
                    # a_j = u_t: the command the robot applied is the one decided at j = t - d_a,
                    # x_j its augmented state
                    j = rows[t - d_a]
                    assert torch.equal(nxt["applied_action"], j["action"])
                    assert torch.equal(nxt["decision_augmented"], j["augmented"])
                    assert torch.equal(nxt["decision_next_augmented"], j["next", "augmented"])
                else:
                    assert (nxt["applied_action"] == 0).all()  # the initial fill
                # the held observation is the belief of t - d_o (zeros before anything arrived)
                held = rows[t - d_o]["belief"] if t >= d_o else torch.zeros(4)
                assert torch.equal(row["observation"], held)
                # b_j = s_t: the robot's true state at t, which u_t acted on. Put the simulator
                # in s_t, apply u_t: it reaches b_{j+1} = s_{t+1}, with the row's reward and flag.
                s = row["belief"].double().numpy()
                sim.set_state(s[:2], s[2:])
                obs, reward, terminated, _, _ = sim.step(nxt["applied_action"].double().numpy())
                np.testing.assert_allclose(obs, nxt["belief"].double().numpy(), atol=1e-4)
                assert float(nxt["reward"]) == reward and bool(nxt["terminated"]) == terminated
                if t + 1 < len(rows):
                    assert torch.equal(rows[t + 1]["belief"], nxt["belief"])
                # ... and the policy's own a_t (not yet applied) would not have reached it
                if t >= d_a and (nxt["applied_action"] - row["action"]).abs().item() > 0.5:
                    sim.set_state(s[:2], s[2:])
                    wrong, *_ = sim.step(row["action"].double().numpy())
                    assert np.abs(wrong - nxt["belief"].double().numpy()).max() > 1e-3
    assert n_resets >= 6 and n_rows > 150 and n_valid > 80


def test_dm_control_env_flattens_its_observation_keys():
    env = make_env("sacas", DelayConfig(4), num_envs=2, seed=0, env_name="dm_control", env_id="cartpole/swingup",
                   env_kwargs={"time_limit": 1})
    check_env_specs(env)
    spec = env.observation_spec
    assert "position" not in spec.keys() and "velocity" not in spec.keys()  # in one "observation" (3 + 2)
    assert spec["observation"].shape == spec["belief"].shape == (2, 5) and spec["augmented"].shape == (2, 5 + 4 + 1)
    # dm_control's float64 actions reach the networks as float32
    assert env.action_spec_unbatched.dtype == torch.float32 == env_action_spec("dm_control", "cartpole/swingup").dtype
    assert env_max_steps("dm_control", "cartpole/swingup", {"time_limit": 1}) == 100
    assert env_max_steps("dm_control", "cartpole/swingup") == 1000
    assert env_max_steps("gym", "HalfCheetah-v5") == env_max_steps("gym", "InvertedPendulum-v5") == 1000
    assert env_max_steps() == 250


def _bounds(actor):
    kw = actor.module[1].distribution_kwargs
    return kw["low"].tolist(), kw["high"].tolist()


def _rows(path):
    import csv

    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("env, algorithm", [
    (["env.name=gym", "env.id=InvertedPendulum-v5", "delay.total=9", "delay.obs=5"], "bsac"),
    (["env.name=dm_control", "env.id=cartpole/swingup", "+env.kwargs.time_limit=1", "delay.total=4"], "sacas"),
    (["env.name=gym", "env.id=InvertedPendulum-v5", "delay.total=9", "delay.obs=5"], "mapping"),
])
def test_recipe_trains_on_gym_and_dm_control(tmp_path, recipe, evaluate_script, env, algorithm):
    out = tmp_path / "run"
    final = recipe.main([*env, f"algorithm={algorithm}", "collector.total_frames=200", f"run.out_dir={out}", *SMALL])
    # Scored by the return: these envs define no success
    assert final["success_rate"] is None and np.isfinite(final["return_mean"]) and final["episodes"] == 2
    rows = _rows(out / "metrics.csv")
    assert [int(r["frames"]) for r in rows] == [100, 200]
    assert "eval_success" not in rows[0] and "train_success" not in _rows(out / "train_metrics.csv")[0]
    assert all(r["eval_return"] != "" for r in rows) and rows[-1]["loss_qvalue"] != ""
    ckpt = torch.load(out / "checkpoint.pt", weights_only=True)
    assert ckpt["updates"] == 100
    if algorithm == "mapping":  # actor and critic on the late observation (the pendulum's 4 values), its own action
        buf = ckpt["buffer"]
        assert buf["observation"].shape == buf["next"]["observation"].shape == (200, 4)
        assert buf["action"].shape == (200, 1) and "belief" not in buf and "applied_action" not in buf["next"]
    else:
        assert ckpt["buffer"]["next"]["applied_action"].shape == (200, 1)
    if algorithm == "bsac":  # the critic reads the privileged belief: 4 values (qpos, qvel) of the pendulum
        assert ckpt["buffer"]["belief"].shape == ckpt["buffer"]["next"]["belief"].shape == (200, 4)
    if algorithm == "sacas":  # the critic reads the augmented state, 5 observed + 4 commands + age
        assert ckpt["buffer"]["next"]["decision_augmented"].shape == (200, 10)
    assert (out / "policy_best.pt").exists()  # the best return so far
    actor, meta = load_policy(out / "policy.pt")
    assert meta["env"] == policy_env(meta) and meta["env"]["id"] == env[1].split("=")[1]
    assert meta["algorithm"] == algorithm
    # the actor's box is the env's (InvertedPendulum: [-3, 3]; cartpole: [-1, 1]), not FreeFloating's
    assert _bounds(actor) == (([-3.0], [3.0]) if "gym" in env[0] else ([-1.0], [1.0]))
    if "gym" not in env[0]:
        assert meta["env"]["kwargs"] == {"time_limit": 1}
        return
    # evaluate.py rebuilds the env and the link from the file
    res = evaluate_script.main([str(out / "policy.pt"), "--episodes", "2", "--json", str(tmp_path / "ev.json")])
    assert res["env"] == {"name": "gym", "id": "InvertedPendulum-v5", "kwargs": {}} and res["success_rate"] is None
    assert json.loads((tmp_path / "ev.json").read_text())["delay"]["obs_delay"] == 5
    with pytest.raises(ValueError, match="FreeFloating's options"):
        evaluate_script.main([str(out / "policy.pt"), "--obstacles", "1"])


def test_freefloating_default_unchanged_and_env_checks(tmp_path):
    cfg = validate(compose_config([]))
    assert (cfg.env.name, cfg.env.id, dict(cfg.env.kwargs)) == ("freefloating", "", {})
    assert run_dir(cfg).as_posix() == "runs/bsac-c-6-s0"
    env = make_env("bsac", DelayConfig(6), num_envs=2, seed=0)
    assert [type(t) for t in env.transform] == [ObservationDelay, ActionDelay, AugmentState]  # nothing added
    gym_cfg = compose_config(["env.name=gym", "env.id=HalfCheetah-v5", "delay.total=9", "delay.obs=5", "run.root=r"])
    assert run_dir(validate(gym_cfg)).as_posix() == "r/HalfCheetah-v5/d9-o5-jo0-ja0/bsac-s0"
    for overrides, match in [(["env.name=gym"], "needs env.id"), (["env.name=gym", "env.id=NoSuchEnv-v0"], "registered"),
                             (["env.id=HalfCheetah-v5"], "FreeFloating takes none"),
                             (["env.name=gym", "env.id=HalfCheetah-v5", "env.obstacles=true"], "FreeFloating's options"),
                             (["env.name=dm_control", "env.id=cartpole"], "domain/task"), (["env.name=atari"], "env.name")]:
        with pytest.raises(ValueError, match=match):
            validate(compose_config(overrides))
    # A policy file without an env entry (all files before this one) is FreeFloating's
    actor, meta = load_policy(ROOT / "results" / "bsac_d6_policy.pt")
    assert "env" not in meta and policy_env(meta)["name"] == "freefloating"
    assert _bounds(actor) == ([-0.5] * 3, [0.5] * 3)  # FreeFloating's 3 joint commands
    # ... and a file never makes gym.make import a module
    blob = torch.load(ROOT / "results" / "bsac_d6_policy.pt", weights_only=True)
    blob["meta"]["env"] = {"name": "gym", "id": "some_module:Env-v0", "kwargs": {}}
    torch.save(blob, tmp_path / "p.pt")
    with pytest.raises(ValueError, match="never imports code"):
        load_policy(tmp_path / "p.pt")
