"""Learning curves of one or more runs (their metrics.csv) as one PNG.

Dotted lines: the training's own 20-episode evaluations; solid lines with circles: the
held-out re-evaluation of every snapshot (snapshot_eval.csv, when present).

    python recipes/paper/plot_curves.py runs/bsac-d6-s0 runs/sacas-d6-s0 runs/mapping-d6-s0 runs/sac-d6-s0 \
        --out results/learning_curves_d6.png
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from torchrl_teleop._paper import BSAC_SUCCESS  # noqa: E402
from torchrl_teleop.algorithms import display_label  # noqa: E402
from torchrl_teleop.files import atomic_write_bytes, figure_png  # noqa: E402
from torchrl_teleop.trainers.run_folder import METRICS_FILE  # noqa: E402


def read_run(run: Path):
    rows = list(csv.DictReader(open(run / METRICS_FILE)))
    cfg = json.loads((run / "config.json").read_text()) if (run / "config.json").exists() else {}
    return rows, cfg


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", type=Path, help='run folders with metrics.csv and snapshot_eval.csv')
    p.add_argument("--out", required=True, help='the PNG to write')
    p.add_argument("--title", default="FreeFloating, constant delay 6 (d_o = d_a = 3)", help="the figure's title")
    args = p.parse_args(argv)
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    panels = (("eval_success", "success rate (deterministic policy)"), ("eval_return", "return (20 eval episodes)"),
              ("eval_steps", "steps per episode (250 = failure)"))
    for run in args.runs:
        rows, cfg = read_run(run)
        if not rows:
            continue
        label = display_label(cfg.get("algorithm", run.name))
        x = [int(r["frames"]) / 1000 for r in rows]
        snap = run / "snapshot_eval.csv"
        if snap.exists():
            # Held-out re-evaluation of every snapshot (recipes/evaluate_snapshots.py).
            srows = list(csv.DictReader(open(snap)))
            sx = [int(r["frames"]) / 1000 for r in srows]
            line, = axes[0].plot(sx, [float(r["success_rate"]) for r in srows], marker="o",
                                 label=f"{label} ({srows[0]['episodes']} held-out episodes)")
            axes[0].plot(x, [float(r["eval_success"]) for r in rows], ls=":", color=line.get_color(), alpha=0.6)
            axes[2].plot(sx, [float(r["steps_mean"]) for r in srows], marker="o", color=line.get_color(), label=label)
            axes[1].plot(x, [float(r["eval_return"]) for r in rows], marker=".", color=line.get_color(), label=label)
            continue
        for ax, (key, _) in zip(axes, panels):
            ax.plot(x, [float(r[key]) for r in rows], marker=".", label=label)
    for ax, (_, title) in zip(axes, panels):
        ax.set_title(title)
        ax.set_xlabel("env steps (thousands)")
        ax.grid(alpha=0.3)
    axes[0].axhline(BSAC_SUCCESS, color="grey", ls="--", lw=1, label=f"paper's BSAC ({BSAC_SUCCESS})")
    axes[0].set_ylim(-0.02, 1.02)
    axes[0].legend(loc="lower right", fontsize=8)
    fig.suptitle(args.title)
    fig.tight_layout()
    atomic_write_bytes(args.out, figure_png(fig))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
