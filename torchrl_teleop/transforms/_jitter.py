"""Samplers of the random part of a channel delay, and argument checks.

A channel delays a packet sent at step k by ``delay + e_k`` steps, where
``delay`` is constant and ``e_k >= 0`` is drawn by a :class:`JitterSampler`.
The queue of a channel is sized from the sampler's :attr:`~JitterSampler.high`
(the largest value it can return), so every sampler must declare it.
"""

from __future__ import annotations

import numbers
from collections.abc import Sequence

import torch

from torchrl_teleop._checks import check_int

__all__ = ["JitterSampler", "UniformJitter", "ReplayJitter", "as_jitter"]


class JitterSampler:
    """The random extra delay of a channel, in control steps.

    Subclasses set :attr:`high` (an int, the largest delay :meth:`sample` can
    return; it sizes the channel's queue) and implement :meth:`sample`.

    :meth:`sample` receives the send step of each packet (an int64 tensor of
    the env batch shape) and returns an int64 tensor of the same shape with
    values in ``[0, high]``. Receiving the send step lets a sampler replay a
    recorded trace, or model time-correlated delays, without keeping state.
    A channel checks what a sampler of its own returns (the built-in ones are
    exact by construction) and raises a ValueError on a value outside
    ``[0, high]``: the queue is sized from ``high``, so such a packet could
    never be delivered.
    """

    high: int = 0

    def sample(self, send_time: torch.Tensor) -> torch.Tensor:
        """The extra delay, in ``[0, high]``, of each packet sent at ``send_time`` (int64)."""
        raise NotImplementedError

    @property
    def is_constant(self) -> bool:
        """True when every packet gets zero extra delay."""
        return self.high == 0


class UniformJitter(JitterSampler):
    """Extra delay drawn uniformly from the integers ``0..xi`` (both included).

    This is the random delay ``d_random ~ Uniform{0..xi}`` of the BSAC paper.
    It draws from torch's global generator (seed it with ``torch.manual_seed``).

    Args:
        xi (int): the largest extra delay, ``>= 0``. ``0`` means no jitter.

    Examples:
        >>> import torch
        >>> from torchrl_teleop.transforms import UniformJitter
        >>> j = UniformJitter(2)
        >>> e = j.sample(torch.arange(1000))
        >>> int(e.min()), int(e.max()), j.high
        (0, 2, 2)
    """

    def __init__(self, xi: int):
        self.xi = check_int("jitter (xi)", xi)
        self.high = self.xi

    def sample(self, send_time: torch.Tensor) -> torch.Tensor:
        if self.xi == 0:
            return torch.zeros_like(send_time)
        return torch.randint(
            0, self.xi + 1, send_time.shape, device=send_time.device, dtype=torch.int64
        )

    def __repr__(self) -> str:
        return f"UniformJitter(xi={self.xi})"


class ReplayJitter(JitterSampler):
    """Replays a recorded sequence of extra delays.

    The packet sent at step ``k`` of an episode gets ``delays[k % len(delays)]``
    (the same for every env of a batch), so a trace recorded on a real link,
    or a hand-written case such as the paper's Fig. 3, replays exactly.

    Args:
        delays (sequence of int): extra delays ``>= 0``, at least one.

    Examples:
        >>> import torch
        >>> from torchrl_teleop.transforms import ReplayJitter
        >>> ReplayJitter([0, 1, 0, 1, 1]).sample(torch.arange(7)).tolist()
        [0, 1, 0, 1, 1, 0, 1]
    """

    def __init__(self, delays: Sequence[int]):
        if isinstance(delays, torch.Tensor):
            delays = delays.tolist()
        if isinstance(delays, (str, bytes)) or not isinstance(delays, Sequence):
            raise ValueError(
                f"ReplayJitter delays must be a sequence of integers >= 0, got {delays!r}."
            )
        if len(delays) == 0:
            raise ValueError("ReplayJitter delays must hold at least one delay, got [].")
        values = [check_int(f"ReplayJitter delays[{i}]", d) for i, d in enumerate(delays)]
        self.delays = values
        self.high = max(values)
        self._table = torch.tensor(values, dtype=torch.int64)

    def sample(self, send_time: torch.Tensor) -> torch.Tensor:
        table = self._table
        if table.device != send_time.device:
            table = self._table = table.to(send_time.device)
        return table[send_time.remainder(len(self.delays))]

    def __repr__(self) -> str:
        return f"ReplayJitter({self.delays})"


def as_jitter(jitter) -> JitterSampler:
    """Turns the ``jitter`` argument of a delay transform into a sampler.

    ``None`` or ``0`` means no jitter; an int ``xi`` means
    :class:`UniformJitter` ``(xi)``; a :class:`JitterSampler` is used as is.
    """
    if jitter is None:
        return UniformJitter(0)
    if isinstance(jitter, JitterSampler):
        high = jitter.high
        if isinstance(high, bool) or not isinstance(high, numbers.Integral) or high < 0:
            raise ValueError(
                f"jitter.high must be an integer >= 0 (the largest extra delay), "
                f"got {high!r} from {jitter!r}."
            )
        return jitter
    if isinstance(jitter, bool) or not isinstance(jitter, numbers.Integral):
        raise ValueError(
            "jitter must be None, an integer xi >= 0 (uniform extra delay 0..xi) "
            f"or a JitterSampler (UniformJitter, ReplayJitter), got {jitter!r}."
        )
    return UniformJitter(check_int("jitter (xi)", jitter))
