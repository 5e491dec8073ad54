"""CrossQ's critics in BSAC: batch-normalised EnsembleQNet, BSACLoss(crossq=True) against a
hand-written reference, BSACUpdater's policy delay and betas, and the recipe's options."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded

from torchrl_teleop.modules import make_actor, make_critic
from torchrl_teleop.objectives import BSACLoss, BSACUpdater
from torchrl_teleop.objectives.bsac import sample_tanh_gaussian

SPEC = Bounded(-torch.ones(3), torch.ones(3), (3,))


def _rows(n=32, seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorDict({
        "belief": torch.randn(n, 5, generator=g) * 3 + 1, ("next", "belief"): torch.randn(n, 5, generator=g),
        ("next", "decision_augmented"): torch.randn(n, 8, generator=g),
        ("next", "decision_next_augmented"): torch.randn(n, 8, generator=g),
        ("next", "applied_action"): torch.rand(n, 3, generator=g) * 2 - 1,
        ("next", "applied_valid"): torch.rand(n, 1, generator=g) < 0.8,
        ("next", "reward"): torch.randn(n, 1, generator=g),
        ("next", "done"): torch.zeros(n, 1, dtype=torch.bool),
        ("next", "terminated"): torch.rand(n, 1, generator=g) < 0.2,
    }, [n])


def _loss(seed=0, **kw):
    torch.manual_seed(seed)
    return BSACLoss(make_actor("augmented", 8, SPEC, hidden=(16, 16)), make_critic(5, 3, hidden=(16, 16), batch_norm=True),
                    action_spec=SPEC, gamma=0.9, crossq=True, **kw)


def test_batch_norm_critic_statistics():
    torch.manual_seed(0)
    q = make_critic(5, 3, hidden=(16, 16), batch_norm=True)
    assert [p.shape for p in q.param_list()] == [p.shape for p in make_critic(5, 3, hidden=(16, 16)).param_list()]
    obs, act = torch.randn(64, 5) * 4 + 2, torch.rand(64, 3)
    x = torch.cat([obs, act], -1)
    out = q.functional(q.param_list(), obs, act, batch_stats=True)
    # the running statistics moved by the momentum towards the batch's (unbiased variance, as torch)
    torch.testing.assert_close(q.bn_mean0[0, 0], 0.01 * x.mean(0))
    torch.testing.assert_close(q.bn_var0[0, 0], 0.99 + 0.01 * x.var(0, correction=1))
    # reference: normalise the input with the batch's statistics, then Linear -> norm -> ReLU per layer
    w = q.param_list()
    for m in range(2):
        h = (x - x.mean(0)) / torch.sqrt(x.var(0, correction=0) + q.bn_eps)
        for k in range(3):
            h = h @ w[2 * k][m] + w[2 * k + 1][m]
            if k < 2:
                h = torch.relu((h - h.mean(0)) / torch.sqrt(h.var(0, correction=0) + q.bn_eps))
        torch.testing.assert_close(out[m], h, rtol=1e-4, atol=1e-4)
    # the running statistics normalise in eval mode (and do not move); the batch is irrelevant
    mean0 = q.bn_mean0.clone()
    one = q.functional(q.param_list(), obs[:1], act[:1], batch_stats=False)
    torch.testing.assert_close(one, q.eval()(obs, act)[:, :1])
    assert torch.equal(q.bn_mean0, mean0)
    with pytest.raises(ValueError, match="alternatives"):
        make_critic(5, 3, layer_norm=True, batch_norm=True)
    with pytest.raises(ValueError, match="batch_norm"):
        make_critic(5, 3, batch_norm=1)


def test_crossq_loss_matches_reference():
    loss = _loss()
    rows = _rows()
    noise = torch.randn(2, 32, 3, generator=torch.Generator().manual_seed(1))
    qnet = loss.qvalue_network
    # the target copy is not read: scrambling it changes nothing
    with torch.no_grad():
        for p in loss.target_qvalue_network_params.values(True, True):
            p.mul_(-3.0)
    stats = [b.clone() for b in qnet.buffers()]
    out = loss(rows, noise=noise)

    # reference, from the state before the call
    for b, s in zip(qnet.buffers(), stats):
        b.copy_(s)
    net = loss._policy_net
    x, nx = rows["next", "decision_augmented"], rows["next", "decision_next_augmented"]
    b, nb = rows["belief"], rows["next", "belief"]
    with torch.no_grad():
        na, nlp = sample_tanh_gaussian(*net(nx), loss._action_mid, loss._action_half, noise[1])
    both = qnet.functional(qnet.param_list(), torch.cat([b, nb]), torch.cat([rows["next", "applied_action"], na]),
                           batch_stats=True).squeeze(-1)
    q, nq = both[:, :32], both[:, 32:].detach().amin(0)
    alpha = loss.alpha
    y = rows["next", "reward"][:, 0] + 0.9 * (~rows["next", "terminated"][:, 0]).float() * (nq - alpha * nlp)
    w = rows["next", "applied_valid"][:, 0].float()
    w = w / w.sum()
    ref_q = ((0.5 * (q - y.detach()) ** 2).sum(0) * w).sum()
    torch.testing.assert_close(out["loss_qvalue"], ref_q)
    a, lp = sample_tanh_gaussian(*net(x), loss._action_mid, loss._action_half, noise[0])
    q_pi = qnet.functional([p.detach() for p in qnet.param_list()], b, a, batch_stats=False).amin(0)[:, 0]
    torch.testing.assert_close(out["loss_actor"], ((alpha * lp - q_pi) * w).sum())
    # the joint batch matters: (b, a) normalised on its own gives another critic loss
    alone = qnet.functional(qnet.param_list(), b, rows["next", "applied_action"], batch_stats=True).squeeze(-1)
    assert not torch.allclose(((0.5 * (alone - y.detach()) ** 2).sum(0) * w).sum(), ref_q)


def test_crossq_needs_a_batch_norm_critic_and_back():
    actor = make_actor("augmented", 8, SPEC, hidden=(16, 16))
    with pytest.raises(ValueError, match="batch_norm=True"):
        BSACLoss(actor, make_critic(5, 3, hidden=(16, 16)), crossq=True)
    with pytest.raises(ValueError, match="crossq=True"):
        BSACLoss(actor, make_critic(5, 3, hidden=(16, 16), batch_norm=True))
    with pytest.raises(ValueError, match="crossq"):
        BSACLoss(actor, make_critic(5, 3, hidden=(16, 16)), crossq="yes")


def test_updater_policy_delay_betas_and_no_target_update():
    loss = _loss()
    up = BSACUpdater(loss, lr=1e-2, actor_every=3, betas=(0.5, 0.999))
    assert all(g["betas"] == (0.5, 0.999) for g in up.optimizer.param_groups)
    actor_w = next(loss.actor_network.parameters())
    target = [t.clone() for t in loss.critic_param_lists()[1]]
    rows = _rows()
    changed = []
    for _ in range(7):
        a0, c0, la0 = actor_w.detach().clone(), loss.qvalue_network.weight0.detach().clone(), loss.log_alpha.detach().clone()
        m = up.update(rows)
        changed.append((not torch.equal(a0, actor_w), not torch.equal(c0, loss.qvalue_network.weight0),
                        not torch.equal(la0, loss.log_alpha)))
        assert set(m) == {"loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy"}
    # the actor and alpha step on updates 0, 3, 6; the critic on all
    assert [c[0] for c in changed] == [True, False, False, True, False, False, True]
    assert [c[2] for c in changed] == [c[0] for c in changed]
    assert all(c[1] for c in changed)
    assert up.optimizer.state[actor_w]["step"] == 3 and up.optimizer.state[loss.qvalue_network.weight0]["step"] == 7
    for t, t0 in zip(loss.critic_param_lists()[1], target):  # crossq: the target copy stays as it was
        assert torch.equal(t, t0)
    with pytest.raises(ValueError, match="actor_every"):
        BSACUpdater(loss, actor_every=0)
    with pytest.raises(ValueError, match="betas"):
        BSACUpdater(loss, betas=(1.0, 0.999))


@pytest.mark.parametrize("adam", ["fused", "foreach"])
def test_a_critic_only_step_leaves_the_actors_adam_state(adam):
    """The fused fast path skips parameters without gradient, moments and step count
    included, as Optimizer.step does."""
    loss = _loss(seed=3, alpha_init=0.5)
    if adam == "fused" and not BSACUpdater._fused_ok(list(loss.parameters())):
        pytest.skip("fused Adam is not available here")
    up = BSACUpdater(loss, lr=1e-3, actor_every=2, adam=adam)
    actor_w = next(loss.actor_network.parameters())
    for i in range(4):
        state = {k: v.clone() for k, v in up.optimizer.state[actor_w].items()} if i else None
        up.update(_rows(seed=i))
        if i % 2:  # a critic-only step
            assert all(torch.equal(v, up.optimizer.state[actor_w][k]) for k, v in state.items())
    assert up.optimizer.state[actor_w]["step"] == 2
    assert up.optimizer.state[loss.qvalue_network.weight0]["step"] == 4
