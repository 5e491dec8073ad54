"""Each trap a newcomer met fails with a message that says the fix: evaluate.py on a
shipped name, a run folder, a checkpoint, a missing file, another task than the policy's;
DelayedJacobianController given a delay; an actor on a link it was not built for; an
unknown recipe key."""

import json
import shutil

import pytest
import torch
from _recipes import load_recipe

from torchrl_teleop.policies import pretrained
from torchrl_teleop.modules.controllers import DelayedJacobianController, PredictiveController
from torchrl_teleop.env_factory import DelayConfig, make_env
from torchrl_teleop.trainers.config import compose_config, validate


@pytest.fixture(scope="module")
def ev():
    return load_recipe("evaluate", "evaluate_newcomer")


def test_evaluate_takes_shipped_names(ev, capsys):
    res = ev.main(["bsac_d6", "--episodes", "1"])
    assert res["policy"].endswith("results/bsac_d6_policy.pt") and res["warnings"] == []
    assert ev.main(["--name", "sacas_d6", "--episodes", "1"])["algorithm"] == "sacas"
    with pytest.raises(ValueError, match=r"--name bsac_d7: not a shipped policy; allowed values: \['bsac_d6'"):
        ev.main(["--name", "bsac_d7"])


def test_evaluate_warns_when_the_task_is_not_the_training_task(ev, tmp_path, capsys):
    out = tmp_path / "o.json"
    res = ev.main(["bsac_d6", "--episodes", "1", "--obstacles", "1", "--json", str(out)])
    assert "trained with no obstacles and is evaluated with the obstacle task" in capsys.readouterr().err
    assert json.loads(out.read_text())["warnings"] == res["warnings"] and len(res["warnings"]) == 1
    assert "obstacles='side'" in ev.main(["bsac_d6_obstacles", "--episodes", "1", "--obstacles", "0"])["warnings"][0]
    assert "obstacles='beyond'" in ev.main(["bsac_d6_obstacles", "--episodes", "1", "--obstacle-layout", "beyond"])["warnings"][0]
    # Its own task: no warning.
    assert ev.main(["bsac_d6_obstacles", "--episodes", "1", "--obstacles", "1"])["warnings"] == []


def test_evaluate_points_a_checkpoint_or_a_run_folder_to_policy_pt(ev, tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    torch.save({"format": "torchrl-teleop-checkpoint/2", "frames": 10}, run / "checkpoint.pt")
    torch.save({"format": "torchrl-teleop-checkpoint/2", "frames": 10}, run / "renamed.pt")
    for name in ("checkpoint.pt", "renamed.pt"):
        with pytest.raises(ValueError, match=rf"is a training checkpoint, not a policy file: evaluate {run}/policy.pt"):
            ev.main([str(run / name)])
    with pytest.raises(ValueError, match="a folder without a policy.pt"):
        ev.main([str(run)])
    shutil.copy(pretrained.results_dir() / "mapping_d6_policy.pt", run / "policy.pt")
    assert ev.main([str(run), "--episodes", "1"])["algorithm"] == "mapping"
    assert "is a run folder: evaluating its policy.pt" in capsys.readouterr().out


def test_evaluate_a_missing_file_names_what_to_pass(ev, tmp_path):
    with pytest.raises(ValueError, match=r"no such policy file\. Pass a policy file .* or a shipped name: \['bsac_d6'"):
        ev.main([str(tmp_path / "policy.pt")])


def test_delayed_jacobian_given_a_delay_says_which_controller_takes_one():
    with pytest.raises(TypeError, match=r"not a delay.*PredictiveController\(DelayConfig\(delay\)\)"):
        DelayedJacobianController(6)
    DelayedJacobianController("observation")
    PredictiveController(DelayConfig(6))


def test_an_actor_on_another_link_says_so():
    actor = pretrained.load("bsac_d6").actor  # reads 56 values: K = 6
    env = make_env("bsac", DelayConfig(delay=4), num_envs=2, seed=0)  # x_t has 37 + 4 x 3 + 1 = 50
    with pytest.raises(ValueError, match=r"reads 'augmented' of size 56, got size 50: the env is not the one"):
        env.rollout(3, actor)


@pytest.mark.parametrize("override", ["+foo=1", "+optim.bar=2"])
def test_the_recipe_refuses_an_unknown_key(override):
    with pytest.raises(ValueError, match=r"unknown key"):
        validate(compose_config([override]))


def test_render_rollout_a_missing_policy_file_points_to_name(tmp_path, capsys):
    rr = load_recipe("render_rollout", "render_rollout_newcomer")
    with pytest.raises(SystemExit):
        rr.parse_args(["--policy", str(tmp_path / "bsac_d6"), "--out", str(tmp_path / "x.gif")])
    err = capsys.readouterr().err
    assert "no such file" in err and "a shipped policy goes by --name" in err
