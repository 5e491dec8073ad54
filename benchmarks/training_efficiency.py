"""Env steps and wall clock to the first held-out >= 0.95 policy, per training variant,
measured side by side on one machine (issue 24's benchmark).

    python benchmarks/training_efficiency.py --out runs/efficiency                    # c-6, c-8, seeds 0-2 (results/efficiency/<benchmark>/ holds the committed ones)
    python benchmarks/training_efficiency.py --out /tmp/eff --scenarios c-6 --seeds 0 --variants paper nstep3

Each variant trains its (scenario, seed) runs one after another, the variants at the same
time, one process per variant at one thread each (so that they share the machine's load;
a variant whose runs are shorter finishes first, and the others then run alone, which
favours them), through the training recipe
(``recipes/bsac_freefloating.py``) with a periodic evaluation and a policy snapshot every
``--every`` frames. Every snapshot is then evaluated on 100 held-out episodes (seed 31337,
the recipe's final-evaluation seed, never used in training). Per run the table gives:

- ``steps@0.95``: the env steps of the first snapshot with held-out success >= 0.95
  (``-`` if none), and ``wall@0.95`` the training's wall clock at that snapshot;
- ``final``: held-out success at the run's last snapshot;
- ``relapse``: the lowest periodic-evaluation success after the first >= 0.95 one (the
  no-relapse rule asks for >= 0.90).

The summary gives per variant the worst seed's steps@0.95, the mean wall@0.95, and
cells per machine-hour (``3600 / mean wall@0.95``, one core per run), and, for the runs that
``paper`` trained too (same scenario and seed), the ratio of each variant's wall clock to
paper's, to the first 0.95 and for the whole run (the A/B). Runs resume and
finished runs are skipped, so the benchmark can be stopped and started again. The CPU
model, the threads and the load average are printed with the table and stored in
``<out>/efficiency.json``; ``<out>/efficiency.md`` holds the table.
"""

from __future__ import annotations

import argparse
import csv
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

from torchrl_teleop.files import cpu_model
from torchrl_teleop.scenarios import HELD_OUT_SEED
from torchrl_teleop.trainers.run_folder import EVAL_FILE, METRICS_FILE

ROOT = Path(__file__).resolve().parents[1]

#: The training variants: recipe overrides on top of the recipe's defaults.
VARIANTS = {
    # the recipe's defaults (the paper's SAC settings), 80k env steps
    "paper": ["collector.total_frames=80000"],
    # 3-step targets, LayerNorm critics, learning rate 1e-3, entropy target -6 (-2 dim(A)), 40k env steps
    "nstep3": ["collector.total_frames=40000", "optim.n_step=3", "network.layer_norm=true", "optim.lr=0.001",
             "optim.target_entropy=-6"],
    # the same with the default entropy target -dim(A) = -3 (measured first; kept for the record)
    "nstep3_te3": ["collector.total_frames=40000", "optim.n_step=3", "network.layer_norm=true", "optim.lr=0.001"],
    # nstep3 with the temperature starting at 0.1 instead of 1.0 (probed on an AMD EPYC; kept for the record)
    "nstep3_a01": ["collector.total_frames=40000", "optim.n_step=3", "network.layer_norm=true", "optim.lr=0.001",
                 "optim.target_entropy=-6", "optim.alpha_init=0.1"],
    # CrossQ (Bhatt et al., ICLR 2024): batch-normalised critics without target networks, the
    # actor every 3rd update, Adam beta1 0.5, learning rate 1e-3; one-step targets, 40k env steps
    "crossq": ["collector.total_frames=40000", "optim.crossq=true", "optim.actor_every=3", "optim.adam_beta1=0.5",
               "optim.lr=0.001"],
    # crossq, evaluating and shipping a Polyak average of the actor (rho 0.999 per update)
    "crossq_polyak": ["collector.total_frames=40000", "optim.crossq=true", "optim.actor_every=3", "optim.adam_beta1=0.5",
                 "optim.lr=0.001", "optim.actor_polyak=0.999"],
    # crossq with the actor's learning rate at 3e-4 (the critic's stays 1e-3)
    "crossq_alr": ["collector.total_frames=40000", "optim.crossq=true", "optim.actor_every=3", "optim.adam_beta1=0.5",
                   "optim.lr=0.001", "optim.actor_lr=0.0003"],
    # CrossQ's critics with nstep3's 3-step targets and entropy target -6
    "crossq_n3": ["collector.total_frames=40000", "optim.crossq=true", "optim.actor_every=3", "optim.adam_beta1=0.5",
                  "optim.lr=0.001", "optim.n_step=3", "optim.target_entropy=-6"],
}
HELD_OUT_EPISODES, TARGET, RELAPSE_FLOOR = 100, 0.95, 0.90


def _fmt(v, scale=1.0, digits=2) -> str:
    return "-" if v is None else f"{v / scale:.{digits if scale == 1.0 else 1}f}"


def run_dir(out: Path, variant: str, scenario: str, seed: int) -> Path:
    return out / variant / scenario / f"bsac-s{seed}"


def train_cmd(variant: str, scenario: str, seed: int, folder: Path, every: int, extra: list[str]) -> list[str]:
    return [sys.executable, str(ROOT / "recipes" / "bsac_freefloating.py"), f"delay={scenario}", f"seed={seed}",
            *VARIANTS[variant], *extra, f"eval.every={every}", f"run.checkpoint_every={every}", "run.threads=1",
            f"run.out_dir={folder}", "run.if_exists=resume"]


def eval_cmd(folder: Path) -> list[str]:
    return [sys.executable, str(ROOT / "recipes" / "evaluate_snapshots.py"), str(folder), "--episodes",
            str(HELD_OUT_EPISODES), "--seed", str(HELD_OUT_SEED)]


def train_queues(queues: dict[str, list[tuple[list[str], Path]]]) -> None:
    """Runs each variant's commands one after another, the variants' queues at the same
    time (one thread per run), each run logging to <folder>/train.log."""
    import threading

    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
           "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    failed = []

    def work(jobs):
        for cmd, folder in jobs:
            folder.mkdir(parents=True, exist_ok=True)
            print(f"training {folder}", flush=True)
            with open(folder / "train.log", "ab") as log:
                # the training, then the held-out evaluation of its snapshots, in this queue
                for c in (cmd, eval_cmd(folder)):
                    if subprocess.run(c, stdout=log, stderr=subprocess.STDOUT, env=env, cwd=ROOT).returncode != 0:
                        failed.append(str(folder))
                        return

    threads = [threading.Thread(target=work, args=(jobs,)) for jobs in queues.values() if jobs]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    if failed:
        raise RuntimeError(f"training failed in {failed}; see train.log there")


def held_out(folder: Path) -> dict[int, float]:
    """Held-out success of every snapshot (evaluated once, cached in snapshot_eval.csv)."""
    path = folder / "snapshot_eval.csv"
    snaps = sorted((folder / "snapshots").glob("policy_*.pt"))
    rows = list(csv.DictReader(path.open())) if path.exists() else []
    if len(rows) < len(snaps) or any(int(r["seed"]) != HELD_OUT_SEED for r in rows):
        subprocess.run(eval_cmd(folder), check=True, cwd=ROOT)
        rows = list(csv.DictReader(path.open()))
    return {int(r["frames"]): float(r["success_rate"]) for r in rows}


def summarize_run(folder: Path) -> dict:
    metrics = list(csv.DictReader((folder / METRICS_FILE).open()))
    wall = {int(r["frames"]): float(r["wall_s"]) for r in metrics}
    periodic = [(int(r["frames"]), float(r["eval_success"])) for r in metrics]
    ho = held_out(folder)
    first = next((f for f in sorted(ho) if ho[f] >= TARGET), None)
    first_periodic = next((i for i, (_, s) in enumerate(periodic) if s >= TARGET), None)
    relapse = None if first_periodic is None else min(s for _, s in periodic[first_periodic:])
    last = max(ho)
    return {"steps_at_target": first, "wall_at_target": None if first is None else wall[first],
            "final_held_out": ho[last], "final_frames": last, "wall_total": wall[max(wall)],
            "relapse_min": relapse, "held_out": {str(k): v for k, v in sorted(ho.items())}}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--out", type=Path, required=True, help="the folder of the runs and the results")
    p.add_argument("--scenarios", nargs="+", default=["c-6", "c-8"], help="delay scenarios (recipe delay=...)")
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2], help="training seeds")
    p.add_argument("--variants", nargs="+", default=["paper", "nstep3"], choices=list(VARIANTS),
                   help="variants trained side by side (see VARIANTS)")
    p.add_argument("--every", type=int, default=5000, help="frames between snapshots (and periodic evaluations)")
    p.add_argument("--report", action="store_true",
                   help="train nothing: the table of the runs that have finished (eval.json), as they stand")
    p.add_argument("--extra", nargs="*", default=[], help="recipe overrides for every run (e.g. collector.total_frames=2000)")
    args = p.parse_args(argv)
    if args.every < 1:
        raise ValueError(f"--every must be >= 1 (frames), got {args.every}")
    args.out.mkdir(parents=True, exist_ok=True)
    load_before = os.getloadavg()
    t0 = time.time()
    queues = {v: [(train_cmd(v, s, k, run_dir(args.out, v, s, k), args.every, args.extra), run_dir(args.out, v, s, k))
                  for s in args.scenarios for k in args.seeds if not (run_dir(args.out, v, s, k) / EVAL_FILE).exists()]
              for v in args.variants}
    if not args.report:
        train_queues(queues)
    def done(v, s, k):
        return (run_dir(args.out, v, s, k) / EVAL_FILE).exists()

    runs = {v: {s: {k: summarize_run(run_dir(args.out, v, s, k)) for k in args.seeds if done(v, s, k)}
                for s in args.scenarios} for v in args.variants}
    result = {"cpu": cpu_model(), "cores": os.cpu_count(), "threads_per_run": 1, "load_before": load_before,
              "load_after": os.getloadavg(), "wall_s": time.time() - t0, "variants": {v: VARIANTS[v] for v in args.variants},
              "extra": args.extra, "target": TARGET, "held_out": {"seed": HELD_OUT_SEED, "episodes": HELD_OUT_EPISODES},
              "runs": runs, "summary": {}}
    lines = [f"CPU: {result['cpu']} ({result['cores']} cores); one thread per run, the variants' queues "
             f"side by side; load average {load_before[0]:.2f} before, {result['load_after'][0]:.2f} after.", "",
             "| variant | scenario | seed | steps@0.95 | wall@0.95 (min) | final held-out | relapse (min periodic after 0.95) |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for v, by_s in runs.items():
        for s, by_k in by_s.items():
            for k, r in by_k.items():
                lines.append(f"| {v} | {s} | {k} | {r['steps_at_target'] or '-'} | {_fmt(r['wall_at_target'], 60)} | "
                             f"{r['final_held_out']:.2f} ({r['final_frames']}) | {_fmt(r['relapse_min'])} |")
    lines += ["", "| variant | runs at 0.95 | worst steps@0.95 | mean wall@0.95 (min) | cells per machine-hour | "
              "no-relapse rule |", "| --- | --- | --- | --- | --- | --- |"]
    for v, by_s in runs.items():
        rs = [r for by_k in by_s.values() for r in by_k.values()]
        hit = [r for r in rs if r["steps_at_target"] is not None]
        walls = [r["wall_at_target"] for r in hit]
        mean_wall = statistics.mean(walls) if rs and len(hit) == len(rs) else None
        relapse_ok = all(r["relapse_min"] is None or r["relapse_min"] >= RELAPSE_FLOOR for r in rs)
        summ = {"runs": len(rs), "of": len(args.scenarios) * len(args.seeds), "at_target": len(hit),
                "worst_steps": max(r["steps_at_target"] for r in hit) if rs and len(hit) == len(rs) else None,
                "mean_wall_s": mean_wall, "cells_per_machine_hour": None if mean_wall is None else 3600 / mean_wall,
                "no_relapse": relapse_ok}
        result["summary"][v] = summ
        lines.append(f"| {v} | {len(hit)}/{len(rs)} (of {summ['of']}) | {summ['worst_steps'] or '-'} | {_fmt(mean_wall, 60)} | "
                     f"{_fmt(summ['cells_per_machine_hour'], digits=1)} | {'holds' if relapse_ok else 'broken'} |")
    # the A/B against paper's recipe: per (scenario, seed) trained by both, the ratio of the
    # wall clock to the first held-out 0.95 and of the whole run's wall clock
    if "paper" in runs and any(v != "paper" for v in runs):
        lines += ["", "| variant | paired runs (with paper) | wall@0.95 / paper's (mean, max) | "
                  "run wall / paper's (mean, max) |", "| --- | --- | --- | --- |"]
        for v, by_s in runs.items():
            if v == "paper":
                continue
            pairs = [(r, runs["paper"][s][k]) for s, by_k in by_s.items() for k, r in by_k.items() if k in runs["paper"][s]]
            hit = [a["wall_at_target"] / b["wall_at_target"] for a, b in pairs
                   if a["wall_at_target"] is not None and b["wall_at_target"] is not None]
            tot = [a["wall_total"] / b["wall_total"] for a, b in pairs]
            result["summary"][v]["vs_paper"] = {"pairs": len(pairs), "wall_at_target_ratio": hit, "run_wall_ratio": tot}
            lines.append(f"| {v} | {len(pairs)} | "
                         + (f"{statistics.mean(hit):.2f}, {max(hit):.2f}" if hit else "-") + " | "
                         + (f"{statistics.mean(tot):.2f}, {max(tot):.2f}" if tot else "-") + " |")
    from torchrl_teleop.files import atomic_write_bytes, atomic_write_json

    atomic_write_json(result, args.out / "efficiency.json")
    atomic_write_bytes(args.out / "efficiency.md", ("\n".join(lines) + "\n").encode())
    print("\n".join(lines))
    return result


if __name__ == "__main__":
    main()
