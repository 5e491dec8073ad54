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
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from torchrl_teleop.files import cpu_model


def in_process_commands(link, steps: int, seed: int) -> np.ndarray:
    from torchrl_teleop import pretrained
    from torchrl_teleop.link.inprocess import in_process_env

    env = in_process_env(link, 1, seed, history=6)
    torch.manual_seed(seed)
    with torch.no_grad():
        td = env.rollout(steps, pretrained.load("bsac_d6").actor, break_when_any_done=False)
    return td["next", "applied_action"][0].numpy()


def _p50_max(d: dict) -> str:
    return f"{d['p50']:.1f} / {d['max']:.1f}" if d.get("n") else "-"


def main(argv=None) -> list[dict]:
    from torchrl_teleop.link import LinkConfig, run_live

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--time-scales", default="0.15,0.5,4", help="comma-separated, each > 0 (1 = real time)")
    p.add_argument("--runs", type=int, default=4, help="live episodes per time scale (>= 1)")
    p.add_argument("--steps", type=int, default=50, help="the episode's step limit (>= 10)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    try:
        scales = [float(x) for x in args.time_scales.split(",")]
    except ValueError:
        p.error(f"--time-scales must be comma-separated numbers, got {args.time_scales!r}")
    if not scales or min(scales) <= 0:
        p.error(f"--time-scales must all be > 0, got {args.time_scales!r}")
    if args.runs < 1 or args.steps < 10:
        p.error(f"--runs must be >= 1 and --steps >= 10, got {args.runs} and {args.steps}")
    rows = []
    print(f"CPU: {cpu_model()}; c-6 link, shipped policy bsac_d6, seed {args.seed}\n")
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
