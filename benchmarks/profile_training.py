"""Where a training iteration's time goes: the recipe's default configuration under cProfile.

    python benchmarks/profile_training.py [--frames 3000] [--random-frames 1000]

Runs ``recipes/bsac_freefloating.py`` (BSAC, delay 6, 4 envs, UTD 1, batch 256, 256x256
networks) for ``--frames`` env steps, of which the first ``--random-frames`` are random
(no updates), with evaluation and checkpoints pushed out of the window, and prints a
markdown table of the cumulative time of the parts of one iteration.
"""

from __future__ import annotations

import argparse
import cProfile
import importlib.util
import pstats
import re
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

PARTS = [
    ("gradient updates (BSACUpdater.update)", r"updater\.py:\d+\(update\)"),
    ("  losses forward (BSACLoss._losses)", r"bsac\.py:\d+\(_losses\)"),
    ("  backward", r"method 'run_backward'"),
    ("  fused Adam + target update", r"updater\.py:\d+\(soft_update\)|adam\.py:\d+\(_fused_adam\)|optimizer\.py:\d+\(wrapper\)"),
    ("replay sampling (ReplayBuffer.sample)", r"replay_buffers/base\.py:\d+\(sample\)"),
    ("collection (Collector.rollout)", r"collectors/_single\.py:\d+\(rollout\)"),
    ("  env step incl. delay transforms (TransformedEnv._step)", r"transforms/_base\.py:1\d{3}\(_step\)"),
    ("    FreeFloatingSim.step (physics + state + reward)", r"_sim\.py:\d+\(step\)"),
    ("      mj_step", r"mj_step"),
    ("    ObservationDelay._step", r"observation_delay\.py:\d+\(_step\)"),
    ("    ActionDelay._step", r"action_delay\.py:\d+\(_step\)"),
    ("    AugmentState._step", r"augment_state\.py:\d+\(_step\)"),
    ("replay writes (ReplayBuffer.extend)", r"replay_buffers/base\.py:\d+\(extend\)"),
]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=3000)
    p.add_argument("--random-frames", type=int, default=1000)
    args = p.parse_args(argv)
    spec = importlib.util.spec_from_file_location("bsac_freefloating", ROOT / "recipes" / "bsac_freefloating.py")
    recipe = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(recipe)

    out = tempfile.mkdtemp(prefix="profile_training_")
    argv_ = [f"collector.total_frames={args.frames}", f"collector.init_random_frames={args.random_frames}",
             f"eval.every={10 * args.frames}", f"run.checkpoint_every={10 * args.frames}",
             "eval.final_episodes=2", f"run.out_dir={out}", "run.if_exists=overwrite"]
    prof = cProfile.Profile()
    prof.enable()
    recipe.main(argv_)
    prof.disable()
    stats = pstats.Stats(prof).stats
    total = sum(v[2] for v in stats.values())
    rows = []
    for label, pattern in PARTS:
        # The largest cumulative time among the matching entries: they lie on one call
        # chain (a wrapper and what it wraps), so adding them up would count twice.
        ct = 0.0
        for (f, line, fn), (_, _, _, cum, _) in stats.items():
            if re.search(pattern, f"{f}:{line}({fn})"):
                ct = max(ct, cum)
        rows.append((label, ct))
    print(f"\n{args.frames} frames ({args.random_frames} random, then UTD 1), total profiled time {total:.1f} s\n")
    print("| part | seconds | share |")
    print("| --- | ---: | ---: |")
    for label, ct in rows:
        print(f"| {label} | {ct:.1f} | {100 * ct / total:.1f}% |")


if __name__ == "__main__":
    main()
