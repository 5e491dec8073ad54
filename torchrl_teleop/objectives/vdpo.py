"""VDPOLoss: Variational Delayed Policy Optimization as a TorchRL LossModule.

Wu et al., "Variational Delayed Policy Optimization", NeurIPS 2024
(arXiv:2405.14226; public code QingyuanWuNothing/VDPO). VDPO casts delayed RL
as variational inference solved in two alternating steps: (1) TD learning of a
*reference* policy in the delay-free task, whose state space is small; (2)
behaviour cloning of the delayed policy onto the reference, which is cheaper
than TD learning on the augmented state. The delayed policy reads a learned
belief of the current state.

Mapping onto this library (docs/keys.md): the delay-free state is the
privileged true state s_t (``"belief"``) when the applied command u_t acts;
the delayed policy reads x_j (``("next", "decision_augmented")``), the
augmented state the command was decided from. Per row::

    reference SAC (delay-free, on s; BSACLoss's equations with actor and critic on s):
    y                    = r + gamma * (1 - terminated)      (gamma: the row's discount with n-step rows)
                               * (min_i Qtarget_i(s', a') - alpha * log pi_ref(a' | s')), a' ~ pi_ref(. | s')
    loss_qvalue          = sum_i mean_valid( 0.5 * (Q_i(s, u) - y)^2 )
    loss_reference_actor = mean_valid( alpha * log pi_ref(a~ | s) - min_i Q_i(s, a~) ), a~ ~ pi_ref(. | s)
    loss_alpha           = -log_alpha * mean_valid( log pi_ref(a~ | s) + target_entropy )

    belief (regression of the true state from x):
    s^                   = D(E(x)),   loss_belief = mean_valid( mean_k (s^_k - s_k)^2 )

    behaviour cloning (the delayed policy onto the reference at the paired true state):
    loss_bc              = mean_valid( KL( pi(. | x) || pi_ref(. | s) ) )
                         = mean_valid( sum_k log(sigma_ref,k / sigma_k)
                                       + (sigma_k^2 + (mu_k - mu_ref,k)^2) / (2 sigma_ref,k^2) - 1/2 )

where (mu, sigma) are the pre-tanh Gaussian parameters of each tanh-Gaussian
policy (both actors squash onto the same box, so the KL of the squashed
policies equals the KL of their Gaussians) and the reference is detached. A
row is a joint sample of (x_j, s_t), so the replay average of the KL is the
paper's expectation over the belief b(s | x).

The belief network is an MLP, not VDPO's transformer: the delayed actor's own
hidden layers E (a :func:`~torchrl_teleop.modules.make_actor` network) are the
belief encoder and a linear decoder D (``belief_decoder``) reads the
predicted current state from the last hidden layer, as VDPO's decoder and
policy head both read the transformer embedding. So the acting policy is a
plain ``make_actor("augmented", ...)`` actor (save and evaluate it like a
BSAC policy), and what it computes passes through features trained to
predict the current state.

Simplifications and differences from the paper and the public code:

- MLP belief encoder shared with the actor (above) instead of a transformer
  over the delayed observation and the action sequence; it predicts the
  current state only, not every state of the delay window;
- ``bc_through_encoder=True`` (default) lets the BC gradient train the
  encoder too (the belief loss then acts as an auxiliary task); VDPO stops
  it at the embedding, which ``bc_through_encoder=False`` reproduces (the
  BC loss then trains only the actor's output layer);
- the BC KL sums over action dimensions (the public code averages them) and
  runs at every update (the public code alternates 1000 KL steps every 1000
  env steps);
- one-step TD(0) targets by default (the public code uses 3-step returns);
  ``set_keys(discount="discount")`` with rows from :meth:`VDPOLoss.n_step_rows`
  gives the reference critic n-step targets (``optim.n_step=3`` in the recipe),
  uncorrected for the off-policy actions in the window, as the public code's;
- data: the recipe collects with the delayed actor in the delayed env, so the
  reference learns off-policy from it (the public code collects in a
  delay-free env, choosing each step between the two policies' actions by
  their critic values).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import NormalParamExtractor, ProbabilisticTensorDictSequential
from tensordict.utils import NestedKey
from torch import nn

from torchrl_teleop.objectives.bsac import tanh_gaussian_parts
from torchrl_teleop.objectives.inner_sac import InnerSACLoss
from torchrl_teleop.objectives.keyed import NO_KEY, check_actor

__all__ = ["VDPOLoss"]


def _split_actor(actor) -> tuple[nn.Module, nn.Linear, nn.Module, torch.Tensor, torch.Tensor]:
    """(encoder, output layer, loc/scale extractor, low, high) of a make_actor network."""
    parts = tanh_gaussian_parts(actor)
    net = None if parts is None else parts[0]
    layers = list(net) if isinstance(net, nn.Sequential) else []
    if len(layers) < 3 or not isinstance(layers[-2], nn.Linear) or not isinstance(layers[-1], NormalParamExtractor):
        raise ValueError(
            "actor_network must be a make_actor tanh-Gaussian actor: a ProbabilisticActor whose "
            "network is nn.Sequential(Linear, act, ..., Linear, NormalParamExtractor) with at least one "
            "hidden layer (its hidden layers are VDPO's belief encoder)"
        )
    return nn.Sequential(*layers[:-2]), layers[-2], layers[-1], parts[1], parts[2]


def _gaussian_kl(loc, scale, ref_loc, ref_scale) -> torch.Tensor:
    """KL(N(loc, scale) || N(ref_loc, ref_scale)), diagonal, summed over the last dim."""
    var_ratio = (scale / ref_scale).square()
    mean_term = ((loc - ref_loc) / ref_scale).square()
    return 0.5 * (var_ratio + mean_term - 1.0 - var_ratio.log()).sum(-1)


class VDPOLoss(InnerSACLoss):
    """VDPO: a delay-free reference SAC, a belief of the true state, and BC of the delayed policy.

    Args:
        actor_network (ProbabilisticTensorDictSequential): the delayed policy
            pi(a | x), the one that acts in the delayed env:
            ``make_actor("augmented", n_x, spec, hidden)``. Its hidden layers
            are the belief encoder. Fed ``actor_input``.
        reference_actor_network (ProbabilisticTensorDictSequential): the
            reference policy pi_ref(a | s) on the true state, a make_actor-style
            tanh-Gaussian actor (e.g. ``make_actor("belief", n_obs, spec)``)
            with the same action box. Fed ``belief`` / ``next_belief``.
            Training only.
        qvalue_network (nn.Module): the reference critics ``(s, a) -> Q``,
            e.g. ``make_critic(n_obs, n_act)``.

    Keyword Args:
        num_qvalue_nets (int): number of critics (the min is taken). Default 2.
        action_spec (TensorSpec, optional): for ``target_entropy="auto"``.
        alpha_init (float): initial temperature of the reference SAC, > 0. Default 1.0.
        fixed_alpha (bool): keep alpha at ``alpha_init``. Default False.
        target_entropy (float or "auto"): of the reference; "auto" is -dim(A).
        gamma (float): discount in [0, 1]. Default 0.99.
        loss_function (str): ``"l2"`` or ``"smooth_l1"`` for the critics.
        bc_through_encoder (bool): whether the BC loss also trains the
            delayed actor's hidden layers (the belief encoder). Default True;
            False is VDPO's own split (BC trains the policy head only).

    ``forward(td)`` returns ``loss_bc`` (delayed actor), ``loss_belief``
    (encoder and ``belief_decoder``), ``loss_reference_actor``,
    ``loss_qvalue`` and ``loss_alpha`` (the reference SAC), and, detached,
    ``alpha`` and ``entropy`` (of the reference). Each loss backpropagates only
    into its own parameters, except that the encoder is shared by
    ``loss_belief`` and (with ``bc_through_encoder``) ``loss_bc``: the sum of
    all losses is minimised with one optimiser. It writes the per-row TD
    error of the reference critics under ``priority``.

    Optimiser: ``torch.optim.Adam(loss.param_groups(lr, actor_lr=..., critic_lr=...))``
    (named groups "actor" with the belief decoder, "reference_actor", "critic",
    "alpha"). Target critics: ``target_qvalue_network_params``, updated with
    torchrl's ``SoftUpdate(loss, tau=...)``.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from torchrl.objectives import SoftUpdate
        >>> from torchrl_teleop.modules import make_actor, make_critic
        >>> from torchrl_teleop.objectives import VDPOLoss
        >>> spec = Bounded(-torch.ones(3), torch.ones(3), (3,))
        >>> loss = VDPOLoss(
        ...     make_actor("augmented", 56, spec),      # delayed policy, acts in the env
        ...     make_actor("belief", 37, spec),         # reference policy on the true state
        ...     make_critic(37, 3),                     # reference critics Q_i(s, a)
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
        ['alpha', 'entropy', 'loss_alpha', 'loss_bc', 'loss_belief', 'loss_qvalue', 'loss_reference_actor']
        >>> updater.step()
        >>> loss.predict_belief(td["next", "decision_augmented"]).shape  # s^ = D(E(x))
        torch.Size([8, 37])
    """

    @dataclass
    class _AcceptedKeys(InnerSACLoss._AcceptedKeys):
        """The tensordict keys VDPOLoss reads (all settable with ``set_keys``): its
        inputs below and the keys every loss reads
        (:class:`~torchrl_teleop.objectives.keyed.KeyedLoss._AcceptedKeys`).

        Keys marked *next* are read from ``"next"`` and given relative to it.

        Attributes:
            actor_input: x_j, what the delayed policy saw when it chose the
                applied command (also the belief network's input). Default
                ``("next", "decision_augmented")``.
            belief: the true state s_t when the command acts: the reference's
                input and the belief regression target. Default ``"belief"``.
            next_belief: *next*, s_{t+1}. Default ``"belief"``.
            discount: the per-row discount of the reference critic's bootstrap, gamma ** m,
                written by :meth:`VDPOLoss.n_step_rows` for n-step targets
                (``set_keys(discount="discount")``). Default ``NO_KEY``: every row's is ``gamma``.

        ``None`` restores a key's default (as in torchrl), :data:`~torchrl_teleop.objectives.NO_KEY`
        switches ``applied_action``, ``valid`` or ``discount`` off (see
        :class:`~torchrl_teleop.objectives.keyed.KeyedLoss`).
        """

        actor_input: NestedKey = ("next", "decision_augmented")
        belief: NestedKey = "belief"
        next_belief: NestedKey = "belief"
        discount: NestedKey = NO_KEY

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    NEXT_KEYS = ("next_belief", *InnerSACLoss.NEXT_KEYS)
    OPTIONAL_KEYS = ("applied_action", "valid", "discount")
    READ_KEYS = ("actor_input", "belief", "next_belief", "acting", "reward", "terminated", "discount", "done", "valid")
    KEYS_HELP = "see docs/keys.md, docs/algorithms.md and set_keys()"
    out_keys = ["loss_bc", "loss_belief", "loss_reference_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy"]

    def __init__(
        self,
        actor_network: ProbabilisticTensorDictSequential,
        reference_actor_network: ProbabilisticTensorDictSequential,
        qvalue_network: nn.Module,
        *,
        num_qvalue_nets: int = 2,
        action_spec=None,
        alpha_init: float = 1.0,
        fixed_alpha: bool = False,
        target_entropy: str | float = "auto",
        gamma: float = 0.99,
        loss_function: str = "l2",
        bc_through_encoder: bool = True,
    ) -> None:
        super().__init__()
        check_actor("actor_network", actor_network)
        check_actor("reference_actor_network", reference_actor_network)
        if actor_network is reference_actor_network:
            raise ValueError("actor_network and reference_actor_network must be two different networks")
        if not isinstance(bc_through_encoder, bool):
            raise ValueError(f"bc_through_encoder must be True or False, got {bc_through_encoder!r}")
        encoder, head, extractor, low, high = _split_actor(actor_network)
        ref_parts = tanh_gaussian_parts(reference_actor_network)
        if ref_parts is None:
            raise ValueError(
                "reference_actor_network must be a make_actor-style tanh-Gaussian actor "
                "(a TensorDictModule writing loc, scale and a TanhNormal head): the BC loss needs its loc and scale"
            )
        ref_net, ref_low, ref_high = ref_parts
        if ref_low.shape != low.shape or not (torch.equal(ref_low, low) and torch.equal(ref_high, high)):
            raise ValueError(
                "actor_network and reference_actor_network must squash onto the same action box "
                f"(the BC KL compares their Gaussians), got low/high {low.tolist()}/{high.tolist()} and "
                f"{ref_low.tolist()}/{ref_high.tolist()}"
            )
        ref_linears = [m for m in ref_net.modules() if isinstance(m, nn.Linear)]
        if not ref_linears:
            raise ValueError("reference_actor_network's network has no nn.Linear layer to read the state size from")
        belief_dim = ref_linears[0].in_features
        self.actor_network = actor_network
        self._setup_inner_sac(
            "reference_sac",
            reference_actor_network,
            qvalue_network,
            spec_sources=(reference_actor_network, actor_network),
            action_spec=action_spec,
            num_qvalue_nets=num_qvalue_nets,
            alpha_init=alpha_init,
            fixed_alpha=fixed_alpha,
            target_entropy=target_entropy,
            gamma=gamma,
            loss_function=loss_function,
        )
        self.bc_through_encoder = bc_through_encoder
        self.fixed_alpha = fixed_alpha
        # The encoder, output layer and extractor are the actor's own modules
        # (registered under actor_network); the decoder is the loss's own.
        self.__dict__["_encoder"] = encoder
        self.__dict__["_head"] = head
        self.__dict__["_extractor"] = extractor
        self.__dict__["_ref_net"] = ref_net
        self.belief_decoder = nn.Linear(head.in_features, belief_dim).to(head.weight.device)

    # -------------------------------------------------------------- access
    @property
    def reference_actor_network(self) -> ProbabilisticTensorDictSequential:
        return self._sac.actor_network

    @property
    def alpha(self) -> torch.Tensor:
        """The reference SAC's temperature (detached)."""
        return self._sac.alpha

    @property
    def log_alpha(self) -> torch.Tensor:
        return self._sac.log_alpha

    @property
    def target_entropy(self) -> torch.Tensor:
        return self._sac.target_entropy

    def _named_groups(self):
        return [
            ("actor", list(self.actor_network.parameters()) + list(self.belief_decoder.parameters()), "actor_lr"),
            ("reference_actor", list(self.reference_actor_network.parameters()), "actor_lr"),
            ("critic", list(self.qvalue_network.parameters()), "critic_lr"),
            ("alpha", [] if self.fixed_alpha else [self.log_alpha], "alpha_lr"),
        ]

    def n_step_rows(self, rows: TensorDictBase, n: int) -> TensorDictBase:
        """``rows`` (batch shape ``[*B, T]``, T consecutive steps per env) with n-step
        targets for the reference critic (:func:`~torchrl_teleop.objectives.nstep.n_step_rows`):
        the next true state, done and terminated from m <= n steps ahead, the reward summed
        with this loss's gamma, and gamma ** m under its ``discount`` key, which must be set
        (``set_keys(discount="discount")``). The delayed actor's input, the applied command
        and the row mask stay the row's own: BC and the belief pair x_j with s_t of the same
        row, and the critic scores (s_t, u_t).

        Example:
            >>> import torch
            >>> from tensordict import TensorDict
            >>> from torchrl.data import Bounded
            >>> from torchrl_teleop.modules import make_actor, make_critic
            >>> spec = Bounded(-torch.ones(3), torch.ones(3), (3,))
            >>> loss = VDPOLoss(make_actor("augmented", 8, spec), make_actor("belief", 5, spec),
            ...                 make_critic(5, 3), action_spec=spec, gamma=0.5)
            >>> loss.set_keys(discount="discount")
            >>> steps = torch.arange(3.0).expand(2, 3)  # the true state of steps 1, 2, 3 in one feature
            >>> rows = TensorDict({("next", "belief"): steps[..., None] + 1, ("next", "reward"): torch.ones(2, 3, 1),
            ...                    ("next", "done"): torch.zeros(2, 3, 1, dtype=torch.bool),
            ...                    ("next", "terminated"): torch.zeros(2, 3, 1, dtype=torch.bool)}, [2, 3])
            >>> out = loss.n_step_rows(rows, 2)
            >>> out["next", "belief"][0].flatten().tolist(), out["next", "reward"][0].flatten().tolist()
            ([2.0, 3.0, 3.0], [1.5, 1.5, 1.0])
        """
        from torchrl_teleop.objectives.nstep import loss_n_step_rows

        return loss_n_step_rows(self, rows, n, ["next_belief"])

    def predict_belief(self, x: torch.Tensor) -> torch.Tensor:
        """s^ = D(E(x)): the belief network's prediction of the true current state."""
        return self.belief_decoder(self._encoder(x))

    # ------------------------------------------------------------- the math
    def forward(self, tensordict: TensorDictBase, *, noise: torch.Tensor | None = None) -> TensorDictBase:
        """Losses on a batch of rows (any batch shape; rows are flattened).

        Args:
            tensordict: rows carrying the loss's keys (see :class:`_AcceptedKeys`);
                the per-row TD error of the reference critics is written into it
                under ``priority``.
            noise: optional standard-normal draws of shape (2, N, A) for the
                reference SAC: [0] for its actor term, [1] for the next action
                of the target; drawn if None. (The BC and belief losses are
                deterministic.)
        """
        x = self._get(tensordict, "actor_input").flatten(0, -2)
        s = self._get(tensordict, "belief").flatten(0, -2)
        s_next = self._get(tensordict, "next_belief").flatten(0, -2)
        action = self._get(tensordict, "acting").flatten(0, -2)
        reward = self._get(tensordict, "reward").reshape(-1, 1)
        terminated = self._get(tensordict, "terminated").reshape(-1, 1)
        valid = self._valid(tensordict)
        discount = self._discount(tensordict)
        if noise is not None and noise.shape != (2, *action.shape):
            raise ValueError(f"noise must have shape (2, N, A) = {(2, *action.shape)}, got {tuple(noise.shape)}")
        if s.shape[-1] != self.belief_decoder.out_features:
            raise ValueError(
                f"belief has {s.shape[-1]} features but the reference actor reads {self.belief_decoder.out_features}"
            )

        # (1) The reference: delay-free SAC on the true state (BSACLoss's equations).
        td_error = []
        loss_reference_actor, loss_qvalue, loss_alpha, alpha, entropy = self._sac.loss_terms(
            s, s_next, s, s_next, action, reward, terminated, valid, discount=discount, noise=noise, td_error=td_error
        )
        weights = self._weights(valid, reward.dtype)

        # (2) The belief: regress the true state from the augmented state.
        features = self._encoder(x)
        s_hat = self.belief_decoder(features)
        loss_belief = self._mean_valid((s_hat - s).square().mean(-1), weights)

        # (3) Behaviour cloning: KL(pi(.|x) || pi_ref(.|s)), the reference detached.
        bc_features = features if self.bc_through_encoder else features.detach()
        loc, scale = self._extractor(self._head(bc_features))
        with torch.no_grad():
            ref_loc, ref_scale = self._ref_net(s)
        loss_bc = self._mean_valid(_gaussian_kl(loc, scale, ref_loc, ref_scale), weights)

        priority = td_error[0]
        if priority.numel() == tensordict.batch_size.numel():
            priority = priority.reshape(tensordict.batch_size)
        tensordict.set(self.tensor_keys.priority, priority)
        return TensorDict(
            {
                "loss_bc": loss_bc,
                "loss_belief": loss_belief,
                "loss_reference_actor": loss_reference_actor,
                "loss_qvalue": loss_qvalue,
                "loss_alpha": loss_alpha,
                "alpha": alpha,
                "entropy": entropy,
            },
            batch_size=[],
        )
