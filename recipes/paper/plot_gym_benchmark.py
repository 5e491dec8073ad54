"""BPQL's setting on Gymnasium MuJoCo (total delay 9: d_o = 5, d_a = 4): our learning curves
beside BPQL's published ones, a table at 50k/100k/150k/200k env steps, and the issue's targets.

    python recipes/paper/plot_gym_benchmark.py                # results/gym_benchmark -> runs/plots/gym_benchmark/gym_benchmark.{md,png,csv}
    python recipes/paper/plot_gym_benchmark.py --out results/gym_benchmark # the committed tables
    python recipes/paper/plot_gym_benchmark.py --out results/gym_benchmark \
        --arm "orthogonal init=results/gym_benchmark/orthogonal"            # another root's cells beside them

Reads the cells of ``recipes/grid/bpql.yaml`` under ``--cells``
(``<env id>/d9-o5-jo0-ja0/<algorithm>-s<seed>/metrics.csv``: the mean return of 10
deterministic episodes every 5k env steps), partial ones included (the table says how many
seeds reach each step), and BPQL's curves from ``bpql_reference.json``
(``recipes/paper/bpql_reference.py``: read off their figure's pixels). Curves: mean over seeds with
the min-max band; BPQL's are dashed. Each ``--arm LABEL=FOLDER`` adds the cells of another
root (the same grid with one setting changed, such as ``network.init=orthogonal``) as series
named "<algorithm>, LABEL", with their own rows and target lines.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
from pathlib import Path

import numpy as np

from torchrl_teleop.algorithms import display_label
from torchrl_teleop.trainers.run_folder import EVAL_FILE, METRICS_FILE


ROOT = Path(__file__).resolve().parents[2]
ENVS = {"InvertedPendulum-v5": [50_000, 100_000, 150_000], "HalfCheetah-v5": [50_000, 100_000, 150_000, 200_000]}
ALGORITHMS = ["bsac", "sacas", "mapping"]
REF_LABEL = {"BPQL": "BPQL", "Augmented SAC": "Augmented SAC", "Delayed-SAC": "Delayed-SAC"}
LINK = "d9-o5-jo0-ja0"
SEEDS = [0, 1, 2]


def curves(root: Path, env_id: str, algorithm: str) -> dict[int, dict[int, float]]:
    """{seed: {frames: eval_return}} of the finished cells (those with their final ``eval.json``):
    a training still running is not drawn or tabled beside finished ones."""
    out = {}
    for seed in SEEDS:
        path = root / env_id / LINK / f"{algorithm}-s{seed}" / METRICS_FILE
        if path.exists() and (path.parent / EVAL_FILE).exists():
            rows = list(csv.DictReader(path.open()))
            out[seed] = {int(r["frames"]): float(r["eval_return"]) for r in rows if r.get("eval_return")}
    return out


def _seeds(n: int) -> str:
    """``"1 seed"``, ``"3 seeds"``."""
    return f"{n} seed" if n == 1 else f"{n} seeds"


def at(c: dict[int, dict[int, float]], step: int) -> list[float]:
    return [v[step] for v in c.values() if step in v]


def parse_arm(text: str) -> tuple[str, Path]:
    """``"LABEL=FOLDER"`` -> (label, folder); the folder must exist."""
    label, sep, folder = text.partition("=")
    label, folder = label.strip(), folder.strip()
    if not sep or not label or not folder:
        raise SystemExit(f"--arm: expected LABEL=FOLDER (for example 'orthogonal init=results/gym_benchmark/orthogonal'), "
                         f"got {text!r}")
    path = Path(folder)
    if not path.is_dir():
        raise SystemExit(f"--arm {text!r}: {path} is not a folder")
    return label, path


def targets(data: dict, ref: dict, suffix: str = "", sacas: dict | None = None) -> list[str]:
    """The issue's target lines from ``{env: {algorithm: curves}}``; ``suffix`` names the arm.
    ``sacas`` (the grid's HalfCheetah SACAS curves) stands in for an arm without SACAS runs of its
    own, and the line says so."""
    lines = []
    ip = data.get("InvertedPendulum-v5", {}).get("bsac", {})
    if ip:
        by100 = {s: max((r for f, r in v.items() if f <= 100_000), default=None) for s, v in ip.items()}
        ok = len(by100) == len(SEEDS) and all(r is not None and r >= 950 for r in by100.values())
        lines.append(f"- InvertedPendulum, BSAC{suffix} >= 950 by 100k in every seed (the best periodic evaluation up to "
                     f"100k): {', '.join(f's{s}: {r:.0f}' for s, r in by100.items() if r is not None)} -> "
                     f"{'met' if ok else 'not met' if len(by100) == len(SEEDS) else 'not all seeds yet'}")
    hc = data.get("HalfCheetah-v5", {})
    if hc.get("bsac"):
        bpql = ref["HalfCheetah-v5"]["curves"]["BPQL"].get("200000")
        b = {s: v.get(200_000) for s, v in hc["bsac"].items()}
        own = hc.get("sacas", {})
        borrowed = not own and bool(sacas)
        sa = {s: v.get(200_000) for s, v in (sacas if borrowed else own).items()}
        done = [s for s in SEEDS if b.get(s) is not None]
        if done and bpql:
            mean = float(np.mean([b[s] for s in done]))
            within = mean >= bpql - 0.25 * abs(bpql)  # BPQL's curve is the bar: above it by any margin is within
            missing = [s for s in done if sa.get(s) is None]
            if any(b[s] <= sa[s] for s in done if sa.get(s) is not None):
                above = "no"
            elif missing:  # a seed without its SACAS run decides nothing either way
                above = f"not measured yet (no SACAS run at 200k for seed {', '.join(map(str, missing))})"
            else:
                above = "yes"
            whose = " (the default grid's SACAS runs: this arm has none)" if borrowed else ""
            per_seed = ", ".join(f"s{s}: {100 * (b[s] - bpql) / abs(bpql):+.0f}%" for s in done)
            lines.append(f"- HalfCheetah at 200k: BSAC{suffix} {mean:.0f} (mean of {_seeds(len(done))}) against BPQL's "
                         f"{bpql:.0f}: {'within' if within else 'not within'} 25% (at most 25% below it; per seed: {per_seed}); "
                         f"above SACAS in every seed{whose}: {above}")
    return lines


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--cells", type=Path, default=ROOT / "results" / "gym_benchmark", help="the folder of the grid's cells (read)")
    p.add_argument("--reference", type=Path, default=ROOT / "results" / "gym_benchmark" / "bpql_reference.json",
                   help="BPQL's curves (recipes/paper/bpql_reference.py)")
    p.add_argument("--out", type=Path, default=Path("runs") / "plots" / "gym_benchmark", help="output folder")
    p.add_argument("--arm", action="append", default=[], metavar="LABEL=FOLDER",
                   help="another root's cells drawn and tabled beside --cells' as '<algorithm>, LABEL' (repeatable)")
    args = p.parse_args(argv)
    out = args.out
    ref = json.loads(args.reference.read_text())["envs"]
    arms = [("", args.cells)] + [parse_arm(a) for a in args.arm]
    labels = [a for a, _ in arms]
    if len(set(labels)) != len(labels):
        raise SystemExit(f"--arm: each label once, got {labels[1:]}")
    # {arm label: {env: {algorithm: curves}}}, finished cells only
    by_arm = {arm: {e: {a: c for a in ALGORITHMS if (c := curves(root, e, a))} for e in ENVS} for arm, root in arms}
    data = by_arm[""]

    def series(env_id):
        for arm, d in by_arm.items():
            for alg, c in d[env_id].items():
                yield (display_label(alg, long=True) if not arm else f"{display_label(alg)}, {arm}"), alg, arm, c

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from torchrl_teleop.files import atomic_write_bytes, figure_png

    fig, axes = plt.subplots(1, len(ENVS), figsize=(6 * len(ENVS), 4.2))
    # BPQL's curves take the colours after the most series any panel draws, so that each of
    # them has one colour in every panel
    first_ref = max([3] + [len(list(series(e))) for e in ENVS])
    for ax, env_id in zip(np.atleast_1d(axes), ENVS):
        ours = list(series(env_id))
        for i, (name, alg, _, c) in enumerate(ours):
            steps = sorted({f for v in c.values() for f in v})
            vals = [at(c, f) for f in steps]
            mean = [np.mean(v) for v in vals]
            ax.plot(steps, mean, color=f"C{i}", label=f"{name} ({_seeds(len(c))})")
            ax.fill_between(steps, [min(v) for v in vals], [max(v) for v in vals], color=f"C{i}", alpha=0.2)
        for j, (name, vals) in enumerate(ref[env_id]["curves"].items()):
            pts = sorted((int(k), v) for k, v in vals.items() if v is not None)
            if pts:
                ax.plot(*zip(*pts), "--", color=f"C{first_ref + j}", label=f"{REF_LABEL[name]} (BPQL's plot)")
        ax.set_title(f"{env_id}, total delay 9 (d_o 5, d_a 4)")
        ax.set_xlabel("env steps")
        ax.set_ylabel("mean return (10 episodes)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out / "gym_benchmark.png", figure_png(fig))
    plt.close(fig)

    rows, md = [], ["| env | algorithm | " + " | ".join(f"{s // 1000}k" for s in ENVS["HalfCheetah-v5"]) + " |",
                    "| --- | --- |" + " --- |" * len(ENVS["HalfCheetah-v5"])]
    for env_id, steps in ENVS.items():
        for name, alg, arm, c in series(env_id):
            cells = []
            for s in ENVS["HalfCheetah-v5"]:
                v = at(c, s) if s in steps else []
                cells.append("-" if not v else f"{np.mean(v):.0f} ({min(v):.0f}-{max(v):.0f}, {_seeds(len(v))})")
                rows.append({"env": env_id, "algorithm": alg, "step": s, "mean": np.mean(v) if v else "",
                             "min": min(v) if v else "", "max": max(v) if v else "", "seeds": len(v), "arm": arm})
            md.append(f"| {env_id} | {name} | " + " | ".join(cells) + " |")
        for name, vals in ref[env_id]["curves"].items():
            cells = [("-" if s not in steps or vals.get(str(s)) is None else f"{vals[str(s)]:.0f}")
                     for s in ENVS["HalfCheetah-v5"]]
            md.append(f"| {env_id} | {REF_LABEL[name]}, BPQL's plot | " + " | ".join(cells) + " |")
    grid_sacas = data["HalfCheetah-v5"].get("sacas")
    lines = [t for arm, d in by_arm.items() for t in targets(d, ref, f" ({arm})" if arm else "", grid_sacas)]
    md += ["", "Targets:", *(lines or ["- no cell trained yet"])]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=["env", "algorithm", "step", "mean", "min", "max", "seeds", "arm"])
    w.writeheader()
    w.writerows(rows)
    atomic_write_bytes(out / "gym_benchmark.csv", buf.getvalue().encode())
    atomic_write_bytes(out / "gym_benchmark.md", ("\n".join(md) + "\n").encode())
    print("\n".join(md))
    return {"data": data, "markdown": md}


if __name__ == "__main__":
    main()
