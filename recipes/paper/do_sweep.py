"""The split sweep of Fig. 7: BSAC trained with the round trip fixed and d_o varied.

Takes one training run per split (each made by ``bsac_freefloating.py delay.obs=K``),
evaluates each run's policy at ``--frames`` env steps on held-out seeded episodes under
the split it was trained for, and writes a CSV, a markdown table beside the paper's
reading of Fig. 7 and a PNG (returns over training per d_o; held-out return and success
against d_o).

    for K in 0 1 2 3 4 5 6; do
        python recipes/bsac_freefloating.py delay.obs=$K collector.total_frames=70000 run.out_dir=runs/bsac-d6-do$K-s0
    done
    python recipes/paper/do_sweep.py runs/bsac-d6-do{0,1,2,3,4,5,6}-s0 --frames 70000 --episodes 100 \
        --seed 31337 --out results/do_sweep
"""

from __future__ import annotations

import argparse
import csv
import io
import sys
import time
from pathlib import Path

import torch

from torchrl_teleop.env_factory import DelayConfig

from torchrl_teleop.evaluation import evaluate

from torchrl_teleop.files import atomic_write_bytes, figure_png

from torchrl_teleop.policies import load_policy
from torchrl_teleop.scenarios import HELD_OUT_SEED
from torchrl_teleop.trainers.run_folder import METRICS_FILE, POLICY_FILE, snapshot_path

from torchrl_teleop.files import git_commit  # noqa: E402

#: What the paper reports for Fig. 7 (d = 6, d_o = 0..6): final returns around 75 for
#: every split, the highest average returns at d_o = 0 and d_o = 2.
PAPER_FINAL_RETURN = 75.0

FIELDS = ["obs_delay", "action_delay", "run", "policy", "frames", "train_seed", "train_minutes", "episodes", "seed",
          "success_rate", "success_rate_stderr", "steps_mean", "steps_std", "return_mean", "eval_wall_s"]


def run_policy(run: Path, frames: int | None) -> Path:
    """The run's policy at ``frames`` env steps: its snapshot, or ``policy.pt`` when that
    is the policy at ``frames`` (or when ``frames`` is None)."""
    if frames is not None:
        snap = snapshot_path(run, frames)
        if snap.exists():
            return snap
    final = run / POLICY_FILE
    if not final.exists():
        raise FileNotFoundError(f"{run} has no policy.pt (is the training finished?)")
    if frames is not None:
        got = torch.load(final, map_location="cpu", weights_only=True)["meta"].get("frames")  # a policy file is data
        if got != frames:
            raise ValueError(f"{run}: no snapshot at frames={frames} and policy.pt is at {got} frames")
    return final


def read_metrics(run: Path) -> list[dict]:
    path = run / METRICS_FILE
    return list(csv.DictReader(open(path))) if path.exists() else []


def train_minutes(rows: list[dict], frames: int | None) -> float | None:
    rows = [r for r in rows if frames is None or int(r["frames"]) <= frames]
    return float(rows[-1]["wall_s"]) / 60 if rows else None


def sweep(runs: list[Path], frames: int | None, episodes: int, seed: int) -> list[dict]:
    """Evaluate every run's policy under its own split; one row per run, sorted by d_o."""
    out = []
    for run in runs:
        pol = run_policy(run, frames)
        actor, meta = load_policy(pol)
        delay = DelayConfig(**meta["delay"])
        t0 = time.time()
        res = evaluate(actor, delay, meta["algorithm"], episodes=episodes, seed=seed,
                       env_kwargs=meta.get("env_kwargs") or None)
        out.append({
            "obs_delay": delay.obs_delay, "action_delay": delay.action_delay, "run": str(run), "policy": str(pol),
            "frames": meta.get("frames"), "train_seed": meta.get("seed"),
            "train_minutes": train_minutes(read_metrics(run), meta.get("frames")),
            "episodes": episodes, "seed": seed, "success_rate": res["success_rate"],
            "success_rate_stderr": res["success_rate_stderr"], "steps_mean": res["steps_mean"],
            "steps_std": res["steps_std"], "return_mean": res["return_mean"], "eval_wall_s": time.time() - t0,
        })
        print(f"d_o={delay.obs_delay} d_a={delay.action_delay} {pol}: success {res['success_rate']:.2f}, "
              f"steps {res['steps_mean']:.1f}, return {res['return_mean']:.1f}", file=sys.stderr)
    d_os = [r["obs_delay"] for r in out]
    if len(set(d_os)) != len(d_os):
        raise ValueError(f"runs must have distinct observation delays, got d_o = {d_os}")
    rounds = {r["obs_delay"] + r["action_delay"] for r in out}
    if len(rounds) != 1:
        raise ValueError(f"runs must share one round-trip delay d = d_o + d_a, got {sorted(rounds)}")
    return sorted(out, key=lambda r: r["obs_delay"])


def markdown(rows: list[dict], command: str) -> str:
    d = rows[0]["obs_delay"] + rows[0]["action_delay"]
    lines = [
        f"# Fig. 7: BSAC with the round trip fixed at d = {d} and the split varied",
        "",
        f"Made by `{command}` at commit {git_commit()}. Each policy is evaluated on {rows[0]['episodes']} deterministic "
        f"episodes (evaluation seed {rows[0]['seed']}, not used in training) under the split it was trained for.",
        "",
        f"The paper reads Fig. 7 as: final returns around {PAPER_FINAL_RETURN:.0f} for every d_o, highest at d_o = 0 "
        "and 2, so the split has little effect when d is fixed.",
        "",
        "| d_o | d_a | env steps | train seed | success rate | steps | return (ours) | final return (paper, Fig. 7) | policy |",
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- | --- |",
    ]
    for r in rows:
        lines.append(
            f"| {r['obs_delay']} | {r['action_delay']} | {r['frames']:,} | {r['train_seed']} | "
            f"{r['success_rate']:.2f} +/- {r['success_rate_stderr']:.2f} | {r['steps_mean']:.1f} +/- {r['steps_std']:.1f} | "
            f"{r['return_mean']:.1f} | about {PAPER_FINAL_RETURN:.0f} | `{r['policy']}` |"
        )
    s = [r["success_rate"] for r in rows]
    ret = [r["return_mean"] for r in rows]
    lines += ["", f"Across the splits: success {min(s):.2f} to {max(s):.2f}, return {min(ret):.1f} to {max(ret):.1f}."]
    return "\n".join(lines) + "\n"


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(12, 4.2))
    cmap = plt.get_cmap("viridis")
    n = max(len(rows) - 1, 1)
    for i, r in enumerate(rows):
        m = read_metrics(Path(r["run"]))
        m = [x for x in m if x.get("eval_return") and (r["frames"] is None or int(x["frames"]) <= r["frames"])]
        if m:
            ax0.plot([int(x["frames"]) / 1000 for x in m], [float(x["eval_return"]) for x in m], marker=".",
                     color=cmap(i / n), label=f"d_o={r['obs_delay']}, d_a={r['action_delay']}")
    ax0.axhline(PAPER_FINAL_RETURN, color="k", ls="--", lw=1, label="paper: final returns about 75")
    ax0.set(xlabel="env steps (thousands)", ylabel="return (training's 20-episode evaluation)",
            title="Returns over training")
    ax0.legend(fontsize=7)
    d_o = [r["obs_delay"] for r in rows]
    ax1.plot(d_o, [r["return_mean"] for r in rows], marker="o", label="return, ours")
    ax1.axhline(PAPER_FINAL_RETURN, color="k", ls="--", lw=1, label="paper: about 75")
    rets = [r["return_mean"] for r in rows]
    ax1.set_ylim(min(0.0, min(rets) - 5), max(110.0, max(rets) + 5))  # differences at their true scale
    ax1.set(xlabel="observation delay d_o (d_a = d - d_o)", ylabel="return",
            title=f"Held-out evaluation ({rows[0]['episodes']} episodes, seed {rows[0]['seed']})")
    ax2 = ax1.twinx()
    ax2.errorbar(d_o, [r["success_rate"] for r in rows], yerr=[r["success_rate_stderr"] for r in rows],
                 color="tab:orange", marker="s", capsize=3, label="success rate, ours")
    ax2.set(ylabel="success rate", ylim=(0, 1.05))
    h1, l1 = ax1.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax1.legend(h1 + h2, l1 + l2, fontsize=8, loc="lower left")
    fig.tight_layout()
    atomic_write_bytes(path, figure_png(fig))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", type=Path, help="run folders, one per observation delay")
    p.add_argument("--frames", type=int, default=None,
                   help="evaluate each run's snapshot at this many env steps (default: its final policy)")
    p.add_argument("--episodes", type=int, default=100, help='deterministic episodes per policy')
    p.add_argument("--seed", type=int, default=HELD_OUT_SEED, help=f"the episodes' seed (held out: {HELD_OUT_SEED})")
    p.add_argument("--threads", type=int, default=1, help='torch threads')
    p.add_argument("--out", type=Path, required=True, help="folder for do_sweep.csv, do_sweep.md, do_sweep.png")
    args = p.parse_args(argv)
    if args.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
    if args.frames is not None and args.frames < 1:
        raise ValueError(f"--frames must be >= 1, got {args.frames}")
    torch.set_num_threads(args.threads)
    rows = sweep(args.runs, args.frames, args.episodes, args.seed)
    args.out.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=FIELDS)
    w.writeheader()
    w.writerows(rows)
    atomic_write_bytes(args.out / "do_sweep.csv", buf.getvalue().encode())
    command = "python recipes/paper/do_sweep.py " + " ".join(argv if argv is not None else sys.argv[1:])
    atomic_write_bytes(args.out / "do_sweep.md", markdown(rows, command).encode())
    plot(rows, args.out / "do_sweep.png")
    print(f"wrote {args.out}/do_sweep.csv, do_sweep.md, do_sweep.png")
    return rows


if __name__ == "__main__":
    main()
