"""Train BSAC (or a baseline) on FreeFloating (or any Gymnasium / dm_control task) under teleoperation delays.

A Hydra app (schema ``recipes/train_config.py: TrainConfig``, defaults in
``recipes/config.yaml`` beside this file). One file, top to bottom: run folder, env,
networks, loss, collector, replay buffer, training loop with periodic deterministic
evaluation, checkpoints, final policy and held-out evaluation.

    python recipes/bsac_freefloating.py                             # BSAC, constant delay 6 (d_o = d_a = 3)
    python recipes/bsac_freefloating.py algorithm=sacas             # or mapping, sac (delay-free), adsac, vdpo
    python recipes/bsac_freefloating.py delay=r-6 seed=1            # random delay: d_a = 3, d_o = 3 + U{0..3}
    python recipes/bsac_freefloating.py delay.total=8 delay.obs_jitter=2 collector.total_frames=200000
    python recipes/bsac_freefloating.py env.obstacles=true env.c_obs=-10   # the obstacle task
    python recipes/bsac_freefloating.py env.name=gym env.id=HalfCheetah-v5 delay.total=9 delay.obs=5   # any Gymnasium id
    python recipes/bsac_freefloating.py env.name=dm_control env.id=cartpole/swingup   # any dm_control suite task
    python recipes/bsac_freefloating.py run.resume=runs/bsac-c-6-s0       # continue a stopped run
    python recipes/bsac_freefloating.py -m +grid=fig5                     # the paper's Fig. 5 grid (resumable)
    python recipes/evaluate.py runs/bsac-c-6-s0/policy.pt --episodes 100 --seed 7 --json out.json

A run writes into its folder (``run.out_dir``, default ``runs/<algorithm>-<scenario>-s<seed>``):
``config.yaml`` (the full resolved config), ``metrics.csv`` (a row per evaluation),
``train_metrics.csv`` (a row every ``logger.train_every`` frames), ``checkpoint.pt``
(atomic, every ``run.checkpoint_every`` frames), ``policy.pt`` (the latest policy, small),
``policy_best.pt`` (the best periodic evaluation so far), ``snapshots/policy_<frames>.pt``
(the policy at every evaluation), ``eval.json`` (the final evaluation on
``eval.final_episodes`` episodes of the held-out seed ``eval.final_seed``) and, for
``logger.backend`` tensorboard, wandb or mlflow, ``logs/`` (rebuilt from the csv files at
every start and resume; the csv backend is ``metrics.csv`` and ``train_metrics.csv``).

A folder that already holds a run is never overwritten silently: ``run.if_exists=error``
(the default) refuses, ``resume`` skips a finished run and continues a partial one,
``overwrite`` starts again.
"""

from __future__ import annotations

import copy
import math
import os
import sys
import time
from pathlib import Path

import hydra
import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from torchrl_teleop.algorithms import RESIDUAL_ALGORITHMS
from torchrl_teleop.experiment import POLICY_KEY, atomic_torch_save, atomic_write_bytes, atomic_write_json, evaluate, make_env, save_policy

# the recipes' own modules (run_folder, train_config, utils) sit beside this file
sys.path.insert(0, str(Path(__file__).resolve().parent))
from run_folder import (
    clear_logs,
    snapshots,
)
from train_config import (
    delay_config,
    register_configs,
    to_yaml,
    update_after,
)

from utils import (  # the run folder, logs, checkpoints: recipes/utils.py
    prepare,
    LAUNCHER_ENV,
    exit_with_launcher,
    CsvLog,
    load_checkpoint,
    row_specs,
    check_memory,
    network_bytes,
    apply_checkpoint,
    restore_best,
    init_actor,
    make_logger,
    replay_logs,
    log_scalars,
    close_logger,
    pick_device,
)

register_configs()

#: The algorithms with a loss of their own (the class in torchrl_teleop.objectives); the
#: others are BSACLoss with bsac_keys(algorithm).
OWN_LOSSES = {"adsac": "ADSACLoss", "vdpo": "VDPOLoss"}
EVAL_COLUMNS = ["frames", "updates", "wall_s", "fps", "ups", "train_return", "train_success", "eval_success",
                "eval_steps", "eval_return", "eval_collision", "loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy"]
TRAIN_COLUMNS = ["frames", "updates", "wall_s", "fps", "ups", "train_return", "train_success", "train_length", "episodes",
                 "loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy"]


def train(cfg: DictConfig, out: Path, resume: bool) -> dict:
    from torchrl.collectors import Collector
    from torchrl.data import LazyTensorStorage, ReplayBuffer
    from torchrl.envs import RewardSum, StepCounter

    from torchrl_teleop.envs import FaultRandomization
    from torchrl_teleop.modules import make_actor, make_critic, orthogonal_init_
    from torchrl_teleop.objectives import BSACLoss, BSACUpdater, bsac_keys

    torch.set_num_threads(cfg.run.threads)
    device = pick_device(cfg.run.device)
    ckpt_path = out / "checkpoint.pt"
    ckpt = load_checkpoint(ckpt_path) if resume else None

    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    delay = delay_config(cfg)
    algorithm, num_envs, fpb = cfg.algorithm, cfg.env.num_envs, cfg.collector.frames_per_batch
    total_frames = cfg.collector.total_frames
    # On resume the env seed moves on, so resumed episodes are fresh draws.
    env_seed = cfg.seed + (0 if ckpt is None else 1_000_003 * (ckpt["frames"] // fpb + 1))
    env_kwargs = {"obstacles": cfg.env.obstacle_layout, "C_obs": float(cfg.env.c_obs)} if cfg.env.obstacles else {}
    if cfg.env.obstacles and cfg.env.terminate_on_collision:
        env_kwargs["terminate_on_collision"] = True
    if cfg.env.get("max_episode_steps") is not None:  # (a config stored before the option has no key)
        env_kwargs["max_episode_steps"] = int(cfg.env.max_episode_steps)
    if cfg.env.w_time:  # 0, the paper's reward, adds no argument (the policy's env_kwargs stay as before)
        env_kwargs["w_time"] = float(cfg.env.w_time)
    # env.name=gym | dm_control: the Gymnasium id / dm_control task env.id, env.kwargs its
    # arguments (gym.make's, the task's), through the same delay stack and loss.
    env_name, env_id = cfg.env.name, (cfg.env.id or None)
    if env_name != "freefloating":
        env_kwargs = OmegaConf.to_container(cfg.env.kwargs, resolve=True)
    env_info = {"name": env_name, "id": env_id, "kwargs": env_kwargs}
    # Episode returns and lengths come from torchrl's RewardSum and StepCounter (on the
    # agent's side of the link, where the reward arrives).
    # env.randomize_faults: the training robots (not the evaluations) draw weak actuators and
    # periodic joint failures at every reset, from a generator that moves on with env_seed.
    # env.randomize_friction adds unmodelled joint friction to those draws (half the robots).
    friction = {"friction_prob": 0.5} if cfg.env.get("randomize_friction", False) else {}
    robot_faults = (FaultRandomization(seed=env_seed, **friction),) if cfg.env.randomize_faults else ()
    env = make_env(algorithm, delay, num_envs=num_envs, seed=env_seed, env_kwargs=env_kwargs,
                   transforms_before=robot_faults, transforms_after=(RewardSum(), StepCounter()),
                   env_name=env_name, env_id=env_id)
    # Success is FreeFloating's (capture); a Gymnasium or dm_control task is scored by its return.
    has_success = "success" in env.observation_spec.keys() or "success" in env.full_done_spec.keys()

    # ---------------------------------------------------------------- networks and loss
    pkey = POLICY_KEY[algorithm]
    n_step = cfg.optim.n_step
    own_loss = OWN_LOSSES.get(algorithm)  # AD-SAC, VDPO: a second actor on the belief; else BSACLoss by keys
    keys = None if own_loss else bsac_keys(algorithm)
    obs_spec = env.observation_spec
    in_dim = obs_spec[pkey].shape[-1]
    if own_loss:
        critic_key = "belief"
    else:
        critic_key = keys["belief"][-1] if isinstance(keys["belief"], tuple) else keys["belief"]
        critic_key = "augmented" if critic_key == "decision_augmented" else critic_key
    critic_dim = obs_spec[critic_key].shape[-1]
    hidden = (cfg.network.hidden, cfg.network.hidden)
    act_spec = env.action_spec_unbatched
    check_memory(f"network.hidden={cfg.network.hidden}",
                 network_bytes(cfg.network.hidden, in_dim, critic_dim, act_spec.shape[-1]))
    # rbsac: a residual policy over the predictive controller's command (the forecast's last values).
    actor = make_actor(pkey, in_dim, act_spec, hidden=hidden, residual=algorithm in RESIDUAL_ALGORITHMS).to(device)
    # optim.crossq: CrossQ's batch-normalised critics, trained without a target network.
    crossq = bool(cfg.optim.get("crossq", False))
    critic = make_critic(critic_dim, act_spec.shape[-1], hidden=hidden, layer_norm=cfg.network.layer_norm,
                         batch_norm=crossq).to(device)
    actor_lr = cfg.optim.lr if cfg.optim.actor_lr is None else cfg.optim.actor_lr
    target_entropy = "auto" if cfg.optim.target_entropy is None else float(cfg.optim.target_entropy)
    # network.init=orthogonal: every layer orthogonal (gain 1), zero biases, before the loss copies its
    # targets; the default leaves PyTorch's initialisation (and the random stream) untouched.
    init_ = orthogonal_init_ if cfg.network.get("init", "default") == "orthogonal" else (lambda m: m)
    init_(actor)
    init_(critic)
    if own_loss:
        from torchrl_teleop import objectives

        second = init_(make_actor("belief", critic_dim, act_spec, hidden=hidden).to(device))
        loss = getattr(objectives, own_loss)(actor, second, critic, action_spec=act_spec, gamma=cfg.optim.gamma,
                                             alpha_init=cfg.optim.alpha_init, target_entropy=target_entropy).to(device)
        if n_step > 1:  # VDPO (validate refuses AD-SAC): n-step targets for the reference critic
            loss.set_keys(discount="discount")
        updater = objectives.LossUpdater(loss, lr=cfg.optim.lr, actor_lr=actor_lr, tau=cfg.optim.tau)
    else:
        loss = BSACLoss(actor, critic, action_spec=act_spec, gamma=cfg.optim.gamma, alpha_init=cfg.optim.alpha_init,
                        target_entropy=target_entropy, crossq=crossq)
        # optim.n_step > 1: rows are stored with n-step targets (the reward summed over up to
        # n steps of the episode, the next inputs from the m-th step, gamma ** m per row).
        loss.set_keys(**{**keys, **({"discount": "discount"} if n_step > 1 else {})})
        loss = loss.to(device)
        updater = BSACUpdater(loss, lr=cfg.optim.lr, actor_lr=actor_lr, tau=cfg.optim.tau,
                              actor_every=cfg.optim.get("actor_every", 1), betas=(cfg.optim.get("adam_beta1", 0.9), 0.999))
    # optim.actor_warmup: the first updates train the critic only (the actor's and alpha's
    # learning rate is 0), so that a policy from run.init_policy meets a critic of its own
    # behaviour before it follows its gradient.
    warmup = cfg.optim.actor_warmup

    def freeze_actor(frozen: bool):
        for group in updater.optimizer.param_groups:
            if group["name"] in ("actor", "alpha"):
                group["lr"] = 0.0 if frozen else (actor_lr if group["name"] == "actor" else cfg.optim.lr)
    store_keys = list(dict.fromkeys(loss.in_keys))

    if cfg.run.init_policy and ckpt is None:
        init_actor(actor, cfg.run.init_policy, algorithm, in_dim, hidden)
    # optim.actor_polyak: the policy that is evaluated and shipped is a Polyak average of the
    # actor (a slow copy that follows it), the actor itself collects and learns.
    polyak = cfg.optim.actor_polyak
    shipped = actor
    if polyak > 0:
        shipped = copy.deepcopy(actor)
        if ckpt is not None:
            if not isinstance(ckpt.get("actor_polyak"), dict):
                raise ValueError(f"{ckpt_path}: optim.actor_polyak={polyak} but the checkpoint holds no averaged actor "
                                 "(actor_polyak); it was written by a run without it")
            shipped.load_state_dict(ckpt["actor_polyak"])
        online_params, shipped_params = list(actor.parameters()), list(shipped.parameters())
    specs = row_specs(env, store_keys)
    if n_step > 1:  # n_step_rows' discount, one float per row (BSACLoss and VDPO: validate refuses the others)
        specs[("discount",)] = ((1,), torch.float32)
    check_memory(f"buffer.size={cfg.buffer.size}",
                 cfg.buffer.size * sum(math.prod(sh) * dt.itemsize for sh, dt in specs.values()))
    rb = ReplayBuffer(storage=LazyTensorStorage(cfg.buffer.size, device=device), batch_size=cfg.optim.batch_size)
    frames, updates, elapsed = 0, 0, 0.0
    if ckpt is not None:
        # Every part is checked against this run before anything is written.
        apply_checkpoint(ckpt, ckpt_path, loss=loss, optimizer=updater.optimizer, rb=rb, specs=specs,
                         buffer_size=cfg.buffer.size, device=device)
        frames, updates, elapsed = ckpt["frames"], ckpt["updates"], float(ckpt["elapsed"])
        if isinstance(updater, BSACUpdater):
            updater._steps = updates  # the policy delay's phase (optim.actor_every)
        torch.set_rng_state(ckpt["torch_rng"])
        print(f"resumed {out} at {frames} frames, {updates} updates, buffer {len(rb)} rows")
    atomic_write_bytes(out / "config.yaml", to_yaml(cfg).encode())
    if ckpt is not None:
        (out / "eval.json").unlink(missing_ok=True)  # a finished run given a larger budget is no longer finished
        # Snapshots from beyond the checkpoint belong to the lost stretch.
        for f, p in snapshots(out).items():
            if f > frames:
                p.unlink()
    keep = frames if ckpt is not None else None
    # A loss of its own logs its other terms too (AD-SAC's auxiliary actor, VDPO's BC and belief).
    extra = [k for k in loss.out_keys if k not in TRAIN_COLUMNS] if own_loss else []
    eval_columns = EVAL_COLUMNS if cfg.env.obstacles else [c for c in EVAL_COLUMNS if c != "eval_collision"]
    train_columns = TRAIN_COLUMNS
    if not has_success:  # no success columns where the env defines none
        eval_columns = [c for c in eval_columns if not c.endswith("_success")]
        train_columns = [c for c in TRAIN_COLUMNS if not c.endswith("_success")]
    # policy_best.pt: the best success rate, or the best return on an env without success.
    score = "eval_success" if has_success else "eval_return"
    eval_log = CsvLog(out / "metrics.csv", eval_columns + extra, keep)
    train_log = CsvLog(out / "train_metrics.csv", train_columns + extra, keep)
    if ckpt is not None:
        restore_best(out, eval_log.rows, score)
    # The logger's files are rebuilt from the kept csv rows: cut back like them, never
    # mixed with another run's.
    clear_logs(out)
    logger = make_logger(cfg, out)
    replay_logs(logger, train_log.rows, eval_log.rows)

    remaining = total_frames - frames
    if remaining <= 0:
        print(f"{out} already has {frames} >= collector.total_frames={total_frames} frames")
    random_left = max(0, cfg.collector.init_random_frames - frames)
    first_update = update_after(cfg)  # optim.update_after, else collector.init_random_frames
    collector = None
    if remaining > 0:
        collector = Collector(
            env, actor, frames_per_batch=fpb, total_frames=-(-remaining // fpb) * fpb,
            init_random_frames=random_left, env_device="cpu", policy_device=device, storing_device=device,
            auto_register_policy_transforms=False,
        )

    def checkpoint():
        # Only the filled rows, copied: a slice of the storage is a view, and saving a view
        # would write the whole preallocated buffer (buffer.size rows).
        # Stored as a plain dict of tensors, so that the checkpoint loads with weights_only=True.
        # The rows are kept slot for slot with the write cursor (the oldest row once the
        # buffer has wrapped), so that a resume evicts the oldest rows first.
        buf = rb.storage[: len(rb)].cpu().clone().to_dict() if len(rb) else None
        atomic_torch_save({"format": "torchrl-teleop-checkpoint/2", "loss": loss.state_dict(),
                           "optimizer": updater.optimizer.state_dict(), "frames": frames, "updates": updates,
                           "elapsed": elapsed, "buffer": buf, "buffer_cursor": int(rb.writer.state_dict()["_cursor"]),
                           "torch_rng": torch.get_rng_state(),
                           **({"actor_polyak": shipped.state_dict()} if polyak > 0 else {})}, ckpt_path)

    # On resume, the best so far comes from the logged evaluations.
    best = {"success": max((float(r[score]) for r in eval_log.rows if r.get(score)),
                           default=-1.0 if has_success else -math.inf)}
    policy_extra = {"seed": cfg.seed, "env_kwargs": env_kwargs}

    def export_policy(snapshot=False, eval_success=None):  # eval_success: the score (the return without success)
        # policy.pt is always the latest; snapshots/policy_<frames>.pt keep every evaluated
        # policy (a few hundred kB each) so that any point of the learning curve can be
        # re-evaluated; policy_best.pt is the one with the best periodic evaluation so far
        # (SAC-family success rates fluctuate between evaluations).
        paths = [out / "policy.pt"] + ([out / "snapshots" / f"policy_{frames:08d}.pt"] if snapshot else [])
        if eval_success is not None and eval_success >= best["success"]:
            best["success"] = eval_success
            paths.append(out / "policy_best.pt")
        for path in paths:
            save_policy(path, shipped.cpu() if device.type != "cpu" else shipped, algorithm=algorithm,
                        delay=delay, hidden=hidden, in_dim=in_dim, extra={"frames": frames, **policy_extra},
                        env=env_info)
        shipped.to(device)

    def run_eval(episodes, seed):
        shipped.eval()
        res = evaluate(shipped.cpu() if device.type != "cpu" else shipped, delay, algorithm, episodes=episodes, seed=seed,
                       env_kwargs=env_kwargs, env_name=env_name, env_id=env_id)
        shipped.to(device).train()
        return res

    ep_returns, ep_success, ep_lengths = [], [], []
    next_eval = (frames // cfg.eval.every + 1) * cfg.eval.every
    next_ckpt = (frames // cfg.run.checkpoint_every + 1) * cfg.run.checkpoint_every
    next_train_log = (frames // cfg.logger.train_every + 1) * cfg.logger.train_every
    metrics = {}
    t_start = time.time() - elapsed
    tty = sys.stdout.isatty()
    bar = tqdm(total=total_frames, initial=frames, unit="frame", dynamic_ncols=tty, ncols=None if tty else 140,
               desc=f"{algorithm} {delay.describe()}", file=sys.stdout, mininterval=2.0 if tty else 60.0)
    win_t, win_frames, win_updates = time.time(), 0, 0
    last = {}

    def recent():
        return {"train_return": float(np.mean(ep_returns[-20:])) if ep_returns else float("nan"),
                "train_success": float(np.mean(ep_success[-20:])) if ep_success else float("nan"),
                "train_length": float(np.mean(ep_lengths[-20:])) if ep_lengths else float("nan")}

    for batch in collector or ():
        n = batch.numel()
        frames += n
        win_frames += n
        # Finished episodes of the batch, env by env (RewardSum carries returns across batches).
        nxt = batch["next"]
        dn = nxt["done"].reshape(num_envs, -1).cpu()
        ep_returns.extend(nxt["episode_reward"].reshape(num_envs, -1).cpu()[dn].tolist())
        if has_success:
            ep_success.extend(nxt["success"].reshape(num_envs, -1).cpu()[dn].tolist())
        ep_lengths.extend(nxt["step_count"].reshape(num_envs, -1).cpu()[dn].tolist())
        if n_step > 1:  # the discount is n_step_rows' to write
            rb.extend(loss.n_step_rows(batch.select(*store_keys, strict=False), n_step).reshape(-1))
        else:
            rb.extend(batch.reshape(-1).select(*store_keys))
        if frames >= first_update and len(rb) >= cfg.optim.batch_size:
            n_up = max(1, int(round(cfg.optim.utd * n)))
            for i in range(n_up):
                if warmup and updates + i in (0, warmup):
                    freeze_actor(updates + i < warmup)
                metrics = updater.update(rb.sample())
                if polyak > 0:
                    with torch.no_grad():
                        torch._foreach_lerp_(shipped_params, online_params, 1.0 - polyak)
            updates += n_up
            win_updates += n_up
        collector.update_policy_weights_()
        bar.update(n)
        now = time.time()
        if now - win_t > 5.0 or frames >= total_frames:
            last = {"fps": win_frames / (now - win_t), "ups": win_updates / (now - win_t)}
            win_t, win_frames, win_updates = now, 0, 0
            rc = recent()
            succ = {"succ": f"{rc['train_success']:.2f}"} if has_success else {}
            bar.set_postfix(fps=f"{last['fps']:.0f}", ups=f"{last['ups']:.0f}", ret=f"{rc['train_return']:.1f}",
                            **succ, refresh=tty)
        losses = {k: float(v) for k, v in metrics.items()}
        if frames >= next_train_log:
            next_train_log += cfg.logger.train_every
            row = {"frames": frames, "updates": updates, "wall_s": time.time() - t_start, "fps": last.get("fps", float("nan")),
                   "ups": last.get("ups", float("nan")), **recent(), "episodes": len(ep_returns), **losses}
            log_scalars(logger, "train", train_log.log(row), frames)
        if frames >= next_eval or frames >= total_frames:
            next_eval += cfg.eval.every
            ev = run_eval(cfg.eval.episodes, seed=10_000 + frames)
            elapsed = time.time() - t_start
            row = {"frames": frames, "updates": updates, "wall_s": elapsed, "fps": last.get("fps", float("nan")),
                   "ups": last.get("ups", float("nan")), **recent(),
                   "eval_success": ev["success_rate"], "eval_steps": ev["steps_mean"], "eval_return": ev["return_mean"]}
            if cfg.env.obstacles:
                row["eval_collision"] = ev["collision_rate"]  # episodes with any contact
            row.update(losses)
            written = eval_log.log(row)
            log_scalars(logger, "eval", {k: v for k, v in written.items() if k.startswith("eval_")}, frames)
            succ = f"success {ev['success_rate']:.2f}, " if has_success else ""
            tqdm.write(f"[{frames:>7} frames | {elapsed / 60:5.1f} min] eval {succ}"
                       f"steps {ev['steps_mean']:.1f}, return {ev['return_mean']:.1f}, alpha {row.get('alpha', float('nan')):.3g}",
                       file=sys.stdout)
            export_policy(snapshot=True, eval_success=ev["success_rate"] if has_success else ev["return_mean"])
        if frames >= next_ckpt or frames >= total_frames:
            next_ckpt += cfg.run.checkpoint_every
            elapsed = time.time() - t_start
            checkpoint()
        if frames >= total_frames:
            break
    bar.close()
    if collector is not None:
        collector.shutdown()
    elapsed = time.time() - t_start
    export_policy()
    final = run_eval(cfg.eval.final_episodes, seed=cfg.eval.final_seed)
    final.update(frames=frames, updates=updates, wall_s=elapsed, config=OmegaConf.to_container(cfg, resolve=True))
    atomic_write_json(final, out / "eval.json")
    print(f"final: {frames} frames, {updates} updates, {elapsed / 60:.1f} min; deterministic eval over "
          f"{final['episodes']} episodes (seed {cfg.eval.final_seed}): "
          + (f"success {final['success_rate']:.2f}, " if has_success else f"return {final['return_mean']:.1f}, ")
          + f"steps {final['steps_mean']:.1f} +/- {final['steps_std']:.1f}")
    print(f"policy: {out / 'policy.pt'}")
    log_scalars(logger, "final", {k: final[k] for k in ("success_rate", "steps_mean", "return_mean")}, frames)
    close_logger(logger)
    env.close(raise_if_closed=False)  # a batched env (SerialEnv) closes with its collector
    return final


def run(cfg: DictConfig, overrides=()) -> dict | None:
    """Prepares the run folder (resume, skip, refuse) and trains. Returns the final
    evaluation, or None when there was nothing to do."""
    exit_with_launcher()
    prepared = prepare(cfg, overrides)
    if prepared is None:
        return None
    cfg, out, resume, lock = prepared
    try:
        return train(cfg, out, resume)
    finally:
        lock.release()


def main(overrides=None) -> dict | None:
    """Runs the recipe with command-line style ``overrides`` (for tests and scripts)."""
    from train_config import compose_config

    overrides = list(overrides or [])
    return run(compose_config(overrides, config_dir=Path(__file__).resolve().parent), overrides)


@hydra.main(version_base="1.3", config_path=".", config_name="config")
def cli(cfg: DictConfig) -> float | None:
    from hydra.core.hydra_config import HydraConfig

    final = run(cfg, HydraConfig.get().overrides.task)
    if final is None:
        return None
    return final["return_mean"] if final["success_rate"] is None else final["success_rate"]


if __name__ == "__main__":
    os.environ[LAUNCHER_ENV] = str(os.getpid())  # the jobs of a grid end with this process
    # A launcher's job processes (submitit, Ray) import this script's modules (train_config,
    # run_folder, utils) by name when they unpickle the job: they find them on PYTHONPATH.
    here = str(Path(__file__).resolve().parent)
    os.environ["PYTHONPATH"] = os.pathsep.join([here, *filter(None, [os.environ.get("PYTHONPATH")])])
    cli()
