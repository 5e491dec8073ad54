"""Builders from a training config (:class:`~torchrl_teleop.trainers.config.TrainConfig`):
the env, the networks, the loss and its updater, the replay buffer, as torchrl's
``sota-implementations`` build theirs with ``make_*`` functions.

Each builder reads the config and the algorithm's registry entry
(:func:`torchrl_teleop.algorithms.algorithm_spec`); the trainer calls them in this order
(the random stream is consumed in it: env, actor, critic, second actor).

Example:
    >>> from torchrl_teleop.trainers import builders, compose_config, validate
    >>> cfg = validate(compose_config(["network.hidden=32", "env.num_envs=2"]))
    >>> env, info = builders.make_env(cfg, seed=0)
    >>> nets = builders.make_networks(cfg, env, device="cpu")
    >>> loss, updater = builders.make_loss_and_updater(cfg, nets, env, device="cpu")
    >>> nets.policy_key, nets.critic_key, type(loss).__name__
    ('augmented', 'belief', 'BSACLoss')
    >>> env.close()
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from omegaconf import DictConfig, OmegaConf
from torch import nn

from torchrl_teleop.algorithms import algorithm_spec
from torchrl_teleop.trainers.memory import buffer_bytes, check_memory, link_bytes, network_bytes

__all__ = ["LOSS_FACTORIES", "EnvInfo", "Networks", "env_kwargs", "init_actor", "make_env", "make_loss_and_updater", "make_networks",
           "make_replay_buffer", "pick_device"]


def pick_device(name: str) -> torch.device:
    """``run.device``: ``auto`` (CUDA where there is one, else the CPU), ``cpu`` or ``cuda[:N]``."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def env_kwargs(cfg: DictConfig) -> dict:
    """The env's keyword arguments of ``cfg.env``: FreeFloating's options (only those that
    differ from the paper's task, so that a policy's stored ``env_kwargs`` stay as they were),
    or a Gymnasium / dm_control env's own ``env.kwargs``."""
    if cfg.env.name != "freefloating":
        return OmegaConf.to_container(cfg.env.kwargs, resolve=True)
    kwargs = {"obstacles": cfg.env.obstacle_layout, "C_obs": float(cfg.env.c_obs)} if cfg.env.obstacles else {}
    if cfg.env.obstacles and cfg.env.terminate_on_collision:
        kwargs["terminate_on_collision"] = True
    if cfg.env.get("max_episode_steps") is not None:  # (a config stored before the option has no key)
        kwargs["max_episode_steps"] = int(cfg.env.max_episode_steps)
    if cfg.env.w_time:  # 0, the paper's reward, adds no argument
        kwargs["w_time"] = float(cfg.env.w_time)
    return kwargs


@dataclass
class EnvInfo:
    """What the trainer needs to know of its env beside the env itself."""

    name: str  #: freefloating | gym | dm_control
    id: str | None  #: the Gymnasium id or dm_control task
    kwargs: dict  #: the env's keyword arguments (stored in every policy file)
    has_success: bool  #: FreeFloating's capture; a Gymnasium or dm_control task is scored by its return

    def as_dict(self) -> dict:
        """The ``env`` entry of a policy file."""
        return {"name": self.name, "id": self.id, "kwargs": self.kwargs}


def make_env(cfg: DictConfig, seed: int):
    """The training env of ``cfg`` (``env.num_envs`` batched envs behind the delay stack of
    ``cfg.algorithm``, seeded with ``seed``), with torchrl's RewardSum and StepCounter on the
    agent's side of the link; ``env.randomize_faults`` adds FaultRandomization on the robot's
    side. Returns ``(env, EnvInfo)``."""
    from torchrl.envs import RewardSum, StepCounter

    from torchrl_teleop.env_factory import make_env as make_delayed_env
    from torchrl_teleop.envs import FaultRandomization
    from torchrl_teleop.trainers.config import delay_config

    delay = delay_config(cfg)
    kwargs = env_kwargs(cfg)
    # env.randomize_faults: the training robots (not the evaluations) draw weak actuators and
    # periodic joint failures at every reset, from a generator that moves on with the seed.
    # env.randomize_friction adds unmodelled joint friction to those draws (half the robots).
    friction = {"friction_prob": 0.5} if cfg.env.get("randomize_friction", False) else {}
    robot_faults = (FaultRandomization(seed=seed, **friction),) if cfg.env.randomize_faults else ()
    env_id = cfg.env.id or None
    env = make_delayed_env(cfg.algorithm, delay, num_envs=cfg.env.num_envs, seed=seed, env_kwargs=kwargs,
                           transforms_before=robot_faults, transforms_after=(RewardSum(), StepCounter()),
                           env_name=cfg.env.name, env_id=env_id)
    has_success = "success" in env.observation_spec.keys() or "success" in env.full_done_spec.keys()
    # The delay stack's buffers at the env's real widths (validation checked a lower bound).
    obs = env.observation_spec
    check_memory(f"delay.total={delay.delay} with env.num_envs={cfg.env.num_envs}",
                 2 * link_bytes(delay, obs_dim=max(1, obs["observation"].shape[-1]) if "observation" in obs.keys() else 1,
                                act_dim=env.action_spec_unbatched.shape[-1], batch=cfg.env.num_envs))
    return env, EnvInfo(cfg.env.name, env_id, kwargs, has_success)


@dataclass
class Networks:
    """The networks of a run: the actor (what collects and is shipped), the critic, and the
    second actor of AD-SAC / VDPO (on the belief; None for BSACLoss's algorithms)."""

    actor: nn.Module
    critic: nn.Module
    second: nn.Module | None
    policy_key: str  #: what the actor reads at deployment
    critic_key: str  #: what the critic reads (the privileged belief, or the actor's own input)
    in_dim: int
    critic_dim: int
    hidden: tuple[int, int]


def _identity(module):
    return module


def make_networks(cfg: DictConfig, env, device) -> Networks:
    """The actor, the critic ensemble and (AD-SAC, VDPO) the belief actor, initialised as
    ``network.init`` says, on ``device``."""
    from torchrl_teleop.modules import make_actor, make_critic, orthogonal_init_

    spec = algorithm_spec(cfg.algorithm)
    obs_spec = env.observation_spec
    in_dim = obs_spec[spec.policy_key].shape[-1]
    critic_key = spec.critic_key
    critic_dim = obs_spec[critic_key].shape[-1]
    hidden = (cfg.network.hidden, cfg.network.hidden)
    act_spec = env.action_spec_unbatched
    check_memory(f"network.hidden={cfg.network.hidden}",
                 network_bytes(cfg.network.hidden, in_dim, critic_dim, act_spec.shape[-1]))
    # rbsac: a residual policy over the predictive controller's command (the forecast's last values).
    actor = make_actor(spec.policy_key, in_dim, act_spec, hidden=hidden, residual=spec.residual).to(device)
    # optim.crossq: CrossQ's batch-normalised critics, trained without a target network.
    critic = make_critic(critic_dim, act_spec.shape[-1], hidden=hidden, layer_norm=cfg.network.layer_norm,
                         batch_norm=bool(cfg.optim.get("crossq", False))).to(device)
    # network.init=orthogonal: every layer orthogonal (gain 1), zero biases, before the loss copies its
    # targets; the default leaves PyTorch's initialisation (and the random stream) untouched.
    init_ = orthogonal_init_ if cfg.network.get("init", "default") == "orthogonal" else _identity
    init_(actor)
    init_(critic)
    second = None
    if spec.second_actor:
        second = init_(make_actor("belief", critic_dim, act_spec, hidden=hidden).to(device))
    return Networks(actor, critic, second, spec.policy_key, critic_key, in_dim, critic_dim, hidden)


def _bsac_loss(spec, cfg: DictConfig, nets: Networks, action_spec, device):
    """BSACLoss with the keys of ``spec`` (:func:`~torchrl_teleop.objectives.bsac_keys`) and BSACUpdater."""
    from torchrl_teleop import objectives

    o = cfg.optim
    loss = objectives.BSACLoss(nets.actor, nets.critic, action_spec=action_spec, gamma=o.gamma, alpha_init=o.alpha_init,
                               target_entropy=_target_entropy(cfg), crossq=bool(o.get("crossq", False)))
    # optim.n_step > 1: rows are stored with n-step targets (the reward summed over up to
    # n steps of the episode, the next inputs from the m-th step, gamma ** m per row).
    loss.set_keys(**{**objectives.bsac_keys(spec.name), **_n_step_keys(cfg)})
    loss = loss.to(device)
    updater = objectives.BSACUpdater(loss, lr=o.lr, actor_lr=_actor_lr(cfg), tau=o.tau, actor_every=o.get("actor_every", 1),
                                     betas=(o.get("adam_beta1", 0.9), 0.999))
    return loss, updater


def _two_actor_loss(spec, cfg: DictConfig, nets: Networks, action_spec, device):
    """A loss of its own with a second actor on the belief (ADSACLoss, VDPOLoss) and LossUpdater."""
    from torchrl_teleop import objectives

    o = cfg.optim
    loss = getattr(objectives, spec.loss)(nets.actor, nets.second, nets.critic, action_spec=action_spec, gamma=o.gamma,
                                          alpha_init=o.alpha_init, target_entropy=_target_entropy(cfg)).to(device)
    if _n_step_keys(cfg):  # n-step targets for the reference critic (VDPO; validation refuses the others)
        loss.set_keys(**_n_step_keys(cfg))
    return loss, objectives.LossUpdater(loss, lr=o.lr, actor_lr=_actor_lr(cfg), tau=o.tau)


#: How each loss of the registry (:attr:`AlgorithmSpec.loss`) is built with its updater:
#: ``factory(spec, cfg, networks, action_spec, device) -> (loss, updater)``.
LOSS_FACTORIES = {"BSACLoss": _bsac_loss, "ADSACLoss": _two_actor_loss, "VDPOLoss": _two_actor_loss}


def _actor_lr(cfg: DictConfig) -> float:
    return cfg.optim.lr if cfg.optim.actor_lr is None else cfg.optim.actor_lr


def _target_entropy(cfg: DictConfig):
    return "auto" if cfg.optim.target_entropy is None else float(cfg.optim.target_entropy)


def _n_step_keys(cfg: DictConfig) -> dict:
    return {"discount": "discount"} if cfg.optim.n_step > 1 else {}


def make_loss_and_updater(cfg: DictConfig, nets: Networks, env, device):
    """The loss of ``cfg.algorithm`` (:data:`LOSS_FACTORIES` of its registry entry's loss) and
    the updater that steps its optimiser (learning rates, Polyak targets, CrossQ's policy
    delay and Adam betas). Returns ``(loss, updater)``."""
    spec = algorithm_spec(cfg.algorithm)
    return LOSS_FACTORIES[spec.loss](spec, cfg, nets, env.action_spec_unbatched, device)


def make_replay_buffer(cfg: DictConfig, env, loss, device):
    """The replay buffer (``buffer.size`` rows on ``device``, torchrl's LazyTensorStorage) and
    the row layout it stores (``{key: (shape, dtype)}``: the loss's input keys, plus the
    n-step discount), after checking that it fits in memory. Returns ``(rb, store_keys, specs)``."""
    from torchrl.data import LazyTensorStorage, ReplayBuffer

    from torchrl_teleop.trainers.checkpoint import row_specs

    store_keys = list(dict.fromkeys(loss.in_keys))
    specs = row_specs(env, store_keys)
    if cfg.optim.n_step > 1:  # n_step_rows' discount, one float per row
        specs[("discount",)] = ((1,), torch.float32)
    check_memory(f"buffer.size={cfg.buffer.size}", buffer_bytes(cfg.buffer.size, specs))
    rb = ReplayBuffer(storage=LazyTensorStorage(cfg.buffer.size, device=device), batch_size=cfg.optim.batch_size)
    return rb, store_keys, specs


def init_actor(actor, path: str, algorithm: str, in_dim: int, hidden) -> None:
    """Starts ``actor`` from a policy file's weights (``run.init_policy``), which must read
    the same input with the same network."""
    from torchrl_teleop.policies import load_policy

    src, meta = load_policy(path)
    key, src_key = algorithm_spec(algorithm).policy_key, algorithm_spec(meta["algorithm"]).policy_key
    if src_key != key or meta["in_dim"] != in_dim or tuple(meta["hidden"]) != tuple(hidden):
        raise ValueError(f"run.init_policy={path}: a {meta['algorithm']} policy reading {meta['in_dim']} values with hidden "
                         f"{meta['hidden']}; this run's actor reads {in_dim} values ({key}) with hidden "
                         f"{list(hidden)}")
    actor.load_state_dict(src.state_dict())
    print(f"actor initialised from {path} ({meta['algorithm']}, {meta.get('frames')} frames)")
