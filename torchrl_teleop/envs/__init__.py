"""The FreeFloating simulator: a TorchRL env, and a Gymnasium env registered as
``"FreeFloating-v0"``.

Importing this package registers ``"FreeFloating-v0"`` with Gymnasium and nothing more:
torch and torchrl load only when a TorchRL name (:class:`FreeFloatingEnv`,
:data:`OBSTACLE_LAYOUTS`, ...) is first used, so that a Gymnasium user pays for MuJoCo
and NumPy only. Gymnasium 1.x reads no plugin entry points, so the registration is
found through the module prefix, which makes ``gymnasium.make`` import this package::

    >>> import gymnasium as gym
    >>> env = gym.make("torchrl_teleop.envs:FreeFloating-v0", obstacles=True)
    >>> env.spec.max_episode_steps
    250
"""

import importlib as _importlib

import gymnasium as _gym

from ._config import SimConfig as _SimConfig

#: The Gymnasium id, and the horizon the env truncates at (FreeFloatingEnv's default,
#: :class:`SimConfig`'s ``max_episode_steps``).
GYM_ID = "FreeFloating-v0"
GYM_MAX_EPISODE_STEPS = _SimConfig.max_episode_steps

if GYM_ID not in _gym.registry:
    _gym.register(
        id=GYM_ID,
        entry_point="torchrl_teleop.envs.gym:FreeFloatingGymEnv",
        # gym.make takes max_episode_steps for its TimeLimit and never passes it on, so
        # the env's own horizon is off and the TimeLimit truncates (250, or the user's N).
        max_episode_steps=GYM_MAX_EPISODE_STEPS,
        kwargs={"max_episode_steps": None},
    )

# name -> submodule that defines it; loaded on first access (PEP 562).
_LAZY = {
    "MODES": "._config",
    "OBS_DIM": "._sim",
    "FreeFloatingSim": "._sim",
    "RewardWeights": "._config",
    "SimConfig": "._config",
    "model_dir": "._sim",
    "rotmat_to_rpy": "._sim",
    "ActuatorGain": ".faults",
    "BaseMass": ".faults",
    "JointFriction": ".faults",
    "BaseMassDecay": ".faults",
    "FaultRandomization": ".faults",
    "DEFAULT_OBSTACLES": ".free_floating",
    "OBSTACLE_LAYOUTS": ".free_floating",
    "FreeFloatingEnv": ".free_floating",
    "FreeFloatingGymEnv": ".gym",
}


def __getattr__(name):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(_importlib.import_module(module, __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted([*globals(), *_LAZY])


__all__ = [
    "ActuatorGain",
    "BaseMass",
    "BaseMassDecay",
    "FaultRandomization",
    "JointFriction",
    "DEFAULT_OBSTACLES",
    "FreeFloatingEnv",
    "FreeFloatingGymEnv",
    "FreeFloatingSim",
    "GYM_ID",
    "GYM_MAX_EPISODE_STEPS",
    "MODES",
    "OBSTACLE_LAYOUTS",
    "OBS_DIM",
    "RewardWeights",
    "SimConfig",
    "model_dir",
    "rotmat_to_rpy",
]
