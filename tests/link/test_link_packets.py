"""The live link's wire format: round trips, and every malformed, forged, replayed or
misrouted datagram dropped and counted."""

import random
import struct
import zlib

import pytest

from torchrl_teleop.link.keys import KEY_ENV, key_from_text, new_key, resolve_key, write_key_file
from torchrl_teleop.link.packets import (
    ACK, AGENT, COMMAND, DROP_REASONS, END, EPISODE, HEADER_SIZE, HELLO, KINDS, MAC_SIZE, MAGIC, ORIGIN_KINDS, RELAY,
    ROBOT, TELEMETRY, VERSION, Packet, Validator, decode, encode, hello_payload, mac, readdress, run_id,
)

KEY = bytes(range(32))
OTHER = bytes(range(1, 33))


def _packet(**kw):
    base = dict(kind=TELEMETRY, seq=1, episode=4, step=17, send_time=1234.5678901,
                payload=tuple(float(i) / 8 for i in range(37)), origin=ROBOT, dest=AGENT)
    base.update(kw)
    return Packet(**base)


def _agent_side(**kw):
    return Validator(KEY, me=AGENT, peer=ROBOT, **kw)


def _remac(body: bytes, key=KEY) -> bytes:
    return body + mac(key, body)


def test_round_trip_keeps_every_field():
    for kind in KINDS:
        origin = ROBOT if kind in ORIGIN_KINDS[ROBOT] else AGENT
        for dest in (RELAY, AGENT, ROBOT):
            p = _packet(kind=kind, seq=2**63 + 5, episode=2**32 - 1, step=-3, origin=origin, dest=dest)
            q, reason = decode(encode(p, KEY), KEY)
            assert reason is None
            assert q == p  # float64 send time and float32-exact payload survive


def test_payload_is_float32_and_the_tag_is_16_bytes():
    p = _packet(payload=(0.1, -1e-3, 3.0))
    q, _ = decode(encode(p, KEY), KEY)
    assert q.payload == tuple(struct.unpack("!3f", struct.pack("!3f", 0.1, -1e-3, 3.0)))
    assert len(encode(p, KEY)) == HEADER_SIZE + 3 * 4 + MAC_SIZE


def test_the_key_never_goes_on_the_wire():
    key = new_key()
    raw = encode(_packet(), key)
    assert key not in raw and key.hex().encode() not in raw
    assert run_id(key) != run_id(new_key())  # the public run id differs per key


@pytest.mark.parametrize("reason", DROP_REASONS)
def test_every_malformed_kind_is_dropped_and_counted(reason):
    good = encode(_packet(), KEY)
    v = _agent_side(sizes={TELEMETRY: 37}, address=("127.0.0.1", 5000))
    addr = ("127.0.0.1", 5000)
    sent = []  # (raw, from)
    if reason == "wrong_address":
        sent = [(good, ("127.0.0.1", 5001)), (good, ("10.0.0.1", 5000)), (good, None)]
    elif reason == "truncated":
        sent = [(good[:10], addr), (good[:HEADER_SIZE + 3], addr), (good[:-1], addr), (b"", addr)]
    elif reason == "bad_magic":
        sent = [(b"XXXX" + good[4:], addr)]
    elif reason == "bad_version":
        body = bytearray(good[:-MAC_SIZE])
        body[4] = 1  # the checksummed format of before
        sent = [(_remac(bytes(body)), addr)]
    elif reason == "foreign_run":
        sent = [(encode(_packet(), OTHER), addr)]
    elif reason == "bad_length":
        sent = [(good + b"\x00", addr)]
    elif reason == "bad_mac":
        flipped = bytearray(good)
        flipped[HEADER_SIZE + 5] ^= 0x01  # one bit of the payload
        forged_step = bytearray(good[:-MAC_SIZE])
        struct.pack_into("!i", forged_step, 32, 2**31 - 1)  # the step a forger wants held
        crc = bytes(forged_step) + struct.pack("!I", zlib.crc32(bytes(forged_step))) + bytes(MAC_SIZE - 4)
        sent = [(bytes(flipped), addr), (good[:-MAC_SIZE] + bytes(MAC_SIZE), addr), (crc, addr),
                (_remac(bytes(forged_step), OTHER[:16] + KEY[16:]), addr)]
    elif reason == "bad_kind":
        body = bytearray(good[:-MAC_SIZE])
        body[5] = 200
        sent = [(_remac(bytes(body)), addr)]
    elif reason == "wrong_route":
        sent = [(encode(_packet(dest=RELAY), KEY), addr),  # captured on the robot's hop, injected here
                (encode(_packet(kind=COMMAND, origin=AGENT, payload=(0.0,) * 3), KEY), addr),  # reflected back
                (encode(_packet(kind=COMMAND, payload=(0.0,) * 3), KEY), addr)]  # the robot never sends commands
    elif reason == "bad_payload":
        sent = [(encode(_packet(payload=(1.0,)), KEY), addr), (encode(_packet(payload=(float("nan"),) * 37), KEY), addr),
                (encode(_packet(kind=EPISODE, payload=()), KEY), addr),
                (encode(_packet(kind=END, payload=(float("inf"), 1.0)), KEY), addr),
                (encode(_packet(send_time=float("nan")), KEY), addr)]
    elif reason == "unpinned":
        v = Validator(KEY, me=RELAY, peer=ROBOT, pin_on_hello=True)
        hello = encode(_packet(kind=HELLO, dest=RELAY, payload=hello_payload(addr)), KEY)
        sent = [(encode(_packet(dest=RELAY, seq=2), KEY), addr),  # telemetry before the handshake
                (hello, ("127.0.0.1", 5001))]  # a HELLO from another address than it declares
    elif reason == "replayed":
        assert v.check(good, addr) is not None
        sent = [(good, addr), (good, addr)]
    for raw, frm in sent:
        assert v.check(raw, frm) is None
    assert dict(v.dropped) == {reason: len(sent)}
    assert v.dropped_total == len(sent)


def test_replay_window_accepts_reordering_but_not_duplicates():
    v = _agent_side(window=8)
    raws = {s: encode(_packet(seq=s), KEY) for s in range(1, 30)}
    for s in (5, 3, 4, 1, 2, 10):
        assert v.check(raws[s]) is not None, s  # out of order but new: accepted
    assert v.check(raws[3]) is None  # a duplicate
    for s in range(11, 30):
        assert v.check(raws[s]) is not None
    assert v.check(raws[6]) is None  # older than the window: cannot be told from a replay
    assert dict(v.dropped) == {"replayed": 2}


def test_only_authenticated_packets_move_the_replay_window():
    """A forged packet claiming the last sequence number is refused before the window, so
    the sender's next packets are still accepted."""
    v = _agent_side()
    assert v.check(encode(_packet(seq=1), KEY)) is not None
    forged = bytearray(encode(_packet(seq=2**64 - 1), OTHER))
    forged[12:20] = struct.pack("!Q", run_id(KEY))  # the public run id is easy to copy
    assert v.check(bytes(forged)) is None
    for s in range(2, 50):
        assert v.check(encode(_packet(seq=s), KEY)) is not None
    assert dict(v.dropped) == {"bad_mac": 1}


def test_the_relay_readdresses_for_the_next_hop():
    raw = encode(_packet(kind=COMMAND, origin=AGENT, dest=RELAY, payload=(0.1, 0.2, 0.3)), KEY)
    relay = Validator(KEY, me=RELAY, peer=AGENT)
    robot = Validator(KEY, me=ROBOT, peer=AGENT, sizes={COMMAND: 3})
    assert robot.check(raw) is None  # straight from the agent's hop: refused
    assert relay.check(raw) is not None
    p = robot.check(readdress(raw, ROBOT, KEY))
    assert p.payload == decode(raw, KEY)[0].payload and p.dest == ROBOT
    assert robot.check(readdress(raw, ROBOT, OTHER)) is None  # only the key's holder can readdress
    assert dict(robot.dropped) == {"wrong_route": 1, "bad_mac": 1}


def test_garbage_never_raises():
    rng = random.Random(0)
    v = Validator(KEY, me=ROBOT, peer=AGENT, sizes={COMMAND: 3})
    good = encode(_packet(kind=COMMAND, origin=AGENT, dest=ROBOT, payload=(0.1, 0.2, 0.3)), KEY)
    for i in range(3000):
        n = rng.choice([0, 1, 4, 39, 44, 60, 72, 76, 200])
        raw = bytes(rng.getrandbits(8) for _ in range(n))
        if i % 3 == 0 and n >= 20:
            raw = MAGIC + bytes([VERSION]) + raw[5:12] + struct.pack("!Q", run_id(KEY)) + raw[20:]
        if i % 5 == 0:  # mutate a good packet
            b = bytearray(good)
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
            raw = bytes(b)
        assert v.check(raw, ("127.0.0.1", rng.randrange(65536))) is None
    assert v.dropped_total == 3000
    assert set(v.dropped) <= set(DROP_REASONS)
    assert v.accepted == 0


def test_decode_never_raises_on_non_bytes():
    for raw in (None, 5, "text", memoryview(b"abc")):
        p, reason = decode(raw, KEY)
        assert p is None and reason == "truncated"


def test_a_missing_or_malformed_key_names_where_it_was_looked_for(tmp_path):
    with pytest.raises(ValueError, match=rf"no key file given, and \${KEY_ENV} is not set"):
        resolve_key(environ={})
    missing = tmp_path / "none.key"
    with pytest.raises(ValueError, match=f"the key file {missing} cannot be read"):
        resolve_key(key_file=missing, environ={})
    bad = tmp_path / "bad.key"
    bad.write_text("not hex\n")
    with pytest.raises(ValueError, match=f"the key file {bad} does not hold a link key: expected 64 hex digits"):
        resolve_key(key_file=bad, environ={})
    bad.write_bytes(b"\xff" * 64)
    with pytest.raises(ValueError, match="it is not text"):
        resolve_key(key_file=bad, environ={})
    with pytest.raises(ValueError, match=rf"\${KEY_ENV} does not hold a link key"):
        resolve_key(environ={KEY_ENV: "ab" * 31})
    key = new_key()
    assert resolve_key(environ={KEY_ENV: key.hex().upper()}) == (key, f"${KEY_ENV}")
    good = tmp_path / "link.key"
    write_key_file(good, key)
    assert resolve_key(key_file=good, environ={KEY_ENV: new_key().hex()})[0] == key  # the file first
    assert key_from_text(f"  {key.hex()}\n", "x") == key
    with pytest.raises(ValueError, match="key must be 32 bytes"):
        Validator(b"short", me=ROBOT, peer=AGENT)
    with pytest.raises(ValueError, match="peer="):
        Validator(KEY, me=ROBOT, peer=ROBOT)


def test_the_handshake_pins_the_declared_address_and_a_stolen_hello_pins_nothing():
    v = Validator(KEY, me=RELAY, peer=ROBOT, pin_on_hello=True)
    hello = encode(_packet(kind=HELLO, dest=RELAY, payload=hello_payload(("127.0.0.1", 4000))), KEY)
    assert v.check(hello, ("127.0.0.1", 4001)) is None  # replayed first from elsewhere: refused, unseen
    assert v.check(hello, ("127.0.0.1", 4000)) is not None and v.address == ("127.0.0.1", 4000)
    assert v.check(encode(_packet(dest=RELAY, seq=2), KEY), ("127.0.0.1", 4000)) is not None
    assert v.check(encode(_packet(dest=RELAY, seq=3), KEY), ("127.0.0.1", 4001)) is None
    assert dict(v.dropped) == {"unpinned": 1, "wrong_address": 1}


def test_hello_and_ack_lengths_are_checked():
    v = Validator(KEY, me=RELAY, peer=AGENT)
    assert v.check(encode(_packet(kind=HELLO, origin=AGENT, dest=RELAY, payload=(1.0, 2.0, 3.0)), KEY)) is not None
    assert v.check(encode(_packet(kind=ACK, origin=AGENT, dest=RELAY, seq=2, payload=(1.0,)), KEY)) is None
    assert dict(v.dropped) == {"bad_payload": 1}
