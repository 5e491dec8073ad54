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
import csv
import json
from pathlib import Path

from omegaconf import OmegaConf

from torchrl_teleop.files import atomic_write_bytes, figure_png

PANELS = [("eval_success", "success rate"), ("eval_return", "evaluation return"), ("eval_collision", "collision rate")]


def _describe(run: Path) -> str:
    """What the run's stored config says about it, briefly (``bsac, d=6, xi_o=3``)."""
    if (run / "config.yaml").exists():
        cfg = OmegaConf.to_container(OmegaConf.load(run / "config.yaml"))
        delay, env = cfg.get("delay") or {}, cfg.get("env") or {}
        algorithm, total, jitter = cfg.get("algorithm"), delay.get("total"), delay.get("obs_jitter") or 0
        obstacles = env.get("obstacles")
    elif (run / "config.json").exists():  # the argparse recipe's runs
        cfg = json.loads((run / "config.json").read_text())
        algorithm, total, jitter, obstacles = cfg.get("algorithm"), cfg.get("delay"), cfg.get("obs_jitter") or 0, cfg.get("obstacles")
    else:
        return ""
    parts = [str(algorithm)] + ([] if algorithm == "sac" or total is None else [f"d={total}"])
    parts += [f"xi_o={jitter}"] if jitter and algorithm != "sac" else []
    parts += ["obstacles"] if obstacles else []
    return ", ".join(parts)


def read_run(run: Path) -> dict:
    """``{"label", "frames", <panel columns>}`` of one run folder's metrics.csv."""
    path = run / "metrics.csv"
    if not path.is_file():
        raise SystemExit(f"{run}: no metrics.csv (a run folder written by recipes/bsac_freefloating.py)")
    with open(path, newline="") as f:
        rows = [r for r in csv.DictReader(f) if r.get("frames")]
    out = {"run": str(run), "label": run.name + (f" ({d})" if (d := _describe(run)) else ""),
           "frames": [int(float(r["frames"])) for r in rows]}
    for key, _ in PANELS:
        if rows and rows[0].get(key, "") != "":
            out[key] = [float(r[key]) if r.get(key, "") != "" else float("nan") for r in rows]
    return out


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
    curves = [read_run(r) for r in args.runs]
    plot(curves, args.out, args.title)
    for c in curves:
        last = f"success {c['eval_success'][-1]:.2f} at {c['frames'][-1]} frames" if c.get("eval_success") else "no rows"
        print(f"{c['label']}: {len(c['frames'])} evaluations, {last}")
    print(f"wrote {args.out}")
    return curves


if __name__ == "__main__":
    main()
