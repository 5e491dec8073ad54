"""The recipe end to end on a few hundred frames: log, checkpoint, resume, policy,
evaluation, and the run folder's rules (refuse, skip, resume, overwrite)."""

import csv
import json
import pickle
import shutil
from pathlib import Path

import pytest
import torch
from _recipes import load_recipe, small_run
from torchrl_teleop.scenarios import HELD_OUT_SEED

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def recipe():
    return load_recipe("bsac_freefloating")


@pytest.fixture(scope="module")
def evaluate_script():
    return load_recipe("evaluate")


SMALL = small_run("eval.every=150", "eval.final_episodes=3", "buffer.size=2000")


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("algorithm", ["bsac", "mapping"])
def test_recipe_trains_resumes_and_evaluates(tmp_path, algorithm, recipe, evaluate_script, capsys):
    out = tmp_path / "run"
    final = recipe.main([f"algorithm={algorithm}", "collector.total_frames=300", f"run.out_dir={out}", *SMALL])
    assert final["frames"] == 300 and final["episodes"] == 3 and final["seed"] == HELD_OUT_SEED
    rows = _rows(out / "metrics.csv")
    assert [int(r["frames"]) for r in rows] == [150, 300]
    for key in ("eval_success", "loss_qvalue", "loss_actor", "alpha", "fps", "ups"):
        assert rows[-1][key] != ""
    assert [int(r["frames"]) for r in _rows(out / "train_metrics.csv")] == [100, 200, 300]
    ckpt = torch.load(out / "checkpoint.pt", weights_only=True)
    assert ckpt["frames"] == 300 and ckpt["buffer"]["next"]["reward"].shape[0] == 300
    # Updates start with the batch that completes init_random_frames (frames 51-100):
    # 5 batches of 50 frames at UTD 1.
    assert ckpt["updates"] == 250
    assert json.loads((out / "eval.json").read_text())["frames"] == 300
    assert (out / "policy_best.pt").exists() and (out / "config.yaml").exists()
    assert sorted(p.name for p in (out / "snapshots").glob("*.pt")) == ["policy_00000150.pt", "policy_00000300.pt"]

    # Resume: continues from the checkpoint (frames, updates, buffer, metrics), not from zero.
    final2 = recipe.main([f"run.resume={out}", "collector.total_frames=400"])
    assert final2["frames"] == 400 and final2["updates"] == 350
    assert [int(r["frames"]) for r in _rows(out / "metrics.csv")] == [150, 300, 400]
    assert torch.load(out / "checkpoint.pt", weights_only=True)["buffer"]["next"]["reward"].shape[0] == 400

    # Evaluate the final policy under the delay stored with it.
    capsys.readouterr()
    res = evaluate_script.main([str(out / "policy.pt"), "--episodes", "4", "--seed", "5", "--json", str(tmp_path / "ev.json")])
    printed = capsys.readouterr().out
    assert "success rate" in printed and "average steps" in printed
    stored = json.loads((tmp_path / "ev.json").read_text())
    assert stored["episodes"] == 4 and stored["seed"] == 5 and stored["algorithm"] == algorithm
    assert stored["delay"]["delay"] == 6 and stored["delay"]["obs_delay"] == 3
    assert 0.0 <= stored["success_rate"] <= 1.0 and stored["success_rate"] == res["success_rate"]
    again = evaluate_script.main([str(out / "policy.pt"), "--episodes", "4", "--seed", "5"])
    assert again["steps_mean"] == res["steps_mean"]
    other = evaluate_script.main([str(out / "policy.pt"), "--episodes", "2", "--seed", "5", "--obs-delay", "1"])
    assert other["delay"]["obs_delay"] == 1 and other["delay"]["delay"] == 6


@pytest.mark.parametrize(
    "overrides,name",
    [
        (["algorithm=ppo"], "algorithm"),
        (["logger.backend=carrier-pigeon"], "logger.backend"),
        (["env.num_envs=3", "collector.frames_per_batch=100"], "frames_per_batch"),
        (["delay.total=-1"], "delay"),
        (["delay.total=4", "delay.obs=5"], "obs_delay"),
        (["run.device=tpu"], "run.device"),
        (["env.obstacles=true", "env.c_obs=5"], "env.c_obs"),
        (["env.c_obs=nan"], "env.c_obs"),
        (["env.obstacles=true", "env.obstacle_layout=ring"], "env.obstacle_layout"),
        (["env.max_episode_steps=0"], "env.max_episode_steps"),
        (["env.w_time=nan"], "env.w_time"),
        (["env.name=gym", "env.id=Pendulum-v1", "env.w_time=-1"], "env.w_time"),
        (["env.name=gym", "env.id=Pendulum-v1", "env.max_episode_steps=50"], "env.kwargs.max_episode_steps"),
        (["optim.utd=nan"], "optim.utd"),
        (["optim.lr=nan"], "optim.lr"),
        (["optim.gamma=1.5"], "optim.gamma"),
        (["run.if_exists=sometimes"], "run.if_exists"),
        (["collector.total_frames=200", "optim.batch_size=256", "collector.init_random_frames=0"], "no gradient update"),
    ],
)
def test_recipe_rejects_bad_config(overrides, name, tmp_path, recipe):
    out = tmp_path / "x"
    base = ["collector.total_frames=10000", f"run.out_dir={out}"]
    with pytest.raises(ValueError, match=name):
        recipe.main([*base, *overrides])
    assert not out.exists() or not any(out.iterdir())  # nothing written


def test_an_existing_run_is_never_overwritten_without_a_flag(tmp_path, recipe):
    out = tmp_path / "run"
    args = ["collector.total_frames=150", f"run.out_dir={out}", *SMALL]
    recipe.main(args)
    before = (out / "eval.json").read_bytes()
    with pytest.raises(FileExistsError, match="run.if_exists"):
        recipe.main(args)
    assert (out / "eval.json").read_bytes() == before
    # resume: a finished run is skipped, untouched.
    assert recipe.main([*args, "run.if_exists=resume"]) is None
    assert (out / "eval.json").read_bytes() == before
    # ... but not one of another configuration, which would mix two runs in one folder.
    with pytest.raises(ValueError, match="another configuration"):
        recipe.main([*args, "run.if_exists=resume", "optim.lr=0.001"])
    # overwrite: starts again; the old snapshots and logs go with the old run.
    (out / "snapshots" / "policy_00099999.pt").write_bytes(b"old")
    (out / "logs" / "old").mkdir(parents=True)
    (out / "logs" / "old" / "events.out.tfevents.0").write_bytes(b"old")
    recipe.main([*args, "run.if_exists=overwrite", "seed=3"])
    assert not (out / "snapshots" / "policy_00099999.pt").exists()
    assert not (out / "logs").exists()
    assert json.loads((out / "eval.json").read_text())["config"]["seed"] == 3


def test_resume_dir_means_dir_even_when_moved(tmp_path, recipe):
    out = tmp_path / "run"
    recipe.main(["collector.total_frames=200", f"run.out_dir={out}", *SMALL])
    moved = tmp_path / "moved"
    shutil.copytree(out, moved)
    (moved / "eval.json").unlink()
    final = recipe.main([f"run.resume={moved}", "collector.total_frames=300"])
    assert final["frames"] == 300 and final["updates"] == 250  # continued, not restarted
    assert json.loads((out / "eval.json").read_text())["frames"] == 200  # the original is untouched
    from omegaconf import OmegaConf

    assert OmegaConf.load(moved / "config.yaml").run.out_dir == str(moved)


def test_resume_cuts_metrics_and_snapshots_back_to_the_checkpoint(tmp_path, recipe):
    out = tmp_path / "run"
    recipe.main(["collector.total_frames=300", f"run.out_dir={out}", *SMALL, "run.checkpoint_every=200"])
    # Pretend a kill after the 300-frame evaluation but with the checkpoint of 200 frames.
    ckpt = torch.load(out / "checkpoint.pt", weights_only=True)
    assert ckpt["frames"] == 300
    recipe.main(["collector.total_frames=200", f"run.out_dir={tmp_path / 'ref'}", *SMALL, "run.checkpoint_every=200"])
    shutil.copy(tmp_path / "ref" / "checkpoint.pt", out / "checkpoint.pt")
    (out / "eval.json").unlink()
    from torchrl_teleop.policies import load_policy

    assert load_policy(out / "policy_best.pt")[1]["frames"] == 300  # from the stretch the checkpoint lost
    recipe.main([f"run.resume={out}", "collector.total_frames=200"])  # no frames to add: the final evaluation only
    assert [int(r["frames"]) for r in _rows(out / "metrics.csv")] == [150]
    assert load_policy(out / "policy_best.pt")[1]["frames"] == 150  # the best of the kept evaluations
    recipe.main([f"run.resume={out}", "collector.total_frames=300"])
    frames = [int(r["frames"]) for r in _rows(out / "metrics.csv")]
    assert frames == [150, 300]  # the 300 row of the lost stretch is replaced, not duplicated
    assert [int(r["frames"]) for r in _rows(out / "train_metrics.csv")] == [100, 200, 300]
    assert sorted(p.name for p in (out / "snapshots").glob("*.pt")) == ["policy_00000150.pt", "policy_00000300.pt"]


@pytest.fixture(scope="module")
def partial_run(tmp_path_factory, recipe):
    """A run killed after its 200-frame checkpoint (its eval.json removed), trained once."""
    out = tmp_path_factory.mktemp("partial") / "run"
    recipe.main(["collector.total_frames=200", f"run.out_dir={out}", *SMALL])
    (out / "eval.json").unlink()
    return out


@pytest.mark.parametrize("override", ["network.hidden=64", "algorithm=sac", "optim.lr=nan", "delay=c-8"])
def test_a_refused_resume_writes_nothing(tmp_path, recipe, partial_run, override):
    import shutil

    out = tmp_path / "run"
    shutil.copytree(partial_run, out)  # each case refuses, then resumes, its own copy
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    with pytest.raises(ValueError):
        recipe.main([f"run.resume={out}", override])
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before
    assert recipe.main([f"run.resume={out}", "collector.total_frames=250"])["frames"] == 250  # still resumable


def test_resume_without_checkpoint_is_an_error(tmp_path, recipe):
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="no checkpoint.pt"):
        recipe.main([f"run.resume={tmp_path / 'empty'}"])


def test_recipe_obstacle_task_uses_c_obs(tmp_path, recipe):
    """env.c_obs and env.w_time reach the training env's reward and are stored with the policy."""
    out = tmp_path / "obs"
    recipe.main(["env.obstacles=true", "env.c_obs=-7", "env.w_time=-0.5", "collector.total_frames=150",
                 f"run.out_dir={out}", *SMALL])
    from torchrl_teleop.policies import load_policy

    rows = _rows(out / "metrics.csv")
    assert 0.0 <= float(rows[-1]["eval_collision"]) <= 1.0
    _, loaded = load_policy(out / "policy.pt")
    assert loaded["env_kwargs"] == {"obstacles": "side", "C_obs": -7.0, "max_episode_steps": 50, "w_time": -0.5}  # the task as trained


class _Boom:
    def __reduce__(self):
        return (Path.touch, (Path(_Boom.target),))


def test_a_crafted_policy_or_checkpoint_is_refused_without_running_it(tmp_path, recipe, evaluate_script):
    _Boom.target = str(tmp_path / "pwned")
    for name in ("policy.pt", "checkpoint.pt"):
        with open(tmp_path / name, "wb") as f:
            pickle.dump({"format": "torchrl-teleop-policy/1", "x": _Boom()}, f)
    with pytest.raises(ValueError, match="policy.pt"):
        evaluate_script.main([str(tmp_path / "policy.pt"), "--episodes", "1"])
    from torchrl_teleop.trainers.checkpoint import load_checkpoint

    with pytest.raises(ValueError, match="checkpoint.pt"):
        load_checkpoint(tmp_path / "checkpoint.pt")
    assert not (tmp_path / "pwned").exists()


def test_evaluate_refuses_a_link_the_history_cannot_cover_before_any_episode(evaluate_script, tmp_path):
    with pytest.raises(ValueError, match=r"K=6.*delay.history"):
        evaluate_script.main([str(ROOT / "results" / "bsac_d6_policy.pt"), "--delay", "8", "--episodes", "2"])
    with pytest.raises(ValueError, match="--json"):
        evaluate_script.main([str(ROOT / "results" / "bsac_d6_policy.pt"), "--json", str(tmp_path / "no" / "such" / "x.json")])


def test_evaluate_records_the_link_a_delay_free_policy_ran_under(evaluate_script, tmp_path):
    pol = str(ROOT / "results" / "sac_d6_policy.pt")
    assert evaluate_script.main([pol, "--episodes", "2"])["delay"] is None
    res = evaluate_script.main([pol, "--episodes", "2", "--delay", "4"])
    assert res["delay"]["delay"] == 4 and res["delay"]["obs_delay"] == 2


@pytest.mark.parametrize("backend", ["csv", "wandb", "tensorboard"])
def test_recipe_logs_through_torchrl_loggers(tmp_path, recipe, backend):
    if backend == "tensorboard":
        pytest.importorskip("tensorboard")
    out = tmp_path / "run"
    recipe.main([f"logger.backend={backend}", "collector.total_frames=150", f"run.out_dir={out}", *SMALL])
    logs = out / "logs"
    if backend == "csv":
        # One metrics tree per run: the csv backend is metrics.csv and train_metrics.csv.
        assert _rows(out / "metrics.csv")[-1]["eval_success"] != "" and _rows(out / "train_metrics.csv")
        assert not logs.exists()
    elif backend == "wandb":
        assert list(logs.glob("wandb/offline-run-*"))  # offline by default, no prompt; inside logs/
        assert sorted(p.name for p in out.iterdir() if p.is_dir()) == ["logs", "snapshots"]  # no <run>/wandb
    else:
        assert list(logs.rglob("events.out.tfevents.*"))


def test_init_policy_starts_the_actor_from_a_policy_file(tmp_path, recipe):
    from torchrl_teleop.policies import load_policy

    src = ROOT / "results" / "bsac_d6_policy.pt"
    with pytest.raises(ValueError, match="run.init_policy"):
        recipe.main([f"run.init_policy={src}", "collector.total_frames=150", f"run.out_dir={tmp_path / 'a'}", *SMALL])
    out = tmp_path / "b"
    recipe.main([f"run.init_policy={src}", "optim.lr=1e-12", "collector.total_frames=150", f"run.out_dir={out}",
                 *SMALL, "network.hidden=256"])
    a, _ = load_policy(src)
    b, _ = load_policy(out / "policy.pt")
    for (k, x), (_, y) in zip(a.state_dict().items(), b.state_dict().items()):
        torch.testing.assert_close(x, y, atol=1e-6, rtol=0, msg=k)
    with pytest.raises(ValueError, match="init_policy"):
        recipe.main([f"run.init_policy={tmp_path / 'none.pt'}", f"run.out_dir={tmp_path / 'c'}"])
    with pytest.raises(ValueError, match="terminate_on_collision"):
        recipe.main(["env.terminate_on_collision=true", f"run.out_dir={tmp_path / 'd'}"])


def test_evaluate_terminate_on_collision_flag(tmp_path, evaluate_script):
    """--terminate-on-collision 0/1 overrides how the policy was trained; without obstacles it is refused."""
    from torchrl_teleop.envs import OBS_DIM, FreeFloatingEnv
    from torchrl_teleop.env_factory import DelayConfig
    from torchrl_teleop.policies import save_policy
    from torchrl_teleop.modules import make_actor

    torch.manual_seed(0)
    in_dim = OBS_DIM["free-floating"] + 6 * 3 + 1
    actor = make_actor("augmented", in_dim, FreeFloatingEnv().action_spec, hidden=(8, 8))
    path = tmp_path / "policy.pt"
    save_policy(path, actor, algorithm="bsac", delay=DelayConfig(6), hidden=(8, 8), in_dim=in_dim,
                extra={"env_kwargs": {"obstacles": "side", "C_obs": -1.0, "terminate_on_collision": True}})
    seen, steps = {}, {}
    for flag in (None, "0", "1"):
        out = tmp_path / f"{flag}.json"
        evaluate_script.main([str(path), "--episodes", "2", "--json", str(out)] + ([] if flag is None else ["--terminate-on-collision", flag]))
        res = json.loads(out.read_text())
        seen[flag] = res["env_kwargs"]
        steps[flag] = res["steps_mean"]
    assert seen[None].get("terminate_on_collision") is True and seen["1"] == seen[None]
    assert steps["0"] > steps["1"] == steps[None]  # this policy touches a sphere: the episode ends there, or goes on
    assert "terminate_on_collision" not in seen["0"] and seen["0"]["obstacles"] == "side"
    out = tmp_path / "free.json"
    evaluate_script.main([str(path), "--episodes", "2", "--obstacles", "0", "--json", str(out)])
    kw = json.loads(out.read_text())["env_kwargs"]
    assert not kw.get("obstacles") and "terminate_on_collision" not in kw
    with pytest.raises(ValueError, match="--terminate-on-collision needs the obstacle task"):
        evaluate_script.main([str(path), "--episodes", "2", "--obstacles", "0", "--terminate-on-collision", "1"])

