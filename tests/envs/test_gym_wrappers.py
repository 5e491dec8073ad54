"""DelayWrapper: the TorchRL delay transforms for Gymnasium users, step for step the
same as the TorchRL stack on the same seeds, alone and in a vector env."""

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from tensordict import TensorDict
from torchrl.envs import Compose, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from torchrl_teleop.envs import FreeFloatingEnv
from torchrl_teleop.env_factory import DelayConfig
from torchrl_teleop.policies import load_policy
from torchrl_teleop.envs.wrappers import DelayWrapper
from torchrl_teleop.transforms import ActionDelay, AugmentState, ObservationDelay

ROOT = Path(__file__).resolve().parents[2]
STEPS = 40


def _actions(seed, n=STEPS):
    rng = np.random.default_rng(1000 + seed)
    return rng.uniform(-0.5, 0.5, (n, 3)).astype(np.float32)


def _torchrl_stack(link: dict):
    cfg = DelayConfig(**{k: v for k, v in link.items() if k in ("delay", "obs_delay", "obs_jitter", "action_jitter",
                                                                 "initial", "history")})
    ts = [ObservationDelay(cfg.obs_delay, jitter=cfg.obs_jitter, loss_prob=link.get("obs_loss_prob", 0.0)),
          ActionDelay(cfg.action_delay, jitter=cfg.action_jitter, initial=cfg.initial,
                      loss_prob=link.get("action_loss_prob", 0.0))]
    if link.get("augment", True):
        ts.append(AugmentState(history=cfg.history))
    return ts


def _torchrl_rows(seed, link, actions, env_kwargs=None):
    """The reference: FreeFloatingEnv under the TorchRL transforms, torch seeded alike."""
    env = TransformedEnv(FreeFloatingEnv(seed=seed, **(env_kwargs or {})), Compose(*_torchrl_stack(link)))
    obs_key = "augmented" if link.get("augment", True) else "observation"
    torch.manual_seed(seed)
    td = env.reset()
    rows = [dict(x=td[obs_key].numpy(), belief=td["belief"].numpy(), age=td["observation_age"].item())]
    for a in actions:
        td["action"] = torch.as_tensor(a)
        td = env.step(td)
        n = td["next"]
        rows.append(dict(x=n[obs_key].numpy(), belief=n["belief"].numpy(), age=n["observation_age"].item(),
                         applied=n["applied_action"].numpy(), lag=n["applied_lag"].item(),
                         reward=n["reward"].item(), done=n["done"].item()))
        td = step_mdp(td)
    return rows


def _gym_rows(env, seed, actions):
    obs, info = env.reset(seed=seed)
    rows = [dict(x=obs, belief=info["belief"], age=info["observation_age"])]
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(a)
        rows.append(dict(x=obs, belief=info["belief"], age=info["observation_age"], applied=info["applied_action"],
                         lag=info["applied_lag"], reward=reward, done=terminated or truncated))
    return rows


def _assert_same(rows, ref):
    assert len(rows) == len(ref)
    for t, (r, q) in enumerate(zip(rows, ref)):
        assert r.keys() == q.keys()
        for k in r:
            np.testing.assert_allclose(r[k], q[k], rtol=1e-6, atol=1e-7, err_msg=f"{k} at step {t}")


LINKS = {
    "constant": dict(delay=6),
    "jitter": dict(delay=4, obs_delay=1, obs_jitter=3, action_jitter=2),
    "random-initial": dict(delay=6, initial="random"),
    "loss": dict(delay=4, obs_jitter=1, obs_loss_prob=0.3, action_loss_prob=0.2, initial="random"),
    "held-observation": dict(delay=6, augment=False),
}


@pytest.mark.parametrize("name", list(LINKS))
def test_step_for_step_the_torchrl_stack(name):
    link = LINKS[name]
    seed = 3
    env = DelayWrapper(gym.make("FreeFloating-v0"), **link)
    rows = _gym_rows(env, seed, _actions(seed))
    ref = _torchrl_rows(seed, link, _actions(seed))
    _assert_same(rows, ref)
    if name != "constant":
        # the link's randomness matters here: another seed gives another trajectory
        other = _torchrl_rows(seed + 1, link, _actions(seed))
        assert any(r["age"] != o["age"] or not np.allclose(r["applied"], o["applied"])
                   for r, o in zip(rows[1:], other[1:])) or name == "held-observation"


def test_obstacles_and_reward_weights_pass_through():
    link = dict(delay=6)
    kw = dict(obstacles="side", C_obs=-5.0)
    rows = _gym_rows(DelayWrapper(gym.make("FreeFloating-v0", **kw), **link), 7, _actions(7))
    _assert_same(rows, _torchrl_rows(7, link, _actions(7), env_kwargs=kw))


def test_info_keys_and_spaces():
    env = DelayWrapper(gym.make("FreeFloating-v0"), delay=6, initial="random")
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert env.observation_space.shape == (56,) and obs.dtype == np.float32
    assert env.action_space == env.unwrapped.action_space
    assert {"belief", "held_observation", "observation_age", "applied_action", "applied_lag", "applied_valid",
            "distance", "success", "collision"} <= set(info)
    np.testing.assert_array_equal(obs[:37], info["held_observation"])
    obs, _, _, _, info = env.step(np.zeros(3, np.float32))
    assert info["applied_lag"] == 3 and info["applied_valid"] is False
    assert info["downlink_packets_lost"] == 0
    # the true state is the belief: the env's own distance is its last entry
    assert info["belief"][-1] == pytest.approx(info["distance"], rel=1e-6)


def test_the_global_torch_rng_is_left_alone():
    env = DelayWrapper(gym.make("FreeFloating-v0"), delay=4, obs_jitter=2, initial="random")
    torch.manual_seed(123)
    expected = torch.rand(4)
    torch.manual_seed(123)
    env.reset(seed=0)
    for a in _actions(0, 10):
        env.step(a)
    assert torch.equal(torch.rand(4), expected)


@pytest.mark.parametrize("kwargs, match", [
    (dict(delay=-1), "delay=-1"),
    (dict(initial="last"), "initial='last'.*zeros.*random"),
    (dict(obs_loss_prob=1.5), "loss_prob"),
    (dict(augment="yes"), "augment='yes'"),
    (dict(transforms=[ObservationDelay(1)], delay=3), "either transforms= or the link arguments.*delay"),
])
def test_bad_arguments_name_themselves(kwargs, match):
    with pytest.raises(ValueError, match=match):
        DelayWrapper(gym.make("FreeFloating-v0"), **kwargs)


def test_step_before_reset_is_refused():
    with pytest.raises(RuntimeError, match="reset"):
        DelayWrapper(gym.make("FreeFloating-v0")).step(np.zeros(3, np.float32))


def test_a_custom_stack_runs_as_given_and_is_copied():
    stack = [ObservationDelay(2, jitter=1), ActionDelay(1)]
    env = DelayWrapper(gym.make("FreeFloating-v0"), transforms=stack)
    assert env.observation_space.shape == (37,)  # no AugmentState: the held observation
    assert stack[0].parent is None  # the wrapper runs copies
    link = dict(delay=3, obs_delay=2, obs_jitter=1, augment=False)
    _assert_same(_gym_rows(env, 2, _actions(2)), _torchrl_rows(2, link, _actions(2)))


# ---------------------------------------------------------------- vector envs
def test_sync_vector_env_matches_the_torchrl_stack_per_sub_env():
    link = LINKS["jitter"]
    n, seed = 3, 10
    vec = gym.vector.SyncVectorEnv([lambda: DelayWrapper(gym.make("FreeFloating-v0"), **link) for _ in range(n)])
    acts = np.stack([_actions(seed + i) for i in range(n)], 1)  # (steps, n, 3)
    obs, info = vec.reset(seed=seed)
    xs, beliefs, ages, rewards = [obs], [info["belief"]], [info["observation_age"]], []
    for a in acts:
        obs, reward, _, _, info = vec.step(a)
        xs.append(obs), beliefs.append(info["belief"]), ages.append(info["observation_age"]), rewards.append(reward)
    for i in range(n):  # sub-env i is seeded with seed + i
        ref = _torchrl_rows(seed + i, link, acts[:, i])
        np.testing.assert_allclose(np.stack([x[i] for x in xs]), np.stack([r["x"] for r in ref]), rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(np.stack([b[i] for b in beliefs]), np.stack([r["belief"] for r in ref]), rtol=1e-6)
        assert [a[i] for a in ages] == [r["age"] for r in ref]
        np.testing.assert_allclose([r[i] for r in rewards], [r["reward"] for r in ref[1:]], rtol=1e-5)


def test_vector_autoreset_restarts_the_link():
    vec = gym.make_vec("FreeFloating-v0", num_envs=2, vectorization_mode="sync", max_episode_steps=5,
                       wrappers=[lambda e: DelayWrapper(e, delay=6)])
    vec.reset(seed=0)
    for t in range(5):
        _, _, _, truncated, info = vec.step(np.zeros((2, 3), np.float32))
    assert truncated.all() and (info["observation_age"] == 3).all()  # d_o = 3: s_2 held at t = 5
    obs, _, _, truncated, info = vec.step(np.zeros((2, 3), np.float32))  # the autoreset step
    assert not truncated.any()
    assert (info["observation_age"] == 1).all()  # a fresh link: t + 1 at t = 0
    np.testing.assert_array_equal(obs[:, 37:55], 0.0)  # the history starts from the initial commands


# ---------------------------------------------------------------- the shipped policy
def test_the_shipped_bsac_policy_captures_through_the_wrapper():
    actor, meta = load_policy(ROOT / "results" / "bsac_d6_policy.pt")
    delay = DelayConfig(**meta["delay"])
    env = DelayWrapper(gym.make("FreeFloating-v0"), delay=delay.delay, obs_delay=delay.obs_delay)
    captured = []
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for seed in range(4):
            obs, _ = env.reset(seed=seed)
            for _ in range(250):
                action = actor(TensorDict({"augmented": torch.from_numpy(obs)}, []))["action"].numpy()
                obs, _, terminated, truncated, info = env.step(action)
                if terminated or truncated:
                    break
            captured.append(bool(info["success"]) and terminated)
    assert sum(captured) >= 3, captured
