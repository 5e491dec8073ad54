"""Loss models of a delay link, plugged into ObservationDelay / ActionDelay.

A :class:`LinkFault` decides, at send time, which packets of a link never
arrive. It is given to a link with the ``fault`` argument of
:class:`~torchrl_teleop.transforms.ObservationDelay` and
:class:`~torchrl_teleop.transforms.ActionDelay` (one fault or a sequence of
them: a packet is lost if any of them drops it), so the lost packets are
counted in the link's ``packets_lost`` and the receiving side holds the last
packet it got. :class:`~torchrl_teleop.transforms.PacketLoss` and
:class:`~torchrl_teleop.transforms.CommInterruption` are the paper's two.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

__all__ = ["LinkFault", "as_faults"]


class LinkFault:
    """Which packets sent on a link are lost.

    Subclasses implement :meth:`drop_mask`. A fault keeps no per-env state of
    its own: it receives each packet's send step (steps since the env's
    reset), so schedules restart with each env's episode and partial resets
    need nothing from it; random faults draw from torch's global generator.

    Examples:
        >>> import torch
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl_teleop.transforms import LinkFault, ObservationDelay
        >>> from torchrl.testing.mocking_classes import ContinuousActionVecMockEnv
        >>> class EveryThird(LinkFault):
        ...     def drop_mask(self, send_time):
        ...         return send_time % 3 == 0
        >>> env = TransformedEnv(ContinuousActionVecMockEnv(), ObservationDelay(0, fault=EveryThird()))
        >>> td = env.rollout(6)
        >>> td["next", "downlink", "packets_lost"].squeeze(-1).tolist()  # s_0, s_3, s_6 lost
        [1, 1, 2, 2, 2, 3]
    """

    def drop_mask(self, send_time: torch.Tensor) -> torch.Tensor | None:
        """Which of the packets sent now are lost.

        Args:
            send_time: ``(*B, 1)`` int64, the send step of each env's packet
                (steps since that env's reset).

        Returns:
            a ``(*B, 1)`` bool tensor (True: lost), or ``None`` for none.
        """
        raise NotImplementedError


def as_faults(fault) -> tuple:
    """The ``fault`` argument of a link as a tuple of :class:`LinkFault`."""
    if fault is None:
        return ()
    if isinstance(fault, LinkFault):
        return (fault,)
    if isinstance(fault, Sequence) and not isinstance(fault, (str, bytes)) and all(
        isinstance(f, LinkFault) for f in fault
    ):
        return tuple(fault)
    raise ValueError(
        "fault must be None, a LinkFault (e.g. PacketLoss(0.2), CommInterruption(5, period=20)) "
        f"or a sequence of LinkFaults, got {fault!r}."
    )
