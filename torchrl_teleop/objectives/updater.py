"""BSACUpdater: one full BSAC gradient step (losses, backward, Adam, target update).

Why a separate object: the update is the inner loop of training, and most
of its time at batch 256 on a CPU is fixed per-call overhead, not FLOPs. The
updater therefore

- reads the input tensors once and runs :meth:`BSACLoss._losses` on plain
  tensors (the critics are one batched ensemble, the target likewise);
- backpropagates the three loss terms in ONE backward pass: each term only
  reaches its own parameters (the actor term sees detached critic weights,
  the target is computed without grad), so the sum gives every parameter
  exactly its own loss's gradient, as with torchrl's SACLoss + one optimiser;
- steps all parameters with one fused (or foreach) Adam;
- soft-updates the target critic with ``torch._foreach_lerp_``;
- returns detached tensors, never calling ``.item()`` (no host sync on GPUs).

Semantics equal ``loss(td)`` + ``(loss_actor + loss_qvalue +
loss_alpha).backward()`` + ``Adam.step()`` + ``SoftUpdate.step()``.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from torchrl_teleop._checks import check_positive
from torchrl_teleop.objectives.bsac import BSACLoss

__all__ = ["BSACUpdater", "LossUpdater"]

_ADAM_IMPLS = ("auto", "fused", "foreach", "for")


def _check_tau(tau) -> float:
    """The target soft-update rate, a float in (0, 1]."""
    if isinstance(tau, bool) or not isinstance(tau, (int, float)) or not 0.0 < tau <= 1.0:
        raise ValueError(f"tau must be a float in (0, 1], got {tau!r}")
    return float(tau)


class BSACUpdater:
    """Runs full BSAC updates for a :class:`BSACLoss`.

    Args:
        loss (BSACLoss): the loss (any algorithm's keys).

    Keyword Args:
        lr (float): Adam learning rate of all parameters unless overridden.
            Default 3e-4.
        actor_lr, critic_lr, alpha_lr (float, optional): per-group overrides.
        tau (float): target critic soft-update rate in (0, 1]:
            target <- (1 - tau) * target + tau * online. Default 0.005. A
            ``crossq`` loss has no target to update (``tau`` is not used).
        actor_every (int): the actor and the temperature step on every
            ``actor_every``-th update only (CrossQ's and TD3's policy delay; the
            first update is one of them); the critic steps on every update.
            Default 1.
        betas (tuple of two floats): Adam's (beta1, beta2) for every group.
            Default (0.9, 0.999); CrossQ uses beta1 = 0.5.
        adam (str): ``"auto"`` (fused where torch supports it, else foreach),
            ``"fused"``, ``"foreach"`` or ``"for"``.

    Attributes:
        optimizer (torch.optim.Adam): one Adam with groups "actor", "critic"
            and (unless ``fixed_alpha``) "alpha".

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from torchrl_teleop.modules import make_actor, make_critic
        >>> from torchrl_teleop.objectives import BSACLoss, BSACUpdater
        >>> spec = Bounded(-torch.ones(3), torch.ones(3), (3,))
        >>> loss = BSACLoss(make_actor("augmented", 56, spec), make_critic(37, 3))
        >>> updater = BSACUpdater(loss, lr=3e-4, tau=0.005)
        >>> n = 16
        >>> td = TensorDict({
        ...     "belief": torch.randn(n, 37), ("next", "belief"): torch.randn(n, 37),
        ...     ("next", "decision_augmented"): torch.randn(n, 56),
        ...     ("next", "decision_next_augmented"): torch.randn(n, 56),
        ...     ("next", "applied_action"): spec.rand((n,)),
        ...     ("next", "applied_valid"): torch.ones(n, 1, dtype=torch.bool),
        ...     ("next", "reward"): torch.randn(n, 1),
        ...     ("next", "done"): torch.zeros(n, 1, dtype=torch.bool),
        ...     ("next", "terminated"): torch.zeros(n, 1, dtype=torch.bool)}, [n])
        >>> metrics = updater.update(td)  # dict of detached 0-dim tensors
        >>> sorted(metrics)
        ['alpha', 'entropy', 'loss_actor', 'loss_alpha', 'loss_qvalue']
        >>> floats = {k: v.item() for k, v in metrics.items()}  # sync only when logging
    """

    def __init__(
        self,
        loss: BSACLoss,
        *,
        lr: float = 3e-4,
        actor_lr: float | None = None,
        critic_lr: float | None = None,
        alpha_lr: float | None = None,
        tau: float = 0.005,
        adam: str = "auto",
        actor_every: int = 1,
        betas: tuple[float, float] = (0.9, 0.999),
    ) -> None:
        if not isinstance(loss, BSACLoss):
            raise ValueError(f"loss must be a BSACLoss, got {type(loss).__name__}")
        _check_tau(tau)
        if isinstance(actor_every, bool) or not isinstance(actor_every, int) or actor_every < 1:
            raise ValueError(f"actor_every must be an int >= 1, got {actor_every!r}")
        betas = tuple(betas) if isinstance(betas, (tuple, list)) else betas
        if not (isinstance(betas, tuple) and len(betas) == 2
                and all(isinstance(b, (int, float)) and not isinstance(b, bool) and 0.0 <= b < 1.0 for b in betas)):
            raise ValueError(f"betas must be two floats in [0, 1), got {betas!r}")
        self.actor_every = actor_every
        self._steps = 0  # updates so far (a resumed training sets it to its count)
        self._last_actor = None  # the last actor step's metrics, reported on critic-only steps
        if adam not in _ADAM_IMPLS:
            raise ValueError(f"adam must be one of {_ADAM_IMPLS}, got {adam!r}")
        lr = check_positive("lr", lr)
        self.loss = loss
        self.tau = float(tau)
        groups = [
            {"params": list(loss.actor_network.parameters()), "lr": check_positive("actor_lr", lr if actor_lr is None else actor_lr), "name": "actor"},
            {"params": list(loss.qvalue_network.parameters()), "lr": check_positive("critic_lr", lr if critic_lr is None else critic_lr), "name": "critic"},
        ]
        if not loss.fixed_alpha:
            groups.append({"params": [loss.log_alpha], "lr": check_positive("alpha_lr", lr if alpha_lr is None else alpha_lr), "name": "alpha"})
        params = [p for g in groups for p in g["params"]]
        if adam == "auto":
            adam = "fused" if self._fused_ok(params) else "foreach"
        kwargs = {"fused": True} if adam == "fused" else {"foreach": adam == "foreach"}
        self.adam_impl = adam
        self.optimizer = torch.optim.Adam(groups, betas=(float(betas[0]), float(betas[1])), **kwargs)
        self._params = params
        self._fast_adam = None  # built after the first step, see _adam_step
        # The updater owns the target update: silence torchrl's "no target
        # updater" warning the way SoftUpdate does.
        loss.declare_target_updater()

    @staticmethod
    def _fused_ok(params) -> bool:
        try:
            torch.optim.Adam([torch.nn.Parameter(torch.zeros(1, device=params[0].device))], fused=True)
        except (RuntimeError, ValueError):
            return False
        return all(p.dtype in (torch.float16, torch.bfloat16, torch.float32, torch.float64) for p in params)

    def _adam_step(self) -> None:
        """``optimizer.step()``; for fused Adam, the same kernel called directly.

        ``Optimizer.step`` spends a noticeable share of a small update in
        Python bookkeeping (hooks, grouping by device, per-group loops). Once
        the state exists, the fused path calls ``torch._fused_adam_`` once per
        distinct hyper-parameter set on the optimiser's own state tensors, so
        ``optimizer.state_dict()`` / ``load_state_dict()`` and learning-rate
        changes in ``param_groups`` keep working (the cache is rebuilt when
        the state tensors are replaced).
        """
        opt = self.optimizer
        fast = self._fast_adam
        if fast is not None:
            state_obj, first_avg, plan = fast
            if opt.state is not state_obj or opt.state[self._params[0]].get("exp_avg") is not first_avg:
                fast = None
        if fast is None:
            opt.step()
            self._fast_adam = self._plan_fast_adam()
            return
        # Groups that share hyper-parameters (the usual single lr) go in one call.
        calls: dict = {}
        for group, params, avgs, sqs, steps in fast[2]:
            key = (group["lr"], group["betas"], group["weight_decay"], group["eps"])
            c = calls.setdefault(key, ([], [], [], [], []))
            c[0].extend(params)
            c[2].extend(avgs)
            c[3].extend(sqs)
            c[4].extend(steps)
        for (lr, (beta1, beta2), weight_decay, eps), (params, grads, avgs, sqs, steps) in calls.items():
            grads.extend(p.grad for p in params)
            if any(g is None for g in grads):
                # Parameters without a gradient (the actor on a critic-only step) are
                # skipped, state and step count included, as Optimizer.step skips them.
                keep = [i for i, g in enumerate(grads) if g is not None]
                if not keep:
                    continue
                params, grads, avgs, sqs, steps = ([xs[i] for i in keep] for xs in (params, grads, avgs, sqs, steps))
            torch._foreach_add_(steps, 1)
            torch._fused_adam_(
                params, grads, avgs, sqs, [], steps,
                amsgrad=False, lr=lr, beta1=beta1, beta2=beta2, weight_decay=weight_decay,
                eps=eps, maximize=False, grad_scale=None, found_inf=None,
            )

    def _plan_fast_adam(self):
        opt = self.optimizer
        if self.adam_impl != "fused":
            return None
        plan = []
        for group in opt.param_groups:
            if group["amsgrad"] or group["maximize"] or group.get("decoupled_weight_decay", False) or group.get("differentiable", False):
                return None
            if not isinstance(group["lr"], float):
                return None
            ps = group["params"]
            st = [opt.state.get(p, {}) for p in ps]
            if any("exp_avg" not in s for s in st):
                return None
            plan.append((group, ps, [s["exp_avg"] for s in st], [s["exp_avg_sq"] for s in st], [s["step"] for s in st]))
        return (opt.state, opt.state[self._params[0]]["exp_avg"], plan)

    @property
    def step_count(self) -> int:
        """The updates made so far; it sets the phase of the policy delay (``actor_every``),
        so a resumed training sets it to its own count."""
        return self._steps

    @step_count.setter
    def step_count(self, value: int) -> None:
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise ValueError(f"step_count must be an integer >= 0, got {value!r}")
        self._steps = value

    @torch.no_grad()
    def soft_update(self) -> None:
        """target <- target + tau * (online - target), for every critic tensor at once."""
        online, target = self.loss.critic_param_lists()
        torch._foreach_lerp_(target, online, self.tau)

    def update(self, tensordict: TensorDictBase, *, noise: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """One full update on a batch of rows.

        Args:
            tensordict: rows with the loss's keys (any batch shape; flattened).
            noise: optional (2, N, A) standard-normal draws for the actor term's
                and the next action's reparametrisation (tests); drawn if None.

        Returns:
            dict with detached 0-dim tensors ``loss_actor``, ``loss_qvalue``,
            ``loss_alpha``, ``alpha`` (the value used in this step, before the
            step changes it) and ``entropy`` (-mean log pi over valid rows).
        """
        loss = self.loss
        actor_step = self._steps % self.actor_every == 0
        self._steps += 1
        loss_actor, loss_qvalue, loss_alpha, alpha, entropy = loss.loss_terms(
            *loss.read_inputs(tensordict), noise=noise, actor=actor_step)
        for p in self._params:  # zero_grad(set_to_none=True), without its bookkeeping
            p.grad = None
        if not actor_step:
            total = loss_qvalue
        elif loss_alpha.requires_grad:
            total = loss_actor + loss_qvalue + loss_alpha
        else:
            total = loss_actor + loss_qvalue
        total.backward()
        self._adam_step()
        if not loss.crossq:
            self.soft_update()
        if not actor_step:  # the actor's terms as of its last step (NaN before this updater's first)
            if self._last_actor is None:
                nan = torch.full((), float("nan"), device=loss_qvalue.device)
                self._last_actor = (nan, nan, loss.alpha, nan)
            loss_actor, loss_alpha, alpha, entropy = self._last_actor
        elif self.actor_every > 1:
            self._last_actor = (loss_actor.detach(), loss_alpha.detach(), alpha, entropy)
        return {
            "loss_actor": loss_actor.detach(),
            "loss_qvalue": loss_qvalue.detach(),
            "loss_alpha": loss_alpha.detach(),
            "alpha": alpha,
            "entropy": entropy,
        }


class LossUpdater:
    """One gradient step of any loss of this library that names its parameter groups
    (:class:`~torchrl_teleop.objectives.ADSACLoss`, :class:`~torchrl_teleop.objectives.VDPOLoss`):
    ``loss(td)``, one backward pass on the sum of its ``loss_*`` terms (each reaches only
    its own parameters), one Adam step over ``loss.param_groups(...)`` and torchrl's
    ``SoftUpdate`` of the target critics. The interface of :class:`BSACUpdater`
    (``optimizer``, ``update(td) -> dict``), without its fused fast path.

    Args:
        loss: a loss with ``param_groups(lr, actor_lr=...)``.

    Keyword Args:
        lr (float): Adam learning rate of every group. Default 3e-4.
        actor_lr (float, optional): the actors' learning rate. Defaults to ``lr``.
        tau (float): target soft-update rate in (0, 1]. Default 0.005.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from torchrl_teleop.modules import make_actor, make_critic
        >>> from torchrl_teleop.objectives import ADSACLoss, LossUpdater
        >>> spec = Bounded(-torch.ones(3), torch.ones(3), (3,))
        >>> loss = ADSACLoss(make_actor("augmented", 56, spec), make_actor("belief", 37, spec), make_critic(37, 3))
        >>> updater = LossUpdater(loss, lr=3e-4, tau=0.005)
        >>> n = 16
        >>> td = TensorDict({
        ...     "belief": torch.randn(n, 37), ("next", "belief"): torch.randn(n, 37),
        ...     ("next", "decision_augmented"): torch.randn(n, 56),
        ...     ("next", "applied_action"): spec.rand((n,)),
        ...     ("next", "applied_valid"): torch.ones(n, 1, dtype=torch.bool),
        ...     ("next", "reward"): torch.randn(n, 1),
        ...     ("next", "done"): torch.zeros(n, 1, dtype=torch.bool),
        ...     ("next", "terminated"): torch.zeros(n, 1, dtype=torch.bool)}, [n])
        >>> sorted(updater.update(td))[:3]
        ['alpha', 'aux_alpha', 'aux_entropy']
    """

    def __init__(self, loss, *, lr: float = 3e-4, actor_lr: float | None = None, tau: float = 0.005):
        from torchrl.objectives import SoftUpdate

        if not callable(getattr(loss, "param_groups", None)):
            raise ValueError(f"LossUpdater needs a loss with param_groups(); {type(loss).__name__} has none "
                             "(use BSACUpdater for BSACLoss)")
        tau = _check_tau(tau)
        self.loss = loss
        self.optimizer = torch.optim.Adam(loss.param_groups(check_positive("lr", lr), actor_lr=actor_lr))
        self.target = SoftUpdate(loss, tau=tau)

    #: The updates made so far (no phase to keep: every update steps every group).
    step_count = 0

    def update(self, td: TensorDictBase) -> dict:
        out = self.loss(td)
        total = sum(v for k, v in out.items() if k.startswith("loss_"))
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        self.optimizer.step()
        self.target.step()
        return {k: v.detach() for k, v in out.items()}
