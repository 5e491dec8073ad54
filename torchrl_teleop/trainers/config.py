"""The trainer's structured configuration (Hydra), its validation, the delay scenarios of
the paper's grid, and the run-folder naming.

``recipes/bsac_freefloating.py`` is a Hydra app whose schema is :class:`TrainConfig`,
registered in Hydra's ConfigStore as ``train_schema`` (with the component configs of
:mod:`torchrl_teleop.trainers.components`, one ConfigStore); ``recipes/config.yaml`` sits
beside the script and names the defaults. The delay scenarios are the config group
``delay`` (``c-2`` .. ``c-12``, ``c-16``, ``c-32``, ``c-64``: constant delay d, d_o = d_a = d/2;
``r-2`` .. ``r-12``, ``r-16``, ``r-32``, ``r-64``:
random delay, d_a = d/2 and d_o = d/2 + U{0..d/2}), and each field can be overridden
on the command line (``delay=r-4 delay.obs_jitter=1``).

Example:
    >>> from torchrl_teleop.trainers.config import compose_config, validate, run_dir, scenario_name
    >>> cfg = compose_config(["algorithm=sacas", "delay=r-4", "seed=2"])
    >>> validate(cfg).algorithm, cfg.delay.total, cfg.delay.obs_jitter
    ('sacas', 4, 2)
    >>> scenario_name(cfg), run_dir(cfg).as_posix()
    ('r-4', 'runs/sacas-r-4-s2')
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, make_dataclass
from pathlib import Path
from typing import Any, Dict, Optional

from omegaconf import MISSING, DictConfig, OmegaConf

from torchrl_teleop.scenarios import HELD_OUT_SEED, link_name
from torchrl_teleop.scenarios import scenario as _link_of

#: Where the recipe's ``config.yaml`` and its config groups (``grid/``, ``preset/``) live:
#: ``recipes/`` of the checkout this package is imported from.
RECIPE_DIR = Path(__file__).resolve().parents[2] / "recipes"
#: The scenarios registered in the ``delay`` group.
SCENARIO_DELAYS = (2, 4, 6, 8, 10, 12, 16, 32, 64)
IF_EXISTS = ("error", "resume", "overwrite")
LOGGERS = ("csv", "wandb", "tensorboard", "mlflow", "none")


#: The recipe's names for the DelayConfig fields it renames (``delay.total``, ``delay.obs``:
#: a ``delay.delay`` key would read badly); every other field keeps DelayConfig's name.
RECIPE_DELAY_NAMES = {"delay": "total", "obs_delay": "obs"}


def _delay_section():
    from torchrl_teleop.env_factory import delay_fields

    cls = make_dataclass("DelaySection", [(RECIPE_DELAY_NAMES.get(name, name), kind, field(default=default))
                                          for name, kind, default in delay_fields()])
    cls.__module__ = __name__
    cls.__doc__ = """The teleoperation link: :class:`torchrl_teleop.env_factory.DelayConfig`'s fields
    (built from them), with ``delay`` as ``total`` and ``obs_delay`` as ``obs``
    (:data:`RECIPE_DELAY_NAMES`); :func:`delay_config` turns a section into a DelayConfig."""
    return cls


DelaySection = _delay_section()


@dataclass
class EnvSection:
    # The env: FreeFloating (the other fields below are its own), or any Gymnasium id or
    # dm_control task through the same delay stack and losses (env_factory.base_env).
    name: str = "freefloating"  # freefloating | gym (torchrl's GymEnv) | dm_control (DMControlEnv)
    id: str = ""  # gym: a Gymnasium id (HalfCheetah-v5); dm_control: domain/task (cartpole/swingup)
    kwargs: Dict[str, Any] = field(default_factory=dict)  # gym: gym.make's keyword arguments; dm_control: the task's
    num_envs: int = 4
    obstacles: bool = False  # the obstacle task (two spheres near the target)
    obstacle_layout: str = "side"  # torchrl_teleop.envs.OBSTACLE_LAYOUTS
    c_obs: float = -1.0  # collision penalty per contact step (Eq. 9), with obstacles only
    terminate_on_collision: bool = False  # with obstacles: the first contact ends the episode
    randomize_faults: bool = False  # training robots draw weak actuators and joint failures (envs.FaultRandomization); run folder <algorithm>-dr
    randomize_friction: bool = False  # with randomize_faults: also unmodelled joint friction (FaultRandomization.friction_prob=0.5); run folder <algorithm>-drf
    max_episode_steps: Optional[int] = None  # FreeFloating's truncation horizon T (training and evaluation); None: the paper's 250
    w_time: float = 0.0  # FreeFloating: a constant reward per step (negative: a cost of time, paying for a sooner capture); 0: the paper's Eq. 7-10


@dataclass
class CollectorSection:
    total_frames: int = 100_000
    frames_per_batch: int = 100
    init_random_frames: int = 5_000


@dataclass
class OptimSection:
    utd: float = 1.0  # gradient updates per collected frame
    batch_size: int = 256
    lr: float = 3e-4
    actor_lr: Optional[float] = None  # the actor's learning rate; None: lr (a smaller one keeps a fine-tuned policy near its start)
    gamma: float = 0.99
    tau: float = 0.005
    alpha_init: float = 1.0
    update_after: Optional[int] = None  # env frames before the first update; None: collector.init_random_frames (a smaller value updates while still acting at random, as BPQL does from 1k)
    actor_warmup: int = 0  # first updates that train the critic only (actor and alpha frozen): fine-tuning from run.init_policy
    target_entropy: Optional[float] = None  # the temperature's entropy target; None: "auto", -dim(A) (-3 on FreeFloating)
    n_step: int = 1  # n-step targets (objectives.nstep): rewards summed over up to n steps of an episode; 1: the paper's one-step target (BSAC, SACAS, Mapping, SAC; VDPO: its reference critic)
    actor_polyak: float = 0.0  # > 0: evaluate and ship a Polyak average of the actor (rho per update: avg = rho avg + (1 - rho) actor); 0: the actor itself
    crossq: bool = False  # CrossQ's critics (batch-normalised, no target network; objectives.BSACLoss(crossq=True)); BSACLoss's algorithms only
    actor_every: int = 1  # the actor and the temperature step on every n-th update only (policy delay; CrossQ: 3); BSACLoss's algorithms only
    adam_beta1: float = 0.9  # Adam's beta1 for every group (CrossQ: 0.5)


@dataclass
class BufferSection:
    size: int = 1_000_000


@dataclass
class NetworkSection:
    hidden: int = 256  # two hidden layers of this width, actor and critics
    layer_norm: bool = False  # critics with LayerNorm on every hidden layer (modules.EnsembleQNet)
    init: str = "default"  # "default" (PyTorch's) or "orthogonal" (gain 1, zero biases; modules.orthogonal_init_), every network


@dataclass
class EvalSection:
    every: int = 10_000  # frames between periodic evaluations
    episodes: int = 20  # episodes of a periodic evaluation (seed 10000 + frames)
    final_episodes: int = 100
    final_seed: int = HELD_OUT_SEED  # held out: never used in training or in choosing a policy


@dataclass
class RunSection:
    out_dir: str = ""  # "": runs/<algorithm>-<scenario>-s<seed>, or the grid layout under root
    root: str = ""  # non-empty: the grid layout <root>/<scenario>/<algorithm>-s<seed>
    resume: str = ""  # a run folder to continue (its stored config is used)
    init_policy: str = ""  # a policy file whose actor weights start the training (fine-tuning)
    if_exists: str = "error"  # a folder that holds a run: error | resume | overwrite
    checkpoint_every: int = 10_000
    threads: int = 1
    device: str = "auto"


@dataclass
class LoggerSection:
    backend: str = "csv"  # csv: metrics.csv and train_metrics.csv only; wandb (offline) | tensorboard | mlflow: also under <run>/logs; none
    train_every: int = 1_000  # frames between training-metric rows


@dataclass
class TrainConfig:
    """Everything a training run reads (``recipes/config.yaml`` picks the delay scenario)."""

    algorithm: str = "bsac"  # bsac | sacas | mapping | sac (delay-free) | adsac | vdpo | pbsac (predictive BSAC, FreeFloating) | rbsac (its residual variant) (env_factory.ALGORITHMS)
    seed: int = 0
    delay: DelaySection = MISSING
    env: EnvSection = field(default_factory=EnvSection)
    collector: CollectorSection = field(default_factory=CollectorSection)
    optim: OptimSection = field(default_factory=OptimSection)
    buffer: BufferSection = field(default_factory=BufferSection)
    network: NetworkSection = field(default_factory=NetworkSection)
    eval: EvalSection = field(default_factory=EvalSection)
    run: RunSection = field(default_factory=RunSection)
    logger: LoggerSection = field(default_factory=LoggerSection)


def delay_section(link) -> DelaySection:
    """The recipe's ``delay`` section of a :class:`~torchrl_teleop.env_factory.DelayConfig`
    (the inverse of :func:`delay_config`): its fields under the recipe's names
    (:data:`RECIPE_DELAY_NAMES`), the even split ``d_o = d // 2`` left as ``obs=None``.

    Example:
        >>> from torchrl_teleop.env_factory import DelayConfig
        >>> delay_section(DelayConfig(6, obs_jitter=3))
        DelaySection(total=6, obs=None, obs_jitter=3, action_jitter=0, initial='zeros', history=None, age_scale='link')
        >>> delay_section(DelayConfig(9, obs_delay=5)).obs
        5
    """
    from torchrl_teleop.env_factory import delay_fields

    values = {name: getattr(link, name) for name, _, _ in delay_fields()}
    if values["obs_delay"] == values["delay"] // 2:
        values["obs_delay"] = None
    return DelaySection(**{RECIPE_DELAY_NAMES.get(name, name): v for name, v in values.items()})


def scenario(kind: str, d: int) -> DelaySection:
    """The paper's scenario ``c-d`` (constant, d_o = d_a = d/2) or ``r-d`` (random:
    d_a = d/2, d_o = d/2 + U{0..d/2}, so r-2 has the xi = 1 of Fig. 3), as the recipe's
    ``delay`` section: :func:`torchrl_teleop.scenarios.scenario`'s link (:func:`delay_section`)."""
    return delay_section(_link_of(f"{kind}-{d}"))


def register_configs(components: bool = False) -> None:
    """Registers ``train_schema`` and the ``delay`` group in Hydra's ConfigStore, and with
    ``components=True`` the component configs too
    (:mod:`torchrl_teleop.trainers.components`: envs, transforms, networks, losses in
    torchrl's groups): the library's one Hydra config system, in one ConfigStore
    (idempotent). The recipe composes from the schema alone, so it does not pay for
    importing torchrl's config package (about 1.5 s per process); importing
    :mod:`~torchrl_teleop.trainers.components` registers the components as well.

    Example:
        >>> from hydra.core.config_store import ConfigStore
        >>> register_configs(components=True)
        >>> "augment_state.yaml" in ConfigStore.instance().list("transform")
        True
    """
    from hydra.core.config_store import ConfigStore

    if components:
        from torchrl_teleop.trainers.components import register_components

        register_components()
    cs = ConfigStore.instance()
    cs.store(name="train_schema", node=TrainConfig)
    for d in SCENARIO_DELAYS:
        for kind in ("c", "r"):
            cs.store(group="delay", name=f"{kind}-{d}", node=scenario(kind, d))


def compose_config(overrides=(), config_dir: str | Path = RECIPE_DIR, config_name: str = "config") -> DictConfig:
    """The recipe's config with command-line style ``overrides``, without running Hydra's app
    (for tests and scripts)."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    register_configs()
    if GlobalHydra.instance().is_initialized():
        GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(Path(config_dir).resolve()), version_base="1.3"):
        cfg = compose(config_name=config_name, overrides=list(overrides))
    return cfg


NETWORK_INITS = ("default", "orthogonal")


def _bad(name: str, value, allowed: str):
    raise ValueError(f"{name}={value!r} is not supported; allowed values: {allowed}")


def _unknown_keys(cfg: DictConfig) -> list[str]:
    """The dotted keys of ``cfg`` that the schema does not have (``+foo=1``, ``+optim.bar=2``)."""
    schema = OmegaConf.structured(TrainConfig)
    schema.delay = OmegaConf.structured(DelaySection)

    def walk(node, ref, prefix):
        out = []
        for k in node.keys():
            if k not in ref:
                out.append(f"{prefix}{k}")
            elif f"{prefix}{k}" == "env.kwargs":
                continue  # the env's own arguments: any names (gym.make checks them)
            elif isinstance(node[k], DictConfig) and isinstance(ref[k], DictConfig):
                out += walk(node[k], ref[k], f"{prefix}{k}.")
        return out

    return walk(cfg, schema, "")


def update_after(cfg: DictConfig) -> int:
    """The env frames collected before the first gradient update: ``optim.update_after``, or
    ``collector.init_random_frames`` where it is null (the recipe's default)."""
    ua = cfg.optim.get("update_after")
    return cfg.collector.init_random_frames if ua is None else ua


def validate(cfg: DictConfig) -> DictConfig:
    """Checks every value up front; raises ValueError naming the key and the allowed values."""
    from torchrl_teleop.algorithms import ALGORITHM_SPECS, BSAC_LOSS_ALGORITHMS, algorithm_spec
    from torchrl_teleop.envs import OBSTACLE_LAYOUTS

    unknown = _unknown_keys(cfg)
    if unknown:
        raise ValueError(f"unknown key(s) {unknown}: not in the trainer's schema (torchrl_teleop.trainers.TrainConfig); "
                         "check the spelling (python recipes/bsac_freefloating.py --cfg job lists every key)")

    if algorithm_spec(cfg.algorithm).forecast and cfg.env.name != "freefloating":
        raise ValueError(f"algorithm={cfg.algorithm} forecasts with a model of the FreeFloating robot; env.name={cfg.env.name} "
                         "has none (use algorithm=bsac there)")
    if cfg.logger.backend not in LOGGERS:
        _bad("logger.backend", cfg.logger.backend, str(list(LOGGERS)))
    if cfg.logger.backend in ("tensorboard", "mlflow"):
        import importlib.util

        module = {"tensorboard": "tensorboard", "mlflow": "mlflow"}[cfg.logger.backend]
        if importlib.util.find_spec(module) is None:
            raise ValueError(f"logger.backend={cfg.logger.backend!r} needs the {module} package: pip install {module}")
    if cfg.run.if_exists not in IF_EXISTS:
        _bad("run.if_exists", cfg.run.if_exists, str(list(IF_EXISTS)))
    dev = cfg.run.device
    if dev not in ("auto", "cpu") and not str(dev).startswith("cuda"):
        _bad("run.device", dev, "auto, cpu, cuda[:N]")
    check_seeds(cfg)
    positive = {
        "env.num_envs": cfg.env.num_envs, "collector.total_frames": cfg.collector.total_frames,
        "collector.frames_per_batch": cfg.collector.frames_per_batch, "optim.batch_size": cfg.optim.batch_size,
        "buffer.size": cfg.buffer.size, "network.hidden": cfg.network.hidden, "eval.every": cfg.eval.every,
        "eval.episodes": cfg.eval.episodes, "eval.final_episodes": cfg.eval.final_episodes,
        "run.checkpoint_every": cfg.run.checkpoint_every, "run.threads": cfg.run.threads,
        "logger.train_every": cfg.logger.train_every, "optim.n_step": cfg.optim.n_step,
        "optim.actor_every": cfg.optim.actor_every,
    }
    for name, v in positive.items():
        if v < 1:
            raise ValueError(f"{name} must be >= 1, got {v}")
    import os

    cores = os.cpu_count() or 1
    if cfg.run.threads > cores:
        raise ValueError(f"run.threads={cfg.run.threads} exceeds the {cores} CPU cores of this machine; allowed values: "
                         f"1..{cores}")
    if cfg.optim.actor_lr is not None and not (math.isfinite(cfg.optim.actor_lr) and cfg.optim.actor_lr > 0):
        raise ValueError(f"optim.actor_lr must be null or a finite number > 0, got {cfg.optim.actor_lr}")
    if cfg.optim.actor_warmup < 0:
        raise ValueError(f"optim.actor_warmup must be an integer >= 0 (updates), got {cfg.optim.actor_warmup}")
    ua = cfg.optim.update_after
    if ua is not None and (isinstance(ua, bool) or not isinstance(ua, int) or ua < 0):
        raise ValueError(f"optim.update_after must be null (collector.init_random_frames) or an integer >= 0 "
                         f"(env frames), got {ua!r}")
    if cfg.collector.init_random_frames < 0:
        raise ValueError(f"collector.init_random_frames must be >= 0, got {cfg.collector.init_random_frames}")
    if cfg.collector.frames_per_batch % cfg.env.num_envs:
        raise ValueError(f"collector.frames_per_batch ({cfg.collector.frames_per_batch}) must be a multiple of "
                         f"env.num_envs ({cfg.env.num_envs})")
    for name in ("utd", "lr", "tau", "alpha_init"):
        v = getattr(cfg.optim, name)
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"optim.{name} must be a finite number > 0, got {v}")
    if not (math.isfinite(cfg.optim.gamma) and 0 < cfg.optim.gamma <= 1):
        raise ValueError(f"optim.gamma must be in (0, 1], got {cfg.optim.gamma}")
    if not cfg.optim.tau <= 1:
        raise ValueError(f"optim.tau must be in (0, 1], got {cfg.optim.tau}")
    if cfg.optim.target_entropy is not None and not math.isfinite(cfg.optim.target_entropy):
        raise ValueError(f"optim.target_entropy must be null (auto: -dim(A)) or a finite number, "
                         f"got {cfg.optim.target_entropy}")
    if not (math.isfinite(cfg.optim.actor_polyak) and 0 <= cfg.optim.actor_polyak < 1):
        raise ValueError(f"optim.actor_polyak must be in [0, 1) (0: ship the actor itself; e.g. 0.999), "
                         f"got {cfg.optim.actor_polyak}")
    n_step_algorithms = [n for n, s in ALGORITHM_SPECS.items() if s.n_step]  # VDPO: its reference critic's targets
    if cfg.optim.n_step > 1 and cfg.algorithm not in n_step_algorithms:
        raise ValueError(f"optim.n_step={cfg.optim.n_step} applies to the algorithms of BSACLoss and to VDPO only; allowed "
                         f"algorithms: {n_step_algorithms} (algorithm={cfg.algorithm} takes optim.n_step=1)")
    if not (math.isfinite(cfg.optim.adam_beta1) and 0 <= cfg.optim.adam_beta1 < 1):
        raise ValueError(f"optim.adam_beta1 must be in [0, 1) (Adam's first-moment decay; 0.9 by default, CrossQ 0.5), "
                         f"got {cfg.optim.adam_beta1}")
    for name, off in (("crossq", False), ("actor_every", 1)):
        v = getattr(cfg.optim, name)
        if v != off and cfg.algorithm not in BSAC_LOSS_ALGORITHMS:
            raise ValueError(f"optim.{name}={v} applies to the algorithms of BSACLoss only; allowed algorithms: "
                             f"{list(BSAC_LOSS_ALGORITHMS)} (algorithm={cfg.algorithm} takes optim.{name}={off})")
    if cfg.network.get("init", "default") not in NETWORK_INITS:
        _bad("network.init", cfg.network.init, str(list(NETWORK_INITS)))
    if cfg.optim.crossq and cfg.network.layer_norm:
        raise ValueError("optim.crossq=true normalises the critics over the batch; network.layer_norm=true is the "
                         "alternative: set one of them")
    check_env_section(cfg)
    if cfg.env.obstacle_layout not in OBSTACLE_LAYOUTS:
        _bad("env.obstacle_layout", cfg.env.obstacle_layout, str(list(OBSTACLE_LAYOUTS)))
    if not (math.isfinite(cfg.env.c_obs) and cfg.env.c_obs <= 0):
        raise ValueError(f"env.c_obs is a penalty and must be a finite number <= 0, got {cfg.env.c_obs}")
    if not math.isfinite(cfg.env.w_time):
        raise ValueError(f"env.w_time must be a finite number (a reward per step; 0: the paper's reward), got {cfg.env.w_time}")
    # The first update happens when a batch completes init_random_frames and the buffer
    # holds a training batch; a budget that never gets there trains nothing.
    fpb = cfg.collector.frames_per_batch
    collected = -(-cfg.collector.total_frames // fpb) * fpb
    start_key = "collector.init_random_frames" if ua is None else "optim.update_after"
    first = max(update_after(cfg), cfg.optim.batch_size)
    if collected < first:
        fix = [f"{k}={max(1, collected // 4)}" for k, v in ((start_key, update_after(cfg)),
                                                          ("optim.batch_size", cfg.optim.batch_size)) if v > collected]
        raise ValueError(f"collector.total_frames={cfg.collector.total_frames} performs no gradient update: updates "
                         f"start once {start_key} ({update_after(cfg)}) and optim.batch_size "
                         f"({cfg.optim.batch_size}) frames are collected. Set {' '.join(fix)}, or raise "
                         f"collector.total_frames to at least {first}, or use +preset=smoke (a run of under a minute)")
    if cfg.run.init_policy and not Path(cfg.run.init_policy).is_file():
        raise ValueError(f"run.init_policy={cfg.run.init_policy!r} is not a file (a policy.pt to start the actor from)")
    if cfg.env.terminate_on_collision and not cfg.env.obstacles:
        raise ValueError("env.terminate_on_collision=true needs the obstacle task (env.obstacles=true)")
    link = delay_config(cfg)  # validates the link
    from torchrl_teleop.trainers.memory import check_memory, link_bytes

    # Before anything is written: the delay stack's buffers grow with the square of the delay
    # (a history of K commands in each of the link's slots); the widths are at least one value.
    check_memory(f"delay.total={link.delay} (delay.obs={link.obs_delay}, jitters {link.obs_jitter}/{link.action_jitter})",
                 2 * link_bytes(link, obs_dim=1, act_dim=1, batch=cfg.env.num_envs))
    return cfg


#: The seed fields of the config: every one must be an integer in [0, MAX_SEED].
SEED_KEYS = ("seed", "eval.final_seed")
#: The largest seed (NumPy's seeds are 32-bit).
MAX_SEED = 2**32 - 1


def check_seeds(cfg: DictConfig) -> None:
    """Every seed field (:data:`SEED_KEYS`) is an integer in ``[0, MAX_SEED]``: a ValueError
    naming the key otherwise, before anything runs (a bad held-out seed would otherwise fail
    only at the final evaluation, after the whole training).

    Example:
        >>> from omegaconf import OmegaConf
        >>> check_seeds(OmegaConf.create({"seed": 0, "eval": {"final_seed": -5}}))
        Traceback (most recent call last):
        ...
        ValueError: eval.final_seed=-5 must be an integer in [0, 4294967295]
    """
    for key in SEED_KEYS:
        v = OmegaConf.select(cfg, key)
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= MAX_SEED:
            raise ValueError(f"{key}={v!r} must be an integer in [0, {MAX_SEED}]")


#: EnvSection's FreeFloating fields that a Gymnasium or dm_control env refuses when set.
FREEFLOATING_ONLY = ("obstacles", "terminate_on_collision", "randomize_faults", "randomize_friction", "max_episode_steps",
                     "w_time")


def check_env_section(cfg: DictConfig) -> None:
    """``env.name``, ``env.id`` and ``env.kwargs`` (see :func:`torchrl_teleop.env_factory.check_env`);
    FreeFloating takes no id or kwargs, and a Gymnasium or dm_control task none of
    FreeFloating's own options (obstacles, ...)."""
    from torchrl_teleop.env_factory import check_env

    env = cfg.env
    check_env(env.name, env.id or None)
    if env.name == "freefloating":
        horizon = env.get("max_episode_steps")
        if horizon is not None and (isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1):
            raise ValueError(f"env.max_episode_steps must be null (the paper's 250) or an integer >= 1 (env steps), "
                             f"got {horizon!r}")
        if env.kwargs:
            raise ValueError(f"env.kwargs={dict(env.kwargs)} are a Gymnasium or dm_control env's arguments; FreeFloating's "
                             "options are the other env.* keys (env.obstacles, env.c_obs, ...)")
        return
    bad = [f"env.{k}" for k in FREEFLOATING_ONLY if env.get(k)]
    if bad:
        raise ValueError(f"{bad} are FreeFloating's options; env.name={env.name} takes none (its own arguments go "
                         "in env.kwargs, e.g. env.kwargs.max_episode_steps for a Gymnasium id)")


def env_dir(cfg: DictConfig) -> str:
    """The folder level of a run's env: ``""`` for FreeFloating (the folders as they
    always were), the Gymnasium id (``HalfCheetah-v5``) or the dm_control task
    (``cartpole-swingup``) otherwise."""
    if cfg.env.get("name", "freefloating") == "freefloating":
        return ""
    return str(cfg.env.id).replace("/", "-").replace(":", "-")


def delay_config(cfg: DictConfig):
    """The :class:`~torchrl_teleop.env_factory.DelayConfig` of ``cfg.delay``."""
    from torchrl_teleop.env_factory import DelayConfig

    from torchrl_teleop.env_factory import delay_fields

    return DelayConfig(**{name: cfg.delay[RECIPE_DELAY_NAMES.get(name, name)] for name, _, _ in delay_fields()})


def scenario_name(cfg: DictConfig) -> str:
    """``c-d`` / ``r-d`` for the paper's scenarios, ``none`` for delay-free SAC, else a
    name that spells the link out (``d6-o2-jo1-ja0``): :func:`torchrl_teleop.scenarios.link_name`
    of ``cfg.delay``."""
    if cfg.algorithm == "sac":
        return "none"
    d = cfg.delay
    return link_name(d.total, d.obs, d.obs_jitter, d.action_jitter, d.initial, history=d.history,
                     age_scale=d.age_scale)


def fault_label(randomize_faults: bool, randomize_friction: bool = False) -> str:
    """The run-folder suffix of a domain-randomised training (a run of its own):
    ``""``, ``"-dr"`` (``env.randomize_faults``) or ``"-drf"`` (with ``env.randomize_friction``).

    Examples:
        >>> fault_label(True), fault_label(True, True), fault_label(False)
        ('-dr', '-drf', '')
    """
    if randomize_friction and not randomize_faults:
        raise ValueError("env.randomize_friction=true needs env.randomize_faults=true (friction is drawn by the "
                         "same FaultRandomization); set both, or neither")
    return ("-drf" if randomize_friction else "-dr") if randomize_faults else ""


def run_dir(cfg: DictConfig) -> Path:
    """The run folder: ``run.resume``, else ``run.out_dir``, else the grid layout
    ``<run.root>/<scenario>/<algorithm>-s<seed>`` when ``run.root`` is set, else
    ``runs/<algorithm>-<scenario>-s<seed>`` (``<algorithm>-dr`` with ``env.randomize_faults``).
    A Gymnasium or dm_control env adds its level (:func:`env_dir`) under the root:
    ``<run.root>/HalfCheetah-v5/<scenario>/...``, ``runs/HalfCheetah-v5/...``."""
    if cfg.run.resume:
        return Path(cfg.run.resume)
    if cfg.run.out_dir:
        return Path(cfg.run.out_dir)
    label = cfg.algorithm + fault_label(cfg.env.randomize_faults, cfg.env.get("randomize_friction", False))
    if cfg.run.root:
        return Path(cfg.run.root) / env_dir(cfg) / scenario_name(cfg) / f"{label}-s{cfg.seed}"
    name = scenario_name(cfg)
    return Path("runs") / env_dir(cfg) / (f"{label}-s{cfg.seed}" if name == "none" else f"{label}-{name}-s{cfg.seed}")


def to_yaml(cfg: DictConfig) -> str:
    """The fully resolved config as YAML (what a run folder keeps in ``config.yaml``)."""
    return OmegaConf.to_yaml(cfg, resolve=True)


#: The largest ``config.yaml`` a run folder may hold (the recipe writes about 1 kB).
MAX_CONFIG_BYTES = 1 << 20
#: The largest delay, jitter or history (control steps) a stored config may declare
#: (the link's queues grow with them; the paper's links are at most 64 steps).
MAX_STORED_LINK_STEPS = 10_000


def _refuse_yaml_aliases(text: str, path: Path) -> None:
    """YAML anchors and aliases are refused: expanding nested aliases can make a file of a
    few hundred bytes into billions of nodes. The scan reads the token stream only (no
    expansion), in time linear in the file."""
    import yaml

    try:
        for tok in yaml.scan(text, Loader=yaml.SafeLoader):
            if isinstance(tok, (yaml.AliasToken, yaml.AnchorToken)):
                raise ValueError(f"{path} uses YAML anchors or aliases (&/*), which a run config never needs and which "
                                 "are refused (their expansion is unbounded); write the values out")
    except yaml.YAMLError as e:
        raise ValueError(f"{path} is not a readable run config: {e}") from None


def load_run_config(path: str | Path) -> DictConfig:
    """A run folder's stored ``config.yaml``, merged onto the schema (so that a config
    written by an older version gets the new fields' defaults).

    The file is bounded before it is parsed: at most :data:`MAX_CONFIG_BYTES`, no YAML
    anchors or aliases, and link sizes (delay, jitter, history) at most
    :data:`MAX_STORED_LINK_STEPS`; anything else is one ValueError naming the file."""
    path = Path(path)
    if path.is_dir():
        path = path / "config.yaml"
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_CONFIG_BYTES + 1)
    except FileNotFoundError:
        raise
    except OSError as e:
        raise ValueError(f"{path} is not a readable run config: {e}") from None
    if len(raw) > MAX_CONFIG_BYTES:
        raise ValueError(f"{path} is larger than {MAX_CONFIG_BYTES} bytes; a run config is about 1 kB")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ValueError(f"{path} is not a readable run config (not UTF-8: {e})") from None
    _refuse_yaml_aliases(text, path)
    try:
        stored = OmegaConf.create(text) if text.strip() else None
    except Exception as e:  # yaml errors carry no file name
        raise ValueError(f"{path} is not a readable run config: {e}") from None
    if not isinstance(stored, DictConfig) or "algorithm" not in stored:
        raise ValueError(f"{path} is not a run config (no 'algorithm' key)")
    schema = OmegaConf.structured(TrainConfig)
    schema.delay = OmegaConf.structured(DelaySection)
    try:
        merged = OmegaConf.merge(schema, stored)
    except Exception as e:
        raise ValueError(f"{path} does not match the recipe's config schema: {e}") from None
    for k in ("total", "obs", "obs_jitter", "action_jitter", "history"):
        v = merged.delay[k]
        if v is not None and not 0 <= v <= MAX_STORED_LINK_STEPS:
            raise ValueError(f"{path}: delay.{k}={v} is outside [0, {MAX_STORED_LINK_STEPS}] (control steps)")
    return merged


#: Keys a resumed run may change: the budget, where and how it logs, evaluation sizes.
RESUMABLE_CHANGES = ("collector.total_frames", "run.", "logger.", "eval.every", "eval.episodes", "eval.final_episodes")


def flat_config(cfg: DictConfig | dict, prefix: str = "") -> dict:
    """A config's resolved values by dotted key (``{"optim.lr": 0.0003, ...}``)."""
    c = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else cfg
    out = {}
    for k, v in c.items():
        if isinstance(v, dict):
            out.update(flat_config(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def config_differences(a: DictConfig, b: DictConfig) -> list[str]:
    """The dotted keys whose resolved values differ between two run configs."""
    fa, fb = flat_config(a), flat_config(b)
    return sorted(k for k in set(fa) | set(fb) if fa.get(k) != fb.get(k))


def learning_differences(a: DictConfig, b: DictConfig) -> list[str]:
    """The differences between two configs that change what is learned (everything but
    :data:`RESUMABLE_CHANGES`)."""
    return [k for k in config_differences(a, b) if not any(k == p or (p.endswith(".") and k.startswith(p))
                                                            for p in RESUMABLE_CHANGES)]


# ---------------------------------------------------------------- grid configs
#: The grid configs (``+grid=<name>``): the sweeps of the committed grids.
GRID_DIR = RECIPE_DIR / "grid"


def grid_config(grid: str = "fig5") -> dict:
    """The cells of a grid config (``recipes/grid/<grid>.yaml``, or a path to one): seeds,
    scenarios, algorithms (``sac`` apart: delay-free, one cell per seed), the budget, the
    root of its cells and the launcher's trainings side by side. A name with no config is a
    ValueError naming the allowed values.

    Example:
        >>> g = grid_config("fig5")
        >>> g["scenarios"][:3], g["algorithms"], g["sac"], g["total_frames"], g["root"]
        (['c-2', 'c-4', 'c-6'], ['bsac', 'sacas', 'mapping'], True, 70000, 'results/grid')
    """
    path = Path(grid) if str(grid).endswith((".yaml", ".yml")) else GRID_DIR / f"{grid}.yaml"
    if not path.is_file():
        names = sorted(p.stem for p in GRID_DIR.glob("*.yaml"))
        raise ValueError(f"{grid}: no grid config at {path}; allowed values: {names} or a path to a .yaml")
    cfg = OmegaConf.load(path)
    params = OmegaConf.select(cfg, "hydra.sweeper.params") or {}

    def listed(key, default):
        v = params.get(key)
        return default if v is None else [x.strip() for x in str(v).split(",") if x.strip()]

    algorithms = listed("algorithm", ["bsac"])
    # a domain-randomised grid's run folders are <algorithm>-dr[f]-s<seed> (run_dir)
    suffix = fault_label(bool(OmegaConf.select(cfg, "env.randomize_faults")),
                         bool(OmegaConf.select(cfg, "env.randomize_friction")))
    algorithms = [f"{a}{suffix}" for a in algorithms]
    launcher = OmegaConf.load(RECIPE_DIR / "hydra" / "launcher" / "local.yaml")
    total = int(OmegaConf.select(cfg, "collector.total_frames") or 100_000)
    if params.get("delay") is not None:
        scenarios = listed("delay", ["c-6"])
    else:  # one link, set in the grid's delay section (the bpql grid: d9-o5-jo0-ja0)
        d = OmegaConf.select(cfg, "delay") or {}
        scenarios = [link_name(int(d.get("total", 6)), d.get("obs"), int(d.get("obs_jitter", 0)),
                               int(d.get("action_jitter", 0)), d.get("initial", "zeros"))]
    # a swept config group of tasks (+grid/bpql: inverted_pendulum,half_cheetah): each task is a
    # folder level of its own (env_dir), <root>/<env id>/<scenario>/...; the budget is the
    # largest task's
    for key in [k for k in params if str(k).startswith("+grid/")]:
        tasks = [OmegaConf.load(GRID_DIR / str(key)[len("+grid/"):] / f"{t}.yaml") for t in listed(key, [])]
        scenarios = [f"{OmegaConf.select(t, 'env.id')}/{sc}" for t in tasks for sc in scenarios]
        total = max([total, *(int(OmegaConf.select(t, "collector.total_frames") or 0) for t in tasks)])
    return {"name": path.stem, "path": path, "seeds": [int(x) for x in listed("seed", ["0"])],
            "scenarios": scenarios, "algorithms": [a for a in algorithms if a != "sac"],
            "sac": "sac" in algorithms, "total_frames": total,
            "root": str(OmegaConf.select(cfg, "run.root") or "runs"),
            "parallel": int(OmegaConf.select(cfg, "hydra.launcher.n_jobs") or launcher.get("n_jobs", 1))}
