"""The grid as a Hydra multirun: a tiny grid through each launcher, and a rerun that skips
finished cells, resumes partial ones from their checkpoints and starts the rest."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from _recipes import load_recipe, small_run

ROOT = Path(__file__).resolve().parents[2]
RECIPE = ROOT / "recipes" / "bsac_freefloating.py"
TINY = small_run("eval.every=150", "buffer.size=2000")


def _grid(tmp_path, *extra, root=None, timeout=900):
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
           "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    frames = [] if any(e.startswith("collector.total_frames=") for e in extra) else ["collector.total_frames=300"]
    cmd = [sys.executable, str(RECIPE), "-m", "+grid=fig5", f"run.root={root or tmp_path / 'grid'}", *TINY, *frames,
           "seed=0", *extra]
    p = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=timeout)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    return p.stdout + p.stderr


def _status():
    return load_recipe("paper/grid_status")


@pytest.mark.slow
def test_grid_rerun_skips_finished_resumes_partial_and_starts_the_rest(tmp_path):
    g = tmp_path / "grid"
    cells = [g / "c-2" / "bsac-s0", g / "r-2" / "bsac-s0", g / "none" / "sac-s0"]
    # A first grid trains c-2 and delay-free SAC (200 frames); r-2 is never started.
    _grid(tmp_path, "delay=c-2", "algorithm=bsac,sac", "collector.total_frames=200")
    assert (cells[0] / "eval.json").exists() and (cells[2] / "eval.json").exists() and not cells[1].exists()
    assert json.loads((cells[2] / "eval.json").read_text())["config"]["delay"]["total"] == 0
    st = _status().status(g, [0], ["c-2", "r-2"], ["bsac"], total_frames=300)
    assert [r["state"] for r in st["rows"]] == ["done", "empty", "done"]

    # Make c-2 partial (a kill after its 200-frame checkpoint); keep SAC finished.
    import torch

    done_sac = (cells[2] / "eval.json").read_bytes()
    (cells[0] / "eval.json").unlink()
    assert torch.load(cells[0] / "checkpoint.pt", weights_only=True)["frames"] == 200
    st = _status().status(g, [0], ["c-2", "r-2"], ["bsac"], total_frames=300)
    assert [r["state"] for r in st["rows"]] == ["partial", "empty", "done"]

    out = _grid(tmp_path, "delay=c-2,r-2", "algorithm=bsac,sac")
    assert f"resumed {cells[0]} at 200 frames" in out
    assert "none/sac-s0: finished (eval.json exists); skipped" in out  # SAC is trained once, under c-2
    assert (cells[2] / "eval.json").read_bytes() == done_sac  # finished: untouched
    r2 = json.loads((cells[1] / "eval.json").read_text())
    assert r2["frames"] == 300  # started and finished
    assert r2["config"]["delay"] == {"total": 2, "obs": None, "obs_jitter": 1, "action_jitter": 0, "initial": "zeros",
                                     "history": None, "age_scale": "link"}
    ev = json.loads((cells[0] / "eval.json").read_text())
    assert ev["frames"] == 300 and ev["updates"] == 250  # 200-frame checkpoint + 100 frames at UTD 1
    st = _status().status(g, [0], ["c-2", "r-2"], ["bsac"], total_frames=300)
    assert [r["state"] for r in st["rows"]] == ["done", "done", "done"]


@pytest.mark.slow
def test_grid_on_submitit_local_executor(tmp_path):
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    # one cell: the launcher's own path (the job pickled, run in its process, the run folder under
    # run.root); several cells of one grid are the basic launcher's test above
    out = _grid(tmp_path, "delay=r-2", "algorithm=bsac", "hydra/launcher=submitit_local",
                "hydra.launcher.timeout_min=15", "hydra.launcher.cpus_per_task=1")
    assert json.loads((tmp_path / "grid" / "r-2" / "bsac-s0" / "eval.json").read_text())["frames"] == 300, out


@pytest.mark.slow
def test_grid_on_ray(tmp_path):
    pytest.importorskip("ray", reason="Ray is in the [dev] and [ray] extras")
    out = _grid(tmp_path, "delay=r-2", "algorithm=bsac", "hydra/launcher=ray",
                "+hydra.launcher.init_kwargs.num_cpus=1", "+hydra.launcher.init_kwargs.include_dashboard=false")
    assert json.loads((tmp_path / "grid" / "r-2" / "bsac-s0" / "eval.json").read_text())["frames"] == 300, out


def test_status_lists_cells_in_grid_order_and_the_files_to_commit(tmp_path, capsys):
    mod = _status()
    root = tmp_path / "grid"
    (root / "c-2" / "bsac-s0").mkdir(parents=True)
    (root / "c-2" / "bsac-s0" / "eval.json").write_text(json.dumps({"wall_s": 600.0}))
    (root / "c-2" / "bsac-s0" / "policy.pt").write_bytes(b"x")
    (root / "c-2" / "bsac-s0" / "metrics.csv").write_text("frames\n70000\n")
    (root / "c-2" / "sacas-s0").mkdir(parents=True)
    (root / "c-2" / "sacas-s0" / "checkpoint.pt").write_bytes(b"x")
    (root / "c-2" / "sacas-s0" / "metrics.csv").write_text("frames\n10000\n20000\n")
    st = mod.main(["--root", str(root), "--seeds", "0", "--scenarios", "c-2", "--algorithms", "bsac", "sacas"])
    printed = capsys.readouterr().out
    assert [r["state"] for r in st["rows"]] == ["done", "partial", "empty"]
    assert "20000 frames" in printed and "1 done, 1 partial, 1 not started, of 3 cells" in printed
    # 600 s per cell; left: 50k frames of sacas + 70k of SAC at 2 side by side.
    assert st["left_s"] == pytest.approx(600 * 120_000 / 70_000 / 2)
    mod.main(["--root", str(root), "--seeds", "0", "--scenarios", "c-2", "--algorithms", "bsac", "sacas", "--finished"])
    files = capsys.readouterr().out.split()
    assert sorted(Path(f).name for f in files) == ["eval.json", "metrics.csv", "policy.pt"]
    # a finished SACAS cell's policy is committed too (the long-delay study evaluates every learned policy)
    (root / "c-2" / "sacas-s0" / "eval.json").write_text(json.dumps({"wall_s": 300.0}))
    (root / "c-2" / "sacas-s0" / "policy.pt").write_bytes(b"x")
    mod.main(["--root", str(root), "--seeds", "0", "--scenarios", "c-2", "--algorithms", "bsac", "sacas", "--finished"])
    files = capsys.readouterr().out.split()
    assert sorted(str(Path(f).relative_to(root)) for f in files if f.endswith("policy.pt")) == \
        ["c-2/bsac-s0/policy.pt", "c-2/sacas-s0/policy.pt"]
    assert not any(f.endswith("checkpoint.pt") for f in files)


def test_all_finished_lists_every_finished_cell_under_the_root_whatever_its_grid(tmp_path, capsys):
    mod = _status()
    root = tmp_path / "long_delay"

    def cell(rel, *files):
        d = root / rel
        d.mkdir(parents=True)
        for f in files:
            (d / f).write_bytes(b"{}" if f == "eval.json" else b"x")
    cell("c-32/bsac-s0", "eval.json", "policy.pt", "metrics.csv", "checkpoint.pt")  # in the long_delay grid
    cell("c-32/pbsac-s0", "eval.json", "policy.pt", "config.yaml")  # trained outside the grid's algorithms
    cell("c-32/pbsac-dr-s1", "eval.json", "train_metrics.csv")  # another grid sharing the root
    cell("HalfCheetah-v5/d9-o5-jo0-ja0/sacas-s0", "eval.json", "policy.pt")  # a task level above the link
    cell("c-64/vdpo-s0", "policy.pt", "checkpoint.pt")  # still training: no eval.json
    cell("c-32/plots", "eval.json")  # not a cell folder
    files = mod.main(["--grid", "long_delay", "--root", str(root), "--all-finished"])
    assert capsys.readouterr().out.split() == [str(f) for f in files]
    assert sorted(str(f.relative_to(root)) for f in files) == [
        "HalfCheetah-v5/d9-o5-jo0-ja0/sacas-s0/eval.json", "HalfCheetah-v5/d9-o5-jo0-ja0/sacas-s0/policy.pt",
        "c-32/bsac-s0/eval.json", "c-32/bsac-s0/metrics.csv", "c-32/bsac-s0/policy.pt",
        "c-32/pbsac-dr-s1/eval.json", "c-32/pbsac-dr-s1/train_metrics.csv",
        "c-32/pbsac-s0/config.yaml", "c-32/pbsac-s0/eval.json", "c-32/pbsac-s0/policy.pt"]
    # the grid's own listing misses the cells it did not sweep
    mod.main(["--grid", "long_delay", "--root", str(root), "--finished"])
    assert not any("pbsac" in f for f in capsys.readouterr().out.split())


def test_status_estimates_from_the_cells_finished_last(tmp_path, capsys):
    mod = _status()
    root = tmp_path / "grid"
    for i, (a, wall) in enumerate((("sacas", 600.0), ("bsac", 1800.0))):  # sacas finished first
        ev = root / "c-2" / f"{a}-s0" / "eval.json"
        ev.parent.mkdir(parents=True)
        ev.write_text(json.dumps({"wall_s": wall}))
        os.utime(ev, (1_000_000 + i, 1_000_000 + i))
    args = ["--root", str(root), "--seeds", "0", "--scenarios", "c-2", "--algorithms", "bsac", "sacas"]
    assert mod.main(args)["per_cell_s"] == pytest.approx(1200.0)  # both: the default takes the last 6
    st = mod.main([*args, "--recent", "1"])
    assert st["per_cell_s"] == pytest.approx(1800.0) and "(the last 1 finished)" in capsys.readouterr().out
    # left: SAC's 70k frames, one cell at 1800 s, 2 side by side
    assert st["left_s"] == pytest.approx(900.0)
    with pytest.raises(SystemExit, match="--recent"):
        mod.main([*args, "--recent", "0"])


@pytest.mark.parametrize("grid", ["fig5", "long_delay", "long_delay_dr", "long_delay_drf", "long_delay_pbsac", "bpql"])
def test_grids_pin_the_paper_learner(grid):
    """The grids' cells were trained (or, for BPQL's, are compared) with the paper's learner:
    one-step targets, plain critics, learning rate 3e-4, whatever the recipe's defaults are."""
    from torchrl_teleop.trainers.config import compose_config

    cfg = compose_config([f"+grid={grid}"])
    assert (cfg.optim.n_step, cfg.network.layer_norm, cfg.optim.lr, cfg.optim.target_entropy, cfg.optim.utd, cfg.optim.batch_size) == \
        (1, False, 0.0003, None, 1.0, 256)
    assert cfg.collector.init_random_frames == (10000 if grid == "bpql" else 5000)
