"""The robustness suite: a trained policy under the paper's fault scenarios
(Section IV-C and IV-D, Tables III-X, Fig. 7 and 9), ours beside the paper's.

    python recipes/evaluate_robustness.py --policy results/bsac_d6_policy.pt --episodes 100 --seed 0 --out results/robustness
    python recipes/evaluate_robustness.py --policy P --scenarios packet_loss,interruption --out /tmp/robustness
    python recipes/evaluate_robustness.py --list                  # the scenarios and their parameters

Every case is ``--episodes`` seeded trials simulated as one batch of robots
(``experiment.evaluate``), with the delay configuration the policy was trained
under (its file says which) and the faults of the case composed around the
delay transforms (``torchrl_teleop.transforms.faults``; the cases are
``torchrl_teleop.transforms.fault_suite``). All cases use the same
``--seed``, so they start from the same initial states and targets (common
random numbers: differences between cases come from the faults). A case whose
configuration is the nominal one (60 kg, no noise, the trained split) is run
once and shared by the tables that list it.

Outputs in ``--out`` (each written atomically, rewritten after every scenario
so that a stopped run leaves what it finished):

- ``robustness.csv``: scenario, parameter, success_rate, steps_mean, steps_std,
  collision_rate, paper_success, paper_steps, and more columns after those;
- ``robustness.md``: a table per paper table, the paper's numbers beside ours,
  with the command, the policy file, the git commit, seed and episodes;
- ``robustness.png``: success rate vs parameter, ours vs the paper, one panel per table.

Two scenarios are not the paper's experiments and say so: ``obs_delay``
evaluates the given policy (trained with one split d_o + d_a = d) under every
split d_o = 0..d; Fig. 7 retrains a policy per split (``recipes/paper/do_sweep.py``).
``obstacles`` is the direct transfer of Fig. 9 to the obstacle task, one case per
layout of ``OBSTACLE_LAYOUTS`` (``FreeFloatingEnv(obstacles=name)``); the retraining of
Fig. 10 is a training run (``results/obstacles.md``).
"""

from __future__ import annotations

import argparse
import csv
import io
import math
import shlex
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import torch
from tqdm import tqdm

from torchrl_teleop.files import refuse_quick_into_tracked
from torchrl_teleop._paper import ROBUSTNESS as PAPER
from torchrl_teleop.env_factory import DelayConfig
from torchrl_teleop.evaluation import evaluate
from torchrl_teleop.files import atomic_write_bytes, figure_png, git_commit
from torchrl_teleop.policies import load_policy
from torchrl_teleop.transforms.fault_suite import FaultScenario as Scenario
from torchrl_teleop.transforms.fault_suite import robustness_scenarios as scenarios


# ================================================================ helpers
def fmt_steps(mean, std) -> str:
    return f"{mean:.2f}±{std:.2f}"


CSV_COLUMNS = ["scenario", "parameter", "success_rate", "steps_mean", "steps_std", "collision_rate",
               "paper_success", "paper_steps", "table", "success_rate_stderr", "return_mean", "episodes", "seed",
               "wall_s"]


def to_csv(rows: list[dict]) -> bytes:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CSV_COLUMNS, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if r.get(k) is None else r[k]) for k in CSV_COLUMNS})
    return buf.getvalue().encode()


def to_markdown(rows: list[dict], scen: dict[str, Scenario], header: dict) -> bytes:
    lines = ["# Robustness of a delay-trained policy (the paper's Tables III-X)", ""]
    lines += [f"- command: `{header['command']}`",
              f"- policy: `{header['policy']}` ({header['policy_meta']})",
              f"- git commit: `{header['commit']}`",
              f"- episodes per case: {header['episodes']}, seed: {header['seed']} (the same initial states in every case)",
              f"- delay: {header['delay']}",
              f"- written: {header['date']}, wall time so far {header['wall_min']:.1f} min",
              "",
              "Success rate and steps per episode (mean ± std over the episodes, a failed episode counts "
              "250 steps as in the paper). Paper: BSAC, delay 6, 100 trials per case.",
              ""]
    by = {}
    for r in rows:
        by.setdefault(r["scenario"], []).append(r)
    for name, s in scen.items():
        if name not in by:
            continue
        lines += [f"## {s.table}: {s.title}", ""]
        if s.note:
            lines += [s.note, ""]
        show_collision = name == "obstacles"
        head = f"| {s.param} | success (ours) | success (paper) | steps (ours) | steps (paper) |"
        sep = "| --- | --- | --- | --- | --- |"
        if show_collision:
            head += " collision rate |"
            sep += " --- |"
        if name == "obs_delay":
            head += " return (ours) |"
            sep += " --- |"
        lines += [head, sep]
        for r in by[name]:
            ps = "" if r["paper_success"] is None else f"{r['paper_success']:.2f}"
            line = (f"| {r['parameter']} | {r['success_rate']:.2f} ± {r['success_rate_stderr']:.2f} | {ps} | "
                    f"{fmt_steps(r['steps_mean'], r['steps_std'])} | {r['paper_steps'] or ''} |")
            if show_collision:
                line += f" {r['collision_rate']:.2f} |"
            if name == "obs_delay":
                line += f" {r['return_mean']:.1f} |"
            lines.append(line)
        lines.append("")
    lines += ["(± after our success rate: its standard error over the episodes.)", ""]
    return "\n".join(lines).encode()


def to_png(rows: list[dict], scen: dict[str, Scenario], title: str) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by = {}
    for r in rows:
        by.setdefault(r["scenario"], []).append(r)
    names = [n for n in scen if n in by]
    ncol = min(3, len(names))
    nrow = math.ceil(len(names) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(5.2 * ncol, 3.8 * nrow), squeeze=False)
    for ax, name in zip(axes.flat, names):
        s, rs = scen[name], by[name]
        if name == "periodic_joint_failure":
            # one line per faulty-joint group, x = T1
            for i, group in enumerate(("joint 1", "joint 2", "joint 3", "joints 1,2,3")):
                g = [r for r in rs if r["parameter"].startswith(group + ",")]
                if not g:
                    continue
                x = [int(r["parameter"].split("T1=")[1]) for r in g]
                c = f"C{i}"
                ax.plot(x, [r["success_rate"] for r in g], "o-", color=c, label=f"{group} (ours)")
                px = [(xi, r["paper_success"]) for xi, r in zip(x, g) if r["paper_success"] is not None]
                if px:
                    ax.plot(*zip(*px), "s--", color=c, alpha=0.6, label=f"{group} (paper)")
            ax.set_xticks([5, 10, 15])
            ax.legend(fontsize=6, ncol=2)
        else:
            numeric = all(isinstance(r["value"], (int, float)) for r in rs)
            x = [r["value"] if numeric else i for i, r in enumerate(rs)]
            ax.plot(x, [r["success_rate"] for r in rs], "o-", color="C0", label="ours")
            px = [(xi, r["paper_success"]) for xi, r in zip(x, rs) if r["paper_success"] is not None]
            if px:
                ax.plot(*zip(*px), "s--", color="C3", alpha=0.7, label="paper")
            if name == "obstacles":
                ax.plot(x, [r["collision_rate"] for r in rs], "^", color="C1", label="collision rate (ours)")
            if not numeric:
                ax.set_xticks(x, [r["parameter"] for r in rs])
            ax.legend(fontsize=7)
        ax.set_title(f"{s.table}: {s.title}", fontsize=8, wrap=True)
        ax.set_xlabel(s.param, fontsize=8)
        ax.set_ylabel("success rate", fontsize=8)
        ax.set_ylim(-0.03, 1.03)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(names):]:
        ax.axis("off")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return figure_png(fig)


# ================================================================ main
def parse_args(argv=None):
    p = argparse.ArgumentParser(description="Evaluate a policy under the paper's fault scenarios (Tables III-X).")
    p.add_argument("--policy", help="policy file written by the training recipe (policy.pt)")
    p.add_argument("--episodes", type=int, default=100, help="trials per case, simulated as one batch (default 100)")
    p.add_argument("--seed", type=int, default=0, help="seed of every case (default 0)")
    p.add_argument("--scenarios", default="all",
                   help="comma-separated subset of the scenarios (default all; see --list)")
    p.add_argument("--obs-delay", default=None,
                   help="comma-separated splits d_o for the obs_delay scenario (default 0..d)")
    p.add_argument("--out", default="runs/robustness",
                   help="output folder (default runs/robustness; name results/robustness to update the committed tables)")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    p.add_argument("--list", action="store_true", help="list the scenarios and their cases, and exit")
    return p.parse_args(argv)


def main(argv=None) -> list[dict]:
    args = parse_args(argv)
    refuse_quick_into_tracked(args.episodes, args.out)
    torch.set_num_threads(args.threads)
    if args.list:
        for s in scenarios(DelayConfig(delay=6), list(range(7))).values():
            print(f"{s.name:24s} {s.table:18s} {s.param}: {', '.join(c.label for c in s.cases)}")
        return []
    if not args.policy:
        raise SystemExit("--policy PATH is required (a policy.pt written by recipes/bsac_freefloating.py)")
    if args.episodes < 1:
        raise SystemExit(f"--episodes={args.episodes} must be >= 1")
    actor, meta = load_policy(args.policy)
    algorithm = meta["algorithm"]
    delay = DelayConfig(**meta["delay"])
    if args.obs_delay is None:
        obs_delays = list(range(delay.delay + 1))
    else:
        try:
            obs_delays = [int(v) for v in args.obs_delay.split(",") if v.strip()]
        except ValueError:
            raise SystemExit(f"--obs-delay={args.obs_delay!r} must be comma-separated integers in 0..{delay.delay}")
        bad = [v for v in obs_delays if not 0 <= v <= delay.delay]
        if bad or not obs_delays:
            raise SystemExit(f"--obs-delay={args.obs_delay!r}: every split must be in 0..{delay.delay} (d of the policy)")
    scen = scenarios(delay, obs_delays)
    if args.scenarios != "all":
        wanted = [w.strip() for w in args.scenarios.split(",") if w.strip()]
        unknown = [w for w in wanted if w not in scen]
        if unknown or not wanted:
            raise SystemExit(f"--scenarios: unknown {unknown}; allowed values: all or a comma-separated subset of "
                             f"{list(scen)}")
        scen = {k: v for k, v in scen.items() if k in wanted}

    out = Path(args.out)
    header = {
        "command": shlex.join(["python", *sys.argv]) if argv is None else shlex.join(["python", "recipes/evaluate_robustness.py", *argv]),
        "policy": args.policy,
        "policy_meta": f"{algorithm}, trained {meta.get('frames', '?')} frames, seed {meta.get('seed', '?')}",
        "commit": git_commit(),
        "episodes": args.episodes,
        "seed": args.seed,
        "delay": delay.describe(),
        "date": "",
        "wall_min": 0.0,
    }
    n_cases = sum(len(s.cases) for s in scen.values())
    n_unique = n_cases - max(0, sum(c.nominal for s in scen.values() for c in s.cases) - 1)
    print(f"policy {args.policy} ({header['policy_meta']}), {delay.describe()}; {len(scen)} scenarios, "
          f"{n_unique} evaluations of {args.episodes} episodes, seed {args.seed} -> {out}/")
    rows: list[dict] = []
    cache: dict[str, dict] = {}
    t_start = time.time()
    tty = sys.stderr.isatty()
    # In a log file, a line every 30 s rather than one per refresh.
    bar = tqdm(total=n_unique, unit="case", dynamic_ncols=tty, ncols=None if tty else 120, mininterval=0.1 if tty else 30)
    for s in scen.values():
        for c in s.cases:
            if c.nominal and "nominal" in cache:
                res = cache["nominal"]
            else:
                bar.set_description(f"{s.name} {c.label}", refresh=tty)
                kwargs = {"delay": delay, **c.build(delay)}
                t0 = time.time()
                res = evaluate(actor, kwargs.pop("delay"), algorithm, episodes=args.episodes, seed=args.seed, **kwargs)
                res["wall_s"] = round(time.time() - t0, 2)
                bar.update(1)
                if c.nominal:
                    cache["nominal"] = res
            paper = PAPER.get(s.table, {}).get(c.label)
            rows.append({
                "scenario": s.name, "parameter": c.label, "value": c.value, "table": s.table,
                "success_rate": round(res["success_rate"], 4), "success_rate_stderr": round(res["success_rate_stderr"], 4),
                "steps_mean": round(res["steps_mean"], 2), "steps_std": round(res["steps_std"], 2),
                "collision_rate": round(res["collision_rate"], 4), "return_mean": round(res["return_mean"], 3),
                "paper_success": None if paper is None else paper[0], "paper_steps": None if paper is None else paper[1],
                "episodes": res["episodes"], "seed": args.seed, "wall_s": res["wall_s"],
            })
        # Rewrite the outputs after every scenario: a stopped run keeps what it finished.
        header["date"] = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
        header["wall_min"] = (time.time() - t_start) / 60
        atomic_write_bytes(out / "robustness.csv", to_csv(rows))
        atomic_write_bytes(out / "robustness.md", to_markdown(rows, scen, header))
        atomic_write_bytes(out / "robustness.png", to_png(
            rows, scen, f"{Path(args.policy).name}: {header['policy_meta']}; {args.episodes} episodes, seed {args.seed}"))
    bar.close()
    print(f"done in {(time.time() - t_start) / 60:.1f} min: {out}/robustness.csv, robustness.md, robustness.png")
    return rows


if __name__ == "__main__":
    main()
