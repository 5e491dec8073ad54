"""Bitwise A/B of the recipe's learning between two checkouts.

Runs ``recipes/bsac_freefloating.py`` from each checkout (its own code on PYTHONPATH, the
same Python) for 600 frames per algorithm, fresh and resumed (300 frames, then the budget
raised to 600 and the run resumed from its checkpoint), and compares ``metrics.csv`` and
``train_metrics.csv`` row by row in every column but the wall clock ones (``wall_s``,
``fps``, ``ups``), plus ``eval.json``'s success/steps/return and the final policy weights.
A restructuring that keeps the learning prints ``same`` on every line. Against a checkout
from before the recipe's defaults became the faster learner (n-step targets, LayerNorm
critics, lr 1e-3), pin the paper's learner on this side with
``--b-extra optim.n_step=1,network.layer_norm=false,optim.lr=0.0003``.

    python benchmarks/learning_ab.py --a /path/to/base_checkout --b . --algorithms bsac,sacas,mapping
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from torchrl_teleop.trainers.run_folder import EVAL_FILE, METRICS_FILE, POLICY_FILE, TRAIN_METRICS_FILE

WALL = {"wall_s", "fps", "ups"}
SMALL = ["env.num_envs=2", "collector.frames_per_batch=50", "collector.init_random_frames=200", "optim.batch_size=32",
         "network.hidden=32", "eval.every=200", "eval.episodes=2", "eval.final_episodes=2", "run.checkpoint_every=100",
         "buffer.size=1000", "logger.train_every=100", "run.threads=1"]


def _run(checkout: Path, overrides: list[str]) -> None:
    env = dict(os.environ, PYTHONPATH=str(checkout), MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"),
               OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    cmd = [sys.executable, str(checkout / "recipes" / "bsac_freefloating.py"), *SMALL, *overrides]
    proc = subprocess.run(cmd, cwd=checkout, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"{checkout}: {' '.join(overrides)} failed (rc {proc.returncode}):\n{proc.stderr[-3000:]}")


def train(checkout: Path, out: Path, algorithm: str, resumed: bool, extra: list[str]) -> Path:
    base = [f"algorithm={algorithm}", f"run.out_dir={out}", *extra]
    if resumed:
        _run(checkout, [*base, "collector.total_frames=300"])
        _run(checkout, [*base, "collector.total_frames=600", "run.if_exists=resume"])
    else:
        _run(checkout, [*base, "collector.total_frames=600"])
    return out


def _rows(path: Path) -> list[dict]:
    with path.open() as f:
        return [{k: v for k, v in r.items() if k not in WALL} for r in csv.DictReader(f)]


def compare(a: Path, b: Path) -> list[str]:
    """The differences between two run folders (empty: the same learning)."""
    import torch

    from torchrl_teleop.policies import load_policy

    diffs = []
    for name in (METRICS_FILE, TRAIN_METRICS_FILE):
        ra, rb = _rows(a / name), _rows(b / name)
        if len(ra) != len(rb):
            diffs.append(f"{name}: {len(ra)} rows against {len(rb)}")
        for i, (x, y) in enumerate(zip(ra, rb)):
            bad = sorted(k for k in set(x) | set(y) if x.get(k) != y.get(k))
            if bad:
                diffs.append(f"{name} row {i}: {', '.join(bad)} differ")
                break
    ea, eb = (json.loads((p / EVAL_FILE).read_text()) for p in (a, b))
    for k in ("success_rate", "steps_mean", "return_mean"):
        if ea.get(k) != eb.get(k):
            diffs.append(f"{EVAL_FILE} {k}: {ea.get(k)} against {eb.get(k)}")
    sa, sb = (load_policy(p / POLICY_FILE)[0].state_dict() for p in (a, b))
    if set(sa) != set(sb) or any(not torch.equal(sa[k], sb[k]) for k in sa):
        diffs.append(f"{POLICY_FILE} weights differ")
    return diffs


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--a", type=Path, required=True, help="the base checkout (the learning to keep)")
    p.add_argument("--b", type=Path, default=Path("."), help="the changed checkout (default: this one)")
    p.add_argument("--algorithms", default="bsac,sacas,mapping")
    p.add_argument("--extra", default="", help="more overrides for every run, comma-separated")
    p.add_argument("--b-extra", default="", help="overrides for the --b runs only, comma-separated (e.g. "
                   "optim.n_step=1,network.layer_norm=false,optim.lr=0.0003: the paper's learner, against a "
                   "checkout from before the recipe's defaults became the faster one)")
    args = p.parse_args(argv)
    algos = [x for x in args.algorithms.split(",") if x]
    extra = [x for x in args.extra.split(",") if x]
    b_extra = extra + [x for x in args.b_extra.split(",") if x]
    failed = 0
    with tempfile.TemporaryDirectory() as tmp:
        print(f"{'algorithm':<10} {'run':<8} result")
        for algo in algos:
            for resumed in (False, True):
                kind = "resumed" if resumed else "fresh"
                ra = train(args.a.resolve(), Path(tmp) / f"a-{algo}-{kind}", algo, resumed, extra)
                rb = train(args.b.resolve(), Path(tmp) / f"b-{algo}-{kind}", algo, resumed, b_extra)
                diffs = compare(ra, rb)
                failed += bool(diffs)
                print(f"{algo:<10} {kind:<8} {'same' if not diffs else '; '.join(diffs)}", flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
