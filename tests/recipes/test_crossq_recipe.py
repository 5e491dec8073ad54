"""optim.crossq, optim.actor_every and optim.adam_beta1 in the recipe: a CrossQ training
keeps its batch statistics and its policy delay's phase across a resume and never moves
the target copy; the options are refused where they do not apply."""

import math

import pytest
import torch
from _recipes import load_recipe, small_run

CROSSQ = small_run("optim.crossq=true", "optim.actor_every=3", "optim.adam_beta1=0.5")


@pytest.fixture(scope="module")
def recipe():
    return load_recipe("bsac_freefloating", "bsac_freefloating_crossq")


def test_crossq_training_and_resume(tmp_path, recipe):
    out = tmp_path / "run"
    recipe.main([*CROSSQ, "collector.total_frames=200", f"run.out_dir={out}"])
    first = torch.load(out / "checkpoint.pt", weights_only=True)
    recipe.main([*CROSSQ, "collector.total_frames=300", f"run.resume={out}"])
    ckpt = torch.load(out / "checkpoint.pt", weights_only=True)
    loss, loss0 = ckpt["loss"], first["loss"]
    # the running statistics are part of the loss's state and keep moving
    assert "qvalue_network.bn_mean0" in loss and not torch.equal(loss["qvalue_network.bn_mean0"], loss0["qvalue_network.bn_mean0"])
    assert loss0["qvalue_network.bn_var1"].abs().sum() > 0
    # no target network: the target copy never moves while the online critic does
    targets = [k for k in loss if k.startswith("target_qvalue_network_params") and "weight" in k]
    assert targets and all(torch.equal(loss[k], loss0[k]) for k in targets)
    assert not torch.equal(loss["qvalue_network.weight0"], loss0["qvalue_network.weight0"])
    # the policy delay's phase runs on across the resume: the actor stepped on every third update
    opt = ckpt["optimizer"]
    groups = {g["name"]: g for g in opt["param_groups"]}
    assert groups["critic"]["betas"] == (0.5, 0.999) or list(groups["critic"]["betas"]) == [0.5, 0.999]
    actor_steps = float(opt["state"][groups["actor"]["params"][0]]["step"])
    critic_steps = float(opt["state"][groups["critic"]["params"][0]]["step"])
    assert critic_steps == ckpt["updates"] and actor_steps == math.ceil(ckpt["updates"] / 3)


@pytest.mark.parametrize("overrides, match", [
    (["optim.crossq=true", "algorithm=adsac"], "optim.crossq"),
    (["optim.actor_every=2", "algorithm=vdpo"], "optim.actor_every"),
    (["optim.actor_every=0"], "optim.actor_every"),
    (["optim.crossq=true", "network.layer_norm=true"], "network.layer_norm"),
    (["optim.adam_beta1=1.0"], "optim.adam_beta1"),
])
def test_crossq_options_refused_where_they_do_not_apply(tmp_path, recipe, overrides, match):
    with pytest.raises(ValueError, match=match):
        recipe.main([*small_run(*overrides), f"run.out_dir={tmp_path / 'x'}"])


def test_the_defaults_keep_the_target_critic():
    from torchrl_teleop.trainers.config import compose_config

    cfg = compose_config([])
    assert (cfg.optim.crossq, cfg.optim.actor_every, cfg.optim.adam_beta1) == (False, 1, 0.9)


def test_the_crossq_preset_is_the_benchmarks_variant():
    """+preset=crossq trains what docs/benchmarks.md measured as "crossq_polyak" (CrossQ with the
    Polyak-averaged actor), and +preset=paper the recipe's defaults."""
    from _recipes import load_benchmark
    from torchrl_teleop.trainers.config import compose_config, validate

    VARIANTS = load_benchmark("training_efficiency").VARIANTS

    preset = validate(compose_config(["+preset=crossq"]))
    variant = validate(compose_config(VARIANTS["crossq_polyak"]))
    assert preset == variant
    assert preset.optim.crossq and preset.optim.actor_polyak == 0.999 and preset.collector.total_frames == 40000
    assert validate(compose_config(["+preset=paper"])) == validate(compose_config([]))
