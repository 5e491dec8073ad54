"""The FreeFloating simulator: a TorchRL env, and a Gymnasium env registered as
``"FreeFloating-v0"``."""

import gymnasium as _gym

from ._sim import MODES, OBS_DIM, FreeFloatingSim, RewardWeights, SimConfig, model_dir, rotmat_to_rpy
from .faults import BaseMass, BaseMassDecay
from .free_floating import DEFAULT_OBSTACLES, OBSTACLE_LAYOUTS, FreeFloatingEnv
from .gym import FreeFloatingGymEnv

if "FreeFloating-v0" not in _gym.registry:
    _gym.register(
        id="FreeFloating-v0",
        entry_point="torchrl_teleop.envs.gym:FreeFloatingGymEnv",
        max_episode_steps=None,  # the env truncates at max_episode_steps itself
    )

__all__ = [
    "BaseMass",
    "BaseMassDecay",
    "DEFAULT_OBSTACLES",
    "FreeFloatingEnv",
    "FreeFloatingGymEnv",
    "FreeFloatingSim",
    "MODES",
    "OBSTACLE_LAYOUTS",
    "OBS_DIM",
    "RewardWeights",
    "SimConfig",
    "model_dir",
    "rotmat_to_rpy",
]
