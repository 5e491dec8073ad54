"""Evaluate trained policies with a held-out seed and write a markdown results table.

    python recipes/paper/results_table.py results/bsac_d6_policy.pt results/sacas_d6_policy.pt ... \
        --runs runs/bsac-d6-s0 runs/sacas-d6-s0 ... --episodes 100 --seed 777 --out results/table_d6.md

Each row gives the policy, the algorithm, the delay, the training seed, the env steps and
wall-clock time of its training (read from the run's metrics.csv), the success rate and the
steps (mean +/- std) over ``--episodes`` deterministic episodes, beside the paper's value,
and the command that reproduces the number. The header records the commit.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import torch

from torchrl_teleop._paper import FIG5_SUCCESS as PAPER
from torchrl_teleop.algorithms import display_label
from torchrl_teleop.env_factory import DelayConfig
from torchrl_teleop.evaluation import evaluate
from torchrl_teleop.files import atomic_write_bytes, git_commit
from torchrl_teleop.policies import load_policy
from torchrl_teleop.scenarios import HELD_OUT_SEED
from torchrl_teleop.trainers.run_folder import METRICS_FILE


def training_info(run: Path | None, frames: int | None):
    """(env steps, wall-clock minutes) of the training up to ``frames`` from metrics.csv."""
    if run is None or not (run / METRICS_FILE).exists():
        return frames, None
    rows = list(csv.DictReader(open(run / METRICS_FILE)))
    if frames is not None:
        rows = [r for r in rows if int(r["frames"]) <= frames] or rows[:1]
    last = rows[-1]
    return int(last["frames"]), float(last["wall_s"]) / 60


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("policies", nargs="+", type=Path, help='policy files, one row each')
    p.add_argument("--runs", nargs="*", type=Path, default=None, help="the run folder of each policy (same order)")
    p.add_argument("--episodes", type=int, default=100, help='deterministic episodes per policy')
    p.add_argument("--seed", type=int, default=777, help=f"the episodes' seed (held out: {HELD_OUT_SEED})")
    p.add_argument("--out", required=True, help='the markdown table to write')
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    runs = args.runs or [None] * len(args.policies)
    if len(runs) != len(args.policies):
        raise ValueError(f"--runs has {len(runs)} entries for {len(args.policies)} policies")
    lines = [
        "| algorithm | policy | delay | train seed | env steps | train wall-clock | success rate (ours) | steps (ours) | success rate (paper) | command |",
        "| --- | --- | --- | ---: | ---: | ---: | ---: | ---: | --- | --- |",
    ]
    for pol, run in zip(args.policies, runs):
        actor, meta = load_policy(pol)
        delay = DelayConfig(**meta["delay"])
        res = evaluate(actor, delay, meta["algorithm"], episodes=args.episodes, seed=args.seed)
        steps, minutes = training_info(run, meta.get("frames"))
        cmd = f"`python recipes/evaluate.py {pol} --episodes {args.episodes} --seed {args.seed}`"
        lines.append(
            f"| {display_label(meta['algorithm'])} | `{pol}` | {'none (delay-free)' if meta['algorithm'] == 'sac' else delay.describe()} | {meta.get('seed', '?')} | "
            f"{steps:,} | {'' if minutes is None else f'{minutes:.1f} min'} | {res['success_rate']:.2f} | "
            f"{res['steps_mean']:.1f} +/- {res['steps_std']:.1f} | {PAPER.get(meta['algorithm'], '')} | {cmd} |"
        )
        print(lines[-1], file=sys.stderr)
    header = (
        f"Made by `python recipes/paper/results_table.py {' '.join(map(str, args.policies))}"
        f"{' --runs ' + ' '.join(map(str, runs)) if args.runs else ''} --episodes {args.episodes} --seed {args.seed} --out {args.out}`"
        f" at commit {git_commit()}; {args.episodes} deterministic episodes, evaluation seed {args.seed} (not used in training or tuning).\n\n"
    )
    atomic_write_bytes(args.out, (header + "\n".join(lines) + "\n").encode())
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
