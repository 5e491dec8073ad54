"""ADSACLoss (AD-SAC): the defining equations by hand, the min over both auxiliary
critics, gradients, masking, termination, keys, targets, learning, real env rows."""

from __future__ import annotations

import warnings

import pytest
import torch
from tensordict import TensorDict
from torch import nn

from torchrl.data import Bounded
from torchrl.objectives import SoftUpdate
from torchrl.objectives.utils import ValueEstimators

from torchrl_teleop.modules import make_actor, make_critic
from torchrl_teleop.objectives import NO_KEY, ADSACLoss

N_OBS, N_X, N_ACT, HIDDEN, BATCH = 5, 7, 2, (16, 16), 12
INVALID, TERMINATED, TRUNCATED = (1, 5), (3,), (4,)


def _spec():
    # A non-symmetric box, so that the affine part of the squashing is exercised.
    return Bounded(torch.tensor([-1.0, -2.0]), torch.tensor([1.0, 3.0]), (N_ACT,))


def _make_loss(seed=0, **kwargs) -> ADSACLoss:
    torch.manual_seed(seed)
    kwargs.setdefault("alpha_init", 0.5)
    kwargs.setdefault("aux_alpha_init", 0.2)
    loss = ADSACLoss(
        make_actor("augmented", N_X, _spec(), HIDDEN),
        make_actor("belief", N_OBS, _spec(), HIDDEN),
        make_critic(N_OBS, N_ACT, HIDDEN),
        **kwargs,
    )
    # Targets different from the online critics, so that using the wrong one shows.
    with torch.no_grad():
        for t in loss.target_qvalue_network_params.values(True, True):
            t.add_(0.1 * torch.randn_like(t))
    return loss


def _make_td(n=BATCH, seed=1) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    valid = torch.ones(n, 1, dtype=torch.bool)
    valid[list(INVALID)] = False
    term = torch.zeros(n, 1, dtype=torch.bool)
    term[list(TERMINATED)] = True
    trunc = torch.zeros(n, 1, dtype=torch.bool)
    trunc[list(TRUNCATED)] = True
    low, high = _spec().space.low, _spec().space.high
    return TensorDict(
        {
            "belief": torch.randn(n, N_OBS, generator=g),
            ("next", "belief"): torch.randn(n, N_OBS, generator=g),
            ("next", "decision_augmented"): torch.randn(n, N_X, generator=g),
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
    return torch.randn(3, n, N_ACT, generator=torch.Generator().manual_seed(seed))


@pytest.fixture(autouse=True)
def _one_thread():
    # Small networks: one thread is fastest and does not fight a busy machine.
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


LOSSES = ("loss_actor", "loss_qvalue", "loss_aux_actor", "loss_alpha", "loss_aux_alpha")


# ---------------------------------------------------------------------------
# The equations written out plainly (independent of the library's fast paths).
# ---------------------------------------------------------------------------
def _q(params, i, s, a):
    """Critic member i, from EnsembleQNet's stacked weights."""
    h = torch.cat([s, a], -1)
    layers = len([k for k in params if k.startswith("weight")])
    for k in range(layers):
        h = h @ params[f"weight{k}"][i] + params[f"bias{k}"][i, 0]
        if k < layers - 1:
            h = torch.relu(h)
    return h.squeeze(-1)


def _sample(actor, x, eps):
    loc, scale = actor.module[0].module(x)
    spec = _spec()
    mid, half = (spec.space.high + spec.space.low) / 2, (spec.space.high - spec.space.low) / 2
    u = loc + scale * eps
    t = torch.tanh(u)
    log_prob = torch.distributions.Normal(loc, scale).log_prob(u).sum(-1) - torch.log(half * (1 - t**2)).sum(-1)
    return mid + half * t, log_prob


def _by_hand(loss, td, noise):
    online = dict(loss.qvalue_network.named_parameters())
    target = {k: v for k, v in loss.target_qvalue_network_params.items()}
    nets = range(loss.num_qvalue_nets)
    x, s, sn = td["next", "decision_augmented"], td["belief"], td["next", "belief"]
    u, r = td["next", "applied_action"], td["next", "reward"].squeeze(-1)
    not_term = (~td["next", "terminated"]).float().squeeze(-1)
    w = td["next", "applied_valid"].float().squeeze(-1)
    w = w / w.sum()
    a_aux, a_del = loss.aux_sac.log_alpha.exp().detach(), loss.log_alpha.exp().detach()
    h_bar = float(loss.target_entropy)
    with torch.no_grad():
        an, lpn = _sample(loss.aux_actor_network, sn, noise[1])  # the AUXILIARY actor's next action
        qn = torch.stack([_q(target, i, sn, an) for i in nets]).min(0).values
        y = r + loss.gamma * not_term * (qn - a_aux * lpn)
    loss_q = sum((0.5 * (_q(online, i, s, u) - y) ** 2) @ w for i in nets)
    a1, lp1 = _sample(loss.aux_actor_network, s, noise[0])
    loss_aux_actor = (a_aux * lp1 - torch.stack([_q(online, i, s, a1) for i in nets]).min(0).values) @ w
    a2, lp2 = _sample(loss.actor_network, x, noise[2])
    loss_actor = (a_del * lp2 - torch.stack([_q(online, i, s, a2) for i in nets]).min(0).values) @ w
    return {
        "loss_actor": loss_actor,
        "loss_qvalue": loss_q,
        "loss_aux_actor": loss_aux_actor,
        "loss_alpha": -loss.log_alpha.detach() * (lp2.detach() @ w + h_bar),
        "loss_aux_alpha": -loss.aux_sac.log_alpha.detach() * (lp1.detach() @ w + h_bar),
        "td_error": torch.stack([(_q(online, i, s, u) - y).abs() for i in nets]).max(0).values,
        "y": y,
    }


def test_losses_match_the_equations_by_hand():
    loss, td, noise = _make_loss(), _make_td(), _noise()
    out = loss(td, noise=noise)
    ref = _by_hand(loss, td, noise)
    for k in LOSSES:
        torch.testing.assert_close(out[k].detach(), ref[k].detach(), msg=k)
    torch.testing.assert_close(td["td_error"], ref["td_error"].detach())
    torch.testing.assert_close(out["alpha"], torch.tensor(0.5))
    torch.testing.assert_close(out["aux_alpha"], torch.tensor(0.2))


def test_long_delay_actor_takes_the_min_over_both_auxiliary_critics():
    # Push critic 1 far below critic 0: the min is then critic 1 everywhere, and
    # an actor term that read critic 0 twice (the public AD-SAC.py line 294)
    # would not see it.
    loss, td, noise = _make_loss(), _make_td(), _noise()
    with torch.no_grad():
        last = loss.qvalue_network.num_layers - 1
        getattr(loss.qvalue_network, f"bias{last}")[1].sub_(10.0)
    out = loss(td, noise=noise)
    online = dict(loss.qvalue_network.named_parameters())
    x, s = td["next", "decision_augmented"], td["belief"]
    w = td["next", "applied_valid"].float().squeeze(-1)
    w = w / w.sum()
    a, lp = _sample(loss.actor_network, x, noise[2])
    with torch.no_grad():
        q0, q1 = _q(online, 0, s, a), _q(online, 1, s, a)
    assert bool((q1 < q0).all())
    torch.testing.assert_close(out["loss_actor"].detach(), ((0.5 * lp - q1) @ w).detach())
    wrong = ((0.5 * lp - q0) @ w).detach()
    assert (out["loss_actor"].detach() - wrong).item() > 5.0


def test_target_bootstraps_on_the_auxiliary_actor_and_the_target_critics():
    loss, td, noise = _make_loss(), _make_td(), _noise()
    base = loss(td, noise=noise)["loss_qvalue"].detach()
    # The long-delay actor plays no part in the critic target ...
    with torch.no_grad():
        for p in loss.actor_network.parameters():
            p.add_(1.0)
    torch.testing.assert_close(loss(td, noise=noise)["loss_qvalue"].detach(), base)
    # ... the auxiliary actor does ...
    loss2 = _make_loss()
    with torch.no_grad():
        for p in loss2.aux_actor_network.parameters():
            p.add_(0.5)
    assert not torch.allclose(loss2(td, noise=noise)["loss_qvalue"].detach(), base)
    # ... and so do the target critics.
    loss3 = _make_loss()
    with torch.no_grad():
        for t in loss3.target_qvalue_network_params.values(True, True):
            t.add_(0.3)
    assert not torch.allclose(loss3(td, noise=noise)["loss_qvalue"].detach(), base)


def test_terminated_rows_do_not_bootstrap_truncated_rows_do():
    loss, td, noise = _make_loss(), _make_td(), _noise()
    loss(td, noise=noise)
    ref = _by_hand(loss, td, noise)
    (t,) = TERMINATED
    torch.testing.assert_close(ref["y"][t], td["next", "reward"][t, 0])  # y = r
    base = td["td_error"].clone()
    td2 = td.clone()
    td2["next", "belief"][t] += 5.0  # a terminated row's next state is not read
    loss(td2, noise=noise)
    torch.testing.assert_close(td2["td_error"], base)
    td3 = td.clone()
    (k,) = TRUNCATED
    td3["next", "belief"][k] += 5.0  # a truncated row still bootstraps
    loss(td3, noise=noise)
    assert not torch.allclose(td3["td_error"][k], base[k])


def test_invalid_rows_contribute_nothing():
    loss, td, noise = _make_loss(), _make_td(), _noise()
    out = loss(td, noise=noise)
    sum(out[k] for k in LOSSES).backward()
    grads = [p.grad.clone() for p in loss.parameters()]
    td2 = td.clone()
    rows = list(INVALID)
    for key in ["belief", ("next", "belief"), ("next", "decision_augmented"), ("next", "applied_action"), ("next", "reward")]:
        td2[key][rows] = 3.0 * torch.ones_like(td2[key][rows])
    loss.zero_grad()
    out2 = loss(td2, noise=noise)
    sum(out2[k] for k in LOSSES).backward()
    for k in LOSSES:
        torch.testing.assert_close(out2[k], out[k], msg=k)
    for g, p in zip(grads, loss.parameters()):
        torch.testing.assert_close(p.grad, g)


def test_all_valid_equals_unmasked():
    loss, noise = _make_loss(), _noise()
    td = _make_td()
    td["next", "applied_valid"] = torch.ones(BATCH, 1, dtype=torch.bool)
    masked = loss(td, noise=noise)
    loss.set_keys(valid=NO_KEY)
    del td["next", "applied_valid"]
    unmasked = loss(td, noise=noise)
    for k in LOSSES:
        torch.testing.assert_close(masked[k], unmasked[k], msg=k)


def _owners(loss):
    return {
        "actor": list(loss.actor_network.parameters()),
        "aux_actor": list(loss.aux_actor_network.parameters()),
        "critic": list(loss.qvalue_network.parameters()),
        "alpha": [loss.log_alpha],
        "aux_alpha": [loss.aux_sac.log_alpha],
    }


def test_owners_cover_every_parameter():
    loss = _make_loss()
    owned = [id(p) for ps in _owners(loss).values() for p in ps]
    assert sorted(owned) == sorted(id(p) for p in loss.parameters())


@pytest.mark.parametrize(
    "term, owner",
    [
        ("loss_actor", "actor"),
        ("loss_qvalue", "critic"),
        ("loss_aux_actor", "aux_actor"),
        ("loss_alpha", "alpha"),
        ("loss_aux_alpha", "aux_alpha"),
    ],
)
def test_each_loss_reaches_only_its_parameters(term, owner):
    loss = _make_loss()
    loss(_make_td(), noise=_noise())[term].backward()
    for name, params in _owners(loss).items():
        flags = [p.grad is not None and bool(p.grad.abs().sum() > 0) for p in params]
        if name == owner:
            assert all(flags), (term, name, flags)
        else:
            assert not any(flags), (term, name, flags)
    assert all(t.grad is None for t in loss.target_qvalue_network_params.values(True, True))


def test_sum_of_losses_gives_each_parameter_its_own_gradient():
    loss, td, noise = _make_loss(), _make_td(), _noise()
    per_term = {}
    for term in LOSSES:
        loss.zero_grad()
        loss(td, noise=noise)[term].backward()
        per_term[term] = {n: p.grad.clone() for n, p in loss.named_parameters() if p.grad is not None}
    loss.zero_grad()
    out = loss(td, noise=noise)
    sum(out[k] for k in LOSSES).backward()
    for name, p in loss.named_parameters():
        owners = [t for t, g in per_term.items() if name in g and bool(g[name].abs().sum() > 0)]
        assert len(owners) == 1, (name, owners)
        torch.testing.assert_close(p.grad, per_term[owners[0]][name])


def test_torchrl_soft_update_works_on_the_loss():
    loss = _make_loss()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "target network without updater" warning once SoftUpdate exists
        updater = SoftUpdate(loss, tau=0.25)
        loss(_make_td())
    online = list(loss.qvalue_network.named_parameters())
    with torch.no_grad():
        for _, p in online:
            p.add_(1.0)
    target = loss.target_qvalue_network_params
    before = {n: target[n].clone() for n, _ in online}
    updater.step()
    for n, p in online:
        torch.testing.assert_close(target[n], before[n] + 0.25 * (p.detach() - before[n]))


def test_learns_a_tiny_bandit():
    # One-step episodes (terminated): Q(s, a) = r(s, a) = -|a - a*(s)|^2 with
    # a*(s) = tanh(w . s) in both dims. The long-delay actor sees s through x
    # (x = (s, 2 noise dims)); it must learn a* from the auxiliary critics.
    torch.manual_seed(0)
    spec = Bounded(-torch.ones(N_ACT), torch.ones(N_ACT), (N_ACT,))
    loss = ADSACLoss(
        make_actor("augmented", N_OBS + 2, spec, (32, 32)),
        make_actor("belief", N_OBS, spec, (32, 32)),
        make_critic(N_OBS, N_ACT, (32, 32)),
        alpha_init=0.01,
        fixed_alpha=True,
    )
    updater = SoftUpdate(loss, tau=0.05)
    opt = torch.optim.Adam(loss.parameters(), lr=3e-3)
    w = torch.randn(N_OBS) / N_OBS**0.5

    def batch(n=128):
        s = torch.randn(n, N_OBS)
        u = 2 * torch.rand(n, N_ACT) - 1
        best = torch.tanh(s @ w)[:, None].expand(n, N_ACT)
        return TensorDict(
            {
                "belief": s,
                ("next", "belief"): torch.randn(n, N_OBS),
                ("next", "decision_augmented"): torch.cat([s, torch.randn(n, 2)], -1),
                ("next", "applied_action"): u,
                ("next", "applied_valid"): torch.ones(n, 1, dtype=torch.bool),
                ("next", "reward"): -(u - best).square().sum(-1, keepdim=True),
                ("next", "done"): torch.ones(n, 1, dtype=torch.bool),
                ("next", "terminated"): torch.ones(n, 1, dtype=torch.bool),
            },
            [n],
        )

    def regret():
        td = batch(512)
        with torch.no_grad():
            loc, _ = loss.actor_network.module[0].module(td["next", "decision_augmented"])
            best = torch.tanh(td["belief"] @ w)[:, None]
            return (torch.tanh(loc) - best).square().sum(-1).mean().item()

    first_q, regret0 = None, regret()
    for step in range(300):
        out = loss(batch())
        opt.zero_grad()
        sum(out[k] for k in LOSSES).backward()
        opt.step()
        updater.step()
        if first_q is None:
            first_q = out["loss_qvalue"].item()
    last_q = sum(loss(batch(512))["loss_qvalue"].item() for _ in range(3)) / 3
    assert last_q < 0.2 * first_q, (first_q, last_q)
    assert regret() < 0.3 * regret0, (regret0, regret())


def test_set_keys_renamed_gives_same_losses():
    loss, td, noise = _make_loss(), _make_td(), _noise()
    expected = loss(td, noise=noise)
    renamed = TensorDict(
        {
            "x": td["next", "decision_augmented"],
            ("priv", "s"): td["belief"],
            ("next", "priv", "s_next"): td["next", "belief"],
            ("next", "u"): td["next", "applied_action"],
            ("next", "r"): td["next", "reward"],
            ("next", "d"): td["next", "done"],
            ("next", "term"): td["next", "terminated"],
            ("next", "ok"): td["next", "applied_valid"],
        },
        td.batch_size,
    )
    loss.set_keys(
        actor_input="x", aux_input=("priv", "s"), next_aux_input=("priv", "s_next"), applied_action="u",
        reward="r", done="d", terminated="term", valid="ok", priority="prio",
    )
    assert set(loss.in_keys) == {"x", ("priv", "s"), ("next", "priv", "s_next"), ("next", "u"), ("next", "r"), ("next", "d"), ("next", "term"), ("next", "ok")}
    got = loss(renamed, noise=noise)
    for k in LOSSES:
        torch.testing.assert_close(got[k], expected[k], msg=k)
    assert renamed["prio"].shape == (BATCH,)


def test_in_keys_and_missing_key():
    loss = _make_loss()
    td = _make_td()
    assert all(k in td.keys(True) for k in loss.in_keys)
    assert ("next", "decision_next_augmented") not in loss.in_keys  # AD-SAC never needs x_{j+1}
    del td["next", "applied_action"]
    with pytest.raises(KeyError, match="applied_action"):
        loss(td)


def test_gamma_and_batch_dims():
    loss, noise = _make_loss(), _noise()
    td = _make_td()
    loss.make_value_estimator(ValueEstimators.TD0, gamma=0.5)
    assert loss.gamma == 0.5
    flat = loss(td, noise=noise)
    torch.testing.assert_close(_by_hand(loss, td, noise)["loss_qvalue"].detach(), flat["loss_qvalue"].detach())
    shaped = loss(td.reshape(3, 4), noise=noise)
    for k in LOSSES:
        torch.testing.assert_close(shaped[k], flat[k], msg=k)


def test_fixed_alpha():
    loss = _make_loss(fixed_alpha=True)
    names = dict(loss.named_parameters())
    assert "log_alpha" not in names and "aux_sac.log_alpha" not in names
    out = loss(_make_td())
    assert not out["loss_alpha"].requires_grad and not out["loss_aux_alpha"].requires_grad


def test_actor_is_a_plain_make_actor_policy():
    # What acts in the env is saved and reloaded like a BSAC policy.
    loss = _make_loss()
    fresh = make_actor("augmented", N_X, _spec(), HIDDEN)
    fresh.load_state_dict(loss.actor_network.state_dict())
    out = fresh(TensorDict({"augmented": torch.randn(4, N_X)}, [4]))
    assert out["action"].shape == (4, N_ACT)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"alpha_init": 0.0}, "alpha_init"),
        ({"aux_alpha_init": -1.0}, "aux_alpha_init"),
        ({"num_qvalue_nets": 0}, "num_qvalue_nets"),
        ({"loss_function": "l3"}, "loss_function"),
        ({"gamma": 1.5}, "gamma"),
        ({"fixed_alpha": "yes"}, "fixed_alpha"),
        ({"target_entropy": "high"}, "target_entropy"),
    ],
)
def test_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        _make_loss(**kwargs)


def test_bad_networks_keys_and_noise():
    actor = make_actor("augmented", N_X, _spec(), HIDDEN)
    critic = make_critic(N_OBS, N_ACT, HIDDEN)
    with pytest.raises(ValueError, match="actor_network"):
        ADSACLoss(nn.Linear(3, 3), make_actor("belief", N_OBS, _spec(), HIDDEN), critic)
    with pytest.raises(ValueError, match="aux_actor_network"):
        ADSACLoss(actor, nn.Linear(3, 3), critic)
    with pytest.raises(ValueError, match="two different networks"):
        ADSACLoss(actor, actor, critic)
    loss = _make_loss()
    with pytest.raises(ValueError, match="not an accepted key"):
        loss.set_keys(next_actor_input="x")
    with pytest.raises(ValueError, match="relative to it"):
        loss.set_keys(next_aux_input=("next", "belief"))
    with pytest.raises(ValueError, match="str or a non-empty tuple"):
        loss.set_keys(aux_input=3)
    with pytest.raises(ValueError, match="noise"):
        loss(_make_td(), noise=torch.zeros(2, BATCH, N_ACT))


def test_state_dict_round_trip():
    loss, td, noise = _make_loss(seed=0), _make_td(), _noise()
    other = _make_loss(seed=7)
    other.load_state_dict(loss.state_dict())
    a, b = loss(td, noise=noise), other(td, noise=noise)
    for k in LOSSES:
        torch.testing.assert_close(a[k], b[k], msg=k)


def test_on_rows_of_the_real_delayed_env():
    from torchrl_teleop.env_factory import DelayConfig, make_env

    env = make_env("bsac", DelayConfig(delay=6), num_envs=2, seed=0)
    torch.manual_seed(0)
    rollout = env.rollout(12)  # random commands
    n_obs = rollout["belief"].shape[-1]
    n_x = rollout["next", "decision_augmented"].shape[-1]
    spec = env.action_spec[0] if env.action_spec.shape[:-1] else env.action_spec
    loss = ADSACLoss(
        make_actor("augmented", n_x, spec, HIDDEN),
        make_actor("belief", n_obs, spec, HIDDEN),
        make_critic(n_obs, spec.shape[-1], HIDDEN),
    )
    SoftUpdate(loss, tau=0.005)
    valid = rollout["next", "applied_valid"]
    assert bool(valid.any()) and not bool(valid.all())  # the initial fill is masked
    assert all(k in rollout.keys(True) for k in loss.in_keys)
    out = loss(rollout)
    assert all(torch.isfinite(out[k]) for k in out.keys())
    sum(out[k] for k in LOSSES).backward()
    assert rollout["td_error"].shape == rollout.batch_size
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in loss.actor_network.parameters())


def test_generic_long_delay_actor_path():
    # An actor off the tanh-Gaussian fast path (tanh_loc=True) is driven through get_dist.
    from tensordict.nn import NormalParamExtractor, TensorDictModule
    from torchrl.modules import ProbabilisticActor, TanhNormal

    from torchrl_teleop.modules import mlp

    torch.manual_seed(0)
    spec = _spec()
    actor = ProbabilisticActor(
        TensorDictModule(nn.Sequential(mlp(N_X, 2 * N_ACT, HIDDEN), NormalParamExtractor()), ["augmented"], ["loc", "scale"]),
        in_keys=["loc", "scale"], spec=spec, distribution_class=TanhNormal,
        distribution_kwargs={"low": spec.space.low, "high": spec.space.high, "tanh_loc": True}, return_log_prob=True,
    )
    loss = ADSACLoss(actor, make_actor("belief", N_OBS, spec, HIDDEN), make_critic(N_OBS, N_ACT, HIDDEN))
    assert loss._policy_net is None
    out = loss(_make_td())
    out["loss_actor"].backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in actor.parameters())
    assert all(p.grad is None for p in loss.qvalue_network.parameters())


def test_param_groups_partition_the_parameters_for_one_adam():
    loss = _make_loss()
    groups = loss.param_groups(1e-3, actor_lr=2e-4, critic_lr=5e-4)
    assert [g["name"] for g in groups] == ["actor", "aux_actor", "critic", "alpha"]
    assert [g["lr"] for g in groups] == [2e-4, 2e-4, 5e-4, 1e-3]
    ids = [id(p) for g in groups for p in g["params"]]
    assert sorted(ids) == sorted(id(p) for p in loss.parameters())
    opt = torch.optim.Adam(groups)
    before = [p.detach().clone() for p in loss.parameters()]
    out = loss(_make_td())
    sum(out[k] for k in LOSSES).backward()
    opt.step()
    assert all(not torch.equal(b, p) for b, p in zip(before, loss.parameters()))
    assert [g["name"] for g in _make_loss(fixed_alpha=True).param_groups()] == ["actor", "aux_actor", "critic"]
    with pytest.raises(ValueError, match="critic_lr"):
        loss.param_groups(critic_lr=0.0)
