"""Render a FreeFloating rollout to a GIF, headless (MUJOCO_GL=egl).

    MUJOCO_GL=egl python recipes/render_rollout.py --scripted --out docs/scripted.gif
    MUJOCO_GL=egl python recipes/render_rollout.py --policy results/bsac_d6_policy.pt --seed 3 --out docs/bsac_d6.gif
    MUJOCO_GL=egl python recipes/render_rollout.py --policy results/bsac_d6_policy.pt --obstacles 1 --out /tmp/transfer.gif

With ``--policy`` the policy acts under the delay configuration stored in its file; the
frames show the robot (true state), the caption the step, the distance and what the agent
has received so far.
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import imageio.v2 as imageio  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp  # noqa: E402

from torchrl_teleop.envs import FreeFloatingEnv  # noqa: E402
from torchrl_teleop.envs.scripted import scripted_action  # noqa: E402
from torchrl_teleop.experiment import DelayConfig, load_policy, make_env  # noqa: E402


def _caption(frame: np.ndarray, text: str) -> np.ndarray:
    """Burn a one-line caption into the top of the frame (PIL ships with matplotlib)."""
    from PIL import Image, ImageDraw

    img = Image.fromarray(frame)
    draw = ImageDraw.Draw(img)
    draw.rectangle([0, 0, img.width, 18], fill=(0, 0, 0))
    draw.text((4, 3), text, fill=(255, 255, 255))
    return np.asarray(img)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--policy", help="a policy file written by recipes/bsac_freefloating.py")
    src.add_argument("--scripted", action="store_true", help="the delay-free Jacobian controller")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--steps", type=int, default=250)
    p.add_argument("--size", type=int, default=320)
    p.add_argument("--every", type=int, default=2, help="keep one frame in EVERY control steps")
    p.add_argument("--obstacles", type=int, choices=(0, 1), default=None,
                   help="1: the obstacle task's spheres (default: as the policy was trained)")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)

    frames = []
    if args.scripted:
        env = FreeFloatingEnv(seed=args.seed, obstacles=bool(args.obstacles))
        env.reset()
        for t in range(args.steps):
            a = torch.as_tensor(scripted_action(env.sim)[0], dtype=torch.float32)
            from tensordict import TensorDict

            td = env.step(TensorDict({"action": a}, []))
            if t % args.every == 0:
                frames.append(_caption(env.render(width=args.size, height=args.size),
                                       f"scripted, no delay  t={t + 1}  d={td['next', 'distance'].item():.3f} m"))
            if td["next", "done"].item():
                break
        label = "scripted"
    else:
        actor, meta = load_policy(args.policy)
        delay = DelayConfig(**meta["delay"])
        env_kwargs = dict(meta.get("env_kwargs") or {})
        if args.obstacles is not None:  # 1 keeps the layout the policy was trained on
            env_kwargs["obstacles"] = (env_kwargs.get("obstacles") or True) if args.obstacles else False
        env = make_env(meta["algorithm"], delay, num_envs=None, seed=args.seed, env_kwargs=env_kwargs)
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
                    frames.append(_caption(base.render(width=args.size, height=args.size),
                                           f"{meta['algorithm']} d={delay.delay}  t={t + 1}  d_ee={nxt['distance'].item():.3f} m{age_s}"))
                if nxt["done"].item():
                    break
                td = step_mdp(td)
        label = meta["algorithm"]
    # Hold the last frame for a moment.
    frames.extend([frames[-1]] * 8)
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    imageio.mimsave(args.out, frames, duration=0.08 * args.every, loop=0)
    print(f"{label}: {len(frames)} frames -> {args.out}")


if __name__ == "__main__":
    main()
