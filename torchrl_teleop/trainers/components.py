"""Hydra config dataclasses for the library's components, in the style of
``torchrl.trainers.algorithms.configs``.

Each dataclass has a ``_target_`` (the class itself, or a ``_make_*`` factory where
Hydra's lists must become TorchRL keys, as torchrl's own configs do) and one field per
constructor argument it exposes. Importing this module registers them in Hydra's
ConfigStore, in torchrl's groups, so that a torchrl Hydra config names them:

========== ===================================================================================
group      names
========== ===================================================================================
env        ``free_floating``
transform  ``observation_delay``, ``action_delay``, ``augment_state``, ``delay_stack`` (the
           stack of an algorithm), ``base_mass``, ``base_mass_decay``,
           ``periodic_joint_failure``, ``random_joint_failure``, ``action_noise``,
           ``observation_noise``, ``packet_loss``, ``comm_interruption``
model      ``bsac_actor`` (a TensorDict module, as torchrl's models)
network    ``bsac_critic`` (an ``nn.Module``, as torchrl's networks)
loss       ``bsac``
========== ===================================================================================

The transform configs expose the arguments that define a link or a fault (delays,
jitters, initial commands, history, loss probabilities, keys), not the bookkeeping keys
(counters, reset keys), which keep their defaults.

Example:
    >>> from hydra.utils import instantiate
    >>> from torchrl.trainers.algorithms.configs import ComposeConfig, TransformedEnvConfig
    >>> from torchrl_teleop.trainers.components import (ActionDelayConfig, AugmentStateConfig, FreeFloatingEnvConfig,
    ...                                     ObservationDelayConfig)
    >>> cfg = TransformedEnvConfig(
    ...     base_env=FreeFloatingEnvConfig(num_envs=2, seed=0),
    ...     transform=ComposeConfig(transforms=[ObservationDelayConfig(delay=3), ActionDelayConfig(delay=3),
    ...                                         AugmentStateConfig()]),
    ... )
    >>> env = instantiate(cfg)
    >>> env.rollout(3)["next", "augmented"].shape
    torch.Size([2, 3, 56])
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING

# Importing torchrl's configs registers them; ours join their groups.
from torchrl.trainers.algorithms.configs.common import ConfigBase
from torchrl.trainers.algorithms.configs.envs import EnvConfig
from torchrl.trainers.algorithms.configs.modules import ModelConfig
from torchrl.trainers.algorithms.configs.objectives import LossConfig
from torchrl.trainers.algorithms.configs.transforms import TransformConfig

from torchrl_teleop._compat import normalize_hydra_key, normalize_hydra_keys

__all__ = [
    "ActionDelayConfig",
    "ActionNoiseConfig",
    "AugmentStateConfig",
    "BSACActorConfig",
    "BSACCriticConfig",
    "BSACLossConfig",
    "BaseMassConfig",
    "BaseMassDecayConfig",
    "CommInterruptionConfig",
    "DelayStackConfig",
    "FreeFloatingEnvConfig",
    "ObservationDelayConfig",
    "ObservationNoiseConfig",
    "PacketLossConfig",
    "PeriodicJointFailureConfig",
    "RandomJointFailureConfig",
    "register_components",
]


# ================================================================ env
#: The Hydra types of the FreeFloatingEnv arguments that have no annotation (sequences are
#: lists in a Hydra config); the others keep the constructor's annotation.
_FREE_FLOATING_TYPES = {"target_center": list[float], "target_half_range": list[float], "obstacles": Any, "device": str}


def _hydra_default(value):
    """A dataclass field of ``value``: a list factory for a sequence (Hydra's lists are
    mutable, and a dataclass takes no mutable default), the value itself otherwise."""
    if isinstance(value, (tuple, list)):
        return field(default_factory=lambda v=tuple(value): list(v))
    return field(default=value)


def _free_floating_env_config():
    """FreeFloatingEnvConfig, built from :class:`~torchrl_teleop.envs.FreeFloatingEnv`'s
    keyword arguments (names, order, annotations and defaults, the latter read from
    :class:`~torchrl_teleop.envs.SimConfig`), so that a new argument or a changed default
    reaches the config."""
    import inspect
    import typing

    from torchrl_teleop.envs import FreeFloatingEnv

    hints = typing.get_type_hints(FreeFloatingEnv.__init__)
    params = [p for p in inspect.signature(FreeFloatingEnv.__init__).parameters.values() if p.name != "self"]
    fields = [(p.name, _FREE_FLOATING_TYPES.get(p.name, hints.get(p.name, Any)), _hydra_default(p.default))
              for p in params]
    fields.append(("_target_", str, field(default="torchrl_teleop.trainers.components._make_free_floating_env")))
    cls = dataclasses.make_dataclass("FreeFloatingEnvConfig", fields, bases=(EnvConfig,))
    cls.__module__ = __name__
    cls.__doc__ = """:class:`~torchrl_teleop.envs.FreeFloatingEnv`: every constructor argument, the
    paper's values by default (``obstacles``: False, True, a layout name or spheres); the
    fields are built from the constructor's arguments (:func:`_free_floating_env_config`).

    Example:
        >>> cfg = FreeFloatingEnvConfig(num_envs=2)
        >>> cfg.max_episode_steps, cfg.target_center
        (250, [-0.25, -0.75, 1.0])
    """
    return cls


FreeFloatingEnvConfig = _free_floating_env_config()


def _make_free_floating_env(**kwargs):
    from omegaconf import ListConfig

    from torchrl_teleop.envs import FreeFloatingEnv

    obstacles = kwargs.get("obstacles")
    if isinstance(obstacles, (list, ListConfig)):
        kwargs["obstacles"] = [tuple(o) for o in obstacles]
    return FreeFloatingEnv(**kwargs)


# ================================================================ delay transforms
@dataclass
class ObservationDelayConfig(TransformConfig):
    """:class:`~torchrl_teleop.transforms.ObservationDelay`, the downlink: ``delay`` d_o,
    ``jitter`` xi_o (uniform extra delay 0..xi_o), ``loss_prob``, and its keys."""

    delay: int = MISSING
    jitter: int = 0
    loss_prob: float = 0.0
    in_keys: Any = None
    out_keys: Any = None
    age_key: Any = "observation_age"
    belief_key: Any = "belief"
    _target_: str = "torchrl_teleop.trainers.components._make_observation_delay"

    def __post_init__(self) -> None:
        super().__post_init__()


def _make_observation_delay(delay, jitter=0, loss_prob=0.0, in_keys=None, out_keys=None, age_key="observation_age",
                            belief_key="belief"):
    from torchrl_teleop.transforms import ObservationDelay

    return ObservationDelay(delay, jitter, loss_prob=loss_prob, in_keys=normalize_hydra_keys(in_keys),
                            out_keys=normalize_hydra_keys(out_keys), age_key=normalize_hydra_key(age_key),
                            belief_key=normalize_hydra_key(belief_key))


@dataclass
class ActionDelayConfig(TransformConfig):
    """:class:`~torchrl_teleop.transforms.ActionDelay`, the uplink: ``delay`` d_a,
    ``jitter`` xi_a, ``initial`` commands (``"zeros"`` or ``"random"``), ``loss_prob``."""

    delay: int = MISSING
    jitter: int = 0
    initial: str = "zeros"
    loss_prob: float = 0.0
    action_key: Any = None
    _target_: str = "torchrl_teleop.trainers.components._make_action_delay"

    def __post_init__(self) -> None:
        super().__post_init__()


def _make_action_delay(delay, jitter=0, initial="zeros", loss_prob=0.0, action_key=None):
    from torchrl_teleop.transforms import ActionDelay

    return ActionDelay(delay, jitter, initial, loss_prob=loss_prob, action_key=normalize_hydra_key(action_key))


@dataclass
class AugmentStateConfig(TransformConfig):
    """:class:`~torchrl_teleop.transforms.AugmentState`: ``history`` K (None: from the
    delays before it), the observation keys, the written key."""

    history: int | None = None
    age_scale: str = "link"
    observation_keys: Any = None
    action_key: Any = None
    out_key: Any = "augmented"
    _target_: str = "torchrl_teleop.trainers.components._make_augment_state"

    def __post_init__(self) -> None:
        super().__post_init__()


def _make_augment_state(history=None, observation_keys=None, action_key=None, out_key="augmented", age_scale="link"):
    from torchrl_teleop.transforms import AugmentState

    return AugmentState(history, age_scale=age_scale, observation_keys=normalize_hydra_keys(observation_keys),
                        action_key=normalize_hydra_key(action_key), out_key=normalize_hydra_key(out_key))


def _delay_stack_config():
    from torchrl_teleop.env_factory import delay_fields

    cls = dataclasses.make_dataclass(
        "DelayStackConfig",
        [("algorithm", str, field(default="bsac"))]
        + [(name, kind, field(default=default)) for name, kind, default in delay_fields()]
        + [("_target_", str, field(default="torchrl_teleop.trainers.components._make_delay_stack"))],
        bases=(TransformConfig,),
        namespace={"__post_init__": lambda self: TransformConfig.__post_init__(self)},
    )
    cls.__module__ = __name__
    cls.__doc__ = """The delay transforms of an algorithm as one Compose, from
    :func:`torchrl_teleop.env_factory.delay_transforms`: none for ``"sac"``, the two links
    for ``"mapping"``, the links and the augmented state for ``"bsac"`` and ``"sacas"``.
    Its fields after ``algorithm`` are :class:`~torchrl_teleop.env_factory.DelayConfig`'s
    (built from it, so the two cannot drift apart).

    Example:
        >>> from hydra.utils import instantiate
        >>> stack = instantiate(DelayStackConfig(algorithm="bsac", delay=8, obs_jitter=2))
        >>> [type(t).__name__ for t in stack]
        ['ObservationDelay', 'ActionDelay', 'AugmentState']
    """
    return cls


DelayStackConfig = _delay_stack_config()


def _make_delay_stack(algorithm="bsac", **delay):
    from torchrl.envs import Compose

    from torchrl_teleop.env_factory import DelayConfig, delay_transforms

    return Compose(*delay_transforms(algorithm, DelayConfig(**delay)))


# ================================================================ faults and noise
@dataclass
class BaseMassConfig(TransformConfig):
    """:class:`~torchrl_teleop.envs.BaseMass`: the base mass in kg (Table III)."""

    mass: float = MISSING
    scale_inertia: bool = True
    _target_: str = "torchrl_teleop.envs.BaseMass"

    def __post_init__(self) -> None:
        super().__post_init__()


@dataclass
class BaseMassDecayConfig(TransformConfig):
    """:class:`~torchrl_teleop.envs.BaseMassDecay`: ``percent`` of the mass lost
    every ``every`` steps (Table X)."""

    percent: float = MISSING
    every: int = 10
    mass: float | None = None
    scale_inertia: bool = True
    _target_: str = "torchrl_teleop.envs.BaseMassDecay"

    def __post_init__(self) -> None:
        super().__post_init__()


@dataclass
class PeriodicJointFailureConfig(TransformConfig):
    """:class:`~torchrl_teleop.transforms.PeriodicJointFailure`: zero torque on ``joints``
    (None: all) for ``duration`` of every ``period`` steps (Table IV)."""

    duration: int = MISSING
    period: int = 20
    joints: list[int] | None = None
    _target_: str = "torchrl_teleop.trainers.components._make_periodic_joint_failure"

    def __post_init__(self) -> None:
        super().__post_init__()


def _make_periodic_joint_failure(duration, period=20, joints=None):
    from torchrl_teleop.transforms import PeriodicJointFailure

    return PeriodicJointFailure(duration, period, joints=None if joints is None else list(joints))


@dataclass
class RandomJointFailureConfig(TransformConfig):
    """:class:`~torchrl_teleop.transforms.RandomJointFailure`: each of ``joints`` fails with
    probability ``prob`` per step (Table V)."""

    prob: float = MISSING
    joints: list[int] | None = None
    _target_: str = "torchrl_teleop.trainers.components._make_random_joint_failure"

    def __post_init__(self) -> None:
        super().__post_init__()


def _make_random_joint_failure(prob, joints=None):
    from torchrl_teleop.transforms import RandomJointFailure

    return RandomJointFailure(prob, joints=None if joints is None else list(joints))


@dataclass
class ActionNoiseConfig(TransformConfig):
    """:class:`~torchrl_teleop.transforms.ActionNoise`: N(0, std^2) on the executed torque (Table IX)."""

    std: float = MISSING
    _target_: str = "torchrl_teleop.transforms.ActionNoise"

    def __post_init__(self) -> None:
        super().__post_init__()


@dataclass
class ObservationNoiseConfig(TransformConfig):
    """:class:`~torchrl_teleop.transforms.ObservationNoise`: N(0, std^2) on the telemetry (Table VI)."""

    std: float = MISSING
    in_keys: Any = None
    _target_: str = "torchrl_teleop.trainers.components._make_observation_noise"

    def __post_init__(self) -> None:
        super().__post_init__()


def _make_observation_noise(std, in_keys=None):
    from torchrl_teleop.transforms import ObservationNoise

    return ObservationNoise(std, in_keys=normalize_hydra_keys(in_keys))


@dataclass
class PacketLossConfig(TransformConfig):
    """:class:`~torchrl_teleop.transforms.PacketLoss`: each downlink packet lost with ``prob`` (Table VII)."""

    prob: float = MISSING
    _target_: str = "torchrl_teleop.transforms.PacketLoss"

    def __post_init__(self) -> None:
        super().__post_init__()


@dataclass
class CommInterruptionConfig(TransformConfig):
    """:class:`~torchrl_teleop.transforms.CommInterruption`: downlink blackout of
    ``duration`` of every ``period`` steps (Table VIII)."""

    duration: int = MISSING
    period: int = 20
    _target_: str = "torchrl_teleop.transforms.CommInterruption"

    def __post_init__(self) -> None:
        super().__post_init__()


# ================================================================ networks and loss
@dataclass
class BSACActorConfig(ModelConfig):
    """:func:`~torchrl_teleop.modules.make_actor`, the tanh-Gaussian policy reading
    ``in_keys`` (one key, ``["augmented"]``) of size ``in_dim`` (56: the augmented state of
    delay 6 on FreeFloating) and writing ``out_keys`` (``["action"]``). The action box is
    FreeFloating's torque limits unless ``action_low``/``action_high`` (scalars or
    per-joint lists) and ``action_dim`` say otherwise."""

    in_keys: Any = field(default_factory=lambda: ["augmented"])
    out_keys: Any = field(default_factory=lambda: ["action"])
    in_dim: int = MISSING
    hidden: list[int] = field(default_factory=lambda: [256, 256])
    activation: str = "relu"
    action_dim: int = 3
    action_low: Any = None
    action_high: Any = None
    _target_: str = "torchrl_teleop.trainers.components._make_actor"

    def __post_init__(self) -> None:
        super().__post_init__()


def _action_spec(action_dim=3, action_low=None, action_high=None):
    import torch
    from torchrl.data import Bounded

    if (action_low is None) != (action_high is None):
        raise ValueError(f"action_low={action_low!r}, action_high={action_high!r}: give both or neither")
    if action_low is None:
        from torchrl_teleop.envs import FreeFloatingSim, SimConfig

        sim = FreeFloatingSim(SimConfig())
        action_low, action_high = sim.ctrl_low.tolist(), sim.ctrl_high.tolist()
    low = torch.as_tensor(list(action_low) if not isinstance(action_low, (int, float)) else action_low,
                          dtype=torch.float32).expand(action_dim)
    high = torch.as_tensor(list(action_high) if not isinstance(action_high, (int, float)) else action_high,
                           dtype=torch.float32).expand(action_dim)
    return Bounded(low.clone(), high.clone(), (action_dim,), dtype=torch.float32)


def _one_key(name, keys):
    keys = normalize_hydra_keys(keys)
    if keys is None or len(keys) != 1:
        raise ValueError(f"{name}={keys!r} must name exactly one key")
    return keys[0]


def _make_actor(in_dim, in_keys=("augmented",), out_keys=("action",), hidden=(256, 256), activation="relu",
                action_dim=3, action_low=None, action_high=None, shared=False):
    from torchrl_teleop.modules import make_actor

    return make_actor(_one_key("in_keys", in_keys), in_dim, _action_spec(action_dim, action_low, action_high),
                      hidden=tuple(hidden), activation=activation, out_key=_one_key("out_keys", out_keys))


@dataclass
class BSACCriticConfig(ConfigBase):
    """:func:`~torchrl_teleop.modules.make_critic`, the twin critics on an input of size
    ``in_dim`` (37: the belief for BSAC; the augmented state for SACAS)."""

    in_dim: int = MISSING
    act_dim: int = 3
    hidden: list[int] = field(default_factory=lambda: [256, 256])
    num_nets: int = 2
    activation: str = "relu"
    _partial_: bool = False
    _target_: str = "torchrl_teleop.trainers.components._make_critic"

    def __post_init__(self) -> None:
        """Nothing to derive."""


def _make_critic(in_dim, act_dim=3, hidden=(256, 256), num_nets=2, activation="relu"):
    from torchrl_teleop.modules import make_critic

    return make_critic(in_dim, act_dim, tuple(hidden), num_nets, activation=activation)


@dataclass
class BSACLossConfig(LossConfig):
    """:class:`~torchrl_teleop.objectives.BSACLoss`, keyed for ``algorithm`` (``"bsac"``,
    ``"sacas"``, ``"mapping"``, ``"sac"``) by :func:`~torchrl_teleop.objectives.bsac_keys`.
    ``actor_network``/``qvalue_network`` are configs or modules (pass the ones you
    collect with: ``instantiate(cfg.loss, actor_network=actor, qvalue_network=critic)``)."""

    actor_network: Any = None
    qvalue_network: Any = None
    algorithm: str = "bsac"
    num_qvalue_nets: int = 2
    alpha_init: float = 1.0
    fixed_alpha: bool = False
    target_entropy: Any = "auto"
    gamma: float = 0.99
    loss_function: str = "l2"
    _target_: str = "torchrl_teleop.trainers.components._make_bsac_loss"

    def __post_init__(self) -> None:
        super().__post_init__()


def _make_bsac_loss(actor_network, qvalue_network, algorithm="bsac", **kwargs):
    from hydra.utils import instantiate

    from torchrl_teleop.objectives import BSACLoss, bsac_keys

    if actor_network is None or qvalue_network is None:
        raise ValueError("BSACLoss needs actor_network and qvalue_network (configs or modules)")
    if isinstance(actor_network, ConfigBase) or hasattr(actor_network, "_target_"):
        actor_network = instantiate(actor_network)
    if isinstance(qvalue_network, ConfigBase) or hasattr(qvalue_network, "_target_"):
        qvalue_network = instantiate(qvalue_network)
    keys = bsac_keys(algorithm)  # raises on an unknown algorithm, naming the allowed ones
    if isinstance(kwargs.get("target_entropy"), str) and kwargs["target_entropy"] != "auto":
        raise ValueError(f"target_entropy={kwargs['target_entropy']!r} must be 'auto' or a number")
    loss = BSACLoss(actor_network, qvalue_network, **kwargs)  # target_entropy "auto" reads the actor's spec
    loss.set_keys(**keys)
    return loss


# ================================================================ registration
_REGISTRY = {
    "env": {"free_floating": FreeFloatingEnvConfig},
    "transform": {
        "observation_delay": ObservationDelayConfig,
        "action_delay": ActionDelayConfig,
        "augment_state": AugmentStateConfig,
        "delay_stack": DelayStackConfig,
        "base_mass": BaseMassConfig,
        "base_mass_decay": BaseMassDecayConfig,
        "periodic_joint_failure": PeriodicJointFailureConfig,
        "random_joint_failure": RandomJointFailureConfig,
        "action_noise": ActionNoiseConfig,
        "observation_noise": ObservationNoiseConfig,
        "packet_loss": PacketLossConfig,
        "comm_interruption": CommInterruptionConfig,
    },
    "model": {"bsac_actor": BSACActorConfig},
    "network": {"bsac_critic": BSACCriticConfig},
    "loss": {"bsac": BSACLossConfig},
}


def register_components() -> None:
    """Store every component config in Hydra's ConfigStore (done on import; calling again is
    harmless). :func:`torchrl_teleop.trainers.register_configs` calls it beside the trainer's
    own schema: one ConfigStore, one registration."""
    cs = ConfigStore.instance()
    for group, nodes in _REGISTRY.items():
        for name, node in nodes.items():
            cs.store(group=group, name=name, node=node)


register_components()
