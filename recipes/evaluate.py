"""Evaluate a policy file on deterministic, seeded episodes of FreeFloating.

By default the policy runs under the link it was trained with (stored in the file);
flags change the link. A policy that reads the augmented state serves every link its
history K covers; a link that needs more is refused before any episode.

    python recipes/evaluate.py results/bsac_d6_policy.pt --episodes 100 --seed 31337
    python recipes/evaluate.py results/bsac_d6_policy.pt --delay 4                # another round trip (split evenly)
    python recipes/evaluate.py results/bsac_d6_policy.pt --obs-jitter 2 --json out.json
    python recipes/evaluate.py results/sac_d6_policy.pt --delay 6                 # delay-free SAC deployed under delay
    python recipes/evaluate.py results/bsac_d6_obstacles_policy.pt --obstacles 1 --obstacle-layout beyond
    python recipes/evaluate.py POLICY --terminate-on-collision 0   # count contacts without ending the episode

Prints the success rate (with its standard error), the steps and, with obstacles, the
collision rate; ``--json`` writes them with the link the policy actually ran under
(``delay: null`` for a delay-free policy run without delay).
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import asdict
from pathlib import Path

import torch

from torchrl_teleop.envs import OBSTACLE_LAYOUTS
from torchrl_teleop.experiment import (
    INITIAL_COMMANDS,
    DelayConfig,
    atomic_write_json,
    check_policy_covers,
    evaluate,
    load_policy,
)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("policy", help="a policy file (policy.pt of a run, or one of results/*_policy.pt)")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=0, help="the episodes' seed (held-out results use 31337)")
    p.add_argument("--json", metavar="OUT", help="write the result and the link it ran under to OUT")
    p.add_argument("--delay", type=int, help="round trip d = d_o + d_a (default: the policy's)")
    p.add_argument("--obs-delay", type=int, help="d_o (default: the policy's, or d // 2 with --delay)")
    p.add_argument("--obs-jitter", type=int)
    p.add_argument("--action-jitter", type=int)
    p.add_argument("--initial", choices=INITIAL_COMMANDS)
    p.add_argument("--obstacles", type=int, choices=(0, 1), help="1: the obstacle task (keeps the policy's layout)")
    p.add_argument("--obstacle-layout", choices=list(OBSTACLE_LAYOUTS))
    p.add_argument("--terminate-on-collision", type=int, choices=(0, 1),
                   help="with obstacles: 1 ends an episode at the first contact, 0 lets it go on "
                        "(default: as the policy was trained)")
    p.add_argument("--threads", type=int, default=1)
    return p.parse_args(argv)


def main(argv=None) -> dict:
    args = parse_args(argv)
    if args.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
    if args.json:  # fail now, not after the evaluation
        out = Path(args.json)
        parent = out.parent if str(out.parent) else Path(".")
        if not parent.is_dir() or not os.access(parent, os.W_OK):
            raise ValueError(f"--json {args.json}: the folder {parent} does not exist or is not writable")
    torch.set_num_threads(args.threads)
    actor, meta = load_policy(args.policy)
    algorithm = meta["algorithm"]
    flags = {"delay": args.delay, "obs_delay": args.obs_delay, "obs_jitter": args.obs_jitter,
             "action_jitter": args.action_jitter, "initial": args.initial}
    given = {k: v for k, v in flags.items() if v is not None}
    if algorithm == "sac" and not given:
        delay, run_as = None, "sac"  # delay-free, as trained
    else:
        stored = {k: meta["delay"].get(k) for k in ("delay", "obs_delay", "obs_jitter", "action_jitter", "initial")}
        if algorithm == "sac":
            stored = {"delay": 0, "obs_delay": None, "obs_jitter": 0, "action_jitter": 0, "initial": "zeros"}
        if args.delay is not None and args.obs_delay is None:
            stored["obs_delay"] = None  # split the new round trip evenly
        # The policy's own history K, or a clear error (before any episode) if K cannot cover the link.
        delay = check_policy_covers(meta, DelayConfig(**{**stored, **given}))
        # Delay-free SAC deployed under a link reads the held observation, as Mapping does.
        run_as = "mapping" if algorithm == "sac" else algorithm
    env_kwargs = dict(meta.get("env_kwargs") or {})
    if args.obstacles is not None:
        # --obstacles 1 keeps the layout the policy was trained on, if it had one.
        env_kwargs["obstacles"] = (env_kwargs.get("obstacles") or True) if args.obstacles else False
        if not args.obstacles:
            env_kwargs.pop("C_obs", None)
    if args.obstacle_layout is not None:
        if not env_kwargs.get("obstacles"):
            raise ValueError("--obstacle-layout needs the obstacle task (--obstacles 1, or a policy trained with obstacles)")
        env_kwargs["obstacles"] = args.obstacle_layout
    if args.terminate_on_collision is not None:
        if not env_kwargs.get("obstacles"):
            raise ValueError("--terminate-on-collision needs the obstacle task (--obstacles 1, or a policy trained with obstacles)")
        if args.terminate_on_collision:
            env_kwargs["terminate_on_collision"] = True
        else:
            env_kwargs.pop("terminate_on_collision", None)
    elif not env_kwargs.get("obstacles"):
        env_kwargs.pop("terminate_on_collision", None)
    t0 = time.time()
    res = evaluate(actor, delay or DelayConfig(0), run_as, episodes=args.episodes, seed=args.seed, env_kwargs=env_kwargs)
    res.update(policy=str(args.policy), algorithm=algorithm, delay=None if delay is None else asdict(delay),
               env_kwargs=env_kwargs, wall_s=time.time() - t0)
    link = "no delay (delay-free SAC)" if delay is None else delay.describe()
    print(f"policy {args.policy} ({algorithm}), {link}, {args.episodes} episodes, seed {args.seed}")
    print(f"success rate {res['success_rate']:.2f} (+/- {res['success_rate_stderr']:.2f} s.e.), "
          f"average steps {res['steps_mean']:.2f} +/- {res['steps_std']:.2f}"
          + (f", collision rate {res['collision_rate']:.2f}" if env_kwargs.get("obstacles") else ""))
    if args.json:
        atomic_write_json(res, args.json)
    return res


if __name__ == "__main__":
    main()
