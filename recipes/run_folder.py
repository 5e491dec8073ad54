"""Run folders: what state a training run's folder is in, a lock that keeps two processes
out of one folder, and the clean-up of what a killed write left behind.

A folder is ``done`` once its final evaluation ``eval.json`` exists, ``partial`` while it
holds a ``checkpoint.pt`` (the frames it reached are read from the metrics), and ``empty``
otherwise.

Example:
    >>> import tempfile, pathlib
    >>> from run_folder import RunLock, folder_state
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
from pathlib import Path

#: The files a training run writes (everything else in its folder is left alone).
RUN_FILES = ("config.yaml", "metrics.csv", "train_metrics.csv", "checkpoint.pt", "policy.pt", "policy_best.pt",
             "eval.json")
#: The folders a training run writes: the policy at every evaluation, and the logger
#: backend's files (tensorboard, wandb, mlflow).
RUN_DIRS = ("snapshots", "logs")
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
    frames = last_logged_frames(path / "metrics.csv")
    if (path / "eval.json").exists():
        return "done", frames
    if (path / "checkpoint.pt").exists():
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
    snaps = Path(path) / "snapshots"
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
    snaps = path / "snapshots"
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
    logs = Path(path) / "logs"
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
    snaps = path / "snapshots"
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
