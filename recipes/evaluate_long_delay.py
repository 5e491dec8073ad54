"""Long teleoperation links (0.64-2.56 s) and a wrong robot model: every learned
policy of the long-delay grid and the classical controllers, on the same held-out
initial states, nominal and under the faults that break a nominal-model predictor.

    # a quick look at some of them, into runs/long_delay_eval (the default --out, not tracked)
    python recipes/evaluate_long_delay.py evaluate --scenarios c-32 --cases nominal,joint2_T15 --contenders predictive,bsac --episodes 5
    python recipes/evaluate_long_delay.py report                # its table and figures, in runs/long_delay_eval
    # every contender x scenario x case, 100 episodes: the committed results (resumes: rows already
    # in the folder's evaluation*.csv are kept; a folder holding rows of another episode count or
    # evaluation seed is refused, so that report never averages them as seeds)
    python recipes/evaluate_long_delay.py evaluate --out results/long_delay --csv evaluation_learned.csv
    # the table (long_delay.md) and the figure of every contender (variants.png) from every evaluation*.csv,
    # and the learning curves of the grid's cells (long_delay_curves.png; steps to 0.9 / 0.95 in long_delay.md)
    python recipes/evaluate_long_delay.py report --out results/long_delay

Every row records its provenance: ``episodes``, ``seed``, the ``command`` that evaluated it and
the ``commit`` it ran at.

Scenarios (``recipes/grid/long_delay.yaml``): ``c-16``, ``c-32``, ``c-64`` (d_o = d_a = d/2)
and ``r-32`` (d_a = 16, d_o = 16 + U{0..16}), at T_m = 0.04 s per control step; and ``none``,
no delay, where the grid's delay-free SAC (``none/sac-s<seed>``, the ceiling) is evaluated,
beside the Jacobian law on the current state (there the predictor and the oracle are the same
law on the same state, so they get no rows of their own).

Contenders:

- ``jacobian``: the generalized-Jacobian law on the held (late) observation;
- ``predictive``: the same law on the state a copy of the *nominal* robot (60 kg,
  intact joints, full-strength motors, no friction) predicts under the commands in
  flight;
- ``oracle``: the predictor with the *true* model of the case (the 30 kg base, the
  weak actuators, the friction), where the case is a model parameter; joint failures
  and packet loss are not model parameters, so it has no row there;
- every learned policy found under ``--policies`` (``<scenario>/<algorithm>-s<seed>/``
  with ``eval.json``, so finished cells only), all seeds, no picking;
- ``sac``: the delay-free SAC cells (``none/sac-s<seed>``), on every link too, deployed as
  trained (reading the latest observation that has arrived, as ``recipes/evaluate.py`` deploys
  it): how far a policy that ignores the link falls from its own ceiling.

Gains: ``results/classical/tuning.json`` (tuned on training seeds 0-4 over the Fig. 5
scenarios; no retuning for long links). Cases (``CASES``): the nominal robot; a 30 kg
base (the model says 60); joint 2 failing T1 = 10 and 15 of every 20 steps; every joint
failing 10 of 20; downlink packet loss 0.5; actuators at 60 % of the commanded torque;
joint friction (dry 0.1 N m, a fifth of the motors' range, and viscous 0.5 N m s/rad).
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import fcntl
import io
import json
import os
import shlex
import sys
import textwrap
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable, Optional

import torch

from torchrl_teleop.files import refuse_quick_into_tracked
from torchrl_teleop.algorithms import deployed_as, display_label
from torchrl_teleop.env_factory import DelayConfig
from torchrl_teleop.envs import ActuatorGain, BaseMass, JointFriction
from torchrl_teleop.evaluation import Timed, evaluate, mean_over_seeds
from torchrl_teleop.files import atomic_write_bytes, figure_png, git_commit, repo_relative
from torchrl_teleop.modules.controllers import PredictiveController, RobotModel, classical_controller
from torchrl_teleop.policies import load_policy
from torchrl_teleop.scenarios import HELD_OUT_SEED, scenario
from torchrl_teleop.trainers.run_folder import EVAL_FILE, METRICS_FILE, POLICY_FILE, cell_name, read_run
from torchrl_teleop.transforms import PacketLoss, PeriodicJointFailure

#: ``none`` (no delay: the delay-free SAC ceiling) and the long links, shortest first.
SCENARIOS = {"none": DelayConfig(0), **{name: scenario(name) for name in ("c-16", "c-32", "r-32", "c-64")}}
CLASSICAL = ("jacobian", "predictive", "oracle")
#: The order of the contenders in tables and figures: the controllers, the main grid's algorithms,
#: then the variants, each beside its algorithm (a contender not named here comes last).
CONTENDER_ORDER = [*CLASSICAL, "bsac", "sacas", "adsac", "vdpo", "sac", "bsac-dr", "bsac-drf", "pbsac", "pbsac-dr",
                   "rbsac", "rbsac-ent", "rbsac-ent-t", "rbsac-dr", "rbsac-ent-dr", "vdpo-n3"]
#: The grid's folder and algorithm name of delay-free SAC (``torchrl_teleop.trainers.config.scenario_name``).
CEILING = ("none", "sac")


@dataclass
class Case:
    label: str
    faults: Callable[[], dict]  # -> evaluate() keyword arguments (fresh transforms)
    true_model: Optional[Callable[[], RobotModel]] = None  # the oracle's model; None: no oracle row


def _with(fault) -> RobotModel:
    model = RobotModel()
    fault.apply_to(model.model)
    return model


#: name -> case; every contender meets the same faults on the same initial states.
CASES = {
    "nominal": Case("nominal (60 kg, intact)", lambda: {}),
    "base30": Case("base 30 kg (model: 60)", lambda: {"transforms_before": [BaseMass(30.0)]},
                   lambda: RobotModel(base_mass=30.0)),
    "joint2_T10": Case("joint 2 off 10 of 20 steps", lambda: {"transforms_before": [PeriodicJointFailure(10, period=20, joints=[1])]}),
    "joint2_T15": Case("joint 2 off 15 of 20 steps", lambda: {"transforms_before": [PeriodicJointFailure(15, period=20, joints=[1])]}),
    "all_T10": Case("all joints off 10 of 20 steps", lambda: {"transforms_before": [PeriodicJointFailure(10, period=20)]}),
    "loss0.5": Case("downlink packet loss 0.5", lambda: {"transforms_after": [PacketLoss(0.5)]}),
    "weak0.6": Case("actuators at 60 % torque", lambda: {"transforms_before": [ActuatorGain(0.6)]},
                    lambda: _with(ActuatorGain(0.6))),
    "friction": Case("joint friction (0.1 N m dry, 0.5 N m s viscous)",
                     lambda: {"transforms_before": [JointFriction(frictionloss=0.1, damping=0.5)]},
                     lambda: _with(JointFriction(frictionloss=0.1, damping=0.5))),
}
#: The columns of an ``evaluation*.csv``: each row carries its provenance (``episodes``, ``seed``, the
#: ``command`` that evaluated it and the ``commit`` it ran at).
COLUMNS = ["scenario", "case", "contender", "policy_seed", "success_rate", "success_rate_stderr", "steps_mean",
           "steps_std", "return_mean", "us_per_decision", "episodes", "seed", "wall_s", "source", "command", "commit"]
#: The columns of the files written before the rows carried their command and commit (read: the
#: file's ``.json`` names the command and commit of its last writer).
LEGACY_COLUMNS = COLUMNS[:-2]


def finished_cells(root: Path, scenario: str) -> list[tuple[str, int, Path]]:
    """(algorithm, seed, cell folder) of every finished cell (``eval.json`` present) of
    ``scenario`` under ``root``."""
    out = []
    for cell in sorted((root / scenario).glob("*-s*")):
        name = cell_name(cell)
        if name and (cell / EVAL_FILE).is_file():
            out.append((*name, cell))
    return out


def learned_policies(root: Path, scenario: str) -> list[tuple[str, int, Path]]:
    """(algorithm, seed, policy file) of every finished cell of ``scenario`` under ``root``,
    then, on a link, the delay-free SAC cells of ``none/`` (deployed on that link)."""
    cells = finished_cells(root, scenario)
    if scenario != CEILING[0]:
        cells += [c for c in finished_cells(root, CEILING[0]) if c[0] == CEILING[1]]
    return [(alg, seed, cell / POLICY_FILE) for alg, seed, cell in cells if (cell / POLICY_FILE).is_file()]


def _typed(r: dict) -> dict:
    for k in ("success_rate", "success_rate_stderr", "steps_mean", "steps_std", "return_mean", "us_per_decision",
              "wall_s"):
        r[k] = float(r[k])
    for k in ("episodes", "seed"):
        r[k] = int(r[k])
    r["policy_seed"] = "" if r["policy_seed"] == "" else int(r["policy_seed"])
    r["command"], r["commit"] = r.get("command") or "", r.get("commit") or ""
    if not all(isinstance(r[k], str) and r[k] for k in ("scenario", "case", "contender")):
        raise ValueError("empty scenario, case or contender")
    return r


def read_rows(path: Path) -> list[dict]:
    """The rows of an ``evaluation*.csv`` (none if there is no such file). A last row cut
    short (a write that stopped mid-line) is left out, with a warning, so that it is
    evaluated again; any other damage (not UTF-8 text, other columns, a bad row before the
    last) is a ValueError naming the file and the line."""
    if not path.is_file():
        return []
    data = path.read_bytes()
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ValueError(f"{path} is not an evaluation CSV: not UTF-8 text (byte {e.start}); move it away or "
                         "delete it to evaluate its rows again") from None
    reader = csv.DictReader(io.StringIO(text, newline=""), restkey="_extra")
    try:
        raw = list(reader)
    except csv.Error as e:
        raise ValueError(f"{path} is not an evaluation CSV ({e}); move it away or delete it") from None
    legacy = reader.fieldnames == LEGACY_COLUMNS
    if text.strip() and reader.fieldnames != COLUMNS and not legacy:
        raise ValueError(f"{path} is not an evaluation CSV: its header is {reader.fieldnames}, expected {COLUMNS}; "
                         "move it away or delete it to evaluate its rows again")
    if raw and not text.endswith("\n"):  # every row is written whole, with its line end: this one was cut
        print(f"warning: {path}: the last row (line {len(raw) + 1}) is cut short (no line end); it is left out and "
              "will be evaluated again", file=sys.stderr)
        raw = raw[:-1]
    rows = []
    for i, r in enumerate(raw):
        try:
            if "_extra" in r or any(v is None for v in r.values()):
                raise ValueError(f"{len(r.get('_extra', []))} extra field(s)" if "_extra" in r else "missing fields")
            if legacy:
                r.update(_legacy_provenance(path))
            rows.append(_typed(r))
        except (TypeError, ValueError, KeyError) as e:
            raise ValueError(f"{path}: line {i + 2} is not an evaluation row ({e}); fix or remove it") from None
    return rows


def _legacy_provenance(path: Path) -> dict:
    """A row of a file without the ``command`` / ``commit`` columns: its file's ``.json``."""
    meta = path.with_suffix(".json")
    m = json.loads(meta.read_text()) if meta.is_file() else {}
    return {"command": m.get("command", ""), "commit": m.get("commit", "")}


@contextlib.contextmanager
def folder_lock(out: Path):
    """An exclusive lock on ``out`` (``out/.evaluation.lock``) for as long as the block runs:
    two ``evaluate`` processes on one ``--out`` read and rewrite its files one at a time."""
    out.mkdir(parents=True, exist_ok=True)
    try:
        # O_NOFOLLOW: a lock that is a link is refused, never followed outside the folder.
        fd = os.open(out / ".evaluation.lock", os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o666)
    except OSError as e:
        raise ValueError(f"{out / '.evaluation.lock'} cannot be opened as the folder's lock ({e.strerror}); it must "
                         "be a plain file") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock


def add_row(path: Path, row: dict) -> list[dict]:
    """Adds ``row`` to ``path`` under the folder's lock, merged with what the file holds
    now (another process may have written to it since): no row is ever lost; the file's rows."""
    with folder_lock(path.parent):
        rows = read_rows(path)
        rows = [r for r in rows if _key(r) != _key(row)] + [row]
        write_rows(path, rows)
    return rows


def all_rows(out: Path) -> list[dict]:
    """The rows of every ``evaluation*.csv`` in ``out`` (separate processes write separate
    files, e.g. the classical controllers and the learned cells side by side), first file first
    for a row evaluated twice."""
    rows, seen = [], set()
    for path in sorted(out.glob("evaluation*.csv")):
        for r in read_rows(path):
            if _key(r) not in seen:
                seen.add(_key(r))
                rows.append(r)
    return rows


def write_rows(path: Path, rows: list[dict]) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=COLUMNS, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    atomic_write_bytes(path, buf.getvalue().encode())


def _key(r) -> tuple:
    return (r["scenario"], r["case"], r["contender"], str(r["policy_seed"]), int(r["episodes"]), int(r["seed"]))


def _choices(text: str, allowed, name: str) -> list[str]:
    wanted = [s.strip() for s in text.split(",") if s.strip()]
    bad = [s for s in wanted if s not in allowed]
    if bad or not wanted:
        raise SystemExit(f"--{name}: {bad or text!r} not supported; allowed values: {', '.join(allowed)}")
    return wanted


def run_evaluate(args, command: str) -> list[dict]:
    out = Path(args.out)
    scenarios = _choices(args.scenarios, SCENARIOS, "scenarios")
    cases = _choices(args.cases, CASES, "cases")
    contenders = [c.strip() for c in args.contenders.split(",") if c.strip()]
    gains = json.loads(Path(args.gains).read_text())["gains"]
    csv_path = out / args.csv
    refuse_quick_into_tracked(args.episodes, out)
    if out.is_dir():
        held = {(r["episodes"], r["seed"]) for r in all_rows(out)}
        if held - {(args.episodes, args.seed)}:
            # report averages a cell's rows as policy seeds: rows of another protocol in one folder would be mixed
            raise SystemExit(f"{out} holds rows of " + ", ".join(f"{e} episodes, seed {s}" for e, s in sorted(held))
                             + f"; this evaluation is {args.episodes} episodes, seed {args.seed}, and would be averaged "
                             "with them: give it a folder of its own (--out runs/long_delay_eval, the default)")
    with folder_lock(out):
        rows = read_rows(csv_path)
        done = {_key(r) for r in all_rows(out)}  # whatever any evaluation*.csv of the folder already holds
    meta = {"command": command, "commit": git_commit(), "gains": args.gains}
    t_start = time.time()
    for scen in scenarios:
        delay = SCENARIOS[scen]
        learned = [p for p in learned_policies(Path(args.policies), scen)
                   if "learned" in contenders or p[0] in contenders]
        for case_name in cases:
            case = CASES[case_name]
            jobs = []
            for c in CLASSICAL:
                if c not in contenders or (c == "oracle" and case.true_model is None):
                    continue
                if scen == CEILING[0] and c != "jacobian":
                    continue  # no delay: the predictor's (and the oracle's) state is the observed one
                jobs.append((c, "", "classical"))
            jobs += [(alg, seed, str(path)) for alg, seed, path in learned]
            for name, pseed, source in jobs:
                row = {"scenario": scen, "case": case_name, "contender": name, "policy_seed": pseed,
                       "episodes": args.episodes, "seed": args.seed}
                if _key(row) in done:
                    continue
                with folder_lock(out):  # another process on this folder may have evaluated it meanwhile
                    done |= {_key(r) for r in all_rows(out)}
                if _key(row) in done:
                    continue
                if source == "classical":
                    if name == "oracle":
                        policy = PredictiveController(delay, model=case.true_model(),
                                                      law=classical_controller("predictive", delay, gains["predictive"]).law)
                    else:
                        policy = classical_controller(name, delay, gains[name])
                    pmeta = None
                else:
                    policy, pmeta = load_policy(source)
                # the controllers read the augmented state (BSAC's env); a learned policy acts in its own
                # algorithm's env (delay-free SAC in Mapping's: the latest observation that arrived)
                run_as = "bsac" if pmeta is None else deployed_as(pmeta["algorithm"])
                timed = Timed(policy)
                t0 = time.time()
                res = evaluate(timed, delay, run_as, episodes=args.episodes, seed=args.seed, meta=pmeta, **case.faults())
                row.update(success_rate=round(res["success_rate"], 4), success_rate_stderr=round(res["success_rate_stderr"], 4),
                           steps_mean=round(res["steps_mean"], 2), steps_std=round(res["steps_std"], 2),
                           return_mean=round(res["return_mean"], 2), us_per_decision=round(timed.us_per_decision(), 1),
                           wall_s=round(time.time() - t0, 1), source=repo_relative(source), command=command,
                           commit=meta["commit"])
                rows = add_row(csv_path, row)
                done.add(_key(row))
                meta["date"] = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
                atomic_write_bytes(csv_path.with_suffix(".json"), json.dumps(meta, indent=2).encode())
                print(f"{scen:5s} {case_name:11s} {name:10s} {str(pseed):2s} success {row['success_rate']:.2f} "
                      f"steps {row['steps_mean']:6.1f}  {row['us_per_decision']:8.0f} us/decision  {row['wall_s']:.0f} s",
                      flush=True)
    print(f"done in {(time.time() - t_start) / 60:.1f} min -> {csv_path}")
    return rows


# ================================================================ report
def _order(rows, key, first):
    seen = list(dict.fromkeys(r[key] for r in rows))
    return [k for k in first if k in seen] + [k for k in seen if k not in first]


def summary(rows: list[dict]) -> dict:
    """(scenario, case, contender) -> {"success": mean, "steps": mean, "per_seed": [...], "min", "max"}: the
    mean over policy seeds (:func:`torchrl_teleop.evaluation.mean_over_seeds`, which refuses rows of
    different episode counts or evaluation seeds in one cell)."""
    return mean_over_seeds(rows)


def to_markdown(rows: list[dict], meta: dict) -> str:
    summ = summary(rows)
    scens = _order(rows, "scenario", list(SCENARIOS))
    cases = _order(rows, "case", list(CASES))
    conts = _order(rows, "contender", CONTENDER_ORDER)
    eps = sorted({r["episodes"] for r in rows})
    seeds = sorted({r["seed"] for r in rows})
    made = {}
    for r in rows:
        made.setdefault((r["command"], r["commit"]), []).append(r)
    L = ["# Long links and a wrong robot model", "",
         f"- {len(rows)} rows, evaluated by {len(made)} commands (every row of `evaluation*.csv` names its `command` "
         f"and `commit`); written {meta.get('date', '')}:",
         *[f"  - {len(rs)} rows: `{c or '(not recorded)'}` at `{k or '?'}`" for (c, k), rs in made.items()],
         f"- {', '.join(map(str, eps))} deterministic episodes per cell, held-out seed {', '.join(map(str, seeds))} "
         "(the same initial states and targets for every contender); gains of the controllers from "
         f"`{meta.get('gains', 'results/classical/tuning.json')}`",
         "- learned contenders: every finished cell of `results/long_delay/<scenario>/<algorithm>-s<seed>/` "
         "(all seeds, no picking); cell: mean success / mean steps over seeds (a failure counts 250 steps), "
         "the per-seed success in brackets", "",
         "Contenders: `jacobian` the law on the late observation; `predictive` the law on the state a nominal "
         "model copy predicts; `oracle` the predictor with the case's true model (where the case is a model "
         "parameter); `sac` delay-free SAC, trained without delay (its ceiling is the `none` column, no delay; "
         "on a link it reads the latest observation that arrived); the rest are policies trained on that link.", ""]
    for case in cases:
        L += [f"## {CASES[case].label if case in CASES else case}", "",
              "| contender | " + " | ".join(scens) + " |", "| --- |" + " ---: |" * len(scens)]
        for c in conts:
            cells = []
            for s in scens:
                v = summ.get((s, case, c))
                if v is None:
                    cells.append("")
                    continue
                per = "" if len(v["per_seed"]) < 2 else " (" + " / ".join(f"{x[1]:.2f}" for x in v["per_seed"]) + ")"
                cells.append(f"{v['success']:.2f} / {v['steps']:.0f}{per}")
            if any(cells):
                L.append(f"| {c} | " + " | ".join(cells) + " |")
        L.append("")
    L += ["## Cost per decision", "", "| contender | us per decision (mean over its rows) |", "| --- | ---: |"]
    for c in conts:
        rs = [r["us_per_decision"] for r in rows if r["contender"] == c]
        L.append(f"| {c} | {sum(rs) / len(rs):.0f} |")
    L.append("")
    return "\n".join(L)


#: The issue's bars: the best learned policy at c-64 on the nominal robot, and its margin over the
#: nominal-model predictor in every mismatch case on the links of at least ``LONG_LINK`` steps.
NOMINAL_BAR, MARGIN_BAR, LONG_LINK = 0.9, 0.1, 32


def _best_learned(summ: dict, scen: str, case: str) -> Optional[tuple[str, dict]]:
    """The learned contender with the highest mean success over its seeds (fewer steps on a tie)."""
    found = [(c, v) for (s, k, c), v in summ.items() if s == scen and k == case and c not in CLASSICAL]
    return min(found, key=lambda cv: (-round(cv[1]["success"], 4), cv[1]["steps"], cv[0]), default=None)


def _bar(pred: dict) -> dict:
    """What a learned policy needs in a mismatch cell against the predictor's ``pred``: ``bar``, in
    words, and ``reachable``. Where the predictor's success lies strictly between 1 - MARGIN_BAR
    and 1.00, no policy can meet the bar: a success of 1.00 beats it by less than the margin, and
    the fewer-steps rule needs the predictor at 1.00 too.

    Example:
        >>> _bar({"success": 1.0, "steps": 67.2}), _bar({"success": 0.72, "steps": 171}), _bar({"success": 0.94, "steps": 98})
        ({'bar': '1.00 in < 67.2 steps', 'reachable': True}, {'bar': '>= 0.82', 'reachable': True}, {'bar': 'out of reach', 'reachable': False})
    """
    s = round(pred["success"], 4)
    if s >= 1.0:
        return {"bar": f"1.00 in < {pred['steps']:.1f} steps", "reachable": True}
    if round(s + MARGIN_BAR, 4) <= 1.0:
        return {"bar": f">= {s + MARGIN_BAR:.2f}", "reachable": True}
    return {"bar": "out of reach", "reachable": False}


def targets(rows: list[dict]) -> list[dict]:
    """The issue's targets from the rows: the c-64 nominal bar, then one entry per mismatch case and
    long link (``LONG_LINK`` steps or more) where both a learned policy and the predictor were
    evaluated. The best learned contender is chosen by its mean success over every seed it has
    (no seed picking); a case is met when it beats the predictor by ``MARGIN_BAR`` or more, or
    when both reach 1.00 and it needs fewer steps. Each mismatch entry also carries :func:`_bar`'s
    ``bar`` and ``reachable``."""
    summ = summary(rows)
    out = []
    best = _best_learned(summ, "c-64", "nominal")
    if best is not None:
        c, v = best
        out.append({"scenario": "c-64", "case": "nominal", "contender": c, "seeds": len(v["per_seed"]),
                    "success": v["success"], "steps": v["steps"], "met": v["success"] >= NOMINAL_BAR})
    long_links = [s for s, d in SCENARIOS.items() if d.delay >= LONG_LINK]  # the round trip d (r-32: 32)
    for case in CASES:
        if case == "nominal":
            continue
        for scen in long_links:
            best, pred = _best_learned(summ, scen, case), summ.get((scen, case, "predictive"))
            if best is None or pred is None:
                continue
            c, v = best
            margin = v["success"] - pred["success"]
            faster = round(v["success"], 4) >= 1.0 and round(pred["success"], 4) >= 1.0 and v["steps"] < pred["steps"]
            out.append({"scenario": scen, "case": case, "contender": c, "seeds": len(v["per_seed"]),
                        "success": v["success"], "steps": v["steps"], "predictive": pred["success"],
                        "predictive_steps": pred["steps"], "margin": margin, **_bar(pred),
                        "met": round(margin, 4) >= MARGIN_BAR or faster})
    return out


def targets_markdown(rows: list[dict]) -> str:
    ts = targets(rows)
    if not ts:
        return ""
    L = ["## The issue's targets, as measured", "",
         f"The best learned contender per cell by its mean success over all its seeds (seeds in brackets). "
         f"At c-64 on the nominal robot the bar is {NOMINAL_BAR:.1f}; in every mismatch case on a link of "
         f"{LONG_LINK} steps or more it is to beat the nominal-model predictor by {MARGIN_BAR:.1f}, or to "
         "match its 1.00 in fewer steps.", ""]
    nominal = [t for t in ts if t["case"] == "nominal"]
    for t in nominal:
        L.append(f"- c-64, nominal: {t['contender']} ({t['seeds']}) {t['success']:.2f} / {t['steps']:.0f} steps: "
                 + ("**met**" if t["met"] else "missed"))
    cases = [t for t in ts if t["case"] != "nominal"]
    if cases:
        met = sum(t["met"] for t in cases)
        closed = sum(not t["reachable"] for t in cases)
        L.append(f"- mismatch cases: **{met} of {len(cases)} met**")
        if closed:
            L.append(f"- {closed} of the {len(cases)} are out of reach for any policy (bar: out of reach): the predictor's "
                     f"success lies between {1 - MARGIN_BAR:.2f} and 1.00 there, so a success of 1.00 beats it by less "
                     f"than {MARGIN_BAR:.1f}, and the fewer-steps rule needs the predictor at 1.00")
        L += ["", "| case | link | best learned (seeds) | success / steps | predictive | bar | margin | met |",
              "| --- | --- | --- | ---: | ---: | --- | ---: | --- |"]
        for t in cases:
            label = CASES[t["case"]].label
            L.append(f"| {label} | {t['scenario']} | {t['contender']} ({t['seeds']}) | {t['success']:.2f} / "
                     f"{t['steps']:.1f} | {t['predictive']:.2f} / {t['predictive_steps']:.1f} | {t['bar']} | {t['margin']:+.2f} | "
                     + ("**yes**" if t["met"] else "no") + " |")
    L.append("")
    return "\n".join(L)


def to_png(rows: list[dict]) -> bytes:
    """Every contender on every link and case, as one heat map per case: a row per contender
    (its registry label and seeds), a column per link, the cell's colour and number its mean
    held-out success over seeds (empty: not evaluated). The decision between them is
    ``results/long_delay/decision.png`` (``recipes/paper/headline.py``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    summ = summary(rows)
    scens = _order(rows, "scenario", list(SCENARIOS))
    cases = _order(rows, "case", list(CASES))
    conts = _order(rows, "contender", CONTENDER_ORDER)
    ncol = min(4, len(cases))
    nrow = -(-len(cases) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(2.2 + 2.1 * ncol, 0.6 + (0.22 * len(conts) + 0.6) * nrow),
                             squeeze=False, sharey=True)
    cmap = matplotlib.colormaps["RdYlGn"].with_extremes(bad="#eeeeee")
    for ax, case in zip(axes.flat, cases):
        grid = np.full((len(conts), len(scens)), np.nan)
        for i, c in enumerate(conts):
            for j, sc in enumerate(scens):
                v = summ.get((sc, case, c))
                if v is not None:
                    grid[i, j] = v["success"]
                    ax.text(j, i, f"{v['success']:.2f}", ha="center", va="center", fontsize=6,
                            color="black" if 0.25 < v["success"] < 0.9 else "white")
        ax.imshow(np.ma.masked_invalid(grid), cmap=cmap, vmin=0, vmax=1, aspect="auto")
        ax.set_title(textwrap.fill(CASES[case].label if case in CASES else case, 34), fontsize=7)
        ax.set_xticks(range(len(scens)), scens, fontsize=6)
        ax.tick_params(length=0)
    seeds = {c: max((len(v["per_seed"]) for (s, k, cc), v in summ.items() if cc == c), default=0) for c in conts}
    labels = [display_label(c, long=True) + ("" if c in CLASSICAL else f" ({seeds[c]})") for c in conts]
    for ax in axes[:, 0]:
        ax.set_yticks(range(len(conts)), labels, fontsize=6)
    for ax in axes.flat[len(cases):]:
        ax.axis("off")
    fig.suptitle("Long links (T_m = 0.04 s): mean held-out success over seeds (in brackets: the most seeds of any cell) of every "
                 "contender; grey: not evaluated", fontsize=8)
    fig.tight_layout()
    return figure_png(fig, bbox_inches="tight")


# ---------------------------------------------------------------- learning curves
def learning_curves(root: Path) -> dict[tuple[str, str], list[tuple[int, list[tuple[int, float]]]]]:
    """(scenario, algorithm) -> [(seed, [(env steps, periodic eval success), ...]), ...] from the
    ``metrics.csv`` of every finished cell (``eval.json`` present) under ``root``."""
    out: dict = {}
    for scen in SCENARIOS:
        for alg, seed, cell in finished_cells(root, scen):
            if not (cell / METRICS_FILE).is_file():
                continue
            run = read_run(cell)
            curve = [(f, s) for f, s in zip(run["frames"], run.get("eval_success", [])) if s == s]  # NaN: no eval
            if curve:
                out.setdefault((scen, alg), []).append((seed, curve))
    return out


def _curve_algorithms(curves: dict) -> list[str]:
    """The algorithms of ``curves``, the grid's own first, in a fixed order (one colour each)."""
    return _order([{"a": a} for _, a in curves], "a", ["bsac", "sacas", "adsac", "vdpo", "sac"])


def steps_to(curve: list[tuple[int, float]], threshold: float) -> Optional[int]:
    """The env steps of the first periodic evaluation at or above ``threshold`` (None: never)."""
    return next((f for f, s in curve if s >= threshold), None)


AUC_UPTO = 100_000  # the window of the mean-success column: every cell of the grid trains at least this long


def mean_success(curve: list[tuple[int, float]], upto: int = AUC_UPTO) -> Optional[float]:
    """The mean periodic success over the evaluations at or before ``upto`` env steps: the area under
    the learning curve, normalised (1.0: solved from the first evaluation). None when the curve stops
    before ``upto``, so cells of different lengths are compared on the same window. One number
    averages every evaluation of the window (200 episodes at 20 per evaluation every 10k), so it is
    less noisy than the first crossing of a threshold, which one 20-episode evaluation decides."""
    if not curve or curve[-1][0] < upto:
        return None
    window = [s for f, s in curve if f <= upto]
    return sum(window) / len(window)


def curves_missing(rows: list[dict], curves: dict) -> list[tuple[str, str, int]]:
    """(scenario, contender, seed) of every learned policy evaluated in ``rows`` whose cell has
    no learning curve in ``curves`` (its folder or ``metrics.csv`` is not on disk, e.g. a cell
    evaluated on another machine and not committed): the report names them rather than drop them
    from the sample-efficiency table without a word. A delay-free SAC deployed on a link has
    its curve under ``none/``."""
    have = {(scen, alg, seed) for (scen, alg), runs in curves.items() for seed, _ in runs}
    missing = set()
    for r in rows:
        if r["policy_seed"] == "":
            continue
        scen = CEILING[0] if r["contender"] == CEILING[1] else r["scenario"]
        if (scen, r["contender"], r["policy_seed"]) not in have:
            missing.add((scen, r["contender"], r["policy_seed"]))
    return sorted(missing, key=lambda m: (list(SCENARIOS).index(m[0]) if m[0] in SCENARIOS else len(SCENARIOS), m[1], m[2]))


def curves_markdown(curves: dict, upto: int = AUC_UPTO, missing=()) -> str:
    if not curves:
        return ""
    algs = _curve_algorithms(curves)
    L = ["## Sample efficiency (periodic evaluation during training)", "",
         "From each finished cell's `metrics.csv`: the deterministic evaluation every 10k env steps "
         "(20 episodes, the training's evaluation seed, not the held-out one). Cell: env steps (k) of the "
         "first evaluation at or above 0.9 / 0.95, per seed (`-`: never); the mean success of the "
         f"evaluations up to {upto // 1000}k env steps (the normalised area under the curve; higher: "
         "learned sooner), per seed and, in bold, over seeds; then the last evaluation's success.",
         "", f"| scenario | algorithm | seeds | 0.9 at (k) | 0.95 at (k) | mean to {upto // 1000}k | last |",
         "| --- | --- | ---: | --- | --- | --- | --- |"]
    k = lambda v: "-" if v is None else f"{v // 1000}"

    def auc(runs):
        vals = [mean_success(c, upto) for _, c in runs]
        cell = " / ".join("-" if v is None else f"{v:.2f}" for v in vals)
        known = [v for v in vals if v is not None]
        return cell + (f" (**{sum(known) / len(known):.2f}**)" if len(known) > 1 else "")
    for scen in SCENARIOS:
        for alg in algs:
            runs = sorted(curves.get((scen, alg), []))
            if not runs:
                continue
            L.append(f"| {scen} | {alg} | {', '.join(str(s) for s, _ in runs)} | "
                     + " / ".join(k(steps_to(c, 0.9)) for _, c in runs) + " | "
                     + " / ".join(k(steps_to(c, 0.95)) for _, c in runs) + " | "
                     + auc(runs) + " | "
                     + " / ".join(f"{c[-1][1]:.2f}" for _, c in runs) + " |")
    if missing:
        L += ["", "Evaluated above, with no training curve on disk (the cell's folder or `metrics.csv` is missing): "
              + ", ".join(f"{scen} {alg} s{seed}" for scen, alg, seed in missing) + "."]
    L.append("")
    return "\n".join(L)


def curves_png(curves: dict) -> bytes:
    """One panel per scenario: periodic eval success against env steps, one line per algorithm
    (mean over seeds at the steps every seed has, band: min-max)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scens = [s for s in SCENARIOS if any(k[0] == s for k in curves)]
    algs = _curve_algorithms(curves)
    fig, axes = plt.subplots(1, len(scens), figsize=(3.8 * len(scens), 3.2), squeeze=False, sharey=True)
    for ax, scen in zip(axes.flat, scens):
        for i, alg in enumerate(algs):
            runs = curves.get((scen, alg))
            if not runs:
                continue
            by_step = [dict(c) for _, c in runs]
            steps = sorted(set.intersection(*[set(d) for d in by_step]))
            vals = [[d[f] for d in by_step] for f in steps]
            xs = [f / 1000 for f in steps]
            ax.plot(xs, [sum(v) / len(v) for v in vals], color=f"C{i}", label=f"{alg} ({len(runs)})", lw=1.3)
            if len(runs) > 1:
                ax.fill_between(xs, [min(v) for v in vals], [max(v) for v in vals], color=f"C{i}", alpha=0.15)
        ax.set_title(scen, fontsize=9)
        ax.set_xlabel("env steps (k)", fontsize=8)
        ax.set_ylim(-0.03, 1.03)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6, loc="lower right")
    axes[0, 0].set_ylabel("periodic eval success (20 episodes)", fontsize=8)
    fig.suptitle("Long-delay grid: learning curves (mean over seeds, band min-max; seeds in brackets)", fontsize=9)
    fig.tight_layout()
    return figure_png(fig)


def report(args) -> None:
    out = Path(args.out)
    rows = all_rows(out)
    if not rows:
        raise SystemExit(f"{out} holds no evaluation*.csv rows: run the evaluate stage first")
    metas = [json.loads(p.read_text()) for p in sorted(out.glob("evaluation*.json"))]
    meta = {"command": " ; ".join(m["command"] for m in metas), "commit": ", ".join(dict.fromkeys(m["commit"] for m in metas)),
            "date": max((m.get("date", "") for m in metas), default=""), "gains": metas[0]["gains"] if metas else ""}
    curves = learning_curves(Path(args.policies) if args.policies else out)
    try:
        sections = [to_markdown(rows, meta), targets_markdown(rows),
                    curves_markdown(curves, missing=curves_missing(rows, curves))]
    except ValueError as e:  # rows of different evaluations in one cell (mean_over_seeds): nothing is written
        raise SystemExit(f"{out}: {e}") from None
    # each section ends on its last line: one blank line between them, so a table never runs into a heading
    atomic_write_bytes(out / "long_delay.md", "\n".join(s for s in sections if s).encode())
    atomic_write_bytes(out / "variants.png", to_png(rows))
    print(f"wrote {out / 'long_delay.md'} and {out / 'variants.png'} from {len(rows)} rows")
    if curves:
        atomic_write_bytes(out / "long_delay_curves.png", curves_png(curves))
        print(f"wrote {out / 'long_delay_curves.png'} from {sum(len(v) for v in curves.values())} cells")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    sub = p.add_subparsers(dest="stage", required=True)
    e = sub.add_parser("evaluate", help="evaluate the contenders (resumes from evaluation.csv)")
    e.add_argument("--scenarios", default=",".join(SCENARIOS), help=f"comma-separated, of {', '.join(SCENARIOS)}")
    e.add_argument("--cases", default=",".join(CASES), help=f"comma-separated, of {', '.join(CASES)}")
    e.add_argument("--contenders", default="jacobian,predictive,oracle,learned",
                   help="comma-separated: jacobian, predictive, oracle, and 'learned' (every policy found) or "
                        "algorithm names (bsac, sacas, ...)")
    e.add_argument("--episodes", type=int, default=100, help="episodes per cell (default 100)")
    e.add_argument("--seed", type=int, default=HELD_OUT_SEED, help=f"the held-out evaluation seed (default {HELD_OUT_SEED})")
    e.add_argument("--gains", default="results/classical/tuning.json", help="the controllers' tuned gains")
    e.add_argument("--policies", default="results/long_delay", help="the long-delay grid's root (learned policies)")
    e.add_argument("--out", default="runs/long_delay_eval", help="where evaluation.csv goes (default runs/long_delay_eval)")
    e.add_argument("--csv", default="evaluation.csv",
                   help="the file of this process in --out (evaluation*.csv; a second process beside the first "
                        "writes its own, e.g. evaluation_learned.csv; report reads them all)")
    r = sub.add_parser("report", help="long_delay.md, variants.png and long_delay_curves.png from evaluation*.csv")
    r.add_argument("--out", default="runs/long_delay_eval", help="the folder of evaluation.csv")
    r.add_argument("--policies", default=None,
                   help="the long-delay grid's root, for the learning curves (default: --out)")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    if args.stage == "report":
        return report(args)
    if args.episodes < 1:
        raise SystemExit(f"--episodes={args.episodes} must be >= 1")
    if Path(args.csv).name != args.csv or not (args.csv.startswith("evaluation") and args.csv.endswith(".csv")):
        raise SystemExit(f"--csv={args.csv!r} must be a file name evaluation*.csv (it goes into --out)")
    # paths as the checkout names them: the command reruns from any clone
    argv = [repo_relative(a) for a in (sys.argv[1:] if argv is None else argv)]
    command = shlex.join(["python", "recipes/evaluate_long_delay.py", *argv])
    return run_evaluate(args, command)


if __name__ == "__main__":
    main()
