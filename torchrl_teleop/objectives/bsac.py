"""BSACLoss: Belief-State Actor-Critic (the paper's Eq. 24-25) as a TorchRL LossModule.

The actor pi(a | x) reads the agent's information (the augmented state x);
the twin critics Q_i(b, a) read the privileged belief b (the true robot state
when the command acts, see docs/keys.md and the delay model). Per row::

    y            = r + gamma * (1 - terminated) * (min_i Qtarget_i(b', a') - alpha * log pi(a' | x')),
                   a' ~ pi(. | x')                                   (Eq. 24's target)
    loss_qvalue  = sum_i mean_valid( 0.5 * (Q_i(b, a) - y)^2 )       (Eq. 24)
    loss_actor   = mean_valid( alpha * log pi(a~ | x) - min_i Q_i(b, a~) ), a~ ~ pi(. | x)  (Eq. 25)
    loss_alpha   = -log_alpha * mean_valid( log pi(a~ | x) + target_entropy )

Truncated rows bootstrap (only ``terminated`` stops it); rows whose ``valid``
flag is False (the initial fill of the command channel) contribute nothing:
``mean_valid(v) = sum(v * valid) / max(sum(valid), 1)``. Invalid rows must
still hold finite numbers (the delay transforms write zeros there), since
they are multiplied by 0 rather than gathered out (gathering would make the
batch shape data dependent).

The baselines are the same loss with other keys (:func:`bsac_keys`): SACAS
gives the critic the augmented state, Mapping and delay-free SAC give both
networks the observation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import ProbabilisticTensorDictSequential, TensorDictModule, TensorDictParams
from tensordict.utils import NestedKey
from torch import nn

from torchrl.data import Composite, TensorSpec
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import TanhNormal
from torchrl.modules.distributions.utils import rsample_and_log_prob
from torchrl.objectives.utils import ValueEstimators
from torchrl.objectives.value import TD0Estimator

from torchrl_teleop._checks import check_positive
from torchrl_teleop._compat import LOSS_CACHE_PREFIX, set_target_updater
from torchrl_teleop.algorithms import BSAC_LOSS_ALGORITHMS
from torchrl_teleop.modules import ResidualBox, as_ensemble
from torchrl_teleop.objectives.keyed import NO_KEY, KeyedLoss

__all__ = ["ALGORITHMS", "BSACLoss", "bsac_keys", "sample_generic", "sample_tanh_gaussian", "tanh_gaussian_parts"]

#: The algorithms :func:`bsac_keys` knows, all trained by :class:`BSACLoss` (algorithms.py's table).
ALGORITHMS = BSAC_LOSS_ALGORITHMS

_LOSS_FUNCTIONS = ("l2", "smooth_l1")
_PARAM_LISTS = LOSS_CACHE_PREFIX + "_param_lists"  # the cache of critic_param_lists
_LOG_2 = math.log(2.0)
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


def bsac_keys(algorithm: str) -> dict:
    """The ``set_keys`` kwargs that turn :class:`BSACLoss` into ``algorithm``.

    Follows the table in docs/keys.md, so that a recipe differs between the
    algorithms by keys only (keys of the ``"next"`` step relative to it, see
    :class:`BSACLoss._AcceptedKeys`):

    - ``"bsac"``: actor on the decision's augmented state, critic on the belief
      (the defaults); ``"pbsac"`` (predictive BSAC) and ``"rbsac"`` (its residual
      variant) the same keys, their augmented state carries the nominal-model
      forecast (the env builds it).
    - ``"sacas"``: actor and critic both on the augmented state.
    - ``"mapping"`` and ``"sac"`` (delay-free): both on ``"observation"``, the
      policy's own ``"action"`` (``applied_action=NO_KEY``), every row valid
      (``valid=NO_KEY``).

    Example:
        >>> bsac_keys("sacas")["belief"]
        ('next', 'decision_augmented')
        >>> bsac_keys("sacas")["next_belief"]  # relative to "next"
        'decision_next_augmented'
        >>> bsac_keys("sac")["valid"], bsac_keys("sac")["applied_action"]  # switched off
        (NO_KEY, NO_KEY)
    """
    if algorithm in ("bsac", "pbsac", "rbsac"):
        return {f.name: f.default for f in fields(BSACLoss._AcceptedKeys)}
    if algorithm == "sacas":
        keys = bsac_keys("bsac")
        keys.update(belief=("next", "decision_augmented"), next_belief="decision_next_augmented")
        return keys
    if algorithm in ("mapping", "sac"):
        keys = bsac_keys("bsac")
        keys.update(
            actor_input="observation",
            next_actor_input="observation",
            belief="observation",
            next_belief="observation",
            applied_action=NO_KEY,
            valid=NO_KEY,
        )
        return keys
    raise ValueError(f"algorithm must be one of {ALGORITHMS}, got {algorithm!r}")


# ------------------------------------------------------------ the tanh-Gaussian actor
def tanh_gaussian_parts(actor: ProbabilisticTensorDictSequential):
    """(loc/scale network, low, high) of a make_actor-style actor, or None.

    The actor must be a TensorDictModule mapping one key to ``loc, scale``
    followed by a ``TanhNormal`` head without ``tanh_loc``.
    """
    mods = list(actor.module) if isinstance(actor.module, nn.ModuleList) else []
    if len(mods) != 2:
        return None
    net, head = mods
    dist_cls = getattr(head, "distribution_class", None)
    kwargs = dict(getattr(head, "distribution_kwargs", {}) or {})
    if (
        not isinstance(net, TensorDictModule)
        or dist_cls is not TanhNormal
        or list(net.out_keys) != list(head.in_keys)
        or getattr(head, "dist_keys", None) not in (["loc", "scale"], ("loc", "scale"))
        or kwargs.pop("tanh_loc", False)
        or kwargs.pop("event_dims", 1) != 1
        or set(kwargs) - {"low", "high", "upscale", "safe_tanh"}
    ):
        return None
    low = torch.as_tensor(kwargs.get("low", -1.0), dtype=torch.float32)
    high = torch.as_tensor(kwargs.get("high", 1.0), dtype=torch.float32)
    return net.module, low, high


def residual_box(actor):
    """The :class:`~torchrl_teleop.modules.ResidualBox` of a ``make_actor(..., residual=True)``
    actor (a TanhNormal on a box around the input's base command), or None."""
    mods = list(actor.module) if isinstance(getattr(actor, "module", None), nn.ModuleList) else []
    if len(mods) != 2 or not isinstance(mods[0], TensorDictModule) or not isinstance(mods[0].module, ResidualBox):
        return None
    head = mods[1]
    if (getattr(head, "distribution_class", None) is not TanhNormal or dict(getattr(head, "distribution_kwargs", {}) or {})
            or list(getattr(head, "dist_keys", [])) != ["loc", "scale", "low", "high"]):
        return None
    return mods[0].module


def sample_tanh_gaussian(loc, scale, mid, half, noise):
    """a = mid + half * tanh(loc + scale * noise) and log pi(a): the reparametrised
    sample of a make_actor policy (BSACLoss's fast path, and ADSACLoss's, VDPOLoss's).
    ``mid`` may vary per row (a residual actor's box); ``half`` is one action's (A,)."""
    if noise is None:
        noise = torch.randn_like(loc)
    u = torch.addcmul(loc, scale, noise)
    # a = mid + half * tanh(u); torchrl's TanhNormal (SafeTanhTransform + affine map) gives the
    # same value away from saturation.
    action = torch.addcmul(mid, half, torch.tanh(u))
    # log N(u; loc, scale) - log|d a / d u|, with log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))
    # (stable), and the u-independent constants summed once. (u - loc) / scale == noise.
    per_dim = 2.0 * (u + F.softplus(-2.0 * u)) - scale.log() - 0.5 * noise.square()
    const = loc.shape[-1] * (_HALF_LOG_2PI + 2.0 * _LOG_2) + half.log().sum()
    return action, per_dim.sum(-1) - const


def sample_generic(actor, key, x):
    """A reparametrised sample of any actor (its distribution's rsample) and its log-prob."""
    td = TensorDict({key: x}, batch_size=x.shape[:-1])
    with set_exploration_type(ExplorationType.RANDOM):
        dist = actor.get_dist(td)
    action, log_prob = rsample_and_log_prob(dist)
    return action, log_prob.reshape(x.shape[:-1])


class BSACLoss(KeyedLoss):
    """Belief-State Actor-Critic loss (also SACAS, Mapping and delay-free SAC by keys).

    Args:
        actor_network (ProbabilisticTensorDictSequential): the stochastic policy,
            e.g. :func:`torchrl_teleop.modules.make_actor`. It reads one key (its
            own, e.g. ``"augmented"``); the loss hands it the tensor found at
            ``actor_input`` / ``next_actor_input`` under that key. A
            ``ProbabilisticActor`` whose first module maps one key to
            ``loc, scale`` and whose distribution is ``TanhNormal`` (without
            ``tanh_loc``) runs on a tensor-only fast path; any other actor is
            driven through ``get_dist`` (slower, and ``noise`` is ignored).
        qvalue_network (nn.Module): ``(critic_input, action) -> Q``. An
            :class:`~torchrl_teleop.modules.EnsembleQNet` (see
            :func:`~torchrl_teleop.modules.make_critic`) is used as is and must
            have ``num_qvalue_nets`` members; any other module (or
            ``TensorDictModule`` wrapping one) returning ``(*B, 1)`` is copied
            ``num_qvalue_nets`` times with re-initialised parameters.

    Keyword Args:
        num_qvalue_nets (int): number of critics (the min is taken). Default 2.
        action_spec (TensorSpec, optional): used for ``target_entropy="auto"``;
            defaults to the actor's spec.
        alpha_init (float): initial entropy temperature, > 0. Default 1.0.
        fixed_alpha (bool): keep alpha at ``alpha_init`` (``log_alpha`` is
            then a buffer and ``loss_alpha`` carries no gradient). Default False.
        target_entropy (float or "auto"): "auto" is ``-dim(A)``.
        gamma (float): discount in [0, 1]. Default 0.99 (paper).
        loss_function (str): ``"l2"``: 0.5 * (Q - y)^2 as in Eq. 24 (note that
            torchrl's "l2" has no 0.5); ``"smooth_l1"``: Huber. Default "l2".
        crossq (bool): CrossQ's critic update (Bhatt et al., ICLR 2024) instead of a
            target critic: the critic needs ``batch_norm=True``
            (:func:`~torchrl_teleop.modules.make_critic`); Q_i(b, a) and Q_i(b', a')
            are one forward pass of the online critic on the concatenated batch
            (normalised with the joint batch's statistics), y bootstraps on the
            detached second half, and the actor term reads the critic with its
            running statistics. The target copy is kept but neither read nor
            updated (:class:`~torchrl_teleop.objectives.BSACUpdater` skips its soft
            update). Default False (Eq. 24 with a target critic).

    Keys (``set_keys``; see :class:`_AcceptedKeys`, docs/keys.md and
    :class:`~torchrl_teleop.objectives.keyed.KeyedLoss`) follow torchrl's
    convention: the keys of the transition's outcome (robot step t), read from
    the ``"next"`` sub-tensordict, are given relative to it (``reward="reward"``
    means ``("next", "reward")``, as in ``SACLoss``); the others are keys of the
    row; ``set_keys(name=None)`` restores a key's default. ``action`` is the
    env's action key (the policy's ``a_t``); the command that acted on the
    robot is ``applied_action`` (ActionDelay's ``u_t``), or ``action`` after
    ``set_keys(applied_action=NO_KEY)``; ``set_keys(valid=NO_KEY)`` trains on
    every row. So torchrl's ``SACTrainer``, which calls
    ``set_keys(reward="reward", done="done", terminated="terminated",
    action="action")``, leaves BSAC's training tuple as it is.

    Discount: ``make_value_estimator(ValueEstimators.TD0, gamma=...)`` (the
    ``gamma`` argument is a shortcut for it) sets the gamma of the TD(0)
    target, which the loss computes itself (it has no value estimator). ``forward`` writes the per-row TD error ``max_i |Q_i(b, a) - y|``
    under the ``priority`` key of the input tensordict (``"td_error"``), so a
    ``PrioritizedReplayBuffer`` can ``update_tensordict_priority`` it.

    ``forward(td)`` returns a TensorDict with ``loss_actor``, ``loss_qvalue``,
    ``loss_alpha`` (each backpropagates only into its own parameters, so
    their sum can be minimised with one optimiser), ``alpha`` and
    ``entropy`` (detached). Target critic: ``target_qvalue_network_params``,
    updated with torchrl's ``SoftUpdate(loss, tau=...)`` or by
    :class:`~torchrl_teleop.objectives.BSACUpdater`, which also runs the whole
    update step fast.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from torchrl.objectives import SoftUpdate
        >>> from torchrl_teleop.modules import make_actor, make_critic
        >>> from torchrl_teleop.objectives import BSACLoss, bsac_keys
        >>> spec = Bounded(-torch.ones(3), torch.ones(3), (3,))
        >>> actor = make_actor("augmented", 56, spec)
        >>> loss = BSACLoss(actor, make_critic(37, 3))
        >>> n = 8
        >>> td = TensorDict({
        ...     "belief": torch.randn(n, 37),
        ...     ("next", "belief"): torch.randn(n, 37),
        ...     ("next", "decision_augmented"): torch.randn(n, 56),
        ...     ("next", "decision_next_augmented"): torch.randn(n, 56),
        ...     ("next", "applied_action"): spec.rand((n,)),
        ...     ("next", "applied_valid"): torch.ones(n, 1, dtype=torch.bool),
        ...     ("next", "reward"): torch.randn(n, 1),
        ...     ("next", "done"): torch.zeros(n, 1, dtype=torch.bool),
        ...     ("next", "terminated"): torch.zeros(n, 1, dtype=torch.bool),
        ... }, [n])
        >>> updater = SoftUpdate(loss, tau=0.005)
        >>> out = loss(td)
        >>> (out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]).backward()
        >>> sorted(out.keys())
        ['alpha', 'entropy', 'loss_actor', 'loss_alpha', 'loss_qvalue']
        >>> td["td_error"].shape  # per row, for prioritized replay
        torch.Size([8])
        >>> # the delay-free SAC baseline: same class, other keys
        >>> sac = BSACLoss(make_actor("observation", 37, spec), make_critic(37, 3))
        >>> sac.set_keys(**bsac_keys("sac"))
    """

    @dataclass
    class _AcceptedKeys(KeyedLoss._AcceptedKeys):
        """The tensordict keys BSACLoss reads (all settable with ``set_keys``): its
        inputs below and the keys every loss reads
        (:class:`~torchrl_teleop.objectives.keyed.KeyedLoss._AcceptedKeys`).

        Keys marked *next* are read from the ``"next"`` sub-tensordict and
        given relative to it (a full path such as ``("next", "reward")``
        raises a ValueError that says what to pass); the others are keys of
        the row (they may point into ``"next"``, as ``actor_input`` does).

        Attributes:
            actor_input: x_j, what the policy saw when it chose the applied
                command. Default ``("next", "decision_augmented")``.
            next_actor_input: *next*, x_{j+1}. Default ``"decision_next_augmented"``.
            belief: the critic input b_j (privileged true state). Default ``"belief"``.
            next_belief: *next*, b_{j+1}. Default ``"belief"``.
            discount: the per-row discount of the bootstrap, gamma ** m, written by
                :func:`~torchrl_teleop.objectives.nstep.n_step_rows` for n-step
                targets (``set_keys(discount="discount")``). Default ``NO_KEY``: every
                row bootstraps one step ahead with ``gamma``.

        ``None`` restores a key's default, as in torchrl; :data:`~torchrl_teleop.objectives.NO_KEY`
        switches ``applied_action``, ``valid`` or ``discount`` off. (``set_keys(valid=None)``
        and ``set_keys(applied_action=None)`` still switch those off, with a
        DeprecationWarning.)
        """

        actor_input: NestedKey = ("next", "decision_augmented")
        next_actor_input: NestedKey = "decision_next_augmented"
        belief: NestedKey = "belief"
        next_belief: NestedKey = "belief"
        discount: NestedKey = NO_KEY

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    #: The keys read from the ``"next"`` sub-tensordict, given relative to it.
    NEXT_KEYS = ("next_actor_input", "next_belief", *KeyedLoss.NEXT_KEYS)
    OPTIONAL_KEYS = ("applied_action", "valid", "discount")
    READ_KEYS = ("actor_input", "next_actor_input", "belief", "next_belief", "acting", "reward", "done", "terminated",
                 "valid", "discount")
    KEYS_HELP = "see docs/keys.md, bsac_keys() and set_keys()"
    out_keys = ["loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy"]

    actor_network: TensorDictModule
    qvalue_network: nn.Module
    target_qvalue_network_params: TensorDictParams

    def __init__(
        self,
        actor_network: ProbabilisticTensorDictSequential,
        qvalue_network: nn.Module,
        *,
        num_qvalue_nets: int = 2,
        action_spec: TensorSpec | None = None,
        alpha_init: float = 1.0,
        fixed_alpha: bool = False,
        target_entropy: str | float = "auto",
        gamma: float = 0.99,
        loss_function: str = "l2",
        crossq: bool = False,
    ) -> None:
        super().__init__()
        if not isinstance(actor_network, ProbabilisticTensorDictSequential):
            raise ValueError(
                "actor_network must be a ProbabilisticTensorDictSequential (e.g. a torchrl "
                f"ProbabilisticActor from make_actor), got {type(actor_network).__name__}"
            )
        if isinstance(num_qvalue_nets, bool) or not isinstance(num_qvalue_nets, int) or num_qvalue_nets < 1:
            raise ValueError(f"num_qvalue_nets must be an int >= 1, got {num_qvalue_nets!r}")
        check_positive("alpha_init", alpha_init)
        if not isinstance(fixed_alpha, bool):
            raise ValueError(f"fixed_alpha must be True or False, got {fixed_alpha!r}")
        if loss_function not in _LOSS_FUNCTIONS:
            raise ValueError(f"loss_function must be one of {_LOSS_FUNCTIONS}, got {loss_function!r}")
        self.loss_function = loss_function
        if not isinstance(crossq, bool):
            raise ValueError(f"crossq must be True or False, got {crossq!r}")
        critic = qvalue_network.module if isinstance(qvalue_network, TensorDictModule) else qvalue_network
        if crossq and not getattr(critic, "batch_norm", False):
            raise ValueError("crossq=True needs a critic with batch normalisation: "
                             "make_critic(..., batch_norm=True) (an EnsembleQNet with batch_norm=True)")
        if getattr(critic, "batch_norm", False) and not crossq:
            raise ValueError("a critic with batch_norm=True is trained with crossq=True (the batch statistics "
                             "need the joint batch of (b, a) and (b', a')); pass crossq=True")
        self.crossq = crossq
        self.num_qvalue_nets = num_qvalue_nets
        self.fixed_alpha = fixed_alpha

        # Networks are registered as ordinary children (not torchrl's
        # functional params) so the hot path calls them directly, without
        # swapping parameters in and out of a stateless module at every call.
        self.actor_network = actor_network
        self.qvalue_network = as_ensemble(qvalue_network, num_qvalue_nets)
        self._actor_in_key = self._actor_key(actor_network)
        self._check_unbatched_bounds(actor_network)
        self._setup_fast_actor(actor_network)

        # Target critic: buffers in a TensorDictParams child named
        # target_<name>_params, which is what torchrl's SoftUpdate looks for
        # (its source is the qvalue_network_params property below).
        self.target_qvalue_network_params = TensorDictParams(
            self.qvalue_network_params.apply(lambda p: nn.Buffer(p.data.clone()), filter_empty=False),
            no_convert=True,
        )
        set_target_updater(self, "qvalue_network", False)

        device = next(self.qvalue_network.parameters()).device
        log_alpha = torch.tensor(math.log(alpha_init), device=device)
        if fixed_alpha:
            self.register_buffer("log_alpha", log_alpha)
        else:
            self.register_parameter("log_alpha", nn.Parameter(log_alpha))
        self.register_buffer("target_entropy", torch.tensor(self._target_entropy(target_entropy, action_spec), device=device))
        self.make_value_estimator(ValueEstimators.TD0, gamma=gamma)

    # ----------------------------------------------------------------- setup
    @staticmethod
    def _actor_key(actor: ProbabilisticTensorDictSequential) -> NestedKey:
        keys = [k for k in actor.in_keys]
        if len(keys) != 1:
            raise ValueError(
                f"actor_network must read exactly one key (the loss feeds actor_input under it), got in_keys={keys}"
            )
        return keys[0]

    @staticmethod
    def _check_unbatched_bounds(actor: ProbabilisticTensorDictSequential) -> None:
        """An actor whose action bounds carry an env batch dimension (built from a batched
        env's ``action_spec``) works in rollouts of that env but not on a replay batch."""
        head = actor.module[-1] if isinstance(getattr(actor, "module", None), nn.ModuleList) else None
        kwargs = dict(getattr(head, "distribution_kwargs", {}) or {})
        for name in ("low", "high"):
            bound = kwargs.get(name)
            if isinstance(bound, torch.Tensor) and bound.ndim > 1:
                raise ValueError(
                    f"actor_network's action bounds ({name}) have the batched shape {tuple(bound.shape)}: it was built "
                    "from a batched env's action_spec, and would fail on a replay batch of another size. Build it "
                    "from the spec of one env: make_actor(..., env.action_spec_unbatched, ...) (make_actor also "
                    "accepts env.action_spec and unbatches it)"
                )

    def _setup_fast_actor(self, actor: ProbabilisticTensorDictSequential) -> None:
        """Detect the standard tanh-Gaussian actor and keep what the fast path needs."""
        self.__dict__["_policy_net"] = None
        self.__dict__["_residual"] = residual_box(actor)  # a residual actor: its box moves with the input
        if self._residual is not None:
            self.__dict__["_policy_net"] = self._residual.net
            return
        parts = tanh_gaussian_parts(actor)
        if parts is None:
            return
        net, low, high = parts
        self.__dict__["_policy_net"] = net
        self.register_buffer("_action_mid", ((high + low) / 2).clone())
        self.register_buffer("_action_half", ((high - low) / 2).clone())

    def _target_entropy(self, target_entropy, action_spec) -> float:
        if target_entropy != "auto":
            if isinstance(target_entropy, bool) or not isinstance(target_entropy, (int, float)):
                raise ValueError(f"target_entropy must be 'auto' or a float, got {target_entropy!r}")
            return float(target_entropy)
        spec = action_spec if action_spec is not None else getattr(self.actor_network, "spec", None)
        if isinstance(spec, Composite):
            leaf = None
            for key in getattr(self.actor_network, "dist_sample_keys", ["action"]):
                if key in spec.keys(True):
                    leaf = spec[key]
            spec = leaf
        if spec is None or len(spec.shape) == 0:
            raise ValueError(
                "target_entropy='auto' needs the action dimension: pass action_spec or a float target_entropy"
            )
        return -float(spec.shape[-1])

    @property
    def qvalue_network_params(self) -> TensorDict:
        """The online critic parameters (the source of the target's soft update)."""
        return TensorDict.from_module(self.qvalue_network, as_module=True)

    def declare_target_updater(self) -> None:
        """Tells torchrl's LossModule that the target critic has an updater (an
        updater of this library, :class:`~torchrl_teleop.objectives.BSACUpdater`,
        or torchrl's ``SoftUpdate``), so that using the target raises no warning."""
        set_target_updater(self, "qvalue_network", True)

    def critic_param_lists(self) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """(online, target): the critic's parameters and their target copies, in
        the same order (what a soft update pairs); cached."""
        # Cached under a LOSS_CACHE_PREFIX name: LossModule drops those on .to()/_apply.
        cached = self.__dict__.get(_PARAM_LISTS)
        if cached is None:
            online = self.qvalue_network.param_list()
            names = {id(p): n for n, p in self.qvalue_network.named_parameters()}
            target_td = self.target_qvalue_network_params
            target = [target_td.get(tuple(names[id(p)].split("."))) for p in online]
            cached = self.__dict__[_PARAM_LISTS] = (online, target)
        return cached

    # ------------------------------------------------------------ n-step, discount
    def n_step_rows(self, rows: TensorDictBase, n: int) -> TensorDictBase:
        """``rows`` (batch shape ``[*B, T]``, T consecutive steps per env) with this loss's
        n-step targets (:func:`~torchrl_teleop.objectives.nstep.n_step_rows`): its next actor
        input, next belief, done and terminated from m <= n steps ahead, its reward summed
        with its gamma, and gamma ** m under its ``discount`` key, which must be set
        (``set_keys(discount="discount")``).

        Example:
            >>> import torch
            >>> from tensordict import TensorDict
            >>> from torchrl.data import Bounded
            >>> from torchrl_teleop.modules import make_actor, make_critic
            >>> spec = Bounded(-torch.ones(3), torch.ones(3), (3,))
            >>> loss = BSACLoss(make_actor("augmented", 8, spec), make_critic(5, 3), action_spec=spec, gamma=0.5)
            >>> loss.set_keys(discount="discount")
            >>> rows = TensorDict({("next", "reward"): torch.ones(2, 3, 1), ("next", "belief"): torch.randn(2, 3, 5),
            ...                    ("next", "decision_next_augmented"): torch.randn(2, 3, 8),
            ...                    ("next", "done"): torch.zeros(2, 3, 1, dtype=torch.bool),
            ...                    ("next", "terminated"): torch.zeros(2, 3, 1, dtype=torch.bool)}, [2, 3])
            >>> loss.n_step_rows(rows, 2)["discount"][0].flatten().tolist()  # the last row has no step after it
            [0.25, 0.25, 0.5]
        """
        from torchrl_teleop.objectives.nstep import loss_n_step_rows

        return loss_n_step_rows(self, rows, n, ["next_actor_input", "next_belief"])

    def make_value_estimator(self, value_type: ValueEstimators | None = None, **hyperparams):
        """Sets the discount of BSAC's target; builds no estimator.

        BSAC's target is the one-step soft Bellman backup of Eq. 24, computed in
        the loss itself on plain tensors (the critic reads the belief, the next
        action comes from the actor on the augmented state, which no torchrl
        estimator pairs), so the loss has no value estimator
        (``loss.value_estimator`` is None). The torchrl call is kept for its
        discount: ``make_value_estimator(ValueEstimators.TD0, gamma=0.95)``; a
        ``TD0Estimator`` instance passes its gamma. Other estimators raise.
        """
        if value_type is None:
            value_type = ValueEstimators.TD0
        if isinstance(value_type, TD0Estimator):
            gamma = float(value_type.gamma)
        elif value_type in (ValueEstimators.TD0, TD0Estimator):
            unknown = set(hyperparams) - {"gamma", "device"}
            if unknown:
                raise ValueError(f"make_value_estimator accepts gamma (and device), got {sorted(unknown)}")
            gamma = hyperparams.get("gamma", getattr(self, "gamma", 0.99))
        else:
            raise ValueError(
                f"value_type must be ValueEstimators.TD0 (the only one BSACLoss supports), got {value_type!r}"
            )
        if isinstance(gamma, torch.Tensor):
            gamma = float(gamma)
        if isinstance(gamma, bool) or not isinstance(gamma, (int, float)) or not 0.0 <= gamma <= 1.0:
            raise ValueError(f"gamma must be a float in [0, 1], got {gamma!r}")
        self.gamma = float(gamma)
        self.value_estimator = None
        self.value_type = ValueEstimators.TD0
        return self

    @property
    def alpha(self) -> torch.Tensor:
        """The current entropy temperature (detached)."""
        return self.log_alpha.detach().exp()

    # ------------------------------------------------------------- the math
    def _sample(self, x: torch.Tensor, noise: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        """a ~ pi(. | x) (reparametrised) and log pi(a | x), shape (B, A) and (B,)."""
        net = self._policy_net
        if net is None:
            return sample_generic(self.actor_network, self._actor_in_key, x)
        loc, scale = net(x)
        if self._residual is not None:
            mid, half = self._residual.mid_half(x)
            return sample_tanh_gaussian(loc, scale, mid, half, noise)
        return sample_tanh_gaussian(loc, scale, self._action_mid, self._action_half, noise)

    def read_inputs(self, td: TensorDictBase) -> tuple:
        """The input tensors of :meth:`loss_terms`, flattened to (N, d) rows:
        (x, next_x, belief, next_belief, action, reward, terminated, valid, discount);
        read once per update (``valid``, ``discount``: None where the key is switched
        off). A missing key raises a KeyError naming it."""
        names = ("actor_input", "next_actor_input", "belief", "next_belief", "acting", "reward", "terminated")
        x, next_x, belief, next_belief, action, reward, terminated = (self._get(td, name) for name in names)
        valid = self._valid(td)
        discount = self._discount(td)
        return (
            x.flatten(0, -2),
            next_x.flatten(0, -2),
            belief.flatten(0, -2),
            next_belief.flatten(0, -2),
            action.flatten(0, -2),
            reward.reshape(-1, 1),
            terminated.reshape(-1, 1),
            valid,
            discount,
        )

    def loss_terms(self, x, next_x, belief, next_belief, action, reward, terminated, valid, discount=None, noise=None,
                   td_error=None, actor=True):
        """The loss terms on plain tensors (the hot path of forward and of BSACUpdater.update).

        ``noise``: optional standard-normal draws of shape (2, N, A): [0] for the
        actor term's action, [1] for the next action (fixes the randomness in
        tests); drawn here if None. ``discount``: per-row (N,) discounts of the
        bootstrap (n-step targets), None for ``gamma``. ``td_error``: a list that receives the
        detached per-row ``max_i |Q_i - y|`` (forward asks for it; the update
        path does not, and runs the same ops as without it). ``actor=False``: the critic
        term only (a critic-only step of a policy delay); the other four are then None.

        Returns (loss_actor, loss_qvalue, loss_alpha, alpha, entropy), scalars.
        """
        qnet = self.qvalue_network
        online, target = self.critic_param_lists()
        if noise is None and self._policy_net is not None:
            noise = torch.randn(2, x.shape[0], action.shape[-1], device=x.device, dtype=x.dtype)
        elif noise is not None and noise.shape != (2, x.shape[0], action.shape[-1]):
            raise ValueError(
                f"noise must have shape (2, N, A) = {(2, x.shape[0], action.shape[-1])}, got {tuple(noise.shape)}"
            )
        noise_now, noise_next = (None, None) if noise is None else (noise[0], noise[1])
        log_alpha = self.log_alpha
        alpha = log_alpha.detach().exp()
        if valid is None:
            weights = None
        else:
            # mean_valid(v) = v . weights; one dot product per loss term.
            weights = valid.to(reward.dtype)
            weights = weights / weights.sum().clamp_min(1.0)

        def mean_valid(v):
            return v.mean() if weights is None else torch.dot(v, weights)

        # Target (Eq. 24): next action from the policy on the next actor input.
        q = None  # crossq: both halves come from one pass of the online critic, below
        with torch.no_grad():
            next_action, next_log_prob = self._sample(next_x, noise_next)
            if not self.crossq:
                next_q = qnet.functional(target, next_belief, next_action).amin(0)
        if self.crossq:
            # CrossQ: (b, a) and (b', a') in one batch, normalised with its statistics.
            n = belief.shape[0]
            both = qnet.functional(online, torch.cat([belief, next_belief]), torch.cat([action, next_action]),
                                   batch_stats=True).squeeze(-1)
            q, next_q = both[:, :n], both[:, n:].detach().amin(0).unsqueeze(-1)
        with torch.no_grad():
            next_v = next_q.squeeze(-1) - alpha * next_log_prob
            not_term = (~terminated).to(reward.dtype).squeeze(-1)
            if discount is None:
                y = torch.addcmul(reward.squeeze(-1), not_term, next_v, value=self.gamma)
            else:
                y = torch.addcmul(reward.squeeze(-1), not_term * discount.to(reward.dtype), next_v)

        if q is None:
            q = qnet.functional(online, belief, action).squeeze(-1)  # (N_nets, B)
        if td_error is not None:
            td_error.append((q.detach() - y).abs_().amax(0))
        if self.loss_function == "l2":
            per_row = (q - y).square_().sum(0).mul_(0.5)
        else:
            per_row = F.smooth_l1_loss(q, y.expand_as(q), reduction="none").sum(0)
        loss_qvalue = mean_valid(per_row)
        if not actor:
            return None, loss_qvalue, None, None, None

        # Actor (Eq. 25) at the belief; the critic weights are detached so that
        # this term trains the actor only (and the backward skips weight grads).
        new_action, log_prob = self._sample(x, noise_now)
        if self.crossq:  # the critic's running statistics (CrossQ's actor step)
            q_pi = qnet.functional([p.detach() for p in online], belief, new_action, batch_stats=False)
        else:
            q_pi = qnet.functional([p.detach() for p in online], belief, new_action)
        q_pi = q_pi.amin(0).squeeze(-1)
        loss_actor = mean_valid(alpha * log_prob - q_pi)

        mean_log_prob = mean_valid(log_prob.detach())
        loss_alpha = -log_alpha * (mean_log_prob + self.target_entropy)
        return loss_actor, loss_qvalue, loss_alpha, alpha, -mean_log_prob

    def forward(self, tensordict: TensorDictBase, *, noise: torch.Tensor | None = None) -> TensorDictBase:
        """Losses on a batch of rows (any batch shape; rows are flattened).

        Args:
            tensordict: rows carrying the loss's keys (see :class:`_AcceptedKeys`);
                the per-row TD error is written into it under ``priority``.
            noise: optional standard-normal draws of shape (2, N, A) for the
                reparametrised actions, [0] for the actor term, [1] for the
                next action; drawn here if None. Fixing it makes a forward
                pass deterministic (tests, comparisons).
        """
        td_error = []
        loss_actor, loss_qvalue, loss_alpha, alpha, entropy = self.loss_terms(
            *self.read_inputs(tensordict), noise=noise, td_error=td_error
        )
        # The per-row priority, in the input's batch shape (torchrl's
        # PrioritizedReplayBuffer reads it back with update_tensordict_priority).
        priority = td_error[0]
        if priority.numel() == tensordict.batch_size.numel():
            priority = priority.reshape(tensordict.batch_size)
        tensordict.set(self.tensor_keys.priority, priority)
        return TensorDict(
            {
                "loss_actor": loss_actor,
                "loss_qvalue": loss_qvalue,
                "loss_alpha": loss_alpha,
                "alpha": alpha,
                "entropy": entropy,
            },
            batch_size=[],
        )
