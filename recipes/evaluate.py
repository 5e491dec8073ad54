"""Evaluate a policy file on deterministic, seeded episodes of its env.

The env is the one the file records (FreeFloating, or the Gymnasium / dm_control task a
run with ``env.name=gym`` / ``dm_control`` trained on; a file that records none is
FreeFloating's). By default the policy runs under the link it was trained with (stored
in the file); flags change the link. A policy that reads the augmented state serves every link its
history K covers; a link that needs more is refused before any episode.

    python recipes/evaluate.py results/bsac_d6_policy.pt --episodes 100 --seed 31337
    python recipes/evaluate.py bsac_d6 --episodes 100 --seed 31337                # a shipped policy by name (or --name bsac_d6)
    python recipes/evaluate.py runs/bsac-c-6-s0                                   # a run folder: its policy.pt
    python recipes/evaluate.py results/bsac_d6_policy.pt --delay 4                # another round trip (split evenly)
    python recipes/evaluate.py results/bsac_d6_policy.pt --delay 4 --obs-jitter 2 --json runs/eval.json
    python recipes/evaluate.py results/sac_d6_policy.pt --delay 6                 # delay-free SAC deployed under delay
    python recipes/evaluate.py results/bsac_d6_obstacles_policy.pt --obstacles 1 --obstacle-layout beyond
    python recipes/evaluate.py POLICY --terminate-on-collision 0   # count contacts without ending the episode
    python recipes/evaluate.py runs/HalfCheetah-v5/bsac-d9-o5-jo0-ja0-s0 --episodes 10   # a Gymnasium policy
    python recipes/evaluate.py runs/vdpo-c-64-s0 --reference                       # VDPO's reference policy, delay-free

Prints the success rate (with its standard error; on FreeFloating, the one env that
defines success), the steps, the mean return on a Gymnasium or dm_control task and, with
obstacles, the collision rate; ``--json`` writes them with the link the policy actually ran under
(``delay: null`` for a delay-free policy run without delay). Evaluating on another task
than the policy was trained on (obstacles added, removed or moved) prints a warning and
records it under ``"warnings"``.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

import torch

from torchrl_teleop.files import refuse_quick_into_tracked
from torchrl_teleop.algorithms import deployed_as
from torchrl_teleop.envs import OBSTACLE_LAYOUTS
from torchrl_teleop.env_factory import INITIAL_COMMANDS, DelayConfig
from torchrl_teleop.evaluation import evaluate
from torchrl_teleop.files import atomic_write_json
from torchrl_teleop.policies import check_policy_covers, load_policy
from torchrl_teleop.policies import policy_env
from torchrl_teleop.scenarios import HELD_OUT_SEED
from torchrl_teleop.trainers.checkpoint import export_reference_policy, is_checkpoint
from torchrl_teleop.trainers.run_folder import BEST_POLICY_FILE, CHECKPOINT_FILE, EVAL_FILE, POLICY_FILE


class _Help(argparse.ArgumentDefaultsHelpFormatter):
    """The defaults in the help, except where the help says its own default or there is none."""

    def _get_help_string(self, action):
        text = action.help or ""
        if "default" in text or action.default is None or action.default is False or action.default is argparse.SUPPRESS:
            return text
        return super()._get_help_string(action)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=_Help)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("policy", nargs="?", help="a policy file (policy.pt of a run, results/*_policy.pt), a run folder "
                                              "(its policy.pt) or a shipped name (bsac_d6, see --name)")
    src.add_argument("--name", help="a shipped policy by name (torchrl_teleop.policies.pretrained.list_policies())")
    p.add_argument("--episodes", type=int, default=100, help='deterministic episodes')
    p.add_argument("--seed", type=int, default=0, help=f"the episodes' seed (held-out results use {HELD_OUT_SEED})")
    p.add_argument("--json", metavar="OUT", help="write the result and the link it ran under to OUT")
    p.add_argument("--delay", type=int, help="round trip d = d_o + d_a (default: the policy's)")
    p.add_argument("--obs-delay", type=int, help="d_o (default: the policy's, or d // 2 with --delay)")
    p.add_argument("--obs-jitter", type=int, help="downlink extra delay, uniform in 0..N (default: the policy's)")
    p.add_argument("--action-jitter", type=int, help="uplink extra delay, uniform in 0..N (default: the policy's)")
    p.add_argument("--initial", choices=INITIAL_COMMANDS, help="the commands in flight at reset (default: the policy's)")
    p.add_argument("--obstacles", type=int, choices=(0, 1), help="1: the obstacle task (keeps the policy's layout)")
    p.add_argument("--obstacle-layout", choices=list(OBSTACLE_LAYOUTS), help="the spheres' layout (needs the obstacle task)")
    p.add_argument("--terminate-on-collision", type=int, choices=(0, 1),
                   help="with obstacles: 1 ends an episode at the first contact, 0 lets it go on "
                        "(default: as the policy was trained)")
    p.add_argument("--reference", action="store_true",
                   help="with a VDPO run folder (or its checkpoint.pt): evaluate the reference policy its checkpoint "
                        "holds (delay-free, on the true state), written first as reference_policy.pt in the folder "
                        "(in a temporary folder where the run folder is read-only)")
    p.add_argument("--threads", type=int, default=1, help='torch threads')
    return p.parse_args(argv)


def _shipped():
    try:
        from torchrl_teleop.policies import pretrained

        return pretrained.list_policies()
    except FileNotFoundError:
        return []


def resolve_policy(policy: str | None, name: str | None) -> str:
    """The policy file that ``policy`` (a file, a run folder or a shipped name) or ``--name``
    means, or a ValueError that says what to pass instead."""
    from torchrl_teleop.policies import pretrained

    if name is not None or (policy is not None and not Path(policy).exists() and policy in _shipped()):
        key = name if name is not None else policy
        names = _shipped()
        if key not in names:
            raise ValueError(f"--name {key}: not a shipped policy; allowed values: {names}")
        return str(pretrained.results_dir() / f"{key}_policy.pt")
    path = Path(policy)
    if path.is_dir():
        if (path / POLICY_FILE).is_file():
            print(f"{path} is a run folder: evaluating its policy.pt (the latest; policy_best.pt is the best periodic evaluation)")
            return str(path / POLICY_FILE)
        raise ValueError(f"{path} is a folder without a policy.pt (a run folder of recipes/bsac_freefloating.py has one "
                         f"once its first evaluation is done)")
    if not path.is_file():
        raise ValueError(f"{policy}: no such policy file. Pass a policy file (a run's policy.pt or policy_best.pt, "
                         f"results/*_policy.pt), a run folder, or a shipped name: {_shipped()}")
    if path.name == CHECKPOINT_FILE or is_checkpoint(path):
        raise ValueError(f"{path} is a training checkpoint, not a policy file: evaluate {path.parent / POLICY_FILE} "
                         f"(the latest policy) or {path.parent / BEST_POLICY_FILE} (the best periodic evaluation)")
    return str(path)


def task_differences(meta: dict, env_kwargs: dict) -> list[str]:
    """How the evaluation task differs from the one the policy was trained on (obstacles
    added, removed or moved); empty when it is the same."""
    trained = dict(meta.get("env_kwargs") or {})
    t_obs, e_obs = trained.get("obstacles") or False, env_kwargs.get("obstacles") or False
    if t_obs == e_obs:
        return []
    name = {False: "no obstacles", True: "the obstacle task"}
    describe = lambda v: name.get(v, f"obstacles={v!r}")  # noqa: E731
    return [f"the policy was trained with {describe(t_obs)} and is evaluated with {describe(e_obs)}: this measures "
            "transfer to another task, not the policy's own (drop --obstacles/--obstacle-layout for its training task)"]


def main(argv=None) -> dict:
    args = parse_args(argv)
    if args.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
    if args.json:  # fail now, not after the evaluation
        out = Path(args.json)
        parent = out.parent if str(out.parent) else Path(".")
        if not parent.exists() and parent.resolve().is_relative_to(Path("runs").resolve()):
            # runs/ (scratch, git-ignored) in a fresh checkout: its folder is made; a folder
            # elsewhere must exist (a typo is refused, not created)
            with contextlib.suppress(OSError):
                parent.mkdir(parents=True, exist_ok=True)
        if not parent.is_dir() or not os.access(parent, os.W_OK):
            raise ValueError(f"--json {args.json}: the folder {parent} does not exist or is not writable")
        refuse_quick_into_tracked(args.episodes, args.json, flag="--json")
    torch.set_num_threads(args.threads)
    if args.reference:
        if args.policy is None:
            raise ValueError("--reference needs a VDPO run folder (or its checkpoint.pt), not --name")
        src = Path(args.policy)
        run = src if src.is_dir() else src.parent
        # A run folder one may not write to (a read-only checkout): the file goes to a temporary folder.
        if not (run / CHECKPOINT_FILE).is_file():
            # a committed grid cell keeps its policy, never its checkpoint (.gitignore): say so, no traceback
            raise SystemExit(f"--reference: {run} has no {CHECKPOINT_FILE}; the reference policy lives only in a VDPO "
                             "run's checkpoint, and a committed cell keeps none. Retrain the cell (its config.yaml "
                             f"gives the run) and pass the new run folder; {run / EVAL_FILE} has the held-out "
                             "result of the delayed policy")
        out = None if not run.is_dir() or os.access(run, os.W_OK) else Path(tempfile.mkdtemp()) / "reference_policy.pt"
        args.policy = str(export_reference_policy(run, out))
        print(f"{src}: VDPO's reference policy written to {args.policy}")
    args.policy = resolve_policy(args.policy, args.name)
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
        run_as = deployed_as(algorithm)
    env = policy_env(meta, args.policy)
    if env["name"] != "freefloating":
        given = [f for f, v in (("--obstacles", args.obstacles), ("--obstacle-layout", args.obstacle_layout),
                                ("--terminate-on-collision", args.terminate_on_collision)) if v is not None]
        if given:
            raise ValueError(f"{' '.join(given)}: FreeFloating's options; this policy acts in {env['name']} {env['id']}")
        return _evaluate_task(args, actor, meta, algorithm, delay, run_as, env)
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
    warnings = task_differences(meta, env_kwargs)
    for w in warnings:
        print(f"warning: {w}", file=sys.stderr)
    t0 = time.time()
    res = evaluate(actor, delay or DelayConfig(0), run_as, episodes=args.episodes, seed=args.seed, env_kwargs=env_kwargs)
    res.update(policy=str(args.policy), algorithm=algorithm, delay=None if delay is None else asdict(delay),
               env_kwargs=env_kwargs, wall_s=time.time() - t0, warnings=warnings)
    link = "no delay (delay-free SAC)" if delay is None else delay.describe()
    print(f"policy {args.policy} ({algorithm}), {link}, {args.episodes} episodes, seed {args.seed}")
    print(f"success rate {res['success_rate']:.2f} (+/- {res['success_rate_stderr']:.2f} s.e.), "
          f"average steps {res['steps_mean']:.2f} +/- {res['steps_std']:.2f}"
          + (f", collision rate {res['collision_rate']:.2f}" if env_kwargs.get("obstacles") else ""))
    if args.json:
        atomic_write_json(res, args.json)
    return res


def _evaluate_task(args, actor, meta, algorithm, delay, run_as, env) -> dict:
    """A Gymnasium or dm_control policy: its mean return over the episodes, each as long as
    the env's own (its TimeLimit)."""
    t0 = time.time()
    res = evaluate(actor, delay or DelayConfig(0), run_as, episodes=args.episodes, seed=args.seed,
                   env_kwargs=env["kwargs"], env_name=env["name"], env_id=env["id"])
    res.update(policy=str(args.policy), algorithm=algorithm, delay=None if delay is None else asdict(delay), env=env,
               env_kwargs=env["kwargs"], wall_s=time.time() - t0, warnings=[])
    link = "no delay (delay-free SAC)" if delay is None else delay.describe()
    print(f"policy {args.policy} ({algorithm}) on {env['name']} {env['id']}, {link}, {args.episodes} episodes, "
          f"seed {args.seed}")
    print(f"mean return {res['return_mean']:.2f}, average steps {res['steps_mean']:.2f} +/- {res['steps_std']:.2f}")
    if args.json:
        atomic_write_json(res, args.json)
    return res


if __name__ == "__main__":
    main()
