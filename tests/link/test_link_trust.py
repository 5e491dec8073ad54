"""A link a robot can trust: an attacker who reads and sends datagrams on loopback changes
nothing, the command watchdog holds zero torque when the link stops, a flood shows in the
counts, and re-offers loop instead of recursing.

Robust on a loaded machine: nothing here asserts a speed; a live comparison is repeated
when the host missed the link's ticks (``on_model_steps``)."""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
import random
import signal
import socket
import struct
import threading
import time
import zlib

import numpy as np
import pytest
import torch

from torchrl_teleop.link import Direction, LinkConfig, run_live
from torchrl_teleop.link._net import Inbox, bind_udp, hello_of
from torchrl_teleop.link.agent import MAX_REOFFERS, Reoffered, run_offers
from torchrl_teleop.link.inprocess import in_process_env, in_process_evaluate
from torchrl_teleop.link.keys import new_key, write_key_file
from torchrl_teleop.link.launcher import handshake_error
from torchrl_teleop.link.packets import (
    AGENT, EPISODE, HEADER_SIZE, HELLO, MAC_SIZE, RELAY, ROBOT, Packet, Validator, encode,
)
from torchrl_teleop.link.relay import relay_main


# ------------------------------------------------------------------ the attacker
class Attacker(threading.Thread):
    """Reads every UDP datagram of the link on loopback (a raw packet socket) and, for
    each, sends: the exact datagram again to its destination and to every port seen
    (replays), the same with a spoofed source address (the relay's own), re-checksummed
    copies with the step set to 2^31-1, the sequence number to 2^64-1 and a NaN or
    one-value payload (CRC-32 recomputed, and a tag under a guessed key), empty episode
    offers, and HELLOs declaring its own address to every port."""

    def __init__(self):
        super().__init__(daemon=True)
        self.sniff = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(0x0800))
        self.sniff.bind(("lo", 0))
        self.sniff.settimeout(0.1)
        self.raw = socket.socket(socket.AF_INET, socket.SOCK_RAW, socket.IPPROTO_RAW)
        self.out = bind_udp()
        self.me = self.out.getsockname()[1]
        self.ports: set = set()
        self.stop = threading.Event()
        self.seen = self.sent = 0
        self.rng = random.Random(0)

    def spoof(self, src, dst, payload: bytes):
        udp = struct.pack("!HHHH", src[1], dst[1], 8 + len(payload), 0) + payload
        ip = struct.pack("!BBHHHBBH4s4s", 0x45, 0, 20 + len(udp), 0, 0, 64, socket.IPPROTO_UDP, 0,
                         socket.inet_aton(src[0]), socket.inet_aton(dst[0]))
        self.raw.sendto(ip + udp, (dst[0], 0))

    def send(self, raw, port):
        try:
            self.out.sendto(raw, ("127.0.0.1", port))
            self.sent += 1
        except OSError:
            pass

    def variants(self, raw: bytes):
        body = bytearray(raw[:-MAC_SIZE])
        if len(body) < HEADER_SIZE:
            return []
        out = []
        for field, fmt, value in ((32, "!i", 2**31 - 1), (20, "!Q", 2**64 - 1)):
            b = bytearray(body)
            struct.pack_into(fmt, b, field, value)
            out.append(bytes(b))
        if len(body) > HEADER_SIZE:
            b = bytearray(body)
            struct.pack_into("!f", b, HEADER_SIZE, float("nan"))
            out.append(bytes(b))
            short = bytearray(body[:HEADER_SIZE + 4])
            struct.pack_into("!H", short, 8, 1)
            out.append(bytes(short))
        empty = bytearray(body[:HEADER_SIZE])
        empty[5] = EPISODE
        struct.pack_into("!H", empty, 8, 0)
        out.append(bytes(empty))
        tagged = []
        for b in out:
            tagged.append(b + struct.pack("!I", zlib.crc32(b)) + bytes(MAC_SIZE - 4))  # re-checksummed
            tagged.append(b + self.rng.randbytes(MAC_SIZE))  # a guessed tag
        return tagged

    def run(self):
        while not self.stop.is_set():
            try:
                frame, info = self.sniff.recvfrom(65536)
            except socket.timeout:
                continue
            except OSError:
                break
            if info[2] == socket.PACKET_OUTGOING:
                continue  # loopback shows each frame twice
            ip = frame[14:]
            if len(ip) < 28 or ip[9] != socket.IPPROTO_UDP:
                continue
            ihl = (ip[0] & 0x0F) * 4
            sport, dport = struct.unpack("!HH", ip[ihl:ihl + 4])
            data = ip[ihl + 8:]
            if not data.startswith(b"TLNK") or self.me in (sport, dport):
                continue
            self.seen += 1
            self.ports |= {sport, dport}
            if self.seen % 2:
                continue  # every other datagram: the attack stays well below a flood
            for port in sorted(self.ports):
                self.send(data, port)  # exact replays, to everyone
                self.send(encode(Packet(HELLO, 1, 0, 0, 0.0, hello_of(self.out), ROBOT, RELAY), new_key()),
                          port)
            self.spoof(("127.0.0.1", sport), ("127.0.0.1", dport), data)  # a replay from the sender's address
            for v in self.variants(data):
                self.send(v, dport)
                self.spoof(("127.0.0.1", sport), ("127.0.0.1", dport), v)

    def close(self):
        self.stop.set()
        self.join(timeout=5)
        for s in (self.sniff, self.raw, self.out):
            s.close()


def _can_sniff() -> bool:
    try:
        socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(0x0800)).close()
        socket.socket(socket.AF_INET, socket.SOCK_RAW, socket.IPPROTO_RAW).close()
        return True
    except (OSError, AttributeError):
        return False


def _outcomes(res):
    return [(e["success"], e["steps"]) for e in res["per_episode"]]


def _on_model(res) -> bool:
    return all(e["on_model_steps"] == e["steps"] for e in res["per_episode"])


@pytest.mark.skipif(not _can_sniff(), reason="reading loopback needs a raw packet socket (CAP_NET_RAW)")
def test_an_attacker_on_loopback_changes_no_outcome_and_breaks_no_process():
    """The predictive controller over c-6, 3 episodes: with an attacker reading every
    datagram and replaying, re-checksumming, forging and spoofing, every episode ends as it
    does without one (and as in process), no process crashes or hangs, the attack is in the
    counts, and the watchdog never fires."""
    # Four times slower than real time: the attacker shares the host's cores with the three processes
    # and, under pytest-xdist, with another worker's tests.
    link = LinkConfig.named("c-6", time_scale=4.0)
    ref = in_process_evaluate("predictive", link, episodes=3, seed=0)
    tries = []
    for attempt in range(3):
        attacker = Attacker()
        attacker.start()
        try:
            res = run_live("predictive", link, episodes=3, seed=0, timeout_s=400)
        finally:
            attacker.close()
        tries.append([(e["on_model_steps"], e["steps"]) for e in res["per_episode"]])
        if _on_model(res):
            break
    else:
        pytest.fail(f"the host missed the link's ticks in every attacked run; cannot compare outcomes: {tries}")
    assert attacker.seen > 100 and attacker.sent > 1000
    assert _outcomes(res) == [(e["success"], e["steps"]) for e in ref["per_episode"]]
    assert res["watchdog"]["steps"] == 0
    dropped = {}
    for d in ("downlink", "uplink"):
        for where in res[d]["dropped_bad"].values():
            for k, v in where.items():
                dropped[k] = dropped.get(k, 0) + v
    assert dropped.get("wrong_address", 0) > 100  # from the attacker's own socket
    assert dropped.get("replayed", 0) > 10 and dropped.get("bad_mac", 0) > 10  # spoofed from the sender's address
    assert mp.active_children() == []


# ------------------------------------------------------------------ keys
def _relay(key):
    """A c-4 relay in a thread: ``(events, stop, thread, ports)``; set ``stop`` and join to end it."""
    events, stop = queue.Queue(), threading.Event()
    th = threading.Thread(target=relay_main, args=({"link": LinkConfig.named("c-4"), "key": key}, events, stop),
                          daemon=True)
    th.start()
    _, _, ports = events.get(timeout=10)
    return events, stop, th, ports


def test_a_wrong_key_is_reported_by_the_relay_at_the_handshake():
    key = new_key()
    events, stop, th, ports = _relay(key)
    s = bind_udp()
    try:
        wrong = new_key()
        s.sendto(encode(Packet(HELLO, 1, 0, 0, 0.0, hello_of(s), AGENT, RELAY), wrong), tuple(ports["agent"]))
        who, what, data = events.get(timeout=10)
        assert (who, what, data["side"]) == ("relay", "auth_failed", "agent")
        assert data["dropped"] == {"foreign_run": 1}
        msg = handshake_error("agent", data["dropped"], "the key file /k")
        assert "the agent holds another key than the relay" in msg and "/k" in msg
        # The right key pins the agent's address; the same HELLO from elsewhere is then refused.
        s.sendto(encode(Packet(HELLO, 2, 0, 0, 0.0, hello_of(s), AGENT, RELAY), key), tuple(ports["agent"]))
        who, what, data = events.get(timeout=10)
        assert (what, tuple(data["address"])) == ("pinned", s.getsockname())
    finally:
        stop.set()
        th.join(timeout=5)
        s.close()


def test_a_hello_from_another_address_than_it_declares_pins_nothing():
    key = new_key()
    events, stop, th, ports = _relay(key)
    victim, thief = bind_udp(), bind_udp()
    try:
        # A captured HELLO of the robot, replayed from another socket first.
        hello = encode(Packet(HELLO, 1, 0, 0, 0.0, hello_of(victim), ROBOT, RELAY), key)
        thief.sendto(hello, tuple(ports["robot"]))
        victim.sendto(hello, tuple(ports["robot"]))
        who, what, data = events.get(timeout=10)
        assert what == "pinned" and tuple(data["address"]) == victim.getsockname()
    finally:
        stop.set()
        th.join(timeout=5)
        victim.close()
        thief.close()
    while True:
        who, what, data = events.get(timeout=5)
        if what == "final":
            break
    assert data["dropped_bad"]["robot"] == {"unpinned": 1}


def test_run_live_refuses_a_bad_key_file_before_starting(tmp_path):
    bad = tmp_path / "link.key"
    bad.write_text("0123")
    with pytest.raises(ValueError, match=f"the key file {bad} does not hold a link key"):
        run_live("zero", LinkConfig.named("c-4"), episodes=1, max_steps=5, key_file=bad)
    with pytest.raises(ValueError, match="cannot be read"):
        run_live("zero", LinkConfig.named("c-4"), episodes=1, max_steps=5, key_file=tmp_path / "none")
    assert mp.active_children() == []


def test_run_live_with_a_key_file():
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "link.key")
        write_key_file(path, new_key())
        res = run_live("zero", LinkConfig.named("c-4", time_scale=0.5), episodes=1, max_steps=8, key_file=path)
    assert res["episodes"] == 1 and res["uplink"]["sent"] > 0


# ------------------------------------------------------------------ the watchdog
def test_relay_stopped_for_5_s_the_watchdog_holds_zero_torque():
    """SIGSTOP on the relay for 5 s mid-episode: the robot applies zero torque (counted per
    episode, flagged in the summary) and never a command older than the watchdog's limit."""
    link = LinkConfig.named("c-6")
    done, first_over = threading.Event(), threading.Event()
    stopped = []

    def pause_relay():
        # Two seconds into episode 1 (zero torque: 250 steps, 10 s), so the 5 s fall inside it.
        if not first_over.wait(300) or done.wait(2.0):
            return
        relay = {p.name: p for p in mp.active_children()}["teleop-relay"]  # the launcher's, started here
        os.kill(relay.pid, signal.SIGSTOP)
        stopped.append(time.monotonic())
        time.sleep(5)
        os.kill(relay.pid, signal.SIGCONT)

    th = threading.Thread(target=pause_relay, daemon=True)
    th.start()
    try:
        res = run_live("zero", link, episodes=2, seed=0, record=True, timeout_s=400,
                       progress=lambda rec: first_over.set())
    finally:
        done.set()
        th.join(timeout=10)
    assert stopped, "the relay was never stopped"
    limit = link.command_limit
    assert res["watchdog"]["command_limit_steps"] == limit == 6
    assert res["watchdog"]["steps"] > 5 / link.period - 2 * limit  # most of the 5 s: about 125 ticks
    flagged = [e for e in res["per_episode"] if e["watchdog"]]
    assert [e["episode"] for e in flagged] == res["watchdog"]["episodes"] == [1]
    assert sum(e["watchdog_steps"] for e in flagged) == res["watchdog"]["steps"]
    for rec in res["episodes_log"]["robot"]:
        assert rec["oldest_command_applied"] <= limit
        for t, (lag, dog, applied) in enumerate(zip(rec["lags"], rec["watchdog"], rec["applied"])):
            age = t + 1 if lag is None else lag
            assert dog == (age > limit), (rec["episode"], t)
            if dog:
                assert applied == [0.0, 0.0, 0.0]


def test_the_in_process_twin_applies_the_watchdog_as_the_live_robot():
    """An uplink blacked out 8 of every 40 steps holds a command 3 + 8 steps old, past the
    limit of 3 + 3: the live robot and the in-process twin apply the same commands, zero
    torque included, tick for tick over the ticks the link kept, and count the same
    watchdog steps."""
    link = LinkConfig(Direction(3), Direction(3, blackout=(8, 40)), time_scale=4.0, name="c-6 uplink blackout")
    steps, seed = 50, 0
    from torchrl_teleop.policies import pretrained

    env = in_process_env(link, 1, seed, history=6)
    torch.manual_seed(seed)
    with torch.no_grad():
        td = env.rollout(steps, pretrained.load("bsac_d6").actor, break_when_any_done=False)
    ref = td["next", "applied_action"][0].numpy()
    ref_dog = td["next", "watchdog"][0, :, 0].numpy()
    assert ref_dog.sum() > 0 and not ref[ref_dog].any()
    for _ in range(3):
        res = run_live("bsac_d6", link, episodes=1, seed=seed, max_steps=steps, record=True, timeout_s=300)
        rec = res["episodes_log"]["robot"][0]
        kept = res["per_episode"][0]["on_model_steps"]
        if kept == len(rec["applied"]):
            break
    else:
        pytest.fail("the host missed the link's ticks in every run")
    live = np.array(rec["applied"])
    assert np.isclose(live, ref[: len(live)], rtol=0, atol=1e-6).all()
    assert rec["watchdog"] == ref_dog[: len(live)].tolist()
    twin = in_process_evaluate("bsac_d6", link, episodes=1, seed=seed, max_steps=steps)
    assert twin["per_episode"][0]["watchdog_steps"] == res["per_episode"][0]["watchdog_steps"] > 0


# ------------------------------------------------------------------ floods and re-offers
def test_a_full_receive_queue_is_counted():
    """Datagrams the kernel drops because the receive queue is full are in the counts."""
    key = new_key()
    sock = bind_udp(rcvbuf=4096)
    flood = bind_udp()
    n = 2000
    try:
        for i in range(n):
            flood.sendto(b"TLNK" + bytes(60), sock.getsockname())
        v = Validator(key, me=ROBOT, peer=AGENT)
        inbox = Inbox(sock, v, "agent")
        # The kernel's count travels with the next datagram queued after the drops.
        deadline = time.time() + 30
        while v.dropped["rx_overflow"] == 0 and time.time() < deadline:
            time.sleep(0.05)
            flood.sendto(b"TLNK" + bytes(60), sock.getsockname())
            n += 1
        time.sleep(0.2)
        inbox.close()
    finally:
        sock.close()
        flood.close()
    read = sum(c for k, c in v.dropped.items() if k != "rx_overflow")
    assert v.dropped["rx_overflow"] > 1000
    assert v.dropped["rx_overflow"] + read == n  # every datagram sent: read (and dropped as bad) or counted


def test_re_offers_loop_and_are_bounded():
    """Thousands of re-offers of one episode: no recursion, at most MAX_REOFFERS restarts."""
    offers = []

    def always_reoffered(p):
        offers.append(p)
        raise Reoffered(p + 1)

    assert run_offers(0, always_reoffered) is None
    assert len(offers) == MAX_REOFFERS + 1
    left = iter(range(1, 5000))

    def reoffered_4999_times(p):
        nxt = next(left, None)
        if nxt is not None:
            raise Reoffered(nxt)
        return {"offer": p}

    assert run_offers(0, reoffered_4999_times, max_reoffers=10_000) == {"offer": 4999, "reoffers": 4999}
