"""Run folders: what state a training run's folder is in, a lock that keeps two processes
out of one folder, and the clean-up of what a killed write left behind.

A folder is ``done`` once its final evaluation ``eval.json`` exists, ``partial`` while it
holds a ``checkpoint.pt`` (the frames it reached are read from the metrics), and ``empty``
otherwise.

Example:
    >>> import tempfile, pathlib
    >>> from torchrl_teleop.run_folder import RunLock, folder_state
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> folder_state(d)
    ('empty', 0)
    >>> with RunLock(d) as lock:
    ...     lock.acquired, RunLock(d).acquire()
    (True, False)
"""

from __future__ import annotations

import csv
import fcntl
import json
import os
from pathlib import Path

#: The files a training run writes (everything else in its folder is left alone).
RUN_FILES = ("config.yaml", "metrics.csv", "train_metrics.csv", "checkpoint.pt", "policy.pt", "policy_best.pt",
             "eval.json")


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
        obj = json.loads(path.read_text())
    except FileNotFoundError:
        raise
    except (ValueError, UnicodeDecodeError) as e:
        raise ValueError(f"{path} is not valid JSON ({e}); remove it (and rerun) to evaluate the run again") from None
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
    return any((path / name).exists() for name in RUN_FILES) or (path / "snapshots").is_dir()


def remove_temporaries(path) -> list[Path]:
    """Removes the temporaries of atomic writes that a kill interrupted (``.NAME.*.tmp``)."""
    path = Path(path)
    gone = []
    for p in list(path.glob(".*.tmp")) + list((path / "snapshots").glob(".*.tmp")):
        p.unlink(missing_ok=True)
        gone.append(p)
    return gone


def clear_run(path) -> None:
    """Removes a run's files (for ``run.if_exists=overwrite``), snapshots included."""
    path = Path(path)
    for name in RUN_FILES:
        (path / name).unlink(missing_ok=True)
    snaps = path / "snapshots"
    if snaps.is_dir():
        for p in snaps.glob("policy_*.pt"):
            p.unlink()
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
        self.fd = os.open(self.path / ".lock", os.O_RDWR | os.O_CREAT, 0o666)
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
