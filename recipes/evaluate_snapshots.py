"""Re-evaluate every policy snapshot of one or more runs on many held-out episodes.

    python recipes/evaluate_snapshots.py runs/bsac-d6-s0 runs/sacas-d6-s0 --episodes 100 --seed 2026

The training's own periodic evaluation uses 20 episodes (cheap, noisy). This evaluates
``RUN/snapshots/policy_<frames>.pt`` with ``--episodes`` deterministic episodes under the
delay stored in each file and writes ``RUN/snapshot_eval.csv`` (frames, success_rate,
steps_mean, steps_std, return_mean, episodes, seed), atomically;
``recipes/paper/plot_curves.py`` plots it when present.
"""

from __future__ import annotations

import argparse
import csv
import io
from pathlib import Path

import torch
from tqdm import tqdm

from torchrl_teleop.env_factory import DelayConfig

from torchrl_teleop.evaluation import evaluate

from torchrl_teleop.files import atomic_write_bytes

from torchrl_teleop.policies import load_policy

FIELDS = ["frames", "success_rate", "steps_mean", "steps_std", "return_mean", "episodes", "seed"]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", type=Path, help='run folders whose snapshots/ to evaluate')
    p.add_argument("--episodes", type=int, default=100, help='deterministic episodes per snapshot')
    p.add_argument("--seed", type=int, default=2026, help="the episodes' seed")
    p.add_argument("--max-frames", type=int, default=None, help="skip snapshots after this many frames")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    for run in args.runs:
        snaps = sorted((run / "snapshots").glob("policy_*.pt"))
        if args.max_frames is not None:
            snaps = [s for s in snaps if int(s.stem.split("_")[1]) <= args.max_frames]
        if not snaps:
            raise ValueError(f"{run} has no snapshots/policy_*.pt")
        rows = []
        for snap in tqdm(snaps, desc=str(run)):
            actor, meta = load_policy(snap)
            res = evaluate(actor, DelayConfig(**meta["delay"]), meta["algorithm"], episodes=args.episodes,
                           seed=args.seed, env_kwargs=meta.get("env_kwargs") or None)
            rows.append({"frames": int(snap.stem.split("_")[1]), **{k: res[k] for k in FIELDS[1:]}})
            buf = io.StringIO()
            w = csv.DictWriter(buf, fieldnames=FIELDS)
            w.writeheader()
            w.writerows(rows)
            atomic_write_bytes(run / "snapshot_eval.csv", buf.getvalue().encode())
        best = max(rows, key=lambda r: (r["success_rate"], -r["frames"]))
        print(f"{run}: best {best['success_rate']:.2f} at {best['frames']} frames; "
              + ", ".join(f"{r['frames'] // 1000}k:{r['success_rate']:.2f}" for r in rows))


if __name__ == "__main__":
    main()
