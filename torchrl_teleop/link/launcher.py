"""Starts the relay, the robot and the agent, collects their logs, summarises a run.

:func:`run_live` is what ``recipes/teleop_live.py`` calls. The three processes
are started with the ``spawn`` method, bind to ``127.0.0.1`` unless a host is
given explicitly, and share the run's secret key (a fresh one per run, handed
to them as a start argument, never sent on the wire; or read from a key file:
:mod:`~torchrl_teleop.link.keys`). The launcher waits until the relay has
pinned each endpoint after its authenticated HELLO; an endpoint whose
datagrams fail authentication holds another key, and the run stops at start
with an error that says where the key came from. The launcher ends them all
cleanly when the robot has run its episodes, when any one of them dies (the
run then raises a RuntimeError naming it) and on Ctrl-C (KeyboardInterrupt is
re-raised after the others are stopped). Call it from under
``if __name__ == "__main__":`` in a script: ``spawn`` imports the main module
again in each process.

Example (a tiny run: one short episode of zero torque, at four times real time):
    >>> from torchrl_teleop.link import LinkConfig, run_live
    >>> res = run_live("zero", LinkConfig.named("c-4", time_scale=0.25), episodes=1, max_steps=8)
    >>> res["episodes"], res["steps_mean"], res["uplink"]["sent"] > 0   # commands went up (how many: the load's)
    (1, 8.0, True)
"""

from __future__ import annotations

import math
import multiprocessing as mp
import queue
import time

from ._net import LOOPBACK, quantiles
from .keys import new_key, resolve_key
from .model import LinkConfig, paired_draws

#: How long (s) the launcher waits for the relay to pin an endpoint once it has started.
HANDSHAKE_S = 60.0

__all__ = ["on_model_steps", "run_live", "summarize_live"]


def _child(target, cfg, events, stop):
    # Module-level so that the spawn start method can pickle it.
    target(cfg, events, stop)


def run_live(policy: str, link: LinkConfig, episodes: int = 20, seed: int = 0, max_steps: int = 250,
             env_kwargs: dict | None = None, host: str = LOOPBACK, paired: bool = True, record: bool = False,
             timeout_s: float | None = None, lead_s: float = 0.3, progress=None, key_file=None) -> dict:
    """Runs ``episodes`` episodes of ``policy`` over the live ``link``; the summary.

    Args:
        policy: a shipped policy name, a policy file, ``"predictive"``,
            ``"jacobian"`` or ``"zero"`` (see :func:`~torchrl_teleop.link.agent.make_controller`).
        link: the link model and the clock (``link.time_scale``).
        episodes, seed, max_steps, env_kwargs: as ``evaluation.evaluate``: episode
            ``i`` starts from the initial state of its robot ``i``.
        host: the address the three processes bind to (loopback by default).
        paired: draw the link's jitter and loss as the in-process evaluation of
            the same ``episodes`` and ``seed`` does (:func:`~torchrl_teleop.link.model.paired_draws`).
        record: keep every applied and sent command (``"episodes_log"``).
        timeout_s: give up (RuntimeError) after this many seconds; default
            generous: the longest possible run plus a minute.
        progress: called with each finished episode's record, if given.
        key_file: a file holding the run's key (hex, see
            :func:`~torchrl_teleop.link.keys.write_key_file`), which each process
            reads itself; None: a fresh key for this run, handed to the processes
            at their start.
    """
    from torchrl_teleop.link.agent import agent_main
    from torchrl_teleop.link.relay import relay_main
    from torchrl_teleop.link.robot import robot_main

    if paired and link.paired is None:
        link = _with_paired(link, paired_draws(link, episodes, seed, max_steps))
    if key_file is not None:
        _, key_source = resolve_key(key_file=key_file)  # a clear error now, before any process starts
        secret = {"key_file": str(key_file)}
    else:
        key_source = "a fresh key made for this run"
        secret = {"key": new_key()}
    ctx = mp.get_context("spawn")
    events = ctx.Queue()
    stop = ctx.Event()
    if timeout_s is None:
        timeout_s = 90.0 + episodes * (max_steps * link.period + lead_s + 1.0)
    procs = {}
    out = {"robot": [], "agent": [], "relay": None, "agent_info": None}
    t_start = time.time()

    def start(name, target, cfg):
        p = ctx.Process(target=_child, args=(target, cfg, events, stop), name=f"teleop-{name}", daemon=False)
        p.start()
        procs[name] = p

    def wait_for(name, kind, deadline, match=None):
        while time.time() < deadline:
            _check_alive(procs, out)
            try:
                who, what, data = events.get(timeout=0.2)
            except queue.Empty:
                continue
            _store(out, who, what, data, progress)
            if who == name and what == kind and (match is None or match(data)):
                return data
        raise RuntimeError(f"the {name} process did not report {kind!r} in time")

    def handshake(side, seconds):
        if side in out.get("pinned", {}):  # reported while the launcher waited for something else
            return out["pinned"][side]
        try:
            return wait_for("relay", "pinned", time.time() + seconds, lambda d: d["side"] == side)
        except RuntimeError:
            raise RuntimeError(handshake_error(side, out.get("auth_failed", {}).get(side), key_source)) from None

    try:
        start("relay", relay_main, {"link": link, "host": host, **secret})
        ports = wait_for("relay", "ready", time.time() + 60)
        common = {"link": link, "host": host, "record": record, **secret}
        start("agent", agent_main, {**common, "policy": policy, "relay": ports["agent"]})
        out["agent_info"] = wait_for("agent", "ready", time.time() + 120)
        handshake("agent", HANDSHAKE_S)
        start("robot", robot_main, {**common, "relay": ports["robot"], "seed": seed, "episodes": episodes,
                                    "max_steps": max_steps, "env_kwargs": env_kwargs or {}, "lead_s": lead_s})
        handshake("robot", HANDSHAKE_S + 120)  # the robot process builds its simulator first
        wait_for("robot", "done", time.time() + timeout_s)
    finally:
        stop.set()
        _drain(out, events, procs, progress)
        for p in procs.values():
            p.join(timeout=5)
        for p in procs.values():
            if p.is_alive():
                p.terminate()
                p.join(timeout=5)
        events.close()
    res = summarize_live(out, link, policy)
    res.update(seed=seed, max_steps=max_steps, host=host, wall_s=time.time() - t_start)
    if record:
        res["episodes_log"] = {"robot": out["robot"], "agent": out["agent"]}
    return res


def handshake_error(side: str, failed: dict | None, key_source: str) -> str:
    """Why the relay never pinned ``side``: its datagrams failed authentication
    (``failed``: the relay's drop counts for it) or none came.

    Example:
        >>> handshake_error("agent", {"bad_mac": 3}, "the key file k.hex")[:80]
        'the relay received datagrams from the agent that failed authentication (bad_mac:'
    """
    if failed:
        counts = ", ".join(f"{k}: {v}" for k, v in sorted(failed.items()))
        return (f"the relay received datagrams from the {side} that failed authentication ({counts}) and none that "
                f"passed: the {side} holds another key than the relay (the relay's key: {key_source}); give every "
                "process the same key file or $TELEOP_LINK_KEY")
    return f"the relay received no authenticated HELLO from the {side} in time (key: {key_source})"


def _with_paired(link: LinkConfig, table: dict) -> LinkConfig:
    from dataclasses import replace

    return replace(link, paired=table)


def _store(out, who, what, data, progress):
    if what == "episode":
        out[who].append(data)
        if who == "robot" and progress is not None:
            progress(data)
    elif who == "relay" and what == "final":
        out["relay"] = data
    elif who == "relay" and what == "auth_failed":
        out.setdefault("auth_failed", {})[data["side"]] = data["dropped"]
    elif who == "relay" and what == "pinned":
        out.setdefault("pinned", {})[data["side"]] = data["address"]
    elif what in ("final", "done"):
        out[f"{who}_{what}"] = data


def _check_alive(procs, out):
    for name, p in procs.items():
        if not p.is_alive() and not (name == "robot" and "robot_done" in out):
            raise RuntimeError(f"the {name} process ended early (exit code {p.exitcode})")


def _drain(out, events, procs, progress, wait_s: float = 5.0):
    """Collects what the processes report as they stop."""
    deadline = time.time() + wait_s
    while time.time() < deadline:
        try:
            who, what, data = events.get(timeout=0.1)
        except queue.Empty:
            if all(not p.is_alive() for p in procs.values()):
                break
            continue
        _store(out, who, what, data, progress)


def _dist(values, scale=1.0):
    return {k: (v * scale if k != "n" else v) for k, v in quantiles(values).items()}


def _held(arrivals, ticks: int) -> list[int]:
    """The newest step stamp held at each tick (-1 before anything), from
    ``(step, tick used at)`` pairs: what the receiver's HoldLast holds."""
    by_tick = [-1] * ticks
    for k, t in arrivals:
        if 0 <= t < ticks:
            by_tick[t] = max(by_tick[t], k)
    held, cur = [], -1
    for k in by_tick:
        cur = max(cur, k)
        held.append(cur)
    return held


def on_model_steps(robot_rec: dict, agent_rec: dict | None, model_n: dict) -> int:
    """How many of an episode's first robot ticks ran exactly as the link model says.

    At each tick the robot must hold the command, and the agent the telemetry,
    that the model's delays give (packet ``k`` with model delay ``n`` used at
    tick ``k + n``, lost ones never): then the live episode is, tick for tick,
    the in-process one. The first tick where either side held something else
    (a packet used late because a process or the relay ran behind) ends the
    prefix; a tick off on the agent's side reaches the robot ``n_up`` ticks
    later at the soonest (the smallest uplink delay of the episode). Past the
    prefix the two runs may part; before it they may not.

    ``robot_rec``, ``agent_rec``: the episode's logs (their ``arrivals``:
    ``(step, tick used at, one-way delay)``); ``model_n``: ``(direction,
    episode, step) -> n`` (``None``: lost), the relay's log.

    Example (c-6, the command of step 7 used a tick late, at 11):
        >>> n = {("up", 0, k): 3 for k in range(20)} | {("down", 0, k): 3 for k in range(20)}
        >>> robot = {"episode": 0, "steps": 20, "arrivals": [(k, k + 3 + (k == 7), 0.0) for k in range(17)]}
        >>> agent = {"episode": 0, "decisions": 20, "arrivals": [(k, k + 3, 0.0) for k in range(17)]}
        >>> on_model_steps(robot, agent, n)
        10
        >>> agent["arrivals"][2] = (2, 6, 0.0)   # telemetry of step 2 used at 6, not 5: the robot sees it at 8
        >>> on_model_steps(robot, agent, n)
        8
    """
    if agent_rec is None:
        return 0
    ep, ticks = robot_rec["episode"], int(robot_rec["steps"])
    model = {"up": [], "down": []}  # (step, the tick the model uses it at), this episode's delivered packets
    for (w, e, k), n in model_n.items():
        if e == ep and n is not None:
            model[w].append((k, k + n))

    def first_off(which, live_arrivals, n_ticks):
        live, want = _held([(a[0], a[1]) for a in live_arrivals], n_ticks), _held(model[which], n_ticks)
        return next((t for t in range(n_ticks) if live[t] != want[t]), None)

    off = [first_off("up", robot_rec["arrivals"], ticks)]
    t_agent = first_off("down", agent_rec["arrivals"], int(agent_rec["decisions"]))
    if t_agent is not None:
        off.append(t_agent + min((t - k for k, t in model["up"]), default=0))
    return min([t for t in off if t is not None] + [ticks])


def summarize_live(out: dict, link: LinkConfig, policy: str) -> dict:
    """The summary of a run's logs (see ``recipes/teleop_live.py`` for the fields)."""
    robot = sorted(out["robot"], key=lambda r: r["episode"])
    agent = {r["episode"]: r for r in out["agent"]}
    n = len(robot)
    success = [r["success"] for r in robot]
    steps = [r["steps"] for r in robot]
    sr = sum(success) / n if n else float("nan")
    mean = sum(steps) / n if n else float("nan")
    res = {
        "policy": policy, "agent": out.get("agent_info"), "link": link.to_dict(), "episodes": n,
        "success_rate": sr, "success_rate_stderr": math.sqrt(max(sr * (1 - sr), 0) / n) if n else float("nan"),
        "steps_mean": mean,
        "steps_std": math.sqrt(sum((s - mean) ** 2 for s in steps) / n) if n else float("nan"),
        "return_mean": sum(r["return"] for r in robot) / n if n else float("nan"),
        "collision_rate": sum(r["collision"] for r in robot) / n if n else float("nan"),
    }
    relay = out.get("relay") or {}
    log = relay.get("log") or []
    model_n = {(w, e, s): m for (w, e, s, m) in log}
    res["per_episode"] = [{"episode": r["episode"], "success": r["success"], "steps": r["steps"],
                           "on_model_steps": on_model_steps(r, agent.get(r["episode"]), model_n) if log else None,
                           "watchdog_steps": r.get("watchdog_steps", 0), "watchdog": r.get("watchdog_steps", 0) > 0,
                           "oldest_command_applied": r.get("oldest_command_applied")}
                          for r in robot]
    res["watchdog"] = {"command_limit_steps": link.command_limit,
                       "steps": sum(r.get("watchdog_steps", 0) for r in robot),
                       "episodes": [r["episode"] for r in robot if r.get("watchdog_steps", 0) > 0]}
    T = link.period
    for which, name, rx_logs in (("down", "downlink", [agent[r["episode"]] for r in robot if r["episode"] in agent]),
                                 ("up", "uplink", robot)):
        eps = {r["episode"] for r in robot}
        if which == "down":
            sent = sum(r["telemetry_sent"] for r in robot)
        else:
            sent = sum(agent[e]["commands_sent"] for e in eps if e in agent)
        arrivals = [(r["episode"], a) for r in rx_logs for a in r["arrivals"]]
        delays_ms = [a[2] * 1000.0 / link.time_scale for _, a in arrivals]
        steps_meas = [a[1] - a[0] for _, a in arrivals]
        on_model = [(a[1] - a[0]) == model_n.get((which, e, a[0])) for e, a in arrivals
                    if model_n.get((which, e, a[0])) is not None]
        # The same packets, configured beside measured: the model's n of each received packet.
        matched = [(model_n[(which, e, a[0])], a[2] * 1000.0 / link.time_scale) for e, a in arrivals
                   if model_n.get((which, e, a[0])) is not None]
        configured = [m for (w, e, s), m in model_n.items() if w == which and m is not None and e in eps]
        counts = relay.get("counts", {}).get(which, {})
        bad_side = "agent" if which == "down" else "robot"
        bad_rx = (out.get("agent_final" if which == "down" else "robot_done") or {}).get("dropped_bad", {})
        bad_relay = (relay.get("dropped_bad") or {}).get("robot" if which == "down" else "agent", {})
        res[name] = {
            "sent": sent,
            "delivered": sum(r["counts"]["delivered"] for r in rx_logs),
            "late": sum(r["counts"]["late"] for r in rx_logs),
            "lost": counts.get("lost"),
            "expired": sum(r["counts"]["expired"] for r in rx_logs),
            "duplicated": counts.get("duplicated"),
            "dropped_bad": {"at_relay": bad_relay, f"at_{bad_side}": bad_rx},
            "measured_ms": _dist(delays_ms),
            "measured_steps": _dist(steps_meas),
            "configured_steps": _dist(configured),
            "configured_release_ms": _dist([link.release_offset(m) * 1000.0 / link.time_scale for m in configured]),
            "configured_nominal_ms": _dist([m * link.T_m * 1000.0 for m in configured]),
            "on_model_tick": (sum(on_model) / len(on_model)) if on_model else None,
            "received_configured_nominal_ms": _dist([m * link.T_m * 1000.0 for m, _ in matched]),
            "received_error_ms": _dist([ms - m * link.T_m * 1000.0 for m, ms in matched]),
        }
    lat = [x for r in agent.values() for x in r["latency_s"]]
    late = [x for r in agent.values() for x in r["lateness_s"]]
    wake = [x for r in robot for x in r["tick_wake_s"]]
    res["agent_latency_ms"] = _dist(lat, 1000.0)
    res["agent_send_after_tick_ms"] = _dist(late, 1000.0)
    res["agent_send_after_tick_values_ms"] = [x * 1000.0 for x in late]
    res["robot_wake_after_tick_ms"] = _dist(wake, 1000.0)
    rl = relay.get("release_lateness_s") or []
    res["relay_release_after_due_ms"] = _dist(rl, 1000.0)
    res["ticks_budget_ms"] = 0.5 * T * 1000.0
    return res
