"""The relay process: shapes each direction of the link in user space.

It binds two UDP sockets (the robot side and the agent side) and pins each
endpoint to the address that its first authenticated HELLO declares and was
sent from (:mod:`~torchrl_teleop.link.packets`); from then on datagrams from
any other address are dropped and counted (``wrong_address``), and nothing is
accepted from a side before its HELLO (``unpinned``). It forwards, each packet
addressed and authenticated again for its next hop:

- telemetry (robot -> agent) and commands (agent -> robot) through the link
  model (:class:`~torchrl_teleop.link.model.LinkConfig`): a packet delayed by
  ``n`` steps is released at ``send_time + (n - 1/2) * T``; a lost one is
  dropped and counted; a duplicated one is released twice;
- the control packets (episode offers, acknowledgements, episode ends) at once,
  unshaped: they stand for the run's bookkeeping, not for the teleoperation
  link.

Malformed, forged, replayed and misrouted datagrams (see
:mod:`~torchrl_teleop.link.packets`) are dropped and counted. A side that
sends datagrams that fail authentication before any passes holds another key:
the relay reports it (``"auth_failed"``) and the launcher stops the run. Its
counts and the release log come back to the launcher at the end.

Example (the release time of a packet, without sockets):
    >>> from torchrl_teleop.link.model import LinkConfig
    >>> from torchrl_teleop.link.relay import Shaper
    >>> sh = Shaper(LinkConfig.named("c-6", time_scale=0.5))
    >>> sh.schedule("down", episode=0, step=5, send_time=10.0)   # (3 - 1/2) * 0.02 s later
    [10.05]
    >>> sh.counts["down"]["forwarded"], sh.counts["down"]["lost"]
    (1, 0)
"""

from __future__ import annotations

import heapq
import select

from .keys import resolve_key
from .model import LinkConfig
from .packets import AGENT, COMMAND, HELLO, RELAY, ROBOT, TELEMETRY, Validator, readdress
from ._net import LOOPBACK, Watchdog, bind_udp, now, recv

__all__ = ["Shaper", "relay_main"]


class Shaper:
    """The relay's decisions, one call per packet (no sockets, no clock)."""

    def __init__(self, link: LinkConfig, log: bool = True):
        self.link = link
        self.counts = {d: {"received": 0, "forwarded": 0, "lost": 0, "duplicated": 0, "overdue": 0}
                       for d in ("down", "up")}
        self.log = [] if log else None  # (direction, episode, step, n or None)

    def schedule(self, which: str, episode: int, step: int, send_time: float) -> list[float]:
        """The release times of the packet (empty: lost)."""
        c = self.counts[which]
        c["received"] += 1
        n = self.link.steps(which, episode, step)
        if self.log is not None:
            self.log.append((which, episode, step, n))
        if n is None:
            c["lost"] += 1
            return []
        t = round(send_time + self.link.release_offset(n), 9)
        c["forwarded"] += 1
        if self.link.duplicated(which):
            c["duplicated"] += 1
            return [t, t + 1e-4]
        return [t]


def relay_main(cfg: dict, events, stop_event) -> None:
    """Entry point of the relay process. ``cfg``: ``link`` (a LinkConfig),
    ``key`` (or ``key_file``, see :func:`~torchrl_teleop.link.keys.resolve_key`),
    ``host``; ``events``: the launcher's queue."""
    watch = Watchdog(stop_event)
    key, _ = resolve_key(cfg.get("key"), cfg.get("key_file"))
    link: LinkConfig = cfg["link"]
    host = cfg.get("host", LOOPBACK)
    sides = {"robot": bind_udp(host, cfg.get("robot_port", 0)), "agent": bind_udp(host, cfg.get("agent_port", 0))}
    for s in sides.values():
        s.setblocking(False)
    events.put(("relay", "ready", {side: s.getsockname() for side, s in sides.items()}))
    validators = {"robot": Validator(key, me=RELAY, peer=ROBOT, pin_on_hello=True),
                  "agent": Validator(key, me=RELAY, peer=AGENT, pin_on_hello=True)}
    role = {"robot": ROBOT, "agent": AGENT}
    peers = {"robot": None, "agent": None}
    reported = set()
    shaper = Shaper(link)
    heap: list = []
    order = 0
    lateness = []  # actual release minus intended, per shaped packet (s)
    no_peer = 0
    other = {"robot": "agent", "agent": "robot"}
    by_sock = {s.fileno(): side for side, s in sides.items()}
    try:
        while not watch():
            timeout = 0.05
            if heap:
                timeout = max(0.0, min(timeout, heap[0][0] - now()))
            ready, _, _ = select.select(list(sides.values()), [], [], timeout)
            for s in ready:
                side = by_sock[s.fileno()]
                v = validators[side]
                for _ in range(256):  # then serve the release heap, even under a flood
                    try:
                        raw, addr, _t = recv(s, v)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:
                        break
                    p = v.check(raw, addr)
                    if p is None:
                        if peers[side] is None and side not in reported and (
                                v.dropped["bad_mac"] + v.dropped["foreign_run"]) > 0:
                            reported.add(side)
                            events.put(("relay", "auth_failed", {"side": side, "dropped": dict(v.dropped)}))
                        continue
                    if peers[side] is None:  # the side's handshake: its HELLO, from the address it declares
                        peers[side] = v.address
                        events.put(("relay", "pinned", {"side": side, "address": peers[side]}))
                    if p.kind == HELLO:
                        continue
                    dest = other[side]
                    fwd = readdress(raw, role[dest], key)
                    which = "down" if p.kind == TELEMETRY else "up" if p.kind == COMMAND else None
                    if which is None:  # control packets: at once, unshaped
                        if peers[dest] is None:
                            no_peer += 1
                        else:
                            _send(sides[dest], fwd, peers[dest])
                        continue
                    for t in shaper.schedule(which, p.episode, p.step, p.send_time):
                        order += 1
                        heapq.heappush(heap, (t, order, dest, fwd, which))
            t_now = now()
            while heap and heap[0][0] <= t_now:
                t, _, dest, raw, which = heapq.heappop(heap)
                if peers[dest] is None or not _send(sides[dest], raw, peers[dest]):
                    no_peer += 1
                    continue
                late = now() - t
                lateness.append(late)
                t_now = now()
    except KeyboardInterrupt:
        pass
    finally:
        for s in sides.values():
            s.close()
        events.put(("relay", "final", {
            "counts": shaper.counts,
            "log": shaper.log,
            "dropped_bad": {side: dict(v.dropped) for side, v in validators.items()},
            "in_queue_at_end": len(heap),
            "no_peer": no_peer,
            "release_lateness_s": lateness,
        }))


def _send(sock, raw, addr) -> bool:
    try:
        sock.sendto(raw, addr)
        return True
    except OSError:
        return False
