"""The link model of the relay: what happens to each packet, in control steps.

One :class:`LinkConfig` describes both directions of a teleoperation link with
the parameters of the delay transforms: the downlink (telemetry) delay ``d_o``
and uplink (command) delay ``d_a`` in control steps, a uniform jitter ``0..xi``
steps, packet loss, periodic blackouts, reordering, duplication, and trace
replay (one-way delays in ms, converted to steps). :meth:`LinkConfig.delay_config`
gives the :class:`~torchrl_teleop.env_factory.DelayConfig` of the same link and
:func:`in_process_transforms` the ObservationDelay / ActionDelay pair that
simulate it in one process.

Where a packet lands (the definition shared with the transforms). Control step
``t`` of an episode starts at the tick ``tau_t = t0 + t * T`` with
``T = T_m * time_scale`` (``T_m = 0.04`` s). The robot, at ``tau_t``, sends the
telemetry ``s_t`` (stamped step ``t``), takes the newest command that has
arrived by ``tau_t`` and applies it for the step ``s_t -> s_{t+1}``; the agent,
at ``tau_t``, takes the newest telemetry that has arrived by ``tau_t``, decides
``a_t`` and sends it (stamped ``t``). A packet that the model delays by ``n``
steps (``n >= 1``) is released by the relay at::

    release = send_time + (n - 1/2) * T

i.e. in the middle of the step interval before the tick ``tau_{k+n}`` of a
packet sent at ``tau_k``: it is consumed at the tick ``k + n`` and not at
``k + n - 1``, as long as the sender sends, and the receiver wakes, less than
``T / 2`` after its tick. This is exactly the transforms' "arrives at
``k + n``": ObservationDelay delivers ``s_k`` at step ``k + d_o + e_k`` and
ActionDelay applies ``a_j`` from step ``j + d_a + e_j``. Releasing at
``send_time + n * T`` instead would race the receiver's tick ``tau_{k+n}``
(both happen at the same instant, plus scheduling noise), and about half of
the packets would land one step late. A trace delay ``delta`` ms is read as
``n = max(1, ceil(delta / T_m))`` steps: the first tick at or after
``send + delta``. ``n = 0`` (d_o = 0 or d_a = 0) cannot be met on a wall clock
(it would need the packet before it is sent) and is refused.

Random draws (jitter, loss, reordering, duplication) come from a seeded
``random.Random`` per direction, or, with :func:`paired_draws`, from the very
draws that the in-process evaluation makes for the same seed and episodes
(torch's global generator, in the order the transforms draw), so that the live
run and the in-process run see the same delays and losses packet by packet.

Example:
    >>> from torchrl_teleop.link.model import LinkConfig
    >>> link = LinkConfig.named("r-6", loss=0.2)
    >>> link.downlink.delay, link.downlink.jitter, link.downlink.loss, link.uplink.delay
    (3, 3, 0.2, 3)
    >>> link.delay_config().describe()
    'random delay 6 (d_o=3, d_a=3, xi_o=3, xi_a=0)'
    >>> c6 = LinkConfig.named("c-6")
    >>> c6.release_offset(3)  # seconds after the send time: (3 - 1/2) * 0.04
    0.1
    >>> [c6.steps("down", episode=0, step=k) for k in range(3)]
    [3, 3, 3]
"""

from __future__ import annotations

import csv
import math
import random
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from torchrl_teleop.scenarios import parse_scenario

__all__ = ["T_M", "Direction", "LinkConfig", "in_process_transforms", "load_trace", "paired_draws",
           "watchdog_action_delay"]

#: The control step of FreeFloating (s).
T_M = 0.04


def load_trace(path) -> list[float]:
    """One-way delays in ms from a CSV file: one value per row, in the column
    ``delay_ms`` if the file has a header with it, else the first column."""
    rows = list(csv.reader(Path(path).read_text().splitlines()))
    rows = [r for r in rows if r and not r[0].lstrip().startswith("#")]
    col = 0
    if rows and not _is_number(rows[0][0]):
        header = [h.strip() for h in rows[0]]
        col = header.index("delay_ms") if "delay_ms" in header else 0
        rows = rows[1:]
    out = [float(r[col]) for r in rows]
    if not out or not all(math.isfinite(v) and v >= 0 for v in out):
        raise ValueError(f"{path}: a trace needs at least one finite delay >= 0 ms")
    return out


def _is_number(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


@dataclass
class Direction:
    """The model of one direction of the link, in control steps.

    Args:
        delay: the constant delay (``d_o`` or ``d_a``), ``>= 1`` step.
        jitter: extra delay uniform on ``0..jitter`` steps (the transforms' ``xi``).
        loss: probability that a packet is lost.
        blackout: ``(duration, period)``: the packets of steps ``k`` with
            ``k % period < duration`` are lost (CommInterruption's rule).
        reorder: probability that a packet is held back ``reorder_steps`` more.
        reorder_steps: see ``reorder``.
        duplicate: probability that a packet is delivered twice (the receiver
            drops the copy as a replayed sequence number).
        trace_ms: one-way delays in ms replacing ``delay + jitter``: the packet
            of step ``k`` of episode ``e`` gets ``trace_ms[(e * trace_stride + k)
            % len(trace_ms)]``, read as ``max(1, ceil(ms / T_m))`` steps.
        trace_stride: see ``trace_ms`` (0: every episode replays the trace from its start).
    """

    delay: int = 1
    jitter: int = 0
    loss: float = 0.0
    blackout: tuple | None = None
    reorder: float = 0.0
    reorder_steps: int = 1
    duplicate: float = 0.0
    trace_ms: tuple | None = None
    trace_stride: int = 0

    def __post_init__(self):
        for name in ("delay", "jitter", "reorder_steps", "trace_stride"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"{name}={v!r} must be an integer >= 0 (control steps)")
        if self.trace_ms is None and self.delay < 1:
            raise ValueError(
                f"delay={self.delay}: a live link needs at least 1 step per direction (a packet delayed by 0 steps "
                "would have to arrive at the tick it is sent)")
        for name in ("loss", "reorder", "duplicate"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= v <= 1.0:
                raise ValueError(f"{name}={v!r} must be a probability in [0, 1]")
        if self.blackout is not None:
            duration, period = (int(x) for x in self.blackout)
            if not (period >= 1 and 0 <= duration <= period):
                raise ValueError(f"blackout={self.blackout!r} must be (duration, period) with 0 <= duration <= period")
            self.blackout = (duration, period)
        if self.trace_ms is not None:
            self.trace_ms = tuple(float(v) for v in self.trace_ms)
            if not self.trace_ms or not all(math.isfinite(v) and v >= 0 for v in self.trace_ms):
                raise ValueError("trace_ms must hold at least one finite delay >= 0 ms")

    def trace_steps(self, T_m: float = T_M) -> list[int]:
        """The trace read in steps, ``max(1, ceil(ms / T_m))`` (a tiny tolerance
        keeps an exact multiple of ``T_m`` from rounding up)."""
        return [max(1, math.ceil(ms / (1000.0 * T_m) - 1e-9)) for ms in self.trace_ms]

    def step_range(self, T_m: float = T_M) -> tuple[int, int]:
        """The smallest and largest delay in steps without reordering."""
        if self.trace_ms is not None:
            s = self.trace_steps(T_m)
            return min(s), max(s)
        return self.delay, self.delay + self.jitter

    def blacked_out(self, step: int) -> bool:
        return self.blackout is not None and step % self.blackout[1] < self.blackout[0]


@dataclass
class LinkConfig:
    """Both directions of a link and the clock (see the module docstring).

    ``paired`` (optional) maps ``(direction, episode)`` to ``{step: extra}``,
    the jitter of that packet in steps, or ``None`` for a lost one; it replaces
    the random draws of jitter and loss (see :func:`paired_draws`).

    ``watchdog`` is the robot's command watchdog, in control steps past due:
    when the newest command the robot holds was issued more than
    :attr:`command_limit` ``= (the uplink's largest delay) + watchdog`` steps
    ago (no fresh command came when one was due, and ``watchdog`` more steps
    passed), the robot applies zero torque instead, until a fresh command
    arrives. Zero torque because it needs no state and no model (a damping hold
    would need the joint velocities and a gain per robot), adds no energy to
    the arm and leaves the base's momentum alone, and is the robot's initial
    command, so the in-process twin (:func:`in_process_transforms`) applies
    exactly the same. ``None`` turns the watchdog off.
    """

    downlink: Direction = field(default_factory=lambda: Direction(3))
    uplink: Direction = field(default_factory=lambda: Direction(3))
    T_m: float = T_M
    time_scale: float = 1.0
    seed: int = 0
    name: str = ""
    paired: dict | None = None
    watchdog: int | None = 3

    def __post_init__(self):
        if self.watchdog is not None and (isinstance(self.watchdog, bool) or not isinstance(self.watchdog, int)
                                          or not 0 <= self.watchdog <= 10_000):
            raise ValueError(f"watchdog={self.watchdog!r} must be None (off) or an integer in [0, 10000] "
                             "(control steps past due)")
        if not (isinstance(self.time_scale, (int, float)) and math.isfinite(self.time_scale) and self.time_scale > 0):
            raise ValueError(f"time_scale={self.time_scale!r} must be a positive number")
        self._rng = {"down": random.Random(f"{self.seed}-down"), "up": random.Random(f"{self.seed}-up")}
        self._trace = {d: (self.direction(d).trace_steps(self.T_m) if self.direction(d).trace_ms is not None else None)
                       for d in ("down", "up")}

    @classmethod
    def named(cls, name: str, *, loss: float = 0.0, uplink_loss: float = 0.0, blackout=None, trace_ms=None,
              trace_stride: int = 0, **kwargs) -> LinkConfig:
        """The scenario ``"c-d"`` (constant round trip ``d``, ``d_o = d // 2``) or
        ``"r-d"`` (``d_o = d // 2`` plus a downlink jitter of ``d // 2`` steps), as
        the delay model names them, with optional downlink ``loss`` and
        ``blackout``, uplink loss, and a downlink ``trace_ms`` that replaces
        the downlink's delay."""
        kind, d = parse_scenario(name, arg="link")
        d_o, d_a = d // 2, d - d // 2
        xi = d // 2 if kind == "r" else 0
        down = Direction(d_o, jitter=xi, loss=loss, blackout=blackout, trace_ms=trace_ms, trace_stride=trace_stride)
        up = Direction(d_a, loss=uplink_loss)
        return cls(down, up, name=name, **kwargs)

    def direction(self, which: str) -> Direction:
        if which not in ("down", "up"):
            raise ValueError(f"direction={which!r}: 'down' (telemetry) or 'up' (commands)")
        return self.downlink if which == "down" else self.uplink

    @property
    def period(self) -> float:
        """Wall-clock seconds per control step, ``T_m * time_scale``."""
        return self.T_m * self.time_scale

    @property
    def command_limit(self) -> int | None:
        """The oldest command the robot applies, in steps since it was issued
        (the uplink's largest delay plus :attr:`watchdog`); None: no watchdog."""
        if self.watchdog is None:
            return None
        up = self.uplink
        return up.step_range(self.T_m)[1] + (up.reorder_steps if up.reorder > 0 else 0) + self.watchdog

    def release_offset(self, n: int) -> float:
        """Seconds from a packet's send time to its release for a delay of ``n`` steps."""
        return (n - 0.5) * self.period

    def steps(self, which: str, episode: int, step: int) -> int | None:
        """The model delay in steps of the packet of ``step`` of ``episode`` on
        direction ``which``, or ``None`` if it is lost. Random parts are drawn
        at each call (call it once per packet)."""
        d = self.direction(which)
        if d.blacked_out(step):
            return None
        rng = self._rng[which]
        if self.paired is not None and (which, episode) in self.paired:
            extra = self.paired[(which, episode)].get(step, 0)
            if extra is None:
                return None
        else:
            if d.loss > 0 and rng.random() < d.loss:
                return None
            extra = rng.randint(0, d.jitter) if d.jitter else 0
        trace = self._trace[which]
        if trace is not None:
            n = trace[(episode * d.trace_stride + step) % len(trace)] + extra
        else:
            n = d.delay + extra
        if d.reorder > 0 and rng.random() < d.reorder:
            n += d.reorder_steps
        return n

    def duplicated(self, which: str) -> bool:
        d = self.direction(which)
        return d.duplicate > 0 and self._rng[which].random() < d.duplicate

    def delay_config(self, history: int | None = None):
        """The :class:`~torchrl_teleop.env_factory.DelayConfig` of this link (for a
        trace: ``d_o`` its smallest delay, ``xi_o`` the rest)."""
        from torchrl_teleop.env_factory import DelayConfig

        lo_o, hi_o = self.downlink.step_range(self.T_m)
        lo_a, hi_a = self.uplink.step_range(self.T_m)
        return DelayConfig(delay=lo_o + lo_a, obs_delay=lo_o, obs_jitter=hi_o - lo_o, action_jitter=hi_a - lo_a,
                           history=history)

    def to_dict(self) -> dict:
        """A JSON-able description (without the paired draws)."""
        out = {"name": self.name, "T_m": self.T_m, "time_scale": self.time_scale, "seed": self.seed,
               "paired": self.paired is not None, "watchdog": self.watchdog, "command_limit": self.command_limit}
        for which in ("down", "up"):
            d = asdict(self.direction(which))
            if d["trace_ms"] is not None:
                d["trace_len"] = len(d["trace_ms"])
                d["trace_ms"] = "(trace)"
            out[which] = d
        return out

    def without_paired(self) -> LinkConfig:
        return replace(self, paired=None)


def paired_draws(link: LinkConfig, episodes: int, seed: int, max_steps: int = 250) -> dict:
    """The delays and losses that the in-process evaluation of ``episodes``
    robots with ``seed`` realises on ``link`` (``evaluation.evaluate``: one
    batch, ``torch.manual_seed(seed)`` before the first reset), as the
    ``paired`` table of :class:`LinkConfig`.

    It repeats the transforms' draws from torch's global generator in their
    order: at the reset, the downlink's packet of step 0; then at every step
    ``k``, the uplink's packet of ``a_k`` (ActionDelay, in the inverse) and the
    downlink's packet of ``s_{k+1}`` (ObservationDelay); each packet draws its
    jitter (``randint(0, xi + 1)``), then its loss (``rand() < p``), for all
    robots at once. Blackouts are deterministic and traces draw nothing.
    """
    import torch

    n = episodes
    out: dict = {}

    def draw(which, step):
        d = link.direction(which)
        if d.jitter == 0 and d.loss == 0:
            return
        extra = torch.randint(0, d.jitter + 1, (n, 1), dtype=torch.int64) if d.jitter else None
        lost = (torch.rand((n, 1)) < d.loss) if d.loss > 0 else None
        for e in range(n):
            table = out.setdefault((which, e), {})
            if lost is not None and bool(lost[e, 0]):
                table[step] = None
            else:
                table[step] = int(extra[e, 0]) if extra is not None else 0

    state = torch.random.get_rng_state()
    try:
        torch.manual_seed(seed)
        draw("down", 0)
        for k in range(max_steps):
            draw("up", k)
            draw("down", k + 1)
    finally:
        torch.random.set_rng_state(state)
    return out


class TraceJitter:
    """A JitterSampler for the in-process twin of a trace: robot ``i`` of the
    batch gives its packet of step ``k`` the trace's delay of episode ``i``
    (``trace[(i * stride + k) % len]``) minus the smallest one."""

    def __new__(cls, steps, stride, smallest):
        from torchrl_teleop.transforms import JitterSampler

        class _TraceJitter(JitterSampler):
            def __init__(self):
                import torch

                self.table = torch.tensor([s - smallest for s in steps], dtype=torch.int64)
                self.stride = stride
                self.high = int(self.table.max())

            def sample(self, send_time):
                import torch

                rows = torch.arange(send_time.shape[0], dtype=torch.int64).view(-1, *([1] * (send_time.ndim - 1)))
                return self.table[(rows * self.stride + send_time).remainder(len(self.table))]

            def __repr__(self):
                return f"TraceJitter(len={len(self.table)}, stride={self.stride}, high={self.high})"

        return _TraceJitter()


def watchdog_action_delay(limit: int, *args, **kwargs):
    """An ActionDelay whose robot applies zero torque while the command it
    holds is older than ``limit`` steps (``applied_lag > limit``): the live
    robot's watchdog (:attr:`LinkConfig.command_limit`) in process. It writes
    ``"watchdog"`` ``(*B, 1)`` bool in ``"next"``: the step ran on the watchdog.

    Example (a delay of 2 steps and every command lost: the initial command
    c_{-1} is held, and from the step it is older than 4 steps the watchdog
    applies zero torque)::

        >>> from torchrl.envs import GymEnv, TransformedEnv
        >>> from torchrl_teleop.link.model import watchdog_action_delay
        >>> from torchrl_teleop.transforms import CommInterruption
        >>> ad = watchdog_action_delay(4, 2, fault=CommInterruption(100, period=100))
        >>> td = TransformedEnv(GymEnv("Pendulum-v1"), ad).rollout(8)
        >>> td["next", "applied_lag"].squeeze(-1).tolist()
        [2, 2, 3, 4, 5, 6, 7, 8]
        >>> td["next", "watchdog"].squeeze(-1).tolist()
        [False, False, False, False, True, True, True, True]
    """
    import torch
    from torchrl.data import Categorical

    from torchrl_teleop.transforms import ActionDelay

    if isinstance(limit, bool) or not isinstance(limit, int) or limit < 0:
        raise ValueError(f"limit={limit!r} must be an integer >= 0 (control steps)")

    class WatchdogActionDelay(ActionDelay):
        def _inv_call(self, tensordict):
            tensordict = super()._inv_call(tensordict)
            applied, lag, valid = self._pending
            fired = lag > limit
            applied = torch.where(fired, torch.zeros_like(applied), applied)
            self._pending = (applied, lag, valid)
            self._fired = fired
            if self.fired_log is not None:
                self.fired_log.append(fired.reshape(-1).clone())
            tensordict.set(self.action_key, applied)
            return tensordict

        def _step(self, tensordict, next_tensordict):
            next_tensordict.set("watchdog", self._fired)
            return super()._step(tensordict, next_tensordict)

        def _reset(self, tensordict, tensordict_reset):
            out = super()._reset(tensordict, tensordict_reset)
            out.set("watchdog", torch.zeros(out.get(self.lag_key).shape, dtype=torch.bool))
            return out

        def transform_observation_spec(self, observation_spec):
            observation_spec = super().transform_observation_spec(observation_spec)
            observation_spec["watchdog"] = Categorical(2, (*self.parent.batch_size, 1), dtype=torch.bool,
                                                       device=observation_spec.device)
            return observation_spec

        def __repr__(self):
            return super().__repr__()[:-1] + f", watchdog_limit={limit})"

    ad = WatchdogActionDelay(*args, **kwargs)
    ad.limit = limit
    ad.fired_log = None  # a list: every step's watchdog flags are appended, (B,) each
    return ad


def in_process_transforms(link: LinkConfig) -> tuple:
    """``(ObservationDelay, ActionDelay)`` simulating ``link`` in one process
    (jitter and loss drawn by the transforms from torch's generator; a trace
    replayed per robot of the batch as the relay replays it per episode).
    Reordering has no in-process twin and is refused; duplicates need none
    (the receiver drops them). With a watchdog (:attr:`LinkConfig.watchdog`)
    the ActionDelay applies zero torque as the live robot does
    (:func:`watchdog_action_delay`)."""
    from torchrl_teleop.transforms import ActionDelay, CommInterruption, ObservationDelay

    ts = []
    for which, cls in (("down", ObservationDelay), ("up", ActionDelay)):
        d = link.direction(which)
        if d.reorder > 0:
            raise ValueError("a reordering link has no in-process twin (the transforms draw no reordering)")
        faults = [CommInterruption(d.blackout[0], period=d.blackout[1])] if d.blackout else []
        if d.trace_ms is not None:
            steps = d.trace_steps(link.T_m)
            lo = min(steps)
            jitter = TraceJitter(steps, d.trace_stride, lo) if max(steps) > lo else 0
            delay = lo
        else:
            delay, jitter = d.delay, d.jitter
        if which == "up" and link.command_limit is not None:
            ts.append(watchdog_action_delay(link.command_limit, delay, jitter, loss_prob=d.loss, fault=faults or None))
        else:
            ts.append(cls(delay, jitter, loss_prob=d.loss, fault=faults or None))
    return tuple(ts)
