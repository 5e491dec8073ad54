"""BSACLoss and BSACUpdater: gradients, keys, the paper's Eq. 24-25, masking, targets, arguments."""

from __future__ import annotations

import copy

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn

from torchrl.data import Bounded, Unbounded
from torchrl.modules import ProbabilisticActor, TanhNormal
from torchrl.objectives import SoftUpdate
from torchrl.objectives.utils import ValueEstimators

from torchrl_teleop.modules import EnsembleQNet, ListEnsemble, make_actor, make_critic, mlp
from torchrl_teleop.objectives import ALGORITHMS, NO_KEY, BSACLoss, BSACUpdater, bsac_keys

N_OBS, N_X, N_ACT, HIDDEN, BATCH = 5, 7, 2, (16, 16), 12


def _spec():
    # A non-symmetric box, so that the affine part of the squashing is exercised.
    return Bounded(torch.tensor([-1.0, -2.0]), torch.tensor([1.0, 3.0]), (N_ACT,))


def _make_loss(seed=0, **kwargs) -> BSACLoss:
    torch.manual_seed(seed)
    actor = make_actor("augmented", N_X, _spec(), HIDDEN)
    critic = make_critic(N_OBS, N_ACT, HIDDEN)
    return BSACLoss(actor, critic, **kwargs)


def _make_td(n=BATCH, seed=1, invalid=(1, 5), terminated=(3,), truncated=(4,)) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    valid = torch.ones(n, 1, dtype=torch.bool)
    valid[list(invalid)] = False
    term = torch.zeros(n, 1, dtype=torch.bool)
    term[list(terminated)] = True
    trunc = torch.zeros(n, 1, dtype=torch.bool)
    trunc[list(truncated)] = True
    low, high = _spec().space.low, _spec().space.high
    return TensorDict(
        {
            "belief": torch.randn(n, N_OBS, generator=g),
            ("next", "belief"): torch.randn(n, N_OBS, generator=g),
            ("next", "decision_augmented"): torch.randn(n, N_X, generator=g),
            ("next", "decision_next_augmented"): torch.randn(n, N_X, generator=g),
            ("next", "applied_action"): low + (high - low) * torch.rand(n, N_ACT, generator=g),
            ("next", "applied_valid"): valid,
            ("next", "reward"): torch.randn(n, 1, generator=g),
            ("next", "done"): term | trunc,
            ("next", "terminated"): term,
            ("next", "truncated"): trunc,
        },
        [n],
    )


def _noise(n=BATCH, seed=2):
    return torch.randn(2, n, N_ACT, generator=torch.Generator().manual_seed(seed))


def _losses(loss, td, noise):
    out = loss(td, noise=noise)
    return {k: out[k] for k in ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy")}


# ---------------------------------------------------------------------------
# A straightforward reference of Eq. 24-25 with separate critics.
# ---------------------------------------------------------------------------
class Reference:
    """BSAC written out plainly: two nn.Sequential critics, their targets, a
    tanh-Gaussian actor, log_alpha, three Adam optimisers, autograd.grad per term."""

    def __init__(self, loss: BSACLoss, lr: float, tau: float):
        net = loss.actor_network.module[0].module  # the loc/scale network
        self.actor = copy.deepcopy(net)
        ens = loss.qvalue_network
        self.critics = []
        for i in range(ens.num_nets):
            layers = []
            for k in range(ens.num_layers):
                w, b = getattr(ens, f"weight{k}")[i], getattr(ens, f"bias{k}")[i, 0]
                lin = nn.Linear(w.shape[0], w.shape[1])
                with torch.no_grad():
                    lin.weight.copy_(w.t())
                    lin.bias.copy_(b)
                layers += [lin, nn.ReLU()]
            self.critics.append(nn.Sequential(*layers[:-1]))
        self.targets = copy.deepcopy(self.critics)
        self.log_alpha = nn.Parameter(loss.log_alpha.detach().clone())
        self.gamma = loss.gamma
        self.target_entropy = float(loss.target_entropy)
        spec = _spec()
        self.mid = (spec.space.high + spec.space.low) / 2
        self.half = (spec.space.high - spec.space.low) / 2
        self.tau = tau
        self.opt_actor = torch.optim.Adam(self.actor.parameters(), lr=lr, foreach=False)
        self.opt_critic = torch.optim.Adam([p for c in self.critics for p in c.parameters()], lr=lr, foreach=False)
        self.opt_alpha = torch.optim.Adam([self.log_alpha], lr=lr, foreach=False)

    def sample(self, x, eps):
        loc, scale = self.actor(x)
        u = loc + scale * eps
        t = torch.tanh(u)
        a = self.mid + self.half * t
        log_prob = torch.distributions.Normal(loc, scale).log_prob(u).sum(-1)
        log_prob = log_prob - torch.log(self.half * (1 - t.pow(2))).sum(-1)
        return a, log_prob

    def losses(self, td, noise, masked=True):
        x, xn = td["next", "decision_augmented"], td["next", "decision_next_augmented"]
        b, bn = td["belief"], td["next", "belief"]
        a, r = td["next", "applied_action"], td["next", "reward"]
        term = td["next", "terminated"].float()
        w = td["next", "applied_valid"].float().squeeze(-1) if masked else torch.ones(len(x))
        n = w.sum().clamp_min(1)
        alpha = self.log_alpha.exp().detach()
        with torch.no_grad():
            an, lpn = self.sample(xn, noise[1])
            qn = torch.stack([q(torch.cat([bn, an], -1)) for q in self.targets]).min(0).values
            y = r + self.gamma * (1 - term) * (qn - alpha * lpn[:, None])
        loss_q = sum((0.5 * (q(torch.cat([b, a], -1)) - y).pow(2)).squeeze(-1) @ w / n for q in self.critics)
        ap, lp = self.sample(x, noise[0])
        q_pi = torch.stack([q(torch.cat([b, ap], -1)) for q in self.critics]).min(0).values.squeeze(-1)
        loss_actor = (alpha * lp - q_pi) @ w / n
        loss_alpha = (-self.log_alpha * (lp.detach() + self.target_entropy)) @ w / n
        return loss_actor, loss_q, loss_alpha

    def update(self, td, noise):
        la, lq, lal = self.losses(td, noise)
        actor_p = list(self.actor.parameters())
        critic_p = [p for c in self.critics for p in c.parameters()]
        for params, loss, retain in ((actor_p, la, True), (critic_p, lq, True), ([self.log_alpha], lal, False)):
            grads = torch.autograd.grad(loss, params, retain_graph=retain)
            for p, g in zip(params, grads):
                p.grad = g
        for opt in (self.opt_actor, self.opt_critic, self.opt_alpha):
            opt.step()
        with torch.no_grad():
            for c, t in zip(self.critics, self.targets):
                for p, tp in zip(c.parameters(), t.parameters()):
                    tp.mul_(1 - self.tau).add_(self.tau * p)
        return la, lq, lal

    def stacked(self, nets):
        """Reference critic weights in EnsembleQNet's layout."""
        out = []
        linears = [[m for m in c if isinstance(m, nn.Linear)] for c in nets]
        for k in range(len(linears[0])):
            out.append(torch.stack([ls[k].weight.t() for ls in linears]))
            out.append(torch.stack([ls[k].bias[None] for ls in linears]))
        return out


# ---------------------------------------------------------------------------
def test_forward_outputs():
    loss = _make_loss()
    out = loss(_make_td())
    assert set(out.keys()) == {"loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy"}
    assert all(out[k].shape == () for k in out.keys())
    assert torch.isfinite(torch.stack([out[k] for k in out.keys()])).all()
    assert not out["alpha"].requires_grad and not out["entropy"].requires_grad
    assert out["alpha"] == pytest.approx(1.0)


def test_in_keys_list_every_key():
    loss = _make_loss()
    assert set(loss.in_keys) == {
        ("next", "decision_augmented"),
        ("next", "decision_next_augmented"),
        "belief",
        ("next", "belief"),
        ("next", "applied_action"),
        ("next", "reward"),
        ("next", "done"),
        ("next", "terminated"),
        ("next", "applied_valid"),
    }
    loss.set_keys(valid=NO_KEY, next_belief="state")  # relative to "next"
    assert ("next", "applied_valid") not in loss.in_keys
    assert ("next", "state") in loss.in_keys and ("next", "belief") not in loss.in_keys
    loss.set_keys(applied_action=NO_KEY)  # the policy's own action acts
    assert "action" in loss.in_keys and ("next", "applied_action") not in loss.in_keys


def _grads(loss):
    groups = {
        "actor": list(loss.actor_network.parameters()),
        "critic": list(loss.qvalue_network.parameters()),
        "alpha": [loss.log_alpha],
    }
    return {
        name: [p.grad is not None and bool(p.grad.abs().sum() > 0) for p in params]
        for name, params in groups.items()
    }


@pytest.mark.parametrize(
    "term, owner", [("loss_qvalue", "critic"), ("loss_actor", "actor"), ("loss_alpha", "alpha")]
)
def test_each_loss_reaches_only_its_parameters(term, owner):
    loss = _make_loss()
    out = loss(_make_td())
    out[term].backward()
    got = _grads(loss)
    for name, flags in got.items():
        if name == owner:
            # Every parameter tensor of the owner gets a non-zero gradient.
            assert all(flags), (term, name, flags)
        else:
            assert not any(flags), (term, name, flags)
    assert all(t.grad is None for t in loss.target_qvalue_network_params.values(True, True))


def test_sum_of_losses_gives_each_parameter_its_own_gradient():
    loss = _make_loss()
    td, noise = _make_td(), _noise()
    per_term = {}
    for term in ("loss_actor", "loss_qvalue", "loss_alpha"):
        loss.zero_grad()
        loss(td, noise=noise)[term].backward()
        per_term[term] = {n: p.grad.clone() for n, p in loss.named_parameters() if p.grad is not None}
    loss.zero_grad()
    out = loss(td, noise=noise)
    (out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]).backward()
    for name, p in loss.named_parameters():
        owners = [t for t, g in per_term.items() if name in g]
        assert len(owners) == 1, (name, owners)
        torch.testing.assert_close(p.grad, per_term[owners[0]][name])


def _renamed(td):
    return TensorDict(
        {
            "x": td["next", "decision_augmented"],
            ("next", "x_next"): td["next", "decision_next_augmented"],
            ("priv", "b"): td["belief"],
            ("next", "priv", "b_next"): td["next", "belief"],
            ("next", "u"): td["next", "applied_action"],
            ("next", "r"): td["next", "reward"],
            ("next", "d"): td["next", "done"],
            ("next", "term"): td["next", "terminated"],
            ("next", "ok"): td["next", "applied_valid"],
        },
        td.batch_size,
    )


def test_set_keys_renamed_gives_same_losses():
    loss = _make_loss()
    td, noise = _make_td(), _noise()
    expected = _losses(loss, td, noise)
    loss.set_keys(
        actor_input="x",
        next_actor_input="x_next",
        belief=("priv", "b"),
        next_belief=("priv", "b_next"),
        applied_action="u",
        reward="r",
        done="d",
        terminated="term",
        valid="ok",
    )
    got = _losses(loss, _renamed(td), noise)
    for k in expected:
        torch.testing.assert_close(got[k], expected[k], rtol=0, atol=0)
    with pytest.raises(KeyError):
        loss(td, noise=noise)  # the old names are no longer read
    loss.set_keys(actor_input=None)  # None restores a key's default
    assert loss.tensor_keys.actor_input == ("next", "decision_augmented")


def test_losses_match_reference_eq_24_25():
    loss = _make_loss(gamma=0.9, alpha_init=0.5)
    ref = Reference(loss, lr=1e-3, tau=0.01)
    td, noise = _make_td(), _noise()
    got = _losses(loss, td, noise)
    la, lq, lal = ref.losses(td, noise)
    torch.testing.assert_close(got["loss_actor"], la.detach(), rtol=0, atol=1e-5)
    torch.testing.assert_close(got["loss_qvalue"], lq.detach(), rtol=0, atol=1e-5)
    torch.testing.assert_close(got["loss_alpha"], lal.detach(), rtol=0, atol=1e-5)
    # The comparison is not vacuous: the terms are far from zero.
    assert min(abs(float(la)), abs(float(lq)), abs(float(lal))) > 1e-2


@pytest.mark.parametrize("adam", ["fused", "foreach", "for"])
def test_updater_matches_reference_over_steps(adam):
    lr, tau = 1e-3, 0.05
    loss = _make_loss(gamma=0.9)
    ref = Reference(loss, lr=lr, tau=tau)
    updater = BSACUpdater(loss, lr=lr, tau=tau, adam=adam)
    for step in range(4):
        td, noise = _make_td(seed=10 + step), _noise(seed=20 + step)
        out = updater.update(td, noise=noise)
        la, lq, lal = ref.update(td, noise)
        torch.testing.assert_close(out["loss_actor"], la.detach(), rtol=0, atol=1e-5)
        torch.testing.assert_close(out["loss_qvalue"], lq.detach(), rtol=0, atol=1e-5)
        torch.testing.assert_close(out["loss_alpha"], lal.detach(), rtol=0, atol=1e-5)
    for p, q in zip(loss.actor_network.module[0].module.parameters(), ref.actor.parameters()):
        torch.testing.assert_close(p, q, rtol=0, atol=1e-5)
    for p, q in zip(loss.qvalue_network.param_list(), ref.stacked(ref.critics)):
        torch.testing.assert_close(p, q, rtol=0, atol=1e-5)
    _, target = loss.critic_param_lists()
    for p, q in zip(target, ref.stacked(ref.targets)):
        torch.testing.assert_close(p, q, rtol=0, atol=1e-5)
    torch.testing.assert_close(loss.log_alpha, ref.log_alpha, rtol=0, atol=1e-6)
    # The parameters did move (otherwise the comparison above proves nothing).
    assert float(loss.log_alpha.detach().abs()) > 1e-3


def test_forward_equals_updater_metrics():
    loss = _make_loss()
    td, noise = _make_td(), _noise()
    expected = _losses(loss, td, noise)
    got = BSACUpdater(loss).update(td, noise=noise)
    for k in expected:
        torch.testing.assert_close(got[k], expected[k].detach())
        assert not got[k].requires_grad


def test_terminated_stops_bootstrap_truncated_does_not():
    loss = _make_loss(gamma=0.9)
    noise = _noise(n=1)
    td = _make_td(n=1, invalid=(), terminated=(), truncated=())
    q = loss.qvalue_network(td["belief"], td["next", "applied_action"]).detach().squeeze(-1)  # (N, 1)
    r = td["next", "reward"].squeeze(-1)

    term = td.clone()
    term["next", "terminated"][:] = True
    term["next", "done"][:] = True
    # y = r exactly for a terminated row.
    expected = (0.5 * (q - r) ** 2).sum()
    torch.testing.assert_close(loss(term, noise=noise)["loss_qvalue"], expected)

    trunc = td.clone()
    trunc["next", "done"][:] = True  # truncated: done but not terminated
    base = loss(td, noise=noise)["loss_qvalue"]
    torch.testing.assert_close(loss(trunc, noise=noise)["loss_qvalue"], base)
    assert not torch.allclose(base, expected)


def test_invalid_rows_contribute_nothing():
    loss = _make_loss()
    td, noise = _make_td(), _noise()
    base = _losses(loss, td, noise)
    out = loss(td, noise=noise)
    (out["loss_actor"] + out["loss_qvalue"]).backward()
    base_grads = [p.grad.clone() for p in loss.parameters() if p.grad is not None]
    loss.zero_grad()

    other = td.clone()
    bad = ~td["next", "applied_valid"].squeeze(-1)
    assert bad.sum() == 2
    for key in [k for k in loss.in_keys if k != ("next", loss.tensor_keys.valid)]:
        v = other.get(key)
        if v.dtype == torch.bool:
            v[bad] = ~v[bad]
        else:
            v[bad] = v[bad] * 3 + 7
    noise2 = noise.clone()
    noise2[:, bad] = 5.0
    got = _losses(loss, other, noise2)
    for k in base:
        torch.testing.assert_close(got[k], base[k], rtol=0, atol=1e-6)
    out = loss(other, noise=noise2)
    (out["loss_actor"] + out["loss_qvalue"]).backward()
    for g0, p in zip(base_grads, [p for p in loss.parameters() if p.grad is not None]):
        torch.testing.assert_close(p.grad, g0, rtol=0, atol=1e-6)

    # ... and the mask is not a no-op: the same rows marked valid change the losses.
    other["next", "applied_valid"][:] = True
    assert not torch.allclose(loss(other, noise=noise2)["loss_qvalue"], base["loss_qvalue"])


def test_all_valid_equals_unmasked_and_all_invalid_is_zero():
    loss = _make_loss()
    noise = _noise()
    td = _make_td(invalid=())
    masked = _losses(loss, td, noise)
    loss.set_keys(valid=NO_KEY)
    unmasked = _losses(loss, td.exclude(("next", "applied_valid")), noise)
    for k in masked:
        torch.testing.assert_close(masked[k], unmasked[k])
    ref = Reference(loss, lr=1e-3, tau=0.01)
    la, lq, _ = ref.losses(td, noise, masked=False)
    torch.testing.assert_close(unmasked["loss_qvalue"], lq.detach(), rtol=0, atol=1e-5)
    torch.testing.assert_close(unmasked["loss_actor"], la.detach(), rtol=0, atol=1e-5)

    loss.set_keys(valid="applied_valid")
    none_valid = _make_td(invalid=range(BATCH))
    out = _losses(loss, none_valid, noise)
    for k in ("loss_actor", "loss_qvalue", "loss_alpha", "entropy"):
        assert out[k] == 0.0, k


def test_target_network_moves_by_tau():
    tau = 0.1
    loss = _make_loss()
    updater = BSACUpdater(loss, lr=1e-2, tau=tau)
    online, target = loss.critic_param_lists()
    before = [t.clone() for t in target]
    assert all(torch.equal(t, p) for t, p in zip(before, online))  # targets start as copies
    updater.update(_make_td(), noise=_noise())
    moved = False
    for t0, t1, p in zip(before, target, online):
        torch.testing.assert_close(t1, t0 + tau * (p.detach() - t0))
        moved |= not torch.equal(t0, t1)
    assert moved


def test_torchrl_soft_update_works_on_the_loss():
    loss = _make_loss()
    updater = SoftUpdate(loss, tau=0.25)
    online, target = loss.critic_param_lists()
    with torch.no_grad():
        for p in online:
            p.add_(1.0)
    before = [t.clone() for t in target]
    updater.step()
    for t0, t1, p in zip(before, target, online):
        torch.testing.assert_close(t1, t0 + 0.25 * (p - t0))


def test_fixed_alpha_stays_fixed():
    loss = _make_loss(fixed_alpha=True, alpha_init=0.2)
    assert "log_alpha" not in dict(loss.named_parameters())
    updater = BSACUpdater(loss, lr=1e-1)
    for step in range(3):
        out = updater.update(_make_td(seed=step))
        assert not out["loss_alpha"].requires_grad
    assert loss.alpha.item() == pytest.approx(0.2)
    assert float(loss(_make_td())["alpha"]) == pytest.approx(0.2)

    tuned = _make_loss(alpha_init=0.2)
    updater = BSACUpdater(tuned, lr=1e-1)
    for step in range(3):
        updater.update(_make_td(seed=step))
    assert tuned.alpha.item() != pytest.approx(0.2)


def test_target_entropy_auto_and_explicit():
    assert float(_make_loss().target_entropy) == -N_ACT
    assert float(_make_loss(target_entropy=-0.5).target_entropy) == -0.5


def test_value_estimator_gamma():
    loss = _make_loss()
    assert loss.gamma == 0.99
    loss.make_value_estimator(ValueEstimators.TD0, gamma=0.0)
    assert loss.gamma == 0.0
    td, noise = _make_td(invalid=()), _noise()
    # gamma = 0: y = r for every row.
    q = loss.qvalue_network(td["belief"], td["next", "applied_action"]).detach().squeeze(-1)
    expected = (0.5 * (q - td["next", "reward"].squeeze(-1)) ** 2).sum(0).mean()
    torch.testing.assert_close(loss(td, noise=noise)["loss_qvalue"], expected)


def test_batch_dims_are_flattened():
    loss = _make_loss()
    td, noise = _make_td(), _noise()
    flat = _losses(loss, td, noise)
    folded = _losses(loss, td.reshape(3, 4), noise)
    for k in flat:
        torch.testing.assert_close(folded[k], flat[k])


def test_fast_log_prob_matches_torchrl_tanh_normal():
    loss = _make_loss()
    x = torch.randn(BATCH, N_X)
    action, log_prob = loss._sample(x, torch.randn(BATCH, N_ACT))
    dist = loss.actor_network.get_dist(TensorDict({"augmented": x}, [BATCH]))
    torch.testing.assert_close(dist.log_prob(action), log_prob, rtol=0, atol=1e-4)
    low, high = _spec().space.low, _spec().space.high
    assert ((action > low) & (action < high)).all()


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_algorithms_differ_by_keys_only(algorithm):
    keys = bsac_keys(algorithm)
    td = _make_td()
    td["observation"] = torch.randn(BATCH, N_OBS)
    td["next", "observation"] = torch.randn(BATCH, N_OBS)
    td["action"] = td["next", "applied_action"] * 0.5
    actor_dim = N_OBS if algorithm in ("mapping", "sac") else N_X
    critic_dim = {"bsac": N_OBS, "pbsac": N_OBS, "rbsac": N_OBS, "sacas": N_X, "mapping": N_OBS, "sac": N_OBS}[algorithm]
    in_key = "observation" if algorithm in ("mapping", "sac") else "augmented"
    torch.manual_seed(0)
    loss = BSACLoss(make_actor(in_key, actor_dim, _spec(), HIDDEN), make_critic(critic_dim, N_ACT, HIDDEN))
    loss.set_keys(**keys)
    rows = td.select(*loss.in_keys)  # the loss needs nothing beyond its in_keys
    out = BSACUpdater(loss).update(rows)
    assert all(torch.isfinite(v) for v in out.values())
    expected_critic = {
        "bsac": "belief",
        "pbsac": "belief",  # BSAC's keys: its augmented state is wider (the env appends the forecast)
        "rbsac": "belief",  # the same; its actor is a residual policy over the forecast's command
        "sacas": ("next", "decision_augmented"),
        "mapping": "observation",
        "sac": "observation",
    }[algorithm]
    assert loss.tensor_keys.belief == expected_critic
    if algorithm in ("mapping", "sac"):
        assert loss.tensor_keys.valid is NO_KEY and loss.tensor_keys.applied_action is NO_KEY
        assert loss.tensor_keys.action == "action" and ("next", "applied_valid") not in loss.in_keys


def test_generic_critic_and_actor_paths():
    class Q(nn.Module):
        def __init__(self):
            super().__init__()
            self.net = mlp(N_OBS + N_ACT, 1, HIDDEN)

        def forward(self, obs, act):
            return self.net(torch.cat([obs, act], -1))

    spec = _spec()
    net = nn.Sequential(mlp(N_X, 2 * N_ACT, HIDDEN), NormalParamExtractor())
    actor = ProbabilisticActor(  # tanh_loc=True is not the fast path's distribution
        TensorDictModule(net, in_keys=["augmented"], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        spec=spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": spec.space.low, "high": spec.space.high, "tanh_loc": True},
        return_log_prob=True,
    )
    torch.manual_seed(0)
    loss = BSACLoss(actor, Q())
    assert isinstance(loss.qvalue_network, ListEnsemble) and loss._policy_net is None
    members = loss.qvalue_network.members
    assert not torch.equal(members[0].net[0].weight, members[1].net[0].weight)  # twins differ
    out = loss(_make_td())
    out["loss_qvalue"].backward()
    assert all(p.grad is not None for p in loss.qvalue_network.parameters())
    assert all(p.grad is None for p in loss.actor_network.parameters())
    loss.zero_grad()
    loss(_make_td())["loss_actor"].backward()
    assert all(p.grad is None for p in loss.qvalue_network.parameters())
    assert all(p.grad is not None for p in loss.actor_network.parameters())
    BSACUpdater(loss).update(_make_td())


# ---------------------------------------------------------------------------
def _actor():
    return make_actor("augmented", N_X, _spec(), HIDDEN)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"num_qvalue_nets": 0}, "num_qvalue_nets"),
        ({"num_qvalue_nets": 3}, "num_qvalue_nets=3 does not match"),
        ({"alpha_init": 0.0}, "alpha_init must be a float > 0"),
        ({"alpha_init": -1.0}, "alpha_init"),
        ({"fixed_alpha": "yes"}, "fixed_alpha must be True or False"),
        ({"target_entropy": "high"}, "target_entropy must be 'auto' or a float"),
        ({"gamma": 1.5}, r"gamma must be a float in \[0, 1\]"),
        ({"gamma": -0.1}, "gamma"),
        ({"loss_function": "l3"}, r"loss_function must be one of \('l2', 'smooth_l1'\)"),
    ],
)
def test_bad_constructor_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        BSACLoss(_actor(), make_critic(N_OBS, N_ACT, HIDDEN), **kwargs)


def test_bad_networks():
    with pytest.raises(ValueError, match="actor_network must be a ProbabilisticTensorDictSequential"):
        BSACLoss(nn.Linear(3, 3), make_critic(N_OBS, N_ACT, HIDDEN))
    with pytest.raises(ValueError, match="qvalue_network must be an nn.Module"):
        BSACLoss(_actor(), lambda o, a: o)
    with pytest.raises(ValueError, match="action_spec must be a Bounded spec"):
        make_actor("augmented", N_X, Unbounded((N_ACT,)))
    with pytest.raises(ValueError, match="hidden must be a non-empty sequence of positive ints"):
        make_actor("augmented", N_X, _spec(), hidden=())
    with pytest.raises(ValueError, match="activation must be one of"):
        make_critic(N_OBS, N_ACT, activation="gelu")


def test_bad_keys_and_estimators():
    loss = _make_loss()
    with pytest.raises(ValueError, match="observation is not an accepted key; accepted keys are"):
        loss.set_keys(observation="obs")
    with pytest.raises(ValueError, match="key belief must be a str or a non-empty tuple of str"):
        loss.set_keys(belief=3)
    with pytest.raises(ValueError, match=r"algorithm must be one of \('bsac', 'sacas', 'mapping', 'sac', 'pbsac', 'rbsac'\)"):
        bsac_keys("ppo")
    with pytest.raises(ValueError, match="value_type must be ValueEstimators.TD0"):
        loss.make_value_estimator(ValueEstimators.GAE)
    with pytest.raises(ValueError, match="make_value_estimator accepts gamma"):
        loss.make_value_estimator(ValueEstimators.TD0, lmbda=0.9)
    with pytest.raises(ValueError, match=r"noise must have shape \(2, N, A\)"):
        loss(_make_td(), noise=torch.zeros(2, 3, N_ACT))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"tau": 0.0}, r"tau must be a float in \(0, 1\]"),
        ({"tau": 1.5}, "tau"),
        ({"lr": -1.0}, "lr must be a float > 0"),
        ({"critic_lr": 0.0}, "critic_lr must be a float > 0"),
        ({"adam": "sgd"}, r"adam must be one of \('auto', 'fused', 'foreach', 'for'\)"),
    ],
)
def test_bad_updater_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        BSACUpdater(_make_loss(), **kwargs)
    with pytest.raises(ValueError, match="loss must be a BSACLoss"):
        BSACUpdater(nn.Linear(2, 2))


def test_state_dict_round_trip():
    loss = _make_loss()
    BSACUpdater(loss, lr=1e-2).update(_make_td())
    other = _make_loss(seed=5)
    other.load_state_dict(loss.state_dict())
    td, noise = _make_td(), _noise()
    a, b = _losses(loss, td, noise), _losses(other, td, noise)
    for k in a:
        torch.testing.assert_close(a[k], b[k])


def test_resume_from_state_dicts_continues_identically():
    """Checkpointing the loss and the optimiser mid-run and resuming gives the same run."""
    lr = 1e-2
    a = _make_loss(seed=0)
    ua = BSACUpdater(a, lr=lr, adam="fused")
    for step in range(2):
        ua.update(_make_td(seed=step), noise=_noise(seed=step))
    b = _make_loss(seed=7)
    ub = BSACUpdater(b, lr=lr, adam="fused")
    ub.update(_make_td(seed=99), noise=_noise(seed=99))  # b's optimiser has its own state
    # deepcopy = through a file: torch's in-memory state dicts alias the tensors.
    b.load_state_dict(copy.deepcopy(a.state_dict()))
    ub.optimizer.load_state_dict(copy.deepcopy(ua.optimizer.state_dict()))
    for step in range(2, 5):
        ua.update(_make_td(seed=step), noise=_noise(seed=step))
        ub.update(_make_td(seed=step), noise=_noise(seed=step))
    for (name, pa), pb in zip(a.state_dict().items(), b.state_dict().values()):
        torch.testing.assert_close(pa, pb, rtol=0, atol=0, msg=name)


def test_learning_rate_changes_are_honoured():
    loss = _make_loss()
    updater = BSACUpdater(loss, lr=1e-2)
    updater.update(_make_td(seed=0))
    updater.update(_make_td(seed=1))  # the fast Adam path is active from here on
    for group in updater.optimizer.param_groups:
        group["lr"] = 0.0
    before = [p.detach().clone() for p in loss.parameters()]
    updater.update(_make_td(seed=2))
    for p0, p in zip(before, loss.parameters()):
        torch.testing.assert_close(p, p0, rtol=0, atol=0)


# ------------------------------------------------------- torchrl's key convention
def test_next_keys_are_relative_and_full_paths_refused():
    loss = _make_loss()
    for name in ("reward", "done", "terminated", "applied_action", "valid", "next_belief", "next_actor_input"):
        with pytest.raises(ValueError, match=rf"key {name}=\('next', 'x'\) is a full path.*pass {name}='x'"):
            loss.set_keys(**{name: ("next", "x")})
    # the row's own keys may point into "next" (x_j is written by step t)
    loss.set_keys(actor_input=("next", "decision_augmented"), belief=("next", "decision_augmented"))


def test_sac_trainer_set_keys_keep_the_bsac_tuple():
    # torchrl's SACTrainer calls exactly this: BSAC's critic must still see
    # the applied command u_t, not the policy's a_t.
    loss = _make_loss()
    td, noise = _make_td(), _noise()
    td["action"] = td["next", "applied_action"] * 0.5 - 0.1
    expected = _losses(loss, td, noise)
    loss.set_keys(reward="reward", done="done", terminated="terminated", action="action")
    got = _losses(loss, td, noise)
    for k in expected:
        torch.testing.assert_close(got[k], expected[k], rtol=0, atol=0)
    loss.set_keys(applied_action=NO_KEY)  # now the policy's action acts (Mapping)
    assert not torch.equal(_losses(loss, td, noise)["loss_qvalue"], expected["loss_qvalue"])


def test_gamma_through_make_value_estimator():
    loss = _make_loss()
    td, noise = _make_td(), _noise()
    ref = Reference(loss, lr=1e-3, tau=0.01)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=0.5)
    assert loss.gamma == 0.5 and loss.value_estimator is None  # the target is computed inline (Eq. 24)
    ref.gamma = 0.5
    _, lq, _ = ref.losses(td, noise)
    torch.testing.assert_close(_losses(loss, td, noise)["loss_qvalue"], lq.detach(), rtol=0, atol=1e-5)
    shortcut = _make_loss(gamma=0.5)
    torch.testing.assert_close(_losses(shortcut, td, noise)["loss_qvalue"], lq.detach(), rtol=0, atol=1e-5)


def test_forward_writes_the_per_row_td_error():
    loss = _make_loss()
    td, noise = _make_td(), _noise()
    loss(td, noise=noise)
    ref = Reference(loss, lr=1e-3, tau=0.01)
    with torch.no_grad():
        an, lpn = ref.sample(td["next", "decision_next_augmented"], noise[1])
        bn, b, a = td["next", "belief"], td["belief"], td["next", "applied_action"]
        qn = torch.stack([q(torch.cat([bn, an], -1)) for q in ref.targets]).min(0).values
        y = td["next", "reward"] + ref.gamma * (1 - td["next", "terminated"].float()) * (qn - lpn[:, None])
        q = torch.stack([c(torch.cat([b, a], -1)) for c in ref.critics])
        expected = (q - y).abs().amax(0).squeeze(-1)
    assert td["td_error"].shape == (BATCH,)
    torch.testing.assert_close(td["td_error"], expected, rtol=0, atol=1e-5)
    loss.set_keys(priority="prio")
    td2 = _make_td().reshape(2, BATCH // 2)
    loss(td2)
    assert td2["prio"].shape == (2, BATCH // 2)


def _segment_tree_available() -> bool:
    try:
        from torchrl._torchrl import SumSegmentTreeFp32  # noqa: F401
    except Exception:
        return False
    return True


@pytest.mark.skipif(
    not _segment_tree_available(),
    reason="torchrl's C++ extension (SumSegmentTreeFp32) does not load in this build, so PrioritizedReplayBuffer cannot run",
)
def test_prioritized_replay_buffer_takes_the_td_error():
    from torchrl.data import LazyTensorStorage, PrioritizedReplayBuffer

    loss = _make_loss()
    rb = PrioritizedReplayBuffer(alpha=0.7, beta=0.5, storage=LazyTensorStorage(64), batch_size=BATCH)
    rb.extend(_make_td(n=64))
    sample = rb.sample()
    loss(sample)
    rb.update_tensordict_priority(sample)
    prio = rb.sampler._sum_tree[sample["index"]]
    assert torch.allclose(torch.as_tensor(prio), (sample["td_error"] + rb.sampler._eps) ** 0.7)
