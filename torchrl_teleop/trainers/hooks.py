"""The trainer's schedule as small hook objects, in the shape of torchrl's
``TrainerHookBase``: each has ``register(trainer)`` (it hooks its methods onto the trainer's
stages with :meth:`~torchrl_teleop.trainers.OffPolicyTrainer.register_op`), and
``state_dict()`` / ``load_state_dict()`` for what it must carry through a checkpoint.

Stages, in the order a batch meets them (:data:`~torchrl_teleop.trainers.trainer.STAGES`):

========== =================================================================================
setup      once, after the networks, before the replay buffer and the logs (``ckpt``: the
           checkpoint being resumed, or None)
start      once, after the logs and the collector, before the first batch
pre_step   before every gradient update (its index among all updates)
post_step  after every gradient update
post_steps after a batch's updates and the progress bar
post_eval  after a periodic evaluation (its score)
shutdown   once, after the last batch, before the final evaluation
========== =================================================================================

The default schedule of a config is :func:`default_hooks`: warm-up, Polyak actor, training
log, evaluation, policy export, checkpointing.

Example:
    >>> from torchrl_teleop.trainers import compose_config, validate
    >>> from torchrl_teleop.trainers.hooks import default_hooks
    >>> cfg = validate(compose_config(["optim.actor_polyak=0.999", "optim.actor_warmup=10"]))
    >>> [type(h).__name__ for h in default_hooks(cfg)]
    ['ActorWarmup', 'PolyakActor', 'TrainLog', 'Evaluation', 'PolicyExport', 'Checkpointing']
"""

from __future__ import annotations

import copy
import math
import sys

import torch
from omegaconf import DictConfig
from tqdm import tqdm

from torchrl_teleop.trainers.run_folder import BEST_POLICY_FILE, CHECKPOINT_FILE, POLICY_FILE, snapshot_path

__all__ = ["ActorWarmup", "Checkpointing", "Evaluation", "Hook", "PolicyExport", "PolyakActor", "TrainLog",
           "UpdateSchedule", "default_hooks"]


class Hook:
    """A trainer hook: ``register`` hooks it onto the trainer's stages; a hook with state
    returns it from ``state_dict`` (stored in the checkpoint under its own keys)."""

    def register(self, trainer) -> None:
        raise NotImplementedError(f"{type(self).__name__}.register(trainer) must hook its methods onto trainer stages")

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state: dict) -> None:
        pass


class UpdateSchedule:
    """When to update and how often: no update before ``update_after`` frames and a buffer
    of ``batch_size`` rows (``optim.update_after``, else ``collector.init_random_frames``),
    then ``max(1, round(utd * n))`` updates per batch of ``n`` frames.

    Example:
        >>> s = UpdateSchedule(update_after=1000, batch_size=256, utd=0.5)
        >>> s.num_updates(frames=900, buffer_rows=900, batch_frames=100), s.num_updates(1000, 1000, 100)
        (0, 50)
    """

    def __init__(self, update_after: int, batch_size: int, utd: float):
        self.update_after, self.batch_size, self.utd = update_after, batch_size, utd

    def num_updates(self, frames: int, buffer_rows: int, batch_frames: int) -> int:
        if frames >= self.update_after and buffer_rows >= self.batch_size:
            return max(1, int(round(self.utd * batch_frames)))
        return 0


class ActorWarmup(Hook):
    """``optim.actor_warmup``: the first ``updates`` updates train the critic only (the
    actor's and the temperature's learning rates are 0), so that a policy from
    ``run.init_policy`` meets a critic of its own behaviour before it follows its gradient."""

    def __init__(self, updates: int, actor_lr: float, lr: float):
        self.updates, self.actor_lr, self.lr = updates, actor_lr, lr

    def register(self, trainer) -> None:
        self.optimizer = trainer.updater.optimizer
        trainer.register_op("pre_step", self.pre_step)

    def freeze(self, frozen: bool) -> None:
        for group in self.optimizer.param_groups:
            if group["name"] in ("actor", "alpha"):
                group["lr"] = 0.0 if frozen else (self.actor_lr if group["name"] == "actor" else self.lr)

    def pre_step(self, trainer, update: int) -> None:
        if update in (0, self.updates):
            self.freeze(update < self.updates)


class PolyakActor(Hook):
    """``optim.actor_polyak`` = rho > 0: the policy that is evaluated and shipped is a Polyak
    average of the actor (``avg = rho avg + (1 - rho) actor`` after every update); the actor
    itself collects and learns. Its state is the checkpoint's ``actor_polyak``."""

    KEY = "actor_polyak"

    def __init__(self, rho: float):
        self.rho = rho

    def register(self, trainer) -> None:
        trainer.register_op("setup", self.setup)
        trainer.register_op("post_step", self.post_step)

    def setup(self, trainer, ckpt) -> None:
        self.average = copy.deepcopy(trainer.nets.actor)
        if ckpt is not None:
            if not isinstance(ckpt.get(self.KEY), dict):
                raise ValueError(f"{trainer.out / CHECKPOINT_FILE}: optim.actor_polyak={self.rho} but the checkpoint "
                                 f"holds no averaged actor ({self.KEY}); it was written by a run without it")
            self.average.load_state_dict(ckpt[self.KEY])
        self._online, self._avg = list(trainer.nets.actor.parameters()), list(self.average.parameters())
        trainer.policy = self.average

    def post_step(self, trainer) -> None:
        with torch.no_grad():
            torch._foreach_lerp_(self._avg, self._online, 1.0 - self.rho)

    def state_dict(self) -> dict:
        return {self.KEY: self.average.state_dict()}


class _Every(Hook):
    """A hook due every ``every`` frames (and at the last batch)."""

    def __init__(self, every: int):
        self.every = every

    def _start(self, trainer) -> None:
        self.next = (trainer.frames // self.every + 1) * self.every

    def due(self, trainer) -> bool:
        if trainer.frames >= self.next or trainer.frames >= trainer.total_frames:
            self.next += self.every
            return True
        return False


class TrainLog(_Every):
    """A ``train_metrics.csv`` row (and the logger's ``train/*``) every ``logger.train_every`` frames."""

    def register(self, trainer) -> None:
        trainer.register_op("start", self._start)
        trainer.register_op("post_steps", self.post_steps)

    def post_steps(self, trainer) -> None:
        # (not at the last batch unless due: the training rows keep their own schedule)
        if trainer.frames >= self.next:
            self.next += self.every
            trainer.log_train()


class Evaluation(_Every):
    """A deterministic evaluation of ``episodes`` episodes (seed ``10000 + frames``) every
    ``eval.every`` frames and at the last batch: a ``metrics.csv`` row, a line of output, and
    the ``post_eval`` stage with its score (the success rate, or the return without success)."""

    def __init__(self, every: int, episodes: int):
        super().__init__(every)
        self.episodes = episodes

    def register(self, trainer) -> None:
        trainer.register_op("start", self._start)
        trainer.register_op("post_steps", self.post_steps)

    def post_steps(self, trainer) -> None:
        if not self.due(trainer):
            return
        ev = trainer.evaluate(self.episodes, seed=10_000 + trainer.frames)
        row = trainer.log_eval(ev)
        succ = f"success {ev['success_rate']:.2f}, " if trainer.env_info.has_success else ""
        tqdm.write(f"[{trainer.frames:>7} frames | {trainer.elapsed / 60:5.1f} min] eval {succ}"
                   f"steps {ev['steps_mean']:.1f}, return {ev['return_mean']:.1f}, alpha {row.get('alpha', float('nan')):.3g}",
                   file=sys.stdout)
        trainer.run_ops("post_eval", ev["success_rate"] if trainer.env_info.has_success else ev["return_mean"])


class PolicyExport(Hook):
    """The policy files: ``policy.pt`` (the latest, after every evaluation and at the end),
    ``snapshots/policy_<frames>.pt`` (every evaluated policy, so that any point of the
    learning curve can be re-evaluated) and ``policy_best.pt`` (the best periodic score so
    far, the last of equal ones: SAC-family success rates fluctuate between evaluations)."""

    def register(self, trainer) -> None:
        trainer.register_op("start", self.start)
        trainer.register_op("post_eval", self.post_eval)
        trainer.register_op("shutdown", lambda t: self.export(t))

    def start(self, trainer) -> None:
        # On resume, the best so far comes from the logged evaluations.
        score = trainer.score_column
        self.best = max((float(r[score]) for r in trainer.eval_log.rows if r.get(score)),
                        default=-1.0 if trainer.env_info.has_success else -math.inf)

    def post_eval(self, trainer, score: float) -> None:
        self.export(trainer, snapshot=True, score=score)

    def export(self, trainer, snapshot: bool = False, score: float | None = None) -> None:
        out = trainer.out
        paths = [out / POLICY_FILE] + ([snapshot_path(out, trainer.frames)] if snapshot else [])
        if score is not None and score >= self.best:
            self.best = score
            paths.append(out / BEST_POLICY_FILE)
        for path in paths:
            trainer.save_policy(path)


class Checkpointing(_Every):
    """``checkpoint.pt`` every ``run.checkpoint_every`` frames and at the last batch
    (atomic; :func:`~torchrl_teleop.trainers.checkpoint.save_checkpoint`)."""

    def register(self, trainer) -> None:
        trainer.register_op("start", self._start)
        trainer.register_op("post_steps", self.post_steps)

    def post_steps(self, trainer) -> None:
        if self.due(trainer):
            trainer.checkpoint()


def default_hooks(cfg: DictConfig) -> list[Hook]:
    """The schedule ``cfg`` asks for, in the order the trainer runs them."""
    o = cfg.optim
    hooks = []
    if o.actor_warmup:
        hooks.append(ActorWarmup(o.actor_warmup, actor_lr=o.lr if o.actor_lr is None else o.actor_lr, lr=o.lr))
    if o.actor_polyak > 0:
        hooks.append(PolyakActor(o.actor_polyak))
    hooks += [TrainLog(cfg.logger.train_every), Evaluation(cfg.eval.every, cfg.eval.episodes), PolicyExport(),
              Checkpointing(cfg.run.checkpoint_every)]
    return hooks
