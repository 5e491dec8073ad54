"""Actor and critic builders: shapes, bounds, evaluation mode, the batched critic ensemble."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torch import nn

from torchrl.data import Bounded, Composite
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_teleop.modules import EnsembleQNet, ListEnsemble, as_ensemble, make_actor, make_critic, mlp


def _spec():
    return Bounded(torch.tensor([-1.0, 0.0, -3.0]), torch.tensor([1.0, 2.0, 3.0]), (3,))


def test_actor_default_sizes_follow_the_paper():
    actor = make_actor("augmented", 56, _spec())
    linears = [m for m in actor.modules() if isinstance(m, nn.Linear)]
    assert [(l.in_features, l.out_features) for l in linears] == [(56, 256), (256, 256), (256, 6)]
    assert sum(isinstance(m, nn.ReLU) for m in actor.modules()) == 2
    assert actor.in_keys == ["augmented"]


def test_actor_samples_inside_the_box_and_writes_log_prob():
    torch.manual_seed(0)
    actor = make_actor("observation", 4, _spec(), hidden=(8,))
    td = actor(TensorDict({"observation": 10 * torch.randn(500, 4)}, [500]))
    low, high = _spec().space.low, _spec().space.high
    assert ((td["action"] >= low) & (td["action"] <= high)).all()
    assert td["action_log_prob"].shape == (500,)
    # Sampling is the default (data collection): two calls differ.
    td2 = actor(td.select("observation"))
    assert not torch.equal(td["action"], td2["action"])


def test_deterministic_exploration_gives_the_squashed_mean():
    torch.manual_seed(0)
    actor = make_actor("augmented", 5, _spec(), hidden=(8, 8))
    x = TensorDict({"augmented": torch.randn(6, 5)}, [6])
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        a1 = actor(x.clone())["action"]
        a2 = actor(x.clone())["action"]
    torch.testing.assert_close(a1, a2)
    loc = actor.module[0](x.clone())["loc"]
    low, high = _spec().space.low, _spec().space.high
    torch.testing.assert_close(a1, (high + low) / 2 + (high - low) / 2 * torch.tanh(loc))


def test_actor_accepts_composite_spec():
    actor = make_actor("observation", 4, Composite(action=_spec()), hidden=(8,))
    assert actor(TensorDict({"observation": torch.zeros(4)}))["action"].shape == (3,)


def test_critic_ensemble_shapes_and_independent_members():
    critic = make_critic(37, 3)
    assert critic.hidden == (256, 256) and critic.num_nets == 2
    out = critic(torch.randn(4, 5, 37), torch.randn(4, 5, 3))
    assert out.shape == (2, 4, 5, 1)
    assert not torch.allclose(out[0], out[1])  # differently initialised twins
    assert critic.weight0.shape == (2, 40, 256) and critic.bias2.shape == (2, 1, 1)


def test_ensemble_equals_separate_mlps():
    torch.manual_seed(0)
    twins = [mlp(7, 1, (16, 16)), mlp(7, 1, (16, 16))]
    ens = EnsembleQNet.from_modules(twins, obs_dim=5)
    obs, act = torch.randn(9, 5), torch.randn(9, 2)
    expected = torch.stack([m(torch.cat([obs, act], -1)) for m in twins])
    torch.testing.assert_close(ens(obs, act), expected)
    # ... and the gradients of member i are those of MLP i.
    ens(obs, act)[1].sum().backward()
    twins[1](torch.cat([obs, act], -1)).sum().backward()
    torch.testing.assert_close(ens.weight1.grad[1], twins[1][2].weight.grad.t())
    assert ens.weight1.grad[0].abs().sum() == 0


def test_ensemble_init_matches_linear_scale():
    critic = make_critic(37, 3)
    bound = 1 / 40**0.5
    assert critic.weight0.abs().max() <= bound
    assert critic.weight0.abs().max() > 0.9 * bound


def test_list_ensemble_fallback():
    class Q(nn.Module):
        def __init__(self):
            super().__init__()
            self.net = mlp(4, 1, (8,))

        def forward(self, obs, act):
            return self.net(torch.cat([obs, act], -1))

    ens = as_ensemble(Q(), 3)
    assert isinstance(ens, ListEnsemble)
    out = ens(torch.randn(5, 3), torch.randn(5, 1))
    assert out.shape == (3, 5, 1)
    torch.testing.assert_close(ens.functional(ens.param_list(), torch.ones(2, 3), torch.ones(2, 1)), ens(torch.ones(2, 3), torch.ones(2, 1)))


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: make_critic(0, 3), r"obs_dim must be an integer >= 1"),
        (lambda: make_critic(37, 3, num_nets=0), r"num_nets must be an integer >= 1"),
        (lambda: make_critic(37, 3, hidden=(256, -1)), "hidden must be a non-empty sequence of positive ints"),
        (lambda: make_actor("x", 4, Composite(obs=_spec())), "Composite without an 'action' entry"),
        (lambda: EnsembleQNet.from_modules([mlp(7, 1, (4,)), mlp(7, 1, (5,))], obs_dim=5), "identical layer shapes"),
        (lambda: EnsembleQNet.from_modules([mlp(7, 1, (4,))], obs_dim=7), "obs_dim must be in"),
        (lambda: as_ensemble(make_critic(3, 1, num_nets=3), 2), "does not match"),
    ],
)
def test_bad_arguments(call, match):
    with pytest.raises(ValueError, match=match):
        call()
