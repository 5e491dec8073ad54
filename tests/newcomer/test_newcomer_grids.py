"""The grid tools read the grid config they are given (not Fig. 5's cells, budget and
seeds), and plot_run.py plots any runs' learning curves from their metrics.csv."""

import csv
import json

import pytest
from pathlib import Path
from _recipes import load_recipe
from torchrl_teleop.scenarios import HELD_OUT_SEED

gs = load_recipe("paper/grid_status", "grid_status_newcomer")
pg = load_recipe("paper/plot_grid", "plot_grid_newcomer")


def _cell(root, scenario, algorithm, seed, success, frames=(40000, 80000, 120000)):
    d = root / scenario / f"{algorithm}-s{seed}"
    d.mkdir(parents=True)
    (d / "eval.json").write_text(json.dumps({"success_rate": success, "steps_mean": 60.0, "return_mean": 50.0,
                                             "frames": frames[-1], "wall_s": 900.0, "episodes": 100, "seed": HELD_OUT_SEED}))
    with open(d / "metrics.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["frames", "eval_return", "eval_success"])
        for i, n in enumerate(frames):
            w.writerow([n, -100 + 50 * i, success * i / 2])


def test_grid_config_reads_the_sweep():
    g = gs.grid_config("long_delay")
    assert g["scenarios"] == ["c-64", "c-32", "r-32", "c-16"] and g["algorithms"] == ["bsac", "sacas", "adsac", "vdpo"] and g["sac"]
    assert g["seeds"] == [0, 1, 2] and g["total_frames"] == 120_000 and g["root"] == "results/long_delay"
    f = gs.grid_config("fig5")
    assert len(f["scenarios"]) == 8 and f["algorithms"] == ["bsac", "sacas", "mapping"] and f["total_frames"] == 70_000
    with pytest.raises(ValueError, match=r"allowed values: \[.*'fig5', 'long_delay'"):
        gs.grid_config("fig6")
    with pytest.raises(SystemExit, match=r"--grid fig6: no grid config at .* allowed values: \[.*'fig5', 'long_delay'"):
        gs.main(["--grid", "fig6"])


def test_a_fault_randomised_grid_names_its_run_folders():
    g = gs.grid_config("long_delay_dr")
    assert g["algorithms"] == ["bsac-dr"] and not g["sac"]
    folders = {c[3].as_posix() for c in gs.cells(Path(g["root"]), g["seeds"], g["scenarios"], g["algorithms"], g["sac"])}
    from torchrl_teleop.trainers.config import compose_config, run_dir

    assert run_dir(compose_config(["+grid=long_delay_dr", "delay=r-32", "seed=2"])).as_posix() in folders
    g = gs.grid_config("long_delay_drf")
    assert g["algorithms"] == ["bsac-drf"]
    folders = {c[3].as_posix() for c in gs.cells(Path(g["root"]), g["seeds"], g["scenarios"], g["algorithms"], g["sac"])}
    assert run_dir(compose_config(["+grid=long_delay_drf", "delay=c-64"])).as_posix() in folders
    g = gs.grid_config("long_delay_pbsac")  # predictive BSAC, fault-randomised
    assert g["algorithms"] == ["pbsac-dr"] and g["scenarios"][0] == "c-32"
    folders = {c[3].as_posix() for c in gs.cells(Path(g["root"]), g["seeds"], g["scenarios"], g["algorithms"], g["sac"])}
    cfg = compose_config(["+grid=long_delay_pbsac", "algorithm=pbsac", "delay=c-32"])  # the sweep sets algorithm
    assert run_dir(cfg).as_posix() in folders


def test_a_task_grid_has_a_folder_level_per_task():
    """The bpql grid sweeps a config group of Gymnasium tasks on one link: its cells are
    <root>/<env id>/<link>/<algorithm>-s<seed>, the folders the recipe writes."""
    from torchrl_teleop.trainers.config import compose_config, run_dir

    g = gs.grid_config("bpql")
    assert g["scenarios"] == ["InvertedPendulum-v5/d9-o5-jo0-ja0", "HalfCheetah-v5/d9-o5-jo0-ja0"]
    assert g["algorithms"] == ["bsac", "sacas", "mapping"] and g["total_frames"] == 200_000
    folders = {c[3].as_posix() for c in gs.cells(Path(g["root"]), g["seeds"], g["scenarios"], g["algorithms"], g["sac"])}
    assert len(folders) == 18
    for task in ("inverted_pendulum", "half_cheetah"):
        cfg = compose_config(["+grid=bpql", f"+grid/bpql={task}", "algorithm=sacas", "seed=1"])
        assert run_dir(cfg).as_posix() in folders


def test_grid_status_lists_the_cells_of_the_grid_it_is_given(tmp_path, capsys):
    st = gs.main(["--grid", "long_delay", "--root", str(tmp_path)])
    cells = {(r["scenario"], r["algorithm"], r["seed"]) for r in st["rows"]}
    assert len(cells) == 4 * 4 * 3 + 3 and ("c-64", "sacas", 2) in cells and ("r-32", "vdpo", 1) in cells
    assert ("none", "sac", 0) in cells
    assert not any(sc in ("c-2", "r-8") or a == "mapping" for sc, a, _ in cells)  # nothing of Fig. 5
    assert "0 done, 0 partial, 51 not started, of 51 cells" in capsys.readouterr().out


def test_plot_grid_names_the_grids_budget_seeds_and_scenarios(tmp_path, monkeypatch):
    root = tmp_path / "ld"
    for sc in ("c-16", "c-32", "c-64", "r-32"):
        for a, r in (("bsac", 0.9), ("sacas", 0.5)):
            for seed in (0, 1, 2):
                _cell(root, sc, a, seed, r)
    for seed in (0, 1, 2):
        _cell(root, "none", "sac", seed, 0.8)
    _cell(root, "c-2", "mapping", 0, 0.3)  # not a cell of this grid: left out
    monkeypatch.chdir(tmp_path)
    pg.main(["--grid", "long_delay", "--root", str(root)])
    out = tmp_path / "runs" / "plots" / "long_delay"  # the default: never the committed folder
    md = (out / "grid.md").read_text()
    assert "(120k env steps)" in md and "(seeds 0 / 1 / 2)" in md and "70k" not in md
    assert [line.split(" | ")[0] for line in md.splitlines() if line.startswith("| c-") or line.startswith("| r-")] == [
        "| c-64", "| c-32", "| r-32", "| c-16"]
    assert "Mapping" not in md and "| no delay | SAC: **0.80** (0.80 / 0.80 / 0.80) | |" in md
    bsac = next(line for line in md.splitlines() if line.startswith("| BSAC |"))
    assert "c-16 to c-64: 0.90 to 0.90" in bsac  # the trend between the grid's own shortest and longest link
    for png in ("fig5.png", "fig6.png"):
        assert (out / png).read_bytes()[:4] == b"\x89PNG"


def test_plot_run_plots_any_runs(tmp_path, capsys):
    pr = load_recipe("plot_run", "plot_run_newcomer")
    runs = []
    for name, rate in (("a", 0.5), ("b", 0.9)):
        d = tmp_path / name
        d.mkdir()
        (d / "config.yaml").write_text(f"algorithm: bsac\nseed: 0\ndelay:\n  total: 6\n  obs_jitter: {0 if name == 'a' else 3}\n")
        with open(d / "metrics.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["frames", "eval_return", "eval_success", "eval_steps"])
            for i, n in enumerate((1000, 2000, 3000)):
                w.writerow([n, -50 + 40 * i, rate * i / 2, 200 - 50 * i])
        runs.append(str(d))
    out = tmp_path / "curves.png"
    curves = pr.main([*runs, "--out", str(out)])
    assert out.read_bytes()[:4] == b"\x89PNG"
    assert [c["label"] for c in curves] == ["a (bsac, d=6)", "b (bsac, d=6, xi_o=3)"]
    assert curves[1]["frames"] == [1000, 2000, 3000] and curves[1]["eval_success"] == [0.0, 0.45, 0.9]
    with pytest.raises(SystemExit, match="no metrics.csv"):
        pr.main([str(tmp_path / "missing"), "--out", str(out)])
