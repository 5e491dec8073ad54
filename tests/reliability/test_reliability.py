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
from _recipes import load_recipe, small_run

ROOT = Path(__file__).resolve().parents[2]
RECIPE = ROOT / "recipes" / "bsac_freefloating.py"
SMALL = small_run("buffer.size=5000", "logger.train_every=50")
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
    total = 600
    rng = random.Random(0)
    # The kill lands 0-3 s after the first checkpoint. On a fast machine the run can finish inside
    # that window; that is no failure of resuming, so try again in a fresh folder with half the
    # longest wait, down to a kill as soon as the first checkpoint exists.
    for attempt, longest in enumerate((3.0, 1.5, 0.75, 0.0)):
        out = tmp_path / f"run{attempt}"
        args = [sys.executable, str(RECIPE), *SMALL, f"collector.total_frames={total}", f"run.out_dir={out}"]
        p = subprocess.Popen(args, cwd=tmp_path, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.time() + 300
        while not (out / "checkpoint.pt").exists() and time.time() < deadline and p.poll() is None:
            time.sleep(0.05)
        assert (out / "checkpoint.pt").exists(), "the run wrote no checkpoint"
        time.sleep(rng.uniform(0.0, longest))
        p.send_signal(signal.SIGKILL)
        p.wait()
        if not (out / "eval.json").exists():
            break
    assert not (out / "eval.json").exists(), "the run finished before every kill; lengthen it"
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
    total = 300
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


# A buffer that wraps within 200 frames: row r sits in slot r % 130, the write cursor at 70.
WRAPPED = [a for a in SMALL if not a.startswith("buffer.size=")] + ["buffer.size=130"]


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory, recipe):
    out = tmp_path_factory.mktemp("rel") / "run"
    recipe.main([*WRAPPED, "collector.total_frames=200", f"run.out_dir={out}"])
    return out


def _copy(finished_run, tmp_path, name="run", finished=False):
    import shutil

    out = tmp_path / name
    shutil.copytree(finished_run, out, symlinks=True)
    if not finished:
        (out / "eval.json").unlink()
    return out


def _tb_steps(logs: Path) -> dict:
    """``{tag: [steps]}`` over every tensorboard event file under ``logs``."""
    from tensorboard.backend.event_processing.event_file_loader import EventFileLoader

    steps = {}
    for f in sorted(logs.rglob("events.out.tfevents.*")):
        for ev in EventFileLoader(str(f)).Load():
            for v in ev.summary.value:
                steps.setdefault(v.tag, []).append(ev.step)
    return steps


@pytest.fixture(scope="module")
def resumed_run(tmp_path_factory, finished_run, recipe):
    """The 200-frame run resumed to 300 with tensorboard, after a killed process had logged
    a lost stretch (steps 250 and 300) that the checkpoint does not hold."""
    pytest.importorskip("tensorboard")
    from torch.utils.tensorboard import SummaryWriter

    tmp = tmp_path_factory.mktemp("resumed")
    out = _copy(finished_run, tmp)
    before = torch.load(out / "checkpoint.pt", weights_only=True)
    w = SummaryWriter(str(out / "logs" / "run"))
    for step in (250, 300):
        w.add_scalar("train/updates", -1.0, step)
    w.close()
    recipe.main([f"run.resume={out}", "collector.total_frames=300", "logger.backend=tensorboard"])
    return out, before, torch.load(out / "checkpoint.pt", weights_only=True)


def _rows_of(buffer: dict, key="belief") -> list:
    return [tuple(r) for r in buffer[key].tolist()]


def test_resume_evicts_the_oldest_rows_of_a_wrapped_buffer(resumed_run):
    """First in, first out across a resume: at 200 frames the buffer of 130 rows holds rows
    70..199 (slot r % 130); 100 more frames must evict rows 70..169 and keep 170..199."""
    out, before, after = resumed_run
    assert before["frames"] == 200 and after["frames"] == 300
    slots = _rows_of(before["buffer"])
    newest, older = slots[40:70], slots[70:] + slots[:40]  # rows 170..199; rows 70..169
    kept = set(_rows_of(after["buffer"]))
    assert len(kept) == 130
    assert sum(r in kept for r in newest) == 30, "rows collected just before the checkpoint were evicted"
    assert sum(r in kept for r in older) == 0, "older rows outlived newer ones"
    assert after["buffer_cursor"] == (70 + 100) % 130


def test_resume_rebuilds_the_logs_from_the_kept_rows(resumed_run):
    """The logger's files hold each step once, as the csv files do: the lost stretch a
    killed process logged is gone, the kept rows are there."""
    out, _, _ = resumed_run
    steps = _tb_steps(out / "logs")
    assert steps["train/updates"] == list(range(50, 301, 50))  # once each; not the stale 250 and 300
    assert steps["eval/eval_success"] == [100, 200, 300]
    assert _frames(out / "train_metrics.csv") == list(range(50, 301, 50))


def test_the_csv_backend_writes_one_metrics_tree(finished_run):
    import csv
    import json

    with open(finished_run / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["frames"]) for r in rows] == [100, 200]  # eval.every=100, to collector.total_frames=200
    assert all(0.0 <= float(r["eval_success"]) <= 1.0 and float(r["eval_steps"]) > 0 for r in rows)
    assert float(rows[-1]["updates"]) > 0 and rows[-1]["loss_qvalue"] not in ("", "nan")
    assert _frames(finished_run / "train_metrics.csv") == list(range(50, 201, 50))  # logger.train_every=50
    final = json.loads((finished_run / "eval.json").read_text())
    assert final["frames"] == 200 and final["updates"] == int(float(rows[-1]["updates"]))
    assert not (finished_run / "logs").exists()  # no second copy of the same scalars


def test_resume_on_a_finished_run_does_nothing(finished_run, tmp_path, recipe, capsys):
    out = _copy(finished_run, tmp_path, finished=True)
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file() and p.name != ".lock"}
    assert recipe.main([f"run.resume={out}"]) is None
    assert "finished" in capsys.readouterr().out
    assert {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file() and p.name != ".lock"} == before


def test_a_stray_file_in_snapshots_is_left_alone(finished_run, tmp_path, recipe):
    out = _copy(finished_run, tmp_path)
    (out / "snapshots" / "policy_final.pt").write_bytes(b"mine")
    (out / "snapshots" / "notes.txt").write_bytes(b"mine")
    assert recipe.main([f"run.resume={out}"])["frames"] == 200
    assert (out / "snapshots" / "policy_final.pt").read_bytes() == b"mine"
    assert (out / "snapshots" / "notes.txt").read_bytes() == b"mine"


@pytest.mark.parametrize("link", ["snapshots", "logs"])
@pytest.mark.parametrize("how", ["resume", "overwrite"])
def test_a_linked_run_subfolder_is_refused_and_nothing_outside_changes(finished_run, tmp_path, recipe, link, how):
    """A run deletes and writes files in snapshots/ and logs/; through a link that would
    happen outside the run folder. The folder is refused before anything is touched."""
    import shutil

    out = _copy(finished_run, tmp_path)
    outside = tmp_path / "outside"
    if link == "snapshots":
        shutil.move(out / "snapshots", outside)
    else:
        outside.mkdir()
    (outside / "policy_99999999.pt").write_bytes(b"not the run's")
    (out / link).symlink_to(outside, target_is_directory=True)
    before = sorted((p.name, p.read_bytes()) for p in outside.iterdir())
    args = [f"run.resume={out}"] if how == "resume" else [*WRAPPED, "collector.total_frames=200", f"run.out_dir={out}",
                                                             "run.if_exists=overwrite"]
    with pytest.raises(ValueError, match=f"{link} is a symbolic link"):
        recipe.main(args)
    assert sorted((p.name, p.read_bytes()) for p in outside.iterdir()) == before
    assert (out / "checkpoint.pt").exists()


@pytest.mark.parametrize("case", ["negative updates", "frames a float", "rng garbage", "buffer of the wrong width",
                                  "buffer missing a key", "buffer rows do not match frames", "loss of another network",
                                  "optimizer of another network", "buffer on the meta device", "cursor out of range"])
def test_a_crafted_checkpoint_is_refused_before_training(finished_run, tmp_path, recipe, case):
    """Every part of a checkpoint is checked against the run before anything is written:
    one ValueError naming checkpoint.pt, never a TypeError at the first update."""
    out = _copy(finished_run, tmp_path)
    ck = torch.load(out / "checkpoint.pt", weights_only=True)
    buf = ck["buffer"]
    if case == "negative updates":
        ck["updates"] = -5
    elif case == "frames a float":
        ck["frames"] = 200.5
    elif case == "rng garbage":
        ck["torch_rng"] = torch.zeros(7, dtype=torch.uint8)
    elif case == "buffer of the wrong width":
        buf["belief"] = buf["belief"][:, :30].clone()
    elif case == "buffer missing a key":
        buf.pop("belief")
    elif case == "buffer rows do not match frames":
        ck["buffer"] = {k: v[:50] for k, v in buf.items() if not isinstance(v, dict)}
        ck["buffer"]["next"] = {k: v[:50] for k, v in buf["next"].items()}
    elif case == "loss of another network":
        name = next(k for k, v in ck["loss"].items() if v.ndim == 2)
        ck["loss"][name] = torch.zeros(3, 3)
    elif case == "optimizer of another network":
        st = next(iter(ck["optimizer"]["state"].values()))
        st["exp_avg"] = torch.zeros(2, 2)
    elif case == "buffer on the meta device":
        buf["belief"] = torch.empty(buf["belief"].shape, device="meta")
    else:
        ck["buffer_cursor"] = 999
    torch.save(ck, out / "checkpoint.pt")
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file() and p.name != ".lock"}
    with pytest.raises(ValueError, match="checkpoint.pt"):
        recipe.main([f"run.resume={out}", "collector.total_frames=300"])
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file() and p.name != ".lock"} == before


@pytest.mark.parametrize("key,value", [("buffer.size", 10**12), ("network.hidden", 10**7)])
def test_a_run_config_cannot_force_a_huge_allocation(finished_run, tmp_path, recipe, key, value):
    """Sizes read from config.yaml are checked against the machine's memory before the
    buffer or the networks are allocated."""
    from omegaconf import OmegaConf

    out = _copy(finished_run, tmp_path)
    cfg = OmegaConf.load(out / "config.yaml")
    OmegaConf.update(cfg, key, value)
    (out / "config.yaml").write_text(OmegaConf.to_yaml(cfg))
    with pytest.raises(ValueError, match=f"{key}={value} needs about .* GiB, more than"):
        recipe.main([f"run.resume={out}"])


def test_a_resume_cannot_change_run_threads(finished_run, tmp_path, recipe):
    out = _copy(finished_run, tmp_path)
    with pytest.raises(ValueError, match=r"cannot change \['run.threads'\]"):
        recipe.main([f"run.resume={out}", "run.threads=2"])
    with pytest.raises(ValueError, match="run.threads"):
        recipe.main([f"run.resume={out}", "run.threads=100000"])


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
    from torchrl_teleop.policies import load_policy

    pol = tmp_path / "policy.pt"
    pol.write_bytes((finished_run / "policy.pt").read_bytes()[:300] if content == "truncated" else content)
    with pytest.raises(ValueError, match="policy.pt"):
        load_policy(pol)


def test_a_policy_whose_weights_do_not_fit_its_metadata_is_refused(tmp_path, finished_run):
    from torchrl_teleop.policies import load_policy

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
    mod = load_recipe("paper/grid_status", "grid_status_rel")
    cell = tmp_path / "c-2" / "bsac-s0"
    cell.mkdir(parents=True)
    (cell / "eval.json").write_text("{truncated")
    with pytest.raises(ValueError, match="eval.json"):
        mod.status(tmp_path, [0], ["c-2"], ["bsac"])


def test_files_follow_the_umask(tmp_path):
    from torchrl_teleop.files import atomic_write_json

    old = os.umask(0o022)
    try:
        atomic_write_json({"a": 1}, tmp_path / "a.json")
        os.umask(0o077)
        atomic_write_json({"a": 1}, tmp_path / "b.json")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "a.json").stat().st_mode) == 0o644
    assert stat.S_IMODE((tmp_path / "b.json").stat().st_mode) == 0o600


@pytest.mark.slow
def test_a_grid_whose_launcher_dies_leaves_no_training_behind(tmp_path):
    """kill -9 of a grid's launching process ends its joblib workers too: nothing keeps
    training or holding the cell's lock, so an immediate rerun resumes the cell."""
    from torchrl_teleop.trainers.run_folder import RunLock

    cell = tmp_path / "grid" / "c-2" / "bsac-s0"
    cmd = [sys.executable, str(RECIPE), "-m", "+grid=fig5", f"run.root={tmp_path / 'grid'}", *SMALL,
           "collector.total_frames=100000", "seed=0", "delay=c-2", "algorithm=bsac"]
    p = subprocess.Popen(cmd, cwd=tmp_path, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                         start_new_session=True)
    try:
        deadline = time.time() + 300  # config.yaml is written once the worker holds the lock and has built the run
        while not (cell / "config.yaml").exists() and time.time() < deadline and p.poll() is None:
            time.sleep(0.2)
        assert (cell / "config.yaml").exists(), "the grid's cell never started"
        assert not RunLock(cell).acquire()  # a worker trains it
        p.send_signal(signal.SIGKILL)
        p.wait()
        lock = RunLock(cell)
        deadline = time.time() + 15
        while not lock.acquire() and time.time() < deadline:
            time.sleep(0.2)
        assert lock.acquired, "a worker of the dead launcher still trains the cell and holds its lock"
        lock.release()
    finally:
        try:
            os.killpg(p.pid, signal.SIGKILL)  # whatever of this grid is left
        except ProcessLookupError:
            pass
