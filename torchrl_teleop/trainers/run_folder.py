"""Run folders: their layout (one owner of the file names), what state a training run's
folder is in, a lock that keeps two processes out of one folder, the clean-up of what a
killed write left behind, and :func:`prepare` (resume, skip or refuse a folder).

A folder is ``done`` once its final evaluation ``eval.json`` exists, ``partial`` while it
holds a ``checkpoint.pt`` (the frames it reached are read from the metrics), and ``empty``
otherwise.

Example:
    >>> import tempfile, pathlib
    >>> from torchrl_teleop.trainers.run_folder import RunLock, folder_state
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> folder_state(d)
    ('empty', 0)
    >>> with RunLock(d) as lock:
    ...     lock.acquired, RunLock(d).acquire()
    (True, False)
"""

from __future__ import annotations

import csv
import errno
import fcntl
import json
import os
import re
import shutil
import sys
import threading
import time
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from torchrl_teleop.files import atomic_write_bytes

#: The resolved config of the run.
CONFIG_FILE = "config.yaml"
#: A row per periodic evaluation.
METRICS_FILE = "metrics.csv"
#: A row every ``logger.train_every`` frames.
TRAIN_METRICS_FILE = "train_metrics.csv"
#: The trainer's checkpoint (:mod:`torchrl_teleop.trainers.checkpoint`).
CHECKPOINT_FILE = "checkpoint.pt"
#: The latest policy.
POLICY_FILE = "policy.pt"
#: The policy of the best periodic evaluation so far.
BEST_POLICY_FILE = "policy_best.pt"
#: The final evaluation on the held-out seed; its presence marks a finished run.
EVAL_FILE = "eval.json"
#: The files a training run writes (everything else in its folder is left alone).
RUN_FILES = (CONFIG_FILE, METRICS_FILE, TRAIN_METRICS_FILE, CHECKPOINT_FILE, POLICY_FILE, BEST_POLICY_FILE, EVAL_FILE)
#: The policy at every evaluation (``snapshots/policy_<frames>.pt``).
SNAPSHOT_DIR = "snapshots"
#: The logger backend's files (tensorboard, wandb, mlflow).
LOG_DIR = "logs"
#: The folders a training run writes.
RUN_DIRS = (SNAPSHOT_DIR, LOG_DIR)
#: The largest JSON file of a run folder that is read (an eval.json is a few kB).
MAX_JSON_BYTES = 16 << 20
_SNAPSHOT = re.compile(r"policy_(\d{1,12})\.pt")


def cell_name(path) -> tuple[str, int] | None:
    """``(algorithm, seed)`` of a grid cell folder named ``<algorithm>-s<seed>`` (``bsac-dr-s1``:
    ``("bsac-dr", 1)``); None for a folder of another name.

    Example:
        >>> cell_name("results/long_delay/c-32/bsac-dr-s1"), cell_name("results/long_delay/c-32/plots")
        (('bsac-dr', 1), None)
    """
    algorithm, _, seed = Path(path).name.rpartition("-s")
    return (algorithm, int(seed)) if algorithm and seed.isdigit() else None


def folder_state(path) -> tuple[str, int]:
    """``("done" | "partial" | "empty", frames)`` of a run folder."""
    path = Path(path)
    frames = last_logged_frames(path / METRICS_FILE)
    if (path / EVAL_FILE).exists():
        return "done", frames
    if (path / CHECKPOINT_FILE).exists():
        return "partial", frames
    return "empty", 0


def read_json(path) -> dict:
    """A JSON file of a run folder; a corrupt one is a ValueError naming it."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_JSON_BYTES + 1)
        if len(raw) > MAX_JSON_BYTES:
            raise ValueError(f"larger than {MAX_JSON_BYTES} bytes")
        obj = json.loads(raw.decode("utf-8"))
    except FileNotFoundError:
        raise
    except (ValueError, UnicodeDecodeError, RecursionError) as e:
        raise ValueError(f"{path} is not valid JSON ({str(e)[:200] or type(e).__name__}); remove it (and rerun) to "
                         "evaluate the run again") from None
    if not isinstance(obj, dict):
        raise ValueError(f"{path} holds no JSON object")
    return obj


def last_logged_frames(metrics_csv) -> int:
    """The frames column of the last row of a metrics file (0 when there is none)."""
    try:
        with open(metrics_csv, newline="") as f:
            rows = list(csv.DictReader(f))
        return int(float(rows[-1]["frames"])) if rows else 0
    except (FileNotFoundError, KeyError, ValueError, IndexError):
        return 0


#: The columns of a metrics file that make learning curves (:func:`read_run`).
CURVE_COLUMNS = ("eval_success", "eval_return", "eval_collision")


def describe_run(run) -> str:
    """What a run folder's stored config says about it, briefly (``bsac, d=6, xi_o=3``):
    its ``config.yaml``, or the ``config.json`` of the earlier argparse recipe; "" when it
    has neither."""
    run = Path(run)
    if (run / CONFIG_FILE).exists():
        cfg = OmegaConf.to_container(OmegaConf.load(run / CONFIG_FILE))
        delay, env = cfg.get("delay") or {}, cfg.get("env") or {}
        algorithm, total, jitter = cfg.get("algorithm"), delay.get("total"), delay.get("obs_jitter") or 0
        obstacles = env.get("obstacles")
    elif (run / "config.json").exists():  # the argparse recipe's runs
        cfg = json.loads((run / "config.json").read_text())
        algorithm, total, jitter, obstacles = cfg.get("algorithm"), cfg.get("delay"), cfg.get("obs_jitter") or 0, cfg.get("obstacles")
    else:
        return ""
    parts = [str(algorithm)] + ([] if algorithm == "sac" or total is None else [f"d={total}"])
    parts += [f"xi_o={jitter}"] if jitter and algorithm != "sac" else []
    parts += ["obstacles"] if obstacles else []
    return ", ".join(parts)


def read_run(run) -> dict:
    """``{"run", "label", "frames", <curve columns>}`` of one run folder's metrics file: a
    list per column of :data:`CURVE_COLUMNS` that the file fills (NaN where a row leaves it
    empty), the label the folder's name and :func:`describe_run`. A folder without a metrics
    file is a FileNotFoundError naming it.

    Example:
        >>> import tempfile, pathlib
        >>> d = pathlib.Path(tempfile.mkdtemp())
        >>> _ = (d / METRICS_FILE).write_text("frames,eval_return,eval_success\\n1000,-5.0,0.5\\n")
        >>> r = read_run(d)
        >>> r["frames"], r["eval_success"], "eval_collision" in r
        ([1000], [0.5], False)
    """
    run = Path(run)
    path = run / METRICS_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{run}: no {METRICS_FILE} (a run folder written by recipes/bsac_freefloating.py)")
    with open(path, newline="") as f:
        rows = [r for r in csv.DictReader(f) if r.get("frames")]
    out = {"run": str(run), "label": run.name + (f" ({d})" if (d := describe_run(run)) else ""),
           "frames": [int(float(r["frames"])) for r in rows]}
    for key in CURVE_COLUMNS:
        if rows and rows[0].get(key, "") != "":
            out[key] = [float(r[key]) if r.get(key, "") != "" else float("nan") for r in rows]
    return out


def has_run(path) -> bool:
    """Whether ``path`` holds files of a training run."""
    path = Path(path)
    return any((path / name).exists() for name in RUN_FILES) or any((path / d).is_dir() for d in RUN_DIRS)


def check_own_folders(path) -> None:
    """Refuses a run folder whose ``snapshots/`` or ``logs/`` is a symbolic link or not a
    folder (a ValueError naming it): the run writes and deletes files in them, and through
    a link that would happen outside the run folder. Call it before anything is written."""
    path = Path(path)
    for name in RUN_DIRS:
        p = path / name
        if p.is_symlink():
            raise ValueError(f"{p} is a symbolic link (to {os.readlink(p)!r}); a run writes and deletes files in its "
                             f"{name}/ folder, which must be a real folder inside the run: remove the link")
        if p.exists() and not p.is_dir():
            raise ValueError(f"{p} is not a folder; a run keeps its {name} there: remove or rename it")
    lock = path / ".lock"
    if lock.is_symlink():
        raise ValueError(f"{lock} is a symbolic link; the run's lock must be a plain file inside the run: remove it")


def snapshots(path) -> dict[int, Path]:
    """The policy snapshots of a run folder, ``{frames: snapshots/policy_<frames>.pt}``;
    other files in ``snapshots/`` are ignored."""
    snaps = Path(path) / SNAPSHOT_DIR
    if not snaps.is_dir() or snaps.is_symlink():
        return {}
    out = {}
    for p in snaps.iterdir():
        m = _SNAPSHOT.fullmatch(p.name)
        if m and not p.is_dir():
            out[int(m.group(1))] = p
    return out


def remove_temporaries(path) -> list[Path]:
    """Removes the temporaries of atomic writes that a kill interrupted (``.NAME.*.tmp``),
    in the run folder and its own ``snapshots/`` (never through a link)."""
    path = Path(path)
    gone = []
    snaps = path / SNAPSHOT_DIR
    found = list(path.glob(".*.tmp"))
    if snaps.is_dir() and not snaps.is_symlink():
        found += list(snaps.glob(".*.tmp"))
    for p in found:
        if p.is_dir() and not p.is_symlink():
            continue
        p.unlink(missing_ok=True)
        gone.append(p)
    return gone


def clear_logs(path) -> None:
    """Removes the run's ``logs/`` folder (the logger backend's files), never following a
    link: a ``logs`` link is refused by :func:`check_own_folders` before this runs, and
    links inside are removed, not followed."""
    logs = Path(path) / LOG_DIR
    if logs.is_symlink():
        raise ValueError(f"{logs} is a symbolic link; refusing to delete through it")
    if logs.is_dir():
        shutil.rmtree(logs)
    elif logs.exists():
        logs.unlink()


def clear_run(path) -> None:
    """Removes a run's files (for ``run.if_exists=overwrite``), snapshots and logs included
    (never through a link: see :func:`check_own_folders`)."""
    path = Path(path)
    check_own_folders(path)
    for name in RUN_FILES:
        (path / name).unlink(missing_ok=True)
    snaps = path / SNAPSHOT_DIR
    if snaps.is_dir():
        for p in snaps.glob("policy_*.pt"):
            if not (p.is_dir() and not p.is_symlink()):
                p.unlink()
    clear_logs(path)
    remove_temporaries(path)


class RunLock:
    """An exclusive, non-blocking lock on a run folder (``.lock``, released when the
    process ends, however it ends)."""

    def __init__(self, path):
        self.path = Path(path)
        self.fd = None
        self.acquired = False

    def acquire(self) -> bool:
        self.path.mkdir(parents=True, exist_ok=True)
        try:
            # O_NOFOLLOW: a .lock that is a link (dangling or not) is refused, never followed
            # to create or lock a file outside the run folder.
            self.fd = os.open(self.path / ".lock", os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o666)
        except OSError as e:
            if e.errno == errno.ELOOP or (self.path / ".lock").is_symlink():
                raise ValueError(f"{self.path / '.lock'} is a symbolic link; the run's lock must be a plain file "
                                 "inside the run folder: remove it") from None
            raise
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(self.fd)
            self.fd = None
            return False
        self.acquired = True
        return True

    def release(self) -> None:
        if self.fd is not None:
            fcntl.flock(self.fd, fcntl.LOCK_UN)
            os.close(self.fd)
            self.fd = None
        self.acquired = False

    def __enter__(self):
        self.acquire()
        return self

    def __exit__(self, *exc):
        self.release()


def snapshot_path(path, frames: int) -> Path:
    """``snapshots/policy_<frames>.pt`` of a run folder (the name :func:`snapshots` reads)."""
    return Path(path) / SNAPSHOT_DIR / f"policy_{frames:08d}.pt"


def restore_best(out: Path, rows: list, score: str = "eval_success") -> None:
    """``policy_best.pt`` after a resume: the snapshot of the best evaluation among the
    kept rows (the last of equal ones, as in training), or none. ``score``: the column
    that ranks them (``eval_return`` on an env without success)."""
    best = out / BEST_POLICY_FILE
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


def apply_overrides(stored: DictConfig, overrides) -> DictConfig:
    """``stored`` with command-line overrides (``key=value``; ``delay=<scenario>``) applied,
    parsed by Hydra's own override grammar (the values typed as on the command line)."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    from torchrl_teleop.scenarios import scenario
    from torchrl_teleop.trainers.config import delay_section

    new = OmegaConf.merge(stored, {})
    for o in OverridesParser.create().parse_overrides(list(overrides)):
        key = o.key_or_group
        if key.startswith("hydra") or key == "run.resume" or o.is_delete():
            continue
        if key == "delay":
            new.delay = OmegaConf.structured(delay_section(scenario(str(o.value()), arg="delay")))
        else:
            OmegaConf.update(new, key, o.value(), merge=True)
    return new


def prepare(cfg: DictConfig, overrides=()) -> tuple[DictConfig, Path, bool, RunLock] | None:
    """Resolves the run folder and whether to resume: ``(cfg, out, resume, lock)``, the
    folder's lock held (the caller releases it). Returns None when there is nothing to
    do (finished, or another process holds the folder). Nothing is written before every
    check has passed."""
    from torchrl_teleop.trainers.config import learning_differences, load_run_config, run_dir, validate

    resume = False
    if cfg.run.resume:
        out = Path(cfg.run.resume)
        if not (out / CHECKPOINT_FILE).exists():
            raise FileNotFoundError(f"run.resume={out}: no checkpoint.pt there, so there is nothing to resume "
                                    f"(train it afresh with run.out_dir={out})")
        check_own_folders(out)
        stored = load_run_config(out / CONFIG_FILE)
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
    from torchrl_teleop.trainers.config import learning_differences, load_run_config

    remove_temporaries(out)
    if resume and (out / EVAL_FILE).exists():
        # run.resume=DIR on a finished run: nothing to do unless the budget grew.
        done = read_json(out / EVAL_FILE).get("frames")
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
            if (out / CONFIG_FILE).exists():
                stored = load_run_config(out / CONFIG_FILE)
                bad = learning_differences(stored, cfg) + fixed_run_keys(stored, cfg)
                if bad:
                    lock.release()
                    raise ValueError(f"{out} holds a run with another configuration ({bad}); refusing to mix them")
            if (out / EVAL_FILE).exists():
                print(f"{out}: finished (eval.json exists); skipped")
                lock.release()
                return None
            if (out / CHECKPOINT_FILE).exists():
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
