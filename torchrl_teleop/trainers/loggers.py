"""The trainer's logs: the run folder's csv files (one row per evaluation in
``metrics.csv``, one every ``logger.train_every`` frames in ``train_metrics.csv``) and
torchrl's loggers (tensorboard, wandb, mlflow) under ``<run>/logs``, rebuilt from the csv
rows at every start and resume.

Example:
    >>> import tempfile, pathlib
    >>> from torchrl_teleop.trainers.loggers import CsvLog
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "metrics.csv"
    >>> log = CsvLog(p, ["frames", "eval_success"], keep_until=None)
    >>> log.log({"frames": 100, "eval_success": 0.5})
    {'frames': 100, 'eval_success': '0.5'}
    >>> CsvLog(p, ["frames", "eval_success"], keep_until=50).rows
    []
"""

from __future__ import annotations

import csv
import io
import os
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from torchrl_teleop.files import atomic_write_bytes

__all__ = ["EVAL_COLUMNS", "TRAIN_COLUMNS", "CsvLog", "close_logger", "log_scalars", "make_logger", "replay_logs"]

#: The columns of ``metrics.csv`` (a loss of its own adds its other terms after them).
EVAL_COLUMNS = ["frames", "updates", "wall_s", "fps", "ups", "train_return", "train_success", "eval_success",
                "eval_steps", "eval_return", "eval_collision", "loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy"]
#: The columns of ``train_metrics.csv``.
TRAIN_COLUMNS = ["frames", "updates", "wall_s", "fps", "ups", "train_return", "train_success", "train_length", "episodes",
                 "loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy"]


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
