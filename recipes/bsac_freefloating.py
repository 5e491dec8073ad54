"""Train BSAC (or a baseline) on FreeFloating (or any Gymnasium / dm_control task) under teleoperation delays.

A Hydra app (schema ``torchrl_teleop.train_config.TrainConfig``, defaults in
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

import csv
import io
import math
import os
import sys
import threading
import time
from pathlib import Path

import hydra
import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict
from tqdm import tqdm

from torchrl_teleop.experiment import POLICY_KEY, atomic_torch_save, atomic_write_bytes, atomic_write_json, evaluate, make_env, save_policy
from torchrl_teleop.policies import check_tensors
from torchrl_teleop.run_folder import (
    RunLock,
    check_own_folders,
    clear_logs,
    clear_run,
    has_run,
    read_json,
    remove_temporaries,
    snapshots,
)
from torchrl_teleop.train_config import (
    delay_config,
    learning_differences,
    load_run_config,
    register_configs,
    run_dir,
    scenario,
    to_yaml,
    validate,
)

register_configs()

#: The algorithms with a loss of their own (the class in torchrl_teleop.objectives); the
#: others are BSACLoss with bsac_keys(algorithm).
OWN_LOSSES = {"adsac": "ADSACLoss", "vdpo": "VDPOLoss"}
EVAL_COLUMNS = ["frames", "updates", "wall_s", "fps", "ups", "train_return", "train_success", "eval_success",
                "eval_steps", "eval_return", "eval_collision", "loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy"]
TRAIN_COLUMNS = ["frames", "updates", "wall_s", "fps", "ups", "train_return", "train_success", "train_length", "episodes",
                 "loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy"]


# ================================================================ run folder
def apply_overrides(stored: DictConfig, overrides) -> DictConfig:
    """``stored`` with command-line overrides (``key=value``; ``delay=<scenario>``) applied."""
    new = OmegaConf.merge(stored, {})
    for o in overrides:
        key, _, value = o.partition("=")
        key = key.lstrip("+")
        if key.startswith("hydra") or key == "run.resume" or key.startswith("~"):
            continue
        if key == "delay":
            kind, _, d = value.partition("-")
            new.delay = OmegaConf.structured(scenario(kind, int(d)))
        else:
            OmegaConf.update(new, key, OmegaConf.from_dotlist([f"x={value}"]).x, merge=True)
    return new


def prepare(cfg: DictConfig, overrides=()) -> tuple[DictConfig, Path, bool] | None:
    """Resolves the run folder and whether to resume. Returns None when there is nothing to
    do (finished, or another process holds the folder). Nothing is written before every
    check has passed."""
    resume = False
    if cfg.run.resume:
        out = Path(cfg.run.resume)
        if not (out / "checkpoint.pt").exists():
            raise FileNotFoundError(f"run.resume={out}: no checkpoint.pt there, so there is nothing to resume "
                                    f"(train it afresh with run.out_dir={out})")
        check_own_folders(out)
        stored = load_run_config(out / "config.yaml")
        new = apply_overrides(stored, overrides)
        bad = learning_differences(stored, new) + fixed_run_keys(stored, new)
        if bad:
            raise ValueError(f"run.resume={out}: a resumed run cannot change {bad} (only the budget, run.* but "
                             f"run.threads, logger.* and evaluation sizes); start a new run for that")
        new.run.resume = ""
        new.run.out_dir = str(out)  # the folder named, even when it was moved or copied
        cfg, resume = new, True
    validate(cfg)
    if cfg.algorithm == "sac" and cfg.delay.total:
        # Delay-free SAC never sees the link: its config says so (one folder per seed in a
        # grid, whichever scenario listed it).
        cfg = OmegaConf.merge(cfg, {"delay": {"total": 0, "obs": None, "obs_jitter": 0, "action_jitter": 0}})
    out = run_dir(cfg)
    if out.exists():
        check_own_folders(out)  # before anything is written or deleted there
    lock = RunLock(out)
    if not lock.acquire():
        print(f"{out}: another process is training it; skipped")
        return None
    try:
        return _prepare_locked(cfg, out, lock, resume)
    except BaseException:
        lock.release()
        raise


def _prepare_locked(cfg: DictConfig, out: Path, lock: RunLock, resume: bool):
    remove_temporaries(out)
    if resume and (out / "eval.json").exists():
        # run.resume=DIR on a finished run: nothing to do unless the budget grew.
        done = read_json(out / "eval.json").get("frames")
        if isinstance(done, int) and done >= cfg.collector.total_frames:
            print(f"{out}: finished (eval.json exists, {done} frames >= collector.total_frames); skipped")
            lock.release()
            return None
    if not resume and has_run(out):
        if cfg.run.if_exists == "error":
            lock.release()
            raise FileExistsError(f"{out} already holds a run; pass run.if_exists=resume to continue it (or skip it "
                                  f"if finished), run.if_exists=overwrite to start again, or another run.out_dir")
        if cfg.run.if_exists == "overwrite":
            clear_run(out)
        else:  # resume
            if (out / "config.yaml").exists():
                stored = load_run_config(out / "config.yaml")
                bad = learning_differences(stored, cfg) + fixed_run_keys(stored, cfg)
                if bad:
                    lock.release()
                    raise ValueError(f"{out} holds a run with another configuration ({bad}); refusing to mix them")
            if (out / "eval.json").exists():
                print(f"{out}: finished (eval.json exists); skipped")
                lock.release()
                return None
            if (out / "checkpoint.pt").exists():
                resume = True
            else:
                clear_run(out)  # a start that never reached its first checkpoint
    _LOCKS[str(out)] = lock  # held until train() returns
    return cfg, out, resume


_LOCKS: dict[str, RunLock] = {}


def fixed_run_keys(stored: DictConfig, new: DictConfig) -> list[str]:
    """The ``run.*`` keys a resume may not change although the rest of ``run.*`` may:
    ``run.threads`` sets torch's intra-op threads, which changes the order of float sums."""
    return ["run.threads"] if stored.run.threads != new.run.threads else []


#: Set by the process that launches a grid; a job that runs in a child of it (joblib,
#: submitit) ends when that process dies, so that no orphan keeps training and holding locks.
LAUNCHER_ENV = "TORCHRL_TELEOP_LAUNCHER_PID"
_WATCHING = []


def exit_with_launcher(poll_s: float = 0.5) -> bool:
    """In a child of the launching process, starts a thread that ends this process when
    the launcher dies (its parent changes); returns whether it watches."""
    pid = os.environ.get(LAUNCHER_ENV, "")
    if _WATCHING or not pid.isdigit() or int(pid) == os.getpid() or int(pid) != os.getppid():
        return bool(_WATCHING)
    parent = os.getppid()

    def watch():
        while True:
            time.sleep(poll_s)
            if os.getppid() != parent:
                sys.stderr.write(f"the launching process {parent} died; ending this job like a kill (resume it from "
                                 "its checkpoint)\n")
                sys.stderr.flush()
                os._exit(1)

    threading.Thread(target=watch, name="launcher-watch", daemon=True).start()
    _WATCHING.append(parent)
    return True


class CsvLog:
    """An append-only CSV with fixed columns; on resume it is cut back to the checkpoint."""

    def __init__(self, path: Path, columns, keep_until: int | None):
        self.path, self.columns = path, list(columns)
        rows = []
        if keep_until is not None and path.exists():
            with open(path, newline="") as f:
                for r in csv.DictReader(f):
                    try:
                        if int(float(r["frames"])) <= keep_until and None not in r.values():
                            rows.append(r)
                    except (TypeError, ValueError, KeyError):
                        break  # a row cut short by a kill
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=self.columns, restval="", extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
        atomic_write_bytes(path, buf.getvalue().encode())
        self.rows = rows

    def log(self, row: dict):
        row = {k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()}
        buf = io.StringIO()
        csv.DictWriter(buf, fieldnames=self.columns, restval="", extrasaction="ignore").writerow(row)
        with open(self.path, "a", newline="") as f:
            f.write(buf.getvalue())
        self.rows.append(row)
        return row


def load_checkpoint(path: Path) -> dict:
    """A checkpoint written by this recipe (weights_only: a crafted file cannot run code)."""
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise ValueError(f"{path} is not a readable checkpoint of this recipe ({type(e).__name__}: {str(e)[:200]}); "
                         f"remove it to start the run again") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != "torchrl-teleop-checkpoint/2":
        raise ValueError(f"{path} is not a checkpoint of this recipe (format torchrl-teleop-checkpoint/2)")
    missing = [k for k in ("loss", "optimizer", "frames", "updates", "elapsed", "buffer", "torch_rng") if k not in ckpt]
    if missing:
        raise ValueError(f"{path} is not a whole checkpoint of this recipe: it lacks {missing}")
    for k in ("frames", "updates"):
        v = ckpt[k]
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise ValueError(f"{path}: {k}={v!r} must be an integer >= 0")
    el = ckpt["elapsed"]
    if isinstance(el, bool) or not isinstance(el, (int, float)) or not (math.isfinite(el) and el >= 0):
        raise ValueError(f"{path}: elapsed={el!r} must be a finite number of seconds >= 0")
    rng, ref = ckpt["torch_rng"], torch.get_rng_state()
    if not (isinstance(rng, torch.Tensor) and rng.dtype == ref.dtype and rng.shape == ref.shape and rng.device.type == "cpu"):
        raise ValueError(f"{path}: torch_rng must be torch's CPU RNG state (a uint8 tensor of shape {tuple(ref.shape)})")
    if not isinstance(ckpt["loss"], dict):
        raise ValueError(f"{path}: loss must be the loss module's state_dict")
    check_tensors(ckpt["loss"], path, "loss")
    opt = ckpt["optimizer"]
    if not (isinstance(opt, dict) and isinstance(opt.get("state"), dict) and isinstance(opt.get("param_groups"), list)):
        raise ValueError(f"{path}: optimizer must be an optimizer's state_dict (state and param_groups)")
    if ckpt["buffer"] is not None:
        if not isinstance(ckpt["buffer"], dict) or not ckpt["buffer"]:
            raise ValueError(f"{path}: buffer must be None or a dict of tensors (the replay buffer's rows)")
        check_tensors(ckpt["buffer"], path, "buffer")
    cur = ckpt.get("buffer_cursor")
    if cur is not None and (isinstance(cur, bool) or not isinstance(cur, int) or cur < 0):
        raise ValueError(f"{path}: buffer_cursor={cur!r} must be an integer >= 0")
    return ckpt


def _flat_keys(tree, prefix=()) -> dict:
    out = {}
    for k, v in tree.items():
        if isinstance(v, dict):
            out.update(_flat_keys(v, (*prefix, k)))
        else:
            out[(*prefix, k)] = v
    return out


def row_specs(env, keys) -> dict:
    """``{key: (shape, dtype)}`` of one replay-buffer row for each stored key, from the
    env's specs (without its batch dimensions); keys the specs do not name are left out."""
    nb = len(env.batch_size)
    comps = (env.full_observation_spec, env.full_action_spec, env.full_reward_spec, env.full_done_spec,
             env.full_state_spec)
    out = {}
    for key in keys:
        key = key if isinstance(key, tuple) else (key,)
        inner = key[1:] if key[0] == "next" and len(key) > 1 else key
        inner = inner[0] if len(inner) == 1 else inner
        for comp in comps:
            if inner in comp.keys(True, True):
                spec = comp[inner]
                out[key] = (tuple(spec.shape[nb:]), spec.dtype)
                break
    return out


def machine_memory() -> int | None:
    """The machine's physical memory in bytes (None where the OS does not say)."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def check_memory(what: str, need: int) -> None:
    """Refuses, before allocating, what needs more memory than the machine has."""
    total = machine_memory()
    if total is not None and need > total:
        raise ValueError(f"{what} needs about {need / 2**30:.1f} GiB, more than the {total / 2**30:.1f} GiB of "
                         "memory of this machine; choose smaller values")


def network_bytes(hidden: int, in_dim: int, critic_in: int, act_dim: int) -> int:
    """About the bytes of the actor, the twin critics and their targets, with gradients
    and Adam's two moments (float32)."""
    def mlp(i, o):
        return i * hidden + hidden + hidden * hidden + hidden + hidden * o + o

    return 4 * 4 * (mlp(in_dim, 2 * act_dim) + 4 * mlp(critic_in, 1))


def apply_checkpoint(ckpt: dict, path: Path, *, loss, optimizer, rb, specs: dict, buffer_size: int, device="cpu") -> None:
    """Loads the loss, optimizer and replay buffer of ``ckpt`` after checking each part
    against this run (one ValueError naming ``path``), so that a wrong file fails before
    training starts, not at its first update."""
    try:
        loss.load_state_dict(ckpt["loss"])
    except Exception as e:
        raise ValueError(f"{path}: its loss state does not fit this run's networks ({type(e).__name__}: "
                         f"{str(e)[:300]})") from None
    try:
        optimizer.load_state_dict(ckpt["optimizer"])
    except Exception as e:
        raise ValueError(f"{path}: its optimizer state does not fit this run ({type(e).__name__}: {str(e)[:300]})") from None
    for group in optimizer.param_groups:
        for p in group["params"]:
            for k, v in optimizer.state.get(p, {}).items():
                if isinstance(v, torch.Tensor) and v.device.type == "meta":
                    raise ValueError(f"{path}: the optimizer's {k} is a tensor on the 'meta' device, which holds no values")
                if isinstance(v, torch.Tensor) and k != "step" and v.shape != p.shape:
                    raise ValueError(f"{path}: the optimizer's {k} has shape {tuple(v.shape)} for a parameter of shape "
                                     f"{tuple(p.shape)}")
    frames = ckpt["frames"]
    buf = ckpt["buffer"]
    if buf is None:
        if frames:
            raise ValueError(f"{path}: {frames} frames but no replay buffer")
        return
    flat = _flat_keys(buf)
    if set(flat) != set(specs):
        raise ValueError(f"{path}: the replay buffer holds the keys {sorted(flat)}, this run stores {sorted(specs)}")
    rows = {v.shape[0] if v.ndim else -1 for v in flat.values()}
    if len(rows) != 1:
        raise ValueError(f"{path}: the replay buffer's tensors have different numbers of rows {sorted(rows)}")
    n = rows.pop()
    if n != min(frames, buffer_size):
        raise ValueError(f"{path}: the replay buffer holds {n} rows; {frames} frames with buffer.size={buffer_size} "
                         f"keep {min(frames, buffer_size)}")
    for key, v in flat.items():
        shape, dtype = specs[key]
        if tuple(v.shape[1:]) != shape or v.dtype != dtype:
            raise ValueError(f"{path}: the replay buffer's {key} is {v.dtype} of shape {tuple(v.shape)}; this run stores "
                             f"{dtype} rows of shape {shape}")
    cursor = ckpt.get("buffer_cursor", n % buffer_size)
    if not (0 <= cursor < buffer_size and (n == buffer_size or cursor == n)):
        raise ValueError(f"{path}: buffer_cursor={cursor} does not fit a buffer of {n} rows (buffer.size={buffer_size})")
    check_memory(f"buffer.size={buffer_size}", buffer_size * sum(math.prod(s) * d.itemsize for s, d in specs.values()))
    rows_td = TensorDict(buf, batch_size=[]).auto_batch_size_(batch_dims=1)
    rb.extend(rows_td.to(device))
    # The storage is restored slot for slot; the write cursor says which row is the oldest,
    # so that the next rows overwrite the oldest ones (first in, first out) as they would have.
    state = rb.writer.state_dict()
    state["_cursor"] = cursor
    rb.writer.load_state_dict(state)


def restore_best(out: Path, rows: list, score: str = "eval_success") -> None:
    """``policy_best.pt`` after a resume: the snapshot of the best evaluation among the
    kept rows (the last of equal ones, as in training), or none. ``score``: the column
    that ranks them (``eval_return`` on an env without success)."""
    best = out / "policy_best.pt"
    scored = [(float(r[score]), int(float(r["frames"]))) for r in rows if r.get(score) not in (None, "")]
    scored = [s for s in scored if s[0] == s[0]]
    snap = None
    if scored:
        top = max(s for s, _ in scored)
        frames = [f for s, f in scored if s == top][-1]
        snap = snapshots(out).get(frames)
    if snap is None:
        best.unlink(missing_ok=True)
    else:
        atomic_write_bytes(best, snap.read_bytes())


def init_actor(actor, path: str, algorithm: str, in_dim: int, hidden) -> None:
    """Starts ``actor`` from a policy file's weights (``run.init_policy``), which must read
    the same input with the same network."""
    from torchrl_teleop.experiment import load_policy

    src, meta = load_policy(path)
    if POLICY_KEY[meta["algorithm"]] != POLICY_KEY[algorithm] or meta["in_dim"] != in_dim or tuple(meta["hidden"]) != tuple(hidden):
        raise ValueError(f"run.init_policy={path}: a {meta['algorithm']} policy reading {meta['in_dim']} values with hidden "
                         f"{meta['hidden']}; this run's actor reads {in_dim} values ({POLICY_KEY[algorithm]}) with hidden "
                         f"{list(hidden)}")
    actor.load_state_dict(src.state_dict())
    print(f"actor initialised from {path} ({meta['algorithm']}, {meta.get('frames')} frames)")


def make_logger(cfg: DictConfig, out: Path):
    """torchrl's logger of ``logger.backend``, all its files under ``<run>/logs``; None for
    ``none`` and for ``csv``, whose metrics are the run's own ``metrics.csv`` and
    ``train_metrics.csv`` (one metrics tree per run). wandb runs offline unless WANDB_MODE
    says otherwise, and never prompts."""
    backend = cfg.logger.backend
    if backend in ("none", "csv"):
        return None
    from torchrl.record.loggers import get_logger

    logs = out / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    kwargs = {}
    if backend == "wandb":
        os.environ.setdefault("WANDB_MODE", "offline")
        os.environ.setdefault("WANDB_SILENT", "true")
        kwargs["wandb_kwargs"] = {"project": "torchrl-teleop", "mode": os.environ["WANDB_MODE"], "dir": str(logs),
                                  "config": OmegaConf.to_container(cfg, resolve=True), "resume": "allow", "id": _run_id(out)}
    if backend == "mlflow":
        kwargs["tracking_uri"] = (logs / "mlruns").resolve().as_uri()
    return get_logger(backend, logger_name=str(logs), experiment_name=out.name, **kwargs)


def replay_logs(logger, train_rows: list, eval_rows: list) -> None:
    """Logs the kept rows of the csv files again, in the order training logged them (a
    resume rebuilds ``logs/`` from them, so the backend holds what the csv files hold)."""
    if logger is None:
        return
    items = [(int(float(r["frames"])), 0, "train", r) for r in train_rows]
    items += [(int(float(r["frames"])), 1, "eval", {k: v for k, v in r.items() if k.startswith("eval_")}) for r in eval_rows]
    for frames, _, prefix, row in sorted(items, key=lambda x: x[:2]):
        log_scalars(logger, prefix, row, frames)


def _run_id(out: Path) -> str:
    import hashlib

    return hashlib.sha1(str(out.resolve()).encode()).hexdigest()[:12]


def log_scalars(logger, prefix: str, row: dict, step: int) -> None:
    if logger is None:
        return
    for k, v in row.items():
        if k == "frames":
            continue
        try:
            v = float(v)
        except (TypeError, ValueError):
            continue
        if v == v:  # not NaN
            logger.log_scalar(f"{prefix}/{k}", v, step=step)


def close_logger(logger) -> None:
    for name in ("close", "finish"):
        fn = getattr(logger, name, None)
        if callable(fn):
            fn()
            return
    exp = getattr(logger, "experiment", None)
    if exp is not None and hasattr(exp, "finish"):
        exp.finish()


def pick_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


# ================================================================ training
def train(cfg: DictConfig, out: Path, resume: bool) -> dict:
    from torchrl.collectors import Collector
    from torchrl.data import LazyTensorStorage, ReplayBuffer
    from torchrl.envs import RewardSum, StepCounter

    from torchrl_teleop.envs import FaultRandomization
    from torchrl_teleop.modules import make_actor, make_critic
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
    actor = make_actor(pkey, in_dim, act_spec, hidden=hidden).to(device)
    critic = make_critic(critic_dim, act_spec.shape[-1], hidden=hidden).to(device)
    actor_lr = cfg.optim.lr if cfg.optim.actor_lr is None else cfg.optim.actor_lr
    if own_loss:
        from torchrl_teleop import objectives

        second = make_actor("belief", critic_dim, act_spec, hidden=hidden).to(device)
        loss = getattr(objectives, own_loss)(actor, second, critic, action_spec=act_spec, gamma=cfg.optim.gamma,
                                             alpha_init=cfg.optim.alpha_init).to(device)
        updater = objectives.LossUpdater(loss, lr=cfg.optim.lr, actor_lr=actor_lr, tau=cfg.optim.tau)
    else:
        loss = BSACLoss(actor, critic, action_spec=act_spec, gamma=cfg.optim.gamma, alpha_init=cfg.optim.alpha_init)
        loss.set_keys(**keys)
        loss = loss.to(device)
        updater = BSACUpdater(loss, lr=cfg.optim.lr, actor_lr=actor_lr, tau=cfg.optim.tau)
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
    specs = row_specs(env, store_keys)
    check_memory(f"buffer.size={cfg.buffer.size}",
                 cfg.buffer.size * sum(math.prod(sh) * dt.itemsize for sh, dt in specs.values()))
    rb = ReplayBuffer(storage=LazyTensorStorage(cfg.buffer.size, device=device), batch_size=cfg.optim.batch_size)
    frames, updates, elapsed = 0, 0, 0.0
    if ckpt is not None:
        # Every part is checked against this run before anything is written.
        apply_checkpoint(ckpt, ckpt_path, loss=loss, optimizer=updater.optimizer, rb=rb, specs=specs,
                         buffer_size=cfg.buffer.size, device=device)
        frames, updates, elapsed = ckpt["frames"], ckpt["updates"], float(ckpt["elapsed"])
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
                           "torch_rng": torch.get_rng_state()}, ckpt_path)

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
            save_policy(path, actor.cpu() if device.type != "cpu" else actor, algorithm=algorithm,
                        delay=delay, hidden=hidden, in_dim=in_dim, extra={"frames": frames, **policy_extra},
                        env=env_info)
        actor.to(device)

    def run_eval(episodes, seed):
        actor.eval()
        res = evaluate(actor.cpu() if device.type != "cpu" else actor, delay, algorithm, episodes=episodes, seed=seed,
                       env_kwargs=env_kwargs, env_name=env_name, env_id=env_id)
        actor.to(device).train()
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
        rb.extend(batch.reshape(-1).select(*store_keys))
        if frames >= cfg.collector.init_random_frames and len(rb) >= cfg.optim.batch_size:
            n_up = max(1, int(round(cfg.optim.utd * n)))
            for i in range(n_up):
                if warmup and updates + i in (0, warmup):
                    freeze_actor(updates + i < warmup)
                metrics = updater.update(rb.sample())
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
    cfg, out, resume = prepared
    try:
        return train(cfg, out, resume)
    finally:
        lock = _LOCKS.pop(str(out), None)
        if lock is not None:
            lock.release()


def main(overrides=None) -> dict | None:
    """Runs the recipe with command-line style ``overrides`` (for tests and scripts)."""
    from torchrl_teleop.train_config import compose_config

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
    cli()
