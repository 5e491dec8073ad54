"""ADSACLoss: Auxiliary-Delayed SAC (AD-RL's AD-SAC) as a TorchRL LossModule.

Wu et al., "Boosting Reinforcement Learning with Strongly Delayed Feedback
Through Auxiliary Short Delays" (AD-RL), ICML 2024 (arXiv:2402.03141). AD-RL
learns the value function of an auxiliary task with a short delay, where the
state space is small, and adjusts it to the long delay by bootstrapping and
policy improvement: the long-delay value is the auxiliary value averaged over
the auxiliary states the long-delay state can be in,
``Q_long(x, a) = E_{s ~ b(.|x)} Q_aux(s, a)``.

Here the auxiliary task is the delay-free one (auxiliary delay 0): its state
is the privileged true state s_t ("belief", docs/keys.md), which every replay
row carries next to the decision's augmented state x_j. A row is therefore a
joint sample of (x_j, s_t), and the expectation over the belief b(s | x) is
the replay average itself. Per row (u_t the applied command)::

    y               = r + gamma * (1 - terminated)
                          * (min_i Qtarget_i(s', a'_aux) - alpha_aux * log pi_aux(a'_aux | s')),
                      a'_aux ~ pi_aux(. | s')                       (auxiliary soft backup)
    loss_qvalue     = sum_i mean_valid( 0.5 * (Q_i(s, u) - y)^2 )
    loss_aux_actor  = mean_valid( alpha_aux * log pi_aux(a~ | s) - min_i Q_i(s, a~) ), a~ ~ pi_aux(. | s)
    loss_actor      = mean_valid( alpha * log pi(a^ | x) - min_i Q_i(s, a^) ),         a^ ~ pi(. | x)
    loss_aux_alpha  = -log_alpha_aux * mean_valid( log pi_aux(a~ | s) + target_entropy )
    loss_alpha      = -log_alpha * mean_valid( log pi(a^ | x) + target_entropy )

``pi(. | x)`` is the long-delay actor, the one that acts in the delayed env
(it reads ``"augmented"``; save and evaluate it like a BSAC policy). Its
improvement step takes the min over *both* auxiliary critics, as the paper's
clipped double-Q does; the public AD-SAC.py (QingyuanWuNothing/AD-RL, line
294) evaluates ``aux_critic_1`` twice there, which is not followed.

Simplifications and differences from the public code, all deliberate:

- auxiliary delay 0 (the true state) by default; any shorter-delay state can be
  used instead by pointing ``aux_input`` / ``next_aux_input`` at it;
- one-step TD(0) targets (the public code uses 3-step returns);
- the critic target is the auxiliary task's own clipped double-Q soft backup
  (min over both target critics at the auxiliary actor's next action); the
  public code takes the min of target critic 1 at the auxiliary actor's next
  action and target critic 2 at the long-delay actor's next action;
- both actors and both temperatures are updated at every step (the public
  code updates the critics every step and one randomly chosen actor every
  other step);
- data: the recipe collects with the long-delay actor in the delayed env, so
  the auxiliary task learns off-policy from it (the public code collects in a
  delay-free env, choosing each step between the two actors' commands by
  their auxiliary Q-values);
- no separate long-delay critic: ``Q_long`` is the auxiliary critic at the
  row's paired true state, as in the public AD-SAC.

The auxiliary SAC is :class:`~torchrl_teleop.objectives.BSACLoss`'s own
computation with the auxiliary actor and the critics both on the true state
(the ``aux_sac`` child), so its equations are those tested for BSAC.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import ProbabilisticTensorDictSequential
from tensordict.utils import NestedKey
from torch import nn


from torchrl_teleop._checks import check_positive
from torchrl_teleop.objectives.bsac import sample_generic, sample_tanh_gaussian, tanh_gaussian_parts
from torchrl_teleop.objectives.inner_sac import InnerSACLoss
from torchrl_teleop.objectives.keyed import check_actor

__all__ = ["ADSACLoss"]

class ADSACLoss(InnerSACLoss):
    """AD-SAC: a delay-free auxiliary SAC whose critics train the long-delay actor.

    Args:
        actor_network (ProbabilisticTensorDictSequential): the long-delay
            policy pi(a | x), the one that acts in the delayed env, e.g.
            ``make_actor("augmented", n_x, spec)``. It is fed ``actor_input``.
        aux_actor_network (ProbabilisticTensorDictSequential): the auxiliary
            policy pi_aux(a | s) on the auxiliary state, e.g.
            ``make_actor("belief", n_obs, spec)``. It is fed ``aux_input`` /
            ``next_aux_input``. Used in training only.
        qvalue_network (nn.Module): the auxiliary critics ``(s, a) -> Q``, e.g.
            ``make_critic(n_obs, n_act)`` (see :class:`BSACLoss` for other
            modules).

    Keyword Args:
        num_qvalue_nets (int): number of auxiliary critics (the min is taken). Default 2.
        action_spec (TensorSpec, optional): for ``target_entropy="auto"``.
        alpha_init (float): initial temperature of the long-delay actor, > 0. Default 1.0.
        aux_alpha_init (float, optional): initial temperature of the auxiliary
            actor, > 0; defaults to ``alpha_init``.
        fixed_alpha (bool): keep both temperatures fixed (``loss_alpha`` and
            ``loss_aux_alpha`` then carry no gradient). Default False.
        target_entropy (float or "auto"): shared by both actors; "auto" is -dim(A).
        gamma (float): discount in [0, 1]. Default 0.99.
        loss_function (str): ``"l2"`` (0.5 * (Q - y)^2) or ``"smooth_l1"``.

    ``forward(td)`` returns ``loss_actor`` (long-delay actor), ``loss_qvalue``
    (auxiliary critics), ``loss_aux_actor``, ``loss_alpha``, ``loss_aux_alpha``
    (each backpropagates only into its own parameters, so their sum can be
    minimised with one optimiser) and, detached, ``alpha``, ``aux_alpha``,
    ``entropy`` (of the long-delay actor) and ``aux_entropy``. It writes the
    per-row TD error of the auxiliary critics under ``priority``.

    Optimiser: ``torch.optim.Adam(loss.param_groups(lr, actor_lr=..., critic_lr=...))``
    (named groups "actor", "aux_actor", "critic", "alpha"). Target critics:
    ``target_qvalue_network_params``, updated with torchrl's
    ``SoftUpdate(loss, tau=...)``. Discount:
    ``make_value_estimator(ValueEstimators.TD0, gamma=...)``.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from torchrl.objectives import SoftUpdate
        >>> from torchrl_teleop.modules import make_actor, make_critic
        >>> from torchrl_teleop.objectives import ADSACLoss
        >>> spec = Bounded(-torch.ones(3), torch.ones(3), (3,))
        >>> loss = ADSACLoss(
        ...     make_actor("augmented", 56, spec),      # acts in the delayed env
        ...     make_actor("belief", 37, spec),         # auxiliary, delay 0
        ...     make_critic(37, 3),                     # auxiliary critics Q_i(s, a)
        ... )
        >>> updater = SoftUpdate(loss, tau=0.005)
        >>> n = 8
        >>> td = TensorDict({
        ...     "belief": torch.randn(n, 37),
        ...     ("next", "belief"): torch.randn(n, 37),
        ...     ("next", "decision_augmented"): torch.randn(n, 56),
        ...     ("next", "applied_action"): spec.rand((n,)),
        ...     ("next", "applied_valid"): torch.ones(n, 1, dtype=torch.bool),
        ...     ("next", "reward"): torch.randn(n, 1),
        ...     ("next", "done"): torch.zeros(n, 1, dtype=torch.bool),
        ...     ("next", "terminated"): torch.zeros(n, 1, dtype=torch.bool),
        ... }, [n])
        >>> out = loss(td)
        >>> sum(out[k] for k in out.keys() if k.startswith("loss_")).backward()
        >>> sorted(out.keys())
        ['alpha', 'aux_alpha', 'aux_entropy', 'entropy', 'loss_actor', 'loss_alpha', 'loss_aux_actor', 'loss_aux_alpha', 'loss_qvalue']
        >>> updater.step()
    """

    @dataclass
    class _AcceptedKeys(InnerSACLoss._AcceptedKeys):
        """The tensordict keys ADSACLoss reads (all settable with ``set_keys``): its
        inputs below and the keys every loss reads
        (:class:`~torchrl_teleop.objectives.keyed.KeyedLoss._AcceptedKeys`).

        Keys marked *next* are read from ``"next"`` and given relative to it.

        Attributes:
            actor_input: x_j, the augmented state the long-delay actor decided
                the applied command from. Default ``("next", "decision_augmented")``.
            aux_input: the auxiliary state when the command acts: the true
                state s_t (delay 0). Default ``"belief"``.
            next_aux_input: *next*, s_{t+1}. Default ``"belief"``.

        ``None`` restores a key's default (as in torchrl), :data:`~torchrl_teleop.objectives.NO_KEY`
        switches ``applied_action`` or ``valid`` off (see
        :class:`~torchrl_teleop.objectives.keyed.KeyedLoss`).
        """

        actor_input: NestedKey = ("next", "decision_augmented")
        aux_input: NestedKey = "belief"
        next_aux_input: NestedKey = "belief"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    NEXT_KEYS = ("next_aux_input", *InnerSACLoss.NEXT_KEYS)
    READ_KEYS = ("actor_input", "aux_input", "next_aux_input", "acting", "reward", "terminated", "done", "valid")
    KEYS_HELP = "see docs/keys.md, docs/algorithms.md and set_keys()"
    out_keys = [
        "loss_actor", "loss_qvalue", "loss_aux_actor", "loss_alpha", "loss_aux_alpha",
        "alpha", "aux_alpha", "entropy", "aux_entropy",
    ]

    def __init__(
        self,
        actor_network: ProbabilisticTensorDictSequential,
        aux_actor_network: ProbabilisticTensorDictSequential,
        qvalue_network: nn.Module,
        *,
        num_qvalue_nets: int = 2,
        action_spec=None,
        alpha_init: float = 1.0,
        aux_alpha_init: float | None = None,
        fixed_alpha: bool = False,
        target_entropy: str | float = "auto",
        gamma: float = 0.99,
        loss_function: str = "l2",
    ) -> None:
        super().__init__()
        self._actor_in_key = check_actor("actor_network", actor_network)
        check_actor("aux_actor_network", aux_actor_network)
        if actor_network is aux_actor_network:
            raise ValueError("actor_network and aux_actor_network must be two different networks")
        alpha_init = check_positive("alpha_init", alpha_init)
        aux_alpha_init = alpha_init if aux_alpha_init is None else check_positive("aux_alpha_init", aux_alpha_init)
        self.actor_network = actor_network
        # The auxiliary task: delay-free SAC with actor and critics on the true state.
        inner = self._setup_inner_sac(
            "aux_sac",
            aux_actor_network,
            qvalue_network,
            spec_sources=(actor_network, aux_actor_network),
            action_spec=action_spec,
            num_qvalue_nets=num_qvalue_nets,
            alpha_init=aux_alpha_init,
            fixed_alpha=fixed_alpha,
            target_entropy=target_entropy,
            gamma=gamma,
            loss_function=loss_function,
        )
        self.fixed_alpha = fixed_alpha
        self.num_qvalue_nets = num_qvalue_nets

        parts = tanh_gaussian_parts(actor_network)
        self.__dict__["_policy_net"] = None
        if parts is not None:
            net, low, high = parts
            self.__dict__["_policy_net"] = net
            self.register_buffer("_action_mid", ((high + low) / 2).clone())
            self.register_buffer("_action_half", ((high - low) / 2).clone())
        device = next(inner.qvalue_network.parameters()).device
        log_alpha = torch.tensor(math.log(alpha_init), device=device)
        if fixed_alpha:
            self.register_buffer("log_alpha", log_alpha)
        else:
            self.register_parameter("log_alpha", nn.Parameter(log_alpha))

    # -------------------------------------------------------------- access
    @property
    def aux_actor_network(self) -> ProbabilisticTensorDictSequential:
        return self._sac.actor_network

    @property
    def alpha(self) -> torch.Tensor:
        """The long-delay actor's temperature (detached)."""
        return self.log_alpha.detach().exp()

    @property
    def aux_alpha(self) -> torch.Tensor:
        """The auxiliary actor's temperature (detached)."""
        return self._sac.alpha

    @property
    def target_entropy(self) -> torch.Tensor:
        return self._sac.target_entropy

    def _named_groups(self):
        alphas = [] if self.fixed_alpha else [self.log_alpha, self._sac.log_alpha]
        return [
            ("actor", list(self.actor_network.parameters()), "actor_lr"),
            ("aux_actor", list(self.aux_actor_network.parameters()), "actor_lr"),
            ("critic", list(self.qvalue_network.parameters()), "critic_lr"),
            ("alpha", alphas, "alpha_lr"),
        ]

    def _sample(self, x: torch.Tensor, noise: torch.Tensor | None):
        """a ~ pi(. | x) (reparametrised) and log pi(a | x) for the long-delay actor."""
        net = self._policy_net
        if net is None:
            return sample_generic(self.actor_network, self._actor_in_key, x)
        loc, scale = net(x)
        return sample_tanh_gaussian(loc, scale, self._action_mid, self._action_half, noise)

    # ------------------------------------------------------------- the math
    def forward(self, tensordict: TensorDictBase, *, noise: torch.Tensor | None = None) -> TensorDictBase:
        """Losses on a batch of rows (any batch shape; rows are flattened).

        Args:
            tensordict: rows carrying the loss's keys (see :class:`_AcceptedKeys`);
                the per-row TD error of the auxiliary critics is written into it
                under ``priority``.
            noise: optional standard-normal draws of shape (3, N, A): [0] for
                the auxiliary actor term, [1] for the auxiliary next action of
                the target, [2] for the long-delay actor term; drawn if None.
        """
        x = self._get(tensordict, "actor_input").flatten(0, -2)
        s = self._get(tensordict, "aux_input").flatten(0, -2)
        s_next = self._get(tensordict, "next_aux_input").flatten(0, -2)
        action = self._get(tensordict, "acting").flatten(0, -2)
        reward = self._get(tensordict, "reward").reshape(-1, 1)
        terminated = self._get(tensordict, "terminated").reshape(-1, 1)
        valid = self._valid(tensordict)
        n, act_dim = action.shape
        if noise is None:
            noise = torch.randn(3, n, act_dim, device=action.device, dtype=action.dtype)
        elif noise.shape != (3, n, act_dim):
            raise ValueError(f"noise must have shape (3, N, A) = {(3, n, act_dim)}, got {tuple(noise.shape)}")

        # Auxiliary (delay-free) SAC: BSACLoss with actor and critic on s.
        td_error = []
        loss_aux_actor, loss_qvalue, loss_aux_alpha, aux_alpha, aux_entropy = self._sac.loss_terms(
            s, s_next, s, s_next, action, reward, terminated, valid, noise=noise[:2], td_error=td_error
        )

        # Long-delay actor: policy improvement on the auxiliary critics at the
        # paired true state, min over ALL critics (not critic 1 twice); the
        # critic weights are detached so that this term trains the actor only.
        weights = self._weights(valid, reward.dtype)
        log_alpha = self.log_alpha
        alpha = log_alpha.detach().exp()
        new_action, log_prob = self._sample(x, noise[2])
        online, _ = self._sac.critic_param_lists()
        q_pi = self.qvalue_network.functional([p.detach() for p in online], s, new_action).amin(0).squeeze(-1)
        loss_actor = self._mean_valid(alpha * log_prob - q_pi, weights)
        mean_log_prob = self._mean_valid(log_prob.detach(), weights)
        loss_alpha = -log_alpha * (mean_log_prob + self.target_entropy)

        priority = td_error[0]
        if priority.numel() == tensordict.batch_size.numel():
            priority = priority.reshape(tensordict.batch_size)
        tensordict.set(self.tensor_keys.priority, priority)
        return TensorDict(
            {
                "loss_actor": loss_actor,
                "loss_qvalue": loss_qvalue,
                "loss_aux_actor": loss_aux_actor,
                "loss_alpha": loss_alpha,
                "loss_aux_alpha": loss_aux_alpha,
                "alpha": alpha,
                "aux_alpha": aux_alpha,
                "entropy": -mean_log_prob,
                "aux_entropy": aux_entropy,
            },
            batch_size=[],
        )
