"""Fig. 6's controlled measurement: per algorithm, the time of an env step (4 robots with
the algorithm's delay stack, policy included) and of a gradient update (batch 256, 2x256
nets), measured interleaved in one process, with the machine's load stated.

    python benchmarks/training_time.py                     # c-6, 3 rounds
    python benchmarks/training_time.py --json results/grid/training_time.json --rounds 5

Run it on an otherwise idle machine for numbers to report; the load average before and
after is printed beside the table (and stored in the JSON).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import torch


def build(algorithm: str, delay, threads: int):
    from torchrl.data import LazyTensorStorage, ReplayBuffer

    from torchrl_teleop.env_factory import POLICY_KEY, make_env
    from torchrl_teleop.modules import make_actor, make_critic
    from torchrl_teleop.objectives import BSACLoss, BSACUpdater, bsac_keys

    torch.set_num_threads(threads)
    env = make_env(algorithm, delay, num_envs=4, seed=0)
    keys = bsac_keys(algorithm)
    pkey = POLICY_KEY[algorithm]
    in_dim = env.observation_spec[pkey].shape[-1]
    critic_key = keys["belief"][-1] if isinstance(keys["belief"], tuple) else keys["belief"]
    critic_key = "augmented" if critic_key == "decision_augmented" else critic_key
    spec = env.action_spec_unbatched
    actor = make_actor(pkey, in_dim, spec, hidden=(256, 256))
    critic = make_critic(env.observation_spec[critic_key].shape[-1], spec.shape[-1], hidden=(256, 256))
    loss = BSACLoss(actor, critic, action_spec=spec)
    loss.set_keys(**keys)
    updater = BSACUpdater(loss)
    with torch.no_grad():
        rollout = env.rollout(500, actor, break_when_any_done=False)
    rb = ReplayBuffer(storage=LazyTensorStorage(4000), batch_size=256)
    rb.extend(rollout.reshape(-1).select(*dict.fromkeys(loss.in_keys)))
    return env, actor, updater, rb


def time_env(env, actor, steps: int) -> float:
    from torchrl.envs.utils import step_mdp

    td = env.reset()
    t0 = time.perf_counter()
    with torch.no_grad():
        for _ in range(steps):
            td = env.step(actor(td))
            td = step_mdp(td)
    return (time.perf_counter() - t0) / steps * 1e3


def time_updates(updater, rb, n: int) -> float:
    t0 = time.perf_counter()
    for _ in range(n):
        updater.update(rb.sample())
    return (time.perf_counter() - t0) / n * 1e3


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--delay", type=int, default=6)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--env-steps", type=int, default=300)
    p.add_argument("--updates", type=int, default=200)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--json")
    args = p.parse_args(argv)
    from torchrl_teleop.env_factory import DelayConfig

    load0 = os.getloadavg()
    algos = ["bsac", "sacas", "mapping", "sac"]
    parts = {a: build(a, DelayConfig(args.delay), args.threads) for a in algos}
    env_ms = {a: [] for a in algos}
    up_ms = {a: [] for a in algos}
    for _ in range(args.rounds):  # interleaved, so that a change of load hits every algorithm alike
        for a in algos:
            env, actor, updater, rb = parts[a]
            env_ms[a].append(time_env(env, actor, args.env_steps))
            up_ms[a].append(time_updates(updater, rb, args.updates))
    load1 = os.getloadavg()
    load = f"load average {load0[0]:.2f} before, {load1[0]:.2f} after, {args.threads} thread(s)"
    rows = []
    print(f"\nconstant delay {args.delay}, 4 robots per env step, batch 256, 2x256 nets; median of {args.rounds} rounds; {load}\n")
    print("| algorithm | env step (ms) | update (ms) | 70k steps at UTD 1 (min, env + updates) |")
    print("| --- | ---: | ---: | ---: |")
    for a in algos:
        e, u = statistics.median(env_ms[a]), statistics.median(up_ms[a])
        # 70k frames = 17.5k env steps of 4 robots; 65.1k updates (after 5k random frames).
        total = (17_500 * e + 65_100 * u) / 6e4
        rows.append({"algorithm": a, "env_ms_per_step": e, "update_ms": u, "minutes_70k": total})
        print(f"| {a} | {e:.2f} | {u:.2f} | {total:.1f} |")
    if args.json:
        from torchrl_teleop.files import atomic_write_json

        atomic_write_json({"rows": rows, "load": load, "delay": args.delay, "threads": args.threads}, args.json)
    return rows


if __name__ == "__main__":
    main()
