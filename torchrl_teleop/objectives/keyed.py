"""What the losses with an actor of their own share (:class:`~torchrl_teleop.objectives.ADSACLoss`,
:class:`~torchrl_teleop.objectives.VDPOLoss`): :class:`KeyedLoss`, BSACLoss's key
convention (``set_keys``, keys of ``"next"`` relative to it) and its named
parameter groups, and the tanh-Gaussian sampling of a ``make_actor`` policy.
"""

from __future__ import annotations

from dataclasses import fields

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import ProbabilisticTensorDictSequential
from tensordict.utils import NestedKey
from torch import nn

from torchrl.objectives.common import LossModule
from torchrl.objectives.utils import ValueEstimators

from torchrl_teleop._checks import check_positive
from torchrl_teleop.objectives.bsac import BSACLoss, sample_generic, sample_tanh_gaussian, tanh_gaussian_parts  # noqa: F401 (re-exported)

__all__ = ["KeyedLoss", "check_actor", "sample_generic", "sample_tanh_gaussian", "tanh_gaussian_parts"]

# ------------------------------------------------------------------ helpers
def check_actor(name: str, actor) -> NestedKey:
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
    """Key handling shared by ADSACLoss and VDPOLoss (BSACLoss's convention).

    Subclasses set ``NEXT_KEYS`` (read from ``"next"``, given relative to it),
    ``OPTIONAL_KEYS`` (``None`` switches them off) and ``READ_KEYS`` (the
    names whose full paths ``in_keys`` lists, in order).
    """

    NEXT_KEYS: tuple[str, ...] = ()
    OPTIONAL_KEYS: tuple[str, ...] = ("applied_action", "valid")
    READ_KEYS: tuple[str, ...] = ()
    default_value_estimator = ValueEstimators.TD0
    SUPPORTED_VALUE_ESTIMATORS = (ValueEstimators.TD0,)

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
                f"relative to it (as torchrl's SACLoss takes reward='reward'): pass {name}={rel!r}."
            )
        return key

    def set_keys(self, **kwargs) -> None:
        """Set the tensordict keys (see ``_AcceptedKeys``); keys of the ``"next"`` step relative to it.

        ``valid=None`` disables the row mask and ``applied_action=None`` makes
        ``action`` the command that acted; ``None`` for any other key restores
        its default.
        """
        allowed = [f.name for f in fields(self._AcceptedKeys)]
        for name, value in kwargs.items():
            if name not in allowed:
                raise ValueError(f"{name} is not an accepted key; accepted keys are {allowed}")
            if value is None and name not in self.OPTIONAL_KEYS:
                value = getattr(self.default_keys(), name)
            if value is not None:
                value = self._check_key(name, value)
            setattr(self.tensor_keys, name, value)
        self._in_keys = None

    def _full_key(self, name: str) -> NestedKey | None:
        key = getattr(self.tensor_keys, name)
        if key is None or name not in self.NEXT_KEYS:
            return key
        return ("next", *key) if isinstance(key, tuple) else ("next", key)

    def _acting_key(self) -> NestedKey:
        return self._full_key("applied_action") or self._full_key("action")

    @property
    def in_keys(self):
        if self._in_keys is None:
            keys = [self._acting_key() if n == "acting" else self._full_key(n) for n in self.READ_KEYS]
            keys.append(self._full_key("done"))
            if self.tensor_keys.valid is not None:
                keys.append(self._full_key("valid"))
            self._in_keys = list(dict.fromkeys(k for k in keys if k is not None))
        return self._in_keys

    @in_keys.setter
    def in_keys(self, values):
        self._in_keys = values

    def _get(self, td: TensorDictBase, name: str) -> torch.Tensor:
        key = self._acting_key() if name == "acting" else self._full_key(name)
        value = td.get(key, None)
        if value is None:
            shown = name
            if name == "acting":
                shown = "applied_action" if self.tensor_keys.applied_action is not None else "action"
            raise KeyError(
                f"{type(self).__name__} reads {shown}={key!r}, which the tensordict lacks; "
                "see docs/keys.md, docs/algorithms.md and set_keys()"
            )
        return value

    def _valid(self, td: TensorDictBase) -> torch.Tensor | None:
        if self.tensor_keys.valid is None:
            return None
        return self._get(td, "valid").reshape(-1)

    def _named_groups(self) -> list[tuple[str, list[nn.Parameter], str]]:
        """(group name, parameters, which lr) for :meth:`param_groups`; per subclass."""
        raise NotImplementedError

    def param_groups(
        self,
        lr: float = 3e-4,
        *,
        actor_lr: float | None = None,
        critic_lr: float | None = None,
        alpha_lr: float | None = None,
    ) -> list[dict]:
        """Named parameter groups for one ``torch.optim.Adam(loss.param_groups(...))``.

        Every parameter of the loss is in exactly one group; group names follow
        :class:`~torchrl_teleop.objectives.BSACUpdater` ("actor", "critic",
        "alpha") plus this loss's second actor. ``actor_lr`` applies to both
        actors, ``critic_lr`` to the critics, ``alpha_lr`` to the temperatures
        (no "alpha" group with ``fixed_alpha``); each defaults to ``lr``.
        """
        rates = {"lr": check_positive("lr", lr)}
        for name, value in (("actor_lr", actor_lr), ("critic_lr", critic_lr), ("alpha_lr", alpha_lr)):
            rates[name] = rates["lr"] if value is None else check_positive(name, value)
        return [{"name": name, "params": params, "lr": rates[which]} for name, params, which in self._named_groups() if params]

    @staticmethod
    def _weights(valid: torch.Tensor | None, dtype) -> torch.Tensor | None:
        if valid is None:
            return None
        w = valid.to(dtype)
        return w / w.sum().clamp_min(1.0)

    @staticmethod
    def _mean_valid(v: torch.Tensor, weights: torch.Tensor | None) -> torch.Tensor:
        return v.mean() if weights is None else torch.dot(v, weights)

    # The critic and its target live in the inner BSACLoss; they are exposed
    # here under the names torchrl's SoftUpdate looks for.
    def _setup_inner_sac(self, name: str, inner: BSACLoss) -> None:
        inner.declare_target_updater()  # the outer loss owns the update
        setattr(self, name, inner)
        self.__dict__["_sac_name"] = name
        self.target_qvalue_network_params = inner.target_qvalue_network_params
        self._has_update_associated["qvalue_network"] = False

    @property
    def _sac(self) -> BSACLoss:
        return self._modules[self.__dict__["_sac_name"]]

    @property
    def qvalue_network(self) -> nn.Module:
        return self._sac.qvalue_network

    @property
    def qvalue_network_params(self) -> TensorDict:
        """The online critic parameters (the source of the target's soft update)."""
        return self._sac.qvalue_network_params

    @property
    def gamma(self) -> float:
        return self._sac.gamma

    def make_value_estimator(self, value_type: ValueEstimators | None = None, **hyperparams):
        """Only TD(0) (``make_value_estimator(ValueEstimators.TD0, gamma=...)`` sets the discount)."""
        if self.__dict__.get("_sac_name") not in self._modules:  # not set up yet
            return self
        self._sac.make_value_estimator(value_type, **hyperparams)
        self.value_type = ValueEstimators.TD0
        return self


# ------------------------------------------------------------------ the loss
