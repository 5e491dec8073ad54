"""A batched, timestamped packet queue: the common core of both delay links.

One :class:`DelayChannel` models one link (the uplink of commands or the
downlink of telemetry) for every env of a batch at once. Its state is a ring
of ``L = delay + jitter.high + 1`` slots, each holding for every env the
payload, the send step and the arrival step of one packet. ``L`` is enough: a
packet sent at step k arrives at the latest at ``k + L - 1``, so its slot is
free again when packet ``k + L`` is written.

All envs of a batch step together, so the slot written at each step is one
Python int shared by the batch (``pos``); only the clocks, the held packet and
the counters are per env. The ring is laid out ``(L, *batch, *feature)`` so
that a slot is a contiguous tensor. Every per-step operation is a handful of
batched tensor ops, with no Python loop over envs.

Delivery is newest-wins: among the packets that have arrived by the env's
clock, the one with the latest send step is taken if it is newer than the one
held; every other arrived packet is discarded and counted as late. Packets
with a negative send step are the "virtual" packets that stand for what was
sent before the episode started (the uplink's initial commands): they are
delivered like the others but never counted.

With a constant delay and no loss (``fast``), the packet that arrives at
clock c is always the one sent at ``c - delay``, which sits ``delay`` slots
behind the write position: delivery is a slot read, and the counters follow
from the clock. Otherwise the channel keeps explicit send and arrival steps.

Packet loss hooks in at send time (:meth:`DelayChannel.drop_mask`): a dropped
packet never arrives and is counted as lost.

Tensors handed out (held payloads, counters, ages) are fresh at every step;
the channel replaces its state tensors rather than writing into them, except
for the ring, which is never handed out.
"""

from __future__ import annotations

import torch

from ._jitter import JitterSampler

NEVER = torch.iinfo(torch.int64).max
_NONE = torch.iinfo(torch.int64).min

# Names of the counters, in the order of DelayChannel.counters().
COUNTER_NAMES = ("packets_received", "packets_late", "packets_lost")


class DelayChannel:
    """Per-env packet queues of one link (see the module docstring)."""

    def __init__(
        self,
        delay: int,
        jitter: JitterSampler,
        loss_prob: float = 0.0,
        has_virtual: bool = False,
    ):
        self.delay = delay
        self.jitter = jitter
        self.loss_prob = loss_prob
        self.length = delay + jitter.high + 1
        self.fast = jitter.is_constant and loss_prob == 0.0
        # The uplink pre-fills virtual packets; the downlink never has any,
        # which saves two ops per step in its counters.
        self.has_virtual = has_virtual
        self.allocated = False
        self.batch_shape = None

    # ------------------------------------------------------------------ state
    def allocate(self, batch_shape, payload: dict, device) -> None:
        B = torch.Size(batch_shape)
        L = self.length
        self.batch_shape = B
        self.bdim = len(B)
        self.device = device
        self.ring = {
            k: torch.zeros((L, *v.shape), dtype=v.dtype, device=device) for k, v in payload.items()
        }
        # Slot views, made once: indexing a Python list is cheaper than a
        # tensor index at every step.
        self.slots = {k: list(r.unbind(0)) for k, r in self.ring.items()}
        self.held = {k: torch.zeros_like(v) for k, v in payload.items()}
        col = (*B, 1)
        self.clock = torch.zeros(col, dtype=torch.int64, device=device)
        if not self.fast:
            self.send_time = torch.full((L, *col), _NONE, dtype=torch.int64, device=device)
            self.arrival = torch.full((L, *col), NEVER, dtype=torch.int64, device=device)
            self.held_time = torch.full(col, -1, dtype=torch.int64, device=device)
            z = torch.zeros(col, dtype=torch.int64, device=device)
            self.n_received, self.n_late, self.n_lost = z, z.clone(), z.clone()
        self.pos = 0
        self.allocated = True

    @staticmethod
    def _feat(mask: torch.Tensor, value: torch.Tensor) -> torch.Tensor:
        """A ``(*B, 1)`` mask viewed to broadcast against ``(*B, *feature)``."""
        extra = value.ndim - mask.ndim
        if extra > 0:
            return mask.view(*mask.shape, *([1] * extra))
        if extra < 0:
            return mask.view(mask.shape[: value.ndim])
        return mask

    def reset(self, mask: torch.Tensor | None, held: dict | None = None, held_time: int = -1) -> None:
        """Empties the queues of the envs in ``mask`` (``(*B, 1)`` bool, all
        if None) and restarts their clock at 0. ``held`` is what they hold
        until the first packet arrives (zeros by default), "sent" at
        ``held_time``."""
        new_held = {
            k: (held[k] if held is not None else torch.zeros_like(v)) for k, v in self.held.items()
        }
        if mask is None:
            self.clock = torch.zeros_like(self.clock)
            self.held = {k: v.clone() for k, v in new_held.items()}
            if not self.fast:
                self.arrival.fill_(NEVER)
                self.send_time.fill_(_NONE)
                self.held_time = torch.full_like(self.held_time, held_time)
                z = torch.zeros_like(self.n_received)
                self.n_received, self.n_late, self.n_lost = z, z.clone(), z.clone()
            return
        keep = ~mask
        self.clock = self.clock * keep
        self.held = {
            k: torch.where(self._feat(mask, v), new_held[k], v) for k, v in self.held.items()
        }
        if self.fast:
            # Stale slots of a reset env must not look like packets to the
            # slot read of ``deliver``: the clock gates it (see there).
            return
        self.arrival.masked_fill_(mask, NEVER)
        self.send_time.masked_fill_(mask, _NONE)
        self.held_time = self.held_time.masked_fill(mask, held_time)
        self.n_received = self.n_received * keep
        self.n_late = self.n_late * keep
        self.n_lost = self.n_lost * keep

    def tick(self) -> None:
        """Advances every env's clock by one control step."""
        self.clock = self.clock + 1

    # --------------------------------------------------------------- packets
    def drop_mask(self, send_time: torch.Tensor) -> torch.Tensor | None:
        """Which packets sent now are lost (``(*B, 1)`` bool), or None.

        Override (or extend) this to model loss bursts or interruptions; the
        default drops each packet independently with ``loss_prob``.
        """
        if self.loss_prob <= 0.0:
            return None
        return torch.rand(send_time.shape, device=send_time.device) < self.loss_prob

    def send(self, payload: dict, mask: torch.Tensor | None = None, advance: bool = True) -> None:
        """Sends one packet per env (only the envs in ``mask`` if given),
        stamped with the env's clock. ``advance=False`` writes into the
        current slot instead of the next (used at reset: the envs that write
        have an empty queue, the others must keep their slots)."""
        if advance:
            self.pos = (self.pos + 1) % self.length
        p = self.pos
        for k, v in payload.items():
            slot = self.slots[k][p]
            if mask is None:
                slot.copy_(v)
            else:
                slot.copy_(torch.where(self._feat(mask, v), v, slot))
        if self.fast:
            return
        now = self.clock
        arrival = now + self.jitter.sample(now).add_(self.delay)
        lost = self.drop_mask(now)
        if lost is not None:
            if mask is not None:
                lost = lost & mask
            arrival = arrival.masked_fill(lost, NEVER)
            self.n_lost = self.n_lost + lost
        if mask is None:
            self.send_time[p] = now
            self.arrival[p] = arrival
        else:
            self.send_time[p] = torch.where(mask, now, self.send_time[p])
            self.arrival[p] = torch.where(mask, arrival, self.arrival[p])

    def deliver(self) -> torch.Tensor:
        """Delivers what has arrived by each env's clock (newest wins);
        returns ``(*B, 1)`` bool: a packet was taken at this step."""
        if self.fast:
            # Slot pos - delay holds the packet sent at clock - delay, if the
            # env's episode is that old; before that, the held value stays.
            got = self.clock >= self.delay
            p = (self.pos - self.delay) % self.length
            for k, slots in self.slots.items():
                slot = slots[p]
                if self.has_virtual:
                    # Virtual packets fill the slots of the first steps.
                    self.held[k] = slot.clone()
                else:
                    self.held[k] = torch.where(self._feat(got, slot), slot, self.held[k])
            return got
        arrived = self.arrival <= self.clock
        candidate = torch.where(arrived, self.send_time, _NONE)
        best, idx = candidate.max(0, keepdim=True)
        best = best[0]
        got = best > self.held_time
        self.held_time = torch.maximum(best, self.held_time)
        for k, ring in self.ring.items():
            index = idx.view(*idx.shape, *([1] * (ring.ndim - idx.ndim)))
            picked = torch.take_along_dim(ring, index, dim=0)[0]
            self.held[k] = torch.where(self._feat(got, picked), picked, self.held[k])
        if self.has_virtual:
            real = self.send_time >= 0
            n_arrived = (arrived & real).sum(0)
            got = got & (best >= 0)
        else:
            n_arrived = arrived.sum(0)
        self.n_received = self.n_received + got
        self.n_late = self.n_late + (n_arrived - got.long())
        self.arrival.masked_fill_(arrived, NEVER)
        return got

    # ----------------------------------------------------------------- views
    def age(self) -> torch.Tensor:
        """``(*B, 1)`` int64: clock minus send step of the held packet."""
        if self.fast:
            # The held packet is s_{c-d} once c >= d, else nothing (age c+1).
            return (self.clock + 1).clamp_max_(self.delay)
        return self.clock - self.held_time

    def counters(self, delivered_clock: torch.Tensor | None = None):
        """``(received, late, lost)``, each ``(*B, 1)`` int64, fresh tensors.

        In the fast mode they follow from the clock at the last delivery
        (``delivered_clock``, default the current clock): the packets sent at
        ``0..c - delay`` have been received, none was late or lost.
        """
        if self.fast:
            c = self.clock if delivered_clock is None else delivered_clock
            received = (c - (self.delay - 1)).clamp_min_(0)
            zeros = torch.zeros_like(received)
            return received, zeros, zeros.clone()
        # n_lost is only replaced when a packet is lost: copy it so that rows
        # never share a tensor.
        return self.n_received, self.n_late, self.n_lost.clone()

    def in_flight(self, sent: torch.Tensor) -> torch.Tensor:
        """Real packets sent but neither received, late nor lost."""
        received, late, lost = self.counters()
        return sent - received - late - lost
