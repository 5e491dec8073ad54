"""How well this host keeps the live link's ticks, and whether ``on_model_steps`` says where a
live episode parts from the in-process one.

For each time scale, runs one live episode of the shipped c-6 policy over a constant c-6 link
(``run_live``, three processes on loopback) several times, and compares the commands the robot
applied with the in-process stack's rollout from the same initial state. Prints a markdown
table per run: the episode's length, ``on_model_steps`` (the ticks every packet was used at the
model's tick, from the packets' ticks alone), the first tick whose applied command differs, and
whether the commands agree on every tick before ``on_model_steps``, and how late the agent
sent and the relay released (wall-clock ms; the two share the margin). A small time scale leaves
the processes a small margin (half a step: 20 ms x the time scale), so the host misses ticks
there and the two runs part; the diagnostic should put the first difference exactly at
``on_model_steps``.

    python benchmarks/live_link_ticks.py [--time-scales 0.15,0.5,4] [--runs 4] [--steps 50]
    python benchmarks/live_link_ticks.py --auth     # only the cost of authentication per packet

``--auth`` (also printed before the live runs) times, per packet, what a sender and a
receiver spend on the wire format: the checksummed format of before (CRC-32, no key:
reimplemented here as the baseline), the link's keyed BLAKE2b-128 (``packets.encode`` and
``Validator.check``, with the relay's re-addressing for the next hop), and HMAC-SHA256 in its
place, for a command (3 values) and a telemetry packet (37). Compare only the ratios of one run
(same CPU, same load).
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from torchrl_teleop.files import cpu_model


def in_process_commands(link, steps: int, seed: int) -> np.ndarray:
    from torchrl_teleop.policies import pretrained
    from torchrl_teleop.link.inprocess import in_process_env

    env = in_process_env(link, 1, seed, history=6)
    torch.manual_seed(seed)
    with torch.no_grad():
        td = env.rollout(steps, pretrained.load("bsac_d6").actor, break_when_any_done=False)
    return td["next", "applied_action"][0].numpy()


def auth_costs(n: int = 20000, repeats: int = 5) -> list[dict]:
    """Microseconds per packet (best of ``repeats`` runs of ``n``) to encode and to check one."""
    import hashlib
    import hmac
    import struct
    import time
    import zlib

    from torchrl_teleop.link.packets import (
        AGENT, COMMAND, RELAY, ROBOT, TELEMETRY, Packet, Validator, decode, encode, readdress,
    )

    key = bytes(range(32))
    header_v1 = struct.Struct("!4sBBHQQIid")

    def v1_encode(seq, payload):
        body = header_v1.pack(b"TLNK", 1, COMMAND, len(payload), 7, seq, 0, 5, 1.5)
        body += struct.pack(f"!{len(payload)}f", *payload)
        return body + struct.pack("!I", zlib.crc32(body))

    def v1_check(raw):
        fields = header_v1.unpack_from(raw)
        (crc,) = struct.unpack_from("!I", raw, len(raw) - 4)
        ok = zlib.crc32(raw[:-4]) == crc
        return ok and struct.unpack_from(f"!{fields[3]}f", raw, header_v1.size)

    def hmac_encode(seq, payload):
        body = header_v1.pack(b"TLNK", 1, COMMAND, len(payload), 7, seq, 0, 5, 1.5)
        body += struct.pack(f"!{len(payload)}f", *payload)
        return body + hmac.new(key, body, hashlib.sha256).digest()[:16]

    def hmac_check(raw):
        fields = header_v1.unpack_from(raw)
        ok = hmac.compare_digest(hmac.new(key, raw[:-16], hashlib.sha256).digest()[:16], raw[-16:])
        return ok and struct.unpack_from(f"!{fields[3]}f", raw, header_v1.size)

    def best(fn):
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
        return min(times) / n * 1e6

    rows = []
    for name, size, kind, origin in (("command", 3, COMMAND, AGENT), ("telemetry", 37, TELEMETRY, ROBOT)):
        payload = tuple(float(i) / 7 for i in range(size))
        raws_v1 = [v1_encode(i, payload) for i in range(n)]
        raws_h = [hmac_encode(i, payload) for i in range(n)]
        packets = [Packet(kind, i + 1, 0, 5, 1.5, payload, origin, RELAY) for i in range(n)]
        raws = [encode(p, key) for p in packets]
        out = {"packet": f"{name} ({size} values)", "bytes v1 / v2": f"{len(raws_v1[0])} / {len(raws[0])}"}
        out["crc32 encode"] = best(lambda: [v1_encode(i, payload) for i in range(n)])
        out["crc32 check"] = best(lambda: [v1_check(r) for r in raws_v1])
        out["hmac-sha256 encode"] = best(lambda: [hmac_encode(i, payload) for i in range(n)])
        out["hmac-sha256 check"] = best(lambda: [hmac_check(r) for r in raws_h])
        out["blake2b encode"] = best(lambda: [encode(p, key) for p in packets])
        out["blake2b decode"] = best(lambda: [decode(r, key) for r in raws])

        def check_all():
            v = Validator(key, me=RELAY, peer=origin, window=2 * n)
            for r in raws:
                v.check(r)
        out["blake2b check"] = best(check_all)
        out["blake2b relay hop"] = best(lambda: [readdress(r, AGENT, key) for r in raws])
        assert decode(raws[0], key)[0] is not None
        rows.append(out)
    return rows


def print_auth_costs(rows: list[dict]) -> None:
    cols = ["crc32 encode", "crc32 check", "hmac-sha256 encode", "hmac-sha256 check", "blake2b encode",
            "blake2b decode", "blake2b check", "blake2b relay hop"]
    print("Cost per packet, us (best of 5 x 20000). 'check' of CRC-32 and HMAC-SHA256 and BLAKE2b 'decode': the "
          "tag and the unpacking; BLAKE2b 'check': the link's whole Validator (route, payload, replay window); "
          "'relay hop': the relay's re-addressing. Totals: encode + decode (check for CRC-32 / HMAC), the ratio "
          "to CRC-32's in parentheses; 'one way': encode, the relay's check and hop, the receiver's check.\n")
    print("| packet | bytes v1 / v2 | " + " | ".join(cols) + " | total CRC-32 | total HMAC-SHA256 | "
          "total BLAKE2b | one way, BLAKE2b link |")
    print("| --- | ---: | " + " | ".join("---:" for _ in cols) + " | ---: | ---: | ---: | ---: |")
    for r in rows:
        crc = r["crc32 encode"] + r["crc32 check"]
        hm = r["hmac-sha256 encode"] + r["hmac-sha256 check"]
        b2 = r["blake2b encode"] + r["blake2b decode"]
        way = r["blake2b encode"] + 2 * r["blake2b check"] + r["blake2b relay hop"]
        print(f"| {r['packet']} | {r['bytes v1 / v2']} | " + " | ".join(f"{r[c]:.2f}" for c in cols)
              + f" | {crc:.2f} (1.0) | {hm:.2f} ({hm / crc:.1f}) | {b2:.2f} ({b2 / crc:.1f}) | {way:.2f} "
                f"({way / (2 * crc):.1f} x the old link's two checksummed legs) |")
    print()


def _p50_max(d: dict) -> str:
    return f"{d['p50']:.1f} / {d['max']:.1f}" if d.get("n") else "-"


def main(argv=None) -> list[dict]:
    from torchrl_teleop.link import LinkConfig, run_live

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--time-scales", default="0.15,0.5,4", help="comma-separated, each > 0 (1 = real time)")
    p.add_argument("--runs", type=int, default=4, help="live episodes per time scale (>= 1)")
    p.add_argument("--steps", type=int, default=50, help="the episode's step limit (>= 10)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--auth", action="store_true", help="only time the authentication per packet")
    args = p.parse_args(argv)
    try:
        scales = [float(x) for x in args.time_scales.split(",")]
    except ValueError:
        p.error(f"--time-scales must be comma-separated numbers, got {args.time_scales!r}")
    if not scales or min(scales) <= 0:
        p.error(f"--time-scales must all be > 0, got {args.time_scales!r}")
    if args.runs < 1 or args.steps < 10:
        p.error(f"--runs must be >= 1 and --steps >= 10, got {args.runs} and {args.steps}")
    print(f"CPU: {cpu_model()}\n")
    auth = auth_costs()
    print_auth_costs(auth)
    if args.auth:
        return auth
    rows = []
    print(f"c-6 link, shipped policy bsac_d6, seed {args.seed}\n")
    print("| time scale | margin ms | run | steps | on_model_steps | first differing tick | agree before it | "
          "agent sent after its tick ms p50 / max | relay released after due ms p50 / max |")
    print("| ---: | ---: | ---: | ---: | ---: | ---: | --- | ---: | ---: |")
    for ts in scales:
        link = LinkConfig.named("c-6", time_scale=ts)
        ref = in_process_commands(link, args.steps, args.seed)
        for run in range(args.runs):
            res = run_live("bsac_d6", link, episodes=1, seed=args.seed, max_steps=args.steps, record=True)
            live = np.array(res["episodes_log"]["robot"][0]["applied"])
            same = np.isclose(live, ref[: len(live)], rtol=0, atol=1e-6).all(-1)
            kept = res["per_episode"][0]["on_model_steps"]
            diff = np.flatnonzero(~same)
            first = int(diff[0]) if len(diff) else None
            row = {"time_scale": ts, "run": run, "steps": len(live), "on_model_steps": kept, "first_diff": first,
                   "agree": bool(same[:kept].all())}
            rows.append(row)
            print(f"| {ts:g} | {0.5 * link.period * 1000:.0f} | {run} | {len(live)} | {kept} | "
                  f"{'-' if first is None else first} | {'yes' if row['agree'] else 'NO'} | "
                  f"{_p50_max(res['agent_send_after_tick_ms'])} | {_p50_max(res['relay_release_after_due_ms'])} |",
                  flush=True)
    return rows


if __name__ == "__main__":
    main()
