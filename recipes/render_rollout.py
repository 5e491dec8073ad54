"""Render a FreeFloating rollout to a GIF (or MP4), headless (MUJOCO_GL=egl), in any scenario.

    MUJOCO_GL=egl python recipes/render_rollout.py --scripted --out runs/gifs/scripted.gif
    MUJOCO_GL=egl python recipes/render_rollout.py --policy results/bsac_d6_policy.pt --seed 3 --out runs/gifs/bsac_d6.gif
    MUJOCO_GL=egl python recipes/render_rollout.py --policy results/bsac_d6_policy.pt --obstacles 1 --out runs/gifs/transfer.gif
    MUJOCO_GL=egl python recipes/render_rollout.py --name bsac_d6 --packet-loss 0.8 --out runs/gifs/loss.gif
    MUJOCO_GL=egl python recipes/render_rollout.py --name bsac_d6 --blackout 15 --base-mass 30 --out runs/gifs/blackout.gif
    MUJOCO_GL=egl python recipes/render_rollout.py --name bsac_d6_obstacles --obstacle-layout beyond --out runs/gifs/beyond.gif

A policy comes from a file (``--policy``) or by its shipped name (``--name``, see
``torchrl_teleop.policies.pretrained.list_policies()``) and acts under the delay configuration it was
trained with, in the env it was trained in (``--obstacles``/``--obstacle-layout`` change the
spheres). The fault flags add the robustness suite's transforms (recipes/evaluate_robustness.py)
where it puts them: robot-side faults before the link, downlink faults after it. The frames show
the robot (true state); the caption the step, the distance, what the agent has received so far
and the scenario. An ``--out`` ending in ``.mp4`` writes a video (needs ``imageio-ffmpeg``).
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import imageio.v2 as imageio  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp  # noqa: E402

from torchrl_teleop.envs import OBSTACLE_LAYOUTS, FreeFloatingEnv  # noqa: E402
from torchrl_teleop.envs.scripted import scripted_action  # noqa: E402
from torchrl_teleop.env_factory import DelayConfig, make_env  # noqa: E402
from torchrl_teleop.policies import load_policy  # noqa: E402


def _caption(frame: np.ndarray, text: str) -> np.ndarray:
    """Burn caption lines (one per ``\\n``) into the top of the frame (PIL ships with matplotlib)."""
    from PIL import Image, ImageDraw

    lines = text.split("\n")
    img = Image.fromarray(frame)
    draw = ImageDraw.Draw(img)
    draw.rectangle([0, 0, img.width, 4 + 14 * len(lines)], fill=(0, 0, 0))
    for i, line in enumerate(lines):
        draw.text((4, 3 + 14 * i), line, fill=(255, 255, 255))
    return np.asarray(img)


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--policy", help="a policy file written by recipes/bsac_freefloating.py")
    src.add_argument("--name", help="a shipped policy by name (torchrl_teleop.policies.pretrained.list_policies())")
    src.add_argument("--scripted", action="store_true", help="the delay-free Jacobian controller")
    p.add_argument("--seed", type=int, default=0, help="the episode's seed")
    p.add_argument("--steps", type=int, default=250, help='control steps to render (an episode is 250)')
    p.add_argument("--size", type=int, default=320, help='frame width and height in pixels')
    p.add_argument("--every", type=int, default=2, help="keep one frame in EVERY control steps")
    p.add_argument("--obstacles", type=int, choices=(0, 1), default=None,
                   help="1: the obstacle task's spheres (default: as the policy was trained)")
    p.add_argument("--obstacle-layout", choices=sorted(OBSTACLE_LAYOUTS), default=None,
                   help="the spheres' layout (implies --obstacles 1; default: the policy's, else side)")
    f = p.add_argument_group("faults (robot side, before the link)")
    f.add_argument("--base-mass", type=float, metavar="KG", help="base mass in kg, inertia scaled alike (Table III)")
    f.add_argument("--mass-decay", type=float, metavar="PCT", help="lose PCT %% of the base mass every 10 steps (Table X)")
    f.add_argument("--joint-failure", type=int, metavar="T1",
                   help="zero torque T1 of every --fault-period steps on --joints (Table IV)")
    f.add_argument("--random-joint-failure", type=float, metavar="Q", help="each joint fails with probability Q per step (Table V)")
    f.add_argument("--joints", default=None, help="comma-separated failing joints, 0-based (default: all)")
    f.add_argument("--fault-period", type=int, default=20, help="T0 of --joint-failure (20)")
    f.add_argument("--obs-noise", type=float, metavar="STD", help="Gaussian noise on the telemetry (Table VI)")
    f.add_argument("--action-noise", type=float, metavar="STD", help="Gaussian noise on the executed torque, N m (Table IX)")
    d = p.add_argument_group("faults on the downlink (after the link)")
    d.add_argument("--packet-loss", type=float, metavar="P", help="each telemetry packet lost with probability P (Table VII)")
    d.add_argument("--blackout", type=int, metavar="T1", help="telemetry lost T1 of every --blackout-period steps (Table VIII)")
    d.add_argument("--blackout-period", type=int, default=20, help="T0 of --blackout (20)")
    p.add_argument("--out", required=True, help="the output file, .gif or .mp4")
    args = p.parse_args(argv)
    if not args.out.lower().endswith((".gif", ".mp4")):
        p.error(f"--out={args.out!r} must end in .gif or .mp4")
    if args.steps < 1 or args.every < 1:
        p.error(f"--steps={args.steps} and --every={args.every} must be >= 1")
    if args.joints is not None:
        try:
            args.joints = [int(j) for j in args.joints.split(",")]
        except ValueError:
            p.error(f"--joints={args.joints!r} must be comma-separated joint indices, e.g. 0,2")
    try:
        scenario = faults(args)[2]  # the transforms check their values (names and ranges)
    except ValueError as err:
        p.error(str(err))
    if args.policy is not None and not os.path.isfile(args.policy):
        p.error(f"--policy {args.policy}: no such file (a run's policy.pt or policy_best.pt, results/*_policy.pt); "
                "a shipped policy goes by --name (torchrl_teleop.policies.pretrained.list_policies())")
    if args.scripted and scenario:
        p.error(f"the fault flags need a policy (--policy or --name); --scripted runs without a link: got {scenario}")
    return args


def faults(args) -> tuple[list, list, str]:
    """The fault transforms the flags ask for: (robot side, downlink side, description)."""
    from torchrl_teleop.envs import BaseMass, BaseMassDecay
    from torchrl_teleop.transforms import (ActionNoise, CommInterruption, ObservationNoise,
                                           PacketLoss, PeriodicJointFailure, RandomJointFailure)

    before, after, words = [], [], []
    if args.base_mass is not None:
        before.append(BaseMass(args.base_mass))
        words.append(f"base {args.base_mass:g} kg")
    if args.mass_decay is not None:
        before.append(BaseMassDecay(args.mass_decay, every=10))
        words.append(f"mass -{args.mass_decay:g}%/10 steps")
    joints = "all" if args.joints is None else ",".join(map(str, args.joints))
    if args.joint_failure is not None:
        before.append(PeriodicJointFailure(args.joint_failure, period=args.fault_period, joints=args.joints))
        words.append(f"joints {joints} off {args.joint_failure}/{args.fault_period}")
    if args.random_joint_failure is not None:
        before.append(RandomJointFailure(args.random_joint_failure, joints=args.joints))
        words.append(f"joints {joints} fail p={args.random_joint_failure:g}")
    if args.obs_noise is not None:
        before.append(ObservationNoise(args.obs_noise))
        words.append(f"obs noise {args.obs_noise:g}")
    if args.action_noise is not None:
        before.append(ActionNoise(args.action_noise))
        words.append(f"torque noise {args.action_noise:g}")
    if args.packet_loss is not None:
        after.append(PacketLoss(args.packet_loss))
        words.append(f"packet loss {args.packet_loss:g}")
    if args.blackout is not None:
        after.append(CommInterruption(args.blackout, period=args.blackout_period))
        words.append(f"blackout {args.blackout}/{args.blackout_period}")
    return before, after, ", ".join(words)


def _obstacles(args, trained):
    """The ``obstacles`` env argument: the flags over what the policy was trained with."""
    if args.obstacle_layout is not None:
        return args.obstacle_layout
    if args.obstacles is None:
        return trained
    return (trained or True) if args.obstacles else False  # 1 keeps the layout the policy was trained on


def build(args):
    """The env, the actor and the caption prefix of a policy run (``--policy`` or ``--name``)."""
    if args.name is not None:
        from torchrl_teleop.policies import pretrained

        try:
            policy = pretrained.load(args.name)
        except ValueError as err:
            raise SystemExit(f"--name: {err}") from None
        actor, algorithm, delay, env_kwargs = policy.actor, policy.algorithm, policy.delay, dict(policy.env_kwargs)
    else:
        actor, meta = load_policy(args.policy)
        algorithm, delay, env_kwargs = meta["algorithm"], DelayConfig(**meta["delay"]), dict(meta.get("env_kwargs") or {})
    obstacles = _obstacles(args, env_kwargs.get("obstacles"))
    if obstacles is not None:
        env_kwargs["obstacles"] = obstacles
    before, after, scenario = faults(args)
    env = make_env(algorithm, delay, num_envs=None, seed=args.seed, env_kwargs=env_kwargs,
                   transforms_before=before, transforms_after=after)
    layout = env_kwargs.get("obstacles")
    if layout:
        scenario = ", ".join(filter(None, [f"obstacles {layout if isinstance(layout, str) else 'side'}", scenario]))
    link = f"d={delay.delay}" if algorithm != "sac" else "no delay"
    return env, actor, f"{algorithm} {link}", scenario


def main(argv=None):
    args = parse_args(argv)
    frames = []
    if args.scripted:
        from tensordict import TensorDict

        obstacles = _obstacles(args, None) or False
        env = FreeFloatingEnv(seed=args.seed, obstacles=obstacles)
        env.reset()
        for t in range(args.steps):
            a = torch.as_tensor(scripted_action(env.sim)[0], dtype=torch.float32)
            td = env.step(TensorDict({"action": a}, []))
            if t % args.every == 0:
                frames.append(_caption(env.render(width=args.size, height=args.size),
                                       f"scripted, no delay  t={t + 1}  d={td['next', 'distance'].item():.3f} m"))
            if td["next", "done"].item():
                break
        label = "scripted"
    else:
        env, actor, label, scenario = build(args)
        base = env.base_env
        td = env.reset()
        torch.manual_seed(args.seed)
        with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
            for t in range(args.steps):
                td = env.step(actor(td))
                nxt = td["next"]
                if t % args.every == 0 or nxt["done"].item():
                    age = nxt.get("observation_age", None)
                    age_s = "" if age is None else f"  obs age={int(age.item())}"
                    lost = nxt.get(("downlink", "packets_lost"), None)
                    lost_s = "" if lost is None or not lost.item() else f"  lost={int(lost.item())}"
                    text = f"{label}  t={t + 1}  d_ee={nxt['distance'].item():.3f} m{age_s}{lost_s}"
                    frames.append(_caption(base.render(width=args.size, height=args.size),
                                           text + (f"\n{scenario}" if scenario else "")))
                if nxt["done"].item():
                    break
                td = step_mdp(td)
    # Hold the last frame for a moment.
    frames.extend([frames[-1]] * 8)
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    if args.out.lower().endswith(".mp4"):
        try:
            import imageio_ffmpeg  # noqa: F401
        except ImportError:
            raise SystemExit("--out *.mp4 needs the imageio-ffmpeg package (pip install imageio-ffmpeg); "
                             "or write a .gif") from None
        imageio.mimsave(args.out, frames, fps=max(1, round(25 / args.every)))
    else:
        imageio.mimsave(args.out, frames, duration=0.08 * args.every, loop=0)
    print(f"{label}: {len(frames)} frames -> {args.out}")
    return frames


if __name__ == "__main__":
    main()
