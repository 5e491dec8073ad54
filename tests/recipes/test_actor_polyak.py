"""optim.actor_polyak: the recipe evaluates and ships a Polyak average of the actor, while
the actor itself collects and learns; the average survives a resume."""

import pytest
import torch
from _recipes import SMALL_RUN, load_recipe
from torchrl_teleop.scenarios import HELD_OUT_SEED

from torchrl_teleop.env_factory import DelayConfig

from torchrl_teleop.evaluation import evaluate

from torchrl_teleop.policies import load_policy

SMALL = SMALL_RUN


@pytest.fixture(scope="module")
def recipe():
    return load_recipe("bsac_freefloating", "bsac_freefloating_polyak")


def _actor_weights(ckpt):
    """The learning actor's weights in the checkpoint's loss state (``actor_network.<name>``)."""
    return {k[len("actor_network."):]: v for k, v in ckpt["loss"].items() if k.startswith("actor_network.")}


def test_the_shipped_policy_is_the_average_and_resumes(tmp_path, recipe):
    rho = 0.999
    out = tmp_path / "run"
    recipe.main([*SMALL, "collector.total_frames=200", f"optim.actor_polyak={rho}", f"run.out_dir={out}"])
    mid = torch.load(out / "checkpoint.pt", weights_only=True)
    final = recipe.main([*SMALL, "collector.total_frames=300", f"optim.actor_polyak={rho}", f"run.resume={out}"])
    ckpt = torch.load(out / "checkpoint.pt", weights_only=True)
    actor, meta = load_policy(out / "policy.pt")
    shipped = {k: v for k, v in actor.state_dict().items()}
    online = _actor_weights(ckpt)
    # the file holds the average, not the actor that learned ...
    avg = ckpt["actor_polyak"]
    assert set(avg) == set(shipped) and all(torch.equal(avg[k], shipped[k]) for k in avg)
    weights = [k for k in avg if k.endswith("weight")]
    assert weights and set(weights) <= set(online)
    assert not any(torch.equal(avg[k], online[k]) for k in weights)
    # ... which moved from the mid-run average towards the actor by (1 - rho) per update
    assert not all(torch.equal(mid["actor_polyak"][k], avg[k]) for k in avg)
    # the final evaluation is that of the shipped average
    ref = evaluate(actor, DelayConfig(delay=6), "bsac", episodes=2, seed=HELD_OUT_SEED, meta=meta, env_kwargs=meta["env_kwargs"])
    assert (ref["success_rate"], ref["steps_mean"], ref["return_mean"]) == \
        (final["success_rate"], final["steps_mean"], final["return_mean"])
    # a resume continues the stored average (100 updates at rho = 0.999 keep 0.9 of it), it
    # does not restart it from the actor
    def dist(a, b):
        return sum(float((a[k] - b[k]).square().sum()) for k in weights) ** 0.5

    assert dist(avg, mid["actor_polyak"]) < dist(avg, online) / 3


def test_polyak_off_ships_the_actor_and_bad_values_are_refused(tmp_path, recipe):
    out = tmp_path / "plain"
    recipe.main([*SMALL, "collector.total_frames=200", f"run.out_dir={out}"])
    ckpt = torch.load(out / "checkpoint.pt", weights_only=True)
    assert "actor_polyak" not in ckpt
    actor, _ = load_policy(out / "policy.pt")
    online = _actor_weights(ckpt)
    flat = {k: v for k, v in actor.state_dict().items()}
    common = [k for k in flat if k in online]
    assert common and all(torch.equal(flat[k], online[k]) for k in common)
    for bad in ("1.0", "-0.1", "nan"):
        with pytest.raises(ValueError, match="optim.actor_polyak must be in"):
            recipe.main([*SMALL, f"optim.actor_polyak={bad}", f"run.out_dir={tmp_path / 'bad'}"])
