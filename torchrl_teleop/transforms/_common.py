"""Pieces shared by the delay transforms."""

from __future__ import annotations

import math

import torch
from tensordict import TensorDict, TensorDictBase, unravel_key
from torchrl.data import Bounded, Categorical, Composite
from torchrl.envs.transforms import Compose, Transform, TransformedEnv

from torchrl_teleop._compat import FORWARD_NOT_IMPLEMENTED, get_reset

from ._channel import COUNTER_NAMES

INT64_MAX = torch.iinfo(torch.int64).max


class EnvStatefulTransform(Transform):
    """A transform whose state lives in per-env buffers of the transform.

    The queues of a delay link are ``(*batch, L, n)`` rings; keeping them in
    the tensordict would copy them into every collected row and through every
    ``step_mdp``. They live in the transform instead, as registered buffers
    (:class:`~torchrl_teleop.transforms._state.LazyBuffers` children, as
    torchrl's ``CatFrames`` keeps its window): ``.to()`` moves them and
    ``state_dict()`` / ``load_state_dict()`` save and restore them mid-episode.
    This is safe because every env of a batch steps together, a partial reset
    names the envs it resets (the ``"_reset"`` mask), and a
    :class:`~torchrl.envs.ParallelEnv` worker owns its own copy of the
    transform. ``clone()`` gives a transform with fresh, unallocated state,
    sized at the first reset of the env it is attached to.

    Envs that reset themselves inside ``step`` (torchrl's native autoreset)
    are handled by :meth:`_reset_on_native_autoreset`: the envs flagged in
    ``"_reset"`` are reset from the first observation of their new episode,
    the others keep what their step wrote.

    Such a transform only makes sense inside an env: :meth:`forward` (replay
    buffers, modules) raises, and so does stepping before the first reset.
    """

    #: what the transform is in a delay stack ("downlink", "uplink",
    #: "augment"), for the order checks (see :func:`check_order`).
    _teleop_role: str | None = None

    invertible = False

    def __init__(self, *args, reset_key=None, **kwargs):
        super().__init__(*args, **kwargs)
        self.reset_key = reset_key

    @property
    def reset_key(self):
        reset_key = self.__dict__.get("_reset_key", None)
        if reset_key is not None:
            return reset_key
        parent = self.parent
        if parent is None:
            raise RuntimeError(FORWARD_NOT_IMPLEMENTED.format(type(self).__name__))
        reset_keys = parent.reset_keys
        if len(reset_keys) > 1:
            raise RuntimeError(
                f"{type(self).__name__}: the env has several reset keys "
                f"{reset_keys}; pass reset_key= to choose one."
            )
        self.__dict__["_reset_key"] = reset_keys[0]
        return reset_keys[0]

    @reset_key.setter
    def reset_key(self, value):
        if value is not None:
            value = unravel_key(value)
        self.__dict__["_reset_key"] = value

    def _reset_mask(self, tensordict: TensorDictBase, batch_size) -> torch.Tensor | None:
        """The envs to reset (batch-shaped bool), or None for all of them."""
        raw = tensordict.get(self.reset_key, None) if tensordict is not None else None
        if raw is None:
            return None
        reset = get_reset(self.reset_key, tensordict)
        if reset.shape != torch.Size(batch_size):
            if reset.numel() != math.prod(batch_size):
                raise ValueError(
                    f"{type(self).__name__}: the reset mask {self.reset_key!r} has shape {tuple(raw.shape)}; "
                    f"the env's batch size is {tuple(batch_size)}, so it takes one flag per env (shape "
                    f"{tuple(batch_size)} or {(*tuple(batch_size), 1)})"
                )
            reset = reset.reshape(batch_size)
        if bool(reset.all()):
            return None
        return reset

    def _ensure_specs(self) -> None:
        """Builds the env's specs once: the spec hooks of every transform of
        the chain record what the state needs (dtypes, shapes, bounds, and
        the history length that AugmentState asks of ActionDelay). A batched
        env may reset its workers before anyone asked for the specs."""
        container = self.container
        if container is not None:
            container.output_spec  # noqa: B018 (cached by torchrl)

    def _not_ready(self):
        return NotImplementedError(
            FORWARD_NOT_IMPLEMENTED.format(type(self).__name__)
            + " It keeps per-env state: use it in a TransformedEnv and reset the env"
            " before stepping it."
        )

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        raise self._not_ready()

    def _make_state(self) -> None:
        """Creates fresh (unallocated) per-env state."""
        raise NotImplementedError

    def clone(self):
        # A clone must not share the live buffers of the original (the parent
        # env that torchrl rebuilds for spec inspection holds clones); it is
        # sized afresh at the first reset of its own env.
        out = super().clone()
        out._make_state()
        return out

    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs):
        # A freshly built transform may not have computed its specs yet; the
        # state it loads is stepped with what they record (dtypes, layout).
        if self.__dict__.get("_container") is not None:
            self._ensure_specs()
        super()._load_from_state_dict(state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs)

    def _native_reset_input(self, tensordict_reset: TensorDictBase) -> TensorDictBase:
        """What :meth:`_reset` reads on a native autoreset (a shallow copy of
        the root); a transform that needs the raw observation puts it back."""
        return tensordict_reset

    def _reset_on_native_autoreset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        batch_size = tensordict_reset.batch_size
        mask = self._reset_mask(tensordict, batch_size)
        if mask is not None and not bool(mask.any()):
            return tensordict_reset
        fresh = self._reset(tensordict, self._native_reset_input(tensordict_reset.copy()))
        if mask is None:
            return tensordict_reset.update(fresh)
        # Only the envs that reset take the reset values; the others keep the
        # values of their step, as torchrl's partial resets do.
        for key in fresh.keys(True, True):
            new = fresh.get(key)
            old = tensordict_reset.get(key, None)
            if old is new:
                continue
            if old is None:
                tensordict_reset.set(key, new)
                continue
            m = mask.view(*mask.shape, *([1] * (new.ndim - mask.ndim)))
            tensordict_reset.set(key, torch.where(m, new, old))
        return tensordict_reset


_ORDER = {"downlink": "ObservationDelay", "uplink": "ActionDelay", "augment": "AugmentState"}


def check_order(transform: Transform) -> None:
    """Raises if ``transform`` is misplaced among the delay transforms of its env.

    The order is ObservationDelay and ActionDelay (either first), then
    AugmentState: AugmentState must read the delayed observation (after
    ObservationDelay's ``_step``) and take the policy's own action (its
    inverse runs before ActionDelay's swaps in the applied command). One link
    of each kind per env: two stacked ObservationDelays (or ActionDelays)
    would report the age (lag) of one of them only.
    """
    role = transform._teleop_role
    before = [t for t in preceding_transforms(transform) if getattr(t, "_teleop_role", None)]
    name = type(transform).__name__
    for t in before:
        other = t._teleop_role
        if other == role:
            raise ValueError(
                f"{name}: the env already has a {type(t).__name__} before it ({t!r}); stacking two "
                f"{_ORDER[role]}s is not supported (the ages and counters would describe one link only). "
                "Use one link with the summed delay and jitter."
            )
        if other == "augment" and role in ("downlink", "uplink"):
            raise ValueError(
                f"{name} comes after AugmentState in the env; the delay transforms must come first: "
                "Compose(ObservationDelay(d_o), ActionDelay(d_a), AugmentState()). After it, "
                + (
                    "AugmentState would build x_t from the true, undelayed observation."
                    if role == "downlink"
                    else "AugmentState would build its history from applied commands, not the policy's actions."
                )
            )


def all_finite(value: torch.Tensor) -> bool:
    """True iff every element of ``value`` is finite (no NaN, no +-inf).

    A NaN or an infinity makes the sum non-finite, so a finite sum settles
    it with one reduction (the common case); only a non-finite sum (which
    huge finite values may also give) is checked element-wise.
    """
    if math.isfinite(value.sum().item()):
        return True
    return bool(torch.isfinite(value).all())


def check_action(who: str, key, action: torch.Tensor, expected) -> None:
    """Refuses a policy action before a transform writes it into its state: a shape
    other than ``expected`` (it is never broadcast) or a NaN / infinite value."""
    if action.shape != tuple(expected):
        raise ValueError(
            f"{who}: the action {key!r} has shape {tuple(action.shape)}, but the env's action spec "
            f"is {tuple(expected)}; it is not broadcast."
        )
    if not all_finite(action):
        raise ValueError(
            f"{who}: the action {key!r} holds NaN or infinite values; it is refused before it "
            "enters the link's state (check the policy's output)."
        )


def counters_spec(batch_shape, device) -> Composite:
    spec = Composite(shape=batch_shape, device=device)
    for name in COUNTER_NAMES:
        spec[name] = Bounded(
            low=0,
            high=INT64_MAX,
            shape=(*batch_shape, 1),
            dtype=torch.int64,
            device=device,
        )
    return spec


def int_spec(batch_shape, device) -> Bounded:
    return Bounded(
        low=0, high=INT64_MAX, shape=(*batch_shape, 1), dtype=torch.int64, device=device
    )


def bool_spec(batch_shape, device) -> Categorical:
    return Categorical(2, dtype=torch.bool, shape=(*batch_shape, 1), device=device)


def write_counters(td: TensorDictBase, key, counters) -> None:
    """Writes the ``(received, late, lost)`` tensors of a channel under
    ``key``; they are fresh tensors (see DelayChannel.counters)."""
    # One sub-tensordict built at once costs half of three nested sets.
    sub = TensorDict._new_unsafe(
        dict(zip(COUNTER_NAMES, counters)), batch_size=td.batch_size, device=td.device
    )
    td.set(key, sub)


def feature_size(shape, batch_dims: int) -> int:
    return int(math.prod(shape[batch_dims:]))


def flatten_transforms(transforms) -> list:
    out = []
    for t in transforms:
        if isinstance(t, Compose):
            out.extend(flatten_transforms(t.transforms))
        else:
            out.append(t)
    return out


def preceding_transforms(transform: Transform) -> list:
    """The transforms that run before ``transform`` in its env, in order.

    Walks the live containers (not :attr:`Transform.parent`, which holds
    clones), through nested :class:`Compose` and wrapped
    :class:`TransformedEnv` layers.
    """
    out = []
    node = transform
    ref = node.__dict__.get("_container")
    while ref is not None:
        container = ref()
        if isinstance(container, Compose):
            before = []
            for t in container.transforms:
                if t is node:
                    break
                before.append(t)
            out = flatten_transforms(before) + out
            node = container
            ref = container.__dict__.get("_container")
        elif isinstance(container, TransformedEnv):
            base = container.base_env
            while isinstance(base, TransformedEnv):
                out = flatten_transforms([base.transform]) + out
                base = base.base_env
            break
        else:
            break
    return out
