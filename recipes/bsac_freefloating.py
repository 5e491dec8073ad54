"""Train BSAC (or a baseline) on FreeFloating under teleoperation delays.

One file, top to bottom: configuration, env, networks, loss, collector, replay buffer,
training loop with periodic deterministic evaluation, checkpoints, final policy.

    python recipes/bsac_freefloating.py                       # BSAC, constant delay 6 (d_o = d_a = 3)
    python recipes/bsac_freefloating.py --algorithm sacas     # or mapping, sac (delay-free)
    python recipes/bsac_freefloating.py --delay 6 --obs-jitter 2 --seed 1 --total-frames 200000
    python recipes/bsac_freefloating.py --obstacles 1 --out-dir runs/bsac-obstacles-d6-s0   # obstacle task
    python recipes/bsac_freefloating.py --obstacles 1 --obstacle-layout beyond --c-obs -10  # its harder layout
    python recipes/bsac_freefloating.py --resume runs/bsac-d6-s0   # continue a stopped run
    python recipes/bsac_freefloating.py --evaluate runs/bsac-d6-s0/policy.pt --episodes 100 --seed 7 --json out.json

A run writes into ``--out-dir`` (default ``runs/<algorithm>-d<delay>-s<seed>``):
``metrics.csv`` (always), ``checkpoint.pt`` (atomic, every ``--checkpoint-every``
frames), ``policy.pt`` (the latest policy, small), ``policy_best.pt`` (the best periodic
evaluation so far), ``snapshots/policy_<frames>.pt`` (the policy at every evaluation), ``eval.json`` (the final 100-episode evaluation) and
``config.json``.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from torchrl_teleop.envs import OBSTACLE_LAYOUTS
from torchrl_teleop.experiment import (
    ALGORITHMS,
    POLICY_KEY,
    DelayConfig,
    atomic_torch_save,
    atomic_write_bytes,
    atomic_write_json,
    evaluate,
    load_policy,
    make_env,
    save_policy,
)


# ================================================================ configuration
@dataclass
class Config:
    algorithm: str = "bsac"
    delay: int = 6
    obs_delay: int | None = None  # default: delay // 2 (the paper's even split)
    obs_jitter: int = 0
    action_jitter: int = 0
    initial: str = "zeros"
    obstacles: int = 0  # 1: the obstacle task (two spheres near the target, collision penalty C_obs)
    obstacle_layout: str = "side"  # with --obstacles 1: "side" or "beyond" (torchrl_teleop.envs.OBSTACLE_LAYOUTS)
    c_obs: float = -1.0  # collision penalty per contact step (Eq. 9); acts only with --obstacles 1
    seed: int = 0
    total_frames: int = 100_000
    num_envs: int = 4
    frames_per_batch: int = 100
    init_random_frames: int = 5_000
    utd: float = 1.0  # gradient updates per collected frame
    batch_size: int = 256
    buffer_size: int = 1_000_000
    lr: float = 3e-4
    gamma: float = 0.99
    tau: float = 0.005
    alpha_init: float = 1.0
    hidden: int = 256
    eval_every: int = 10_000
    eval_episodes: int = 20
    final_eval_episodes: int = 100
    checkpoint_every: int = 10_000
    threads: int = 1
    device: str = "auto"
    logger: str = "csv"
    out_dir: str = ""

    def validate(self):
        if self.algorithm not in ALGORITHMS:
            raise ValueError(f"--algorithm {self.algorithm!r} is not supported; allowed values: {list(ALGORITHMS)}")
        if self.logger not in ("csv", "wandb"):
            raise ValueError(f"--logger {self.logger!r} is not supported; allowed values: ['csv', 'wandb']")
        if self.device not in ("auto", "cpu") and not self.device.startswith("cuda"):
            raise ValueError(f"--device {self.device!r} is not supported; allowed values: auto, cpu, cuda[:N]")
        for name in ("total_frames", "num_envs", "frames_per_batch", "batch_size", "buffer_size", "hidden", "eval_episodes", "final_eval_episodes", "threads"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}")
        if self.frames_per_batch % self.num_envs:
            raise ValueError(f"--frames-per-batch ({self.frames_per_batch}) must be a multiple of --num-envs ({self.num_envs})")
        if self.obstacles not in (0, 1):
            raise ValueError(f"--obstacles must be 0 or 1, got {self.obstacles}")
        _check_layout(self.obstacle_layout)
        if self.c_obs > 0:
            raise ValueError(f"--c-obs is a penalty and must be <= 0, got {self.c_obs}")
        if self.utd <= 0:
            raise ValueError(f"--utd must be > 0, got {self.utd}")
        self.delay_config()  # validates the delay arguments

    def delay_config(self) -> DelayConfig:
        return DelayConfig(self.delay, self.obs_delay, self.obs_jitter, self.action_jitter, self.initial)


def _check_layout(name: str) -> str:
    if name not in OBSTACLE_LAYOUTS:
        raise ValueError(f"--obstacle-layout {name!r} is not supported; allowed values: {list(OBSTACLE_LAYOUTS)}")
    return name


def parse_args(argv=None):
    p = argparse.ArgumentParser(description="Train BSAC or a baseline on FreeFloating under delay.")
    defaults = Config()
    for f in fields(Config):
        flag = "--" + f.name.replace("_", "-")
        default = getattr(defaults, f.name)
        kind = {int: int, float: float, str: str}.get(type(default), int)
        if f.name == "obs_delay":
            kind = int
        p.add_argument(flag, type=kind, default=None, help=f"default: {default!r}")
    p.add_argument("--resume", metavar="RUN_DIR", help="continue the run stored in RUN_DIR")
    p.add_argument("--evaluate", metavar="POLICY", help="evaluate a policy file instead of training")
    p.add_argument("--episodes", type=int, default=100, help="episodes for --evaluate")
    p.add_argument("--json", metavar="OUT", help="with --evaluate: write the result and configuration to OUT")
    return p.parse_args(argv)


def config_from_args(args) -> Config:
    cfg = Config()
    if args.resume:
        stored = json.loads((Path(args.resume) / "config.json").read_text())
        cfg = Config(**stored)
    for f in fields(Config):
        v = getattr(args, f.name)
        if v is not None:
            setattr(cfg, f.name, v)
    if not cfg.out_dir:
        cfg.out_dir = args.resume or f"runs/{cfg.algorithm}-d{cfg.delay}-s{cfg.seed}"
    cfg.validate()
    return cfg


def pick_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


# ================================================================ logging
class Logger:
    """CSV always; wandb in offline mode when asked (never a prompt)."""

    def __init__(self, cfg: Config, out_dir: Path, resume: bool):
        self.path = out_dir / "metrics.csv"
        self.fields = None
        self.rows = []
        if resume and self.path.exists():
            with open(self.path) as f:
                self.rows = list(csv.DictReader(f))
            if self.rows:
                self.fields = list(self.rows[0].keys())
        self.wandb = None
        if cfg.logger == "wandb":
            os.environ.setdefault("WANDB_MODE", "offline")
            os.environ.setdefault("WANDB_SILENT", "true")
            import wandb

            self.wandb = wandb.init(project="torchrl-teleop", config=asdict(cfg), dir=str(out_dir),
                                    mode=os.environ["WANDB_MODE"], name=out_dir.name, resume="allow")

    def log(self, row: dict):
        row = {k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()}
        if self.fields is None:
            self.fields = list(row.keys())
        for k in row:
            if k not in self.fields:
                self.fields.append(k)
        self.rows.append(row)
        import io

        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=self.fields, restval="")
        w.writeheader()
        w.writerows(self.rows)
        atomic_write_bytes(self.path, buf.getvalue().encode())
        if self.wandb is not None:
            self.wandb.log({k: float(v) for k, v in row.items() if _is_number(v)}, step=int(row["frames"]))

    def close(self):
        if self.wandb is not None:
            self.wandb.finish()


def _is_number(v):
    try:
        float(v)
        return True
    except (TypeError, ValueError):
        return False


# ================================================================ evaluation entry point
def run_evaluate(args) -> dict:
    actor, meta = load_policy(args.evaluate)
    stored = meta["delay"]
    overrides = {"delay": args.delay, "obs_delay": args.obs_delay, "obs_jitter": args.obs_jitter,
                 "action_jitter": args.action_jitter, "initial": args.initial}
    if args.delay is not None and args.obs_delay is None:
        stored = {**stored, "obs_delay": None}  # re-split a new round trip evenly
    delay = DelayConfig(**{**stored, **{k: v for k, v in overrides.items() if v is not None}})
    seed = 0 if args.seed is None else args.seed
    t0 = time.time()
    env_kwargs = dict(meta.get("env_kwargs", {}))
    if args.obstacles is not None:
        # --obstacles 1 keeps the layout the policy was trained on, if it had one.
        env_kwargs["obstacles"] = (env_kwargs.get("obstacles") or True) if args.obstacles else False
    if args.obstacle_layout is not None and env_kwargs.get("obstacles"):
        env_kwargs["obstacles"] = _check_layout(args.obstacle_layout)
    res = evaluate(actor, delay, meta["algorithm"], episodes=args.episodes, seed=seed, env_kwargs=env_kwargs)
    res.update(policy=str(args.evaluate), algorithm=meta["algorithm"], delay=asdict(delay), wall_s=time.time() - t0)
    link = "no delay (delay-free SAC)" if meta["algorithm"] == "sac" else delay.describe()
    print(f"policy {args.evaluate} ({meta['algorithm']}), {link}, {args.episodes} episodes, seed {seed}")
    print(f"success rate {res['success_rate']:.2f} (+/- {res['success_rate_stderr']:.2f} s.e.), "
          f"average steps {res['steps_mean']:.2f} +/- {res['steps_std']:.2f}"
          + (f", collision rate {res['collision_rate']:.2f}" if env_kwargs.get("obstacles") else ""))
    if args.json:
        atomic_write_json(res, args.json)
    return res


# ================================================================ training
def train(cfg: Config, resume: bool) -> dict:
    from torchrl.collectors import Collector
    from torchrl.data import LazyTensorStorage, ReplayBuffer

    from torchrl_teleop.modules import make_actor, make_critic
    from torchrl_teleop.objectives import BSACLoss, BSACUpdater, bsac_keys

    torch.set_num_threads(cfg.threads)
    device = pick_device(cfg.device)
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(asdict(cfg), out / "config.json")
    ckpt_path = out / "checkpoint.pt"
    ckpt = torch.load(ckpt_path, map_location="cpu", weights_only=False) if resume and ckpt_path.exists() else None

    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    delay = cfg.delay_config()
    # On resume the env seed moves on, so resumed episodes are fresh draws.
    env_seed = cfg.seed + (0 if ckpt is None else 1_000_003 * (ckpt["frames"] // cfg.frames_per_batch + 1))
    env_kwargs = {"obstacles": cfg.obstacle_layout, "C_obs": cfg.c_obs} if cfg.obstacles else {}
    env = make_env(cfg.algorithm, delay, num_envs=cfg.num_envs, seed=env_seed, env_kwargs=env_kwargs)

    # ---------------------------------------------------------------- networks and loss
    pkey = POLICY_KEY[cfg.algorithm]
    keys = bsac_keys(cfg.algorithm)
    obs_spec = env.observation_spec
    in_dim = obs_spec[pkey].shape[-1]
    critic_key = keys["belief"][-1] if isinstance(keys["belief"], tuple) else keys["belief"]
    critic_key = "augmented" if critic_key == "decision_augmented" else critic_key
    critic_dim = obs_spec[critic_key].shape[-1]
    hidden = (cfg.hidden, cfg.hidden)
    act_spec = env.action_spec_unbatched
    actor = make_actor(pkey, in_dim, act_spec, hidden=hidden).to(device)
    critic = make_critic(critic_dim, act_spec.shape[-1], hidden=hidden).to(device)
    loss = BSACLoss(actor, critic, action_spec=act_spec, gamma=cfg.gamma, alpha_init=cfg.alpha_init)
    loss.set_keys(**keys)
    loss = loss.to(device)
    updater = BSACUpdater(loss, lr=cfg.lr, tau=cfg.tau)
    store_keys = list(dict.fromkeys(loss.in_keys))

    rb = ReplayBuffer(storage=LazyTensorStorage(cfg.buffer_size, device=device), batch_size=cfg.batch_size)
    frames, updates, elapsed = 0, 0, 0.0
    if ckpt is not None:
        loss.load_state_dict(ckpt["loss"])
        updater.optimizer.load_state_dict(ckpt["optimizer"])
        frames, updates, elapsed = ckpt["frames"], ckpt["updates"], ckpt["elapsed"]
        if ckpt.get("buffer") is not None:
            rb.extend(ckpt["buffer"].to(device))
        torch.set_rng_state(ckpt["torch_rng"])
        print(f"resumed {out} at {frames} frames, {updates} updates, buffer {len(rb)} rows")
    logger = Logger(cfg, out, resume=ckpt is not None)

    remaining = cfg.total_frames - frames
    if remaining <= 0:
        print(f"{out} already has {frames} >= total_frames={cfg.total_frames} frames")
    random_left = max(0, cfg.init_random_frames - frames)
    collector = None
    if remaining > 0:
        collector = Collector(
            env, actor, frames_per_batch=cfg.frames_per_batch,
            total_frames=-(-remaining // cfg.frames_per_batch) * cfg.frames_per_batch,
            init_random_frames=random_left, env_device="cpu", policy_device=device, storing_device=device,
            auto_register_policy_transforms=False,
        )

    def checkpoint():
        # Only the filled rows, copied: a slice of the storage is a view, and saving a view
        # would write the whole preallocated buffer (buffer_size rows).
        buf = rb.storage._storage[: len(rb)].cpu().clone() if len(rb) else None
        atomic_torch_save({"loss": loss.state_dict(), "optimizer": updater.optimizer.state_dict(), "frames": frames,
                           "updates": updates, "elapsed": elapsed, "buffer": buf, "torch_rng": torch.get_rng_state()}, ckpt_path)

    # On resume, the best so far comes from the logged evaluations.
    best = {"success": max((float(r["eval_success"]) for r in logger.rows if r.get("eval_success")), default=-1.0)}

    def export_policy(snapshot=False, eval_success=None):
        # policy.pt is always the latest; snapshots/policy_<frames>.pt keep every evaluated
        # policy (a few hundred kB each) so that any point of the learning curve can be
        # re-evaluated; policy_best.pt is the one with the best periodic evaluation so far
        # (SAC-family success rates fluctuate between evaluations).
        paths = [out / "policy.pt"] + ([out / "snapshots" / f"policy_{frames:08d}.pt"] if snapshot else [])
        if eval_success is not None and eval_success >= best["success"]:
            best["success"] = eval_success
            paths.append(out / "policy_best.pt")
        for path in paths:
            save_policy(path, actor.cpu() if device.type != "cpu" else actor, algorithm=cfg.algorithm,
                        delay=delay, hidden=hidden, in_dim=in_dim, extra={"frames": frames, "seed": cfg.seed, "env_kwargs": env_kwargs})
        actor.to(device)

    def run_eval(episodes, seed):
        actor.eval()
        res = evaluate(actor.cpu() if device.type != "cpu" else actor, delay, cfg.algorithm, episodes=episodes, seed=seed,
                       env_kwargs=env_kwargs)
        actor.to(device).train()
        return res

    ep_returns, ep_success = [], []
    running_return = torch.zeros(cfg.num_envs)
    next_eval = (frames // cfg.eval_every + 1) * cfg.eval_every
    next_ckpt = (frames // cfg.checkpoint_every + 1) * cfg.checkpoint_every
    metrics = {}
    t_start = time.time() - elapsed
    tty = sys.stdout.isatty()
    bar = tqdm(total=cfg.total_frames, initial=frames, unit="frame", dynamic_ncols=tty, ncols=None if tty else 140,
               desc=f"{cfg.algorithm} {delay.describe()}", file=sys.stdout, mininterval=2.0 if tty else 60.0)
    win_t, win_frames, win_updates = time.time(), 0, 0
    last = {}
    for batch in collector or ():
        n = batch.numel()
        frames += n
        win_frames += n
        # Episode statistics from the collected rows (returns are summed per env across batches).
        r = batch["next", "reward"].reshape(cfg.num_envs, -1).cpu()
        dn = batch["next", "done"].reshape(cfg.num_envs, -1).cpu()
        sc = batch["next", "success"].reshape(cfg.num_envs, -1).cpu()
        for i in range(cfg.num_envs):
            for t in range(r.shape[1]):
                running_return[i] += r[i, t]
                if dn[i, t]:
                    ep_returns.append(running_return[i].item())
                    ep_success.append(bool(sc[i, t]))
                    running_return[i] = 0.0
        rb.extend(batch.reshape(-1).select(*store_keys))
        if frames >= cfg.init_random_frames and len(rb) >= cfg.batch_size:
            n_up = max(1, int(round(cfg.utd * n)))
            for _ in range(n_up):
                metrics = updater.update(rb.sample())
            updates += n_up
            win_updates += n_up
        collector.update_policy_weights_()
        bar.update(n)
        now = time.time()
        if now - win_t > 5.0 or frames >= cfg.total_frames:
            last = {"fps": win_frames / (now - win_t), "ups": win_updates / (now - win_t)}
            win_t, win_frames, win_updates = now, 0, 0
            recent_r = np.mean(ep_returns[-20:]) if ep_returns else float("nan")
            recent_s = np.mean(ep_success[-20:]) if ep_success else float("nan")
            bar.set_postfix(fps=f"{last['fps']:.0f}", ups=f"{last['ups']:.0f}", ret=f"{recent_r:.1f}", succ=f"{recent_s:.2f}", refresh=tty)
        if frames >= next_eval or frames >= cfg.total_frames:
            next_eval += cfg.eval_every
            ev = run_eval(cfg.eval_episodes, seed=10_000 + frames)
            elapsed = time.time() - t_start
            row = {"frames": frames, "updates": updates, "wall_s": elapsed, "fps": last.get("fps", float("nan")),
                   "ups": last.get("ups", float("nan")), "train_return": float(np.mean(ep_returns[-20:])) if ep_returns else float("nan"),
                   "train_success": float(np.mean(ep_success[-20:])) if ep_success else float("nan"),
                   "eval_success": ev["success_rate"], "eval_steps": ev["steps_mean"], "eval_return": ev["return_mean"]}
            if cfg.obstacles:
                row["eval_collision"] = ev["collision_rate"]  # episodes with any contact
            row.update({k: float(v) for k, v in metrics.items()})
            logger.log(row)
            tqdm.write(f"[{frames:>7} frames | {elapsed / 60:5.1f} min] eval success {ev['success_rate']:.2f}, "
                       f"steps {ev['steps_mean']:.1f}, return {ev['return_mean']:.1f}, alpha {row.get('alpha', float('nan')):.3g}",
                       file=sys.stdout)
            export_policy(snapshot=True, eval_success=ev["success_rate"])
        if frames >= next_ckpt or frames >= cfg.total_frames:
            next_ckpt += cfg.checkpoint_every
            elapsed = time.time() - t_start
            checkpoint()
        if frames >= cfg.total_frames:
            break
    bar.close()
    if collector is not None:
        collector.shutdown()
    elapsed = time.time() - t_start
    export_policy()
    final = run_eval(cfg.final_eval_episodes, seed=cfg.seed + 12345)
    final.update(frames=frames, updates=updates, wall_s=elapsed, config=asdict(cfg))
    atomic_write_json(final, out / "eval.json")
    print(f"final: {frames} frames, {updates} updates, {elapsed / 60:.1f} min; deterministic eval over "
          f"{final['episodes']} episodes: success {final['success_rate']:.2f}, steps {final['steps_mean']:.1f} +/- {final['steps_std']:.1f}")
    print(f"policy: {out / 'policy.pt'}")
    logger.close()
    env.close()
    return final


def main(argv=None):
    args = parse_args(argv)
    if args.evaluate:
        torch.set_num_threads(1 if args.threads is None else args.threads)
        return run_evaluate(args)
    cfg = config_from_args(args)
    return train(cfg, resume=bool(args.resume))


if __name__ == "__main__":
    main()
