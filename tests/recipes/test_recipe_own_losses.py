"""AD-SAC and VDPO through the training recipe: the same run folder, checkpoint, resume and
policy file as BSAC, with their own loss terms logged."""

from __future__ import annotations

import csv

import pytest
import torch
from _recipes import load_recipe, small_run
from torchrl_teleop.scenarios import HELD_OUT_SEED

from torchrl_teleop.env_factory import DelayConfig

from torchrl_teleop.evaluation import evaluate

from torchrl_teleop.policies import load_policy
from torchrl_teleop.objectives import ADSACLoss, VDPOLoss
from torchrl_teleop.trainers.config import compose_config, validate

SMALL = small_run("eval.every=150", "buffer.size=2000", "delay=c-4")


@pytest.fixture(scope="module")
def recipe():
    return load_recipe("bsac_freefloating")


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("algorithm,terms", [("adsac", ("loss_actor", "loss_aux_actor", "loss_aux_alpha")),
                                             ("vdpo", ("loss_bc", "loss_belief", "loss_reference_actor"))])
def test_trains_resumes_and_ships_a_policy(tmp_path, recipe, algorithm, terms):
    out = tmp_path / algorithm
    final = recipe.main([f"algorithm={algorithm}", "collector.total_frames=300", f"run.out_dir={out}", *SMALL])
    assert final["frames"] == 300 and final["updates"] == 250
    rows = _rows(out / "train_metrics.csv")
    assert [int(r["frames"]) for r in rows] == [100, 200, 300]
    for t in (*terms, "loss_qvalue", "alpha"):
        assert rows[-1][t] not in ("", "nan"), t
    # the checkpoint holds the whole loss: both actors, the critics, the targets
    ckpt = torch.load(out / "checkpoint.pt", weights_only=True)
    cls = {"adsac": ADSACLoss, "vdpo": VDPOLoss}[algorithm]
    assert set(ckpt["loss"]) == set(recipe_loss_keys(cls))
    final2 = recipe.main([f"run.resume={out}", "collector.total_frames=400"])
    assert final2["frames"] == 400 and final2["updates"] == 350
    assert [int(r["frames"]) for r in _rows(out / "metrics.csv")] == [150, 300, 400]
    # the policy that acted is the augmented-state actor, a plain policy file
    actor, meta = load_policy(out / "policy.pt")
    assert meta["algorithm"] == algorithm and meta["in_dim"] == 37 + 4 * 3 + 1
    res = evaluate(actor, DelayConfig(delay=4), algorithm, episodes=2, seed=HELD_OUT_SEED, meta=meta, env_kwargs=meta["env_kwargs"])
    assert res["success_rate"] == final2["success_rate"] and res["steps_mean"] == final2["steps_mean"]


def recipe_loss_keys(cls):
    """The state-dict keys of a freshly built loss of the recipe's shapes (c-4, hidden 32)."""
    from torchrl.data import Bounded

    from torchrl_teleop.modules import make_actor, make_critic

    spec = Bounded(-0.5 * torch.ones(3), 0.5 * torch.ones(3), (3,))
    loss = cls(make_actor("augmented", 50, spec, hidden=(32, 32)), make_actor("belief", 37, spec, hidden=(32, 32)),
               make_critic(37, 3, hidden=(32, 32)), action_spec=spec)
    return loss.state_dict().keys()


def test_the_algorithm_list_names_the_new_losses():
    assert validate(compose_config(["algorithm=vdpo"])).algorithm == "vdpo"
    with pytest.raises(ValueError, match="adsac.*vdpo"):
        validate(compose_config(["algorithm=ppo"]))


def test_vdpo_reference_policy_is_exported_from_the_checkpoint(tmp_path, recipe, monkeypatch):
    """The reference actor of the checkpoint becomes a delay-free "sac" policy file with the same
    weights, evaluated undelayed by recipes/evaluate.py --reference; other runs are refused."""
    from torchrl_teleop.trainers.checkpoint import export_reference_policy

    out = tmp_path / "vdpo"
    recipe.main(["algorithm=vdpo", "collector.total_frames=200", f"run.out_dir={out}", *SMALL])
    path = export_reference_policy(out / "checkpoint.pt")
    assert path == out / "reference_policy.pt"
    actor, meta = load_policy(path)
    assert meta["algorithm"] == "sac" and meta["in_dim"] == 37 and meta["reference_of"] == "vdpo"
    assert meta["delay"]["delay"] == 0 and meta["frames"] == 200
    ckpt = torch.load(out / "checkpoint.pt", weights_only=True)["loss"]
    ref = {k.removeprefix("reference_sac.actor_network."): v for k, v in ckpt.items()
           if k.startswith("reference_sac.actor_network.")}
    got = actor.state_dict()
    assert set(got) == set(ref) and all(torch.equal(got[k], ref[k]) for k in ref)
    # ... and not the delayed actor's weights (a wrong prefix would still load: both are 2x32 MLPs)
    delayed = load_policy(out / "policy.pt")[0].state_dict()
    assert not torch.equal(next(iter(delayed.values())), next(iter(got.values())))
    evaluate_recipe = load_recipe("evaluate")
    res = evaluate_recipe.main([str(out), "--reference", "--episodes", "2", "--seed", str(HELD_OUT_SEED)])
    assert res["algorithm"] == "sac" and res["delay"] is None and res["policy"] == str(path)
    direct = evaluate(actor, DelayConfig(0), "sac", episodes=2, seed=HELD_OUT_SEED, env_kwargs=meta["env_kwargs"])
    assert res["success_rate"] == direct["success_rate"] and res["steps_mean"] == direct["steps_mean"]
    # a run folder one may not write to: the file goes elsewhere, the folder is left as it was
    path.unlink()
    monkeypatch.setattr(evaluate_recipe.os, "access", lambda p, mode: False)
    again = evaluate_recipe.main([str(out), "--reference", "--episodes", "2", "--seed", str(HELD_OUT_SEED)])
    monkeypatch.undo()
    assert not path.exists() and again["policy"].endswith("reference_policy.pt") and again["policy"] != str(path)
    assert again["success_rate"] == res["success_rate"] and again["steps_mean"] == res["steps_mean"]
    bsac = tmp_path / "bsac"
    recipe.main(["algorithm=bsac", "collector.total_frames=150", f"run.out_dir={bsac}", *SMALL])
    with pytest.raises(ValueError, match=r"run=.*'bsac'.*allowed values: \['vdpo'\]"):
        export_reference_policy(bsac)
    with pytest.raises(ValueError, match="no policy.pt"):
        export_reference_policy(tmp_path)
    (bsac / "checkpoint.pt").unlink()  # a finished run without its checkpoint: still named for what it is
    with pytest.raises(ValueError, match="'bsac'"):
        export_reference_policy(bsac)
    (out / "checkpoint.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="checkpoint.pt is not a readable training checkpoint"):
        export_reference_policy(out)
    (out / "checkpoint.pt").unlink()
    with pytest.raises(ValueError, match="no checkpoint.pt"):
        export_reference_policy(out)
