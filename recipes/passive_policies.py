"""The return of policies that read nothing, on a Gymnasium task: the floor a delayed learner is
measured against.

    python recipes/passive_policies.py --env InvertedPendulum-v5 --episodes 100 --seed 31337

``zero`` always sends the zero action, ``random`` samples the action space uniformly. Neither
reads an observation, so a delay of the observation or of the action does not change what it
does (a zero command arriving late is still zero; i.i.d. commands shifted in time are still
i.i.d.): their return is the return at any delay. A learner whose curve stays at the ``zero``
policy's return has learned to leave the system alone, nothing more.

Prints one row per policy (mean, min and max return and episode length over the episodes) and,
with ``--out``, writes them as JSON (atomically).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from torchrl_teleop.scenarios import HELD_OUT_SEED

POLICIES = ("zero", "random")


def rollout(env_id: str, policy: str, episodes: int, seed: int) -> dict:
    """Mean, min and max return and length of ``episodes`` episodes of ``policy`` on ``env_id``,
    episode ``i`` reset with ``seed + i`` (the random policy's sampler seeded the same way).

    >>> r = rollout("InvertedPendulum-v5", "zero", episodes=2, seed=0)
    >>> sorted(r) == ["episodes", "length", "policy", "return"] and r["return"]["min"] <= r["return"]["max"]
    True
    """
    import gymnasium as gym

    if policy not in POLICIES:
        raise ValueError(f"policy={policy!r}: allowed values are {', '.join(POLICIES)}")
    if episodes < 1:
        raise ValueError(f"episodes={episodes} must be >= 1")
    env = gym.make(env_id)
    returns, lengths = [], []
    try:
        for i in range(episodes):
            env.reset(seed=seed + i)
            env.action_space.seed(seed + i)
            total, n, done = 0.0, 0, False
            while not done:
                action = (np.zeros(env.action_space.shape, env.action_space.dtype) if policy == "zero"
                          else env.action_space.sample())
                _, reward, terminated, truncated, _ = env.step(action)
                total += float(reward)
                n += 1
                done = terminated or truncated
            returns.append(total)
            lengths.append(n)
    finally:
        env.close()

    def stats(x):
        return {"mean": float(np.mean(x)), "min": float(np.min(x)), "max": float(np.max(x))}

    return {"policy": policy, "episodes": episodes, "return": stats(returns), "length": stats(lengths)}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="InvertedPendulum-v5", help="a Gymnasium env id")
    p.add_argument("--episodes", type=int, default=100, help="episodes per policy (default 100)")
    p.add_argument("--seed", type=int, default=HELD_OUT_SEED, help=f"episode i resets with seed + i (default {HELD_OUT_SEED})")
    p.add_argument("--policies", default=",".join(POLICIES), help=f"comma-separated, of {', '.join(POLICIES)}")
    p.add_argument("--out", default=None, help="write the rows as JSON to this file")
    args = p.parse_args(argv)
    policies = [x.strip() for x in args.policies.split(",") if x.strip()]
    bad = [x for x in policies if x not in POLICIES]
    if bad or not policies:
        raise SystemExit(f"--policies={args.policies!r}: allowed values are {', '.join(POLICIES)}")
    if args.episodes < 1:
        raise SystemExit(f"--episodes={args.episodes} must be >= 1")
    rows = [rollout(args.env, x, args.episodes, args.seed) for x in policies]
    print(f"{args.env}, {args.episodes} episodes, seeds {args.seed}-{args.seed + args.episodes - 1}")
    print(f"{'policy':<8} {'return mean':>12} {'min':>7} {'max':>7} {'length mean':>12}")
    for r in rows:
        print(f"{r['policy']:<8} {r['return']['mean']:>12.1f} {r['return']['min']:>7.0f} "
              f"{r['return']['max']:>7.0f} {r['length']['mean']:>12.1f}")
    if args.out:
        from torchrl_teleop.files import atomic_write_json

        command = " ".join(["python", "recipes/passive_policies.py", *(sys.argv[1:] if argv is None else argv)])
        atomic_write_json({"env": args.env, "seed": args.seed, "command": command, "rows": rows}, args.out)
    return rows


if __name__ == "__main__":
    main()
