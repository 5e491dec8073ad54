"""Per-step cost of the delay stack (ObservationDelay, ActionDelay, AugmentState).

Steps the bare env and the same env wrapped in the full delay stack, with 1 and
16 envs, interleaved over several rounds in the same process, and prints a
markdown table of env steps per second (median over rounds) and the ratio
delayed / bare. Uses FreeFloatingEnv when it imports, else torchrl's
ContinuousActionVecMockEnv (the output says which).

    python benchmarks/transform_overhead.py [--seconds 1.5] [--rounds 3]
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from torchrl.envs import Compose, SerialEnv, TransformedEnv

from torchrl_teleop.transforms import ActionDelay, AugmentState, ObservationDelay

try:
    from torchrl_teleop.envs import FreeFloatingEnv
except ImportError:  # the simulator is optional for this measurement
    FreeFloatingEnv = None

# The paper's default setting: d = 6 split evenly, and the same with a
# random downlink delay of up to 2 extra steps.
CONFIGS = {
    "d_o=3, d_a=3": dict(d_o=3, xi_o=0, d_a=3, xi_a=0),
    "d_o=3+U{0..2}, d_a=3+U{0..2}": dict(d_o=3, xi_o=2, d_a=3, xi_a=2),
}


def make_base(num_envs: int):
    if FreeFloatingEnv is not None:
        return FreeFloatingEnv(num_envs=num_envs, seed=0) if num_envs > 1 else FreeFloatingEnv(seed=0)
    from torchrl.testing.mocking_classes import ContinuousActionVecMockEnv

    if num_envs == 1:
        return ContinuousActionVecMockEnv()
    return SerialEnv(num_envs, ContinuousActionVecMockEnv)


def make_delayed(num_envs: int, d_o: int, xi_o: int, d_a: int, xi_a: int):
    return TransformedEnv(
        make_base(num_envs),
        Compose(ObservationDelay(d_o, jitter=xi_o), ActionDelay(d_a, jitter=xi_a), AugmentState()),
    )


def steps_per_second(env, seconds: float) -> float:
    td = env.reset()
    n_envs = max(1, env.batch_size.numel())
    spec = env.action_spec
    gen = torch.Generator().manual_seed(0)
    low, high = spec.space.low, spec.space.high
    actions = [low + (high - low) * torch.rand(low.shape, generator=gen) for _ in range(64)]
    for i in range(20):  # warm-up
        td["action"] = actions[i % 64]
        _, td = env.step_and_maybe_reset(td)
    steps, i, t0 = 0, 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        td["action"] = actions[i % 64]
        _, td = env.step_and_maybe_reset(td)
        steps += n_envs
        i += 1
    return steps / (time.perf_counter() - t0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=1.5, help="per measurement")
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    name = "FreeFloatingEnv" if FreeFloatingEnv is not None else "ContinuousActionVecMockEnv"
    print(f"base env: {name} (torch threads: 1, median of {args.rounds} rounds)\n")
    rows = []
    for num_envs in (1, 16):
        envs = {"bare": make_base(num_envs)}
        for cname, cfg in CONFIGS.items():
            envs[cname] = make_delayed(num_envs, **cfg)
        results = {k: [] for k in envs}
        for _ in range(args.rounds):
            for k, env in envs.items():
                results[k].append(steps_per_second(env, args.seconds))
        bare = statistics.median(results["bare"])
        rows.append((num_envs, "bare", bare, 1.0))
        for cname in CONFIGS:
            med = statistics.median(results[cname])
            rows.append((num_envs, cname, med, med / bare))
        for env in envs.values():
            env.close()
    print("| num_envs | stack | env steps/s | ratio to bare |")
    print("| ---: | --- | ---: | ---: |")
    for num_envs, cname, sps, ratio in rows:
        print(f"| {num_envs} | {cname} | {sps:,.0f} | {ratio:.2f} |")


if __name__ == "__main__":
    main()
