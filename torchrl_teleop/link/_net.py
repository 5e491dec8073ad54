"""Sockets, the receiving thread and the clock shared by the three processes.

Example:
    >>> from torchrl_teleop.link._net import quantiles
    >>> q = quantiles([3, 1, 2, 4, 5])
    >>> q["p50"], q["max"], q["n"]
    (3.0, 5, 5)
"""

from __future__ import annotations

import os
import socket
import struct
import threading
import time
from collections import deque

from .packets import HELLO, RELAY, Packet, Validator, encode, hello_payload

LOOPBACK = "127.0.0.1"
now = time.monotonic
#: Linux's SO_TIMESTAMPNS (= SCM_TIMESTAMPNS): the kernel stamps each datagram's arrival.
_SO_TIMESTAMPNS = 35
#: Linux's SO_RXQ_OVFL: each datagram carries the count of datagrams the kernel dropped
#: on the socket so far because its receive queue was full.
_SO_RXQ_OVFL = 40
_ANC_SPACE = socket.CMSG_SPACE(16) + socket.CMSG_SPACE(4)


def bind_udp(host: str = LOOPBACK, port: int = 0, rcvbuf: int = 1 << 20) -> socket.socket:
    """A UDP socket bound to ``host:port`` (loopback and a free port by default)
    that counts the datagrams its full receive queue drops (:func:`recv`)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    try:
        s.setsockopt(socket.SOL_SOCKET, _SO_RXQ_OVFL, 1)
    except OSError:
        pass  # not Linux: overflows are not counted
    s.bind((host, port))
    return s


def recv(sock: socket.socket, validator: Validator):
    """One datagram: ``(raw, sender address, arrival time on the monotonic clock)``.
    The arrival time is the kernel's receive stamp where there is one (so a
    receiver that was descheduled still sees when the datagram came), else the
    time it was read. The kernel's count of datagrams dropped for a full
    receive queue is written to ``validator.dropped["rx_overflow"]``."""
    raw, anc, _, addr = sock.recvmsg(65536, _ANC_SPACE)
    t_mono, t_real = now(), time.time()
    t = t_mono
    for level, kind, data in anc:
        if level != socket.SOL_SOCKET:
            continue
        if kind == _SO_TIMESTAMPNS and len(data) >= 16:
            sec, nsec = struct.unpack("qq", data[:16])
            t = min(t_mono - (t_real - (sec + nsec * 1e-9)), t_mono)
        elif kind == _SO_RXQ_OVFL and len(data) >= 4:
            (n,) = struct.unpack("I", data[:4])
            if n > validator.dropped.get("rx_overflow", 0):
                validator.dropped["rx_overflow"] = n
    return raw, addr, t


def hello_of(sock: socket.socket) -> tuple:
    """The HELLO payload declaring the address ``sock`` is bound to
    (:func:`~torchrl_teleop.link.packets.hello_payload`): the relay pins the
    sender to the address its authenticated HELLO declares."""
    return hello_payload(sock.getsockname()[:2])


class Sender:
    """Stamps, authenticates and sends the packets of one endpoint (``origin``)
    to the relay: its sequence numbers and the counts per kind."""

    def __init__(self, sock: socket.socket, key: bytes, origin: int, dest):
        self.sock, self.key, self.origin, self.dest = sock, key, origin, dest
        self.seq = 0
        self.sent: dict = {}

    def hello(self) -> float:
        """Sends a HELLO declaring this endpoint's address (see :func:`hello_of`)."""
        return self.send(HELLO, 0, 0, hello_of(self.sock))

    def send(self, kind: int, episode: int, step: int, payload=(), send_time: float | None = None) -> float:
        self.seq += 1
        t = now() if send_time is None else send_time
        raw = encode(Packet(kind, self.seq, episode, step, t, tuple(payload), self.origin, RELAY), self.key)
        try:
            self.sock.sendto(raw, self.dest)
        except OSError:
            pass  # a full buffer or a vanished peer is a lost packet
        self.sent[kind] = self.sent.get(kind, 0) + 1
        return t


class Inbox:
    """A thread that receives datagrams as they come, stamps their arrival time
    (``time.monotonic()``), validates them and queues the good ones.

    The owner takes the packets that arrived by a tick with :meth:`take_until`
    (arrival-time order), so a packet that arrives just after the tick waits
    for the next one even if the owner reads late.
    """

    def __init__(self, sock: socket.socket, validator: Validator, stream: str):
        self.sock, self.validator, self.stream = sock, validator, stream
        self.queue: deque = deque()
        self.cond = threading.Condition()
        self.closed = False
        self.sock.settimeout(0.1)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
            self.kernel_stamps = True
        except OSError:
            self.kernel_stamps = False
        self.thread = threading.Thread(target=self._run, name=f"inbox-{stream}", daemon=True)
        self.thread.start()

    def _run(self):
        while not self.closed:
            try:
                raw, addr, t = recv(self.sock, self.validator)
            except socket.timeout:
                continue
            except OSError:
                break
            p = self.validator.check(raw, addr)
            if p is None:
                continue
            with self.cond:
                self.queue.append((t, p))
                self.cond.notify_all()

    def take_until(self, t: float, kinds=None) -> list[tuple[float, Packet]]:
        """The packets (of ``kinds``, all if None) that arrived at or before ``t``, removed."""
        out, keep = [], deque()
        with self.cond:
            while self.queue:
                arr, p = self.queue.popleft()
                if arr <= t and (kinds is None or p.kind in kinds):
                    out.append((arr, p))
                else:
                    keep.append((arr, p))
            self.queue = keep
        return out

    def wait(self, timeout: float) -> None:
        """Sleeps up to ``timeout`` seconds, waking early when a packet comes."""
        if timeout <= 0:
            return
        with self.cond:
            self.cond.wait(timeout)

    def close(self):
        self.closed = True
        self.thread.join(timeout=1.0)


def sleep_until(t: float) -> float:
    """Sleeps until ``time.monotonic() >= t``; returns the wake time."""
    while True:
        dt = t - now()
        if dt <= 0:
            return now()
        time.sleep(dt)


class Watchdog:
    """True once the run should end: the launcher's stop event, or the launcher gone."""

    def __init__(self, stop_event):
        self.stop_event = stop_event
        self.ppid = os.getppid()

    def __call__(self) -> bool:
        return self.stop_event.is_set() or os.getppid() != self.ppid


def quantiles(values, qs=(0.05, 0.5, 0.95, 0.99)) -> dict:
    """``{"p5": .., "p50": .., ...}`` (linear interpolation), plus min, max, mean and n."""
    v = sorted(values)
    if not v:
        return {"n": 0}
    out = {"n": len(v), "min": v[0], "max": v[-1], "mean": sum(v) / len(v)}
    for q in qs:
        x = q * (len(v) - 1)
        lo = int(x)
        hi = min(lo + 1, len(v) - 1)
        out[f"p{round(q * 100):d}"] = v[lo] + (v[hi] - v[lo]) * (x - lo)
    return out
