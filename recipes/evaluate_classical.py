"""Classical teleoperation controllers under the same delays and faults as the
learned policies: tuning on training seeds, then the held-out evaluation.

    # 1. gains: one set per controller, chosen on training seeds 0-4 over all Fig. 5 scenarios
    python recipes/evaluate_classical.py tune --seeds 0,1,2,3,4 --episodes-per-seed 4 --out results/classical
    # 2. the held-out evaluation (seed 31337): Fig. 5 scenarios and the robustness cases of Tables III-X
    python recipes/evaluate_classical.py evaluate --seed 31337 --episodes 100 --cases reduced --out results/classical
    # 3. (optional) redraw the figure from the CSV
    python recipes/evaluate_classical.py plot --out results/classical

The controllers (``torchrl_teleop.modules.controllers``) are torchrl policies read by the
very evaluator of the learned policies (``experiment.evaluate``: one batched env
of ``--episodes`` robots, deterministic, success and steps per episode), in the
env that ``make_env("bsac", delay)`` builds, so they see exactly what BSAC sees:

- ``jacobian``: the generalized-Jacobian law on the held (late) observation;
- ``predictive``: the same law on the state predicted by forward-simulating a
  copy of the nominal robot (60 kg, intact joints) under the commands in flight;
- ``mpc``: the predictor, then a choice among three gains (x0.5, x1, x2 of the
  tuned one) by 5-step rollouts on the model copy (Fig. 5 scenarios and the
  nominal case only: it costs about 3x the predictor).

The model is always the nominal robot, so under the robustness faults it is
wrong exactly where the faults make it wrong. The robustness cases are those of
``recipes/evaluate_robustness.py`` (reused, not redefined) at constant delay 6,
the delay the shipped BSAC policy ``results/bsac_d6_policy.pt`` was trained for;
that policy is evaluated beside them on the same seed (``--bsac``).

Tuning (``tune``): a grid over the law's gains (``--grid``), each set scored by the
mean success rate over the eight Fig. 5 scenarios (c-2..c-8, r-2..r-8), ties broken
by the mean steps, on ``--episodes-per-seed`` episodes of each training seed. One set
per controller for every delay: no delay-specific tuning. The held-out seed is
never used. Written: ``tuning.csv``, ``tuning.json`` (the chosen gains, which
``evaluate`` reads).

Outputs of ``evaluate`` in ``--out`` (rewritten after every case): ``classical.csv``,
``classical.md`` (tables, BSAC beside, the commands), ``classical.png``, and the
measured cost per decision of every controller.
"""

from __future__ import annotations

import argparse
import csv
import io
import itertools
import json
import shlex
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import torch

from torchrl_teleop.files import refuse_quick_into_tracked
from torchrl_teleop.env_factory import DelayConfig
from torchrl_teleop.evaluation import Timed, evaluate
from torchrl_teleop.files import atomic_write_bytes, atomic_write_json, figure_png, git_commit
from torchrl_teleop.modules.controllers import CLASSICAL_CONTROLLERS, classical_controller
from torchrl_teleop.policies import load_policy
from torchrl_teleop.scenarios import HELD_OUT_SEED, scenario
from torchrl_teleop.trainers.run_folder import EVAL_FILE
from torchrl_teleop.transforms.fault_suite import robustness_scenarios

NAMES = {"jacobian": "generalized Jacobian on the late state", "predictive": "predictive (model copy)",
         "mpc": "predictive + 5-step MPC", "bsac": "BSAC (c-6 policy)"}
#: Tables III-X of the robustness suite (the obstacle task and the split sweep are not among them).
ROBUSTNESS_TABLES = ("base_mass", "periodic_joint_failure", "random_joint_failure", "observation_noise",
                     "packet_loss", "interruption", "action_noise", "mass_decay")
DEFAULT_GRID = "gain=1.5,3,6;vmax=0.25,0.5;kd=3,6,12"
#: ``--cases reduced``: every case of Tables IV (joint failures), V, VII and VIII, the
#: extremes of III, VI and IX and the strongest decay of X (31 evaluations with the
#: nominal case instead of 41), to keep the predictor's evaluation within its time budget.
REDUCED_CASES = {
    "III: 30", "III: 90", "V: 0.2", "V: 0.5", "V: 0.8", "VI: 0.01", "VI: 0.025",
    "VII: 0.2", "VII: 0.5", "VII: 0.8", "VII: 1.0", "VIII: 5", "VIII: 10", "VIII: 15", "VIII: 20",
    "IX: 0.2", "IX: 0.5", "X: 6",
    *(f"IV: {j}, T1={t}" for j in ("joint 1", "joint 2", "joint 3", "joints 1,2,3") for t in (5, 10, 15)),
}


def fig5_scenarios() -> dict[str, DelayConfig]:
    """c-d: constant d, d_o = d_a = d/2; r-d: d_a = d/2, d_o = d/2 + U{0..d/2}."""
    return {name: scenario(name) for kind in "cr" for name in (f"{kind}-{d}" for d in (2, 4, 6, 8))}


def parse_grid(text: str) -> list[dict]:
    axes = {}
    for part in text.split(";"):
        key, _, vals = part.partition("=")
        key = key.strip()
        if key not in ("gain", "vmax", "kd") or not vals:
            raise SystemExit(f"--grid: {part!r} must be NAME=v1,v2,... with NAME in gain, vmax, kd")
        axes[key] = [float(v) for v in vals.split(",")]
    keys = list(axes)
    return [dict(zip(keys, combo)) for combo in itertools.product(*axes.values())]


def write_csv(path, rows, columns):
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=columns, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow(r)
    atomic_write_bytes(path, buf.getvalue().encode())


# ================================================================ tune
def tune(args, command):
    seeds = [int(s) for s in args.seeds.split(",")]
    if HELD_OUT_SEED in seeds:
        raise SystemExit(f"--seeds must not contain the held-out evaluation seed {HELD_OUT_SEED}")
    grid = parse_grid(args.grid)
    scen = fig5_scenarios()
    wanted = [c.strip() for c in args.controllers.split(",")]
    for c in wanted:
        if c not in ("jacobian", "predictive"):
            raise SystemExit(f"--controllers: {c!r}; tune accepts jacobian, predictive (mpc uses predictive's gains)")
    rows, chosen = [], {}
    out = Path(args.out)
    t_start = time.time()
    for name in wanted:
        best = None
        for gains in grid:
            t0 = time.time()
            succ, steps = [], []
            for label, delay in scen.items():
                for s in seeds:
                    r = evaluate(classical_controller(name, delay, gains), delay, "bsac", episodes=args.episodes_per_seed, seed=s)
                    succ.append(r["success_rate"])
                    steps.append(r["steps_mean"])
            row = {"controller": name, **gains, "success_rate": round(sum(succ) / len(succ), 4),
                   "steps_mean": round(sum(steps) / len(steps), 2), "episodes": len(succ) * args.episodes_per_seed,
                   "wall_s": round(time.time() - t0, 1)}
            rows.append(row)
            print(row, flush=True)
            key = (row["success_rate"], -row["steps_mean"])
            if best is None or key > best[0]:
                best = (key, gains)
            write_csv(out / "tuning.csv", rows, ["controller", "gain", "vmax", "kd", "success_rate", "steps_mean",
                                                 "episodes", "wall_s"])
        chosen[name] = best[1]
    chosen["mpc"] = chosen.get("predictive")
    meta = {"command": command, "commit": git_commit(), "seeds": seeds, "episodes_per_seed": args.episodes_per_seed,
            "scenarios": list(scen), "grid": args.grid, "score": "mean success over scenarios x seeds, ties: mean steps",
            "gains": chosen, "wall_min": round((time.time() - t_start) / 60, 1)}
    atomic_write_json(meta, out / "tuning.json")
    print(json.dumps(meta, indent=2))


# ================================================================ evaluate
CSV_COLUMNS = ["group", "case", "controller", "success_rate", "success_rate_stderr", "steps_mean", "steps_std",
               "return_mean", "us_per_decision", "episodes", "seed", "wall_s", "bsac_ref_success", "bsac_ref_steps"]


def fmt(r):
    return f"{r['success_rate']:.2f} / {r['steps_mean']:.1f}"


def to_markdown(rows, header):
    L = ["# Classical teleoperation controllers under the same delays and faults", ""]
    L += [f"- command: `{header['command']}`", f"- tuning: `{header['tune_command']}` (gains: {header['gains']})",
          f"- git commit: `{header['commit']}`; written {header['date']}, wall time {header['wall_min']:.1f} min",
          f"- {header['episodes']} deterministic episodes per case, held-out seed {header['seed']} "
          "(the same initial states and targets for every controller)", "",
          "Each cell: success rate / mean steps (a failed episode counts 250 steps). The controllers' model is the "
          "nominal robot (60 kg base, intact joints) everywhere.", ""]
    ctrls = [c for c in (*CLASSICAL_CONTROLLERS, "bsac") if any(r["controller"] == c for r in rows)]
    for group, title in (("fig5", "Fig. 5 scenarios (c-d: d_o = d_a = d/2; r-d: d_o = d/2 + U{0..d/2})"),
                         ("robustness", "Robustness cases of Tables III-X at constant delay 6 (d_o = d_a = 3)")):
        grows = [r for r in rows if r["group"] == group]
        if not grows:
            continue
        L += [f"## {title}", ""]
        cases = list(dict.fromkeys(r["case"] for r in grows))
        ref = group == "robustness"
        head = "| case | " + " | ".join(NAMES[c] for c in ctrls) + (" | BSAC, results/robustness (seed 0) |" if ref else
                                                                     f" | BSAC, committed (seed {HELD_OUT_SEED}) |")
        L += [head, "| --- " * (len(ctrls) + 2) + "|"]
        for case in cases:
            cells = []
            by = {r["controller"]: r for r in grows if r["case"] == case}
            for c in ctrls:
                cells.append(fmt(by[c]) if c in by else "")
            any_r = next(iter(by.values()))
            refc = "" if any_r.get("bsac_ref_success") in (None, "") else \
                f"{any_r['bsac_ref_success']:.2f} / {any_r['bsac_ref_steps']:.1f}"
            L.append(f"| {case} | " + " | ".join(cells) + f" | {refc} |")
        L.append("")
    L += ["## Cost per decision", "",
          "Wall time of the policy call per robot and decision (the batch of robots evaluated together, "
          "measured inside the evaluations above on the same machine, mean over all its cases):", "",
          "| controller | us per decision | cases |", "| --- | ---: | ---: |"]
    for c in ctrls:
        cs = [r for r in rows if r["controller"] == c]
        L.append(f"| {NAMES[c]} | {sum(r['us_per_decision'] for r in cs) / len(cs):.0f} | {len(cs)} |")
    L.append("")
    return "\n".join(L).encode()


def to_png(rows, title):
    """Success rate (top) and mean steps (bottom) per case; one column per group."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = [g for g in ("fig5", "robustness") if any(r["group"] == g for r in rows)]
    fig, axes = plt.subplots(2, len(groups), figsize=(7 + 9 * (len(groups) - 1), 7.5), squeeze=False,
                             gridspec_kw={"width_ratios": [1 if g == "fig5" else 3 for g in groups]})
    colors = {"jacobian": "C0", "predictive": "C1", "mpc": "C2", "bsac": "C3"}
    for col, g in enumerate(groups):
        grows = [r for r in rows if r["group"] == g]
        cases = list(dict.fromkeys(r["case"] for r in grows))
        ctrls = [c for c in (*CLASSICAL_CONTROLLERS, "bsac") if any(r["controller"] == c for r in grows)]
        w = 0.8 / (len(ctrls) + (g == "fig5"))
        for row_i, (metric, ref_i, ylabel) in enumerate((("success_rate", "bsac_ref_success", "success rate"),
                                                         ("steps_mean", "bsac_ref_steps", "mean steps (failure = 250)"))):
            ax = axes[row_i, col]
            for k, c in enumerate(ctrls):
                by = {r["case"]: r for r in grows if r["controller"] == c}
                xs = [i + (k - (len(ctrls) - 1) / 2) * w for i, case in enumerate(cases) if case in by]
                ys = [float(by[case][metric]) for case in cases if case in by]
                ax.bar(xs, ys, width=w, label=NAMES[c], color=colors[c])
            first = [next(r for r in grows if r["case"] == case) for case in cases]
            refs = [(i, r[ref_i]) for i, r in enumerate(first) if r.get(ref_i) not in (None, "")]
            if refs:
                lab = f"BSAC, committed (seed {HELD_OUT_SEED})" if g == "fig5" else "BSAC, results/robustness (seed 0)"
                ax.plot([i for i, _ in refs], [float(v) for _, v in refs], "k_", markersize=14, mew=2, label=lab)
            ax.set_xticks(range(len(cases)), cases if row_i == 1 else [""] * len(cases),
                          rotation=0 if g == "fig5" else 60, ha="center" if g == "fig5" else "right", fontsize=7)
            if metric == "success_rate":
                ax.set_ylim(0, 1.05)
                ax.set_title("Fig. 5 scenarios" if g == "fig5" else "robustness cases (Tables III-X), constant delay 6",
                             fontsize=9)
                ax.legend(fontsize=6, loc="lower left")
            ax.set_ylabel(ylabel, fontsize=8)
            ax.grid(axis="y", alpha=0.3)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return figure_png(fig)


def read_rows(path):
    """classical.csv back as rows (numbers as floats), for ``plot``."""
    rows = []
    for r in csv.DictReader(open(path)):
        for k in ("success_rate", "steps_mean", "bsac_ref_success", "bsac_ref_steps"):
            r[k] = None if r[k] == "" else float(r[k])
        rows.append(r)
    return rows


def case_order() -> dict:
    """Robustness case label -> its position in Tables III-X (the nominal case first)."""
    delay = DelayConfig(delay=6)
    scen = robustness_scenarios(delay, [delay.obs_delay])
    order = {"nominal (60 kg, no noise)": -1}
    for sname in ROBUSTNESS_TABLES:
        for case in scen[sname].cases:
            order.setdefault(f"{scen[sname].table}: {case.label}", len(order))
    return order


def merge(args):
    """Adds the rows of another result folder (``--from``) that ``--out`` lacks (with
    ``--replace``, its rows also replace those of ``--out`` for the same group, case and
    controller), in table order, and rewrites classical.csv, classical.md and classical.png."""
    out, src = Path(args.out), Path(getattr(args, "from"))
    key = lambda r: (r["group"], r["case"], r["controller"])  # noqa: E731
    rows = {key(r): r for r in read_rows(out / "classical.csv")}
    taken = [r for r in read_rows(src / "classical.csv") if args.replace or key(r) not in rows]
    rows.update({key(r): r for r in taken})
    rows = list(rows.values())
    order, ctrl = case_order(), {c: i for i, c in enumerate((*CLASSICAL_CONTROLLERS, "bsac"))}
    order.update({s: i for i, s in enumerate(fig5_scenarios())})
    rows = sorted(rows, key=lambda r: (r["group"] != "fig5", order.get(r["case"], 1e9), ctrl[r["controller"]]))
    for r in rows:
        for k in ("success_rate_stderr", "steps_std", "return_mean", "us_per_decision", "wall_s"):
            r[k] = float(r[k])
    tuning = json.loads((out / "tuning.json").read_text())
    # the merge's own command without the two commands it quotes (they lead the line)
    merged_by = shlex.join(["python", "recipes/evaluate_classical.py", "merge", *(["--replace"] if args.replace else []),
                            "--from", str(src), "--out", str(out)])
    header = {"command": f"{args.command_of_out} ; then {args.command_of_from} ; merged by {merged_by}",
              "tune_command": tuning["command"], "gains": tuning["gains"], "commit": git_commit(),
              "date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
              "wall_min": sum(r["wall_s"] for r in rows) / 60, "episodes": int(rows[0]["episodes"]), "seed": int(rows[0]["seed"])}
    write_csv(out / "classical.csv", rows, CSV_COLUMNS)
    atomic_write_bytes(out / "classical.md", to_markdown(rows, header))
    atomic_write_bytes(out / "classical.png", to_png(rows, f"{header['episodes']} episodes per case, seed {header['seed']}; "
                                                           "gains from tuning.json"))
    print(f"merged {len(taken)} rows from {src} into {out} ({len(rows)} rows)")


def committed_bsac():
    """BSAC's committed numbers: Fig. 5 cells of results/grid (eval.json, seed 31337) and
    results/robustness/robustness.csv (seed 0)."""
    fig5, rob = {}, {}
    root = Path("results/grid")
    for scen in fig5_scenarios():
        f = root / scen / "bsac-s0" / EVAL_FILE
        if f.exists():
            e = json.loads(f.read_text())
            fig5[scen] = (e["success_rate"], e["steps_mean"], e.get("seed"))
    f = Path("results/robustness/robustness.csv")
    if f.exists():
        for r in csv.DictReader(open(f)):
            rob[(r["scenario"], r["parameter"])] = (float(r["success_rate"]), float(r["steps_mean"]))
    return fig5, rob


def run_evaluate(args, command):
    tuning = json.loads(Path(args.gains).read_text())
    gains = tuning["gains"]
    wanted = [c.strip() for c in args.controllers.split(",") if c.strip()]
    for c in wanted:
        if c not in CLASSICAL_CONTROLLERS:
            raise SystemExit(f"--controllers: {c!r}; allowed values: {list(CLASSICAL_CONTROLLERS)}")
    groups = [g.strip() for g in args.groups.split(",")]
    for g in groups:
        if g not in ("fig5", "robustness"):
            raise SystemExit(f"--groups: {g!r}; allowed values: fig5, robustness")
    bsac_fig5, bsac_rob = committed_bsac()
    bsac_actor = load_policy(args.bsac)[0] if args.bsac else None
    out = Path(args.out)
    rows = []
    header = {"command": command, "tune_command": tuning["command"], "gains": gains, "commit": git_commit(),
              "episodes": args.episodes, "seed": args.seed}
    t_start = time.time()

    def run(group, case, ctrl_name, policy, delay, kwargs, ref):
        timed = Timed(policy)
        t0 = time.time()
        res = evaluate(timed, delay, "bsac", episodes=args.episodes, seed=args.seed, **kwargs)
        row = {"group": group, "case": case, "controller": ctrl_name, "episodes": res["episodes"], "seed": args.seed,
               "success_rate": round(res["success_rate"], 4), "success_rate_stderr": round(res["success_rate_stderr"], 4),
               "steps_mean": round(res["steps_mean"], 2), "steps_std": round(res["steps_std"], 2),
               "return_mean": round(res["return_mean"], 2), "us_per_decision": round(timed.us_per_decision(), 1),
               "wall_s": round(time.time() - t0, 1),
               "bsac_ref_success": None if ref is None else ref[0], "bsac_ref_steps": None if ref is None else ref[1]}
        rows.append(row)
        print(f"{group:10s} {case:22s} {ctrl_name:10s} success {row['success_rate']:.2f} steps {row['steps_mean']:6.1f} "
              f"{row['us_per_decision']:8.0f} us/decision  {row['wall_s']:.0f} s", flush=True)
        header["date"] = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
        header["wall_min"] = (time.time() - t_start) / 60
        write_csv(out / "classical.csv", rows, CSV_COLUMNS)
        atomic_write_bytes(out / "classical.md", to_markdown(rows, header))

    if "fig5" in groups:
        for label, delay in fig5_scenarios().items():
            ref = bsac_fig5.get(label)
            for c in wanted:
                run("fig5", label, c, classical_controller(c, delay, gains[c]), delay, {}, ref and ref[:2])
    if "robustness" in groups:
        delay = DelayConfig(delay=6)
        scen = robustness_scenarios(delay, [delay.obs_delay])
        subset = {"all": None, "reduced": REDUCED_CASES}.get(args.cases)
        if subset is None and args.cases != "all":
            subset = {s.strip() for s in args.cases.split(";")}
        done_nominal = False
        for sname in ROBUSTNESS_TABLES:
            s = scen[sname]
            for case in s.cases:
                label = f"{s.table}: {case.label}"
                if case.nominal:
                    if done_nominal:
                        continue
                    label = "nominal (60 kg, no noise)"
                    done_nominal = True
                elif subset is not None and label not in subset:
                    continue
                ref = bsac_rob.get((sname, case.label))
                ctrls = [c for c in wanted if c != "mpc" or case.nominal]
                for c in ctrls:
                    run("robustness", label, c, classical_controller(c, delay, gains[c]), delay, case.build(delay), ref)
                if bsac_actor is not None:
                    run("robustness", label, "bsac", bsac_actor, delay, case.build(delay), ref)
    atomic_write_bytes(out / "classical.png", to_png(rows, f"{args.episodes} episodes per case, seed {args.seed}; "
                                                           f"gains from {Path(args.gains).name}"))
    print(f"done in {(time.time() - t_start) / 60:.1f} min -> {out}/classical.csv, classical.md, classical.png")
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="stage", required=True)
    t = sub.add_parser("tune", help="choose the gains on training seeds")
    t.add_argument("--seeds", default="0,1,2,3,4", help='training seeds the gains are chosen on, comma-separated')
    t.add_argument("--episodes-per-seed", type=int, default=4, help='episodes per seed and gain set')
    t.add_argument("--grid", default=DEFAULT_GRID, help=f"gain grid (default {DEFAULT_GRID!r})")
    t.add_argument("--controllers", default="jacobian,predictive", help='controllers to tune, comma-separated')
    t.add_argument("--out", default="runs/classical", help="the result folder (default runs/classical; name results/classical for the committed one)")
    e = sub.add_parser("evaluate", help="held-out evaluation")
    e.add_argument("--seed", type=int, default=HELD_OUT_SEED, help=f"the episodes' seed (held out: {HELD_OUT_SEED})")
    e.add_argument("--episodes", type=int, default=100, help='episodes per case and controller')
    e.add_argument("--gains", default="results/classical/tuning.json", help="tuning.json written by the tune stage")
    e.add_argument("--controllers", default="jacobian,predictive,mpc", help='controllers to evaluate, comma-separated (jacobian, predictive, mpc)')
    e.add_argument("--groups", default="fig5,robustness", help='case groups, comma-separated: fig5 (the delay scenarios), robustness (Tables III-X)')
    e.add_argument("--cases", default="all", help="robustness cases: all, reduced (REDUCED_CASES) or ';'-separated labels such as "
                        "'IV: joint 1, T1=15' (default all)")
    e.add_argument("--bsac", default="results/bsac_d6_policy.pt",
                   help="a BSAC policy evaluated beside the controllers on the robustness cases ('' for none)")
    e.add_argument("--out", default="runs/classical", help="the result folder (default runs/classical; name results/classical for the committed one)")
    pl = sub.add_parser("plot", help="redraw classical.png from classical.csv")
    pl.add_argument("--out", default="runs/classical", help="the result folder (default runs/classical; name results/classical for the committed one)")
    pl.add_argument("--title", default=f"100 episodes per case, seed {HELD_OUT_SEED}; gains from tuning.json", help="the figure's title")
    mg = sub.add_parser("merge", help="add the rows another evaluate run wrote (--from) to --out, in table order")
    mg.add_argument("--from", required=True, help="the other run's output folder")
    mg.add_argument("--out", default="runs/classical", help="the result folder (default runs/classical; name results/classical for the committed one)")
    mg.add_argument("--command-of-out", required=True, help="the evaluate command that made --out (for the header)")
    mg.add_argument("--command-of-from", required=True, help="the evaluate command that made --from")
    mg.add_argument("--replace", action="store_true",
                    help="rows of --from replace the rows of --out for the same group, case and controller")
    args = p.parse_args(argv)
    if args.stage == "evaluate":
        refuse_quick_into_tracked(args.episodes, args.out)
    torch.set_num_threads(1)
    command = shlex.join(["python", "recipes/evaluate_classical.py", *(sys.argv[1:] if argv is None else argv)])
    if args.stage == "plot":
        out = Path(args.out)
        atomic_write_bytes(out / "classical.png", to_png(read_rows(out / "classical.csv"), args.title))
        return
    if args.stage == "merge":
        merge(args)
        return
    if args.stage == "tune":
        if args.episodes_per_seed < 1:
            raise SystemExit(f"--episodes-per-seed={args.episodes_per_seed} must be >= 1")
        tune(args, command)
    else:
        if args.episodes < 1:
            raise SystemExit(f"--episodes={args.episodes} must be >= 1")
        if args.seed in range(5) and args.gains:
            print(f"note: --seed {args.seed} is one of the usual tuning seeds 0-4", file=sys.stderr)
        run_evaluate(args, command)


if __name__ == "__main__":
    main()
