"""Control steps per second of FreeFloatingEnv beside a raw ``mujoco.mj_step`` loop.

All contenders run in the same process, interleaved over several rounds, on the same
model and frame skip (10 physics steps of 0.004 s per control step). The table gives the
median over rounds and the ratio to the raw loop.

    python benchmarks/env_throughput.py [--seconds 2] [--rounds 3]
"""

from __future__ import annotations

import argparse
import statistics
import time

import mujoco
import numpy as np
import torch

from torchrl_teleop.envs import FreeFloatingEnv, FreeFloatingSim, SimConfig


def raw_loop(seconds: float) -> float:
    """The floor of what any wrapper can reach: one MjData, ctrl set, mj_step x frame_skip."""
    sim = FreeFloatingSim(SimConfig(num_envs=1), seed=0)
    m, d = sim.models[0], sim.datas[0]
    rng = np.random.default_rng(0)
    actions = rng.uniform(-0.5, 0.5, (1000, 3))
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for k in range(250):
            d.ctrl[:] = actions[k % 1000]
            mujoco.mj_step(m, d, 10)
        mujoco.mj_resetData(m, d)
        n += 250
    return n / (time.perf_counter() - t0)


def env_loop(make, seconds: float) -> float:
    env = make()
    env.set_seed(0)
    td = env.reset()
    n_envs = max(1, env.batch_size.numel())
    gen = torch.Generator().manual_seed(0)
    low, high = env.action_spec.space.low, env.action_spec.space.high
    steps, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        td["action"] = low + (high - low) * torch.rand(low.shape, generator=gen)
        _, td = env.step_and_maybe_reset(td)
        steps += n_envs
    return steps / (time.perf_counter() - t0)


def contenders():
    out = {
        "raw mj_step loop (1 robot)": None,
        "FreeFloatingEnv, 1 env": lambda: FreeFloatingEnv(seed=0),
        "FreeFloatingEnv, num_envs=16": lambda: FreeFloatingEnv(num_envs=16, seed=0),
    }
    try:
        from torchrl.envs import Compose, TransformedEnv

        from torchrl_teleop.transforms import ActionDelay, AugmentState, ObservationDelay

        def delayed(n, threads=1):
            return lambda: TransformedEnv(
                FreeFloatingEnv(num_envs=n, seed=0, physics_threads=threads),
                Compose(ObservationDelay(3), ActionDelay(3), AugmentState()),
            )

        out["+ delay stack (d_o=d_a=3), 1 env"] = delayed(None)
        out["+ delay stack (d_o=d_a=3), num_envs=16"] = delayed(16)
        out["+ delay stack (d_o=d_a=3), num_envs=16, physics_threads=2"] = delayed(16, 2)
    except ImportError:
        pass
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.0, help="seconds per contender per round")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    cs = contenders()
    results = {k: [] for k in cs}
    for _ in range(args.rounds):
        for name, make in cs.items():
            results[name].append(raw_loop(args.seconds) if make is None else env_loop(make, args.seconds))
    raw = statistics.median(results["raw mj_step loop (1 robot)"])
    print(f"| contender | control steps/s (median of {args.rounds}) | ratio to raw |")
    print("| --- | ---: | ---: |")
    for name, vals in results.items():
        med = statistics.median(vals)
        print(f"| {name} | {med:,.0f} | {med / raw:.2f}x |")


if __name__ == "__main__":
    main()
