"""Delay transforms: the uplink and downlink of a teleoperation loop.

Compose them in this order (see docs/keys.md for every key they write)::

    >>> from torchrl.envs import GymEnv, TransformedEnv, Compose
    >>> from torchrl_teleop.transforms import ObservationDelay, ActionDelay, AugmentState
    >>> env = TransformedEnv(
    ...     GymEnv("Pendulum-v1"),
    ...     Compose(ObservationDelay(2, jitter=1), ActionDelay(2), AugmentState()),
    ... )
    >>> td = env.rollout(10)
    >>> sorted(k for k in td["next"].keys() if isinstance(k, str) and "augmented" in k)
    ['augmented', 'augmented_age_clipped', 'decision_augmented', 'decision_next_augmented']
"""

from ._jitter import JitterSampler, ReplayJitter, UniformJitter
from .action_delay import ActionDelay
from .augment_state import AugmentState
from .observation_delay import ObservationDelay

__all__ = [
    "ObservationDelay",
    "ActionDelay",
    "AugmentState",
    "JitterSampler",
    "UniformJitter",
    "ReplayJitter",
]

# Fault and noise scenarios (the paper's robustness tables), see faults.py.
from .faults import (  # noqa: E402
    ActionNoise,
    BaseMass,
    BaseMassDecay,
    CommInterruption,
    ObservationNoise,
    PacketLoss,
    PeriodicJointFailure,
    RandomJointFailure,
)

__all__ += [
    "BaseMass",
    "BaseMassDecay",
    "PeriodicJointFailure",
    "RandomJointFailure",
    "ActionNoise",
    "ObservationNoise",
    "PacketLoss",
    "CommInterruption",
]
