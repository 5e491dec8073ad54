"""The relay's timing against its link model, and the model against the transforms."""

import math
from dataclasses import replace
import queue
import socket
import threading

import pytest
import torch
from tensordict.nn import TensorDictModuleBase

from torchrl_teleop.link import Direction, LinkConfig, paired_draws
from torchrl_teleop.link._net import Inbox, Sender, bind_udp, now
from torchrl_teleop.link.agent import HoldLast
from torchrl_teleop.link.inprocess import in_process_env
from torchrl_teleop.link.packets import (
    AGENT, COMMAND, RELAY, ROBOT, TELEMETRY, Validator, encode, Packet,
)
from torchrl_teleop.link.relay import Shaper, relay_main

KEY = bytes(range(32))


@pytest.mark.parametrize("scale", [1.0, 0.25, 2.0])
def test_constant_link_releases_half_a_step_before_the_tick(scale):
    link = LinkConfig.named("c-6", time_scale=scale)
    sh = Shaper(link)
    T = 0.04 * scale
    for k in range(20):
        tau = 100.0 + k * T
        (down,) = sh.schedule("down", 0, k, tau)
        (up,) = sh.schedule("up", 0, k, tau)
        assert down == pytest.approx(tau + 2.5 * T, abs=1e-9)
        assert up == pytest.approx(tau + 2.5 * T, abs=1e-9)
        # Consumed at the first tick at or after the release: k + 3, with T/2 to spare both ways.
        assert math.ceil((down - 100.0) / T - 1e-9) == k + 3
    assert sh.counts["down"] == {"received": 20, "forwarded": 20, "lost": 0, "duplicated": 0, "overdue": 0}


def test_random_parts_follow_the_model():
    link = LinkConfig(Direction(3, jitter=3, loss=0.2, blackout=(5, 20)), Direction(2, reorder=0.5, duplicate=0.3),
                      seed=1)
    n = 4000
    down = [link.steps("down", e, k) for e in range(n // 200) for k in range(200)]
    blacked = [k % 20 < 5 for e in range(n // 200) for k in range(200)]
    assert all(d is None for d, b in zip(down, blacked) if b)  # CommInterruption's rule, by send step
    rest = [d for d, b in zip(down, blacked) if not b]
    got = [d for d in rest if d is not None]
    assert set(got) == {3, 4, 5, 6}  # d_o + U{0..xi}
    assert 0.15 < 1 - len(got) / len(rest) < 0.25  # loss 0.2
    up = [link.steps("up", 0, k) for k in range(n)]
    assert set(up) == {2, 3} and 0.4 < up.count(3) / n < 0.6  # held back one step with probability 0.5
    sh = Shaper(LinkConfig(Direction(1), Direction(1, duplicate=0.3), seed=2))
    copies = [len(sh.schedule("up", 0, k, 0.0)) for k in range(2000)]
    assert set(copies) == {1, 2} and sh.counts["up"]["duplicated"] == copies.count(2)


class _Zero(TensorDictModuleBase):
    in_keys, out_keys = ["observation"], ["action"]

    def forward(self, td):
        td.set("action", torch.zeros(*td.batch_size, 3))
        return td


def _model_ages(link, episodes, steps):
    """The age at every tick from the model's per-packet delays, with the agent's HoldLast."""
    ages = []
    for e in range(episodes):
        arrivals = {}
        for k in range(steps + 1):
            n = link.steps("down", e, k)
            if n is not None:
                arrivals.setdefault(k + n, []).append(k)
        hold, row = HoldLast(), []
        for t in range(steps + 1):
            for k in reversed(arrivals.get(t, [])):  # arrival order within a tick does not matter
                hold.offer(k, ())
            row.append(hold.age(t))
        ages.append(row)
    return torch.tensor(ages)


@pytest.mark.parametrize("name,kw", [("r-6", {}), ("c-6", {"loss": 0.2}), ("r-4", {"loss": 0.3, "blackout": (3, 10)}),
                                     ("c-6", {"trace_ms": [90.0, 250.0, 130.0, 80.0, 170.0, 400.0, 45.0],
                                              "trace_stride": 3})])
def test_paired_draws_are_the_in_process_realisation(name, kw):
    """The relay's per-packet delays, drawn with paired_draws, are those that the
    transforms realise in the in-process evaluation of the same seed and batch."""
    episodes, steps, seed = 4, 40, 3
    base = LinkConfig.named(name, **kw)
    link = replace(base, paired=paired_draws(base, episodes, seed, steps))
    env = in_process_env(base, episodes, seed, history=None, augment=False)
    torch.manual_seed(seed)
    with torch.no_grad():
        td = env.rollout(steps, _Zero(), break_when_any_done=False)
    in_proc = torch.cat([td["observation_age"][:, :1, 0], td["next", "observation_age"][..., 0]], dim=1)
    assert torch.equal(in_proc, _model_ages(link, episodes, steps))


def _relay_thread(link, key=KEY):
    events, stop = queue.Queue(), threading.Event()
    th = threading.Thread(target=relay_main, args=({"link": link, "key": key}, events, stop), daemon=True)
    th.start()
    who, what, ports = events.get(timeout=10)
    assert (who, what) == ("relay", "ready")
    assert ports["robot"][0] == ports["agent"][0] == "127.0.0.1"  # loopback unless a host is given
    return th, events, stop, ports


def test_relay_over_sockets_never_releases_early_and_survives_garbage():
    link = LinkConfig(Direction(2), Direction(1, jitter=2), time_scale=2.0, seed=0)  # T = 80 ms
    T = link.period
    th, events, stop, ports = _relay_thread(link)
    robot, agent = bind_udp(), bind_udp()
    try:
        to_relay_r = Sender(robot, KEY, ROBOT, tuple(ports["robot"]))
        to_relay_a = Sender(agent, KEY, AGENT, tuple(ports["agent"]))
        inbox_a = Inbox(agent, Validator(KEY, me=AGENT, peer=ROBOT, address=ports["agent"]), "robot")
        inbox_r = Inbox(robot, Validator(KEY, me=ROBOT, peer=AGENT, address=ports["robot"]), "agent")
        to_relay_r.hello()
        to_relay_a.hello()
        import time

        time.sleep(0.2)
        garbage = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        other = bytes(range(1, 33))
        for raw in (b"", b"junk", encode(Packet(TELEMETRY, 1, 0, 0, 0.0, (1.0,), ROBOT, RELAY), other),
                    b"TLNK" + bytes(60)):
            garbage.sendto(raw, tuple(ports["robot"]))
            garbage.sendto(raw, tuple(ports["agent"]))
        time.sleep(0.2)
        t0 = now() + 0.1
        sent = []
        for k in range(12):
            tau = t0 + k * T
            while now() < tau:
                time.sleep(0.001)
            sd = to_relay_r.send(TELEMETRY, 0, k, (float(k),))
            su = to_relay_a.send(COMMAND, 0, k, (float(k),))
            sent.append((k, sd, su))
        time.sleep(6 * T)
        down = {p.step: arr for arr, p in inbox_a.take_until(now(), kinds=(TELEMETRY,))}
        up = {p.step: arr for arr, p in inbox_r.take_until(now(), kinds=(COMMAND,))}
    finally:
        stop.set()
        th.join(timeout=5)
    final = None
    while final is None:
        who, what, data = events.get(timeout=5)
        if what == "final":
            final = data
    log = {(w, k): n for (w, e, k, n) in final["log"]}
    assert sorted(down) == list(range(12)) and sorted(up) == list(range(12))
    for k, sd, su in sent:
        # Never before the model's release time (kernel stamps, 1 ms of clock slack).
        assert down[k] >= sd + (log[("down", k)] - 0.5) * T - 1e-3
        assert up[k] >= su + (log[("up", k)] - 0.5) * T - 1e-3
    used = [math.ceil((down[k] - t0) / T - 1e-9) == k + log[("down", k)] for k, _, _ in sent]
    used += [math.ceil((up[k] - t0) / T - 1e-9) == k + log[("up", k)] for k, _, _ in sent]
    assert sum(used) >= 0.9 * len(used)  # the tick the model says (a heavily loaded host may miss a few)
    bad = final["dropped_bad"]
    # From another address than the pinned endpoint's, whatever they hold.
    assert bad["robot"] == {"wrong_address": 4} and bad["agent"] == {"wrong_address": 4}
