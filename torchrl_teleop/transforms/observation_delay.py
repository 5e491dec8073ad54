"""The downlink: robot telemetry reaches the agent late, newest-wins."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase, unravel_key
from torchrl.data import Composite, Unbounded

from ._channel import DelayChannel
from ._common import (
    EnvStatefulTransform,
    bool_spec,
    check_order,
    counters_spec,
    feature_size,
    int_spec,
    write_counters,
)
from torchrl_teleop._checks import check_int, check_prob

from ._jitter import as_jitter
from ._link import as_faults


class ObservationDelay(EnvStatefulTransform):
    """Delays the observation by ``delay`` (+ jitter) control steps.

    The state ``s_k`` of step ``k`` is sent at ``k`` and arrives at
    ``k + delay + e_k``, where ``e_k`` is drawn by ``jitter``. At each step the
    agent receives the newest state that has arrived; a state older than one
    already received is discarded and counted as late; while nothing new
    arrives, the last received state is held (zeros before the first one).

    Written keys (``B`` is the env batch shape):

    - ``out_keys`` (default: the ``in_keys``, ``"observation"``): the held
      delayed observation ``o_t``.
    - ``"observation_age"`` ``(*B, 1)`` int64: ``z_t = t - send step of the
      held state``; before anything arrived it reads ``t + 1``.
    - ``"observation_received"`` ``(*B, 1)`` bool: a new state was received
      at this step.
    - ``"belief"`` ``(*B, n)``: the true current state ``s_t`` (privileged,
      for training), the ``in_keys`` flattened and concatenated.
    - ``("downlink", "packets_received" | "packets_late" | "packets_lost")``
      ``(*B, 1)`` int64: per-env counts since the env's last reset. A state
      that is neither received, late nor lost is still in flight; the states
      in flight at a reset are dropped with the episode.

    The link's state (the packets in flight, the clocks, the counters) is
    kept in registered buffers: ``state_dict()`` taken mid-episode and loaded
    into a freshly built transform continues the same episode.

    Only one ObservationDelay per env, before any :class:`AugmentState`
    (a misplaced or second one raises a ValueError when the env is built).

    Several ``in_keys`` (e.g. dm_control's ``"position"`` and ``"velocity"``)
    travel in one packet: they are delayed together and each is held under
    its out_key.

    Args:
        delay (int): the constant delay ``d_o >= 0`` in control steps.
        jitter (int or JitterSampler, optional): the random extra delay. An
            int ``xi`` means :class:`UniformJitter` ``(xi)`` (uniform on
            ``0..xi``); :class:`ReplayJitter` replays a recorded list. Defaults
            to ``0`` (no jitter).

    Keyword Args:
        loss_prob (float, optional): probability that a packet is lost (never
            arrives), drawn independently per packet at send time. Defaults
            to ``0.0``.
        fault (LinkFault or sequence of LinkFault, optional): further loss
            models of the link (:class:`PacketLoss`, :class:`CommInterruption`
            or a :class:`LinkFault` of your own); a packet is lost if
            ``loss_prob`` or any fault drops it. Kept in :attr:`faults`.
            Defaults to ``None``.
        in_keys (NestedKey or list, optional): the observation keys to delay.
            Defaults to ``["observation"]``.
        out_keys (NestedKey or list, optional): where the held observations
            go. Defaults to ``in_keys`` (the true values are replaced; they
            remain available under ``belief_key``).
        age_key, received_key, belief_key (NestedKey, optional): the names of
            the written keys, defaults as above.
        counters_key (NestedKey or None, optional): the sub-tensordict of the
            counters, ``"downlink"`` by default; ``None`` writes none (the
            counts remain readable with :meth:`packet_counts`).
        reset_key (NestedKey, optional): the env's reset key, if it has
            several.

    Examples:
        >>> import torch
        >>> from torchrl.envs import GymEnv, TransformedEnv, Compose
        >>> from torchrl_teleop.transforms import ObservationDelay, ActionDelay, AugmentState
        >>> env = TransformedEnv(
        ...     GymEnv("Pendulum-v1"),
        ...     Compose(ObservationDelay(2, jitter=1), ActionDelay(1), AugmentState()),
        ... )
        >>> env.transform[2].history  # d_o + xi_o + d_a
        4
        >>> _ = torch.manual_seed(0)
        >>> td = env.rollout(6)
        >>> td["observation_age"].squeeze(-1)[:2]  # nothing received yet: t + 1
        tensor([1, 2])
        >>> bool((td["observation_age"] <= 3).all())  # t + 1, then at most d_o + xi
        True
        >>> td["augmented"].shape  # 3 observed + 4 x 1 actions + age
        torch.Size([6, 8])
        >>> bool((td["next", "applied_action"][1:] == td["action"][:-1]).all())
        True
    """

    def __init__(
        self,
        delay: int,
        jitter=0,
        *,
        loss_prob: float = 0.0,
        fault=None,
        in_keys: Sequence | None = None,
        out_keys: Sequence | None = None,
        age_key="observation_age",
        received_key="observation_received",
        belief_key="belief",
        counters_key="downlink",
        reset_key=None,
    ):
        delay = check_int("delay", delay)
        jitter = as_jitter(jitter)
        loss_prob = check_prob("loss_prob", loss_prob)
        faults = as_faults(fault)
        if in_keys is None:
            in_keys = ["observation"]
        super().__init__(in_keys=in_keys, out_keys=out_keys, reset_key=reset_key)
        if out_keys is None:
            self.out_keys = list(self.in_keys)
        if len(self.out_keys) != len(self.in_keys):
            raise ValueError(
                f"out_keys must have one key per in_key, got in_keys={self.in_keys} "
                f"and out_keys={self.out_keys}."
            )
        self.delay = delay
        self.jitter = jitter
        self.loss_prob = loss_prob
        self._fault_arg = faults
        self.__dict__["_faults"] = faults
        self.age_key = unravel_key(age_key)
        self.received_key = unravel_key(received_key)
        self.belief_key = unravel_key(belief_key)
        self.counters_key = None if counters_key is None else unravel_key(counters_key)
        self._belief_owns_input = list(self.in_keys) == list(self.out_keys)
        self._belief_dtype = None
        self._make_state()

    _teleop_role = "downlink"

    def _make_state(self) -> None:
        self.channel = DelayChannel(self.delay, self.jitter, self.loss_prob, faults=self.faults)
        self.__dict__["_last_payload"] = None

    @property
    def faults(self) -> tuple:
        """The link's :class:`LinkFault` s (from ``fault``). It can be replaced
        until the first reset (the transforms :class:`PacketLoss` and
        :class:`CommInterruption` placed in the env's Compose add themselves
        here), not after: the queue's layout depends on it."""
        return self.__dict__["_faults"]

    @faults.setter
    def faults(self, value) -> None:
        value = as_faults(value)
        if self.channel.allocated and value != self.channel.faults:
            raise RuntimeError(
                "ObservationDelay.faults cannot change after the env's first reset; pass "
                "fault= when building the link (or build a new env)."
            )
        self.__dict__["_faults"] = value
        self.channel.faults = value

    def __setattr__(self, name, value):
        if name == "faults":
            # A fault may be an nn.Module (PacketLoss is also a transform):
            # nn.Module.__setattr__ would register it as a child instead.
            object.__setattr__(self, name, value)
        else:
            super().__setattr__(name, value)

    def clone(self):
        out = super().clone()
        # Faults that attached themselves from the Compose attach to the
        # clone again when their own clones are attached.
        out.faults = out._fault_arg
        return out

    def set_container(self, container) -> None:
        super().set_container(container)
        check_order(self)

    @property
    def max_age(self) -> int:
        """The largest age of a held observation without packet loss."""
        return self.delay + self.jitter.high

    # ------------------------------------------------------------- stepping
    def _belief(self, payload: dict, batch_dims: int) -> torch.Tensor:
        values = [payload[k] for k in self.in_keys]
        if len(values) == 1 and values[0].ndim == batch_dims + 1:
            # The true tensor leaves the td when the held one replaces it,
            # so it can be handed over as is; otherwise copy it.
            return values[0] if self._belief_owns_input else values[0].clone()
        flat = [v.reshape(*v.shape[:batch_dims], -1) for v in values]
        dtype = self._belief_dtype or flat[0].dtype
        return torch.cat([v.to(dtype) for v in flat], -1)

    def _write(self, td: TensorDictBase, received: torch.Tensor) -> None:
        ch = self.channel
        for i, out_key in enumerate(self.out_keys):
            # A copy: policies and later transforms may write into it.
            td.set(out_key, ch.held(i).clone())
        td.set(self.age_key, ch.age())
        td.set(self.received_key, received)
        if self.counters_key is not None:
            write_counters(td, self.counters_key, ch.counters())

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        batch_size = tensordict_reset.batch_size
        payload = {k: tensordict_reset.get(k) for k in self.in_keys}
        values = list(payload.values())
        ch = self.channel
        mask = self._reset_mask(tensordict, batch_size)
        if not ch.allocated or ch.batch_shape != batch_size:
            self._ensure_specs()
            ch.allocate(batch_size, values, tensordict_reset.device)
            mask = None
        if mask is not None:
            mask = mask.unsqueeze(-1)
        ch.reset(mask)
        # s_0 is sent at t = 0 into the current slot: the envs being reset
        # have an empty queue, the others keep theirs untouched.
        ch.send(values, mask=mask, advance=False)
        received = ch.deliver()
        tensordict_reset.set(self.belief_key, self._belief(payload, len(batch_size)))
        self._write(tensordict_reset, received)
        return tensordict_reset

    def _step(
        self, tensordict: TensorDictBase, next_tensordict: TensorDictBase
    ) -> TensorDictBase:
        ch = self.channel
        if not ch.allocated:
            raise self._not_ready()
        payload = {k: next_tensordict.get(k) for k in self.in_keys}
        # Kept for a native autoreset: then this is the new episode's s_0.
        self.__dict__["_last_payload"] = payload
        belief = self._belief(payload, ch.bdim)
        ch.tick()
        ch.send(list(payload.values()))
        received = ch.deliver()
        next_tensordict.set(self.belief_key, belief)
        self._write(next_tensordict, received)
        return next_tensordict

    def _native_reset_input(self, tensordict_reset: TensorDictBase) -> TensorDictBase:
        # The env reset itself inside its step: the raw observation of that
        # step (which the held one replaced) is the first of the new episode.
        payload = self.__dict__.get("_last_payload")
        if payload is None:
            raise self._not_ready()
        for k, v in payload.items():
            tensordict_reset.set(k, v)
        return tensordict_reset

    def packet_counts(self) -> dict[str, torch.Tensor]:
        """Per-env counts since the last reset, as ``{name: (*B,) int64}``.

        ``packets_in_flight`` completes the balance: received + late + lost +
        in flight = states sent (``t + 1`` at step ``t``).
        """
        ch = self.channel
        if not ch.allocated:
            raise self._not_ready()
        received, late, lost = ch.counters()
        in_flight = ch.in_flight(ch.clock + 1)
        return {
            "packets_received": received.squeeze(-1).clone(),
            "packets_late": late.squeeze(-1).clone(),
            "packets_lost": lost.squeeze(-1).clone(),
            "packets_in_flight": in_flight.squeeze(-1),
        }

    # ---------------------------------------------------------------- specs
    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        parent = self.parent
        batch_shape = parent.batch_size if parent is not None else observation_spec.shape
        device = observation_spec.device
        n = 0
        dtype = None
        for in_key, out_key in zip(self.in_keys, self.out_keys):
            try:
                spec = observation_spec[in_key]
            except KeyError:
                raise KeyError(
                    f"ObservationDelay in_key {in_key!r} is not an observation of the env "
                    f"(observation keys: {list(observation_spec.keys(True, True))}). Pass "
                    "in_keys=[...] naming the observations to delay, or concatenate them "
                    "first with torchrl's CatTensors."
                ) from None
            n += feature_size(spec.shape, len(batch_shape))
            dtype = spec.dtype if dtype is None else torch.promote_types(dtype, spec.dtype)
            # Zeros are held before anything arrives: they may be outside a
            # bounded spec, so the held value is advertised unbounded.
            observation_spec[out_key] = Unbounded(
                shape=spec.shape, dtype=spec.dtype, device=spec.device
            )
        self._belief_dtype = dtype
        observation_spec[self.belief_key] = Unbounded(
            shape=(*batch_shape, n), dtype=dtype, device=device
        )
        observation_spec[self.age_key] = int_spec(batch_shape, device)
        observation_spec[self.received_key] = bool_spec(batch_shape, device)
        if self.counters_key is not None:
            observation_spec[self.counters_key] = counters_spec(batch_shape, device)
        return observation_spec

    def __repr__(self) -> str:
        fault = f", fault={list(self.faults)}" if self.faults else ""
        return (
            f"{type(self).__name__}(delay={self.delay}, jitter={self.jitter!r}, "
            f"loss_prob={self.loss_prob}{fault}, in_keys={self.in_keys})"
        )
