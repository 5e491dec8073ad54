"""n-step returns on collected rows, for :class:`~torchrl_teleop.objectives.BSACLoss`.

torchrl's :class:`~torchrl.data.postprocs.MultiStep` shifts every entry under ``"next"``
by n steps. BSAC's rows keep some entries of the *current* decision under ``"next"``
(``("next", "decision_augmented")``, the actor's input x_j, and ``("next", "applied_action")``
become known one step late on a delayed link, see docs/keys.md), so shifting them all would
move the actor's input and the action away from the critic's belief. :func:`n_step_rows`
shifts only what a target bootstraps from (the loss's next actor input, next belief, done
and terminated), sums the rewards in between and writes the discount of each row's
bootstrap, ``gamma ** m``, which the loss reads with ``set_keys(discount="discount")``:

    y_t = sum_{k < m} gamma^k r_{t+k} + gamma^m (1 - terminated_{t+m-1}) V(b_{t+m}, x_{t+m}),

with ``m = min(n, steps to the episode's end, rows left in the batch)``. Rows near the end of
a batch get a shorter horizon (their target is still exact for that horizon), as with
torchrl's MultiStep. The returns are uncorrected for off-policy data, as in n-step SAC/TD3
variants; small n (3) is the usual choice.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> rows = TensorDict({("next", "reward"): torch.ones(1, 4, 1),
    ...                    ("next", "done"): torch.tensor([[[False], [False], [True], [False]]]),
    ...                    ("next", "terminated"): torch.tensor([[[False], [False], [True], [False]]]),
    ...                    ("next", "belief"): torch.arange(4.0).reshape(1, 4, 1)}, [1, 4])
    >>> out = n_step_rows(rows, 3, 0.5, shift=[("next", "belief")])
    >>> out["next", "reward"].flatten().tolist()  # 1 + .5 + .25, then stopped by the episode's end
    [1.75, 1.5, 1.0, 1.0]
    >>> out["discount"].flatten().tolist(), out["next", "belief"].flatten().tolist()
    ([0.125, 0.25, 0.5, 0.5], [2.0, 2.0, 2.0, 3.0])
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from torchrl_teleop._checks import check_int

__all__ = ["n_step_rows"]


def n_step_rows(
    rows: TensorDictBase,
    n: int,
    gamma: float,
    *,
    shift: Sequence[NestedKey],
    reward: NestedKey = ("next", "reward"),
    done: NestedKey = ("next", "done"),
    terminated: NestedKey = ("next", "terminated"),
    discount: NestedKey = "discount",
) -> TensorDictBase:
    """The rows of ``rows`` (batch shape ``[*B, T]``: T consecutive steps of each env)
    with n-step targets: ``reward`` summed with discount over the next m <= n steps of the
    same episode, ``shift`` keys and ``done`` / ``terminated`` taken from the m-th row,
    and ``discount`` = gamma ** m. ``n=1`` changes nothing but writes ``discount = gamma``.
    Returns a new TensorDict (``rows`` is not modified)."""
    n = check_int("n", low=1, value=n)
    if isinstance(gamma, bool) or not isinstance(gamma, (int, float)) or not 0.0 <= gamma <= 1.0:
        raise ValueError(f"gamma={gamma!r} must be a float in [0, 1]")
    if rows.ndim < 1:
        raise ValueError(f"rows must have a time dimension (batch shape [*B, T]), got batch shape {tuple(rows.batch_size)}")
    T, dim = rows.batch_size[-1], rows.ndim - 1
    r = rows.get(reward)
    d = rows.get(done).reshape(*rows.batch_size).bool()
    extra = (1,) * (r.ndim - d.ndim)  # the reward's trailing dims (usually one of size 1)
    t = torch.arange(T, device=d.device).expand_as(d)
    end = t.clone()  # the row each target bootstraps from
    total = r.clone()
    disc = torch.full(d.shape, float(gamma), dtype=r.dtype, device=r.device)
    alive = ~d  # the window of row t may go on past row t + k - 1
    for k in range(1, min(n, T)):
        # Row t + k's values at position t (the last k positions have none).
        r_k = torch.zeros_like(r)
        r_k.narrow(dim, 0, T - k).copy_(r.narrow(dim, k, T - k))
        d_k = torch.ones_like(d)
        d_k.narrow(dim, 0, T - k).copy_(d.narrow(dim, k, T - k))
        go = alive & (t + k < T)
        total = total + (go.to(r.dtype) * gamma**k).reshape(d.shape + extra) * r_k
        disc = torch.where(go, disc.new_tensor(gamma ** (k + 1)), disc)
        end = torch.where(go, t + k, end)
        alive = go & ~d_k
    out = rows.clone(False)
    out.set(reward, total)
    for key in dict.fromkeys([*shift, done, terminated]):
        v = rows.get(key)
        idx = end.reshape(*end.shape, *([1] * (v.ndim - end.ndim))).expand_as(v)
        out.set(key, torch.gather(v, dim, idx))
    out.set(discount, disc.unsqueeze(-1))
    return out


def loss_n_step_rows(loss, rows: TensorDictBase, n: int, shift: Sequence[str]) -> TensorDictBase:
    """:func:`n_step_rows` with a loss's own keys and gamma: ``shift`` names the loss's keys
    (``"next_belief"``, ...) that the target bootstraps from; reward, done, terminated and the
    ``discount`` key it writes are the loss's. Refused unless the loss reads a discount
    (``set_keys(discount="discount")``). The ``n_step_rows`` method of BSACLoss and VDPOLoss."""
    if loss._full_key("discount") is None:  # switched off (NO_KEY)
        raise ValueError("n_step_rows writes a per-row discount that the loss must read: "
                         "call set_keys(discount=\"discount\") first")
    f = loss._full_key
    return n_step_rows(rows, n, loss.gamma, shift=[f(k) for k in shift], reward=f("reward"),
                       done=f("done"), terminated=f("terminated"), discount=f("discount"))
