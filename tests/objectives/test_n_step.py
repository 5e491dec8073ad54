"""n-step targets: n_step_rows against a per-row reference, BSAC's tuple untouched, the
loss's discount key, and the recipe's optim.n_step rows."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded

from torchrl_teleop.modules import make_actor, make_critic
from torchrl_teleop.objectives import BSACLoss, bsac_keys
from torchrl_teleop.objectives.nstep import n_step_rows

SPEC = Bounded(-torch.ones(3), torch.ones(3), (3,))


def _rows(E=3, T=12, p_done=0.2, seed=0):
    g = torch.Generator().manual_seed(seed)
    done = torch.rand(E, T, 1, generator=g) < p_done
    term = done & (torch.rand(E, T, 1, generator=g) < 0.5)  # some ends are truncations
    return TensorDict({
        ("next", "decision_augmented"): torch.randn(E, T, 8, generator=g),
        ("next", "decision_next_augmented"): torch.randn(E, T, 8, generator=g),
        ("next", "applied_action"): torch.rand(E, T, 3, generator=g) * 2 - 1,
        ("next", "applied_valid"): torch.rand(E, T, 1, generator=g) < 0.9,
        "belief": torch.randn(E, T, 5, generator=g),
        ("next", "belief"): torch.randn(E, T, 5, generator=g),
        ("next", "reward"): torch.randn(E, T, 1, generator=g),
        ("next", "done"): done,
        ("next", "terminated"): term,
    }, [E, T])


def _reference(rows, n, gamma):
    """Row by row: sum rewards until n steps, the episode's end (inclusive) or the batch's end."""
    E, T = rows.batch_size
    r, d = rows["next", "reward"][..., 0], rows["next", "done"][..., 0]
    out = {"reward": torch.zeros(E, T), "end": torch.zeros(E, T, dtype=torch.long), "disc": torch.zeros(E, T)}
    for e in range(E):
        for t in range(T):
            total, k = 0.0, 0
            while True:
                total += gamma**k * float(r[e, t + k])
                if d[e, t + k] or k + 1 == n or t + k + 1 == T:
                    break
                k += 1
            out["reward"][e, t], out["end"][e, t], out["disc"][e, t] = total, t + k, gamma ** (k + 1)
    return out


@pytest.mark.parametrize("n", [1, 2, 3, 5])
def test_n_step_rows_match_the_per_row_reference(n):
    rows, gamma = _rows(seed=n), 0.9
    shift = [("next", "decision_next_augmented"), ("next", "belief")]
    out = n_step_rows(rows, n, gamma, shift=shift)
    ref = _reference(rows, n, gamma)
    torch.testing.assert_close(out["next", "reward"][..., 0], ref["reward"])
    torch.testing.assert_close(out["discount"][..., 0], ref["disc"])
    idx = ref["end"]
    for key in [*shift, ("next", "done"), ("next", "terminated")]:
        v = rows[key]
        want = torch.stack([v[e, idx[e]] for e in range(v.shape[0])])
        assert torch.equal(out[key], want), key
    # BSAC's tuple (x_j, b_j, u_j, valid) stays the row's own: only the bootstrap moves
    for key in [("next", "decision_augmented"), ("next", "applied_action"), ("next", "applied_valid"), "belief"]:
        assert torch.equal(out[key], rows[key]), key
    assert torch.equal(rows["next", "reward"], _rows(seed=n)["next", "reward"])  # the input is not modified
    if n > 1:  # a wrong implementation that ignores episode ends would differ somewhere
        d = rows["next", "done"][..., 0]
        assert d[:, :-1].any()
        assert not torch.equal(out["next", "reward"], n_step_rows(rows.exclude(("next", "done")).update(
            {("next", "done"): torch.zeros_like(rows["next", "done"])}), n, gamma, shift=shift)["next", "reward"])


def test_n_step_rows_rejects_bad_arguments():
    rows = _rows()
    with pytest.raises(ValueError, match="n must be an integer >= 1, got 0"):
        n_step_rows(rows, 0, 0.9, shift=[])
    with pytest.raises(ValueError, match="gamma=1.5"):
        n_step_rows(rows, 2, 1.5, shift=[])


def _loss(gamma=0.9):
    torch.manual_seed(0)
    loss = BSACLoss(make_actor("augmented", 8, SPEC, hidden=(16, 16)), make_critic(5, 3, hidden=(16, 16)),
                    action_spec=SPEC, gamma=gamma)
    loss.set_keys(**bsac_keys("bsac"))
    return loss


def test_the_loss_reads_the_discount_key():
    rows = _rows().reshape(-1)
    noise = torch.randn(2, rows.shape[0], 3)
    plain = _loss()
    ref = plain(rows.clone(), noise=noise)
    keyed = _loss()
    keyed.set_keys(discount="discount")
    assert "discount" in keyed.in_keys and "discount" not in plain.in_keys
    with pytest.raises(KeyError, match="discount"):
        keyed(rows.clone(), noise=noise)
    same = keyed(rows.clone().set("discount", torch.full((rows.shape[0], 1), 0.9)), noise=noise)
    for k in ("loss_actor", "loss_qvalue", "loss_alpha"):
        torch.testing.assert_close(same[k], ref[k])
    other = keyed(rows.clone().set("discount", torch.full((rows.shape[0], 1), 0.5)), noise=noise)
    assert not torch.allclose(other["loss_qvalue"], ref["loss_qvalue"])
    torch.testing.assert_close(other["loss_actor"], ref["loss_actor"])  # the actor term has no target


def test_loss_n_step_rows_uses_its_keys_and_gamma():
    loss = _loss(gamma=0.5)
    rows = _rows()
    with pytest.raises(ValueError, match="set_keys\\(discount="):
        loss.n_step_rows(rows, 3)
    loss.set_keys(discount="discount")
    out = loss.n_step_rows(rows, 3)
    want = n_step_rows(rows, 3, 0.5, shift=[("next", "decision_next_augmented"), ("next", "belief")])
    assert (out == want).all()


def test_layer_norm_critic_normalises_hidden_layers():
    torch.manual_seed(0)
    plain = make_critic(5, 3, hidden=(16, 16))
    torch.manual_seed(0)
    normed = make_critic(5, 3, hidden=(16, 16), layer_norm=True)
    assert [p.shape for p in plain.param_list()] == [p.shape for p in normed.param_list()]
    obs, act = torch.randn(7, 5), torch.randn(7, 3)
    assert not torch.allclose(plain(obs, act), normed(obs, act))
    # a hidden layer's scale no longer reaches the output: scaling the first layer changes nothing
    params = normed.param_list()
    scaled = [params[0] * 10, params[1] * 10, *params[2:]]
    torch.testing.assert_close(normed.functional(scaled, obs, act), normed(obs, act), rtol=1e-4, atol=1e-4)
    with pytest.raises(ValueError, match="layer_norm"):
        make_critic(5, 3, layer_norm="yes")
