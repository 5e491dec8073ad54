"""Run folders under kills and bad files: a resumed run has consistent counters, buffer and
metrics; corrupt files give one clear error naming the file; files follow the umask."""

import csv
import json
import os
import random
import signal
import stat
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import torch
from _recipes import load_recipe

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes" / "bsac_freefloating.py"
SMALL = ["env.num_envs=2", "collector.frames_per_batch=50", "collector.init_random_frames=100", "optim.batch_size=32",
         "network.hidden=32", "eval.every=100", "eval.episodes=2", "eval.final_episodes=2", "run.checkpoint_every=100",
         "buffer.size=5000", "logger.train_every=50"]
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}


def _frames(path):
    with open(path, newline="") as f:
        return [int(r["frames"]) for r in csv.DictReader(f)]


def _check_consistent(out: Path, total: int):
    ckpt = torch.load(out / "checkpoint.pt", weights_only=True)
    assert ckpt["frames"] == total
    assert ckpt["buffer"]["next"]["reward"].shape[0] == total  # every collected row, once
    assert ckpt["updates"] == total - 50  # UTD 1 from the batch that completes 100 random frames
    assert _frames(out / "metrics.csv") == list(range(100, total + 1, 100))  # no duplicate, none missing
    assert _frames(out / "train_metrics.csv") == list(range(50, total + 1, 50))
    assert json.loads((out / "eval.json").read_text())["frames"] == total
    assert not list(out.glob(".*.tmp"))


@pytest.mark.slow
def test_kill_at_a_random_moment_then_resume(tmp_path):
    out = tmp_path / "run"
    total = 800
    args = [sys.executable, str(RECIPE), *SMALL, f"collector.total_frames={total}", f"run.out_dir={out}"]
    p = subprocess.Popen(args, cwd=tmp_path, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 300
    while not (out / "checkpoint.pt").exists() and time.time() < deadline and p.poll() is None:
        time.sleep(0.2)
    time.sleep(random.Random(0).uniform(0.0, 3.0))
    p.send_signal(signal.SIGKILL)
    p.wait()
    assert not (out / "eval.json").exists(), "the run finished before the kill; lengthen it"
    r = subprocess.run([sys.executable, str(RECIPE), f"run.resume={out}"], cwd=tmp_path, env=ENV, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "resumed" in r.stdout
    _check_consistent(out, total)


KILL_DURING_WRITE = textwrap.dedent('''
    import os, sys, importlib.util
    import torchrl_teleop.files as ex
    real = ex.atomic_write_bytes
    def dying(path, data):
        if str(path).endswith("checkpoint.pt") and b"" != data and os.path.exists(path):
            # the second checkpoint: write half of it to the temporary, then die like a kill
            import tempfile
            fd, tmp = tempfile.mkstemp(dir=os.path.dirname(path), prefix=".checkpoint.pt.", suffix=".tmp")
            os.write(fd, data[: len(data) // 2])
            os._exit(137)
        return real(path, data)
    ex.atomic_write_bytes = dying
    spec = importlib.util.spec_from_file_location("recipe", sys.argv[1])
    mod = importlib.util.module_from_spec(spec); sys.modules["recipe"] = mod; spec.loader.exec_module(mod)
    mod.main(sys.argv[2:])
''')


@pytest.mark.slow
def test_kill_during_a_checkpoint_write_then_resume(tmp_path):
    out = tmp_path / "run"
    total = 400
    script = tmp_path / "die.py"
    script.write_text(KILL_DURING_WRITE)
    r = subprocess.run([sys.executable, str(script), str(RECIPE), *SMALL, f"collector.total_frames={total}",
                        f"run.out_dir={out}"], cwd=tmp_path, env=ENV, capture_output=True, text=True, timeout=600)
    assert r.returncode == 137, r.stderr[-2000:]
    assert list(out.glob(".checkpoint.pt.*.tmp"))  # the half-written temporary is left behind ...
    assert torch.load(out / "checkpoint.pt", weights_only=True)["frames"] == 100  # ... the checkpoint is whole
    r = subprocess.run([sys.executable, str(RECIPE), f"run.resume={out}"], cwd=tmp_path, env=ENV, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "resumed" in r.stdout and "at 100 frames" in r.stdout
    _check_consistent(out, total)  # ... and removed when the folder is next opened


@pytest.fixture(scope="module")
def recipe():
    return load_recipe("bsac_freefloating", "bsac_freefloating_rel")


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory, recipe):
    out = tmp_path_factory.mktemp("rel") / "run"
    recipe.main([*SMALL, "collector.total_frames=200", f"run.out_dir={out}"])
    return out


@pytest.mark.parametrize("content", [b"", b"garbage\x00\x01", "truncated"])
def test_corrupt_checkpoint_is_one_clear_error_naming_the_file(tmp_path, recipe, finished_run, content):
    import shutil

    out = tmp_path / "run"
    shutil.copytree(finished_run, out)
    ck = out / "checkpoint.pt"
    ck.write_bytes(ck.read_bytes()[:200] if content == "truncated" else content)
    (out / "eval.json").unlink()
    with pytest.raises(ValueError, match="checkpoint.pt"):
        recipe.main([f"run.resume={out}"])


@pytest.mark.parametrize("content", [b"", b"not a zip", "truncated"])
def test_corrupt_policy_is_one_clear_error_naming_the_file(tmp_path, finished_run, content):
    from torchrl_teleop.experiment import load_policy

    pol = tmp_path / "policy.pt"
    pol.write_bytes((finished_run / "policy.pt").read_bytes()[:300] if content == "truncated" else content)
    with pytest.raises(ValueError, match="policy.pt"):
        load_policy(pol)


def test_a_policy_whose_weights_do_not_fit_its_metadata_is_refused(tmp_path, finished_run):
    from torchrl_teleop.experiment import load_policy

    blob = torch.load(finished_run / "policy.pt", weights_only=True)
    blob["meta"]["hidden"] = [64, 64]
    torch.save(blob, tmp_path / "policy.pt")
    with pytest.raises(ValueError, match="do not fit"):
        load_policy(tmp_path / "policy.pt")


@pytest.mark.parametrize("content", ["", "algorithm: [unclosed", "just a string", "algorithm: bsac\nnot_a_key: 1\n"])
def test_corrupt_config_is_one_clear_error_naming_the_file(tmp_path, recipe, finished_run, content):
    import shutil

    out = tmp_path / "run"
    shutil.copytree(finished_run, out)
    (out / "config.yaml").write_text(content)
    (out / "eval.json").unlink()
    with pytest.raises(ValueError, match="config.yaml"):
        recipe.main([f"run.resume={out}"])


def test_status_names_a_corrupt_eval_file(tmp_path):
    mod = load_recipe("grid_status", "grid_status_rel")
    cell = tmp_path / "c-2" / "bsac-s0"
    cell.mkdir(parents=True)
    (cell / "eval.json").write_text("{truncated")
    with pytest.raises(ValueError, match="eval.json"):
        mod.status(tmp_path, [0], ["c-2"], ["bsac"])


def test_files_follow_the_umask(tmp_path):
    from torchrl_teleop.experiment import atomic_write_json

    old = os.umask(0o022)
    try:
        atomic_write_json({"a": 1}, tmp_path / "a.json")
        os.umask(0o077)
        atomic_write_json({"a": 1}, tmp_path / "b.json")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "a.json").stat().st_mode) == 0o644
    assert stat.S_IMODE((tmp_path / "b.json").stat().st_mode) == 0o600
