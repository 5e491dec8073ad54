"""The uplink: the agent's commands reach the robot late, newest-wins."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase, unravel_key
from torchrl.data import Bounded, Composite, Unbounded

from ._channel import DelayChannel
from ._common import (
    EnvStatefulTransform,
    bool_spec,
    check_action,
    check_order,
    counters_spec,
    int_spec,
    write_counters,
)
from torchrl_teleop._checks import check_int, check_prob

from ._jitter import as_jitter
from ._link import as_faults
from ._state import LazyBuffers

_INITIAL = ("zeros", "random")


class ActionDelay(EnvStatefulTransform):
    """Delays the agent's commands by ``delay`` (+ jitter) control steps.

    The command ``a_t`` issued by the policy at step ``t`` (under the action
    key) is sent at ``t`` and arrives at the robot at ``t + delay + e_t``. At
    each step the robot applies the newest command that has arrived (by issue
    step); an older one arriving later is discarded and counted as late; while
    nothing new arrives the last command is held. The base env receives that
    applied command under its action key; the policy's own ``"action"`` stays
    in the collected row.

    Before the first command arrives the robot applies the initial commands
    ``c_j`` issued "before the episode" (``j < 0``): with a constant delay,
    ``u_t = c_{t - delay}`` for ``t < delay``, the pre-filled queue of Eq. 15.
    ``initial="zeros"`` makes them zero; ``initial="random"`` draws each one
    uniformly in the action spec's bounds at every reset (Algorithm 1, lines
    3-7). :class:`AugmentState` uses the same ``c_j`` as the actions before
    ``t = 0`` in its history.

    Written keys (``B`` is the env batch shape), in ``"next"``:

    - ``"applied_action"``: ``u_t``, the command the robot applied at step t.
    - ``"applied_lag"`` ``(*B, 1)`` int64: ``t - j``, where ``j`` is the step
      that issued ``u_t`` (negative ``j`` for the initial commands, so with a
      constant delay the lag is always ``delay``).
    - ``"applied_valid"`` ``(*B, 1)`` bool: ``u_t`` was chosen by the policy
      (False for the initial commands).
    - ``("uplink", "packets_received" | "packets_late" | "packets_lost")``
      ``(*B, 1)`` int64: per-env counts since the env's last reset (the
      initial commands are not counted).

    Being observations, these keys also appear at the root of the next row
    (and zeros/False after a reset).

    Bad commands fail loudly: an action whose shape is not the action spec's
    (``(*B, n_act)``) raises a ValueError instead of being broadcast, and so
    does a NaN or infinite action (a robot must never be sent an undefined
    command; torchrl or MuJoCo would otherwise turn it into zero torque or a
    NaN state without an error).

    The link's state (the commands in flight, the initial commands, the
    counters) is kept in registered buffers: ``state_dict()`` taken
    mid-episode and loaded into a freshly built transform continues the same
    episode. Only one ActionDelay per env, before any :class:`AugmentState`.

    What :class:`AugmentState` reads from the link is public:
    :meth:`reserve_initial`, :meth:`initial_commands`, :attr:`constant_lag`,
    :attr:`lossy` and the key names.

    Args:
        delay (int): the constant delay ``d_a >= 0`` in control steps.
        jitter (int or JitterSampler, optional): the random extra delay; an
            int ``xi`` means :class:`UniformJitter` ``(xi)``. Defaults to ``0``.
        initial (str, optional): ``"zeros"`` (default) or ``"random"``.

    Keyword Args:
        loss_prob (float, optional): probability that a command is lost.
            Defaults to ``0.0``.
        fault (LinkFault or sequence of LinkFault, optional): further loss
            models of the uplink (:class:`PacketLoss`, :class:`CommInterruption`,
            or your own :class:`LinkFault`); a lost command never arrives and
            the robot keeps applying the last one it received. Defaults to
            ``None``.
        action_key (NestedKey, optional): the action key; defaults to the
            env's only action key.
        applied_action_key, lag_key, valid_key (NestedKey, optional): names of
            the written keys, defaults as above.
        counters_key (NestedKey or None, optional): ``"uplink"`` by default;
            ``None`` writes no counters (see :meth:`packet_counts`).
        reset_key (NestedKey, optional): the env's reset key, if it has
            several.

    Examples:
        >>> from torchrl.envs import GymEnv, TransformedEnv
        >>> from torchrl_teleop.transforms import ActionDelay
        >>> env = TransformedEnv(GymEnv("Pendulum-v1"), ActionDelay(2))
        >>> td = env.rollout(5)
        >>> td["next", "applied_lag"].squeeze(-1)
        tensor([2, 2, 2, 2, 2])
        >>> td["next", "applied_valid"].squeeze(-1)
        tensor([False, False,  True,  True,  True])
        >>> bool((td["next", "applied_action"][2:] == td["action"][:-2]).all())
        True
    """

    def __init__(
        self,
        delay: int,
        jitter=0,
        initial: str = "zeros",
        *,
        loss_prob: float = 0.0,
        fault=None,
        action_key=None,
        applied_action_key="applied_action",
        lag_key="applied_lag",
        valid_key="applied_valid",
        counters_key="uplink",
        reset_key=None,
    ):
        delay = check_int("delay", delay)
        jitter = as_jitter(jitter)
        if not isinstance(initial, str) or initial not in _INITIAL:
            raise ValueError(f"initial must be one of {_INITIAL}, got {initial!r}.")
        loss_prob = check_prob("loss_prob", loss_prob)
        faults = as_faults(fault)
        super().__init__(reset_key=reset_key)
        self.delay = delay
        self.jitter = jitter
        self.initial = initial
        self.loss_prob = loss_prob
        self._faults = faults
        self._action_key = None if action_key is None else unravel_key(action_key)
        self.applied_action_key = unravel_key(applied_action_key)
        self.lag_key = unravel_key(lag_key)
        self.valid_key = unravel_key(valid_key)
        self.counters_key = None if counters_key is None else unravel_key(counters_key)
        # How many initial commands c_{-H}..c_{-1} to draw; AugmentState
        # raises it to its history length (reserve_initial) so that both see
        # the same c_j.
        self._reserved = 0
        self._make_state()

    _teleop_role = "uplink"

    def _make_state(self) -> None:
        self.channel = DelayChannel(self.delay, self.jitter, self.loss_prob, has_virtual=True, faults=self._faults)
        # The initial commands c_{-H}..c_{-1} of each env's episode.
        self.prefill = LazyBuffers()
        self._pending = None

    def clone(self):
        out = super().clone()
        # The AugmentState of the clone's env reserves what it needs.
        out._reserved = 0
        return out

    def set_container(self, container) -> None:
        super().set_container(container)
        check_order(self)

    def reserve_initial(self, n: int) -> None:
        """Draws at least ``n`` initial commands ``c_{-n}..c_{-1}`` at every
        reset from now on (:class:`AugmentState` reserves its history length,
        so that the actions before ``t = 0`` in its window are the commands
        the robot applies first)."""
        n = check_int("n", n)
        if self.prefill.meta.get("allocated") and n > self.num_initial:
            raise RuntimeError(
                f"ActionDelay.reserve_initial({n}) after the first reset, which drew "
                f"{self.num_initial}; build the env with its AugmentState in place."
            )
        self._reserved = max(self._reserved, n)

    def initial_commands(self, n: int | None = None) -> torch.Tensor:
        """The last ``n`` initial commands ``c_{-n}..c_{-1}`` of each env's
        current episode, ``(*B, n, *action_shape)`` (all ``num_initial`` if
        None); a fresh tensor. Raises before the first reset."""
        if not self.prefill.meta.get("allocated"):
            raise self._not_ready()
        commands = self.prefill.get_buffer("commands")
        H = commands.shape[len(self.channel.batch_shape)]
        if n is None:
            n = H
        n = check_int("n", n)
        if n > H:
            raise ValueError(
                f"ActionDelay.initial_commands({n}): only {H} are drawn at each reset; "
                f"call reserve_initial({n}) when building the env."
            )
        return commands.narrow(len(self.channel.batch_shape), H - n, n).clone()

    @property
    def faults(self) -> tuple:
        """The uplink's :class:`LinkFault` s (from ``fault``)."""
        return self._faults

    @property
    def constant_lag(self) -> int | None:
        """``delay`` when every command arrives after exactly ``delay`` steps
        (no jitter, no loss): then ``u_t = a_{t-delay}``; else ``None``."""
        return self.delay if self.channel.is_constant else None

    @property
    def lossy(self) -> bool:
        """Commands can be lost (``loss_prob > 0`` or a fault)."""
        return self.loss_prob > 0 or bool(self.faults)

    @property
    def action_key(self):
        if self._action_key is None:
            parent = self.parent
            if parent is None:
                return "action"
            keys = parent.action_keys
            if len(keys) != 1:
                raise ValueError(
                    f"ActionDelay: the env has several action keys {keys}; pass action_key=."
                )
            self._action_key = keys[0]
        return self._action_key

    @property
    def max_lag(self) -> int:
        """The largest ``applied_lag`` without packet loss."""
        return self.delay + self.jitter.high

    @property
    def num_initial(self) -> int:
        """Number H of initial commands c_{-H}..c_{-1} drawn at each reset."""
        return max(self.delay + 1, self._reserved)

    # ------------------------------------------------------------- stepping
    def _draw_initial(self, shape, like: torch.Tensor) -> torch.Tensor:
        """Initial commands (*B, H, n_act) for issue steps -H..-1."""
        H = self.num_initial
        B = shape
        out_shape = (*B, H, *like.shape[len(B) :])
        if self.initial == "zeros":
            return torch.zeros(out_shape, dtype=like.dtype, device=like.device)
        low, high = self._bounds
        u = torch.rand(out_shape, device=like.device, dtype=torch.float64)
        low = low.unsqueeze(len(B)).to(torch.float64)
        high = high.unsqueeze(len(B)).to(torch.float64)
        return (low + u * (high - low)).to(like.dtype)

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        batch_size = tensordict_reset.batch_size
        ch = self.channel
        if not ch.allocated:
            self._ensure_specs()
        spec = self.parent.full_action_spec[self.action_key]
        like = spec.zero()
        if like.shape[: len(batch_size)] != batch_size:
            # batch-unlocked env reset with a runtime batch
            like = spec.zero(batch_size)
        mask = self._reset_mask(tensordict, batch_size)
        prefill = self.prefill
        if not ch.allocated or ch.batch_shape != batch_size:
            ch.allocate(batch_size, [like], like.device)
            prefill.set_buffer(
                "commands",
                torch.zeros(
                    (*batch_size, self.num_initial, *like.shape[len(batch_size) :]),
                    dtype=like.dtype,
                    device=like.device,
                ),
            )
            prefill.meta["allocated"] = True
            mask = None
        initial = self._draw_initial(batch_size, like)
        if mask is None:
            prefill.set_buffer("commands", initial)
        else:
            m = mask.view(*mask.shape, 1, *([1] * (initial.ndim - mask.ndim - 1)))
            prefill.set_buffer("commands", torch.where(m, initial, prefill.get_buffer("commands")))
        H = self.num_initial
        d = self.delay
        bd = len(batch_size)
        mcol = None if mask is None else mask.unsqueeze(-1)
        # Before any real command the robot holds c_{-d-1}; the commands
        # c_{-d}..c_{-1} are in flight and arrive at j + d (0..d-1), in the
        # slots that the issue steps j would use.
        ch.reset(mcol, held=[initial.select(bd, H - d - 1)], held_time=-d - 1)
        for j in range(-d, 0):
            ch.put_virtual(j, [initial.select(bd, H + j)], mcol)
        self._pending = None
        col = (*batch_size, 1)
        # Nothing has been applied in the new episode yet.
        tensordict_reset.set(self.applied_action_key, torch.zeros_like(like))
        tensordict_reset.set(self.lag_key, torch.zeros(col, dtype=torch.int64, device=like.device))
        tensordict_reset.set(self.valid_key, torch.zeros(col, dtype=torch.bool, device=like.device))
        if self.counters_key is not None:
            z = torch.zeros(col, dtype=torch.int64, device=like.device)
            write_counters(tensordict_reset, self.counters_key, (z, z.clone(), z.clone()))
        return tensordict_reset

    @torch.no_grad()
    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        ch = self.channel
        if not ch.allocated:
            raise self._not_ready()
        key = self.action_key
        action = tensordict.get(key)
        check_action("ActionDelay", key, action, ch.slots[0][0].shape)
        ch.send([action])
        ch.deliver()
        applied = ch.held(0)
        if ch.fast:
            # u_t = a_{t-d} (or the initial c_{t-d}): the lag is always d.
            lag = torch.full_like(ch.clock, self.delay)
            valid = ch.clock >= self.delay
        else:
            lag = ch.age()
            valid = ch.held_time >= 0
        self._pending = (applied, lag, valid)
        # ``tensordict`` is the shallow copy made by ``inv``: the row the
        # collector stores keeps the policy's action.
        tensordict.set(key, applied)
        return tensordict

    def _step(
        self, tensordict: TensorDictBase, next_tensordict: TensorDictBase
    ) -> TensorDictBase:
        pending = self._pending
        if pending is None:
            raise self._not_ready()
        applied, lag, valid = pending
        self._pending = None
        ch = self.channel
        next_tensordict.set(self.applied_action_key, applied.clone())
        next_tensordict.set(self.lag_key, lag)
        next_tensordict.set(self.valid_key, valid)
        if self.counters_key is not None:
            write_counters(next_tensordict, self.counters_key, ch.counters())
        ch.tick()
        return next_tensordict

    def packet_counts(self) -> dict[str, torch.Tensor]:
        """Per-env counts since the last reset, as ``{name: (*B,) int64}``
        (``packets_in_flight``: commands sent but not yet received, late or
        lost; the initial commands are not counted)."""
        ch = self.channel
        if not ch.allocated:
            raise self._not_ready()
        # Between steps the clock has moved on to the next step t, whose
        # command is not sent yet: a_0..a_{t-1} are sent.
        received, late, lost = ch.counters(delivered_clock=ch.clock - 1)
        sent = ch.clock
        return {
            "packets_received": received.squeeze(-1).clone(),
            "packets_late": late.squeeze(-1).clone(),
            "packets_lost": lost.squeeze(-1).clone(),
            "packets_in_flight": (sent - received - late - lost).squeeze(-1),
        }

    # ---------------------------------------------------------------- specs
    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        parent = self.parent
        batch_shape = parent.batch_size
        device = observation_spec.device
        try:
            spec = parent.full_action_spec[self.action_key]
        except KeyError:
            raise KeyError(
                f"ActionDelay action_key {self.action_key!r} is not in the env's action "
                f"spec {list(parent.full_action_spec.keys(True, True))}."
            ) from None
        if self.initial == "random":
            if not isinstance(spec, Bounded):
                raise ValueError(
                    "ActionDelay initial='random' draws in the action spec's bounds, "
                    f"but the spec of {self.action_key!r} is {type(spec).__name__}; use "
                    "initial='zeros' or a Bounded action spec."
                )
            self._bounds = (spec.space.low.clone(), spec.space.high.clone())
        observation_spec[self.applied_action_key] = Unbounded(
            shape=spec.shape, dtype=spec.dtype, device=spec.device
        )
        observation_spec[self.lag_key] = int_spec(batch_shape, device)
        observation_spec[self.valid_key] = bool_spec(batch_shape, device)
        if self.counters_key is not None:
            observation_spec[self.counters_key] = counters_spec(batch_shape, device)
        return observation_spec

    def __repr__(self) -> str:
        fault = f", fault={list(self.faults)}" if self.faults else ""
        return (
            f"{type(self).__name__}(delay={self.delay}, jitter={self.jitter!r}, "
            f"initial={self.initial!r}, loss_prob={self.loss_prob}{fault})"
        )
