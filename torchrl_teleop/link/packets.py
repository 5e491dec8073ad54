"""The wire format of the live link: small, versioned, authenticated UDP datagrams.

Every datagram is one packet::

    offset size  field
    0      4     magic b"TLNK"
    4      1     version (2)
    5      1     kind (TELEMETRY, COMMAND, EPISODE, ACK, END, HELLO, BYE)
    6      1     origin: the endpoint whose packet it is (ROBOT or AGENT)
    7      1     destination of this hop (RELAY, ROBOT or AGENT)
    8      2     n, the payload length in float32 values
    10     2     reserved (0)
    12     8     run id (unsigned 64-bit, derived from the run's key: :func:`run_id`)
    20     8     sequence number (unsigned 64-bit, strictly increasing per origin)
    28     4     episode index (unsigned 32-bit)
    32     4     step index (signed 32-bit): the control step the packet belongs to
    36     8     send time (float64 seconds, the origin's ``time.monotonic()``)
    44     4n    payload, n float32 values
    44+4n  16    MAC: keyed BLAKE2b-128 of the bytes before it, under the run's key

All fields are big-endian (network order). The key (32 random bytes, made
per run, see :mod:`~torchrl_teleop.link.keys`) never goes on the wire; the run
id is public (a cheap filter for datagrams of another run). An endpoint sends
to the relay (destination RELAY); the relay checks the MAC, writes the next
hop's destination and authenticates the datagram again, so a datagram captured
on one hop is refused on any other and only the relay can deliver to an
endpoint.

A receiver checks a datagram with a :class:`Validator`, in this order, and
drops and counts (under the reason) anything that fails: from another address
than the pinned one (``wrong_address``), truncated, of another magic, version
or run (``foreign_run``), of a length that does not match ``n``, with a MAC
that does not verify (``bad_mac``: forged or corrupted; CRC-style
re-checksumming cannot pass it), of an unknown kind, of the wrong origin,
destination or kind for this receiver (``wrong_route``), with a payload of the
wrong size for its kind or a non-finite value (``bad_payload``), or with a
sequence number already accepted from that origin or older than the replay
window (``replayed``). Only an authenticated packet moves the window.
:meth:`Validator.check` never raises.

Why keyed BLAKE2b: it is in the standard library (``hashlib``), one call per
datagram (no HMAC construction needed: BLAKE2's keyed mode is a MAC), and
cheaper than HMAC-SHA256 for short messages; 128-bit tags leave a forger one
chance in 2^128 per try. The link's contents are a simulated robot's state and
torques: their integrity matters, their secrecy does not, so no encryption
(an AEAD such as ChaCha20-Poly1305 would need a package outside the standard
library). ``benchmarks/live_link_ticks.py --auth`` measures the cost per packet.

Example:
    >>> from torchrl_teleop.link.packets import AGENT, RELAY, ROBOT, TELEMETRY, Packet, Validator, encode
    >>> key = bytes(range(32))
    >>> p = Packet(TELEMETRY, seq=1, episode=0, step=3, send_time=12.5, payload=(1.0, 2.0), origin=ROBOT, dest=AGENT)
    >>> raw = encode(p, key)
    >>> len(raw)
    68
    >>> v = Validator(key, me=AGENT, peer=ROBOT)
    >>> q = v.check(raw)
    >>> q.step, q.payload
    (3, (1.0, 2.0))
    >>> v.check(raw) is None, v.check(raw[:-1]) is None, Validator(bytes(32), me=AGENT, peer=ROBOT).check(raw) is None
    (True, True, True)
    >>> dict(v.dropped)
    {'replayed': 1, 'truncated': 1}
"""

from __future__ import annotations

import functools
import hashlib
import hmac
import math
import socket
import struct
from collections import Counter
from dataclasses import dataclass

__all__ = [
    "ACK", "AGENT", "BYE", "COMMAND", "DROP_REASONS", "END", "EPISODE", "HEADER_SIZE", "HELLO", "KINDS", "MAC_SIZE",
    "KEY_SIZE", "MAGIC", "MAX_PAYLOAD", "ORIGIN_KINDS", "PAYLOAD_SIZES", "Packet", "RELAY", "ROBOT", "ROLES", "TELEMETRY",
    "VERSION", "Validator", "decode", "encode", "hello_address", "hello_payload", "mac", "readdress", "run_id",
]

MAGIC = b"TLNK"
VERSION = 2
TELEMETRY, COMMAND, EPISODE, ACK, END, HELLO, BYE = 1, 2, 3, 4, 5, 6, 7
KINDS = {TELEMETRY: "telemetry", COMMAND: "command", EPISODE: "episode", ACK: "ack", END: "end", HELLO: "hello",
         BYE: "bye"}
ROBOT, RELAY, AGENT = 1, 2, 3
ROLES = {ROBOT: "robot", RELAY: "relay", AGENT: "agent"}
#: The kinds each endpoint sends.
ORIGIN_KINDS = {ROBOT: frozenset({TELEMETRY, EPISODE, END, HELLO, BYE}), AGENT: frozenset({COMMAND, ACK, HELLO})}
#: The payload length (float32 values) of each kind; None: the receiver's own (telemetry, commands).
PAYLOAD_SIZES = {TELEMETRY: None, COMMAND: None, EPISODE: 3, ACK: 0, END: 2, HELLO: 3, BYE: 0}
#: Why a datagram was dropped, the keys of :attr:`Validator.dropped` (``rx_overflow``: datagrams the
#: kernel dropped because the receive queue was full, read from ``SO_RXQ_OVFL``).
DROP_REASONS = ("wrong_address", "truncated", "bad_magic", "bad_version", "foreign_run", "bad_length", "bad_mac",
                "bad_kind", "wrong_route", "bad_payload", "unpinned", "replayed")

_HEADER = struct.Struct("!4sBBBBHHQQIid")
HEADER_SIZE = _HEADER.size  # 44
MAC_SIZE = 16
KEY_SIZE = 32
#: The largest payload a packet carries (a datagram stays far below the loopback MTU).
MAX_PAYLOAD = 1024
_U64 = 2**64


@dataclass(frozen=True)
class Packet:
    """One decoded packet (see the module docstring for the fields)."""

    kind: int
    seq: int
    episode: int
    step: int
    send_time: float
    payload: tuple = ()
    origin: int = ROBOT
    dest: int = RELAY


def _check_key(key) -> bytes:
    if not isinstance(key, (bytes, bytearray)) or len(key) != KEY_SIZE:
        raise ValueError(f"key must be {KEY_SIZE} bytes (see torchrl_teleop.link.keys), got "
                         f"{type(key).__name__}{' of length ' + str(len(key)) if isinstance(key, (bytes, bytearray)) else ''}")
    return bytes(key)


def mac(key: bytes, body: bytes) -> bytes:
    """The 16-byte keyed BLAKE2b tag of ``body``."""
    return hashlib.blake2b(body, key=key, digest_size=MAC_SIZE).digest()


@functools.lru_cache(maxsize=16)
def run_id(key: bytes) -> int:
    """The public 64-bit id of the run of ``key`` (one-way: it tells nothing of the key)."""
    d = hashlib.blake2b(b"torchrl-teleop run id", key=_check_key(key), digest_size=8).digest()
    return int.from_bytes(d, "big")


def encode(p: Packet, key: bytes) -> bytes:
    """The datagram of ``p`` (its payload as float32), authenticated under ``key``."""
    rid = run_id(key)  # checks the key (once per key)
    n = len(p.payload)
    if n > MAX_PAYLOAD:
        raise ValueError(f"payload of {n} values; at most {MAX_PAYLOAD}")
    if p.origin not in ORIGIN_KINDS or p.dest not in ROLES:
        raise ValueError(f"origin={p.origin!r} must be ROBOT or AGENT and dest={p.dest!r} one of {sorted(ROLES)}")
    body = _HEADER.pack(MAGIC, VERSION, p.kind, p.origin, p.dest, n, 0, rid, p.seq % _U64, p.episode, p.step,
                        p.send_time)
    body += struct.pack(f"!{n}f", *p.payload)
    return body + mac(key, body)


def readdress(raw: bytes, dest: int, key: bytes) -> bytes:
    """``raw`` (an authenticated datagram) for the next hop: destination ``dest``,
    authenticated again (what the relay forwards)."""
    body = raw[:7] + bytes([dest]) + raw[8:-MAC_SIZE]
    return body + mac(key, body)


def decode(raw: bytes, key: bytes) -> tuple[Packet | None, str | None]:
    """``(packet, None)`` for a datagram authenticated under ``key``, else
    ``(None, reason)`` (one of :data:`DROP_REASONS` up to ``bad_kind``; the
    route, payload and replay checks need a :class:`Validator`). Never raises."""
    try:
        if len(raw) < HEADER_SIZE + MAC_SIZE:
            return None, "truncated"
        magic, version, kind, origin, dest, n, _, rid, seq, episode, step, send_time = _HEADER.unpack_from(raw)
        if magic != MAGIC:
            return None, "bad_magic"
        if version != VERSION:
            return None, "bad_version"
        if rid != run_id(key):
            return None, "foreign_run"
        size = HEADER_SIZE + 4 * n + MAC_SIZE
        if len(raw) < size:
            return None, "truncated"
        if len(raw) > size:
            return None, "bad_length"
        if not hmac.compare_digest(mac(key, bytes(raw[: size - MAC_SIZE])), bytes(raw[size - MAC_SIZE: size])):
            return None, "bad_mac"
        if kind not in KINDS:
            return None, "bad_kind"
        payload = struct.unpack_from(f"!{n}f", raw, HEADER_SIZE)
        return Packet(kind, seq, episode, step, send_time, payload, origin, dest), None
    except Exception:  # noqa: BLE001 - a datagram must never break the loop
        return None, "truncated"


def hello_payload(address) -> tuple:
    """A HELLO's payload: the sender's bound ``(host, port)`` as three
    float32-exact values (the IPv4 address's two 16-bit halves, the port)."""
    ip = struct.unpack("!I", socket.inet_aton(address[0]))[0]
    return (float(ip >> 16), float(ip & 0xFFFF), float(address[1]))


def hello_address(payload) -> tuple:
    """The ``(host, port)`` a HELLO's payload declares (see :func:`hello_payload`).

    Example:
        >>> hello_address(hello_payload(("127.0.0.1", 40000)))
        ('127.0.0.1', 40000)
    """
    hi, lo, port = (int(v) & 0xFFFF for v in payload)
    return socket.inet_ntoa(struct.pack("!I", (hi << 16) | lo)), port


def _declares(payload, addr) -> bool:
    """The HELLO's declared address is ``addr`` (a declared ``0.0.0.0``: any host)."""
    try:
        host, port = hello_address(payload)
        return port == int(addr[1]) and host in (addr[0], "0.0.0.0")
    except (ValueError, TypeError, IndexError, OSError):
        return False


class Validator:
    """Decodes and checks the datagrams of one receiver; counts what it drops.

    Args:
        key: the run's 32-byte key.
        me: the receiver's role (ROBOT, RELAY or AGENT): packets addressed to
            another hop are refused.
        peer: the only origin accepted (the robot's validator takes the agent's
            packets, and so on).
        sizes: the payload length of telemetry and commands, ``{kind: n}``
            (other kinds have fixed lengths, :data:`PAYLOAD_SIZES`); a kind not
            given takes any length up to :data:`MAX_PAYLOAD`.
        address: the pinned sender address ``(host, port)`` (None: not yet;
            see :meth:`pin`); a host ``"0.0.0.0"`` matches any host.
        pin_on_hello: while no address is pinned, accept only a HELLO sent
            from the address its payload declares (:func:`hello_address`), and
            pin that address (the relay's handshake); anything else is dropped
            as ``unpinned``, before it can touch the replay window.
        window: how many sequence numbers back a sender's packets are still
            accepted out of order; older ones are counted as replayed.
    """

    def __init__(self, key: bytes, me: int, peer: int, sizes: dict | None = None, address=None,
                 pin_on_hello: bool = False, window: int = 4096):
        self.key = _check_key(key)
        if me not in ROLES or peer not in ORIGIN_KINDS or me == peer:
            raise ValueError(f"me={me!r} must be one of {sorted(ROLES)} and peer={peer!r} another of ROBOT, AGENT")
        self.me, self.peer, self.window = me, peer, int(window)
        self.sizes = {**PAYLOAD_SIZES, **(sizes or {})}
        self.address = None if address is None else (str(address[0]), int(address[1]))
        self.pin_on_hello = bool(pin_on_hello)
        self.dropped: Counter = Counter()
        self.accepted = 0
        self._high = -1
        self._seen: set = set()

    def pin(self, address) -> None:
        """Accepts datagrams from ``address`` only, from now on."""
        self.address = (str(address[0]), int(address[1]))

    def from_pinned(self, addr) -> bool:
        if self.address is None:
            return True
        if addr is None:
            return False
        try:
            host, port = addr[0], addr[1]
        except (TypeError, IndexError):
            return False
        return port == self.address[1] and self.address[0] in (host, "0.0.0.0")

    def check(self, raw: bytes, addr=None) -> Packet | None:
        """The packet of ``raw`` (sent from ``addr``) if it passes every check of
        the module docstring, else None, counted under its reason."""
        if not self.from_pinned(addr):
            self.dropped["wrong_address"] += 1
            return None
        p, reason = decode(raw, self.key)
        if p is None:
            self.dropped[reason] += 1
            return None
        if p.origin != self.peer or p.dest != self.me or p.kind not in ORIGIN_KINDS[self.peer]:
            self.dropped["wrong_route"] += 1
            return None
        want = self.sizes.get(p.kind)
        # float32 values sum far below float64's range: the sum is finite iff every value is
        if (want is not None and len(p.payload) != want) or not math.isfinite(sum(p.payload) + p.send_time):
            self.dropped["bad_payload"] += 1
            return None
        handshake = self.address is None and self.pin_on_hello
        if handshake and (p.kind != HELLO or addr is None or not _declares(p.payload, addr)):
            self.dropped["unpinned"] += 1
            return None
        if p.seq in self._seen or p.seq <= self._high - self.window:
            self.dropped["replayed"] += 1
            return None
        if handshake:
            self.pin(addr)
        self._seen.add(p.seq)
        if p.seq > self._high:
            self._high = p.seq
            if len(self._seen) > 2 * self.window:
                self._seen = {s for s in self._seen if s > self._high - self.window}
        self.accepted += 1
        return p

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())
