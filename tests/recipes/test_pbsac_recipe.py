"""algorithm=pbsac in the recipe: predictive BSAC trains on FreeFloating, its policy reads x_t with
the nominal-model forecast appended, and the evaluators rebuild that input from the policy file."""

import pytest
import torch
from _recipes import load_recipe, small_run

from torchrl_teleop.env_factory import DelayConfig

from torchrl_teleop.evaluation import evaluate

from torchrl_teleop.policies import load_policy


@pytest.fixture(scope="module")
def recipe():
    return load_recipe("bsac_freefloating", "bsac_freefloating_pbsac")


def test_pbsac_trains_and_its_policy_is_evaluated_with_the_forecast(tmp_path, recipe):
    out = tmp_path / "pbsac"
    recipe.main([*small_run("algorithm=pbsac", "delay=c-4"), "collector.total_frames=200", f"run.out_dir={out}"])
    actor, meta = load_policy(out / "policy.pt")
    assert meta["algorithm"] == "pbsac"
    assert meta["in_dim"] == 37 + 4 * 3 + 1 + 37  # x_t (K = 4) and the 37-value forecast
    ckpt = torch.load(out / "checkpoint.pt", weights_only=True)
    assert ckpt["updates"] > 0
    res = evaluate(actor, DelayConfig(**meta["delay"]), "pbsac", episodes=2, seed=5, meta=meta)
    assert 0.0 <= res["success_rate"] <= 1.0 and res["steps_mean"] > 0
    with pytest.raises(ValueError, match="reads .augmented. of size 87, got size 50"):  # BSAC's env lacks the forecast
        evaluate(actor, DelayConfig(**meta["delay"]), "bsac", episodes=1, seed=5, meta=meta)
    # the live link builds x_t without the forecast: refused by name, not a shape error mid-episode
    from torchrl_teleop.link import LinkConfig
    from torchrl_teleop.link.agent import make_controller

    with pytest.raises(ValueError, match="predictive BSAC policy .* the live link's state builder does not compute"):
        make_controller(str(out / "policy.pt"), LinkConfig.named("c-4"))


def test_pbsac_needs_freefloating(tmp_path, recipe):
    with pytest.raises(ValueError, match="algorithm=pbsac forecasts with a model of the FreeFloating robot; env.name=gym"):
        recipe.main([*small_run("algorithm=pbsac", "env.name=gym", "env.id=Pendulum-v1"), f"run.out_dir={tmp_path / 'g'}"])


def test_rbsac_trains_and_its_policy_is_rebuilt_as_a_residual_actor(tmp_path, recipe):
    from torchrl_teleop.modules import ResidualBox

    out = tmp_path / "rbsac"
    recipe.main([*small_run("algorithm=rbsac", "delay=c-4"), "collector.total_frames=200", f"run.out_dir={out}"])
    actor, meta = load_policy(out / "policy.pt")
    assert meta["algorithm"] == "rbsac"
    assert meta["in_dim"] == 37 + 4 * 3 + 1 + 37 + 3  # x_t, the forecast state and the predictor's command
    assert isinstance(actor.module[0].module, ResidualBox)
    assert torch.load(out / "checkpoint.pt", weights_only=True)["updates"] > 0
    res = evaluate(actor, DelayConfig(**meta["delay"]), "rbsac", episodes=2, seed=5, meta=meta)
    assert 0.0 <= res["success_rate"] <= 1.0 and res["steps_mean"] > 0
