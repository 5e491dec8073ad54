"""The key handling of the library's losses (:class:`~torchrl_teleop.objectives.BSACLoss`,
:class:`~torchrl_teleop.objectives.ADSACLoss`, :class:`~torchrl_teleop.objectives.VDPOLoss`):
:class:`KeyedLoss`, and :data:`NO_KEY`, the value that switches an optional key off.

The keys follow torchrl's ``LossModule.set_keys``: ``set_keys(name=key)`` sets a
key, ``set_keys(name=None)`` restores its default, and the keys of the
transition's outcome, read from the ``"next"`` sub-tensordict, are given
relative to it (``reward="reward"`` means ``("next", "reward")``, as in torchrl's
``SACLoss``). A loss's optional keys (the validity mask ``valid``, the applied
command ``applied_action``, the n-step ``discount``) are switched off with
:data:`NO_KEY`: ``set_keys(valid=NO_KEY)`` trains on every row,
``set_keys(applied_action=NO_KEY)`` makes ``action`` the command that acted,
``set_keys(discount=NO_KEY)`` (the default) bootstraps one step with ``gamma``.
(``set_keys(valid=None)`` and ``set_keys(applied_action=None)`` still switch
those two off, as in earlier releases, with a DeprecationWarning; None will
restore their defaults.)

Example:
    >>> import torch
    >>> from torchrl.data import Bounded
    >>> from torchrl_teleop.modules import make_actor, make_critic
    >>> from torchrl_teleop.objectives import NO_KEY, BSACLoss
    >>> spec = Bounded(-torch.ones(3), torch.ones(3), (3,))
    >>> loss = BSACLoss(make_actor("augmented", 8, spec), make_critic(5, 3))
    >>> ("next", "applied_valid") in loss.in_keys
    True
    >>> loss.set_keys(valid=NO_KEY, reward="cost")  # every row valid; ("next", "cost") is the reward
    >>> ("next", "applied_valid") in loss.in_keys, ("next", "cost") in loss.in_keys
    (False, True)
    >>> loss.set_keys(reward=None)  # None restores the default, as in torchrl
    >>> loss.set_keys(valid="applied_valid")  # the mask back on
    >>> loss.tensor_keys.valid, loss.tensor_keys.reward
    ('applied_valid', 'reward')
    >>> loss.tensor_keys.discount  # off by default (one-step targets)
    NO_KEY
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, fields

import torch
from tensordict import TensorDictBase
from tensordict.nn import ProbabilisticTensorDictSequential
from tensordict.utils import NestedKey

from torchrl.objectives.common import LossModule
from torchrl.objectives.utils import ValueEstimators

__all__ = ["NO_KEY", "KeyedLoss", "check_actor"]


class _NoKey:
    """The type of :data:`NO_KEY` (one instance; it survives copy, deepcopy and pickle)."""

    __slots__ = ()
    _instance = None

    def __new__(cls):
        if cls._instance is None:
            cls._instance = super().__new__(cls)
        return cls._instance

    def __repr__(self) -> str:
        return "NO_KEY"

    def __reduce__(self):
        return "NO_KEY"  # pickled by reference to this module's NO_KEY

    def __copy__(self):
        return self

    def __deepcopy__(self, memo):
        return self


#: The value of an optional key that the loss does not read: ``set_keys(valid=NO_KEY)``
#: switches the validity mask off (every row is trained on), ``set_keys(applied_action=NO_KEY)``
#: makes ``action`` the command that acted, ``set_keys(discount=NO_KEY)`` gives one-step targets.
#: ``loss.tensor_keys.<name> is NO_KEY`` tells whether a key is off.
NO_KEY = _NoKey()

#: What switching each optional key off means (for the messages).
_OFF_MEANS = {
    "valid": "the validity mask (every row is then trained on)",
    "applied_action": "the applied command (the env's action is then the command that acted)",
    "discount": "the per-row discount (every row then bootstraps one step with gamma)",
}
#: The keys for which ``set_keys(name=None)`` used to switch the key off (deprecated: use NO_KEY).
_NONE_SWITCHED_OFF = ("applied_action", "valid")


def check_actor(name: str, actor) -> NestedKey:
    """The one key ``actor`` (a ``ProbabilisticTensorDictSequential``) reads; ValueError otherwise."""
    if not isinstance(actor, ProbabilisticTensorDictSequential):
        raise ValueError(
            f"{name} must be a ProbabilisticTensorDictSequential (e.g. a torchrl ProbabilisticActor "
            f"from make_actor), got {type(actor).__name__}"
        )
    keys = list(actor.in_keys)
    if len(keys) != 1:
        raise ValueError(f"{name} must read exactly one key (the loss feeds it its input under it), got in_keys={keys}")
    return keys[0]


class KeyedLoss(LossModule):
    """A torchrl ``LossModule`` with the library's key handling (the base of BSACLoss, ADSACLoss, VDPOLoss).

    The keys every loss reads (the command that acted, reward, done, terminated,
    the validity mask, where the TD error goes) are :class:`KeyedLoss._AcceptedKeys`;
    a subclass adds its inputs in an ``_AcceptedKeys`` dataclass derived from it
    (with ``default_keys = _AcceptedKeys``) and sets:

    - ``NEXT_KEYS``: the names of the keys read from ``"next"``, given relative to
      it (``KeyedLoss.NEXT_KEYS`` plus the loss's own next-step inputs; a full path
      such as ``("next", "reward")`` raises a ValueError that says what to pass);
    - ``OPTIONAL_KEYS``: the names that :data:`NO_KEY` may switch off;
    - ``READ_KEYS``: the names whose full paths :attr:`in_keys` lists, in order
      (``"acting"``: the command that acted, ``applied_action`` or else ``action``;
      switched-off keys are left out);
    - ``KEYS_HELP``: where a KeyError for a missing entry points the reader.

    :meth:`set_keys` follows torchrl: a key sets it, ``None`` restores the default,
    and :data:`NO_KEY` switches an optional key off. ``set_keys(valid=None)`` and
    ``set_keys(applied_action=None)`` still switch those keys off, with a
    DeprecationWarning: pass ``NO_KEY`` for that; ``None`` will restore their
    defaults as for every other key.
    """

    @dataclass
    class _AcceptedKeys:
        """The tensordict keys every loss of the library reads (all settable with ``set_keys``);
        a loss's own ``_AcceptedKeys`` subclasses this one and adds its inputs.

        Keys marked *next* are read from the ``"next"`` sub-tensordict and given
        relative to it (a full path such as ``("next", "reward")`` raises a
        ValueError that says what to pass).

        Attributes:
            action: the env's action key, the policy's own a_t. Default
                ``"action"``; it is the command that acted only when
                ``applied_action`` is switched off (Mapping, delay-free SAC).
            applied_action: *next*, the command that acted, u_t (ActionDelay's).
                Default ``"applied_action"``; ``NO_KEY`` switches it off
                (``action`` acted).
            reward: *next*. Default ``"reward"``.
            done: *next*. Default ``"done"``; declared for torchrl tooling, not
                read: only ``terminated`` stops bootstrapping.
            terminated: *next*. Default ``"terminated"``.
            valid: *next*, bool mask of rows to train on. Default
                ``"applied_valid"``; ``NO_KEY``: every row is valid.
            priority: where ``forward`` writes the per-row TD error. Default
                ``"td_error"``.

        ``None`` restores a key's default, as in torchrl; :data:`NO_KEY` switches
        an optional key off (``set_keys(valid=None)`` and
        ``set_keys(applied_action=None)`` still do, with a DeprecationWarning).
        """

        action: NestedKey = "action"
        applied_action: NestedKey = "applied_action"
        reward: NestedKey = "reward"
        done: NestedKey = "done"
        terminated: NestedKey = "terminated"
        valid: NestedKey = "applied_valid"
        priority: NestedKey = "td_error"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    #: The shared keys read from ``"next"``; a loss adds its own next-step inputs.
    NEXT_KEYS: tuple[str, ...] = ("applied_action", "reward", "done", "terminated", "valid")
    OPTIONAL_KEYS: tuple[str, ...] = ("applied_action", "valid")
    READ_KEYS: tuple[str, ...] = ()
    KEYS_HELP: str = "see docs/keys.md and set_keys()"
    default_value_estimator = ValueEstimators.TD0
    SUPPORTED_VALUE_ESTIMATORS = (ValueEstimators.TD0,)

    def __init__(self) -> None:
        self._in_keys = None
        super().__init__()

    # ------------------------------------------------------------------ set_keys
    def _check_key(self, name: str, key) -> NestedKey:
        ok = isinstance(key, str) or (isinstance(key, tuple) and len(key) > 0 and all(isinstance(k, str) for k in key))
        if not ok:
            raise ValueError(f"key {name} must be a str or a non-empty tuple of str, got {key!r}")
        if isinstance(key, tuple) and len(key) == 1:
            key = key[0]
        if name in self.NEXT_KEYS and (key == "next" or (isinstance(key, tuple) and key[0] == "next")):
            rel = key[1:] if isinstance(key, tuple) else ()
            rel = rel[0] if len(rel) == 1 else rel
            raise ValueError(
                f"key {name}={key!r} is a full path, but {name} is read from the 'next' step and given "
                f"relative to it, as torchrl's SACLoss takes reward='reward' for ('next', 'reward'): "
                f"pass {name}={rel!r}."
            )
        return key

    def set_keys(self, **kwargs) -> None:
        """Set the tensordict keys (the names of ``_AcceptedKeys``), as torchrl's ``LossModule.set_keys``.

        ``name=key`` sets a key (keys of the ``"next"`` step relative to it),
        ``name=None`` restores its default, ``name=NO_KEY`` switches an optional
        key off (``valid``: every row is trained on; ``applied_action``: the env's
        ``action`` is the command that acted; ``discount``: one-step targets).

        ``valid=None`` and ``applied_action=None`` still switch those keys off, as
        in earlier releases, and warn (DeprecationWarning): pass ``NO_KEY``.
        """
        allowed = [f.name for f in fields(self._AcceptedKeys)]
        for name, value in kwargs.items():
            if name not in allowed:
                raise ValueError(f"{name} is not an accepted key; accepted keys are {allowed}")
            if value is None and name in _NONE_SWITCHED_OFF and name in self.OPTIONAL_KEYS:
                warnings.warn(
                    f"set_keys({name}=None) switches off {_OFF_MEANS[name]}; this is deprecated: pass "
                    f"{name}=NO_KEY (from torchrl_teleop.objectives import NO_KEY) to switch it off. None will "
                    f"restore the default {getattr(self.default_keys(), name)!r}, as for every other key and in "
                    "torchrl's LossModule.set_keys.",
                    DeprecationWarning,
                    stacklevel=2,
                )
                value = NO_KEY
            elif value is None:
                value = getattr(self.default_keys(), name)
            elif value is NO_KEY and name not in self.OPTIONAL_KEYS:
                raise ValueError(
                    f"{name}=NO_KEY: {type(self).__name__} always reads {name}; only "
                    f"{list(self.OPTIONAL_KEYS)} can be switched off (None restores the default "
                    f"{getattr(self.default_keys(), name)!r})"
                )
            if value is not NO_KEY:
                value = self._check_key(name, value)
            setattr(self.tensor_keys, name, value)
        self._forward_value_estimator_keys()

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        # These losses compute their TD(0) targets themselves: only in_keys and
        # the cached full paths change.
        self._in_keys = None
        full = {f.name: self._full_key(f.name) for f in fields(self._AcceptedKeys)}
        full["acting"] = full["applied_action"] or full["action"]
        self.__dict__["_full_keys"] = full

    # ------------------------------------------------------------------ full paths
    def _full_key(self, name: str) -> NestedKey | None:
        """The key ``name`` as a full path of the row (None if switched off)."""
        key = getattr(self.tensor_keys, name)
        if key is NO_KEY or key is None:
            return None
        if name not in self.NEXT_KEYS:
            return key
        return ("next", *key) if isinstance(key, tuple) else ("next", key)

    def _full(self, name: str) -> NestedKey | None:
        """:meth:`_full_key` (``"acting"``: the command that acted), from the cache set_keys refreshes."""
        full = self.__dict__.get("_full_keys")
        if full is None:
            self._forward_value_estimator_keys()
            full = self.__dict__["_full_keys"]
        return full[name]

    def _acting_key(self) -> NestedKey:
        return self._full("acting")

    @property
    def in_keys(self):
        """The full paths of the entries the loss reads (``READ_KEYS``, switched-off keys left out)."""
        if self._in_keys is None:
            keys = [self._full(n) for n in self.READ_KEYS]
            self._in_keys = list(dict.fromkeys(k for k in keys if k is not None))
        return self._in_keys

    @in_keys.setter
    def in_keys(self, values):
        self._in_keys = values

    # ------------------------------------------------------------------ reading
    def _get(self, td: TensorDictBase, name: str) -> torch.Tensor:
        """The entry ``name`` of ``td`` (``"acting"``: the command that acted); a KeyError names it."""
        key = self._full(name)
        value = td.get(key, None) if key is not None else None
        if value is None:
            shown = name
            if name == "acting":
                shown = "applied_action" if self._full("applied_action") is not None else "action"
            hint = f" (set_keys({shown}=NO_KEY) to read none)" if shown in self.OPTIONAL_KEYS else ""
            if shown == "discount":
                hint = " (n_step_rows writes it; set_keys(discount=NO_KEY) for one-step targets)"
            raise KeyError(
                f"{type(self).__name__} reads {shown}={key!r}, which the tensordict lacks{hint}; {self.KEYS_HELP}"
            )
        return value

    def _valid(self, td: TensorDictBase) -> torch.Tensor | None:
        """The (N,) validity mask, None where ``valid`` is switched off."""
        if self._full("valid") is None:
            return None
        return self._get(td, "valid").reshape(-1)

    def _discount(self, td: TensorDictBase) -> torch.Tensor | None:
        """The (N,) per-row discount, None where ``discount`` is switched off."""
        if self._full("discount") is None:
            return None
        return self._get(td, "discount").reshape(-1)
