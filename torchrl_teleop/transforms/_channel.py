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

The state tensors are registered buffers of the channel (an ``nn.Module``
child of its transform, see :class:`~torchrl_teleop.transforms._state.LazyBuffers`):
``.to()`` moves them, ``state_dict()`` / ``load_state_dict()`` save and
restore them with ``pos`` and the batch shape, packets in flight included.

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

Packet loss hooks in at send time: ``loss_prob`` drops each packet
independently, then every :class:`~torchrl_teleop.transforms.LinkFault` in
``faults`` may drop more (:meth:`LinkFault.drop_mask`); a dropped packet never
arrives and is counted as lost.

Tensors handed out (held payloads, counters, ages) are fresh at every step;
the channel replaces its state tensors rather than writing into them, except
for the ring, which is never handed out.
"""

from __future__ import annotations

import torch

from ._jitter import JitterSampler, ReplayJitter, UniformJitter
from ._state import LazyBuffers

NEVER = torch.iinfo(torch.int64).max
_NONE = torch.iinfo(torch.int64).min

# Names of the counters, in the order of DelayChannel.counters().
COUNTER_NAMES = ("packets_received", "packets_late", "packets_lost")
# Samplers whose range is guaranteed by construction (no per-step check).
_TRUSTED_SAMPLERS = (UniformJitter, ReplayJitter)


class DelayChannel(LazyBuffers):
    """Per-env packet queues of one link (see the module docstring).

    The payload is a list of tensors (one packet carries one of each), named
    by position: :meth:`held` ``(i)`` is the held value of payload ``i``.
    """

    def __init__(
        self,
        delay: int,
        jitter: JitterSampler,
        loss_prob: float = 0.0,
        has_virtual: bool = False,
        faults: tuple = (),
    ):
        super().__init__()
        self.delay = delay
        self.jitter = jitter
        self.loss_prob = loss_prob
        self.faults = tuple(faults)
        self.length = delay + jitter.high + 1
        # The uplink pre-fills virtual packets; the downlink never has any,
        # which saves two ops per step in its counters.
        self.has_virtual = has_virtual
        self._check_jitter = not isinstance(jitter, _TRUSTED_SAMPLERS)
        self.refresh()

    @property
    def is_constant(self) -> bool:
        """Every packet arrives after exactly ``delay`` steps (no jitter, no loss)."""
        return self.jitter.is_constant and self.loss_prob == 0.0 and not self.faults

    # ------------------------------------------------------------------ state
    def refresh(self) -> None:
        meta = self.meta
        self.allocated = "pos" in meta
        if not self.allocated:
            self.batch_shape = None
            self.fast = self.is_constant
            self.slots = []
            self._names = []
            return
        self.batch_shape = torch.Size(meta["batch_shape"])
        self.bdim = len(self.batch_shape)
        self.fast = meta["fast"]
        b = self._buffers
        self.device = b["clock"].device
        # Slot views, made once: indexing a Python list is cheaper than a
        # tensor index at every step.
        self.slots = [list(b[f"ring{i}"].unbind(0)) for i in range(meta["n"])]
        # (ring, held) buffer names of each payload, made once.
        self._names = [(f"ring{i}", f"held{i}") for i in range(meta["n"])]

    def allocate(self, batch_shape, payload: list, device) -> None:
        B = torch.Size(batch_shape)
        L = self.length
        fast = self.is_constant
        self._buffers.clear()
        b = self._buffers
        for i, v in enumerate(payload):
            b[f"ring{i}"] = torch.zeros((L, *v.shape), dtype=v.dtype, device=device)
            b[f"held{i}"] = torch.zeros_like(v, device=device)
        col = (*B, 1)
        b["clock"] = torch.zeros(col, dtype=torch.int64, device=device)
        if not fast:
            b["send_time"] = torch.full((L, *col), _NONE, dtype=torch.int64, device=device)
            b["arrival"] = torch.full((L, *col), NEVER, dtype=torch.int64, device=device)
            b["held_time"] = torch.full(col, -1, dtype=torch.int64, device=device)
            z = torch.zeros(col, dtype=torch.int64, device=device)
            b["n_received"], b["n_late"], b["n_lost"] = z, z.clone(), z.clone()
        self.meta = {"pos": 0, "batch_shape": tuple(B), "fast": fast, "n": len(payload)}
        self.refresh()

    @property
    def pos(self) -> int:
        return self.meta["pos"]

    @property
    def clock(self) -> torch.Tensor:
        """``(*B, 1)`` int64: steps since each env's reset."""
        return self._buffers["clock"]

    @property
    def held_time(self) -> torch.Tensor:
        """``(*B, 1)`` int64: send step of the held packet (not in the fast mode)."""
        return self._buffers["held_time"]

    def held(self, i: int) -> torch.Tensor:
        """The held value of payload ``i`` (a tensor the channel never writes into)."""
        return self._buffers[self._names[i][1]]

    @staticmethod
    def _feat(mask: torch.Tensor, value: torch.Tensor) -> torch.Tensor:
        """A ``(*B, 1)`` mask viewed to broadcast against ``(*B, *feature)``."""
        extra = value.ndim - mask.ndim
        if extra > 0:
            return mask.view(*mask.shape, *([1] * extra))
        if extra < 0:
            return mask.view(mask.shape[: value.ndim])
        return mask

    def reset(self, mask: torch.Tensor | None, held: list | None = None, held_time: int = -1) -> None:
        """Empties the queues of the envs in ``mask`` (``(*B, 1)`` bool, all
        if None) and restarts their clock at 0. ``held`` is what they hold
        until the first packet arrives (zeros by default), "sent" at
        ``held_time``."""
        b = self._buffers
        n = self.meta["n"]
        new_held = [held[i] if held is not None else torch.zeros_like(b[f"held{i}"]) for i in range(n)]
        if mask is None:
            b["clock"] = torch.zeros_like(b["clock"])
            for i in range(n):
                b[f"held{i}"] = new_held[i].clone()
            if not self.fast:
                b["arrival"].fill_(NEVER)
                b["send_time"].fill_(_NONE)
                b["held_time"] = torch.full_like(b["held_time"], held_time)
                z = torch.zeros_like(b["n_received"])
                b["n_received"], b["n_late"], b["n_lost"] = z, z.clone(), z.clone()
            return
        keep = ~mask
        b["clock"] = b["clock"] * keep
        for i in range(n):
            v = b[f"held{i}"]
            b[f"held{i}"] = torch.where(self._feat(mask, v), new_held[i], v)
        if self.fast:
            # Stale slots of a reset env must not look like packets to the
            # slot read of ``deliver``: the clock gates it (see there).
            return
        b["arrival"].masked_fill_(mask, NEVER)
        b["send_time"].masked_fill_(mask, _NONE)
        b["held_time"] = b["held_time"].masked_fill(mask, held_time)
        b["n_received"] = b["n_received"] * keep
        b["n_late"] = b["n_late"] * keep
        b["n_lost"] = b["n_lost"] * keep

    def put_virtual(self, j: int, values: list, mask: torch.Tensor | None) -> None:
        """Writes the virtual packet issued at step ``j < 0`` (arriving at
        ``j + delay``) into the slot that step ``j`` would use, for the envs in
        ``mask`` (``(*B, 1)`` bool, all if None). Called right after
        :meth:`reset`, before the episode's first :meth:`send`."""
        slot = (self.pos + 1 + j) % self.length
        for i, value in enumerate(values):
            s = self.slots[i][slot]
            if mask is None:
                s.copy_(value)
            else:
                s.copy_(torch.where(self._feat(mask, value), value, s))
        if self.fast:
            return
        b = self._buffers
        if mask is None:
            b["send_time"][slot] = j
            b["arrival"][slot] = j + self.delay
        else:
            b["send_time"][slot] = torch.where(mask, j, b["send_time"][slot])
            b["arrival"][slot] = torch.where(mask, j + self.delay, b["arrival"][slot])

    def tick(self) -> None:
        """Advances every env's clock by one control step."""
        b = self._buffers
        b["clock"] = b["clock"] + 1

    # --------------------------------------------------------------- packets
    def drop_mask(self, send_time: torch.Tensor) -> torch.Tensor | None:
        """Which packets sent now are lost (``(*B, 1)`` bool), or None:
        ``loss_prob``, then each fault (a packet is lost if any drops it)."""
        lost = None
        if self.loss_prob > 0.0:
            lost = torch.rand(send_time.shape, device=send_time.device) < self.loss_prob
        for fault in self.faults:
            m = fault.drop_mask(send_time)
            if m is not None:
                lost = m if lost is None else lost | m
        return lost

    def _sample_jitter(self, now: torch.Tensor) -> torch.Tensor:
        extra = self.jitter.sample(now)
        if self._check_jitter:
            high = self.jitter.high
            if (
                not isinstance(extra, torch.Tensor)
                or extra.shape != now.shape
                or extra.dtype != torch.int64
                or bool(((extra < 0) | (extra > high)).any())
            ):
                got = extra if not isinstance(extra, torch.Tensor) else (
                    f"shape {tuple(extra.shape)}, dtype {extra.dtype}"
                    + (f", values in [{int(extra.min())}, {int(extra.max())}]" if extra.numel() and not extra.is_floating_point() else "")
                )
                raise ValueError(
                    f"{self.jitter!r}.sample must return an int64 tensor of shape {tuple(now.shape)} "
                    f"with values in [0, high={high}] (its declared range, which sizes the queue); got {got}."
                )
        return extra

    def send(self, payload: list, mask: torch.Tensor | None = None, advance: bool = True) -> None:
        """Sends one packet per env (only the envs in ``mask`` if given),
        stamped with the env's clock. ``advance=False`` writes into the
        current slot instead of the next (used at reset: the envs that write
        have an empty queue, the others must keep their slots)."""
        meta = self.meta
        if advance:
            meta["pos"] = (meta["pos"] + 1) % self.length
        p = meta["pos"]
        for slots, v in zip(self.slots, payload):
            slot = slots[p]
            if mask is None:
                slot.copy_(v)
            else:
                slot.copy_(torch.where(self._feat(mask, v), v, slot))
        if self.fast:
            return
        b = self._buffers
        now = b["clock"]
        arrival = now + self._sample_jitter(now).add_(self.delay)
        lost = self.drop_mask(now)
        if lost is not None:
            if mask is not None:
                lost = lost & mask
            arrival = arrival.masked_fill(lost, NEVER)
            b["n_lost"] = b["n_lost"] + lost
        if mask is None:
            b["send_time"][p] = now
            b["arrival"][p] = arrival
        else:
            b["send_time"][p] = torch.where(mask, now, b["send_time"][p])
            b["arrival"][p] = torch.where(mask, arrival, b["arrival"][p])

    def deliver(self) -> torch.Tensor:
        """Delivers what has arrived by each env's clock (newest wins);
        returns ``(*B, 1)`` bool: a packet was taken at this step."""
        b = self._buffers
        clock = b["clock"]
        if self.fast:
            # Slot pos - delay holds the packet sent at clock - delay, if the
            # env's episode is that old; before that, the held value stays.
            got = clock >= self.delay
            p = (self.meta["pos"] - self.delay) % self.length
            for (_, held), slots in zip(self._names, self.slots):
                slot = slots[p]
                if self.has_virtual:
                    # Virtual packets fill the slots of the first steps.
                    b[held] = slot.clone()
                else:
                    b[held] = torch.where(self._feat(got, slot), slot, b[held])
            return got
        arrival = b["arrival"]
        send_time = b["send_time"]
        arrived = arrival <= clock
        candidate = torch.where(arrived, send_time, _NONE)
        best, idx = candidate.max(0, keepdim=True)
        best = best[0]
        held_time = b["held_time"]
        got = best > held_time
        b["held_time"] = torch.maximum(best, held_time)
        for ring_name, held in self._names:
            ring = b[ring_name]
            index = idx.view(*idx.shape, *([1] * (ring.ndim - idx.ndim)))
            picked = torch.take_along_dim(ring, index, dim=0)[0]
            b[held] = torch.where(self._feat(got, picked), picked, b[held])
        if self.has_virtual:
            real = send_time >= 0
            n_arrived = (arrived & real).sum(0)
            got = got & (best >= 0)
        else:
            n_arrived = arrived.sum(0)
        b["n_received"] = b["n_received"] + got
        b["n_late"] = b["n_late"] + (n_arrived - got.long())
        arrival.masked_fill_(arrived, NEVER)
        return got

    # ----------------------------------------------------------------- views
    def age(self) -> torch.Tensor:
        """``(*B, 1)`` int64: clock minus send step of the held packet."""
        b = self._buffers
        if self.fast:
            # The held packet is s_{c-d} once c >= d, else nothing (age c+1).
            return (b["clock"] + 1).clamp_max_(self.delay)
        return b["clock"] - b["held_time"]

    def counters(self, delivered_clock: torch.Tensor | None = None):
        """``(received, late, lost)``, each ``(*B, 1)`` int64, fresh tensors.

        In the fast mode they follow from the clock at the last delivery
        (``delivered_clock``, default the current clock): the packets sent at
        ``0..c - delay`` have been received, none was late or lost.
        """
        b = self._buffers
        if self.fast:
            c = b["clock"] if delivered_clock is None else delivered_clock
            received = (c - (self.delay - 1)).clamp_min_(0)
            zeros = torch.zeros_like(received)
            return received, zeros, zeros.clone()
        # n_lost is only replaced when a packet is lost: copy it so that rows
        # never share a tensor.
        return b["n_received"], b["n_late"], b["n_lost"].clone()

    def in_flight(self, sent: torch.Tensor) -> torch.Tensor:
        """Real packets sent but neither received, late nor lost."""
        received, late, lost = self.counters()
        return sent - received - late - lost
