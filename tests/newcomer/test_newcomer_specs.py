"""A batched env's action spec is not a trap: make_actor takes it (as the one-env spec),
BSACLoss refuses an actor with batched bounds at construction and names the fix, and
DelayWrapper refuses an action space it cannot delay when it is built, not at step."""

import gymnasium as gym
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded
from torchrl.modules import ProbabilisticActor, TanhNormal
from tensordict.nn import NormalParamExtractor, TensorDictModule

from torchrl_teleop.envs import FreeFloatingEnv
from torchrl_teleop.modules import make_actor, make_critic
from torchrl_teleop.objectives import BSACLoss


def _batch(n, x_dim=56, b_dim=37, a_dim=3):
    return TensorDict({
        "action": torch.rand(n, a_dim) * 2 - 1, "belief": torch.randn(n, b_dim),
        "next": {"decision_augmented": torch.randn(n, x_dim), "decision_next_augmented": torch.randn(n, x_dim),
                 "belief": torch.randn(n, b_dim), "applied_action": torch.rand(n, a_dim) * 2 - 1,
                 "applied_valid": torch.ones(n, 1, dtype=torch.bool), "reward": torch.randn(n, 1),
                 "done": torch.zeros(n, 1, dtype=torch.bool), "terminated": torch.zeros(n, 1, dtype=torch.bool)},
    }, [n])


def test_make_actor_takes_a_batched_envs_spec_as_the_one_env_spec():
    env = FreeFloatingEnv(num_envs=8)
    assert env.action_spec.shape == (8, 3)
    torch.manual_seed(0)
    batched = make_actor("augmented", 56, env.action_spec, hidden=(32, 32))
    torch.manual_seed(0)
    single = make_actor("augmented", 56, env.action_spec_unbatched, hidden=(32, 32))
    assert batched.spec["action"].shape == (3,) == single.spec["action"].shape
    assert torch.equal(batched.spec["action"].space.low, single.spec["action"].space.low)
    x = TensorDict({"augmented": torch.randn(40, 56)}, [40])
    torch.manual_seed(1)
    a = batched(x.clone())["action"]
    torch.manual_seed(1)
    assert torch.equal(a, single(x.clone())["action"])
    # ... and the loss trains on a replay batch of another size than the env's 8.
    loss = BSACLoss(batched, make_critic(37, 3, hidden=(32, 32)), action_spec=env.action_spec)
    assert torch.isfinite(loss(_batch(40))["loss_actor"])
    assert float(loss.target_entropy) == -3.0


def test_make_actor_refuses_a_batched_spec_whose_bounds_differ_between_envs():
    spec = Bounded(torch.tensor([[-1.0, -1.0], [-2.0, -2.0]]), torch.ones(2, 2), (2, 2))
    with pytest.raises(ValueError, match=r"differ between envs; pass the action spec of one env \(env.action_spec_unbatched\)"):
        make_actor("observation", 4, spec)


def test_bsac_loss_refuses_an_actor_with_batched_bounds_and_names_the_fix():
    spec = FreeFloatingEnv(num_envs=8).action_spec
    net = torch.nn.Sequential(torch.nn.Linear(56, 6), NormalParamExtractor())
    actor = ProbabilisticActor(TensorDictModule(net, ["augmented"], ["loc", "scale"]), in_keys=["loc", "scale"],
                               spec=spec, distribution_class=TanhNormal,
                               distribution_kwargs={"low": spec.space.low, "high": spec.space.high}, return_log_prob=True)
    with pytest.raises(ValueError, match=r"batched shape \(8, 3\).*make_actor\(\.\.\., env\.action_spec_unbatched"):
        BSACLoss(actor, make_critic(37, 3))


def test_delay_wrapper_refuses_a_discrete_action_space_when_built():
    from torchrl_teleop.envs.wrappers import DelayWrapper

    with pytest.raises((TypeError, ValueError), match=r"action space.*Discrete.*Box"):
        DelayWrapper(gym.make("CartPole-v1"), delay=2)
