"""The off-policy trainer: collect, store, update, and the hooks' schedule.

:class:`OffPolicyTrainer` builds a run from a validated config (the builders of
:mod:`~torchrl_teleop.trainers.builders`), resumes it from its checkpoint with the replay
buffer, and trains with torchrl's ``Collector`` and ``ReplayBuffer``; evaluation, policy
export, checkpointing, the Polyak actor and the actor warm-up are hooks
(:mod:`~torchrl_teleop.trainers.hooks`).

Why not torchrl's own ``Trainer`` (torchrl 0.15): this trainer borrows its shape (hook
objects with ``register`` / ``state_dict``, ops registered on named stages with
``register_op``), and torchrl's checkpoint is atomic and loads with ``weights_only`` as this
one does. It is not a subclass because what the runs already committed depend on is not
what torchrl's loop does: (1) the update is :class:`~torchrl_teleop.objectives.BSACUpdater`'s
grouped step (actor, critic and temperature at their own rates, the policy delay, one fused
Adam and Polyak step), where torchrl's optimisation step sums the loss terms into one
optimizer step; (2) the order of one batch (record the episodes, store, update, sync the
policy's weights, log, evaluate, checkpoint) and the random stream it consumes must stay
bitwise those of the recipe's loop (``benchmarks/learning_ab.py``); (3) resume must read the
checkpoints of runs in progress (:data:`~torchrl_teleop.trainers.checkpoint.CHECKPOINT_FORMAT`):
the replay buffer slot for slot with its write cursor, the env seed moved on by the batches
already collected, the csv logs and snapshots cut back to the checkpoint. The loop is
written here, in torchrl's stages, small enough to read in one sitting.

Example:
    >>> import contextlib, io, tempfile
    >>> from torchrl_teleop.trainers import OffPolicyTrainer, compose_config, validate
    >>> cfg = validate(compose_config([
    ...     "+preset=smoke", "collector.total_frames=200", "collector.init_random_frames=100",
    ...     "optim.batch_size=32", "eval.every=200", "eval.episodes=1", "eval.final_episodes=1",
    ...     "env.max_episode_steps=20", f"run.out_dir={tempfile.mkdtemp()}"]))
    >>> with contextlib.redirect_stdout(io.StringIO()):
    ...     trainer = OffPolicyTrainer(cfg, cfg.run.out_dir)
    ...     final = trainer.train()
    >>> final["frames"], final["episodes"], trainer.updates
    (200, 1, 200)
"""

from __future__ import annotations

import logging
import sys
import time
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from torchrl_teleop.files import atomic_write_bytes, atomic_write_json
from torchrl_teleop.trainers import builders
from torchrl_teleop.trainers.checkpoint import apply_checkpoint, load_checkpoint, save_checkpoint
from torchrl_teleop.trainers.config import delay_config, to_yaml, update_after
from torchrl_teleop.trainers.hooks import UpdateSchedule, default_hooks

from torchrl_teleop.trainers.loggers import EVAL_COLUMNS, TRAIN_COLUMNS, CsvLog, close_logger, log_scalars, make_logger, replay_logs
from torchrl_teleop.trainers.run_folder import (
    CHECKPOINT_FILE,
    CONFIG_FILE,
    EVAL_FILE,
    METRICS_FILE,
    POLICY_FILE,
    TRAIN_METRICS_FILE,
    clear_logs,
    restore_best,
    snapshots,
)

# torchrl's INFO lines ("Initialized LazyTensorStorage ...", with raw colour codes) are not a training's output
logging.getLogger("torchrl").setLevel(logging.WARNING)

__all__ = ["STAGES", "OffPolicyTrainer"]

#: The stages hooks register on (see :mod:`torchrl_teleop.trainers.hooks`).
STAGES = ("setup", "start", "pre_step", "post_step", "post_steps", "post_eval", "shutdown")
#: On resume the env seed moves on by this many per batch already collected, so that resumed
#: episodes are fresh draws.
RESUME_SEED_STRIDE = 1_000_003


class OffPolicyTrainer:
    """Trains the config's algorithm into the run folder ``out``.

    Args:
        cfg: a validated :class:`~torchrl_teleop.trainers.config.TrainConfig`.
        out: the run folder (prepared by :func:`~torchrl_teleop.trainers.run_folder.prepare`,
            which also decides ``resume``).
        resume: continue from ``out/checkpoint.pt``.
        hooks: the schedule (default: :func:`~torchrl_teleop.trainers.hooks.default_hooks`).
            More hooks can be added with :meth:`register_op` or a hook's ``register``
            before :meth:`train`.
    """

    def __init__(self, cfg: DictConfig, out, resume: bool = False, hooks=None):
        self.cfg, self.out = cfg, Path(out)
        self._ops = {stage: [] for stage in STAGES}
        torch.set_num_threads(cfg.run.threads)
        self.device = builders.pick_device(cfg.run.device)
        ckpt = load_checkpoint(self.out / CHECKPOINT_FILE) if resume else None

        torch.manual_seed(cfg.seed)
        np.random.seed(cfg.seed)
        self.delay = delay_config(cfg)
        fpb = cfg.collector.frames_per_batch
        self.total_frames = cfg.collector.total_frames
        env_seed = cfg.seed + (0 if ckpt is None else RESUME_SEED_STRIDE * (ckpt["frames"] // fpb + 1))
        self.env, self.env_info = builders.make_env(cfg, env_seed)
        self.nets = builders.make_networks(cfg, self.env, self.device)
        self.loss, self.updater = builders.make_loss_and_updater(cfg, self.nets, self.env, self.device)
        if cfg.run.init_policy and ckpt is None:
            builders.init_actor(self.nets.actor, cfg.run.init_policy, cfg.algorithm, self.nets.in_dim, self.nets.hidden)
        #: The policy that is evaluated and shipped (the actor, or a hook's average of it).
        self.policy = self.nets.actor
        self.schedule = UpdateSchedule(update_after(cfg), cfg.optim.batch_size, cfg.optim.utd)
        self.hooks = default_hooks(cfg) if hooks is None else list(hooks)
        for hook in self.hooks:
            hook.register(self)
        self.run_ops("setup", ckpt)

        self.rb, self.store_keys, self.specs = builders.make_replay_buffer(cfg, self.env, self.loss, self.device)
        self.frames, self.updates, self.elapsed = 0, 0, 0.0
        if ckpt is not None:
            # Every part is checked against this run before anything is written.
            apply_checkpoint(ckpt, self.out / CHECKPOINT_FILE, loss=self.loss, optimizer=self.updater.optimizer,
                             rb=self.rb, specs=self.specs, buffer_size=cfg.buffer.size, device=self.device)
            self.frames, self.updates, self.elapsed = ckpt["frames"], ckpt["updates"], float(ckpt["elapsed"])
            self.updater.step_count = self.updates  # the policy delay's phase (optim.actor_every)
            torch.set_rng_state(ckpt["torch_rng"])
            print(f"resumed {self.out} at {self.frames} frames, {self.updates} updates, buffer {len(self.rb)} rows")
        self._open_run_folder(resumed=ckpt is not None)
        self.collector = self._make_collector()
        self.ep_returns, self.ep_success, self.ep_lengths = [], [], []
        self.losses, self.rates = {}, {}
        self.run_ops("start")

    # ------------------------------------------------------------------ hooks
    def register_op(self, stage: str, op) -> None:
        """Calls ``op(trainer, *args)`` at ``stage`` (one of :data:`STAGES`), after the ops
        registered before it."""
        if stage not in self._ops:
            raise ValueError(f"stage={stage!r} is not a trainer stage; allowed values: {list(STAGES)}")
        self._ops[stage].append(op)

    def run_ops(self, stage: str, *args) -> None:
        for op in self._ops[stage]:
            op(self, *args)

    # ------------------------------------------------------------------ set-up
    def _open_run_folder(self, resumed: bool) -> None:
        cfg, out = self.cfg, self.out
        atomic_write_bytes(out / CONFIG_FILE, to_yaml(cfg).encode())
        if resumed:
            (out / EVAL_FILE).unlink(missing_ok=True)  # a finished run given a larger budget is no longer finished
            # Snapshots from beyond the checkpoint belong to the lost stretch.
            for f, p in snapshots(out).items():
                if f > self.frames:
                    p.unlink()
        keep = self.frames if resumed else None
        # A loss of its own logs its other terms too (AD-SAC's auxiliary actor, VDPO's BC and belief).
        extra = [k for k in self.loss.out_keys if k not in TRAIN_COLUMNS] if self.nets.second is not None else []
        eval_columns = EVAL_COLUMNS if cfg.env.obstacles else [c for c in EVAL_COLUMNS if c != "eval_collision"]
        train_columns = TRAIN_COLUMNS
        if not self.env_info.has_success:  # no success columns where the env defines none
            eval_columns = [c for c in eval_columns if not c.endswith("_success")]
            train_columns = [c for c in TRAIN_COLUMNS if not c.endswith("_success")]
        #: What policy_best.pt ranks: the success rate, or the return on an env without success.
        self.score_column = "eval_success" if self.env_info.has_success else "eval_return"
        self.eval_log = CsvLog(out / METRICS_FILE, eval_columns + extra, keep)
        self.train_log = CsvLog(out / TRAIN_METRICS_FILE, train_columns + extra, keep)
        if resumed:
            restore_best(out, self.eval_log.rows, self.score_column)
        # The logger's files are rebuilt from the kept csv rows: cut back like them, never
        # mixed with another run's.
        clear_logs(out)
        self.logger = make_logger(cfg, out)
        replay_logs(self.logger, self.train_log.rows, self.eval_log.rows)

    def _make_collector(self):
        from torchrl.collectors import Collector

        cfg = self.cfg
        remaining = self.total_frames - self.frames
        if remaining <= 0:
            print(f"{self.out} already has {self.frames} >= collector.total_frames={self.total_frames} frames")
            return None
        fpb = cfg.collector.frames_per_batch
        return Collector(
            self.env, self.nets.actor, frames_per_batch=fpb, total_frames=-(-remaining // fpb) * fpb,
            init_random_frames=max(0, cfg.collector.init_random_frames - self.frames), env_device="cpu",
            policy_device=self.device, storing_device=self.device, auto_register_policy_transforms=False,
        )

    # ------------------------------------------------------------------ what hooks call
    def _cpu_policy(self):
        return self.policy.cpu() if self.device.type != "cpu" else self.policy

    def evaluate(self, episodes: int, seed: int) -> dict:
        """A deterministic evaluation of the shipped policy (:func:`torchrl_teleop.evaluation.evaluate`)."""
        from torchrl_teleop.evaluation import evaluate

        info = self.env_info
        self.policy.eval()
        res = evaluate(self._cpu_policy(), self.delay, self.cfg.algorithm, episodes=episodes, seed=seed,
                       env_kwargs=info.kwargs, env_name=info.name, env_id=info.id)
        self.policy.to(self.device).train()
        return res

    def save_policy(self, path) -> None:
        """Writes the shipped policy to ``path`` (:func:`torchrl_teleop.policies.save_policy`)."""
        from torchrl_teleop.policies import save_policy

        save_policy(path, self._cpu_policy(), algorithm=self.cfg.algorithm, delay=self.delay, hidden=self.nets.hidden,
                    in_dim=self.nets.in_dim, extra={"frames": self.frames, "seed": self.cfg.seed,
                                                    "env_kwargs": self.env_info.kwargs},
                    env=self.env_info.as_dict())
        self.policy.to(self.device)

    def checkpoint(self) -> None:
        """Writes ``checkpoint.pt`` with every hook's state."""
        self.elapsed = time.time() - self._t_start
        extra = {}
        for hook in self.hooks:
            extra.update(hook.state_dict())
        save_checkpoint(self.out / CHECKPOINT_FILE, loss=self.loss, optimizer=self.updater.optimizer, rb=self.rb,
                        frames=self.frames, updates=self.updates, elapsed=self.elapsed, extra=extra)

    def recent(self) -> dict:
        """The mean return, success and length of the last 20 finished training episodes."""
        def mean(x):
            return float(np.mean(x[-20:])) if x else float("nan")

        return {"train_return": mean(self.ep_returns), "train_success": mean(self.ep_success),
                "train_length": mean(self.ep_lengths)}

    def _row(self) -> dict:
        return {"frames": self.frames, "updates": self.updates, "wall_s": time.time() - self._t_start,
                "fps": self.rates.get("fps", float("nan")), "ups": self.rates.get("ups", float("nan")), **self.recent()}

    def log_train(self) -> None:
        """A ``train_metrics.csv`` row (and the logger's ``train/*``)."""
        row = {**self._row(), "episodes": len(self.ep_returns), **self.losses}
        log_scalars(self.logger, "train", self.train_log.log(row), self.frames)

    def log_eval(self, ev: dict) -> dict:
        """A ``metrics.csv`` row of the evaluation ``ev`` (and the logger's ``eval/*``)."""
        self.elapsed = time.time() - self._t_start
        row = {**self._row(), "wall_s": self.elapsed, "eval_success": ev["success_rate"], "eval_steps": ev["steps_mean"],
               "eval_return": ev["return_mean"]}
        if self.cfg.env.obstacles:
            row["eval_collision"] = ev["collision_rate"]  # episodes with any contact
        row.update(self.losses)
        written = self.eval_log.log(row)
        log_scalars(self.logger, "eval", {k: v for k, v in written.items() if k.startswith("eval_")}, self.frames)
        return row

    # ------------------------------------------------------------------ the loop
    def _record_episodes(self, batch) -> None:
        # Finished episodes of the batch, env by env (RewardSum carries returns across batches).
        num_envs = self.cfg.env.num_envs
        nxt = batch["next"]
        dn = nxt["done"].reshape(num_envs, -1).cpu()
        self.ep_returns.extend(nxt["episode_reward"].reshape(num_envs, -1).cpu()[dn].tolist())
        if self.env_info.has_success:
            self.ep_success.extend(nxt["success"].reshape(num_envs, -1).cpu()[dn].tolist())
        self.ep_lengths.extend(nxt["step_count"].reshape(num_envs, -1).cpu()[dn].tolist())

    def _store(self, batch) -> None:
        n_step = self.cfg.optim.n_step
        if n_step > 1:  # the discount is n_step_rows' to write
            self.rb.extend(self.loss.n_step_rows(batch.select(*self.store_keys, strict=False), n_step).reshape(-1))
        else:
            self.rb.extend(batch.reshape(-1).select(*self.store_keys))

    def _optimize(self, n: int) -> int:
        n_up = self.schedule.num_updates(self.frames, len(self.rb), n)
        metrics = None
        for i in range(n_up):
            self.run_ops("pre_step", self.updates + i)
            metrics = self.updater.update(self.rb.sample())
            self.run_ops("post_step")
        if metrics is not None:
            self.last_metrics = metrics
        self.updates += n_up
        return n_up

    def train(self) -> dict:
        """Trains to ``collector.total_frames``, then writes the latest policy and the final
        evaluation (``eval.json``: ``eval.final_episodes`` episodes of the held-out seed
        ``eval.final_seed``). Returns the final evaluation."""
        cfg = self.cfg
        self.last_metrics = {}
        self._t_start = time.time() - self.elapsed
        tty = sys.stdout.isatty()
        bar = tqdm(total=self.total_frames, initial=self.frames, unit="frame", dynamic_ncols=tty,
                   ncols=None if tty else 140, desc=f"{cfg.algorithm} {self.delay.describe()}", file=sys.stdout,
                   mininterval=2.0 if tty else 60.0)
        win_t, win_frames, win_updates = time.time(), 0, 0
        for batch in self.collector or ():
            n = batch.numel()
            self.frames += n
            win_frames += n
            self._record_episodes(batch)
            self._store(batch)
            win_updates += self._optimize(n)
            self.collector.update_policy_weights_()
            bar.update(n)
            now = time.time()
            if now - win_t > 5.0 or self.frames >= self.total_frames:
                self.rates = {"fps": win_frames / (now - win_t), "ups": win_updates / (now - win_t)}
                win_t, win_frames, win_updates = now, 0, 0
                rc = self.recent()
                succ = {"succ": f"{rc['train_success']:.2f}"} if self.env_info.has_success else {}
                bar.set_postfix(fps=f"{self.rates['fps']:.0f}", ups=f"{self.rates['ups']:.0f}",
                                ret=f"{rc['train_return']:.1f}", **succ, refresh=tty)
            self.losses = {k: float(v) for k, v in self.last_metrics.items()}
            self.run_ops("post_steps")
            if self.frames >= self.total_frames:
                break
        bar.close()
        if self.collector is not None:
            self.collector.shutdown()
        return self._finish()

    def _finish(self) -> dict:
        cfg, info = self.cfg, self.env_info
        self.elapsed = time.time() - self._t_start
        self.run_ops("shutdown")
        final = self.evaluate(cfg.eval.final_episodes, seed=cfg.eval.final_seed)
        final.update(frames=self.frames, updates=self.updates, wall_s=self.elapsed,
                     config=OmegaConf.to_container(cfg, resolve=True))
        atomic_write_json(final, self.out / EVAL_FILE)
        print(f"final: {self.frames} frames, {self.updates} updates, {self.elapsed / 60:.1f} min; deterministic eval over "
              f"{final['episodes']} episodes (seed {cfg.eval.final_seed}): "
              + (f"success {final['success_rate']:.2f}, " if info.has_success else f"return {final['return_mean']:.1f}, ")
              + f"steps {final['steps_mean']:.1f} +/- {final['steps_std']:.1f}")
        print(f"policy: {self.out / POLICY_FILE}")
        log_scalars(self.logger, "final", {k: final[k] for k in ("success_rate", "steps_mean", "return_mean")}, self.frames)
        close_logger(self.logger)
        self.env.close(raise_if_closed=False)  # a batched env (SerialEnv) closes with its collector
        return final

