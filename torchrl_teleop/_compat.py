"""The internals of torchrl (and of dm_control) that the library relies on, one named shim each.

torchrl does not promise to keep its private names; every use of one in this
library goes through this module, so that a torchrl release that moves or drops
one breaks here, in one place, with an error that says what is missing, or
falls back to an equivalent written out below. tests/test_compat.py checks each
shim against the behaviour the library needs.

- :func:`get_reset`: the per-env reset mask of a tensordict
  (``torchrl.envs.transforms.utils._get_reset``);
- :data:`FORWARD_NOT_IMPLEMENTED`: the message of a transform used without a
  parent env (``torchrl.envs.transforms._base.FORWARD_NOT_IMPLEMENTED``);
- :func:`normalize_hydra_key`, :func:`normalize_hydra_keys`: a Hydra list of
  strings as a nested key (``torchrl.trainers.algorithms.configs.common``'s
  ``_normalize_hydra_key(s)``);
- :func:`set_target_updater`: tells a torchrl ``LossModule`` whether the target
  parameters of one network have an updater (``LossModule._has_update_associated``);
- :data:`LOSS_CACHE_PREFIX`: the prefix of the attributes a ``LossModule`` drops on
  ``.to()`` / ``_apply`` (``LossModule._erase_cache``);
- :func:`dm_control_step_limit`: the number of steps after which a torchrl
  ``DMControlEnv`` truncates (dm_control's ``Environment._step_limit``).

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from torchrl_teleop._compat import get_reset, normalize_hydra_key
    >>> td = TensorDict({"_reset": torch.tensor([[True], [False]])}, [2])
    >>> get_reset("_reset", td).tolist()
    [True, False]
    >>> normalize_hydra_key(["agents", "action"]), normalize_hydra_key(["action"])
    (('agents', 'action'), 'action')
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

__all__ = [
    "FORWARD_NOT_IMPLEMENTED",
    "LOSS_CACHE_PREFIX",
    "dm_control_step_limit",
    "get_reset",
    "normalize_hydra_key",
    "normalize_hydra_keys",
    "set_target_updater",
]


# ------------------------------------------------------------------ transforms
def _get_reset_fallback(reset_key: NestedKey, tensordict: TensorDictBase) -> torch.Tensor:
    """torchrl 0.15's ``_get_reset``: the bool mask under ``reset_key``, all True where the
    key is missing, and reduced with ``any`` over the dimensions beyond its parent
    tensordict's batch dimensions."""
    reset = tensordict.get(reset_key, None)
    parent = tensordict.get(reset_key[:-1], None) if isinstance(reset_key, tuple) else tensordict
    if parent is None:
        parent = tensordict
    if reset is None:
        reset = torch.ones((), dtype=torch.bool, device=parent.device).expand(parent.batch_size)
    if reset.ndim > parent.ndim:
        reset = reset.flatten(parent.ndim, -1).any(-1)
    return reset


try:
    from torchrl.envs.transforms.utils import _get_reset as _torchrl_get_reset
except ImportError:  # moved or dropped by torchrl: the same computation, written out above
    _torchrl_get_reset = _get_reset_fallback


def get_reset(reset_key: NestedKey, tensordict: TensorDictBase) -> torch.Tensor:
    """The envs a reset touches: the bool mask under ``reset_key`` in the batch shape of the
    tensordict holding it (a ``(*B, 1)`` mask comes back ``(*B,)``), all True where the
    tensordict has no such key."""
    return _torchrl_get_reset(reset_key, tensordict)


try:
    from torchrl.envs.transforms._base import FORWARD_NOT_IMPLEMENTED
except ImportError:  # moved or dropped by torchrl: torchrl 0.15's message
    #: The message (``.format(class name)``) of a transform called without a parent env.
    FORWARD_NOT_IMPLEMENTED = "class {} cannot be executed without a parent environment."


# ------------------------------------------------------------------ configs
def _normalize_hydra_key_fallback(key: Any) -> NestedKey:
    from omegaconf import ListConfig

    if isinstance(key, (list, ListConfig)):
        key = tuple(key)
        if len(key) == 1:
            return key[0]
    return key


def _torchrl_normalize_hydra_key(key: Any) -> NestedKey:
    # Imported when first needed: torchrl's configs package registers hundreds of configs in
    # Hydra's ConfigStore on import (about 1.5 s), which every process that only uses the
    # transforms (the link's, an evaluation's) would otherwise pay.
    try:
        from torchrl.trainers.algorithms.configs.common import _normalize_hydra_key
    except ImportError:  # moved or dropped by torchrl: the same conversion, written out above
        _normalize_hydra_key = _normalize_hydra_key_fallback
    return _normalize_hydra_key(key)


def normalize_hydra_key(key: Any) -> NestedKey:
    """A key from a Hydra config as a nested key: a list (or ``ListConfig``) of several
    strings becomes a tuple, a one-element list its element, anything else is returned as is
    (``[agents, action]`` -> ``("agents", "action")``, ``[action]`` and ``action`` -> ``"action"``)."""
    return _torchrl_normalize_hydra_key(key)


def normalize_hydra_keys(keys: Sequence[Any] | None) -> list[NestedKey] | None:
    """:func:`normalize_hydra_key` on each element of ``keys`` (None stays None): each element
    is one key, so ``[[agents, observation]]`` is one nested key and ``[next, reward]`` two keys."""
    return keys if keys is None else [normalize_hydra_key(key) for key in keys]


# ------------------------------------------------------------------ losses
def set_target_updater(loss, network: str, has_updater: bool) -> None:
    """Tells torchrl's ``LossModule`` ``loss`` whether the target parameters of ``network``
    (``target_<network>_params``) have an updater. Without one, torchrl warns when the
    target is read (``loss.target_<network>_params``) and when the loss is called."""
    if not isinstance(has_updater, bool):
        raise ValueError(f"has_updater must be True or False, got {has_updater!r}")
    registry = getattr(loss, "_has_update_associated", None)
    if not isinstance(registry, dict):
        raise RuntimeError(
            f"{type(loss).__name__} has no '_has_update_associated' dict: this torchrl release keeps the "
            "target-updater registry of LossModule elsewhere; update torchrl_teleop._compat.set_target_updater"
        )
    registry[network] = has_updater


#: ``LossModule`` deletes the attributes whose names start with this prefix on
#: ``.to()`` and ``_apply`` (``LossModule._erase_cache``): a cache of tensors named so
#: is rebuilt on the module's new device.
LOSS_CACHE_PREFIX = "_cache"


# ------------------------------------------------------------------ envs
def dm_control_step_limit(env) -> float:
    """The number of steps after which the dm_control task of a torchrl ``DMControlEnv``
    truncates (its time limit over its control step; ``inf`` for a task without one)."""
    task_env = getattr(env, "_env", None)
    limit = getattr(task_env, "_step_limit", None)
    if limit is None:
        raise RuntimeError(
            f"cannot read the step limit of {type(env).__name__}: expected a torchrl DMControlEnv whose "
            "dm_control Environment (env._env) has _step_limit; this torchrl or dm_control release keeps it "
            "elsewhere: update torchrl_teleop._compat.dm_control_step_limit, or pass the limit explicitly"
        )
    return limit
