"""FreeFloating-v0 for Gymnasium users: found by gymnasium.make without torch, every
FreeFloatingEnv option accepted, the horizon in the spec, check_env passing."""

import dataclasses
import inspect
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from torchrl_teleop.envs import FreeFloatingEnv, FreeFloatingGymEnv
from torchrl_teleop.envs.gym import ENV_ARGS

ROOT = Path(__file__).resolve().parents[2]
MODULE_ID = "torchrl_teleop.envs:FreeFloating-v0"


def _fresh_python(code: str) -> str:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    return out.stdout


@pytest.mark.parametrize(
    "setup, env_id",
    [("", MODULE_ID), ("import torchrl_teleop.envs", "FreeFloating-v0")],
    ids=["module-prefixed id", "after a light import"],
)
def test_make_in_a_fresh_interpreter_imports_no_torch(setup, env_id):
    out = _fresh_python(
        "import sys, gymnasium as gym\n"
        f"{setup}\n"
        f"env = gym.make({env_id!r}, obstacles=True)\n"
        "obs, _ = env.reset(seed=0)\n"
        "env.step(env.action_space.sample())\n"
        "heavy = sorted(m for m in ('torch', 'torchrl', 'tensordict') if m in sys.modules)\n"
        "print(heavy, env.spec.max_episode_steps, obs.shape)\n"
    )
    assert out.strip() == "[] 250 (37,)"


def test_torchrl_names_still_load_from_the_package():
    import torchrl_teleop.envs as envs

    assert envs.FreeFloatingEnv is FreeFloatingEnv
    assert "FreeFloatingEnv" in dir(envs)
    with pytest.raises(AttributeError, match="NoSuchEnv"):
        envs.NoSuchEnv


def test_the_light_obstacle_layouts_are_the_torchrl_env_layouts():
    from torchrl_teleop.envs import _obstacles, free_floating

    assert _obstacles.OBSTACLE_LAYOUTS == free_floating.OBSTACLE_LAYOUTS
    assert _obstacles.DEFAULT_OBSTACLES == free_floating.DEFAULT_OBSTACLES


def test_every_freefloatingenv_argument_is_a_gym_argument():
    params = inspect.signature(FreeFloatingEnv.__init__).parameters
    expected = set(params) - {"self", "num_envs", "seed", "device"}
    assert set(ENV_ARGS) == expected


def _truncation_step(env, limit=400):
    env.reset(seed=1)
    zero = np.zeros(3, dtype=np.float32)
    for t in range(1, limit + 1):
        _, _, terminated, truncated, _ = env.step(zero)
        assert not terminated
        if truncated:
            return t
    return None


@pytest.mark.parametrize("make_kwargs, horizon", [({}, 250), ({"max_episode_steps": 40}, 40), ({"max_episode_steps": 300}, 300)])
def test_spec_horizon_and_truncation(make_kwargs, horizon):
    env = gym.make("FreeFloating-v0", **make_kwargs)
    assert env.spec.max_episode_steps == horizon
    assert _truncation_step(env) == horizon


def test_the_env_built_directly_keeps_its_own_horizon():
    assert _truncation_step(FreeFloatingGymEnv()) == 250
    assert _truncation_step(FreeFloatingGymEnv(max_episode_steps=30)) == 30


OPTIONS = [
    {},
    {"mode": "fixed-base"},
    {"obstacles": True},
    {"obstacles": "beyond", "C_obs": -10.0},
    {"obstacles": [(0.0, 0.2, 0.0, 0.04)], "obstacle_clearance": None},
    {"w1": -2.0, "w2": -0.2, "w3": -0.05, "w4": -0.3, "C": 50.0},
    {"success_threshold": 0.1, "frame_skip": 5, "timestep": 0.002, "integrator": "Euler"},
    {"target_center": (-0.2, -0.7, 1.0), "target_half_range": (0.05, 0.05, 0.0), "q_noise": 0.1, "qvel_noise": 0.0},
    {"physics_threads": 2},
]


@pytest.mark.parametrize("kwargs", OPTIONS, ids=lambda kw: ",".join(kw) or "defaults")
def test_every_option_through_gym_make(kwargs):
    env = gym.make("FreeFloating-v0", **kwargs)
    check_env(env.unwrapped, skip_render_check=True)
    ref = FreeFloatingEnv(seed=5, **kwargs)
    # the same simulator configuration, but the horizon (gym.make's TimeLimit truncates)
    assert dataclasses.replace(env.unwrapped.cfg, max_episode_steps=250) == ref.cfg
    obs, _ = env.reset(seed=5)
    np.testing.assert_allclose(obs, ref.reset()["observation"].numpy(), atol=1e-6)
    action = np.array([0.3, -0.2, 0.1], dtype=np.float32)
    import torch

    from tensordict import TensorDict

    nxt = ref.step(TensorDict({"action": torch.as_tensor(action)}, []))["next"]
    obs, reward, _, _, info = env.step(action)
    np.testing.assert_allclose(obs, nxt["observation"].numpy(), atol=1e-6)
    assert reward == pytest.approx(nxt["reward"].item(), rel=1e-5)
    assert info["collision"] == nxt["collision"].item()


def test_render_check_passes_headless():
    env = gym.make("FreeFloating-v0", render_mode="rgb_array", obstacles=True)
    check_env(env.unwrapped)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (480, 480, 3) and frame.dtype == np.uint8 and frame.std() > 0


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"obstacle": True}, r"unexpected arguments \['obstacle'\].*allowed arguments.*'obstacles'"),
        ({"num_envs": 4}, r"unexpected arguments \['num_envs'\]"),
    ],
)
def test_unknown_argument_names_the_allowed_ones(kwargs, match):
    with pytest.raises(TypeError, match=match):
        FreeFloatingGymEnv(**kwargs)


@pytest.mark.parametrize(
    "kwargs, match",
    [({"obstacles": "ring"}, "obstacles='ring'.*side.*beyond"), ({"mode": "orbit"}, "mode='orbit'"),
     ({"C_obs": float("nan")}, "C_obs")],
)
def test_bad_values_name_the_argument(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make("FreeFloating-v0", **kwargs)
