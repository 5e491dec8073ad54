"""Actor and critic builders for BSAC and its baselines.

The paper's networks (Section IV-A): two hidden layers of 256 ReLU units for
both the actor and the critic. The actor is a torchrl ``ProbabilisticActor``
with a ``TanhNormal`` head bounded to the action spec; the critic is an
ensemble of ``num_nets`` Q-functions stored as stacked weights so that one
batched matmul per layer evaluates all of them (this is what makes the twin
critics cheap, see ``benchmarks/update_throughput.py``).

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from torchrl.data import Bounded
    >>> from torchrl.envs.utils import ExplorationType, set_exploration_type
    >>> from torchrl_teleop.modules import make_actor, make_critic
    >>> spec = Bounded(-torch.ones(3), torch.ones(3), (3,))
    >>> actor = make_actor("augmented", 56, spec)
    >>> td = actor(TensorDict({"augmented": torch.randn(4, 56)}, [4]))
    >>> td["action"].shape, td["action_log_prob"].shape
    (torch.Size([4, 3]), torch.Size([4]))
    >>> with set_exploration_type(ExplorationType.DETERMINISTIC):  # evaluation
    ...     mean_action = actor(TensorDict({"augmented": torch.randn(4, 56)}, [4]))["action"]
    >>> critic = make_critic(37, 3)  # Q(belief, action) for both twins
    >>> critic(torch.randn(4, 37), torch.rand(4, 3)).shape
    torch.Size([2, 4, 1])
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence

import torch
from tensordict import TensorDict  # noqa: F401  (the docstring examples use it)
from tensordict.nn import InteractionType, NormalParamExtractor, TensorDictModule
from torch import nn

from torchrl.data import Bounded, Composite, TensorSpec
from torchrl.modules import ProbabilisticActor, TanhNormal

from torchrl_teleop._checks import check_int

__all__ = [
    "EnsembleQNet",
    "ListEnsemble",
    "ResidualBox",
    "as_ensemble",
    "make_actor",
    "make_critic",
    "mlp",
    "orthogonal_init_",
]

_ACTIVATIONS = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU}


def _check_hidden(hidden: Sequence[int]) -> tuple[int, ...]:
    try:
        hidden = tuple(int(h) for h in hidden)
    except TypeError:
        raise ValueError(f"hidden must be a sequence of positive ints, got {hidden!r}") from None
    if len(hidden) == 0 or any(h <= 0 for h in hidden):
        raise ValueError(f"hidden must be a non-empty sequence of positive ints, got {hidden!r}")
    return hidden


def _activation(activation: str) -> type[nn.Module]:
    try:
        return _ACTIVATIONS[activation]
    except KeyError:
        raise ValueError(
            f"activation must be one of {sorted(_ACTIVATIONS)}, got {activation!r}"
        ) from None


def mlp(in_dim: int, out_dim: int, hidden: Sequence[int] = (256, 256), activation: str = "relu") -> nn.Sequential:
    """A plain ``nn.Sequential`` multi-layer perceptron (Linear, act, ..., Linear).

    Example:
        >>> mlp(37, 1).forward(torch.zeros(2, 37)).shape
        torch.Size([2, 1])
    """
    hidden = _check_hidden(hidden)
    act = _activation(activation)
    layers: list[nn.Module] = []
    dims = (check_int("in_dim", low=1, value=in_dim), *hidden)
    for d_in, d_out in zip(dims[:-1], dims[1:]):
        # In place after a Linear is safe (Linear's backward does not need its
        # output) and saves an allocation per layer per call.
        layers += [nn.Linear(d_in, d_out), act(inplace=True) if act is nn.ReLU else act()]
    layers.append(nn.Linear(dims[-1], check_int("out_dim", low=1, value=out_dim)))
    return nn.Sequential(*layers)


def _action_leaf(action_spec: TensorSpec) -> Bounded:
    if isinstance(action_spec, Composite):
        if "action" not in action_spec.keys():
            raise ValueError(
                "action_spec is a Composite without an 'action' entry; pass the action's own spec"
            )
        action_spec = action_spec["action"]
    if not isinstance(action_spec, Bounded):
        raise ValueError(
            "action_spec must be a Bounded spec (the TanhNormal head maps onto its box), "
            f"got {type(action_spec).__name__}"
        )
    if len(action_spec.shape) > 1:
        return _unbatched(action_spec)
    return action_spec


def _unbatched(spec: Bounded) -> Bounded:
    """The one-env spec of a batched env's action spec (``env.action_spec`` of
    ``num_envs=N`` has shape ``(N, A)``): the policy acts on any batch, so its bounds are
    those of one action. Refuses bounds that differ between the envs."""
    act_dim = int(spec.shape[-1])
    low = spec.space.low.reshape(-1, act_dim)
    high = spec.space.high.reshape(-1, act_dim)
    if not (bool((low == low[0]).all()) and bool((high == high[0]).all())):
        raise ValueError(
            f"action_spec has the batched shape {tuple(spec.shape)} with bounds that differ between envs; "
            "pass the action spec of one env (env.action_spec_unbatched)"
        )
    return Bounded(low[0].clone(), high[0].clone(), shape=(act_dim,), dtype=spec.dtype, device=spec.device)


class _InputCheck:
    """Forward pre-hook of the actor's network: its input must have ``in_dim`` values."""

    def __init__(self, in_key, in_dim: int):
        self.in_key, self.in_dim = in_key, in_dim

    def __call__(self, module, args):
        x = args[0] if args else None
        if isinstance(x, torch.Tensor) and x.shape[-1:] != (self.in_dim,):
            raise ValueError(
                f"the actor reads {self.in_key!r} of size {self.in_dim}, got size {x.shape[-1] if x.ndim else None}: "
                "the env is not the one it was built for (another link, history K or observation?). An "
                "augmented-state policy reads observation + K x action + 1 values: run it under a link its K covers, "
                "built as it was trained (torchrl_teleop.policies.pretrained: policy.make_env(); a policy file: the delay in "
                "its metadata, see recipes/evaluate.py)"
            )


class ResidualBox(nn.Module):
    """A residual policy over a base command ``u``, the last ``act_dim`` values of the
    input: the ``loc, scale`` network ``net`` drives a ``TanhNormal`` on the box
    ``[u - radius, u + radius]`` around it, so that the action is
    ``u + radius * tanh(loc + scale * noise)`` and the squashed mean at ``loc = 0`` is the
    base command itself. The policy starts from the base controller and learns a
    bounded correction; its log-prob (and so SAC's entropy) does not depend on ``u``.

    The action may leave the env's box by up to ``radius`` where ``u`` is at a torque
    limit; the robot's motors clip it (FreeFloating does), and the critic learns that
    beyond the limit nothing changes. A box around ``u`` cut to the env's limits would
    have its centre away from a saturated ``u`` (the predictor's tuned commands saturate
    about half of the time), and the entropy bonus would pull the policy off the limit.

    It returns ``(loc, scale, low, high)``: :func:`make_actor` maps them onto the
    ``TanhNormal``'s arguments; :class:`~torchrl_teleop.objectives.BSACLoss` samples
    it on its tensor-only path (:meth:`mid_half`). Residual predictive BSAC
    (``algorithm="rbsac"``) reads the predictive controller's command from the forecast
    (:class:`~torchrl_teleop.modules.controllers.NominalForecast` with ``command=True``).

    Args:
        net: maps the input (..., in_dim) to ``(loc, scale)``, each (..., act_dim).
        act_dim: the action size (the base command's).
        radius: the half-width of the box around ``u`` (> 0, in action units); kept in
            the state dict.

    Example:
        >>> import torch
        >>> from tensordict.nn import NormalParamExtractor
        >>> net = nn.Sequential(nn.Linear(5, 4), NormalParamExtractor())
        >>> _ = torch.nn.init.zeros_(net[0].weight), torch.nn.init.zeros_(net[0].bias)
        >>> box = ResidualBox(net, act_dim=2, radius=0.25)
        >>> loc, scale, low, high = box(torch.tensor([0.0, 0.0, 0.0, 0.5, -0.1]))
        >>> low, high                    # around the base command, the input's last two values
        (tensor([ 0.2500, -0.3500]), tensor([0.7500, 0.1500]))
    """

    def __init__(self, net: nn.Module, act_dim: int, radius: float = 0.25):
        super().__init__()
        check_int("act_dim", low=1, value=act_dim)
        if isinstance(radius, bool) or not isinstance(radius, (int, float)) or not (0.0 < radius < math.inf):
            raise ValueError(f"radius={radius!r} must be a finite number > 0 (action units)")
        self.net = net
        self.act_dim = int(act_dim)
        # In the state dict, so that a policy file rebuilds the box it was trained with.
        self.register_buffer("radius", torch.full((self.act_dim,), float(radius)))

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # The constructor's check, for a radius that comes from a file.
        r = state_dict.get(prefix + "radius")
        if isinstance(r, torch.Tensor):
            if tuple(r.shape) != (self.act_dim,) or not bool(torch.isfinite(r).all() and (r > 0).all()):
                raise ValueError(f"radius={r.tolist() if r.numel() <= 8 else tuple(r.shape)!r} (state dict key "
                                 f"{prefix + 'radius'!r}) must hold {self.act_dim} finite numbers > 0 (action units)")
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def mid_half(self, x: torch.Tensor):
        """The box's centre (the base command, (..., act_dim)) and half-width ((act_dim,))."""
        return x[..., -self.act_dim:], self.radius

    def forward(self, x: torch.Tensor):
        loc, scale = self.net(x)
        u, half = self.mid_half(x)
        return loc, scale, u - half, u + half

    def extra_repr(self) -> str:
        return f"base command: the input's last {self.act_dim} values, radius={float(self.radius[0]):g}"


def make_actor(
    in_key,
    in_dim: int,
    action_spec: TensorSpec,
    hidden: Sequence[int] = (256, 256),
    *,
    activation: str = "relu",
    out_key="action",
    residual: bool = False,
) -> ProbabilisticActor:
    """The tanh-Gaussian policy pi(a | x) as a torchrl ``ProbabilisticActor``.

    The network maps ``in_key`` (``"augmented"`` for BSAC/SACAS, ``"observation"``
    for Mapping and delay-free SAC) to ``loc`` and ``scale`` (torchrl's
    ``NormalParamExtractor``: biased softplus, lower bound 1e-4); the
    ``TanhNormal`` head squashes the sample into the box of ``action_spec``.
    It writes ``out_key`` and ``"action_log_prob"``.

    The default interaction type is RANDOM (a sample), which is what data
    collection wants; for evaluation wrap calls in
    ``set_exploration_type(ExplorationType.DETERMINISTIC)``, which returns the
    squashed mean ``mid + half * tanh(loc)``.

    Args:
        in_key: the tensordict key the policy reads at deployment.
        in_dim: the size of that input (e.g. 56 = 37 + 6 * 3 + 1 for the
            augmented state with history 6 on a 37-dim observation).
        action_spec: a ``Bounded`` spec (or a ``Composite`` holding ``"action"``). A
            batched env's spec (``env.action_spec`` of ``num_envs=N``, shape ``(N, A)``) is
            taken as its one-env spec ``env.action_spec_unbatched``: the actor then acts on
            any batch, the env's and the replay buffer's.
        hidden: hidden layer widths; the paper uses (256, 256).
        activation: ``"relu"`` (paper), ``"tanh"`` or ``"elu"``.
        out_key: where the action is written.
        residual: a residual policy over the base command held in the input's last
            ``A`` values (:class:`ResidualBox`, radius 0.25; residual predictive BSAC).

    Example:
        >>> from torchrl.data import Bounded
        >>> spec = Bounded(-torch.ones(3), torch.ones(3), (3,))
        >>> actor = make_actor("observation", 37, spec, hidden=(64, 64))
        >>> actor(TensorDict({"observation": torch.zeros(37)}))["action"].shape
        torch.Size([3])
    """
    spec = _action_leaf(action_spec)
    act_dim = check_int("action_spec.shape[-1]", low=1, value=int(spec.shape[-1]) if len(spec.shape) else 0)
    net = nn.Sequential(*mlp(in_dim, 2 * act_dim, hidden, activation), NormalParamExtractor())
    # A clear error for an input of another size (another link or history K) instead of
    # torch's "mat1 and mat2 shapes cannot be multiplied"; a hook adds no parameter.
    net.register_forward_pre_hook(_InputCheck(in_key, in_dim))
    low = spec.space.low.clone()
    high = spec.space.high.clone()
    if not isinstance(residual, bool):
        raise TypeError(f"residual={residual!r} must be a bool")
    if residual:
        if in_dim <= act_dim:
            raise ValueError(f"residual=True reads the base command from the input's last {act_dim} values; "
                             f"in_dim={in_dim} leaves no state before it")
        # the box moves with the input: the network's module writes its bounds beside loc and scale
        dist_keys, bounds = ["loc", "scale", "low", "high"], {}
        net = ResidualBox(net, act_dim)
    else:
        dist_keys, bounds = ["loc", "scale"], {"low": low, "high": high}
    module = TensorDictModule(net, in_keys=[in_key], out_keys=dist_keys)
    return ProbabilisticActor(
        module,
        in_keys=dist_keys,
        out_keys=[out_key],
        spec=spec.clone(),
        distribution_class=TanhNormal,
        distribution_kwargs=bounds,
        return_log_prob=True,
        default_interaction_type=InteractionType.RANDOM,
    )


class EnsembleQNet(nn.Module):
    """``num_nets`` independent Q(s, a) MLPs evaluated as one batched network.

    Layer ``k`` of all members is one weight of shape ``(num_nets, d_in, d_out)``
    and one bias of shape ``(num_nets, 1, d_out)``, so a forward pass is one
    ``baddbmm`` per layer for all critics instead of one ``addmm`` per layer per
    critic. Each member is initialised like an ``nn.Linear`` stack
    (U(-1/sqrt(fan_in), 1/sqrt(fan_in)) for weights and biases), independently.
    ``layer_norm=True`` normalises every hidden layer (LayerNorm without affine
    parameters, before the activation), which keeps critics stable at higher
    learning rates; the parameters stay the same.

    ``batch_norm=True`` (CrossQ's critics, Bhatt et al., ICLR 2024) normalises the
    input and every hidden layer of each member over the batch (no affine
    parameters, hidden layers before the activation). With batch statistics (``batch_stats=True``
    in :meth:`functional`, or a module in training mode called directly) the
    running mean and variance (buffers ``bn_mean{k}``, ``bn_var{k}``, shape
    ``(num_nets, 1, d)``) move towards the batch's by ``bn_momentum`` (torch's
    batch-norm conventions: the biased variance normalises, the unbiased one
    moves the running variance); otherwise the running statistics normalise. This is CrossQ's batch renormalisation in
    its warm-up phase (r = 1, d = 0), which at CrossQ's 100k warm-up updates
    covers every training of this library's budgets; the correction factors are
    not implemented.

    ``forward(obs, action)`` takes ``(*B, obs_dim)`` and ``(*B, act_dim)``
    (shared by all members) and returns ``(num_nets, *B, 1)``.

    :meth:`functional` evaluates the same network with another list of
    tensors (the target copy, or detached weights) without touching module
    state; the loss uses it for the target critic and the actor term.

    Example:
        >>> q = EnsembleQNet(37, 3, hidden=(256, 256), num_nets=2)
        >>> q(torch.zeros(5, 37), torch.zeros(5, 3)).shape
        torch.Size([2, 5, 1])
        >>> twins = [mlp(40, 1), mlp(40, 1)]
        >>> q = EnsembleQNet.from_modules(twins, obs_dim=37)  # same weights as the two MLPs
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden: Sequence[int] = (256, 256),
        num_nets: int = 2,
        *,
        activation: str = "relu",
        layer_norm: bool = False,
        batch_norm: bool = False,
        bn_momentum: float = 0.01,
        bn_eps: float = 1e-3,
    ) -> None:
        super().__init__()
        if not isinstance(layer_norm, bool):
            raise ValueError(f"layer_norm={layer_norm!r} must be True or False")
        if not isinstance(batch_norm, bool):
            raise ValueError(f"batch_norm={batch_norm!r} must be True or False")
        if layer_norm and batch_norm:
            raise ValueError("layer_norm=True and batch_norm=True are alternatives; choose one")
        if isinstance(bn_momentum, bool) or not isinstance(bn_momentum, (int, float)) or not 0.0 < bn_momentum <= 1.0:
            raise ValueError(f"bn_momentum must be a float in (0, 1], got {bn_momentum!r}")
        if isinstance(bn_eps, bool) or not isinstance(bn_eps, (int, float)) or not bn_eps > 0.0:
            raise ValueError(f"bn_eps must be a float > 0, got {bn_eps!r}")
        self.layer_norm = layer_norm
        self.batch_norm = batch_norm
        self.bn_momentum, self.bn_eps = float(bn_momentum), float(bn_eps)
        self.obs_dim = check_int("obs_dim", low=1, value=obs_dim)
        self.act_dim = check_int("act_dim", low=1, value=act_dim)
        self.num_nets = check_int("num_nets", low=1, value=num_nets)
        self.hidden = _check_hidden(hidden)
        if activation != "relu":
            _activation(activation)  # validates the name
        self.activation = activation
        dims = (obs_dim + act_dim, *self.hidden, 1)
        self.num_layers = len(dims) - 1
        for k, (d_in, d_out) in enumerate(zip(dims[:-1], dims[1:])):
            bound = 1.0 / math.sqrt(d_in)
            w = torch.empty(num_nets, d_in, d_out).uniform_(-bound, bound)
            b = torch.empty(num_nets, 1, d_out).uniform_(-bound, bound)
            self.register_parameter(f"weight{k}", nn.Parameter(w))
            self.register_parameter(f"bias{k}", nn.Parameter(b))
        if batch_norm:  # statistics of the input (0) and of each hidden layer's pre-activation (1, 2, ...)
            for k, d in enumerate(dims[:-1]):
                self.register_buffer(f"bn_mean{k}", torch.zeros(num_nets, 1, d))
                self.register_buffer(f"bn_var{k}", torch.ones(num_nets, 1, d))

    def extra_repr(self) -> str:
        return (
            f"obs_dim={self.obs_dim}, act_dim={self.act_dim}, hidden={self.hidden}, "
            f"num_nets={self.num_nets}, activation={self.activation!r}"
            + (", layer_norm=True" if self.layer_norm else "")
            + (f", batch_norm=True, bn_momentum={self.bn_momentum}" if self.batch_norm else "")
        )

    def param_list(self) -> list[torch.Tensor]:
        """The parameters in the order :meth:`functional` expects (w0, b0, w1, b1, ...)."""
        out = []
        for k in range(self.num_layers):
            out += [getattr(self, f"weight{k}"), getattr(self, f"bias{k}")]
        return out

    def _act(self, h: torch.Tensor) -> torch.Tensor:
        if self.activation == "relu":
            return torch.relu_(h)
        if self.activation == "tanh":
            return torch.tanh_(h)
        return nn.functional.elu(h, inplace=True)

    def _batch_norm(self, k: int, h: torch.Tensor, batch_stats: bool) -> torch.Tensor:
        """``h`` (num_nets, B, d) normalised per member with statistics ``k`` (0: the input,
        k: hidden layer k's pre-activation), the batch's or the running ones.

        torch's native batch norm, one kernel each way per member, several times faster on a
        CPU than the same arithmetic in separate ops. Its conventions: the batch's biased
        variance normalises, the unbiased one moves the running variance."""
        mean, var = getattr(self, f"bn_mean{k}"), getattr(self, f"bn_var{k}")
        # Member by member: h[m] is a contiguous (B, d) block, so no transposed copies.
        return torch.stack([
            nn.functional.batch_norm(h[m], mean[m, 0], var[m, 0], training=batch_stats,
                                     momentum=self.bn_momentum, eps=self.bn_eps)
            for m in range(h.shape[0])
        ])

    def functional(self, params: Sequence[torch.Tensor], obs: torch.Tensor, action: torch.Tensor,
                   *, batch_stats: bool | None = None) -> torch.Tensor:
        """Evaluate the ensemble with ``params`` (as laid out by :meth:`param_list`).

        ``batch_stats`` (critics with ``batch_norm`` only): True normalises with the
        batch's statistics and moves the running ones, False with the running ones;
        None follows the module's training mode."""
        batch = obs.shape[:-1]
        h = torch.cat([obs, action], -1).reshape(1, -1, self.obs_dim + self.act_dim)
        # The input is shared by all members: expand is a view, baddbmm reads it N times.
        h = h.expand(self.num_nets, -1, -1)
        bn = self.batch_norm
        if bn:
            batch_stats = self.training if batch_stats is None else batch_stats
        last = self.num_layers - 1
        if bn:
            h = self._batch_norm(0, h, batch_stats)
        for k in range(self.num_layers):
            h = torch.baddbmm(params[2 * k + 1], h, params[2 * k])
            if k < last:
                if bn:
                    h = self._batch_norm(k + 1, h, batch_stats)
                elif self.layer_norm:
                    h = nn.functional.layer_norm(h, h.shape[-1:])
                # In place is safe: baddbmm's backward does not need its output.
                h = self._act(h)
        return h.reshape(self.num_nets, *batch, 1)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.functional(self.param_list(), obs, action)

    @classmethod
    def from_modules(cls, modules: Sequence[nn.Module], obs_dim: int) -> EnsembleQNet:
        """Stack ``nn.Sequential`` MLPs (Linear, ReLU, ..., Linear) of equal shape.

        Each module must read ``cat([obs, action], -1)``; ``obs_dim`` says where
        the split is. The weights are copied.
        """
        linears = [[m for m in mod.modules() if isinstance(m, nn.Linear)] for mod in modules]
        if not linears or not linears[0]:
            raise ValueError("modules must be a non-empty sequence of MLPs made of nn.Linear layers")
        shapes = [tuple(l.weight.shape for l in ls) for ls in linears]
        if any(s != shapes[0] for s in shapes):
            raise ValueError(f"modules must have identical layer shapes, got {shapes}")
        first = linears[0]
        in_dim = first[0].in_features
        if not 0 < obs_dim < in_dim or first[-1].out_features != 1:
            raise ValueError(
                f"obs_dim must be in (0, {in_dim}) and the last layer must have 1 output, "
                f"got obs_dim={obs_dim}, last out_features={first[-1].out_features}"
            )
        hidden = tuple(l.out_features for l in first[:-1])
        out = cls(obs_dim, in_dim - obs_dim, hidden=hidden, num_nets=len(modules))
        with torch.no_grad():
            for k in range(len(first)):
                getattr(out, f"weight{k}").copy_(torch.stack([ls[k].weight.t() for ls in linears]))
                getattr(out, f"bias{k}").copy_(torch.stack([ls[k].bias[None] for ls in linears]))
        return out


def make_critic(
    in_dim: int,
    act_dim: int,
    hidden: Sequence[int] = (256, 256),
    num_nets: int = 2,
    *,
    activation: str = "relu",
    layer_norm: bool = False,
    batch_norm: bool = False,
) -> EnsembleQNet:
    """The twin critics Q_i(c, a), i < num_nets, as one :class:`EnsembleQNet`.

    ``in_dim`` is the size of the critic input: the belief (37 on FreeFloating)
    for BSAC, the augmented state for SACAS, the observation for Mapping and
    delay-free SAC. ``layer_norm``, ``batch_norm``: see :class:`EnsembleQNet`.

    Example:
        >>> critic = make_critic(37, 3)
        >>> critic(torch.zeros(8, 37), torch.zeros(8, 3)).shape
        torch.Size([2, 8, 1])
    """
    return EnsembleQNet(in_dim, act_dim, hidden=hidden, num_nets=num_nets, activation=activation,
                        layer_norm=layer_norm, batch_norm=batch_norm)


@torch.no_grad()
def orthogonal_init_(module: nn.Module, gain: float = 1.0) -> nn.Module:
    """Re-initialise every ``nn.Linear`` and every :class:`EnsembleQNet` layer of ``module`` in place
    with orthogonal weights of gain ``gain`` and zero biases; return ``module``.

    This is the initialisation of several public SAC codebases (BPQL's among them), where PyTorch's
    default (U(-1/sqrt(fan_in), 1/sqrt(fan_in))) gives weights about 1.7x smaller on a 256-wide
    layer. Each member of an ensemble gets its own orthogonal matrix. Parameters of other kinds
    (a LayerNorm's, the temperature) are left as they are. Apply it before a loss copies its
    target networks.

    Example:
        >>> critic = orthogonal_init_(make_critic(37, 3))
        >>> w = critic.weight1[0]  # member 0, 256 x 256
        >>> bool(torch.allclose(w.T @ w, torch.eye(256), atol=1e-4)), float(critic.bias1.abs().max())
        (True, 0.0)
    """
    gain = float(gain)
    if not (math.isfinite(gain) and gain > 0):
        raise ValueError(f"gain must be a finite number > 0, got {gain}")
    for m in module.modules():
        if isinstance(m, nn.Linear):
            nn.init.orthogonal_(m.weight, gain=gain)
            if m.bias is not None:
                m.bias.zero_()
        elif isinstance(m, EnsembleQNet):
            for k in range(m.num_layers):
                w = getattr(m, f"weight{k}")  # (num_nets, d_in, d_out): y = x @ w, so w[i].T is nn.Linear's weight
                for i in range(w.shape[0]):
                    nn.init.orthogonal_(w[i], gain=gain)
                getattr(m, f"bias{k}").zero_()
    return module


class ListEnsemble(nn.Module):
    """Runs ``num_nets`` copies of any ``(obs, action) -> (*B, 1)`` module.

    The slow, general fallback of :class:`~torchrl_teleop.objectives.BSACLoss`
    for critics that are not an :class:`EnsembleQNet`: member ``i`` is a deep
    copy whose parameters are re-initialised (``reset_parameters``) for every
    member after the first, so that the twins start different.
    """

    def __init__(self, module: nn.Module, num_nets: int) -> None:
        super().__init__()
        self.num_nets = check_int("num_nets", low=1, value=num_nets)
        members = [module]
        for _ in range(num_nets - 1):
            m = copy.deepcopy(module)
            for sub in m.modules():
                if hasattr(sub, "reset_parameters"):
                    sub.reset_parameters()
            members.append(m)
        self.members = nn.ModuleList(members)
        self._names = [n for n, _ in module.named_parameters()]

    def param_list(self) -> list[torch.Tensor]:
        return [p for m in self.members for p in m.parameters()]

    def functional(self, params: Sequence[torch.Tensor], obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        k = len(self._names)
        outs = []
        for i, m in enumerate(self.members):
            p = dict(zip(self._names, params[i * k : (i + 1) * k]))
            outs.append(torch.func.functional_call(m, p, (obs, action)))
        return torch.stack(outs)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return torch.stack([m(obs, action) for m in self.members])


def as_ensemble(qvalue_network: nn.Module, num_nets: int) -> EnsembleQNet | ListEnsemble:
    """Normalise a critic to an ensemble with ``param_list`` and ``functional``."""
    if isinstance(qvalue_network, TensorDictModule):
        qvalue_network = qvalue_network.module
    if isinstance(qvalue_network, (EnsembleQNet, ListEnsemble)):
        if qvalue_network.num_nets != num_nets:
            raise ValueError(
                f"num_qvalue_nets={num_nets} does not match the critic ensemble's "
                f"num_nets={qvalue_network.num_nets}"
            )
        return qvalue_network
    if not isinstance(qvalue_network, nn.Module):
        raise ValueError(
            f"qvalue_network must be an nn.Module taking (critic_input, action), got {type(qvalue_network).__name__}"
        )
    return ListEnsemble(qvalue_network, num_nets)
