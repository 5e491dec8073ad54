"""VDPOLoss (VDPO): the reference SAC, belief regression and KL behaviour cloning by
hand, gradient routing, masking, termination, keys, targets, learning, real env rows."""

from __future__ import annotations

import copy
import warnings

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn

from torchrl.data import Bounded
from torchrl.modules import ProbabilisticActor, TanhNormal
from torchrl.objectives import SoftUpdate

from torchrl_teleop.modules import make_actor, make_critic
from torchrl_teleop.objectives import VDPOLoss

N_OBS, N_X, N_ACT, HIDDEN, BATCH = 5, 7, 2, (16, 16), 12
INVALID, TERMINATED, TRUNCATED = (1, 5), (3,), (4,)
LOSSES = ("loss_bc", "loss_belief", "loss_reference_actor", "loss_qvalue", "loss_alpha")


@pytest.fixture(autouse=True)
def _one_thread():
    # Small networks: one thread is fastest and does not fight a busy machine.
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _spec():
    return Bounded(torch.tensor([-1.0, -2.0]), torch.tensor([1.0, 3.0]), (N_ACT,))


def _make_loss(seed=0, **kwargs) -> VDPOLoss:
    torch.manual_seed(seed)
    kwargs.setdefault("alpha_init", 0.3)
    loss = VDPOLoss(
        make_actor("augmented", N_X, _spec(), HIDDEN),
        make_actor("belief", N_OBS, _spec(), HIDDEN),
        make_critic(N_OBS, N_ACT, HIDDEN),
        **kwargs,
    )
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
    return torch.randn(2, n, N_ACT, generator=torch.Generator().manual_seed(seed))


# ---------------------------------------------------------------------------
# The equations written out plainly.
# ---------------------------------------------------------------------------
def _q(params, i, s, a):
    h = torch.cat([s, a], -1)
    layers = len([k for k in params if k.startswith("weight")])
    for k in range(layers):
        h = h @ params[f"weight{k}"][i] + params[f"bias{k}"][i, 0]
        if k < layers - 1:
            h = torch.relu(h)
    return h.squeeze(-1)


def _loc_scale(actor, x):
    return actor.module[0].module(x)


def _sample(actor, x, eps):
    loc, scale = _loc_scale(actor, x)
    spec = _spec()
    mid, half = (spec.space.high + spec.space.low) / 2, (spec.space.high - spec.space.low) / 2
    u = loc + scale * eps
    t = torch.tanh(u)
    log_prob = torch.distributions.Normal(loc, scale).log_prob(u).sum(-1) - torch.log(half * (1 - t**2)).sum(-1)
    return mid + half * t, log_prob


def _encode(actor, x):
    """The delayed actor's hidden layers, by hand (Linear, ReLU, Linear, ReLU)."""
    linears = [m for m in actor.module[0].module if isinstance(m, nn.Linear)]
    h = x
    for lin in linears[:-1]:
        h = torch.relu(h @ lin.weight.t() + lin.bias)
    return h


def _by_hand(loss, td, noise, discount=None):
    online = dict(loss.qvalue_network.named_parameters())
    target = {k: v for k, v in loss.target_qvalue_network_params.items()}
    nets = range(2)
    ref = loss.reference_actor_network
    x, s, sn = td["next", "decision_augmented"], td["belief"], td["next", "belief"]
    u, r = td["next", "applied_action"], td["next", "reward"].squeeze(-1)
    not_term = (~td["next", "terminated"]).float().squeeze(-1)
    w = td["next", "applied_valid"].float().squeeze(-1)
    w = w / w.sum()
    alpha = loss.log_alpha.exp().detach()
    with torch.no_grad():
        an, lpn = _sample(ref, sn, noise[1])
        qn = torch.stack([_q(target, i, sn, an) for i in nets]).min(0).values
        g = loss.gamma if discount is None else discount
        y = r + g * not_term * (qn - alpha * lpn)
    loss_q = sum((0.5 * (_q(online, i, s, u) - y) ** 2) @ w for i in nets)
    a1, lp1 = _sample(ref, s, noise[0])
    loss_ref = (alpha * lp1 - torch.stack([_q(online, i, s, a1) for i in nets]).min(0).values) @ w
    dec = loss.belief_decoder
    s_hat = _encode(loss.actor_network, x) @ dec.weight.t() + dec.bias
    loss_belief = ((s_hat - s) ** 2).mean(-1) @ w
    loc, scale = _loc_scale(loss.actor_network, x)
    ref_loc, ref_scale = _loc_scale(ref, s)
    kl = torch.distributions.kl_divergence(
        torch.distributions.Normal(loc, scale), torch.distributions.Normal(ref_loc, ref_scale)
    ).sum(-1)
    return {
        "loss_bc": kl @ w,
        "loss_belief": loss_belief,
        "loss_reference_actor": loss_ref,
        "loss_qvalue": loss_q,
        "loss_alpha": -loss.log_alpha.detach() * (lp1.detach() @ w + float(loss.target_entropy)),
        "y": y,
        "s_hat": s_hat,
    }


def test_losses_match_the_equations_by_hand():
    loss, td, noise = _make_loss(), _make_td(), _noise()
    out = loss(td, noise=noise)
    ref = _by_hand(loss, td, noise)
    for k in LOSSES:
        torch.testing.assert_close(out[k].detach(), ref[k].detach(), msg=k)
    torch.testing.assert_close(out["alpha"], torch.tensor(0.3))
    torch.testing.assert_close(loss.predict_belief(td["next", "decision_augmented"]), ref["s_hat"])


def test_n_step_discount_enters_the_reference_target_only():
    """set_keys(discount=...): the reference critic bootstraps with each row's discount; the
    other terms do not read it; a missing discount is a KeyError naming it."""
    loss, td, noise = _make_loss(), _make_td(), _noise()
    plain = loss(td.clone(), noise=noise)
    loss.set_keys(discount="discount")
    assert "discount" in loss.in_keys
    with pytest.raises(KeyError, match="discount"):
        loss(td.clone(), noise=noise)
    same = loss(td.clone().set("discount", torch.full((BATCH, 1), loss.gamma)), noise=noise)
    for k in LOSSES:
        torch.testing.assert_close(same[k], plain[k], msg=k)
    disc = torch.linspace(0.2, 0.9, BATCH)
    out = loss(td.clone().set("discount", disc[:, None]), noise=noise)
    ref = _by_hand(loss, td, noise, discount=disc)
    for k in LOSSES:
        torch.testing.assert_close(out[k].detach(), ref[k].detach(), msg=k)
    assert not torch.allclose(out["loss_qvalue"], plain["loss_qvalue"])
    for k in ("loss_bc", "loss_belief", "loss_reference_actor"):
        torch.testing.assert_close(out[k], plain[k], msg=k)


def test_n_step_rows_shift_the_next_true_state_only():
    """VDPOLoss.n_step_rows: nstep.n_step_rows with the loss's gamma, shifting the next belief
    (not the delayed actor's input, the applied command or the row mask); refused without the
    discount key."""
    from torchrl_teleop.objectives.nstep import n_step_rows

    loss = _make_loss(gamma=0.5)
    rows = _make_td(n=12).reshape(2, 6)
    with pytest.raises(ValueError, match="set_keys\\(discount="):
        loss.n_step_rows(rows, 3)
    loss.set_keys(discount="discount")
    out = loss.n_step_rows(rows, 3)
    assert (out == n_step_rows(rows, 3, 0.5, shift=[("next", "belief")])).all()
    for key in (("next", "decision_augmented"), ("next", "applied_action"), ("next", "applied_valid"), "belief"):
        assert torch.equal(out[key], rows[key]), key
    # row (0, 0) has three steps ahead without a done: its target reads s_{t+3}
    assert torch.equal(out["next", "belief"][0, 0], rows["next", "belief"][0, 2])
    assert out["discount"][0, 0].item() == 0.125


def test_bc_is_the_kl_from_the_delayed_to_the_reference_policy_at_the_true_state():
    loss, td = _make_loss(), _make_td()
    td["next", "applied_valid"] = torch.ones(BATCH, 1, dtype=torch.bool)
    bc = loss(td)["loss_bc"].detach()
    # The direction matters: KL(pi || pi_ref), not KL(pi_ref || pi).
    x, s = td["next", "decision_augmented"], td["belief"]
    loc, scale = _loc_scale(loss.actor_network, x)
    ref_loc, ref_scale = _loc_scale(loss.reference_actor_network, s)
    reverse = torch.distributions.kl_divergence(
        torch.distributions.Normal(ref_loc, ref_scale), torch.distributions.Normal(loc, scale)
    ).sum(-1).mean()
    assert abs(bc - reverse.detach()) > 1e-3
    # The reference reads the TRUE state (the belief key), not the predicted one.
    td2 = td.clone()
    td2["belief"] = td2["belief"] + 1.0
    assert not torch.allclose(loss(td2)["loss_bc"], bc)
    # And it is the KL of the squashed policies themselves (same box, same bijection):
    # a Monte Carlo estimate E_{a ~ pi}[log pi(a) - log pi_ref(a)] agrees.
    torch.manual_seed(3)
    rows = slice(0, 3)
    d = TanhNormal(loc[rows].detach(), scale[rows].detach(), low=_spec().space.low, high=_spec().space.high)
    d_ref = TanhNormal(ref_loc[rows].detach(), ref_scale[rows].detach(), low=_spec().space.low, high=_spec().space.high)
    a = d.sample((40000,))
    a = torch.maximum(torch.minimum(a, _spec().space.high - 1e-5), _spec().space.low + 1e-5)
    mc = (d.log_prob(a) - d_ref.log_prob(a)).mean(0)
    kl = torch.distributions.kl_divergence(
        torch.distributions.Normal(loc[rows], scale[rows]), torch.distributions.Normal(ref_loc[rows], ref_scale[rows])
    ).sum(-1).detach()
    torch.testing.assert_close(mc, kl, atol=0.05, rtol=0.05)


def test_reference_target_bootstraps_on_the_reference_actor():
    loss, td, noise = _make_loss(), _make_td(), _noise()
    base = loss(td, noise=noise)["loss_qvalue"].detach()
    with torch.no_grad():
        for p in loss.actor_network.parameters():  # the delayed actor plays no part in it
            p.add_(1.0)
    torch.testing.assert_close(loss(td, noise=noise)["loss_qvalue"].detach(), base)
    with torch.no_grad():
        for p in loss.reference_actor_network.parameters():
            p.add_(0.5)
    assert not torch.allclose(loss(td, noise=noise)["loss_qvalue"].detach(), base)


def test_terminated_rows_do_not_bootstrap_truncated_rows_do():
    loss, td, noise = _make_loss(), _make_td(), _noise()
    loss(td, noise=noise)
    (t,), (k,) = TERMINATED, TRUNCATED
    torch.testing.assert_close(_by_hand(loss, td, noise)["y"][t], td["next", "reward"][t, 0])
    base = td["td_error"].clone()
    td2 = td.clone()
    td2["next", "belief"][t] += 5.0
    loss(td2, noise=noise)
    torch.testing.assert_close(td2["td_error"], base)
    td3 = td.clone()
    td3["next", "belief"][k] += 5.0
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


def _owners(loss):
    linears = [m for m in loss.actor_network.module[0].module if isinstance(m, nn.Linear)]
    head = list(linears[-1].parameters())
    return {
        "head": head,
        "encoder": [p for m in linears[:-1] for p in m.parameters()],
        "decoder": list(loss.belief_decoder.parameters()),
        "reference": list(loss.reference_actor_network.parameters()),
        "critic": list(loss.qvalue_network.parameters()),
        "alpha": [loss.log_alpha],
    }


def test_owners_cover_every_parameter():
    loss = _make_loss()
    owned = [id(p) for ps in _owners(loss).values() for p in ps]
    assert sorted(owned) == sorted(id(p) for p in loss.parameters())


@pytest.mark.parametrize(
    "term, through, owners",
    [
        ("loss_bc", True, {"head", "encoder"}),
        ("loss_bc", False, {"head"}),  # VDPO's own split: BC trains the policy head only
        ("loss_belief", True, {"encoder", "decoder"}),
        ("loss_reference_actor", True, {"reference"}),
        ("loss_qvalue", True, {"critic"}),
        ("loss_alpha", True, {"alpha"}),
    ],
)
def test_each_loss_reaches_only_its_parameters(term, through, owners):
    loss = _make_loss(bc_through_encoder=through)
    loss(_make_td(), noise=_noise())[term].backward()
    for name, params in _owners(loss).items():
        flags = [p.grad is not None and bool(p.grad.abs().sum() > 0) for p in params]
        if name in owners:
            assert all(flags), (term, name, flags)
        else:
            assert not any(flags), (term, name, flags)
    assert all(t.grad is None for t in loss.target_qvalue_network_params.values(True, True))


def test_torchrl_soft_update_works_on_the_loss():
    loss = _make_loss()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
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
    # One-step episodes: r(s, u) = -|u - tanh(w . s)|^2. The reference learns it by
    # SAC on s; the delayed actor sees s mixed into x and is cloned onto the
    # reference; the belief learns to read s back from x.
    torch.manual_seed(0)
    spec = Bounded(-torch.ones(N_ACT), torch.ones(N_ACT), (N_ACT,))
    loss = VDPOLoss(
        make_actor("augmented", N_OBS + 2, spec, (32, 32)),
        make_actor("belief", N_OBS, spec, (32, 32)),
        make_critic(N_OBS, N_ACT, (32, 32)),
        alpha_init=0.01,
        fixed_alpha=True,
    )
    updater = SoftUpdate(loss, tau=0.05)
    opt = torch.optim.Adam(loss.parameters(), lr=3e-3)
    w = torch.randn(N_OBS) / N_OBS**0.5
    mix = torch.randn(N_OBS + 2, N_OBS + 2)

    def batch(n=128):
        s = torch.randn(n, N_OBS)
        u = 2 * torch.rand(n, N_ACT) - 1
        best = torch.tanh(s @ w)[:, None].expand(n, N_ACT)
        return TensorDict(
            {
                "belief": s,
                ("next", "belief"): torch.randn(n, N_OBS),
                ("next", "decision_augmented"): torch.cat([s, torch.randn(n, 2)], -1) @ mix,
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
            loc, _ = _loc_scale(loss.actor_network, td["next", "decision_augmented"])
            best = torch.tanh(td["belief"] @ w)[:, None]
            return (torch.tanh(loc) - best).square().sum(-1).mean().item()

    first, regret0 = None, regret()
    for _ in range(300):
        out = loss(batch())
        opt.zero_grad()
        sum(out[k] for k in LOSSES).backward()
        opt.step()
        updater.step()
        if first is None:
            first = {k: out[k].item() for k in LOSSES}
    td = batch(512)
    last = loss(td)
    assert last["loss_qvalue"].item() < 0.2 * first["loss_qvalue"], (first, last)
    assert last["loss_belief"].item() < 0.35 * first["loss_belief"], (first, last)
    # BC: the trained delayed actor is far closer to the (final, near-deterministic)
    # reference than an untrained one is.
    fresh = copy.deepcopy(loss)
    torch.manual_seed(1)
    for m in fresh.actor_network.modules():
        if isinstance(m, nn.Linear):
            m.reset_parameters()
    assert last["loss_bc"].item() < 0.3 * fresh(td)["loss_bc"].item(), (last["loss_bc"], fresh(td)["loss_bc"])
    assert regret() < 0.5 * regret0, (regret0, regret())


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
        actor_input="x", belief=("priv", "s"), next_belief=("priv", "s_next"), applied_action="u",
        reward="r", done="d", terminated="term", valid="ok",
    )
    assert all(k in renamed.keys(True) for k in loss.in_keys)
    got = loss(renamed, noise=noise)
    for k in LOSSES:
        torch.testing.assert_close(got[k], expected[k], msg=k)


def test_in_keys_and_missing_key():
    loss, td = _make_loss(), _make_td()
    assert all(k in td.keys(True) for k in loss.in_keys)
    del td["belief"]
    with pytest.raises(KeyError, match="belief"):
        loss(td)


def test_actor_is_a_plain_make_actor_policy():
    # The delayed actor is saved and reloaded like a BSAC policy; the belief
    # decoder is the loss's own, not part of the policy.
    loss = _make_loss()
    fresh = make_actor("augmented", N_X, _spec(), HIDDEN)
    fresh.load_state_dict(loss.actor_network.state_dict())
    assert not any("decoder" in k for k in loss.actor_network.state_dict())
    assert fresh(TensorDict({"augmented": torch.randn(4, N_X)}, [4]))["action"].shape == (4, N_ACT)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"alpha_init": 0.0}, "alpha_init"),
        ({"num_qvalue_nets": 0}, "num_qvalue_nets"),
        ({"loss_function": "l3"}, "loss_function"),
        ({"gamma": -0.1}, "gamma"),
        ({"bc_through_encoder": 1}, "bc_through_encoder"),
    ],
)
def test_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        _make_loss(**kwargs)


def test_bad_networks_keys_and_shapes():
    actor = make_actor("augmented", N_X, _spec(), HIDDEN)
    ref = make_actor("belief", N_OBS, _spec(), HIDDEN)
    critic = make_critic(N_OBS, N_ACT, HIDDEN)
    with pytest.raises(ValueError, match="two different networks"):
        VDPOLoss(actor, actor, critic)
    with pytest.raises(ValueError, match="reference_actor_network"):
        VDPOLoss(actor, nn.Linear(3, 3), critic)
    other_box = Bounded(-torch.ones(N_ACT), torch.ones(N_ACT), (N_ACT,))
    with pytest.raises(ValueError, match="same action box"):
        VDPOLoss(actor, make_actor("belief", N_OBS, other_box, HIDDEN), critic)
    # An actor whose network has no hidden layer has no belief encoder.
    flat = ProbabilisticActor(
        TensorDictModule(nn.Sequential(nn.Linear(N_X, 2 * N_ACT), NormalParamExtractor()), ["augmented"], ["loc", "scale"]),
        in_keys=["loc", "scale"], distribution_class=TanhNormal,
        distribution_kwargs={"low": _spec().space.low, "high": _spec().space.high}, return_log_prob=True,
    )
    with pytest.raises(ValueError, match="make_actor"):
        VDPOLoss(flat, ref, critic)
    loss = _make_loss()
    with pytest.raises(ValueError, match="relative to it"):
        loss.set_keys(next_belief=("next", "belief"))
    with pytest.raises(ValueError, match="not an accepted key"):
        loss.set_keys(aux_input="belief")
    with pytest.raises(ValueError, match="noise"):
        loss(_make_td(), noise=torch.zeros(3, BATCH, N_ACT))
    td = _make_td()
    td["belief"] = torch.zeros(BATCH, N_OBS + 1)
    with pytest.raises(ValueError, match="features"):
        loss(td)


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
    loss = VDPOLoss(
        make_actor("augmented", n_x, spec, HIDDEN),
        make_actor("belief", n_obs, spec, HIDDEN),
        make_critic(n_obs, spec.shape[-1], HIDDEN),
    )
    SoftUpdate(loss, tau=0.005)
    valid = rollout["next", "applied_valid"]
    assert bool(valid.any()) and not bool(valid.all())
    assert all(k in rollout.keys(True) for k in loss.in_keys)
    out = loss(rollout)
    assert all(torch.isfinite(out[k]) for k in out.keys())
    sum(out[k] for k in LOSSES).backward()
    assert rollout["td_error"].shape == rollout.batch_size
    assert loss.predict_belief(rollout["next", "decision_augmented"]).shape == rollout["belief"].shape
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in loss.actor_network.parameters())


def test_param_groups_partition_the_parameters_for_one_adam():
    loss = _make_loss()
    groups = loss.param_groups(1e-3, actor_lr=2e-4)
    assert [g["name"] for g in groups] == ["actor", "reference_actor", "critic", "alpha"]
    assert [g["lr"] for g in groups] == [2e-4, 2e-4, 1e-3, 1e-3]
    assert any(p is loss.belief_decoder.weight for p in groups[0]["params"])
    ids = [id(p) for g in groups for p in g["params"]]
    assert sorted(ids) == sorted(id(p) for p in loss.parameters())
    opt = torch.optim.Adam(groups)
    out = loss(_make_td())
    sum(out[k] for k in LOSSES).backward()
    opt.step()
    with pytest.raises(ValueError, match="lr"):
        loss.param_groups(lr=-1.0)
