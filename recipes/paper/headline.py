"""The headline numbers, with one owner: ``results/headline.json``, made from the committed
evaluations, and the README's tables (the decision guide and the headline table), the
"In short" tables of the results pages and the long-delay decision figure made from it.

    python recipes/paper/headline.py            # writes results/headline.json, the tables and the figure
    python recipes/paper/headline.py --check    # exit 1 if any of them is not what the committed data give

Sources (every file is named in the JSON with a hash of its bytes): the long-delay evaluation
(``results/long_delay/evaluation*.csv``, 100 held-out episodes per row, seed 31337), the
classical controllers at the paper's delay 6 (``results/classical/classical.csv``) and the
held-out evaluations of the grid's delay-6 cells, the shipped policies' runs
(``results/grid/c-6/<algorithm>-s0/eval.json``, ``results/grid/none/sac-s0/eval.json``).

The decision, per link and what one knows of the robot: among the controllers that need no
more than the nominal model (the delayed Jacobian law and the predictor) and the learned
policies with at least ``MIN_SEEDS`` training seeds on that link, the highest mean held-out
success over seeds (to two decimals), then the fewest steps, then a controller before a
policy (it needs no training). The best learned policy of the cell (any number of seeds)
and the predictor are given beside it.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import re
import sys
from pathlib import Path

from torchrl_teleop.algorithms import display_label
from torchrl_teleop.evaluation import mean_over_seeds
from torchrl_teleop.files import atomic_write_bytes, figure_png, git_commit

ROOT = Path(__file__).resolve().parents[2]
OUT = ROOT / "results" / "headline.json"
FIGURE = ROOT / "results" / "long_delay" / "decision.png"
COMMAND = "python recipes/paper/headline.py"
#: The env's control step (s): a round trip of d steps is d x 0.04 s.
T_M = 0.04
MIN_SEEDS = 2
CONTROLLERS = ("jacobian", "predictive")
#: The links of the decision guide: (scenario, name, round trip in steps as text).
LINKS = [
    ("c-6", "the paper's range, 0.04-0.32 s (here 0.24 s)", "6"),
    ("c-16", "one GEO hop, 0.64 s", "16"),
    ("c-32", "the ISS, 1.28 s", "32"),
    ("r-32", "the ISS with jitter, 1.28-1.92 s", "32-48"),
    ("c-64", "the Moon, 2.56 s", "64"),
]
#: What one knows of the robot, and the evaluated case that stands for it.
KNOWLEDGE = [
    ("nominal", "model right", {"long": "nominal", "c-6": "nominal (60 kg, no noise)"}),
    ("actuators", "actuators may fail", {"long": "joint2_T15", "c-6": "IV: joint 2, T1=15"}),
    ("friction", "unmodelled friction", {"long": "friction", "c-6": None}),
]
#: How the cases are spelled out under the tables.
CASES_TEXT = ("model right: the nominal robot (60 kg base, intact joints, full-strength motors); actuators may fail: "
              "joint 2 off 15 of every 20 steps; unmodelled friction: 0.1 N m dry and 0.5 N m s/rad viscous friction "
              "in every joint")
#: The command that trains a learned contender of the long-delay grid (one seed, into runs/),
#: and the one that runs a controller over the live link.
TRAIN = {
    "bsac": "+grid=long_delay algorithm=bsac", "adsac": "+grid=long_delay algorithm=adsac",
    "vdpo": "+grid=long_delay algorithm=vdpo", "pbsac": "+grid=long_delay algorithm=pbsac",
    "bsac-dr": "+grid=long_delay_dr", "bsac-drf": "+grid=long_delay_drf", "pbsac-dr": "+grid=long_delay_pbsac",
    "rbsac": "+grid=long_delay_rbsac",
}
SHIPPED = {"bsac": "results/grid/c-6/bsac-s0/eval.json", "sacas": "results/grid/c-6/sacas-s0/eval.json",
           "mapping": "results/grid/c-6/mapping-s0/eval.json", "sac": "results/grid/none/sac-s0/eval.json"}
CLASSICAL_CSV = "results/classical/classical.csv"
LONG_DELAY = "results/long_delay"


def command_for(contender: str, scen: str) -> str:
    if contender in CONTROLLERS:
        return f"python recipes/teleop_live.py --policy {contender} --link {scen}"
    if contender not in TRAIN:
        raise KeyError(f"no training command for {contender!r} (recipes/paper/headline.py TRAIN)")
    return f"python recipes/bsac_freefloating.py -m {TRAIN[contender]} delay={scen} seed=0 run.root=runs/long_delay"


def _rows_long_delay(sources: dict) -> list[dict]:
    rows = []
    for p in sorted((ROOT / LONG_DELAY).glob("evaluation*.csv")):
        sources[p.relative_to(ROOT).as_posix()] = p
        for r in csv.DictReader(p.open(newline="")):
            rows.append(r | {"policy_seed": "" if r["policy_seed"] == "" else int(r["policy_seed"])})
    return rows


def _rows_c6(sources: dict) -> list[dict]:
    """The classical controllers and the shipped c-6 BSAC policy at delay 6, as long-delay rows."""
    p = ROOT / CLASSICAL_CSV
    sources[CLASSICAL_CSV] = p
    rows = []
    for r in csv.DictReader(p.open(newline="")):
        if r["group"] == "robustness" and r["controller"] in (*CONTROLLERS, "bsac"):
            rows.append({"scenario": "c-6", "case": r["case"], "contender": r["controller"],
                         "policy_seed": 0 if r["controller"] == "bsac" else "", "success_rate": r["success_rate"],
                         "steps_mean": r["steps_mean"], "episodes": r["episodes"], "seed": r["seed"]})
    return rows


def _entry(contender: str, v: dict) -> dict:
    learned = contender not in CONTROLLERS
    return {"contender": contender, "label": display_label(contender, long=True),
            "seeds": len(v["per_seed"]) if learned else None, "success": round(v["success"], 2),
            "steps": round(v["steps"], 1)}


def _rank(item):
    c, v = item
    return (-round(v["success"], 2), round(v["steps"], 1), c not in CONTROLLERS, c)


def decide(summ: dict, scen: str, case: str) -> dict:
    """The decision of one cell: the recommended contender, the best learned policy, the predictor."""
    here = {c: v for (s, k, c), v in summ.items() if s == scen and k == case and c != "oracle"}
    eligible = {c: v for c, v in here.items() if c in CONTROLLERS or len(v["per_seed"]) >= MIN_SEEDS}
    best = min(eligible.items(), key=_rank)
    learned = {c: v for c, v in here.items() if c not in CONTROLLERS}
    best_learned = min(learned.items(), key=_rank) if learned else None
    return {"recommended": _entry(*best) | {"command": command_for(best[0], scen)},
            "best_learned": _entry(*best_learned) if best_learned else None,
            "predictor": _entry("predictive", here["predictive"]) if "predictive" in here else None}


def build() -> dict:
    sources: dict[str, Path] = {}
    summ = mean_over_seeds(_rows_long_delay(sources)) | mean_over_seeds(_rows_c6(sources))
    decision = []
    for scen, name, steps in LINKS:
        for key, robot, cases in KNOWLEDGE:
            case = cases["c-6" if scen == "c-6" else "long"]
            row = {"link": scen, "name": name, "round_trip_steps": steps,
                   "round_trip_s": [round(int(x) * T_M, 2) for x in steps.split("-")], "robot": key,
                   "robot_text": robot, "case": case}
            if case is None:
                row["measured"] = False
            else:
                row |= {"measured": True, **decide(summ, scen, case)}
            decision.append(row)
    shipped = {}
    for alg, path in SHIPPED.items():
        sources[path] = ROOT / path
        ev = json.loads((ROOT / path).read_text())
        shipped[alg] = {"label": display_label(alg), "success": round(ev["success_rate"], 2),
                        "steps": round(ev["steps_mean"], 1), "episodes": ev["episodes"], "seed": ev["seed"],
                        "env_steps": ev["frames"], "source": path}
    c6 = summ[("c-6", "nominal (60 kg, no noise)", "predictive")]
    shipped["predictive"] = {"label": display_label("predictive", long=True), "success": round(c6["success"], 2),
                             "steps": round(c6["steps"], 1), "episodes": c6["episodes"], "seed": c6["seed"],
                             "env_steps": None, "source": CLASSICAL_CSV}
    return {"command": COMMAND, "commit": git_commit("results"),
            "sources": {k: hashlib.sha256(p.read_bytes()).hexdigest()[:16] for k, p in sorted(sources.items())},
            "rule": ("The decision, per link" + __doc__.split("The decision, per link", 1)[1].split("\n\n")[0].replace("\n", " ")).replace("``MIN_SEEDS``", str(MIN_SEEDS)),
            "cases": CASES_TEXT,
            "min_seeds": MIN_SEEDS, "decision": decision, "delay6": shipped}


# ---------------------------------------------------------------- the tables
def _cell(e) -> str:
    return "-" if e is None else f"{e['success']:.2f} / {e['steps']:.0f}"


def _who(e) -> str:
    return e["label"] + ("" if e["seeds"] is None else f" ({e['seeds']} seed{'s' * (e['seeds'] > 1)})")


def decision_table(h: dict, links=None) -> str:
    L = ["| link: round trip (steps of 40 ms) | the robot | use | success / steps | best learned policy (seeds) "
         "| predictor | the command that runs or trains it |", "| --- | --- | --- | ---: | --- | ---: | --- |"]
    for r in h["decision"]:
        if links and r["link"] not in links:
            continue
        link = f"`{r['link']}` ({r['round_trip_steps']} steps): {r['name']}"
        if not r["measured"]:
            L.append(f"| {link} | {r['robot_text']} | not measured at this delay | | | | |")
            continue
        rec, bl = r["recommended"], r["best_learned"]
        L.append(f"| {link} | {r['robot_text']} | **{_who(rec)}** | {_cell(rec)} | "
                 f"{_who(bl) + ': ' + _cell(bl) if bl else '-'} | {_cell(r['predictor'])} | `{rec['command']}` |")
    return "\n".join(L)


def headline_table(h: dict) -> str:
    d = h["delay6"]
    order = ["bsac", "sacas", "mapping", "sac", "predictive"]
    L = ["| delay 6 (0.24 s), 100 held-out episodes (seed 31337) | " + " | ".join(d[a]["label"] for a in order) + " |",
         "| --- |" + " ---: |" * len(order),
         "| success rate | " + " | ".join(f"{d[a]['success']:.2f}" for a in order) + " |",
         "| mean steps to capture | " + " | ".join(f"{d[a]['steps']:.1f}" for a in order) + " |",
         "| env steps of training | " + " | ".join(f"{d[a]['env_steps']:,}" if d[a]["env_steps"] else "none"
                                                    for a in order) + " |"]
    return "\n".join(L)


#: The generated blocks: (file, block name) -> what renders it from the headline file.
BLOCKS = {
    ("README.md", "decision"): decision_table,
    ("README.md", "delay6"): headline_table,
    ("results/long_delay/README.md", "decision"): lambda h: decision_table(h, links=("c-16", "c-32", "r-32", "c-64")),
    ("results/README.md", "delay6"): headline_table,
}


def _marker(name: str) -> tuple[str, str]:
    return f"<!-- headline:{name} (python recipes/paper/headline.py) -->", f"<!-- /headline:{name} -->"


def replace_block(text: str, name: str, body: str) -> str:
    begin, end = _marker(name)
    pattern = re.compile(re.escape(begin) + r"\n.*?" + re.escape(end), re.S)
    if not pattern.search(text):
        raise ValueError(f"no block {begin} ... {end}")
    return pattern.sub(lambda _: f"{begin}\n{body}\n{end}", text)


def block(text: str, name: str) -> str | None:
    begin, end = _marker(name)
    m = re.search(re.escape(begin) + r"\n(.*?)\n" + re.escape(end), text, re.S)
    return m.group(1) if m else None


# ---------------------------------------------------------------- the figure
def decision_png(h: dict) -> bytes:
    """Per case (a panel) and link (a group): the predictor, the best learned policy (named in
    its bar, seeds in brackets) and, where neither is recommended, the recommended controller;
    the recommended bar is outlined and starred. Success on 100 held-out episodes, mean over
    seeds; the steps under each bar."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    colours = {"predictor": "#4c72b0", "learned": "#dd8452", "other": "#55a868"}
    fig, axes = plt.subplots(1, len(KNOWLEDGE), figsize=(5.6 * len(KNOWLEDGE), 4.6), sharey=True)
    width = 0.27
    for ax, (key, robot, _) in zip(axes, KNOWLEDGE):
        rows = [r for r in h["decision"] if r["robot"] == key]
        for i, r in enumerate(rows):
            if not r["measured"]:
                ax.text(i, 0.5, "not\nmeasured", ha="center", va="center", fontsize=8, color="grey")
                continue
            rec = r["recommended"]
            bars = [("predictor", r["predictor"]), ("learned", r["best_learned"])]
            if rec["contender"] not in {e["contender"] for _, e in bars if e}:
                bars.append(("other", rec))
            for j, (kind, e) in enumerate(bars):
                x = i + (j - (len(bars) - 1) / 2) * width
                chosen = e["contender"] == rec["contender"]
                ax.bar(x, e["success"], width * 0.92, color=colours[kind], edgecolor="black" if chosen else "none",
                       linewidth=2.0)
                ax.text(x, -0.02, f"{e['success']:.2f}\n{e['steps']:.0f}", ha="center", va="top", fontsize=6)
                if kind != "predictor":
                    name = e["label"] + ("" if e["seeds"] is None else f" ({e['seeds']})")
                    ax.text(x, 0.03, name, ha="center", va="bottom", rotation=90, fontsize=6.5,
                            color="white" if e["success"] > 0.5 else "black")
                if chosen:
                    ax.plot(x, e["success"] + 0.05, marker="*", ms=9, color="black")
        ax.set_xticks(range(len(rows)), [f"{r['link']}\n{'-'.join(f'{s:g}' for s in r['round_trip_s'])} s"
                                         for r in rows], fontsize=8)
        ax.tick_params(axis="x", pad=22)
        ax.set_title(robot, fontsize=10)
        ax.set_ylim(0, 1.12)
        ax.set_yticks([0, 0.25, 0.5, 0.75, 1.0])
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylabel("held-out success (100 episodes, mean over seeds)\nunder each bar: success, mean steps",
                       fontsize=8)
    fig.legend(handles=[Patch(color=colours["predictor"], label="predictor (nominal model)"),
                             Patch(color=colours["learned"], label="best learned policy (seeds)"),
                             Patch(color=colours["other"], label="recommended, when neither"),
                             Patch(facecolor="white", edgecolor="black", linewidth=2.0, label="recommended (*)")],
               fontsize=8, loc="lower center", ncol=4, bbox_to_anchor=(0.5, -0.06), frameon=False)
    fig.suptitle("Which controller, by link and by what you know of the robot (results/headline.json; "
                 f"recommended: the highest success, then the fewest steps; a policy needs {MIN_SEEDS} seeds)",
                 fontsize=10)
    fig.tight_layout()
    return figure_png(fig, bbox_inches="tight")


# ---------------------------------------------------------------- main
def _comparable(h: dict) -> dict:
    return {k: v for k, v in h.items() if k != "commit"}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("--check", action="store_true", help="write nothing; exit 1 if a file is not what the data give")
    args = p.parse_args(argv)
    h = build()
    stale = []
    committed = json.loads(OUT.read_text()) if OUT.is_file() else None
    if args.check:
        if committed is None or _comparable(committed) != _comparable(h):
            stale.append(OUT.relative_to(ROOT).as_posix())
        h = committed or h
    for (path, name), render in BLOCKS.items():
        text = (ROOT / path).read_text()
        new = replace_block(text, name, render(h))
        if new != text:
            stale.append(f"{path} ({name})")
            if not args.check:
                atomic_write_bytes(ROOT / path, new.encode())
    if args.check:
        if stale:
            print(f"stale: {', '.join(stale)}: run {COMMAND}", file=sys.stderr)
            return 1
        return 0
    if committed is None or _comparable(committed) != _comparable(h):
        atomic_write_bytes(OUT, (json.dumps(h, indent=2) + "\n").encode())
        print(f"wrote {OUT.relative_to(ROOT)}")
    atomic_write_bytes(FIGURE, decision_png(h))
    print(f"wrote {FIGURE.relative_to(ROOT)}" + (f"; updated {', '.join(stale)}" if stale else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
