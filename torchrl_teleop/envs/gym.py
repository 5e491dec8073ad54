"""The Gymnasium face of FreeFloating, registered as ``"FreeFloating-v0"``.

This module imports MuJoCo and NumPy only (no torch, no torchrl).
"""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np

from ._obstacles import resolve_obstacles
from ._sim import N_JOINTS, OBS_DIM, FreeFloatingSim, RewardWeights, SimConfig

_REWARD_ARGS = tuple(f.name for f in dataclasses.fields(RewardWeights))
#: The FreeFloatingEnv arguments a Gymnasium env takes: all of them but the batch size,
#: the torch device and the seed (Gymnasium seeds through ``reset(seed=...)``).
ENV_ARGS = ("mode", *_REWARD_ARGS, *(f.name for f in dataclasses.fields(SimConfig) if f.name not in ("mode", "num_envs", "reward")))
#: ``max_episode_steps=None``: no truncation by the env itself (a TimeLimit truncates).
_NO_HORIZON = 2**62
_INFO_KEYS = ("distance", "success", "collision", "r_task", "r_constraint", "r_terminal")


class FreeFloatingGymEnv(gym.Env):
    """FreeFloating for users outside TorchRL (one robot, NumPy in and out).

    Same simulator, state, reward and reset distribution as
    :class:`~torchrl_teleop.envs.FreeFloatingEnv`, and the same keyword arguments but
    ``num_envs``, ``seed`` and ``device`` (see :data:`ENV_ARGS`): the mode, the reward
    weights ``w1..w4, C, C_obs, w_time``, ``obstacles`` (``True``, a layout name, or
    ``(dx, dy, dz, radius)`` spheres), the physics and reset settings. ``info`` carries
    ``distance``, ``success``, ``collision`` and the reward terms (at reset: the
    same keys, with zero reward terms).

    The horizon: built directly, the env truncates at ``max_episode_steps`` (250, as
    FreeFloatingEnv). ``gym.make`` keeps the name ``max_episode_steps`` for its own
    TimeLimit, so ``"FreeFloating-v0"`` is registered with the env's horizon off
    (``max_episode_steps=None``) and ``spec.max_episode_steps=250``: the TimeLimit
    truncates, at 250 or at ``gym.make(..., max_episode_steps=N)`` for any N, as for
    any Gymnasium env.

    Examples:
        >>> import gymnasium as gym
        >>> env = gym.make("torchrl_teleop.envs:FreeFloating-v0", obstacles="beyond", C_obs=-10.0)
        >>> obs, info = env.reset(seed=0)
        >>> obs.shape, obs.dtype
        ((37,), dtype('float32'))
        >>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        >>> sorted(info)
        ['collision', 'distance', 'r_constraint', 'r_task', 'r_terminal', 'success']
        >>> gym.make("FreeFloating-v0", mode="fixed-base").observation_space.shape
        (25,)
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}

    def __init__(self, mode: str = "free-floating", render_mode: str | None = None, **kwargs):
        unknown = sorted(set(kwargs) - set(ENV_ARGS))
        if unknown:
            raise TypeError(f"FreeFloating-v0 got unexpected arguments {unknown}; allowed arguments: "
                            f"{['render_mode', *ENV_ARGS]}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode={render_mode!r} is not supported; allowed values: [None, 'rgb_array']")
        weights = {k: kwargs.pop(k) for k in _REWARD_ARGS if k in kwargs}
        if kwargs.get("max_episode_steps", 0) is None:
            kwargs["max_episode_steps"] = _NO_HORIZON
        if "obstacles" in kwargs:
            kwargs["obstacles"] = resolve_obstacles(kwargs["obstacles"])
        for name in ("target_center", "target_half_range"):
            if name in kwargs:
                kwargs[name] = tuple(kwargs[name])
        self.cfg = SimConfig(mode=mode, num_envs=1, reward=RewardWeights(**weights), **kwargs)
        self.sim = FreeFloatingSim(self.cfg)  # validates every argument
        self.render_mode = render_mode
        high = np.full(OBS_DIM[mode], np.inf, dtype=np.float32)
        self.observation_space = gym.spaces.Box(-high, high, dtype=np.float32)
        self.action_space = gym.spaces.Box(
            self.sim.ctrl_low.astype(np.float32), self.sim.ctrl_high.astype(np.float32), (N_JOINTS,), dtype=np.float32
        )
        self._renderer = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.sim.seed(seed)
        obs = self.sim.reset()
        sim = self.sim
        dist = float(obs[0, -1])
        info = {"distance": dist, "success": dist <= sim.cfg.success_threshold, "collision": bool(sim.collisions()[0]),
                "r_task": 0.0, "r_constraint": 0.0, "r_terminal": 0.0}
        return obs[0].astype(np.float32), info

    def step(self, action):
        out = self.sim.step(np.asarray(action, dtype=np.float64).reshape(1, N_JOINTS))
        info = {k: (out[k][0].item()) for k in _INFO_KEYS}
        return (
            out["observation"][0].astype(np.float32),
            float(out["reward"][0]),
            bool(out["terminated"][0]),
            bool(out["truncated"][0]),
            info,
        )

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        import mujoco

        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.sim.models[0], height=480, width=480)
        self._renderer.update_scene(self.sim.datas[0], camera="top")
        return self._renderer.render().copy()

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
