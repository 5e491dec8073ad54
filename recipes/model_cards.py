"""Write (or check) the training command of every model card from its run's stored config.

Each shipped policy's card (``results/model_cards/<name>.md``) gives the command that
trained it, in the recipe's Hydra syntax, between the markers ``<!-- training-command -->``
and ``<!-- /training-command -->``. The command is generated here from the config the run
stored (``config.yaml`` of a Hydra run, or ``config.json`` of the earlier argparse recipe,
translated key by key): the overrides that differ from the recipe's defaults.

    python recipes/model_cards.py            # rewrite the commands in the cards
    python recipes/model_cards.py --check    # exit 1 if a card's command is not the generated one
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

from omegaconf import OmegaConf


from torchrl_teleop.trainers.config import (SCENARIO_DELAYS, DelaySection, TrainConfig, compose_config, flat_config, load_run_config,
                          scenario)
from torchrl_teleop.trainers.run_folder import CONFIG_FILE

ROOT = Path(__file__).resolve().parents[1]
CARDS = ROOT / "results" / "model_cards"
#: The run folder (with its stored config) of each shipped policy.
RUNS = {
    "bsac_d6": "results/grid/c-6/bsac-s0",
    "sacas_d6": "results/grid/c-6/sacas-s0",
    "mapping_d6": "results/grid/c-6/mapping-s0",
    "sac_d6": "results/grid/none/sac-s0",
    "bsac_d6_obstacles": "results/obstacles/runs/side",
    "bsac_d6_obstacle_avoidance": "results/obstacles/runs/finetune-warmup-cobs10-210k",
}
#: The argparse recipe's config.json keys and the Hydra keys that mean the same.
LEGACY_KEYS = {
    "algorithm": "algorithm", "seed": "seed", "delay": "delay.total", "obs_delay": "delay.obs",
    "obs_jitter": "delay.obs_jitter", "action_jitter": "delay.action_jitter", "initial": "delay.initial",
    "num_envs": "env.num_envs", "obstacles": "env.obstacles", "obstacle_layout": "env.obstacle_layout",
    "c_obs": "env.c_obs", "total_frames": "collector.total_frames", "frames_per_batch": "collector.frames_per_batch",
    "init_random_frames": "collector.init_random_frames", "utd": "optim.utd", "batch_size": "optim.batch_size",
    "lr": "optim.lr", "gamma": "optim.gamma", "tau": "optim.tau", "alpha_init": "optim.alpha_init",
    "buffer_size": "buffer.size", "hidden": "network.hidden", "eval_every": "eval.every",
    "eval_episodes": "eval.episodes", "final_eval_episodes": "eval.final_episodes", "out_dir": "run.out_dir",
    "checkpoint_every": "run.checkpoint_every", "threads": "run.threads", "device": "run.device",
    "logger": "logger.backend",
}
#: run.* keys that say how a run was carried out, not what it trains (left out of the command).
_HOW = ("run.resume", "run.if_exists", "run.root")
BEGIN, END = "<!-- training-command -->", "<!-- /training-command -->"
COMMAND = "python recipes/bsac_freefloating.py"


def stored_config(run: str | Path) -> dict:
    """The run's stored config as a flat ``{hydra.key: value}`` dict."""
    run = ROOT / run
    if (run / CONFIG_FILE).exists():
        return flat_config(load_run_config(run / CONFIG_FILE))
    legacy = json.loads((run / "config.json").read_text())
    unknown = sorted(set(legacy) - set(LEGACY_KEYS))
    if unknown:
        raise ValueError(f"{run}/config.json: keys without a Hydra equivalent: {unknown}")
    flat = {LEGACY_KEYS[k]: v for k, v in legacy.items()}
    if "env.obstacles" in flat:
        flat["env.obstacles"] = bool(flat["env.obstacles"])
    # Keys the argparse recipe did not have mean the schema's defaults (what it trained:
    # e.g. one-step targets, plain critics), as for a stored config.yaml without them.
    schema = OmegaConf.structured(TrainConfig)
    schema.delay = OmegaConf.structured(DelaySection)
    for key, value in flat_config(schema).items():
        flat.setdefault(key, value)
    return flat


def _value(v) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    return str(v)


def overrides(stored: dict) -> list[str]:
    """The command-line overrides that give ``stored``: algorithm, seed and the delay
    scenario always, then every other key whose value differs from the recipe's default."""
    delay = {k[len("delay."):]: v for k, v in stored.items() if k.startswith("delay.")}
    name = None
    for d in SCENARIO_DELAYS:
        for kind in ("c", "r"):
            s = OmegaConf.to_container(OmegaConf.structured(scenario(kind, d)))
            if all(s[k] == v for k, v in delay.items()):
                name = f"{kind}-{d}"
                break
        if name:
            break
    base = [f"algorithm={stored['algorithm']}", f"seed={stored['seed']}", f"delay={name or 'c-6'}"]
    defaults = flat_config(compose_config(base))
    out = list(base)
    for key in defaults:  # the schema's order
        if key in ("algorithm", "seed") or key in _HOW or key not in stored:
            continue
        obstacle_key = key in ("env.obstacle_layout", "env.c_obs") and stored.get("env.obstacles")
        if stored[key] != defaults[key] or obstacle_key:  # the obstacle task is spelled out in full
            out.append(f"{key}={_value(stored[key])}")
    return out


def command(name: str) -> str:
    """The training command of shipped policy ``name``, from its run's stored config."""
    return " ".join([COMMAND, *overrides(stored_config(RUNS[name]))])


def render(name: str) -> str:
    return f"{BEGIN}\n```bash\n{command(name)}\n```\n{END}"


def card_command(text: str) -> str | None:
    """The command between the markers of a card's text (None without markers)."""
    m = re.search(re.escape(BEGIN) + r"\n```bash\n(.*?)\n```\n" + re.escape(END), text, re.S)
    return m.group(1) if m else None


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--check", action="store_true", help="change nothing; exit 1 if a card's command is stale or missing")
    args = p.parse_args(argv)
    stale = []
    for name in sorted(RUNS):
        path = CARDS / f"{name}.md"
        text = path.read_text()
        want = command(name)
        if card_command(text) == want:
            continue
        stale.append(name)
        if not args.check:
            if BEGIN not in text:
                raise SystemExit(f"{path}: no {BEGIN} ... {END} block to write the command into")
            text = re.sub(re.escape(BEGIN) + r".*?" + re.escape(END), lambda _: render(name), text, flags=re.S)
            path.write_text(text)
            print(f"{path}: {want}")
    if args.check and stale:
        print(f"stale training commands in {stale}: run python recipes/model_cards.py", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
