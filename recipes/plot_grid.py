"""Fig. 5 and Fig. 6 from the grid's cells: training curves per scenario, success rates,
training time, and a markdown table with our reading (computed from it) beside the paper's.

    python recipes/plot_grid.py                                  # results/grid -> results/grid/{fig5,fig6}.png, grid.{csv,md}
    python recipes/plot_grid.py --timing results/grid/training_time.json   # add the controlled timing to Fig. 6

Reads every finished cell (``eval.json``) under ``--root``; unfinished cells are left out
and the table says how many seeds each entry has. The curves are the periodic
evaluations (20 deterministic episodes every 10k frames, ``metrics.csv``), mean over
seeds with the min-max band; the success rates are the final held-out evaluations
(100 episodes, seed 31337), mean over seeds with each seed as a dot.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
from pathlib import Path

import numpy as np

from torchrl_teleop.experiment import atomic_write_bytes, figure_png
from torchrl_teleop.run_folder import read_json

SCENARIOS = ["c-2", "c-4", "c-6", "c-8", "r-2", "r-4", "r-6", "r-8"]
ALGORITHMS = ["bsac", "sacas", "mapping"]
LABEL = {"bsac": "BSAC", "sacas": "SACAS", "mapping": "Mapping", "sac": "SAC (delay-free)"}
COLOR = {"bsac": "tab:red", "sacas": "tab:blue", "mapping": "tab:green", "sac": "black"}
#: The paper's reading of Fig. 5 (its text gives no numbers per cell).
PAPER = {
    "bsac": "near delay-free, best in every scenario; small drop under random delay",
    "sacas": "~0.5 under constant delay; degrades with random delay",
    "mapping": "fails to learn in every scenario",
    "sac": "the ceiling",
}


def load_cells(root: Path) -> list[dict]:
    cells = []
    for ev_path in sorted(root.glob("*/*/eval.json")):
        d = ev_path.parent
        ev = read_json(ev_path)
        algo, _, seed = d.name.rpartition("-s")
        curve = []
        if (d / "metrics.csv").exists():
            with open(d / "metrics.csv", newline="") as f:
                curve = [(int(float(r["frames"])), float(r["eval_return"]), float(r["eval_success"])) for r in csv.DictReader(f)]
        cells.append({"scenario": d.parent.name, "algorithm": algo, "seed": int(seed), "success": ev["success_rate"],
                      "steps": ev["steps_mean"], "return": ev["return_mean"], "frames": ev["frames"],
                      "wall_s": ev.get("wall_s"), "imported": "imported_from" in ev, "curve": curve})
    return cells


def by_cell(cells: list[dict]) -> dict:
    """(scenario, algorithm) -> its finished cells (one per seed)."""
    by = {}
    for c in cells:
        by.setdefault((c["scenario"], c["algorithm"]), []).append(c)
    return by


def table(cells: list[dict]) -> tuple[str, str]:
    """(CSV, markdown) of the success rates: mean over seeds and each seed."""
    by = by_cell(cells)
    out = io.StringIO()
    w = csv.writer(out)
    w.writerow(["scenario", "algorithm", "seeds", "success_mean", "success_per_seed", "steps_mean", "wall_min_mean"])
    for (sc, a), cs in sorted(by.items()):
        cs = sorted(cs, key=lambda c: c["seed"])
        walls = [c["wall_s"] / 60 for c in cs if c["wall_s"] and not c["imported"]]
        w.writerow([sc, a, len(cs), f"{np.mean([c['success'] for c in cs]):.3f}", " ".join(f"{c['success']:.2f}" for c in cs),
                    f"{np.mean([c['steps'] for c in cs]):.1f}", f"{np.mean(walls):.1f}" if walls else ""])

    def cell(sc, a):
        cs = sorted(by.get((sc, a), []), key=lambda c: c["seed"])
        if not cs:
            return "-"
        m = np.mean([c["success"] for c in cs])
        seeds = " / ".join(f"{c['success']:.2f}" for c in cs)
        return f"**{m:.2f}**" + (f" ({seeds})" if len(cs) > 1 else " (1 seed)")

    md = ["| scenario | " + " | ".join(LABEL[a] for a in ALGORITHMS) + " |", "| --- |" + " ---: |" * len(ALGORITHMS)]
    for sc in SCENARIOS:
        md.append(f"| {sc} | " + " | ".join(cell(sc, a) for a in ALGORITHMS) + " |")
    md.append(f"| no delay | SAC: {cell('none', 'sac')} | | |")
    md.append("")
    md.append("Success rate on 100 held-out episodes (seed 31337) of each cell's final policy (70k env steps): "
              "the mean over seeds in bold, each seed in brackets (seeds 0 / 1 / 2).")
    md.append("")
    ours = reading(by)
    md.append("| algorithm | the paper's reading of Fig. 5 | ours (computed from the table above) |")
    md.append("| --- | --- | --- |")
    for a in [*ALGORITHMS, "sac"]:
        md.append(f"| {LABEL[a]} | {PAPER[a]} | {ours[a]} |")
    md.append("")
    md.append("Constant and random are means over the scenarios of that kind that have the algorithm; "
              "'best' compares the means over seeds (a tie counts as best).")
    return out.getvalue(), "\n".join(md) + "\n"


def reading(by: dict) -> dict[str, str]:
    """Our reading of the table, one line per algorithm, in the terms of :data:`PAPER`.

    ``by`` maps (scenario, algorithm) to its finished cells.
    """
    mean = {k: float(np.mean([c["success"] for c in cs])) for k, cs in by.items() if cs}
    sac = mean.get(("none", "sac"))
    out = {}
    for a in ALGORITHMS:
        have = [sc for sc in SCENARIOS if (sc, a) in mean]
        if not have:
            out[a] = "no finished cell yet"
            continue
        vals = [mean[sc, a] for sc in have]
        kinds = []
        for kind, name in (("c", "constant"), ("r", "random")):
            v = [mean[sc, a] for sc in have if sc.startswith(kind)]
            if v:
                kinds.append(f"{name} {np.mean(v):.2f}")
        parts = [", ".join(kinds) + f"; range {min(vals):.2f}-{max(vals):.2f}"]
        trend = [f"{k}-2 to {k}-8: {mean[f'{k}-2', a]:.2f} to {mean[f'{k}-8', a]:.2f}" for k in "cr"
                 if (f"{k}-2", a) in mean and (f"{k}-8", a) in mean]
        if trend:
            parts.append(", ".join(trend))
        if max(vals) < 0.1:
            parts.insert(0, "fails to learn")
        full = [sc for sc in have if all((sc, b) in mean for b in ALGORITHMS)]
        if full:
            best = [sc for sc in full if mean[sc, a] >= max(mean[sc, b] for b in ALGORITHMS)]
            lost = [f"{sc}: {LABEL[max(ALGORITHMS, key=lambda b: mean[sc, b])]}" for sc in full if sc not in best]
            which = ""  # name the shorter list: where it lost, or where it won
            if lost:
                which = f" (not {', '.join(lost)})" if len(best) > len(full) / 2 else f" ({', '.join(best)})" if best else ""
            parts.append(f"best in {len(best)} of {len(full)} scenarios{which}")
        if sac is not None and a == "bsac":
            parts.append(f"at or above delay-free SAC in {sum(v >= sac for v in vals)} of {len(vals)}")
        out[a] = "; ".join(parts)
    cs = by.get(("none", "sac"), [])
    out["sac"] = f"{sac:.2f} ({len(cs)} seed{'s' if len(cs) > 1 else ''})" if sac is not None else "no finished cell yet"
    return out


def _save(fig, path: Path):
    atomic_write_bytes(path, figure_png(fig, bbox_inches="tight"))


def fig5(cells: list[dict], path: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 5, figsize=(19, 7), gridspec_kw={"width_ratios": [1, 1, 1, 1, 1.3]})
    sac = [c for c in cells if c["algorithm"] == "sac"]
    for row, kind in enumerate("cr"):
        for col, d in enumerate((2, 4, 6, 8)):
            ax = axes[row, col]
            sc = f"{kind}-{d}"
            for a in ALGORITHMS:
                cs = [c for c in cells if c["scenario"] == sc and c["algorithm"] == a and c["curve"]]
                if not cs:
                    continue
                n = min(len(c["curve"]) for c in cs)
                x = np.array([p[0] for p in cs[0]["curve"][:n]])
                y = np.array([[p[1] for p in c["curve"][:n]] for c in cs])
                ax.plot(x, y.mean(0), color=COLOR[a], label=f"{LABEL[a]} ({len(cs)})")
                if len(cs) > 1:
                    ax.fill_between(x, y.min(0), y.max(0), color=COLOR[a], alpha=0.2)
            if sac:
                final = np.mean([c["curve"][-1][1] for c in sac if c["curve"]])
                ax.axhline(final, color="black", ls="--", lw=1, label="delay-free SAC")
            ax.set_title(sc)
            ax.set_xlim(0, 70_000)
            ax.set_ylim(-110, 110)
            ax.set_xlabel("env steps")
            if col == 0:
                ax.set_ylabel("evaluation return")
            ax.grid(alpha=0.3)
        ax = axes[row, 4]
        scs = [f"{kind}-{d}" for d in (2, 4, 6, 8)]
        width = 0.25
        for i, a in enumerate(ALGORITHMS):
            for j, sc in enumerate(scs):
                vals = [c["success"] for c in cells if c["scenario"] == sc and c["algorithm"] == a]
                if not vals:
                    continue
                xpos = j + (i - 1) * width
                ax.bar(xpos, np.mean(vals), width, color=COLOR[a], alpha=0.7, label=LABEL[a] if j == 0 else None)
                ax.scatter([xpos] * len(vals), vals, color="black", s=8, zorder=3)
        if sac:
            ax.axhline(np.mean([c["success"] for c in sac]), color="black", ls="--", lw=1, label="delay-free SAC")
        ax.set_xticks(range(4), scs)
        ax.set_ylim(0, 1.05)
        ax.set_ylabel("success rate (100 held-out episodes)")
        ax.set_title("success rate" + (" (constant delay)" if kind == "c" else " (random delay)"))
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color=COLOR[a], label=LABEL[a]) for a in ALGORITHMS]
    handles.append(Line2D([], [], color="black", ls="--", label="delay-free SAC (final)"))
    fig.legend(handles=handles, loc="lower center", ncol=4, bbox_to_anchor=(0.5, -0.03))
    fig.suptitle("FreeFloating: evaluation return over training (mean, min-max band over seeds) and final "
                 "held-out success rates (bars: mean; dots: seeds), 70k env steps")
    fig.tight_layout()
    _save(fig, path)


def fig6(cells: list[dict], path: Path, timing: dict | None):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    algos = [*ALGORITHMS, "sac"]
    walls = {a: [c["wall_s"] / 60 for c in cells if c["algorithm"] == a and c["wall_s"] and not c["imported"]] for a in algos}
    ncols = 2 if timing else 1
    fig, axes = plt.subplots(1, ncols, figsize=(6 * ncols, 4), squeeze=False)
    ax = axes[0, 0]
    for i, a in enumerate(algos):
        if walls[a]:
            ax.bar(i, np.mean(walls[a]), color=COLOR[a], alpha=0.7)
            ax.scatter([i] * len(walls[a]), walls[a], color="black", s=8, zorder=3)
    ax.set_xticks(range(len(algos)), [f"{LABEL[a]}\n({len(walls[a])} cells)" for a in algos], fontsize=8)
    ax.set_ylabel("wall-clock per 70k-step training (min)")
    ax.set_title("grid runs (2 side by side, 1 thread each)")
    if timing:
        ax = axes[0, 1]
        rows = timing["rows"]
        x = np.arange(len(rows))
        ax.bar(x - 0.2, [r["env_ms_per_step"] for r in rows], 0.4, label="env step (ms, 4 robots + delay stack)")
        ax.bar(x + 0.2, [r["update_ms"] for r in rows], 0.4, label="gradient update (ms, batch 256)")
        ax.set_xticks(x, [LABEL[r["algorithm"]] for r in rows], fontsize=8)
        ax.set_title(f"controlled, {timing.get('load', '')}")
        ax.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, path)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--root", default="results/grid")
    p.add_argument("--out", default=None, help="output folder (default: --root)")
    p.add_argument("--timing", help="JSON written by benchmarks/training_time.py --json")
    args = p.parse_args(argv)
    root = Path(args.root)
    out = Path(args.out or root)
    cells = load_cells(root)
    if not cells:
        raise SystemExit(f"no finished cell (eval.json) under {root}")
    c, md = table(cells)
    atomic_write_bytes(out / "grid.csv", c.encode())
    atomic_write_bytes(out / "grid.md", md.encode())
    fig5(cells, out / "fig5.png")
    timing = json.loads(Path(args.timing).read_text()) if args.timing else None
    fig6(cells, out / "fig6.png", timing)
    print(md)
    print(f"{len(cells)} cells; wrote {out / 'grid.md'}, grid.csv, fig5.png, fig6.png")
    return cells


if __name__ == "__main__":
    main()
