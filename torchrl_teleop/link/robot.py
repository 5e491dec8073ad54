"""The robot process: FreeFloating on a wall clock.

Episode ``i`` starts from the ``i``-th initial state of the seeded reset
stream, the one that the in-process evaluation of the same ``seed`` gives its
robot ``i`` (``FreeFloatingEnv(num_envs=N, seed=seed)`` draws the robots'
initial states one after the other from one generator; the robot here draws
them one episode after the other from the same generator).

Each episode: the robot offers it to the agent (an ``EPISODE`` packet with the
start time ``t0``, repeated until acknowledged), then at every tick
``tau_t = t0 + t * T``:

1. sends the telemetry ``s_t`` (stamped step ``t`` and, as its send time,
   ``tau_t``: the state is the one of that tick, whenever the process got to
   send it);
2. takes the commands that arrived by ``tau_t`` and holds the newest one by
   issue step (hold-last; older ones are discarded and counted as late, those
   of another episode as expired, one stamped ``t`` or later, which no agent
   can have sent yet, as future); before any arrives it holds the initial
   command (zeros), as ActionDelay does;
3. the command watchdog: if the command held was issued more than
   ``link.command_limit`` steps ago (no fresh command came when one was due),
   it applies zero torque instead, and counts the step
   (:attr:`~torchrl_teleop.link.model.LinkConfig.watchdog`);
4. steps the simulator under that command (``s_t -> s_{t+1}``).

It accepts only datagrams from the relay's address, authenticated under the
run's key and addressed to it (:mod:`~torchrl_teleop.link.packets`), and
sends a HELLO declaring its address before each episode offer, so that the
relay pins it.

It ends the episode at the first ``done`` and sends ``END``. What it applied,
when each command arrived and its packet counts go to the launcher.

Example (the robot's episodes start where evaluate's robots start):
    >>> import numpy as np
    >>> from torchrl_teleop.env_factory import DelayConfig, make_env
    >>> from torchrl_teleop.link.robot import make_robot
    >>> first = make_env("bsac", DelayConfig(6), num_envs=3, seed=0).reset()["belief"].numpy()
    >>> sim = make_robot(seed=0)
    >>> all(np.array_equal(sim.reset()[0].astype(np.float32), first[i]) for i in range(3))
    True
"""

from __future__ import annotations

import numpy as np

from ._net import Inbox, Sender, Watchdog, bind_udp, now, sleep_until
from .keys import resolve_key
from .packets import ACK, AGENT, COMMAND, END, EPISODE, ROBOT, TELEMETRY, Validator

__all__ = ["make_robot", "robot_main"]


def make_robot(seed: int, env_kwargs: dict | None = None):
    """The simulator of one robot whose successive resets draw the initial
    states of the in-process evaluation's robots 0, 1, 2, ... for ``seed``."""
    from torchrl_teleop.envs import FreeFloatingEnv

    env = FreeFloatingEnv(num_envs=None, seed=seed, **(env_kwargs or {}))
    sim = env.sim
    sim.seed(seed)  # as evaluation.evaluate's env.set_seed(seed) before its reset
    return sim


def robot_main(cfg: dict, events, stop_event) -> None:
    """Entry point of the robot process (see the module docstring)."""
    watch = Watchdog(stop_event)
    key, _ = resolve_key(cfg.get("key"), cfg.get("key_file"))
    link = cfg["link"]
    T = link.period
    limit = link.command_limit
    sim = make_robot(cfg["seed"], cfg.get("env_kwargs"))
    n_act = len(sim.ctrl_low)
    sock = bind_udp(cfg.get("host", "127.0.0.1"), cfg.get("port", 0))
    relay = tuple(cfg["relay"])
    validator = Validator(key, me=ROBOT, peer=AGENT, sizes={COMMAND: n_act}, address=relay)
    inbox = Inbox(sock, validator, "agent")
    out = Sender(sock, key, ROBOT, relay)
    record = cfg.get("record", False)
    lead = cfg.get("lead_s", 0.3)
    episodes = []
    try:
        for ep in range(cfg["episodes"]):
            if watch():
                break
            obs = sim.reset()[0]
            t0 = _offer(out, inbox, ep, lead, T, cfg["max_steps"], watch)
            if t0 is None:
                break
            held, held_step = np.zeros(n_act), -1
            safe = np.zeros(n_act)
            counts = {"delivered": 0, "late": 0, "expired": 0, "future": 0}
            arrivals = []  # (issue step, consumed at tick, one-way delay s)
            applied, lags, fired = [], [], []
            watchdog_steps, oldest_applied = 0, 0
            ret, success, collided, steps = 0.0, False, False, cfg["max_steps"]
            tick_wake = []
            for t in range(cfg["max_steps"]):
                tau = t0 + t * T
                woke = sleep_until(tau)
                tick_wake.append(woke - tau)
                # Stamped with its sampling tick: a robot process that wakes late still
                # reports the state of tau_t (the relay releases it from there).
                out.send(TELEMETRY, ep, t, obs.astype(np.float32).tolist(), send_time=tau)
                for arr, p in inbox.take_until(tau, kinds=(COMMAND,)):
                    if p.episode != ep:
                        counts["expired"] += 1
                        continue
                    if p.step >= t or p.step < 0:  # issued at a tick not yet reached: no agent sent it
                        counts["future"] += 1
                        continue
                    arrivals.append((p.step, t, arr - p.send_time))
                    if p.step > held_step:
                        held, held_step = np.asarray(p.payload, dtype=np.float64), p.step
                        counts["delivered"] += 1
                    else:
                        counts["late"] += 1
                age = t - held_step  # t + 1 before any command: the initial one was "issued" at -1
                dog = limit is not None and age > limit
                command = safe if dog else held
                if dog:
                    watchdog_steps += 1
                else:
                    oldest_applied = max(oldest_applied, age)
                if record:
                    applied.append(command.tolist())
                    lags.append(t - held_step if held_step >= 0 else None)
                    fired.append(dog)
                res = sim.step(command[None])
                obs = res["observation"][0]
                ret += float(res["reward"][0])
                collided |= bool(res["collision"][0])
                if bool(res["terminated"][0]) or bool(res["truncated"][0]):
                    success = bool(res["success"][0])
                    steps = t + 1
                    break
                if watch():
                    break
            out.send(END, ep, steps, (float(steps), float(success)))
            # Commands still in flight when the episode ended (read after a grace of one step).
            sleep_until(now() + T)
            late_ones = [p for _, p in inbox.take_until(now(), kinds=(COMMAND,))]
            counts["expired"] += len(late_ones)
            rec = {"episode": ep, "success": success, "steps": steps, "return": ret, "collision": collided,
                   "counts": counts, "arrivals": arrivals, "tick_wake_s": tick_wake,
                   "telemetry_sent": steps, "watchdog_steps": watchdog_steps,
                   "oldest_command_applied": oldest_applied}
            if record:
                rec["applied"] = applied
                rec["lags"] = lags
                rec["watchdog"] = fired
            episodes.append(rec)
            events.put(("robot", "episode", rec))
        events.put(("robot", "done", {"episodes": len(episodes), "dropped_bad": dict(validator.dropped),
                                      "sent": out.sent, "command_limit": limit}))
    except KeyboardInterrupt:
        pass
    finally:
        inbox.close()
        sock.close()


def _offer(out: Sender, inbox: Inbox, ep: int, lead: float, T: float, max_steps: int, watch) -> float | None:
    """Offers episode ``ep`` until the agent acknowledges the offer in time; its start time."""
    offer = 0
    while not watch():
        offer += 1
        out.hello()
        t_send = now()
        t0 = t_send + lead
        out.send(EPISODE, ep, offer, (lead, T, float(max_steps)), send_time=t_send)
        deadline = min(t_send + 0.1, t0 - 0.05)
        while now() < deadline:
            for _, p in inbox.take_until(now(), kinds=(ACK,)):
                if p.episode == ep and p.step == offer:
                    if now() < t0 - 0.02:
                        return t0
            inbox.wait(0.01)
    return None
