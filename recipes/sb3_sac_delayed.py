"""Stable-Baselines3's SAC on FreeFloating-v0 behind a delayed teleoperation link.

The Gymnasium route to the delay model: ``gym.make("FreeFloating-v0")`` behind
:class:`torchrl_teleop.envs.wrappers.DelayWrapper` (the TorchRL delay transforms), trained
by an unmodified SB3 ``SAC`` on the augmented state (SB3's critic sees what the actor
sees, as in the SACAS baseline; BSAC's privileged critic needs the belief, which the
wrapper puts in ``info``, and a custom SB3 policy to use it).

    pip install -e ".[sb3]"
    python recipes/sb3_sac_delayed.py --total-steps 70000 --out runs/sb3-sac-d6
    python recipes/sb3_sac_delayed.py --total-steps 70000 --delay 6 --obs-jitter 2 --initial random --out runs/sb3-sac-r6
    python recipes/sb3_sac_delayed.py --evaluate runs/sb3-sac-d6/model.zip --episodes 100 --seed 31337

Writes ``model.zip`` (SB3's format, ``SAC.load``), ``config.json`` and ``eval.json`` to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from torchrl_teleop.envs.wrappers import DelayWrapper
from torchrl_teleop.trainers.run_folder import EVAL_FILE


@dataclass
class Config:
    delay: int = 6
    obs_delay: int | None = None  # None: delay // 2
    obs_jitter: int = 0
    action_jitter: int = 0
    initial: str = "zeros"
    obstacles: str = "none"  # none, side or beyond
    total_steps: int = 70_000
    learning_starts: int = 5_000
    batch_size: int = 256
    buffer_size: int = 1_000_000
    lr: float = 3e-4
    gamma: float = 0.99
    net_arch: str = "256,256"
    num_envs: int = 1
    seed: int = 0
    threads: int = 1
    eval_episodes: int = 20
    out: str = "runs/sb3-sac-d6"


#: The help text of each flag (one per Config field).
HELP = {
    "delay": "round trip d = d_o + d_a in control steps",
    "obs_delay": "downlink delay d_o (default: delay // 2)",
    "obs_jitter": "downlink extra delay, uniform in 0..OBS_JITTER steps",
    "action_jitter": "uplink extra delay, uniform in 0..ACTION_JITTER steps",
    "initial": "the commands in flight at reset",
    "obstacles": "the obstacle task's layout (none: no obstacles)",
    "total_steps": "env steps to train for",
    "learning_starts": "random env steps before SAC's first update",
    "batch_size": "SAC's minibatch size",
    "buffer_size": "SAC's replay buffer size",
    "lr": "Adam learning rate of actor, critics and entropy temperature",
    "gamma": "discount factor",
    "net_arch": "hidden layer widths of actor and critics, comma-separated",
    "num_envs": "envs stepped side by side (gymnasium's vector env)",
    "seed": "seed of SB3, the envs and the evaluation",
    "threads": "torch threads",
    "eval_episodes": "deterministic episodes of the final evaluation",
    "out": "the run folder (model.zip, config.json, eval.json)",
}


def parse_args(argv=None) -> tuple[Config, argparse.Namespace]:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    for name, default in asdict(Config()).items():
        flag = "--" + name.replace("_", "-")
        typ = int if name == "obs_delay" else type(default)
        kw = {"choices": ("zeros", "random")} if name == "initial" else {}
        kw = {"choices": ("none", "side", "beyond")} if name == "obstacles" else kw
        p.add_argument(flag, type=typ, default=default, help=HELP[name], **kw)
    p.add_argument("--evaluate", metavar="MODEL_ZIP", help="evaluate a saved model instead of training")
    p.add_argument("--episodes", type=int, default=100, help="episodes of --evaluate")
    args = p.parse_args(argv)
    cfg = Config(**{k: getattr(args, k) for k in asdict(Config())})
    if cfg.num_envs < 1:
        p.error(f"--num-envs={cfg.num_envs} must be >= 1")
    try:
        tuple(int(h) for h in cfg.net_arch.split(","))
    except ValueError:
        p.error(f"--net-arch={cfg.net_arch!r} must be comma-separated layer widths, e.g. 256,256")
    return cfg, args


def make_env(cfg: Config) -> gym.Env:
    """FreeFloating-v0 (with the chosen obstacles) behind the delay link of ``cfg``."""
    env_kwargs = {} if cfg.obstacles == "none" else {"obstacles": cfg.obstacles}
    env = gym.make("FreeFloating-v0", **env_kwargs)
    return DelayWrapper(env, delay=cfg.delay, obs_delay=cfg.obs_delay, obs_jitter=cfg.obs_jitter,
                        action_jitter=cfg.action_jitter, initial=cfg.initial)


def evaluate(model, cfg: Config, episodes: int, seed: int) -> dict:
    """Deterministic episodes, one env, seeds ``seed, seed + 1, ...``."""
    env = make_env(cfg)
    successes, steps = [], []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        for t in range(1, 10**6):
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
        successes.append(bool(terminated and info["success"]))
        steps.append(t)
    env.close()
    return {"episodes": episodes, "seed": seed, "success_rate": float(np.mean(successes)),
            "steps_mean": float(np.mean(steps)), "steps_std": float(np.std(steps))}


def train(cfg: Config) -> Path:
    from stable_baselines3 import SAC
    from stable_baselines3.common.env_util import make_vec_env

    torch.set_num_threads(cfg.threads)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(asdict(cfg), indent=2) + "\n")
    venv = make_vec_env(lambda: make_env(cfg), n_envs=cfg.num_envs, seed=cfg.seed)
    model = SAC(
        "MlpPolicy", venv, learning_rate=cfg.lr, buffer_size=cfg.buffer_size, learning_starts=cfg.learning_starts,
        batch_size=cfg.batch_size, gamma=cfg.gamma, seed=cfg.seed, device="cpu",
        policy_kwargs={"net_arch": [int(h) for h in cfg.net_arch.split(",")]},
    )
    t0 = time.perf_counter()
    model.learn(total_timesteps=cfg.total_steps)
    wall = time.perf_counter() - t0
    model.save(out / "model.zip")
    result = {"env_steps": cfg.total_steps, "train_wall_s": wall}
    if cfg.eval_episodes:
        result.update(evaluate(model, cfg, cfg.eval_episodes, seed=10_000 + cfg.seed))
    (out / EVAL_FILE).write_text(json.dumps(result, indent=2) + "\n")
    print(f"{cfg.total_steps} env steps in {wall / 60:.1f} min -> {out / 'model.zip'}; {result}")
    return out / "model.zip"


def main(argv=None):
    cfg, args = parse_args(argv)
    if args.evaluate:
        from stable_baselines3 import SAC

        torch.set_num_threads(cfg.threads)
        model = SAC.load(args.evaluate, device="cpu")
        saved = Path(args.evaluate).with_name("config.json")
        if saved.exists():  # evaluate under the link the model was trained on
            cfg = Config(**{**json.loads(saved.read_text()), "out": cfg.out})
        result = evaluate(model, cfg, args.episodes, args.seed)
        print(json.dumps(result))
        return result
    return train(cfg)


if __name__ == "__main__":
    main()
