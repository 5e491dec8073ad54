"""Plot the learning curves of any training runs from their metrics.csv.

    python recipes/plot_run.py runs/bsac-c-6-s0                        # -> runs/plots/curves.png
    python recipes/plot_run.py runs/smoke/c-6/bsac-s0 runs/smoke/r-4/sacas-s0 --out runs/plots/smoke.png
    python recipes/plot_run.py results/grid/c-6/*-s0 --title "c-6, seed 0"

Each run folder's ``metrics.csv`` (a row per periodic evaluation: deterministic episodes
every ``eval.every`` frames) gives one line per panel: the success rate, the evaluation
return and, for obstacle runs, the collision rate, against env steps. A line is labelled with
its folder name and what its ``config.yaml`` says (algorithm, delay, jitter, obstacles).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from torchrl_teleop.files import atomic_write_bytes, figure_png
from torchrl_teleop.trainers.run_folder import CURVE_COLUMNS, read_run

PANELS = list(zip(CURVE_COLUMNS, ("success rate", "evaluation return", "collision rate")))


def plot(curves: list[dict], path: Path, title: str | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [(k, name) for k, name in PANELS if any(k in c for c in curves)]
    fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 4), squeeze=False)
    for ax, (key, name) in zip(axes[0], panels):
        for c in curves:
            if key in c:
                ax.plot(c["frames"], c[key], marker="o", ms=3, label=c["label"])
        ax.set_xlabel("env steps")
        ax.set_ylabel(name)
        if key != "eval_return":
            ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    atomic_write_bytes(path, figure_png(fig, bbox_inches="tight"))
    plt.close(fig)


def main(argv=None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("runs", nargs="+", type=Path, help="run folders (each with a metrics.csv)")
    p.add_argument("--out", type=Path, default=Path("runs/plots/curves.png"), help="the PNG to write")
    p.add_argument("--title", help="the figure's title (default: none)")
    args = p.parse_args(argv)
    try:
        curves = [read_run(r) for r in args.runs]
    except FileNotFoundError as e:
        raise SystemExit(str(e))
    plot(curves, args.out, args.title)
    for c in curves:
        last = f"success {c['eval_success'][-1]:.2f} at {c['frames'][-1]} frames" if c.get("eval_success") else "no rows"
        print(f"{c['label']}: {len(c['frames'])} evaluations, {last}")
    print(f"wrote {args.out}")
    return curves


if __name__ == "__main__":
    main()
