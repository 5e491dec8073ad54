"""A batched, timestamped packet queue: the common core of both delay links.

One :class:`DelayChannel` models one link (the uplink of commands or the
downlink of telemetry) for every env of a batch at once. Its state is a ring
of ``L = delay + jitter.high + 1`` slots per env holding, for each packet in
flight, its payload, its send step and its arrival step. ``L`` is enough: a
packet sent at step k arrives at the latest at ``k + L - 1``, so its slot is
free again when packet ``k + L`` is written.

All envs of the batch step together, so the slot written at each step is one
Python int shared by the batch (``pos``); only the clocks, the held packet and
the counters are per env. This keeps every per-step operation a handful of
batched tensor ops, with no Python loop over envs and no allocation other than
the tensors handed out.

Delivery is newest-wins: among the packets that have arrived by the env's
clock, the one with the latest send step is taken if it is newer than the one
held; every other arrived packet is discarded and counted as late. Packets
with a negative send step are the "virtual" packets that stand for what was
sent before the episode started (the uplink's initial commands): they are
delivered like the others but never counted.

Packet loss hooks in at send time (:meth:`DelayChannel.drop_mask`): a dropped
packet never arrives and is counted as lost.
"""

from __future__ import annotations

import torch

from ._jitter import JitterSampler

NEVER = torch.iinfo(torch.int64).max
_NONE = torch.iinfo(torch.int64).min

# Order of the counters in DelayChannel.counts.
COUNTER_NAMES = ("packets_received", "packets_late", "packets_lost")


class DelayChannel:
    """Per-env packet queues of one link (see the module docstring)."""

    def __init__(self, delay: int, jitter: JitterSampler, loss_prob: float = 0.0):
        self.delay = delay
        self.jitter = jitter
        self.loss_prob = loss_prob
        self.length = delay + jitter.high + 1
        # With a constant delay and no loss, the packet that arrives at clock
        # c is always the one sent at c - delay, which sits ``delay`` slots
        # behind the write position: delivery needs no search.
        self.fast = jitter.is_constant and loss_prob == 0.0
        self.allocated = False
        self.batch_shape = None

    # ------------------------------------------------------------------ state
    def allocate(self, batch_shape, payload: dict, device) -> None:
        B = torch.Size(batch_shape)
        L = self.length
        self.batch_shape = B
        self.bdim = len(B)
        self.ring = {
            k: torch.zeros((*B, L, *v.shape[self.bdim :]), dtype=v.dtype, device=device)
            for k, v in payload.items()
        }
        self.held = {k: torch.zeros_like(v) for k, v in payload.items()}
        self.send_time = torch.full((*B, L), _NONE, dtype=torch.int64, device=device)
        self.arrival = torch.full((*B, L), NEVER, dtype=torch.int64, device=device)
        self.clock = torch.zeros(B, dtype=torch.int64, device=device)
        self.held_time = torch.full(B, -1, dtype=torch.int64, device=device)
        self.counts = torch.zeros((*B, len(COUNTER_NAMES)), dtype=torch.int64, device=device)
        self.pos = 0
        self.device = device
        self.allocated = True

    def _feat(self, mask: torch.Tensor, value: torch.Tensor) -> torch.Tensor:
        """``mask`` (batch shape) viewed to broadcast against ``value``."""
        return mask.view(*mask.shape, *([1] * (value.ndim - mask.ndim)))

    def reset(self, mask: torch.Tensor | None, held: dict | None = None, held_time=-1) -> None:
        """Empties the queues of the envs in ``mask`` (all if None) and
        restarts their clock at 0. ``held`` (payload of the batch shape)
        is what they hold until the first packet arrives, sent at
        ``held_time`` (-1: just before the episode)."""
        if mask is None or bool(mask.all()):
            self.arrival.fill_(NEVER)
            self.send_time.fill_(_NONE)
            self.clock.zero_()
            self.held_time.fill_(held_time)
            self.counts.zero_()
            for k in self.held:
                self.held[k] = (
                    held[k].clone() if held is not None else torch.zeros_like(self.held[k])
                )
            return
        m2 = mask.unsqueeze(-1)
        self.arrival.masked_fill_(m2, NEVER)
        self.send_time.masked_fill_(m2, _NONE)
        self.clock.masked_fill_(mask, 0)
        self.held_time.masked_fill_(mask, held_time)
        self.counts.masked_fill_(m2, 0)
        for k, v in self.held.items():
            new = held[k] if held is not None else torch.zeros_like(v)
            self.held[k] = torch.where(self._feat(mask, v), new, v)

    def tick(self) -> None:
        """Advances every env's clock by one control step."""
        self.clock += 1

    # --------------------------------------------------------------- packets
    def drop_mask(self, send_time: torch.Tensor) -> torch.Tensor | None:
        """Which packets sent now are lost (batch-shaped bool), or None.

        Override (or extend) this to model loss bursts or interruptions; the
        default drops each packet independently with ``loss_prob``.
        """
        if self.loss_prob <= 0.0:
            return None
        return torch.rand(send_time.shape, device=send_time.device) < self.loss_prob

    def send(self, payload: dict, mask: torch.Tensor | None = None, advance: bool = True) -> None:
        """Sends one packet per env (only the envs in ``mask`` if given),
        stamped with the env's clock. ``advance=False`` writes into the
        current slot instead of the next (used at reset, where the envs that
        write have an empty queue and the others must keep their slots)."""
        if advance:
            self.pos = (self.pos + 1) % self.length
        p = self.pos
        d = self.bdim
        now = self.clock
        if self.fast:
            arrival = now + self.delay
        else:
            arrival = now + self.delay + self.jitter.sample(now)
            lost = self.drop_mask(now)
            if lost is not None:
                if mask is not None:
                    lost = lost & mask
                arrival = arrival.masked_fill(lost, NEVER)
                self.counts[..., 2] += lost
        if mask is None:
            for k, v in payload.items():
                self.ring[k].select(d, p).copy_(v)
            self.send_time[..., p] = now
            self.arrival[..., p] = arrival
        else:
            for k, v in payload.items():
                slot = self.ring[k].select(d, p)
                slot.copy_(torch.where(self._feat(mask, v), v, slot))
            self.send_time[..., p] = torch.where(mask, now, self.send_time[..., p])
            self.arrival[..., p] = torch.where(mask, arrival, self.arrival[..., p])

    def deliver(self) -> torch.Tensor:
        """Delivers what has arrived by each env's clock (newest wins) and
        returns a batch-shaped bool: a packet was taken at this step."""
        if self.fast:
            return self._deliver_constant()
        d = self.bdim
        arrived = self.arrival <= self.clock.unsqueeze(-1)
        candidate = self.send_time.masked_fill(~arrived, _NONE)
        best, idx = candidate.max(-1)
        got = best > self.held_time
        self.held_time = torch.where(got, best, self.held_time)
        for k, ring in self.ring.items():
            index = idx.view(*idx.shape, *([1] * (ring.ndim - d)))
            picked = torch.take_along_dim(ring, index, dim=d).squeeze(d)
            self.held[k] = torch.where(self._feat(got, picked), picked, self.held[k])
        real = self.send_time >= 0
        n_arrived = (arrived & real).sum(-1)
        got_real = got & (best >= 0)
        self.counts[..., 0] += got_real
        self.counts[..., 1] += n_arrived - got_real.long()
        self.arrival.masked_fill_(arrived, NEVER)
        return got_real

    def _deliver_constant(self) -> torch.Tensor:
        d = self.bdim
        p = (self.pos - self.delay) % self.length
        sent = self.send_time[..., p]
        # The packet in slot p was sent at clock - delay unless the env was
        # reset less than ``delay`` steps ago (then the slot is empty or holds
        # a packet sent before the reset, with a send time that is not
        # clock - delay).
        got = (sent == self.clock - self.delay) & (self.arrival[..., p] != NEVER)
        self.held_time = torch.where(got, sent, self.held_time)
        for k, ring in self.ring.items():
            slot = ring.select(d, p)
            self.held[k] = torch.where(self._feat(got, slot), slot, self.held[k])
        got_real = got & (sent >= 0)
        self.counts[..., 0] += got_real
        self.arrival[..., p] = torch.where(got, NEVER, self.arrival[..., p])
        return got_real

    # ----------------------------------------------------------------- views
    def age(self) -> torch.Tensor:
        """Clock minus send step of the held packet (batch shape, int64)."""
        return self.clock - self.held_time
