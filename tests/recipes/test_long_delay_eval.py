"""recipes/evaluate_long_delay.py: the long links, the mismatch cases, the oracle and the
learned cells, resumable, and its table and figure."""

from __future__ import annotations

import json

import pytest
import torch
from _recipes import load_recipe
from torchrl_teleop.scenarios import HELD_OUT_SEED

from torchrl_teleop.envs import FreeFloatingEnv
from torchrl_teleop.env_factory import DelayConfig, make_env
from torchrl_teleop.modules import make_actor
from torchrl_teleop.policies import save_policy
from torchrl_teleop.trainers.config import compose_config, run_dir, scenario_name, validate

ld = load_recipe("evaluate_long_delay")


@pytest.mark.parametrize("name,total,jitter,K", [("c-16", 16, 0, 16), ("c-32", 32, 0, 32), ("c-64", 64, 0, 64),
                                                 ("r-32", 32, 16, 48)])
def test_long_scenarios_in_the_delay_group(name, total, jitter, K):
    cfg = validate(compose_config(["+grid=long_delay", f"delay={name}"]))
    assert (cfg.delay.total, cfg.delay.obs_jitter) == (total, jitter)
    assert scenario_name(cfg) == name
    assert run_dir(cfg).as_posix() == f"results/long_delay/{name}/bsac-s0"
    assert ld.SCENARIOS[name].delay == total and ld.SCENARIOS[name].obs_jitter == jitter
    env = make_env("bsac", ld.SCENARIOS[name], num_envs=1, seed=0)
    # x_t = 37 observed + K x 3 commands + 1 age (230 wide at c-64)
    assert env.observation_spec["augmented"].shape[-1] == 37 + 3 * K + 1


def _cell(root, scenario, alg, seed, delay):
    env = make_env("bsac", delay, num_envs=1, seed=0)
    n_in = env.observation_spec["augmented"].shape[-1]
    actor = make_actor("augmented", n_in, FreeFloatingEnv().action_spec, hidden=(8, 8))
    cell = root / scenario / f"{alg}-s{seed}"
    cell.mkdir(parents=True)
    save_policy(cell / "policy.pt", actor, algorithm=alg, delay=delay, hidden=(8, 8), in_dim=n_in)
    (cell / "eval.json").write_text(json.dumps({"success_rate": 0.0}))
    (root / scenario / "sacas-s1").mkdir()  # an unfinished cell: no eval.json, not evaluated


def test_evaluate_resume_and_report(tmp_path, monkeypatch):
    (tmp_path / "repo" / ".git").mkdir(parents=True)  # a checkout: results name their files relative to it
    root, out = tmp_path / "repo" / "grid", tmp_path / "repo" / "out"
    _cell(root, "c-16", "bsac", 0, ld.SCENARIOS["c-16"])
    args = ["evaluate", "--scenarios", "c-16", "--cases", "nominal,weak0.6,joint2_T15", "--episodes", "2",
            "--policies", str(root), "--out", str(out)]
    rows = ld.main(args)
    assert {r["source"] for r in rows} == {"classical", "grid/c-16/bsac-s0/policy.pt"}
    command = json.loads((out / "evaluation.json").read_text())["command"]
    assert "--policies grid --out out" in command and str(tmp_path) not in command
    got = {(r["case"], r["contender"]) for r in rows}
    # the oracle only where the case is a model parameter; the learned cell everywhere; no unfinished cell
    assert got == {(c, k) for c in ("nominal", "weak0.6", "joint2_T15") for k in ("jacobian", "predictive", "bsac")} \
        | {("weak0.6", "oracle")}
    assert all(r["episodes"] == 2 and r["seed"] == HELD_OUT_SEED for r in rows)
    # the same contender on the same initial states as evaluate(): identical numbers
    policy, meta = ld.load_policy(root / "c-16" / "bsac-s0" / "policy.pt")
    ref = ld.evaluate(policy, ld.SCENARIOS["c-16"], "bsac", episodes=2, seed=HELD_OUT_SEED, meta=meta)
    row = next(r for r in rows if r["case"] == "nominal" and r["contender"] == "bsac")
    assert row["success_rate"] == round(ref["success_rate"], 4) and row["steps_mean"] == round(ref["steps_mean"], 2)
    # rerun: nothing re-evaluated
    calls = []
    monkeypatch.setattr(ld, "evaluate", lambda *a, **k: calls.append(1))
    assert len(ld.main(args)) == len(rows) and not calls
    # a second process writes its own file; a row the first one has is not evaluated again
    monkeypatch.undo()
    more = ld.main(["evaluate", "--scenarios", "c-16", "--cases", "nominal,friction", "--contenders", "jacobian",
                    "--episodes", "2", "--policies", str(root), "--out", str(out), "--csv", "evaluation_b.csv"])
    assert [(r["case"], r["contender"]) for r in more] == [("friction", "jacobian")]
    with pytest.raises(SystemExit, match="--csv"):
        ld.main(["evaluate", "--out", str(out), "--csv", "../x.csv"])
    ld.main(["report", "--out", str(out)])
    md = (out / "long_delay.md").read_text()
    assert "actuators at 60 % torque" in md and "| oracle |" in md and "joint friction" in md
    assert (out / "variants.png").read_bytes()[:4] == b"\x89PNG"
    # every row carries its provenance, and the table names the commands
    assert all(r["command"].startswith("python recipes/evaluate_long_delay.py evaluate") and r["commit"] for r in rows)
    assert "`python recipes/evaluate_long_delay.py evaluate --scenarios c-16" in md
    # another episode count (or evaluation seed) into the same folder is refused before any episode, nothing written
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    with pytest.raises(SystemExit, match=r"holds rows of 2 episodes, seed 31337; this evaluation is 5 episodes"):
        ld.main(["evaluate", "--scenarios", "c-16", "--cases", "nominal", "--contenders", "jacobian", "--episodes", "5",
                 "--policies", str(root), "--out", str(out)])
    with pytest.raises(SystemExit, match=r"this evaluation is 2 episodes, seed 7"):
        ld.main(["evaluate", "--scenarios", "c-16", "--cases", "nominal", "--contenders", "jacobian", "--episodes", "2",
                 "--seed", "7", "--policies", str(root), "--out", str(out)])
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_weak_actuators_break_the_nominal_predictor_not_the_oracle():
    # the case the suite is built around: at a long link the nominal model's forecast is wrong
    delay = ld.SCENARIOS["c-32"]
    case = ld.CASES["weak0.6"]
    nominal = ld.PredictiveController(delay)
    oracle = ld.PredictiveController(delay, model=case.true_model())
    env = make_env("bsac", delay, num_envs=2, seed=4, **case.faults())
    td = env.reset()
    preds = {"nominal": [], "oracle": []}
    beliefs = []  # s_t, the true current state
    for t in range(70):
        beliefs.append(td["belief"].double().clone())
        for name, ctrl in (("nominal", nominal), ("oracle", oracle)):
            ctrl(td.clone())
            preds[name].append(torch.as_tensor(ctrl.last_prediction))
        td = env.step(oracle(td))["next"]
    # the forecast at decision t is s_{t + d_a}, the state the new command starts from;
    # compare joint angles and velocities once telemetry has arrived (t >= d_o)
    d_a = delay.action_delay
    err = {name: torch.stack([(p[t] - beliefs[t + d_a]).abs()[:, :6].mean() for t in range(20, 70 - d_a)]).mean().item()
           for name, p in preds.items()}
    assert err["oracle"] < 1e-3
    assert err["nominal"] > 20 * err["oracle"]


def test_bad_choices():
    with pytest.raises(SystemExit, match="allowed values"):
        ld.main(["evaluate", "--cases", "nominal,bogus"])
    with pytest.raises(SystemExit, match="allowed values"):
        ld.main(["evaluate", "--scenarios", "c-99"])


def _metrics_cell(root, scenario, name, evals, finished=True):
    cell = root / scenario / name
    cell.mkdir(parents=True)
    lines = ["frames,updates,eval_success"] + [f"{f},{f},{s}" for f, s in evals]
    (cell / "metrics.csv").write_text("\n".join(lines) + "\n")
    if finished:
        (cell / "eval.json").write_text(json.dumps({"success_rate": evals[-1][1]}))


def test_learning_curves_steps_to_and_report(tmp_path):
    root = tmp_path / "grid"
    _metrics_cell(root, "c-64", "bsac-s0", [(10000, 0.5), (20000, 0.9), (30000, 0.85), (40000, 0.95)])
    _metrics_cell(root, "c-64", "bsac-s1", [(10000, 0.2), (20000, 0.6), (30000, 1.0), (40000, 1.0)])
    _metrics_cell(root, "c-64", "vdpo-s0", [(10000, 0.1), (20000, 0.3), (30000, 0.4), (40000, 0.5)])
    _metrics_cell(root, "c-32", "adsac-s0", [(10000, 0.95)], finished=False)  # still training: left out
    curves = ld.learning_curves(root)
    assert set(curves) == {("c-64", "bsac"), ("c-64", "vdpo")}
    assert [s for s, _ in curves[("c-64", "bsac")]] == [0, 1]
    s0 = dict(curves[("c-64", "bsac")])[0]
    # the first evaluation at or above the threshold, not the last nor a later one
    assert ld.steps_to(s0, 0.9) == 20000 and ld.steps_to(s0, 0.95) == 40000
    assert ld.steps_to(dict(curves[("c-64", "vdpo")])[0], 0.9) is None
    # the mean success over a window: every evaluation up to it, none after; None when the curve is shorter
    assert ld.mean_success(s0, upto=30000) == pytest.approx((0.5 + 0.9 + 0.85) / 3)
    assert ld.mean_success(s0, upto=40000) == pytest.approx((0.5 + 0.9 + 0.85 + 0.95) / 4)
    assert ld.mean_success(s0, upto=50000) is None
    md = ld.curves_markdown(curves, upto=40000)
    assert "| c-64 | bsac | 0, 1 | 20 / 30 | 40 / 30 | 0.80 / 0.70 (**0.75**) | 0.95 / 1.00 |" in md
    assert "| c-64 | vdpo | 0 | - | - | 0.33 | 0.50 |" in md
    assert "| c-64 | vdpo | 0 | - | - | - | 0.50 |" in ld.curves_markdown(curves)  # 40k < the default window
    assert "adsac" not in md
    # report: the section in long_delay.md and the curves' figure, read from --policies
    out = tmp_path / "out"
    out.mkdir()
    row = {c: "" for c in ld.COLUMNS} | {"scenario": "c-64", "case": "nominal", "contender": "predictive",
                                         "success_rate": 1.0, "success_rate_stderr": 0.0, "steps_mean": 97.0,
                                         "steps_std": 1.0, "return_mean": 0.0, "us_per_decision": 5.0,
                                         "episodes": 2, "seed": HELD_OUT_SEED, "wall_s": 1.0}
    ld.write_rows(out / "evaluation.csv", [row])
    ld.main(["report", "--out", str(out), "--policies", str(root)])
    assert "| c-64 | bsac | 0, 1 |" in (out / "long_delay.md").read_text()
    assert "no training curve on disk" not in (out / "long_delay.md").read_text()
    # a learned policy evaluated but whose cell is not on disk is named, not silently dropped;
    # delay-free SAC deployed on a link has its curve under none/
    learned = [row | {"contender": a, "policy_seed": s, "scenario": sc}
               for sc, a, s in [("c-64", "bsac", 1), ("c-64", "vdpo", 0), ("c-64", "vdpo", 2), ("c-32", "pbsac", 0),
                                ("c-64", "sac", 0)]]
    assert ld.curves_missing(learned, curves) == [("none", "sac", 0), ("c-32", "pbsac", 0), ("c-64", "vdpo", 2)]
    _metrics_cell(root, "none", "sac-s0", [(10000, 0.5)])
    assert ld.curves_missing(learned, ld.learning_curves(root)) == [("c-32", "pbsac", 0), ("c-64", "vdpo", 2)]
    ld.write_rows(out / "evaluation_learned.csv", learned)
    ld.main(["report", "--out", str(out), "--policies", str(root)])
    assert ("no training curve on disk (the cell's folder or `metrics.csv` is missing): c-32 pbsac s0, c-64 vdpo s2."
            in (out / "long_delay.md").read_text())
    assert (out / "long_delay_curves.png").read_bytes()[:4] == b"\x89PNG"


def test_delay_free_sac_ceiling_and_deployed_on_a_link(tmp_path):
    # the grid's delay-free SAC lands in none/sac-s<seed>: evaluated at no delay (the ceiling,
    # beside the Jacobian law alone) and on each link, reading the held observation
    root, out = tmp_path / "grid", tmp_path / "out"
    env = make_env("sac", DelayConfig(0), num_envs=1, seed=0)
    n_in = env.observation_spec["observation"].shape[-1]
    actor = make_actor("observation", n_in, FreeFloatingEnv().action_spec, hidden=(8, 8))
    cell = root / "none" / "sac-s0"
    cell.mkdir(parents=True)
    save_policy(cell / "policy.pt", actor, algorithm="sac", delay=DelayConfig(0), hidden=(8, 8), in_dim=n_in)
    (cell / "eval.json").write_text(json.dumps({"success_rate": 0.0}))
    assert [(a, s) for a, s, _ in ld.learned_policies(root, "c-16")] == [("sac", 0)]
    rows = ld.main(["evaluate", "--scenarios", "none,c-16", "--cases", "nominal,loss0.5", "--episodes", "2",
                    "--policies", str(root), "--out", str(out)])
    got = {(r["scenario"], r["case"], r["contender"]) for r in rows}
    assert got == {(s, c, k) for c in ("nominal", "loss0.5") for s, k in
                   [("none", "jacobian"), ("none", "sac"), ("c-16", "jacobian"), ("c-16", "predictive"), ("c-16", "sac")]}
    policy, meta = ld.load_policy(cell / "policy.pt")
    for scen in ("none", "c-16"):
        ref = ld.evaluate(policy, ld.SCENARIOS[scen], "mapping", episodes=2, seed=HELD_OUT_SEED, meta=meta)
        row = next(r for r in rows if (r["scenario"], r["case"], r["contender"]) == (scen, "nominal", "sac"))
        assert row["return_mean"] == round(ref["return_mean"], 2)
    # the delay-free policy's returns differ once its observations are 8 steps late
    assert len({r["return_mean"] for r in rows if r["contender"] == "sac" and r["case"] == "nominal"}) == 2
    ld.main(["report", "--out", str(out)])
    md = (out / "long_delay.md").read_text()
    assert "| contender | none | c-16 |" in md and "| sac |" in md


def _row(scen, case, contender, success, steps, seed=""):
    return {"scenario": scen, "case": case, "contender": contender, "policy_seed": seed, "success_rate": success,
            "steps_mean": steps, "success_rate_stderr": 0.0, "steps_std": 0.0, "return_mean": 0.0,
            "us_per_decision": 1.0, "episodes": 100, "seed": HELD_OUT_SEED, "wall_s": 1.0, "source": ""}


def test_targets_best_learned_by_mean_over_seeds_against_the_predictor():
    rows = [
        _row("c-64", "nominal", "predictive", 1.0, 97), _row("c-64", "nominal", "bsac", 0.95, 110, 0),
        _row("c-64", "nominal", "bsac", 0.83, 120, 1),  # mean 0.89: below the bar on the mean, not seed 0's 0.95
        # joint 2 at c-64: vdpo's best seed (0.99) loses to bsac's mean (0.90 > 0.85); margin 0.90 - 0.72
        _row("c-64", "joint2_T15", "predictive", 0.72, 170), _row("c-64", "joint2_T15", "bsac", 0.90, 130, 0),
        _row("c-64", "joint2_T15", "vdpo", 0.99, 100, 0), _row("c-64", "joint2_T15", "vdpo", 0.71, 160, 1),
        # a wrong mass at c-32: both at 1.00, the learned policy sooner: met; at r-32 level but slower: not
        _row("c-32", "base30", "predictive", 1.0, 67), _row("c-32", "base30", "bsac", 1.0, 60, 0),
        _row("r-32", "base30", "predictive", 1.0, 70), _row("r-32", "base30", "bsac", 1.0, 80, 0),
        # +0.09 is short of the margin; the oracle is a classical contender, never the best learned
        _row("r-32", "weak0.6", "predictive", 0.80, 100), _row("r-32", "weak0.6", "oracle", 1.0, 90),
        _row("r-32", "weak0.6", "adsac", 0.89, 100, 0),
        # c-16 is shorter than 32 steps, and a case without the predictor has no entry
        _row("c-16", "friction", "predictive", 0.5, 200), _row("c-16", "friction", "bsac", 1.0, 60, 0),
        _row("c-64", "loss0.5", "bsac", 1.0, 100, 0),
        # the predictor at 0.95: even a 1.00 beats it by less than the margin, and it is not at 1.00
        _row("c-32", "all_T10", "predictive", 0.95, 98), _row("c-32", "all_T10", "bsac", 1.0, 90, 0),
    ]
    ts = {(t["scenario"], t["case"]): t for t in ld.targets(rows)}
    assert set(ts) == {("c-64", "nominal"), ("c-64", "joint2_T15"), ("c-32", "base30"), ("r-32", "base30"),
                       ("r-32", "weak0.6"), ("c-32", "all_T10")}
    nom = ts["c-64", "nominal"]
    assert nom["contender"] == "bsac" and nom["seeds"] == 2 and nom["success"] == pytest.approx(0.89) and not nom["met"]
    j = ts["c-64", "joint2_T15"]
    assert j["contender"] == "bsac" and j["margin"] == pytest.approx(0.18) and j["met"]
    assert ts["c-32", "base30"]["met"] and not ts["r-32", "base30"]["met"]
    w = ts["r-32", "weak0.6"]
    assert w["contender"] == "adsac" and w["margin"] == pytest.approx(0.09) and not w["met"]
    assert (w["bar"], w["reachable"]) == (">= 0.90", True)
    assert (ts["c-32", "base30"]["bar"], ts["c-32", "base30"]["reachable"]) == ("1.00 in < 67.0 steps", True)
    a = ts["c-32", "all_T10"]
    assert not a["met"] and not a["reachable"] and a["bar"] == "out of reach"
    md = ld.targets_markdown(rows)
    assert "- c-64, nominal: bsac (2) 0.89 / 115 steps: missed" in md
    assert "**2 of 5 met**" in md and "- 1 of the 5 are out of reach for any policy" in md
    assert "| joint 2 off 15 of 20 steps | c-64 | bsac (1) | 0.90 / 130.0 | 0.72 / 170.0 | >= 0.82 | +0.18 | **yes** |" in md
    assert ld.targets_markdown([_row("c-64", "nominal", "predictive", 1.0, 97)]) == ""


def test_figure_draws_seeds_whose_mean_rounds_past_them():
    """Three seeds at 0.99 average to a float just below 0.99: the figure's min-max
    bars must not come out negative (matplotlib refuses them)."""
    rows = [_row("c-64", "nominal", "predictive", 1.0, 97)]
    rows += [_row("c-64", "nominal", "adsac", 0.99, 113, s) for s in range(3)]
    rows += [_row("c-32", "nominal", "adsac", 0.7, 90, s) for s in range(3)]
    summ = ld.summary(rows)
    assert summ["c-64", "nominal", "adsac"]["success"] < 0.99 == summ["c-64", "nominal", "adsac"]["min"]
    assert ld.to_png(rows)[:4] == b"\x89PNG"


def test_report_refuses_to_average_rows_of_different_evaluations(tmp_path):
    """A 5-episode row beside 100-episode rows of the same cell is not a policy seed: report
    stops with the cell and the rows named, and writes nothing."""
    out = tmp_path / "out"
    out.mkdir()
    rows = [_row("c-64", "nominal", "bsac", 1.0, 110, 0), _row("c-64", "nominal", "bsac", 0.99, 109, 1),
            _row("c-64", "nominal", "predictive", 1.0, 97)]
    ld.write_rows(out / "evaluation.csv", rows)
    ld.write_rows(out / "evaluation_quick.csv", [_row("c-64", "nominal", "bsac", 0.2, 200, 2) | {"episodes": 5}])
    with pytest.raises(SystemExit, match=r"c-64 nominal bsac: rows of different evaluations cannot be averaged as "
                                         r"policy seeds: policy seed 0: 100 episodes, seed 31337; policy seed 1: 100 "
                                         r"episodes, seed 31337; policy seed 2: 5 episodes, seed 31337"):
        ld.main(["report", "--out", str(out)])
    assert not (out / "long_delay.md").exists() and not (out / "variants.png").exists()
    # another evaluation seed is refused as well, and one policy seed twice
    ld.write_rows(out / "evaluation_quick.csv", [_row("c-64", "nominal", "bsac", 0.2, 200, 2) | {"seed": 0}])
    with pytest.raises(SystemExit, match="policy seed 2: 100 episodes, seed 0"):
        ld.main(["report", "--out", str(out)])
    with pytest.raises(ValueError, match="one policy seed evaluated twice"):
        ld.summary(rows + [_row("c-64", "nominal", "bsac", 0.5, 150, 1) | {"source": "elsewhere"}])
    # the same protocol throughout: the report is written
    (out / "evaluation_quick.csv").unlink()
    ld.main(["report", "--out", str(out)])
    assert "| bsac |" in (out / "long_delay.md").read_text()


def test_rows_of_a_file_without_provenance_columns_take_its_json(tmp_path):
    path = tmp_path / "evaluation_old.csv"
    row = _row("c-32", "nominal", "bsac", 1.0, 79, 0)
    path.write_text(",".join(ld.LEGACY_COLUMNS) + "\n" + ",".join(str(row[c]) for c in ld.LEGACY_COLUMNS) + "\n")
    path.with_suffix(".json").write_text(json.dumps({"command": "python recipes/evaluate_long_delay.py evaluate",
                                                     "commit": "abc1234"}))
    (r,) = ld.read_rows(path)
    assert (r["command"], r["commit"], r["episodes"]) == ("python recipes/evaluate_long_delay.py evaluate", "abc1234", 100)
