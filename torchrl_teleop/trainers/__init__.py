"""The training loop of the library: config, run folder, checkpoint, logs, builders, hooks
and the off-policy trainer that ``recipes/bsac_freefloating.py`` runs.

========================= ==========================================================================
module                    what it owns
========================= ==========================================================================
``config``                the schema :class:`TrainConfig`, its validation, the ``delay`` scenarios,
                          the run-folder naming, stored configs and what a resume may change
``components``            Hydra configs of the components (env, transforms, networks, loss), in
                          torchrl's groups: registered with the schema by :func:`register_configs`
``run_folder``            the folder's layout (file names), state, lock, clean-up and
                          :func:`prepare` (resume, skip or refuse)
``checkpoint``            the checkpoint's format, writing and checks
``loggers``               the csv logs and torchrl's loggers
``memory``                memory estimates checked before allocating
``builders``              ``make_env``, ``make_networks``, ``make_loss_and_updater``, ``make_replay_buffer``
``hooks``                 the schedule: evaluation, policy export, checkpointing, Polyak actor, warm-up
``trainer``               :class:`OffPolicyTrainer`
========================= ==========================================================================

Example:
    >>> import contextlib, io, tempfile
    >>> from torchrl_teleop.trainers import compose_config, run
    >>> cfg = compose_config(["+preset=smoke", "collector.total_frames=200", "collector.init_random_frames=100",
    ...                       "optim.batch_size=32", "eval.every=200", "eval.episodes=1", "eval.final_episodes=1",
    ...                       "env.max_episode_steps=20", f"run.out_dir={tempfile.mkdtemp()}"])
    >>> with contextlib.redirect_stdout(io.StringIO()):  # the progress bar and the evaluation lines
    ...     final = run(cfg)
    >>> final["frames"]
    200
"""

from __future__ import annotations

from torchrl_teleop.trainers.config import (
    RECIPE_DIR,
    TrainConfig,
    compose_config,
    delay_config,
    load_run_config,
    register_configs,
    run_dir,
    scenario_name,
    validate,
)
from torchrl_teleop.trainers.hooks import (
    ActorWarmup,
    Checkpointing,
    Evaluation,
    Hook,
    PolicyExport,
    PolyakActor,
    TrainLog,
    UpdateSchedule,
    default_hooks,
)
from torchrl_teleop.trainers.run_folder import exit_with_launcher, prepare
from torchrl_teleop.trainers.trainer import STAGES, OffPolicyTrainer

__all__ = [
    "RECIPE_DIR", "STAGES", "ActorWarmup", "Checkpointing", "Evaluation", "Hook", "OffPolicyTrainer", "PolicyExport",
    "PolyakActor", "TrainConfig", "TrainLog", "UpdateSchedule", "compose_config", "default_hooks", "delay_config",
    "exit_with_launcher", "load_run_config", "prepare", "register_configs", "run", "run_dir", "scenario_name", "validate",
]


def run(cfg, overrides=()) -> dict | None:
    """Prepares the run folder of ``cfg`` (resume, skip, refuse; ``overrides``: the command
    line, for ``run.resume``) and trains. Returns the final evaluation, or None when there
    was nothing to do."""
    exit_with_launcher()
    prepared = prepare(cfg, overrides)
    if prepared is None:
        return None
    cfg, out, resume, lock = prepared
    try:
        return OffPolicyTrainer(cfg, out, resume).train()
    finally:
        lock.release()
