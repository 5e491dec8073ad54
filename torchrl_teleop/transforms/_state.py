"""Per-env state of a transform as registered buffers whose shapes are set late.

The delay transforms learn their batch shape, dtypes and payload layout at the
env's first reset, so their state tensors cannot be created in ``__init__``.
:class:`LazyBuffers` is an ``nn.Module`` whose buffers are (re)registered at
allocation: ``.to(device)`` moves them, ``state_dict()`` saves them with the
Python scalars the state needs (the ring positions, the batch shape) as the
module's extra state, and ``load_state_dict()`` adopts the saved shapes, so a
freshly built transform (never reset) can take the state of a running one.

Hot paths read and replace the tensors through ``self._buffers`` directly
(``nn.Module.__setattr__`` costs a microsecond per call); views into the
buffers (ring slots) are rebuilt by :meth:`LazyBuffers.refresh` whenever the
buffers are replaced by ``.to()`` or ``load_state_dict()``.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["LazyBuffers"]

_EXTRA = "_extra_state"


class LazyBuffers(nn.Module):
    """Buffers allocated at the first reset, plus Python scalars in ``meta``.

    Subclasses keep derived views in plain attributes and rebuild them in
    :meth:`refresh`; ``meta`` must hold picklable Python values only.

    Examples:
        >>> import torch
        >>> from torchrl_teleop.transforms._state import LazyBuffers
        >>> a = LazyBuffers()
        >>> a.set_buffer("ring", torch.arange(6).view(2, 3)); a.meta["pos"] = 1
        >>> b = LazyBuffers()  # not allocated: it adopts the saved shapes
        >>> b.load_state_dict(a.state_dict())
        <All keys matched successfully>
        >>> b.get_buffer("ring").tolist(), b.meta
        ([[0, 1, 2], [3, 4, 5]], {'pos': 1})
    """

    def __init__(self) -> None:
        super().__init__()
        self.meta: dict = {}

    def set_buffer(self, name: str, value: torch.Tensor | None) -> None:
        """Registers (or replaces, or with None removes) the buffer ``name``."""
        if value is None:
            self._buffers.pop(name, None)
        else:
            self._buffers[name] = value

    def clear(self) -> None:
        """Forgets every buffer and scalar (back to unallocated)."""
        self._buffers.clear()
        self.meta = {}
        self.refresh()

    def refresh(self) -> None:
        """Rebuilds views into the buffers; called after they are replaced."""

    def get_extra_state(self):
        return dict(self.meta)

    def set_extra_state(self, state) -> None:
        if not isinstance(state, dict):
            raise ValueError(f"{type(self).__name__}: expected a dict as extra state, got {type(state).__name__}")
        self.meta = dict(state)

    def _apply(self, fn, recurse=True):
        out = super()._apply(fn, recurse)
        self.refresh()
        return out

    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs):
        # The saved state replaces the current one whole, shapes included: a
        # state saved with 16 envs loads into a transform that was never reset.
        device = next(iter(self._buffers.values())).device if self._buffers else None
        new = {}
        for key, value in state_dict.items():
            if not key.startswith(prefix):
                continue
            name = key[len(prefix):]
            if name == _EXTRA or "." in name:
                continue
            if not isinstance(value, torch.Tensor):
                error_msgs.append(f"{key}: expected a tensor, got {type(value).__name__}")
                continue
            value = value.detach().clone()
            new[name] = value if device is None else value.to(device)
        extra = state_dict.get(prefix + _EXTRA, None)
        if extra is None:
            if strict:
                missing_keys.append(prefix + _EXTRA)
            return
        self._buffers.clear()
        self._buffers.update(new)
        self.set_extra_state(extra)
        self.refresh()
