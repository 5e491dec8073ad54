"""Policies evaluated across links: which delays does each policy serve, and how well?

Each policy file is evaluated on every link of ``--links`` that its history covers
(``check_policy_covers``), with 100 deterministic episodes of a held-out seed; a link it
cannot represent is recorded as not covered, with the reason. Writes ``transfer.json``
(every cell, written after each one, so that a rerun continues where it stopped),
``transfer.md`` (success rates, policies by links) and ``transfer.png``.

Links: ``c-d`` is constant delay d (d_o = d // 2, d_a = d - d_o); ``r-d`` the grid's random
delay (d_a = d / 2, d_o = d / 2 + U{0..d/2}).

    python recipes/delay_transfer.py \\
        --policy K10=results/delay_transfer/bsac-d4to8-K10-s0/policy.pt \\
        --policy c-4=results/grid/c-4/bsac-s0/policy.pt --policy c-8=results/grid/c-8/bsac-s0/policy.pt \\
        --links c-2,c-3,c-4,c-5,c-6,c-7,c-8,r-4,r-6 --out results/delay_transfer
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from torchrl_teleop.env_factory import DelayConfig

from torchrl_teleop.files import atomic_write_bytes, atomic_write_json

from torchrl_teleop.policies import check_policy_covers
from torchrl_teleop.evaluation import evaluate
from torchrl_teleop.files import figure_png, labelled_file
from torchrl_teleop.policies import load_policy, policy_history
from torchrl_teleop.scenarios import scenario
from torchrl_teleop.scenarios import HELD_OUT_SEED

def parse_link(name: str) -> DelayConfig:
    """``c-d`` / ``r-d`` as a :class:`DelayConfig` (:func:`torchrl_teleop.scenarios.scenario`)."""
    return scenario(name, arg="--links")


def evaluate_cell(actor, meta, link: str, episodes: int, seed: int) -> dict:
    try:
        delay = check_policy_covers(meta, parse_link(link))
    except ValueError as err:
        return {"covered": False, "reason": str(err)}
    t0 = time.time()
    res = evaluate(actor, delay, meta["algorithm"], episodes=episodes, seed=seed, meta=meta,
                   env_kwargs=dict(meta.get("env_kwargs") or {}))
    return {"covered": True, "delay": {k: v for k, v in vars(delay).items()}, "wall_s": time.time() - t0,
            **{k: res[k] for k in ("success_rate", "success_rate_stderr", "steps_mean", "steps_std", "return_mean", "episodes")}}


def to_markdown(results: dict, policies: dict, links: list, header: str) -> str:
    lines = [header, "", "| policy | trained under | K | " + " | ".join(links) + " |",
             "| --- | --- | ---: | " + " | ".join("---:" for _ in links) + " |"]
    for label, info in policies.items():
        cells = []
        for link in links:
            r = results.get(label, {}).get(link)
            if r is None:
                cells.append("")
            elif not r["covered"]:
                cells.append("n/c")
            else:
                cells.append(f"{r['success_rate']:.2f}")
        lines.append(f"| {label} | {info['trained']} | {info['history']} | " + " | ".join(cells) + " |")
    lines += ["", "n/c: the policy's history K cannot represent the link (d_o + xi_o + d_a + xi_a > K): "
              "it is refused before any episode, not evaluated."]
    return "\n".join(lines) + "\n"


def to_png(results: dict, policies: dict, links: list, title: str) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kinds = [k for k in ("c", "r") if any(link.startswith(k + "-") for link in links)]
    colors = {label: f"C{i % 10}" for i, label in enumerate(policies)}  # one color per policy in every panel
    fig, axes = plt.subplots(1, len(kinds), figsize=(5.2 * len(kinds), 3.8), squeeze=False)
    for ax, kind in zip(axes[0], kinds):
        ks = [link for link in links if link.startswith(kind + "-")]
        for label in policies:
            pts = [(int(link[2:]), results[label][link]) for link in ks
                   if results.get(label, {}).get(link, {}).get("covered")]
            if not pts:
                continue
            x = [p[0] for p in pts]
            y = [p[1]["success_rate"] for p in pts]
            e = [p[1]["success_rate_stderr"] for p in pts]
            ax.errorbar(x, y, yerr=e, marker="o", capsize=3, label=label, color=colors[label],
                        lw=2.5 if label == next(iter(policies)) else 1.2)
        ax.set_xticks(sorted({int(link[2:]) for link in ks}))
        ax.set_xlabel("round-trip delay d (steps)")
        ax.set_ylabel("success rate")
        ax.set_ylim(-0.03, 1.03)
        ax.set_title("constant links (d_o = d // 2)" if kind == "c" else "random links (d_o = d/2 + U{0..d/2})", fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return figure_png(fig)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--policy", action="append", required=True, help="LABEL=PATH, repeated")
    p.add_argument("--links", default="c-2,c-3,c-4,c-5,c-6,c-7,c-8,r-4,r-6", help="comma-separated c-<d> / r-<d>")
    p.add_argument("--episodes", type=int, default=100, help='deterministic episodes per policy and link')
    p.add_argument("--seed", type=int, default=HELD_OUT_SEED, help=f"the episodes' seed (held out: {HELD_OUT_SEED})")
    p.add_argument("--threads", type=int, default=1, help='torch threads')
    p.add_argument("--out", type=Path, default=Path("runs/delay_transfer"),
                   help="folder for transfer.json, transfer.md, transfer.png (name results/delay_transfer to update the committed table)")
    args = p.parse_args(argv)
    links = [s.strip() for s in args.links.split(",") if s.strip()]
    for link in links:
        parse_link(link)  # fail now, not after hours
    specs = dict(labelled_file("--policy", s) for s in args.policy)

    import torch
    from tqdm import tqdm

    torch.set_num_threads(args.threads)
    out = args.out
    store = out / "transfer.json"
    saved = json.loads(store.read_text()) if store.is_file() else {}
    if saved and (saved.get("episodes"), saved.get("seed")) != (args.episodes, args.seed):
        raise ValueError(f"{store} holds results for episodes={saved.get('episodes')}, seed={saved.get('seed')}; "
                         f"use another --out or the same --episodes/--seed")
    results = saved.get("results", {})
    policies = {}
    loaded = {}
    for label, path in specs.items():
        actor, meta = load_policy(path)
        loaded[label] = (actor, meta)
        trained = DelayConfig(**meta["delay"])
        policies[label] = {"path": str(path), "algorithm": meta["algorithm"], "history": policy_history(meta),
                           "trained": trained.describe() + (", age over K + 1" if trained.age_scale == "history" else ""),
                           "frames": meta.get("frames")}
    todo = [(label, link) for label in specs for link in links if link not in results.get(label, {})]
    for label, link in tqdm(todo, desc="policy x link", unit="cell", file=sys.stdout):
        actor, meta = loaded[label]
        results.setdefault(label, {})[link] = evaluate_cell(actor, meta, link, args.episodes, args.seed)
        atomic_write_json({"episodes": args.episodes, "seed": args.seed, "policies": policies, "results": results}, store)
    atomic_write_json({"episodes": args.episodes, "seed": args.seed, "policies": policies, "results": results}, store)
    header = (f"Success rate over {args.episodes} deterministic episodes (seed {args.seed}) per policy and link. "
              f"Command: `python recipes/delay_transfer.py {' '.join(sys.argv[1:]) if argv is None else ' '.join(argv)}`")
    atomic_write_bytes(out / "transfer.md", to_markdown(results, policies, links, header).encode())
    atomic_write_bytes(out / "transfer.png", to_png(results, policies, links,
                                                    f"success rate per link, {args.episodes} episodes, seed {args.seed}"))
    print(to_markdown(results, policies, links, header))
    print(f"wrote {out / 'transfer.md'}, {out / 'transfer.png'}, {store}")
    return results


if __name__ == "__main__":
    main()
