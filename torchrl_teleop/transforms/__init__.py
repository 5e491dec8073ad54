"""Delay transforms: the uplink and downlink of a teleoperation loop.

Compose them in this order (see docs/keys.md for every key they write); a
wrong order, or two links of the same kind, raises a ValueError when the env
is built. Link faults are :class:`LinkFault` s given as a link's ``fault``
argument (``ObservationDelay(3, fault=PacketLoss(0.2))``)::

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
from ._link import LinkFault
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
    "LinkFault",
]

# Fault and noise scenarios (the paper's robustness tables), see faults.py.
from .faults import (  # noqa: E402
    ActionNoise,
    CommInterruption,
    ObservationNoise,
    PacketLoss,
    PeriodicJointFailure,
    RandomJointFailure,
)

__all__ += [
    "PeriodicJointFailure",
    "RandomJointFailure",
    "ActionNoise",
    "ObservationNoise",
    "PacketLoss",
    "CommInterruption",
]

