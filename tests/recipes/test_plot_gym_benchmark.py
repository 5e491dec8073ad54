"""recipes/paper/plot_gym_benchmark.py: curves and the table from the BPQL grid's cells, beside
BPQL's read values, and the issue's targets computed from them."""

import json

import pytest
from _recipes import load_recipe


def _cell(root, env_id, alg, seed, returns, finished=True):
    d = root / env_id / "d9-o5-jo0-ja0" / f"{alg}-s{seed}"
    d.mkdir(parents=True)
    lines = ["frames,eval_return"] + [f"{f},{r}" for f, r in returns.items()]
    (d / "metrics.csv").write_text("\n".join(lines) + "\n")
    if finished:
        (d / "eval.json").write_text("{}")


def test_table_and_targets(tmp_path):
    ref = {"envs": {"InvertedPendulum-v5": {"curves": {"BPQL": {"50000": 890.0, "100000": 1005.0}}},
                    "HalfCheetah-v5": {"curves": {"BPQL": {"200000": 3472.0}}}}}
    (tmp_path / "ref.json").write_text(json.dumps(ref))
    for s in range(3):
        _cell(tmp_path, "InvertedPendulum-v5", "bsac", s, {50000: 500 + s, 100000: 1000 - 100 * (s == 2)})
        _cell(tmp_path, "HalfCheetah-v5", "bsac", s, {200000: 3000 + s})
        _cell(tmp_path, "HalfCheetah-v5", "sacas", s, {200000: 1000})
    # a training still running (no eval.json yet) is left out of the table and the targets
    _cell(tmp_path, "InvertedPendulum-v5", "mapping", 0, {50000: 7}, finished=False)
    plot = load_recipe("paper/plot_gym_benchmark")
    res = plot.main(["--cells", str(tmp_path), "--reference", str(tmp_path / "ref.json"), "--out", str(tmp_path)])
    md = "\n".join(res["markdown"])
    assert "| InvertedPendulum-v5 | BSAC | 501 (500-502, 3 seeds) | 967 (900-1000, 3 seeds) |" in md
    assert "| InvertedPendulum-v5 | BPQL, BPQL's plot | 890 | 1005 | - | - |" in md
    assert "Mapping" not in md
    # seed 2 peaks at 900 by 100k: the target is missed, and the line says so
    assert "s2: 900 -> not met" in md
    assert "BSAC 3001 (mean of 3 seeds) against BPQL's 3472: within 25% (at most 25% below it; per seed: s0: -14%, s1: -14%, s2: -14%); above SACAS in every seed: yes" in md
    assert (tmp_path / "gym_benchmark.png").stat().st_size > 1000
    assert (tmp_path / "gym_benchmark.csv").read_text().startswith("env,algorithm,step,mean")


def test_sacas_target_is_not_decided_by_a_missing_run(tmp_path):
    ref = {"envs": {"InvertedPendulum-v5": {"curves": {"BPQL": {"100000": 1005.0}}},
                    "HalfCheetah-v5": {"curves": {"BPQL": {"200000": 3472.0}}}}}
    (tmp_path / "ref.json").write_text(json.dumps(ref))
    _cell(tmp_path, "HalfCheetah-v5", "bsac", 0, {200000: 2000})
    _cell(tmp_path, "HalfCheetah-v5", "bsac", 1, {200000: 2200})
    plot = load_recipe("paper/plot_gym_benchmark")
    args = ["--cells", str(tmp_path), "--reference", str(tmp_path / "ref.json"), "--out", str(tmp_path)]
    md = "\n".join(plot.main(args)["markdown"])
    assert "BSAC 2100 (mean of 2 seeds) against BPQL's 3472: not within 25%" in md
    assert "above SACAS in every seed: not measured yet (no SACAS run at 200k for seed 0, 1)" in md
    _cell(tmp_path, "HalfCheetah-v5", "sacas", 1, {200000: 2500})  # one seed measured and below: no
    assert "above SACAS in every seed: no" in "\n".join(plot.main(args)["markdown"])


def test_an_arm_adds_its_own_series_rows_and_targets(tmp_path):
    ref = {"envs": {"InvertedPendulum-v5": {"curves": {"BPQL": {"100000": 1005.0}}},
                    "HalfCheetah-v5": {"curves": {"BPQL": {"200000": 3472.0}}}}}
    (tmp_path / "ref.json").write_text(json.dumps(ref))
    main, ortho = tmp_path / "main", tmp_path / "ortho"
    _cell(main, "HalfCheetah-v5", "bsac", 0, {200000: 2000})
    _cell(ortho, "HalfCheetah-v5", "bsac", 0, {200000: 3500})
    _cell(ortho, "HalfCheetah-v5", "bsac", 1, {200000: 4500})
    plot = load_recipe("paper/plot_gym_benchmark")
    out = tmp_path / "out"
    args = ["--cells", str(main), "--reference", str(tmp_path / "ref.json"), "--out", str(out)]
    md = "\n".join(plot.main([*args, "--arm", f"orthogonal init={ortho}"])["markdown"])
    assert "| HalfCheetah-v5 | BSAC | - | - | - | 2000 (2000-2000, 1 seed) |" in md
    assert "| HalfCheetah-v5 | BSAC, orthogonal init | - | - | - | 4000 (3500-4500, 2 seeds) |" in md
    # each arm's target from its own cells: the default misses 25%, the arm is within it
    assert "BSAC 2000 (mean of 1 seed) against BPQL's 3472: not within 25%" in md
    assert "BSAC (orthogonal init) 4000 (mean of 2 seeds) against BPQL's 3472: within 25%" in md
    # an arm without SACAS runs is held against the default grid's SACAS seeds once they exist, and says so
    _cell(main, "HalfCheetah-v5", "sacas", 0, {200000: 700})
    _cell(main, "HalfCheetah-v5", "sacas", 1, {200000: 4600})
    md = "\n".join(plot.main([*args, "--arm", f"orthogonal init={ortho}"])["markdown"])
    assert "2 seeds) against BPQL's 3472: within 25% (at most 25% below it; per seed: s0: +1%, s1: +30%); above SACAS in every seed (the default grid's SACAS runs: this arm has none): no" in md
    assert "BSAC 2000 (mean of 1 seed) against BPQL's 3472: not within 25% (at most 25% below it; per seed: s0: -42%); above SACAS in every seed: yes" in md
    rows = (out / "gym_benchmark.csv").read_text().splitlines()
    assert rows[0] == "env,algorithm,step,mean,min,max,seeds,arm"
    assert any(r.startswith("HalfCheetah-v5,bsac,200000,4000") and r.endswith(",orthogonal init") for r in rows)
    # BPQL's curve is a bar, not a value to copy: a mean far above it is within, one far below is not
    hc = {"HalfCheetah-v5": {"curves": {"BPQL": {"200000": 3472.0}}}}
    high = plot.targets({"HalfCheetah-v5": {"bsac": {0: {200000: 5000.0}}}}, hc)
    assert "BSAC 5000 (mean of 1 seed) against BPQL's 3472: within 25% (at most 25% below it; per seed: s0: +44%)" in high[0]
    low = plot.targets({"HalfCheetah-v5": {"bsac": {0: {200000: 2500.0}}}}, hc)
    assert "not within 25%" in low[0]
    with pytest.raises(SystemExit, match="--arm: expected LABEL=FOLDER"):
        plot.main([*args, "--arm", str(ortho)])
    with pytest.raises(SystemExit, match="is not a folder"):
        plot.main([*args, "--arm", f"x={tmp_path / 'nowhere'}"])
