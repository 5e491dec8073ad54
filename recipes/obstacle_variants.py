"""The obstacle task's variants side by side: success and collision rates of each policy.

Every policy runs 100 deterministic episodes per layout and seed on the obstacle task at its
training delay, with the episode going on after a contact (``terminate_on_collision`` off,
whatever the training used), so that the collision rate counts every episode with any
contact and the rows compare like with like. Writes ``variants.json`` (every row, written
after each one: a rerun continues where it stopped), ``variants.md`` and ``variants.png``.

    python recipes/obstacle_variants.py \\
        --variant "direct transfer=results/bsac_d6_policy.pt" \\
        --variant "C_obs=-1, 70k=results/bsac_d6_obstacles_policy.pt" \\
        --variant "terminate on contact=runs/obstacles/terminate/policy.pt" \\
        --layouts side,beyond --seeds 31337,0 --out results/obstacles
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

from torchrl_teleop.files import refuse_quick_into_tracked
from torchrl_teleop.envs import OBSTACLE_LAYOUTS
from torchrl_teleop.env_factory import DelayConfig
from torchrl_teleop.files import atomic_write_bytes, atomic_write_json
from torchrl_teleop.evaluation import evaluate
from torchrl_teleop.files import figure_png, labelled_file
from torchrl_teleop.policies import load_policy
from torchrl_teleop.scenarios import HELD_OUT_SEED
from torchrl_teleop.trainers.run_folder import CONFIG_FILE


def training(meta: dict, path: Path) -> str:
    """What the policy was trained with, from its file (and its run's config.yaml if beside it)."""
    kw = meta.get("env_kwargs") or {}
    parts = [f"{meta.get('frames', '?')} frames"]
    if kw.get("obstacles"):
        parts.append(f"{kw['obstacles']}, C_obs={kw.get('C_obs')}")
        if kw.get("terminate_on_collision"):
            parts.append("ends at contact")
    else:
        parts.append("no obstacles")
    cfg = path.parent / CONFIG_FILE
    if cfg.is_file():
        import yaml

        init = ((yaml.safe_load(cfg.read_text()) or {}).get("run") or {}).get("init_policy")
        if init:
            parts.append(f"from {Path(init).name}")
    return ", ".join(parts)


def row_key(label, layout, seed):
    return f"{label}|{layout}|{seed}"


def to_markdown(rows: list, header: str) -> str:
    out = [header, "", "| variant | training | layout | seed | success rate | steps | collision rate |",
           "| --- | --- | --- | ---: | ---: | ---: | ---: |"]
    for r in rows:
        out.append(f"| {r['label']} | {r['training']} | {r['layout']} | {r['seed']} | {r['success_rate']:.2f} | "
                   f"{r['steps_mean']:.1f} +/- {r['steps_std']:.1f} | {r['collision_rate']:.2f} |")
    return "\n".join(out) + "\n"


def to_png(rows: list, labels: list, layouts: list, title: str) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(layouts), figsize=(5.0 * len(layouts), 3.8), squeeze=False)
    for ax, layout in zip(axes[0], layouts):
        for i, label in enumerate(labels):
            pts = [r for r in rows if r["label"] == label and r["layout"] == layout]
            if pts:
                ax.scatter([r["collision_rate"] for r in pts], [r["success_rate"] for r in pts], label=label,
                           s=40, marker="os^vDP*X"[i % 8])
        ax.axhspan(0.9, 1.02, xmin=0, xmax=0.1 / 1.04, color="tab:green", alpha=0.15, lw=0)
        ax.set_xlim(-0.02, 1.02)
        ax.set_ylim(-0.02, 1.02)
        ax.set_xlabel("collision rate (episodes with any contact)")
        ax.set_ylabel("success rate")
        ax.set_title(f"layout {layout!r} (green: success >= 0.9, collisions <= 0.1)", fontsize=9)
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7, loc="lower left")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return figure_png(fig)


def main(argv=None) -> list:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--variant", action="append", required=True, help="LABEL=PATH, repeated")
    p.add_argument("--layouts", default="side,beyond", help='obstacle layouts to evaluate on, comma-separated')
    p.add_argument("--seeds", default=f"{HELD_OUT_SEED},0", help='evaluation seeds, comma-separated')
    p.add_argument("--episodes", type=int, default=100, help='deterministic episodes per variant, layout and seed')
    p.add_argument("--threads", type=int, default=1, help='torch threads')
    p.add_argument("--out", type=Path, default=Path("runs/obstacle_variants"),
                   help="folder for the variants table, JSON and figure (name results/obstacles to update the committed table)")
    args = p.parse_args(argv)
    refuse_quick_into_tracked(args.episodes, args.out)
    layouts = [s for s in args.layouts.split(",") if s]
    for layout in layouts:
        if layout not in OBSTACLE_LAYOUTS:
            raise ValueError(f"--layouts: {layout!r} is not a layout; allowed values: {list(OBSTACLE_LAYOUTS)}")
    try:
        seeds = [int(s) for s in args.seeds.split(",") if s]
    except ValueError:
        raise ValueError(f"--seeds {args.seeds!r}: expected comma-separated integers") from None
    if args.episodes < 1:
        raise ValueError(f"--episodes={args.episodes} must be >= 1")
    variants = dict(labelled_file("--variant", s) for s in args.variant)

    import torch
    from tqdm import tqdm

    torch.set_num_threads(args.threads)
    store = args.out / "variants.json"
    saved = json.loads(store.read_text()) if store.is_file() else {}
    if saved and saved.get("episodes") != args.episodes:
        raise ValueError(f"{store} holds rows of {saved.get('episodes')} episodes; use another --out or the same --episodes")
    done = {row_key(r["label"], r["layout"], r["seed"]): r for r in saved.get("rows", [])}
    loaded = {label: load_policy(path) for label, path in variants.items()}
    todo = [(label, layout, seed) for label in variants for layout in layouts for seed in seeds
            if row_key(label, layout, seed) not in done]
    for label, layout, seed in tqdm(todo, desc="variant x layout x seed", unit="row", file=sys.stdout):
        actor, meta = loaded[label]
        env_kwargs = {"obstacles": layout, "C_obs": float((meta.get("env_kwargs") or {}).get("C_obs", -1.0))}
        res = evaluate(actor, DelayConfig(**meta["delay"]), meta["algorithm"], episodes=args.episodes, seed=seed, env_kwargs=env_kwargs, meta=meta)
        done[row_key(label, layout, seed)] = {
            "label": label, "policy": str(variants[label]), "training": training(meta, variants[label]),
            "layout": layout, "seed": seed, **{k: res[k] for k in ("success_rate", "steps_mean", "steps_std",
                                                                  "collision_rate", "return_mean", "episodes")}}
        atomic_write_json({"episodes": args.episodes, "rows": list(done.values())}, store)
    order = {label: i for i, label in enumerate(variants)}
    rows = sorted((r for r in done.values() if r["label"] in order and r["layout"] in layouts and r["seed"] in seeds),
                  key=lambda r: (layouts.index(r["layout"]), seeds.index(r["seed"]), order[r["label"]]))
    atomic_write_json({"episodes": args.episodes, "rows": list(done.values())}, store)
    cmd = shlex.join(sys.argv[1:] if argv is None else argv)  # quoted: a label with spaces reruns as written
    header = (f"{args.episodes} deterministic episodes per row, at each policy's training delay, episodes going on "
              f"after a contact. Command: `python recipes/obstacle_variants.py {cmd}`")
    atomic_write_bytes(args.out / "variants.md", to_markdown(rows, header).encode())
    atomic_write_bytes(args.out / "variants.png", to_png(rows, list(variants), layouts,
                                                         f"obstacle task, {args.episodes} episodes per point (seeds {args.seeds})"))
    print(to_markdown(rows, header))
    return rows


if __name__ == "__main__":
    main()
