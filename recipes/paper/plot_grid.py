"""Fig. 5 and Fig. 6 from the grid's cells: training curves per scenario, success rates,
training time, and a markdown table with our reading (computed from it) beside the paper's.

    python recipes/paper/plot_grid.py                            # the Fig. 5 grid -> runs/plots/fig5/{fig5,fig6}.png, grid.{csv,md}
    python recipes/paper/plot_grid.py --out results/grid --timing results/grid/training_time.json   # the committed tables
    python recipes/paper/plot_grid.py --grid long_delay         # another grid config (recipes/grid/long_delay.yaml)

The grid config (``--grid``: a name in recipes/grid/ or a YAML path) gives the cells'
root, the scenarios, algorithms, seeds and budget that the table, the captions and the
figures' panels name. Output goes to ``runs/plots/<grid>/`` unless ``--out`` names a folder.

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

from torchrl_teleop._paper import FIG5_READING as PAPER
from torchrl_teleop.algorithms import display_label
from torchrl_teleop.files import atomic_write_bytes, figure_png
from torchrl_teleop.scenarios import HELD_OUT_SEED
from torchrl_teleop.trainers.config import grid_config
from torchrl_teleop.trainers.run_folder import EVAL_FILE, METRICS_FILE, cell_name, read_json

FIG5 = grid_config("fig5")
SCENARIOS = FIG5["scenarios"]
ALGORITHMS = FIG5["algorithms"]
COLOR = {"bsac": "tab:red", "sacas": "tab:blue", "mapping": "tab:green", "sac": "black", "adsac": "tab:orange",
         "vdpo": "tab:purple", "bsac-dr": "tab:brown", "bsac-drf": "tab:pink"}


def load_cells(root: Path) -> list[dict]:
    cells = []
    for ev_path in sorted(root.glob(f"*/*/{EVAL_FILE}")):
        d = ev_path.parent
        name = cell_name(d)
        if name is None:  # not an <algorithm>-s<seed> cell folder
            continue
        algo, seed = name
        ev = read_json(ev_path)
        curve = []
        if (d / METRICS_FILE).exists():
            with open(d / METRICS_FILE, newline="") as f:
                curve = [(int(float(r["frames"])), float(r["eval_return"]), float(r["eval_success"])) for r in csv.DictReader(f)]
        cells.append({"scenario": d.parent.name, "algorithm": algo, "seed": seed, "success": ev["success_rate"],
                      "steps": ev["steps_mean"], "return": ev["return_mean"], "frames": ev["frames"],
                      "wall_s": ev.get("wall_s"), "imported": "imported_from" in ev, "curve": curve,
                      "episodes": ev.get("episodes"), "eval_seed": ev.get("seed")})
    return cells


def by_cell(cells: list[dict]) -> dict:
    """(scenario, algorithm) -> its finished cells (one per seed)."""
    by = {}
    for c in cells:
        by.setdefault((c["scenario"], c["algorithm"]), []).append(c)
    return by


def _kinds(scenarios) -> dict[str, list[int]]:
    """{"c": [d, ...], "r": [...]}: the grid's delays of each kind, ascending."""
    out = {}
    for sc in scenarios:
        kind, _, d = sc.partition("-")
        out.setdefault(kind, []).append(int(d))
    return {k: sorted(v) for k, v in out.items()}


def _steps(n: int) -> str:
    return f"{n // 1000}k" if n % 1000 == 0 else f"{n:,}"


def table(cells: list[dict], grid: dict = FIG5) -> tuple[str, str]:
    """(CSV, markdown) of the success rates: mean over seeds and each seed."""
    algorithms = grid["algorithms"]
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

    md = ["| scenario | " + " | ".join(display_label(a) for a in algorithms) + " |", "| --- |" + " ---: |" * len(algorithms)]
    for sc in grid["scenarios"]:
        md.append(f"| {sc} | " + " | ".join(cell(sc, a) for a in algorithms) + " |")
    if grid["sac"]:
        md.append(f"| no delay | SAC: {cell('none', 'sac')} |" + " |" * (len(algorithms) - 1))
    md.append("")
    episodes = sorted({c.get("episodes") for c in cells} - {None}) or [100]
    seed = sorted({c.get("eval_seed") for c in cells} - {None}) or [HELD_OUT_SEED]
    md.append(f"Success rate on {'/'.join(map(str, episodes))} held-out episodes (seed {'/'.join(map(str, seed))}) of each "
              f"cell's final policy ({_steps(grid['total_frames'])} env steps): the mean over seeds in bold, each seed in "
              f"brackets (seeds {' / '.join(map(str, grid['seeds']))}).")
    md.append("")
    ours = reading(by, grid)
    md.append("| algorithm | the paper's reading of Fig. 5 | ours (computed from the table above) |")
    md.append("| --- | --- | --- |")
    for a in [*algorithms, *(["sac"] if grid["sac"] else [])]:
        md.append(f"| {display_label(a)} | {PAPER.get(a, '(not in the paper)')} | {ours[a]} |")
    md.append("")
    md.append("Constant and random are means over the scenarios of that kind that have the algorithm; "
              "'best' compares the means over seeds (a tie counts as best).")
    return out.getvalue(), "\n".join(md) + "\n"


def reading(by: dict, grid: dict = FIG5) -> dict[str, str]:
    """Our reading of the table, one line per algorithm, in the terms of the paper's reading (:data:`PAPER`).

    ``by`` maps (scenario, algorithm) to its finished cells.
    """
    ALGORITHMS, by_kind = grid["algorithms"], _kinds(grid["scenarios"])  # noqa: N806
    mean = {k: float(np.mean([c["success"] for c in cs])) for k, cs in by.items() if cs}
    sac = mean.get(("none", "sac"))
    out = {}
    for a in ALGORITHMS:
        have = [sc for sc in grid["scenarios"] if (sc, a) in mean]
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
        ends = {k: (f"{k}-{ds[0]}", f"{k}-{ds[-1]}") for k, ds in by_kind.items() if len(ds) > 1}
        trend = [f"{lo} to {hi}: {mean[lo, a]:.2f} to {mean[hi, a]:.2f}" for k, (lo, hi) in ends.items()
                 if (lo, a) in mean and (hi, a) in mean]
        if trend:
            parts.append(", ".join(trend))
        if max(vals) < 0.1:
            parts.insert(0, "fails to learn")
        full = [sc for sc in have if all((sc, b) in mean for b in ALGORITHMS)]
        if full:
            best = [sc for sc in full if mean[sc, a] >= max(mean[sc, b] for b in ALGORITHMS)]
            lost = [f"{sc}: {display_label(max(ALGORITHMS, key=lambda b: mean[sc, b]))}" for sc in full if sc not in best]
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


def fig5(cells: list[dict], path: Path, grid: dict = FIG5):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ALGORITHMS, by_kind = grid["algorithms"], _kinds(grid["scenarios"])  # noqa: N806
    ncols = max(len(ds) for ds in by_kind.values())
    fig, axes = plt.subplots(len(by_kind), ncols + 1, figsize=(3.8 * ncols + 3.8, 3.5 * len(by_kind)), squeeze=False,
                             gridspec_kw={"width_ratios": [1] * ncols + [1.3]})
    sac = [c for c in cells if c["algorithm"] == "sac"]
    for row, (kind, delays) in enumerate(by_kind.items()):
        for col in range(len(delays), ncols):
            axes[row, col].set_visible(False)
        for col, d in enumerate(delays):
            ax = axes[row, col]
            sc = f"{kind}-{d}"
            for a in ALGORITHMS:
                cs = [c for c in cells if c["scenario"] == sc and c["algorithm"] == a and c["curve"]]
                if not cs:
                    continue
                n = min(len(c["curve"]) for c in cs)
                x = np.array([p[0] for p in cs[0]["curve"][:n]])
                y = np.array([[p[1] for p in c["curve"][:n]] for c in cs])
                ax.plot(x, y.mean(0), color=COLOR[a], label=f"{display_label(a)} ({len(cs)})")
                if len(cs) > 1:
                    ax.fill_between(x, y.min(0), y.max(0), color=COLOR[a], alpha=0.2)
            if sac:
                final = np.mean([c["curve"][-1][1] for c in sac if c["curve"]])
                ax.axhline(final, color="black", ls="--", lw=1, label="delay-free SAC")
            ax.set_title(sc)
            ax.set_xlim(0, grid["total_frames"])
            ax.set_ylim(-110, 110)
            ax.set_xlabel("env steps")
            if col == 0:
                ax.set_ylabel("evaluation return")
            ax.grid(alpha=0.3)
        ax = axes[row, ncols]
        scs = [f"{kind}-{d}" for d in delays]
        width = 0.75 / len(ALGORITHMS)
        for i, a in enumerate(ALGORITHMS):
            for j, sc in enumerate(scs):
                vals = [c["success"] for c in cells if c["scenario"] == sc and c["algorithm"] == a]
                if not vals:
                    continue
                xpos = j + (i - (len(ALGORITHMS) - 1) / 2) * width
                ax.bar(xpos, np.mean(vals), width, color=COLOR[a], alpha=0.7, label=display_label(a) if j == 0 else None)
                ax.scatter([xpos] * len(vals), vals, color="black", s=8, zorder=3)
        if sac:
            ax.axhline(np.mean([c["success"] for c in sac]), color="black", ls="--", lw=1, label="delay-free SAC")
        ax.set_xticks(range(len(scs)), scs)
        ax.set_ylim(0, 1.05)
        ax.set_ylabel("success rate (100 held-out episodes)")
        ax.set_title("success rate" + (" (constant delay)" if kind == "c" else " (random delay)"))
    handles_sac = bool(sac)
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color=COLOR[a], label=display_label(a)) for a in ALGORITHMS]
    if handles_sac:
        handles.append(Line2D([], [], color="black", ls="--", label="delay-free SAC (final)"))
    fig.legend(handles=handles, loc="lower center", ncol=4, bbox_to_anchor=(0.5, -0.03))
    fig.suptitle("FreeFloating: evaluation return over training (mean, min-max band over seeds) and final "
                 f"held-out success rates (bars: mean; dots: seeds), {_steps(grid['total_frames'])} env steps")
    fig.tight_layout()
    _save(fig, path)


def fig6(cells: list[dict], path: Path, timing: dict | None, grid: dict = FIG5):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    algos = [*grid["algorithms"], *(["sac"] if grid["sac"] else [])]
    walls = {a: [c["wall_s"] / 60 for c in cells if c["algorithm"] == a and c["wall_s"] and not c["imported"]] for a in algos}
    ncols = 2 if timing else 1
    fig, axes = plt.subplots(1, ncols, figsize=(6 * ncols, 4), squeeze=False)
    ax = axes[0, 0]
    for i, a in enumerate(algos):
        if walls[a]:
            ax.bar(i, np.mean(walls[a]), color=COLOR[a], alpha=0.7)
            ax.scatter([i] * len(walls[a]), walls[a], color="black", s=8, zorder=3)
    ax.set_xticks(range(len(algos)), [f"{display_label(a)}\n({len(walls[a])} cells)" for a in algos], fontsize=8)
    ax.set_ylabel(f"wall-clock per {_steps(grid['total_frames'])}-step training (min)")
    ax.set_title(f"grid runs ({grid['parallel']} side by side)")
    if timing:
        ax = axes[0, 1]
        rows = timing["rows"]
        x = np.arange(len(rows))
        ax.bar(x - 0.2, [r["env_ms_per_step"] for r in rows], 0.4, label="env step (ms, 4 robots + delay stack)")
        ax.bar(x + 0.2, [r["update_ms"] for r in rows], 0.4, label="gradient update (ms, batch 256)")
        ax.set_xticks(x, [display_label(r["algorithm"]) for r in rows], fontsize=8)
        ax.set_title(f"controlled, {timing.get('load', '')}")
        ax.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, path)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--grid", default="fig5", help="the grid config: a name in recipes/grid/ or a path to a .yaml")
    p.add_argument("--root", help="the folder of the grid's cells (default: the grid config's run.root)")
    p.add_argument("--out", help="output folder (default: runs/plots/<grid>; name results/grid to update the "
                                 "committed tables)")
    p.add_argument("--timing", help="JSON written by benchmarks/training_time.py --json (adds a panel to Fig. 6)")
    args = p.parse_args(argv)
    try:
        grid = grid_config(args.grid)
    except ValueError as e:
        raise SystemExit(f"--grid {e}")
    root = Path(args.root or grid["root"])
    out = Path(args.out or Path("runs") / "plots" / grid["name"])
    cells = load_cells(root)
    known = set(grid["scenarios"]) | {"none"}
    cells = [c for c in cells if c["scenario"] in known and (c["algorithm"] in grid["algorithms"] or
                                                              (c["algorithm"] == "sac" and grid["sac"]))]
    if not cells:
        raise SystemExit(f"no finished cell (eval.json) of grid {grid['name']!r} under {root}")
    c, md = table(cells, grid)
    atomic_write_bytes(out / "grid.csv", c.encode())
    atomic_write_bytes(out / "grid.md", md.encode())
    fig5(cells, out / "fig5.png", grid)
    timing = json.loads(Path(args.timing).read_text()) if args.timing else None
    fig6(cells, out / "fig6.png", timing, grid)
    print(md)
    print(f"{len(cells)} cells; wrote {out / 'grid.md'}, grid.csv, fig5.png, fig6.png")
    return cells


if __name__ == "__main__":
    main()
