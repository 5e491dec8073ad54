"""Loading the scripts under recipes/ (and benchmarks/) as modules in the tests."""

import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: Episodes of 50 steps instead of 250 (env.max_episode_steps): the evaluations are most of a
#: tiny run's time, and no test of a tiny run needs the paper's horizon.
SHORT_EPISODES = "env.max_episode_steps=50"
#: A training of a few hundred frames in seconds: the recipe's overrides for tests that run it.
SMALL_RUN = [SHORT_EPISODES, "env.num_envs=2", "collector.frames_per_batch=50", "collector.init_random_frames=100",
             "optim.batch_size=32", "network.hidden=32", "eval.every=100", "eval.episodes=2", "eval.final_episodes=2",
             "run.checkpoint_every=100", "buffer.size=1000", "logger.train_every=100"]


def small_run(*overrides: str) -> list[str]:
    """:data:`SMALL_RUN` with ``overrides`` (``key=value``) in place of its own value of a key,
    or added after it."""
    keys = {o.split("=", 1)[0] for o in overrides}
    return [o for o in SMALL_RUN if o.split("=", 1)[0] not in keys] + list(overrides)


def _load(path: Path, name: str):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def load_recipe(name: str, alias: str | None = None):
    """``recipes/<name>.py`` as a module (``name`` may name a subfolder: ``paper/plot_grid``),
    registered in sys.modules under ``alias`` or the file's stem (its dataclasses look their
    module up there)."""
    path = ROOT / "recipes" / f"{name}.py"
    return _load(path, alias or path.stem)


def load_benchmark(name: str, alias: str | None = None):
    """``benchmarks/<name>.py`` as a module, registered in sys.modules like :func:`load_recipe`."""
    path = ROOT / "benchmarks" / f"{name}.py"
    return _load(path, alias or path.stem)
