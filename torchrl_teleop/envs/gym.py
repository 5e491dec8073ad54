"""The Gymnasium face of FreeFloating, registered as ``"FreeFloating-v0"``."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from ._sim import N_JOINTS, OBS_DIM, FreeFloatingSim, RewardWeights, SimConfig


class FreeFloatingGymEnv(gym.Env):
    """FreeFloating for users outside TorchRL (one robot, NumPy in and out).

    Same simulator, state, reward and reset distribution as
    :class:`~torchrl_teleop.envs.FreeFloatingEnv`; ``info`` carries ``distance``,
    ``success``, ``collision`` and the reward terms.

    Examples:
        >>> import gymnasium as gym
        >>> import torchrl_teleop.envs  # registers FreeFloating-v0
        >>> env = gym.make("FreeFloating-v0")
        >>> obs, info = env.reset(seed=0)
        >>> obs.shape
        (37,)
        >>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}

    def __init__(self, mode: str = "free-floating", render_mode: str | None = None, **kwargs):
        weights = {k: kwargs.pop(k) for k in ("w1", "w2", "w3", "w4", "C", "C_obs") if k in kwargs}
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode={render_mode!r} is not supported; allowed values: [None, 'rgb_array']")
        self.cfg = SimConfig(mode=mode, num_envs=1, reward=RewardWeights(**weights), **kwargs)
        self.sim = FreeFloatingSim(self.cfg)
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
        return obs[0].astype(np.float32), {"distance": float(obs[0, -1])}

    def step(self, action):
        out = self.sim.step(np.asarray(action, dtype=np.float64).reshape(1, N_JOINTS))
        info = {k: (out[k][0].item()) for k in ("distance", "success", "collision", "r_task", "r_constraint", "r_terminal")}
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
