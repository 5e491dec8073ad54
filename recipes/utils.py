"""What the scripts under recipes/ share (not part of the library's wheel).

- :func:`git_commit`: the commit a result was made with, for its provenance line;
  :func:`repo_relative`: a file's path as the result records it (relative to its checkout);
- the training recipe's plumbing (``bsac_freefloating.py`` holds the loop): the run
  folder (overrides on a stored config, :func:`prepare`: resume, skip or refuse, with
  the folder's lock), csv logs and logger back ends, checkpoints (load, check,
  apply), the memory check, the best-policy restore and the actor's warm start.

A script imports it with ``recipes/`` on ``sys.path`` (as ``python recipes/x.py``
has; the scripts that may be loaded from elsewhere insert it themselves).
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

import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict

from torchrl_teleop.scenarios import parse_scenario
from torchrl_teleop.experiment import POLICY_KEY, atomic_write_bytes
from torchrl_teleop.policies import check_tensors

# the recipes' own modules (run_folder, train_config, utils) sit beside this file
sys.path.insert(0, str(Path(__file__).resolve().parent))
from run_folder import (
    RunLock,
    check_own_folders,
    clear_run,
    has_run,
    read_json,
    remove_temporaries,
    snapshots,
)
from train_config import (
    learning_differences,
    load_run_config,
    run_dir,
    scenario,
    validate,
)

import subprocess

ROOT = Path(__file__).resolve().parents[1]


def repo_relative(path) -> str:
    """``path`` relative to the git checkout that holds it (the folder with ``.git``), so that a
    result names its files the same on every machine; unchanged when it is relative already or
    lies outside any checkout.

    >>> repo_relative(ROOT / "results" / "long_delay")
    'results/long_delay'
    >>> repo_relative("results/x.pt"), repo_relative("/nonexistent/x.pt")
    ('results/x.pt', '/nonexistent/x.pt')
    """
    p = Path(path)
    if not p.is_absolute():
        return str(path)
    for parent in p.parents:
        if (parent / ".git").exists():
            return p.relative_to(parent).as_posix()
    return str(path)


def git_commit(*paths: str) -> str:
    """HEAD's short hash, with ``" (<paths> modified since)"`` when the named paths
    (default: the library, ``torchrl_teleop``) differ from HEAD in the work tree;
    ``"unknown"`` outside a git checkout."""
    paths = paths or ("torchrl_teleop",)
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=ROOT,
                              check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", *paths], capture_output=True, text=True,
                               cwd=ROOT, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    what = "library" if paths == ("torchrl_teleop",) else ", ".join(paths)
    return head + (f" ({what} modified since)" if dirty else "")


# ================================================================ run folder
def apply_overrides(stored: DictConfig, overrides) -> DictConfig:
    """``stored`` with command-line overrides (``key=value``; ``delay=<scenario>``) applied,
    parsed by Hydra's own override grammar (the values typed as on the command line)."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    new = OmegaConf.merge(stored, {})
    for o in OverridesParser.create().parse_overrides(list(overrides)):
        key = o.key_or_group
        if key.startswith("hydra") or key == "run.resume" or o.is_delete():
            continue
        if key == "delay":
            new.delay = OmegaConf.structured(scenario(*parse_scenario(str(o.value()), arg="delay")))
        else:
            OmegaConf.update(new, key, o.value(), merge=True)
    return new


def prepare(cfg: DictConfig, overrides=()) -> tuple[DictConfig, Path, bool, RunLock] | None:
    """Resolves the run folder and whether to resume: ``(cfg, out, resume, lock)``, the
    folder's lock held (the caller releases it). Returns None when there is nothing to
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
    return cfg, out, resume, lock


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
    if "actor_polyak" in ckpt:
        if not isinstance(ckpt["actor_polyak"], dict):
            raise ValueError(f"{path}: actor_polyak must be the averaged actor's state_dict")
        check_tensors(ckpt["actor_polyak"], path, "actor_polyak")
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
