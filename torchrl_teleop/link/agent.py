"""The ground agent process: the augmented state from what arrived, a policy, a command per tick.

At every tick ``tau_t`` of an episode the agent

1. takes the telemetry that arrived by ``tau_t`` and holds the newest by its
   step stamp ``k`` (:class:`HoldLast`: an older one is discarded and counted
   as late; before anything arrived it holds zeros), so the age is
   ``z_t = t - k`` (``t + 1`` before anything arrived), as ObservationDelay's;
2. builds ``x_t`` with :class:`AugmentedStateBuilder`, which runs the
   library's own :class:`~torchrl_teleop.transforms.AugmentState` on a
   stand-in env whose observation is the held telemetry: the same layout
   (held observation, the last ``K`` commands it sent, the age feature), the
   same initial window, the same age cap;
3. runs the policy (a shipped name, a policy file, or a classical controller),
   sends ``a_t`` stamped ``t``, and logs its decision latency.

A decision that reaches the robot after its tick is simply not applied there
(the robot holds the last command it has), as on a real link.

The agent accepts only datagrams from the relay's address, authenticated
under the run's key and addressed to it (:mod:`~torchrl_teleop.link.packets`);
telemetry of the wrong size or stamped with a tick not yet reached, and an
episode offer whose start, period or length is not the link's, are dropped and
counted. A re-offered episode (the acknowledgement came late) restarts the
episode in a loop, never by recursion, at most :data:`MAX_REOFFERS` times.

Example (the augmented state of the shipped c-6 policy, from held telemetry):
    >>> import torch
    >>> from torchrl_teleop.link.agent import AugmentedStateBuilder
    >>> b = AugmentedStateBuilder(history=6, uplink_lag=3)
    >>> x0 = b.reset(torch.zeros(37), age=1)          # nothing received at t = 0
    >>> x0.shape, float(x0[-1])                        # age feature min(1, A + 1) / (A + 1), A = 3
    (torch.Size([56]), 0.25)
    >>> x1 = b.step(torch.full((3,), 0.1), torch.zeros(37), age=2)
    >>> x1[-4:-1].tolist() == [0.10000000149011612] * 3   # a_0 is the newest command of the window
    True
"""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import Compose, EnvBase, TransformedEnv

from ._net import Inbox, Sender, Watchdog, bind_udp, now
from .keys import resolve_key
from .packets import AGENT, BYE, COMMAND, END, EPISODE, ROBOT, TELEMETRY, ACK, Validator

__all__ = ["AugmentedStateBuilder", "HoldLast", "MAX_REOFFERS", "Reoffered", "agent_main", "check_offer", "make_controller",
           "run_offers"]

#: How many times in a row one episode may be re-offered before the agent gives it up.
MAX_REOFFERS = 100
#: The longest lead (s) and episode (steps) an offer may announce.
MAX_LEAD_S, MAX_EPISODE_STEPS = 60.0, 1_000_000
OBS_DIM = 37


class HoldLast:
    """The receiving end of one direction: newest-wins by step stamp, hold-last.

    ``offer(step, payload)`` returns True if the packet is newer than the one
    held (it is taken), False if it is discarded as late. ``age(t)`` is
    ``t - held step`` (``t + 1`` before anything arrived, as ObservationDelay).

    Example:
        >>> h = HoldLast(initial=(0.0,))
        >>> h.offer(2, (2.0,)), h.offer(1, (1.0,)), h.held, h.age(4)
        (True, False, (2.0,), 2)
    """

    def __init__(self, initial=()):
        self.held = tuple(initial)
        self.held_step = -1
        self.received = 0
        self.late = 0

    def offer(self, step: int, payload) -> bool:
        if step > self.held_step:
            self.held, self.held_step = tuple(payload), step
            self.received += 1
            return True
        self.late += 1
        return False

    def age(self, t: int) -> int:
        return t - self.held_step


class _HeldTelemetryEnv(EnvBase):
    """The agent's side of the link as an env: ``"observation"`` is the held
    telemetry and ``"observation_age"`` its age, both set by the agent before
    each reset and step (:attr:`pending`); the action goes nowhere (it leaves
    by the link). It exists so that AugmentState itself builds ``x_t``."""

    def __init__(self, obs_dim: int, n_act: int, low, high, batch_size=()):
        super().__init__(batch_size=torch.Size(batch_size))
        B = self.batch_size
        self.observation_spec = Composite(
            observation=Unbounded((*B, obs_dim), dtype=torch.float32),
            observation_age=Bounded(0, 2**62, (*B, 1), dtype=torch.int64), shape=B)
        self.action_spec = Bounded(torch.as_tensor(low, dtype=torch.float32).expand(*B, n_act).clone(),
                                   torch.as_tensor(high, dtype=torch.float32).expand(*B, n_act).clone(),
                                   (*B, n_act), dtype=torch.float32)
        self.reward_spec = Unbounded((*B, 1))
        self.done_spec = Composite(done=Categorical(2, (*B, 1), dtype=torch.bool),
                                   terminated=Categorical(2, (*B, 1), dtype=torch.bool),
                                   truncated=Categorical(2, (*B, 1), dtype=torch.bool), shape=B)
        self.pending = None

    def _out(self, with_reward: bool):
        obs, age = self.pending
        B = self.batch_size
        f = torch.zeros((*B, 1), dtype=torch.bool)
        td = {"observation": obs, "observation_age": age, "done": f, "terminated": f.clone(), "truncated": f.clone()}
        if with_reward:
            td["reward"] = torch.zeros((*B, 1))
        return TensorDict(td, batch_size=B)

    def _reset(self, tensordict=None, **kwargs):
        return self._out(False)

    def _step(self, tensordict):
        return self._out(True)

    def _set_seed(self, seed):
        return seed


class AugmentedStateBuilder:
    """``x_t`` from the held telemetry, its age and the commands sent, built by
    :class:`~torchrl_teleop.transforms.AugmentState` itself.

    The stand-in env carries ``ActionDelay(uplink_lag)`` before AugmentState so
    that AugmentState reads the uplink's largest lag from it, exactly as in the
    in-process stack (the age cap ``A = K - (d_a + xi_a)``, the initial zero
    commands of the window); the observation delay is the real link's, so the
    age comes in with the telemetry.

    Args:
        history: ``K``, the policy's command window.
        uplink_lag: ``d_a + xi_a`` of the link.
        age_scale: AugmentState's ``age_scale`` (the policy's).
        obs_dim, n_act, low, high: the robot's observation size and action box
            (FreeFloating's by default).
        batch_size: ``()`` for one robot, ``(N,)`` for an in-process batch.
    """

    def __init__(self, history: int, uplink_lag: int, age_scale: str = "link", obs_dim: int = 37, n_act: int = 3,
                 low=-0.5, high=0.5, batch_size=()):
        from torchrl_teleop.transforms import ActionDelay, AugmentState

        self.env = TransformedEnv(_HeldTelemetryEnv(obs_dim, n_act, low, high, batch_size),
                                  Compose(ActionDelay(uplink_lag, counters_key=None),
                                          AugmentState(history=history, age_key="observation_age",
                                                       age_scale=age_scale)))
        self.history = history
        self.batch_size = torch.Size(batch_size)
        self._td = None

    def _pending(self, obs, age):
        obs = torch.as_tensor(obs, dtype=torch.float32).reshape(*self.batch_size, -1)
        age = torch.as_tensor(age, dtype=torch.int64).reshape(*self.batch_size, 1)
        self.env.base_env.pending = (obs, age)

    def reset(self, obs, age) -> torch.Tensor:
        """``x_0`` (a new episode) from the held observation and age at its first tick."""
        self._pending(obs, age)
        self._td = self.env.reset()
        return self._td["augmented"].clone()

    def step(self, action, obs, age) -> torch.Tensor:
        """``x_{t+1}``: ``action`` is ``a_t`` (the command sent at the last tick),
        ``obs`` and ``age`` the held telemetry at this tick."""
        td = self._td.exclude("next")
        td.set("action", torch.as_tensor(action, dtype=torch.float32).reshape(*self.batch_size, -1))
        self._pending(obs, age)
        td = self.env.step(td)
        self._td = td["next"].exclude("reward", "done", "terminated", "truncated")
        return self._td["augmented"].clone()


class _Controller:
    """A policy or controller as the agent uses it: ``act(x) -> command``."""

    def __init__(self, module, in_key: str, history: int | None, age_scale: str, name: str, info: dict):
        self.module, self.in_key, self.history, self.age_scale, self.name, self.info = (
            module, in_key, history, age_scale, name, info)

    @torch.no_grad()
    def act(self, x: torch.Tensor) -> torch.Tensor:
        from torchrl.envs.utils import ExplorationType, set_exploration_type

        td = TensorDict({self.in_key: x}, batch_size=x.shape[:-1])
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            return self.module(td)["action"]


def make_controller(spec: str, link) -> _Controller:
    """The controller named by ``spec``: a shipped policy name (``"bsac_d6"``), a
    policy file (``*.pt``), ``"predictive"`` (the predictive controller with its
    tuned gains), ``"jacobian"`` (the naive law on the held observation) or
    ``"zero"`` (zero torque). The history ``K`` of a policy is its own; a
    controller's is the link's (``d_o + xi_o + d_a + xi_a``)."""
    from torchrl_teleop.modules.controllers import (PREDICTIVE_GAINS, DelayedJacobianController, JacobianLaw,
                                                    PredictiveController)
    from torchrl_teleop.algorithms import FORECAST_ALGORITHMS, POLICY_KEY
    from torchrl_teleop.env_factory import DelayConfig
    from torchrl_teleop.policies import load_policy
    from torchrl_teleop.policies import policy_history

    delay = link.delay_config()
    if spec in ("predictive", "jacobian", "zero"):
        if spec == "predictive":
            gains = dict(PREDICTIVE_GAINS)  # tuned: results/classical/tuning.json (tests check they agree)
            module = PredictiveController(delay, law=JacobianLaw(**gains))
            return _Controller(module, "augmented", delay.required_history, "link", spec, {"gains": gains})
        if spec == "jacobian":
            return _Controller(DelayedJacobianController(law=JacobianLaw()), "observation", None,
                               "link", spec, {})
        return _Controller(_Zero(), "observation", None, "link", spec, {})
    if spec.endswith(".pt") or Path(spec).is_file():
        actor, meta = load_policy(spec)
        name = spec
    else:
        from torchrl_teleop.policies import pretrained

        p = pretrained.load(spec)
        actor, meta, name = p.actor, p.meta, spec
    if meta["algorithm"] in FORECAST_ALGORITHMS:
        raise ValueError(f"policy={spec!r} is a predictive BSAC policy (algorithm {meta['algorithm']!r}): its input carries the "
                         "nominal-model forecast, which the live link's state builder does not compute; evaluate it "
                         "with recipes/evaluate.py or torchrl_teleop.evaluation.evaluate")
    actor.eval()
    in_key = POLICY_KEY[meta["algorithm"]]
    K = policy_history(meta)
    age_scale = DelayConfig(**meta["delay"]).age_scale
    return _Controller(actor, in_key, K, age_scale, name, {"algorithm": meta["algorithm"], "history": K})


class _Zero(torch.nn.Module):
    def forward(self, td):
        x = td["observation"]
        td.set("action", torch.zeros((*x.shape[:-1], 3)))
        return td


def agent_main(cfg: dict, events, stop_event) -> None:
    """Entry point of the agent process (see the module docstring)."""
    torch.set_num_threads(1)
    watch = Watchdog(stop_event)
    key, _ = resolve_key(cfg.get("key"), cfg.get("key_file"))
    link = cfg["link"]
    ctrl = make_controller(cfg["policy"], link)
    uplink_lag = link.uplink.step_range(link.T_m)[1]
    builder = None
    if ctrl.in_key == "augmented":
        builder = AugmentedStateBuilder(ctrl.history, uplink_lag, ctrl.age_scale)
    sock = bind_udp(cfg.get("host", "127.0.0.1"), cfg.get("port", 0))
    relay = tuple(cfg["relay"])
    validator = Validator(key, me=AGENT, peer=ROBOT, sizes={TELEMETRY: OBS_DIM}, address=relay)
    inbox = Inbox(sock, validator, "robot")
    out = Sender(sock, key, AGENT, relay)
    record = cfg.get("record", False)
    # Warm up the policy and the state builder (first calls allocate).
    if builder is not None:
        x = builder.reset(torch.zeros(OBS_DIM), 1)
        for _ in range(3):
            x = builder.step(ctrl.act(x), torch.zeros(OBS_DIM), 2)
    else:
        ctrl.act(torch.zeros(OBS_DIM))
    events.put(("agent", "ready", {"controller": ctrl.name, "history": ctrl.history, **ctrl.info}))
    last_hello = 0.0
    try:
        while not watch():
            if now() - last_hello > 0.2:
                out.hello()
                last_hello = now()
            offers = inbox.take_until(now(), kinds=(EPISODE, BYE))
            offer = None
            for _, p in offers:
                if p.kind == BYE:
                    return
                if check_offer(p, link) is None:
                    validator.dropped["bad_offer"] += 1
                    continue
                offer = p
            if offer is None:
                inbox.wait(0.05)
                continue

            def episode(p):
                return _episode(p, inbox, out, ctrl, builder, link, cfg, watch, record)

            rec = run_offers(offer, episode)
            if rec is not None:
                events.put(("agent", "episode", rec))
    except KeyboardInterrupt:
        pass
    finally:
        events.put(("agent", "final", {"dropped_bad": dict(validator.dropped), "sent": out.sent}))
        inbox.close()
        sock.close()


def check_offer(p, link) -> tuple | None:
    """``(episode, t0, T, max_steps)`` of an episode offer ``p``, or None when
    what it announces is not a start this agent can keep: a lead (s) outside
    ``(0, MAX_LEAD_S]``, a period other than the link's, or a length outside
    ``[1, MAX_EPISODE_STEPS]`` steps.

    Example:
        >>> from torchrl_teleop.link import LinkConfig
        >>> from torchrl_teleop.link.packets import EPISODE, Packet
        >>> link = LinkConfig.named("c-6")
        >>> check_offer(Packet(EPISODE, 1, 2, 1, 100.0, (0.3, 0.04, 250.0)), link)
        (2, 100.3, 0.04, 250)
        >>> check_offer(Packet(EPISODE, 1, 2, 1, 100.0, (1e9, 0.04, 250.0)), link) is None
        True
    """
    if len(p.payload) != 3:
        return None
    lead, T, max_steps = p.payload
    if not (0.0 < lead <= MAX_LEAD_S) or abs(T - link.period) > 1e-6 * link.period \
            or not (1 <= max_steps <= MAX_EPISODE_STEPS) or max_steps != int(max_steps):
        return None
    return p.episode, p.send_time + lead, link.period, int(max_steps)


class Reoffered(Exception):
    """An episode's offer came again (the acknowledgement was late): restart on it."""

    def __init__(self, offer):
        super().__init__()
        self.offer = offer


def run_offers(offer, episode, max_reoffers: int = MAX_REOFFERS):
    """Runs ``episode(offer)`` and, each time it is re-offered (it raises with
    the new offer), again on the new offer: a loop, not a recursion, of at most
    ``max_reoffers`` restarts; then the episode is given up (None), and the
    next offer starts afresh. The record says how many re-offers it took
    (``"reoffers"``).

    Example (an episode acknowledged late twice, then run):
        >>> offers = iter([1, 2])
        >>> def episode(p):
        ...     nxt = next(offers, None)
        ...     if nxt is not None:
        ...         raise Reoffered(nxt)
        ...     return {"offer": p}
        >>> run_offers(0, episode)
        {'offer': 2, 'reoffers': 2}
    """
    for n in range(max_reoffers + 1):
        try:
            rec = episode(offer)
        except Reoffered as again:
            offer = again.offer
            continue
        if rec is not None:
            rec["reoffers"] = n
        return rec
    return None


def _ack(out, p, link):
    out.send(ACK, p.episode, p.step)
    return check_offer(p, link)


def _episode(offer, inbox, out, ctrl, builder, link, cfg, watch, record):
    """Runs one episode from its offer until the robot's END; its log (raises
    :class:`Reoffered` when the robot offers the episode again)."""
    ep, t0, T, max_steps = _ack(out, offer, link)
    hold = HoldLast(initial=[0.0] * OBS_DIM)
    counts = {"delivered": 0, "late": 0, "expired": 0, "future": 0}
    arrivals, latency, lateness, sent_steps = [], [], [], []
    commands = []
    prev = None
    t = 0
    end = None
    while not watch():
        tau = t0 + t * T
        # Sleep until the tick; control packets (a re-offer, the end) are read as they come.
        while True:
            for _, p in inbox.take_until(now(), kinds=(EPISODE, END, BYE)):
                if p.kind == BYE:
                    return None
                if p.kind == EPISODE and check_offer(p, link) is None:
                    inbox.validator.dropped["bad_offer"] += 1
                    continue
                if p.kind == EPISODE and p.episode == ep:
                    # The robot re-offered (our ack came late): restart on the new start time.
                    raise Reoffered(p)
                if p.kind == EPISODE and p.episode > ep:
                    with inbox.cond:
                        inbox.queue.appendleft((now(), p))
                    end = end or {"steps": None, "success": None}
                if p.kind == END and p.episode == ep:
                    end = {"steps": int(p.payload[0]), "success": bool(p.payload[1])}
            if end is not None:
                break
            dt = tau - now()
            if dt <= 0:
                break
            inbox.wait(min(dt, 0.05))
        if end is not None or t > max_steps + 20:
            break
        woke = now()
        for arr, p in inbox.take_until(tau, kinds=(TELEMETRY,)):
            if p.episode != ep:
                counts["expired"] += 1
                continue
            if p.step >= t or p.step < 0:  # stamped with a tick the robot has not reached
                counts["future"] += 1
                continue
            arrivals.append((p.step, t, arr - p.send_time))
            if hold.offer(p.step, p.payload):
                counts["delivered"] += 1
            else:
                counts["late"] += 1
        obs = torch.tensor(hold.held, dtype=torch.float32)
        age = hold.age(t)
        if builder is None:
            x = obs
        elif t == 0:
            x = builder.reset(obs, age)
        else:
            x = builder.step(prev, obs, age)
        action = ctrl.act(x)
        prev = action
        sent = out.send(COMMAND, ep, t, action.reshape(-1).tolist())
        latency.append(sent - woke)
        lateness.append(sent - tau)
        sent_steps.append(t)
        if record:
            commands.append(action.reshape(-1).tolist())
        t += 1
    # Telemetry that arrives after the end belongs to no decision.
    counts["expired"] += len(inbox.take_until(now(), kinds=(TELEMETRY,)))
    rec = {"episode": ep, "decisions": t, "counts": counts, "arrivals": arrivals, "latency_s": latency,
           "lateness_s": lateness, "commands_sent": len(sent_steps), "end": end}
    if record:
        rec["commands"] = commands
    return rec
