"""The live link's wire format: round trips, and every malformed datagram dropped and counted."""

import random
import struct
import zlib

import pytest

from torchrl_teleop.link.packets import (
    ACK, COMMAND, DROP_REASONS, HEADER_SIZE, KINDS, MAGIC, TELEMETRY, VERSION, Packet, Validator, decode, encode,
)


def _packet(**kw):
    base = dict(kind=TELEMETRY, token=123456789, seq=1, episode=4, step=17, send_time=1234.5678901,
                payload=tuple(float(i) / 8 for i in range(37)))
    base.update(kw)
    return Packet(**base)


def _recrc(body: bytes) -> bytes:
    return body + struct.pack("!I", zlib.crc32(body))


def test_round_trip_keeps_every_field():
    for kind in KINDS:
        p = _packet(kind=kind, seq=2**63 + 5, episode=2**32 - 1, step=-3)
        q, reason = decode(encode(p))
        assert reason is None
        assert q == p  # float64 send time and float32-exact payload survive


def test_payload_is_float32():
    p = _packet(payload=(0.1, -1e-3, 3.0))
    q, _ = decode(encode(p))
    assert q.payload == tuple(struct.unpack("!3f", struct.pack("!3f", 0.1, -1e-3, 3.0)))
    assert len(encode(p)) == HEADER_SIZE + 3 * 4 + 4


@pytest.mark.parametrize("reason", DROP_REASONS)
def test_every_malformed_kind_is_dropped_and_counted(reason):
    good = encode(_packet())
    v = Validator(token=123456789)
    if reason == "truncated":
        bad = [good[:10], good[:HEADER_SIZE + 3], good[:-1], b""]
    elif reason == "bad_magic":
        bad = [b"XXXX" + good[4:]]
    elif reason == "bad_version":
        body = bytearray(good[:-4])
        body[4] = VERSION + 1
        bad = [_recrc(bytes(body))]
    elif reason == "foreign_token":
        bad = [encode(_packet(token=987654321))]
    elif reason == "bad_checksum":
        flipped = bytearray(good)
        flipped[HEADER_SIZE + 5] ^= 0x01  # one bit of the payload
        bad = [bytes(flipped), good[:-4] + b"\x00\x00\x00\x00"]
    elif reason == "bad_kind":
        body = bytearray(good[:-4])
        body[5] = 200
        bad = [_recrc(bytes(body))]
    elif reason == "bad_length":
        bad = [good + b"\x00", _recrc(good[:-4] + b"\x00\x00\x00\x00")]
    elif reason == "replayed":
        assert v.check(good) is not None
        bad = [good, good]
    for raw in bad:
        assert v.check(raw) is None
    assert dict(v.dropped) == {reason: len(bad)}
    assert v.dropped_total == len(bad)


def test_replay_window_accepts_reordering_but_not_duplicates():
    v = Validator(token=1, window=8)
    raws = {s: encode(_packet(token=1, seq=s)) for s in range(1, 30)}
    for s in (5, 3, 4, 1, 2, 10):
        assert v.check(raws[s]) is not None, s  # out of order but new: accepted
    assert v.check(raws[3]) is None  # a duplicate
    for s in range(11, 30):
        assert v.check(raws[s]) is not None
    assert v.check(raws[6]) is None  # older than the window: cannot be told from a replay
    assert dict(v.dropped) == {"replayed": 2}
    # Streams are tracked apart: the same sequence number from the other side is new.
    assert v.check(encode(_packet(token=1, seq=3, kind=ACK)), stream="agent") is not None


def test_garbage_never_raises():
    rng = random.Random(0)
    v = Validator(token=5)
    good = encode(_packet(token=5, kind=COMMAND, payload=(0.1, 0.2, 0.3)))
    for i in range(3000):
        n = rng.choice([0, 1, 4, 39, 40, 44, 56, 60, 200])
        raw = bytes(rng.getrandbits(8) for _ in range(n))
        if i % 3 == 0 and n >= 8:
            raw = MAGIC + bytes([VERSION]) + raw[5:]
        if i % 5 == 0:  # mutate a good packet
            b = bytearray(good)
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
            raw = bytes(b)
        assert v.check(raw) is None
    assert v.dropped_total == 3000
    assert set(v.dropped) <= set(DROP_REASONS)
    assert v.accepted == 0


def test_decode_never_raises_on_non_bytes():
    for raw in (None, 5, "text", memoryview(b"abc")):
        p, reason = decode(raw)
        assert p is None and reason == "truncated"
