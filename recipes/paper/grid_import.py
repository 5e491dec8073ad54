"""Count an earlier training run as a cell of the grid, when it is the same configuration.

A run trained with the grid's learning configuration (checked key by key against the
cell's config) for at least the grid's budget becomes the cell: its metrics up to the
budget, its policy at the budget, and a fresh final evaluation on the grid's held-out seed.
Nothing before the budget depends on the total budget (no schedule), so the policy at
70k frames of a longer run is the final policy of a 70k run.

    python recipes/paper/grid_import.py runs/bsac-d6-s0 --policy results/bsac_d6_policy.pt \\
        seed=0 delay=c-6 algorithm=bsac

The cell's ``eval.json`` records ``imported_from`` and the wall-clock of the original run
(trained under another load, so not used for Fig. 6's timing).
"""

from __future__ import annotations


import argparse
import csv
import io
import json
import time
from pathlib import Path

import torch

from torchrl_teleop.evaluation import evaluate

from torchrl_teleop.files import atomic_torch_save, atomic_write_bytes, atomic_write_json

from torchrl_teleop.policies import load_policy
from torchrl_teleop.trainers.config import compose_config, delay_config, run_dir, to_yaml, validate
from torchrl_teleop.trainers.run_folder import CONFIG_FILE, EVAL_FILE, METRICS_FILE, POLICY_FILE

#: The old flat config's names of the grid's learning keys.
OLD_NAMES = {
    "algorithm": "algorithm", "seed": "seed", "env.num_envs": "num_envs", "collector.frames_per_batch": "frames_per_batch",
    "collector.init_random_frames": "init_random_frames", "optim.utd": "utd", "optim.batch_size": "batch_size",
    "optim.lr": "lr", "optim.gamma": "gamma", "optim.tau": "tau", "optim.alpha_init": "alpha_init",
    "buffer.size": "buffer_size", "network.hidden": "hidden", "eval.every": "eval_every", "eval.episodes": "eval_episodes",
    "delay.obs_jitter": "obs_jitter", "delay.action_jitter": "action_jitter", "delay.initial": "initial",
}


def check_same(old: dict, cfg) -> None:
    from omegaconf import OmegaConf

    c = OmegaConf.to_container(cfg, resolve=True)

    def get(dotted):
        v = c
        for part in dotted.split("."):
            v = v[part]
        return v

    bad = {k: (old.get(o), get(k)) for k, o in OLD_NAMES.items() if old.get(o, None) != get(k)}
    if cfg.algorithm != "sac":
        obs = old["obs_delay"] if old.get("obs_delay") is not None else old["delay"] // 2
        new_obs = cfg.delay.obs if cfg.delay.obs is not None else cfg.delay.total // 2
        if old["delay"] != cfg.delay.total or obs != new_obs:
            bad["delay"] = ((old["delay"], obs), (cfg.delay.total, new_obs))
    if old.get("obstacles", 0):
        bad["obstacles"] = (old["obstacles"], 0)
    if old["total_frames"] < cfg.collector.total_frames:
        bad["total_frames"] = (old["total_frames"], f">= {cfg.collector.total_frames}")
    if bad:
        raise SystemExit(f"not the same configuration (old, cell): {bad}")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", help="the earlier run folder (config.json, metrics.csv)")
    p.add_argument("--policy", required=True, help="its policy at the grid's budget")
    p.add_argument("--grid", default="fig5", help='the grid config the cell belongs to (recipes/grid/<GRID>.yaml)')
    p.add_argument("overrides", nargs="+", help="the cell: seed=S delay=SCENARIO algorithm=A")
    args = p.parse_args(argv)
    run = Path(args.run)
    cfg = validate(compose_config([f"+grid={args.grid}", *args.overrides]))
    if cfg.algorithm == "sac":
        from omegaconf import OmegaConf

        cfg = OmegaConf.merge(cfg, {"delay": {"total": 0, "obs": None, "obs_jitter": 0, "action_jitter": 0}})
    old = json.loads((run / "config.json").read_text())
    check_same(old, cfg)
    budget = cfg.collector.total_frames
    actor, meta = load_policy(args.policy)
    if meta.get("frames") != budget or meta["algorithm"] != cfg.algorithm or meta.get("seed", cfg.seed) != cfg.seed:
        raise SystemExit(f"{args.policy}: frames {meta.get('frames')}, algorithm {meta['algorithm']}; the cell needs "
                         f"{budget} frames of {cfg.algorithm}")
    out = run_dir(cfg)
    if (out / EVAL_FILE).exists():
        raise SystemExit(f"{out} is finished already")
    out.mkdir(parents=True, exist_ok=True)
    with open(run / METRICS_FILE, newline="") as f:
        rows = [r for r in csv.DictReader(f) if int(float(r["frames"])) <= budget]
    if int(float(rows[-1]["frames"])) != budget:
        raise SystemExit(f"{run}/{METRICS_FILE} has no row at {budget} frames")
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0].keys()))
    w.writeheader()
    w.writerows(rows)
    atomic_write_bytes(out / METRICS_FILE, buf.getvalue().encode())
    atomic_write_bytes(out / CONFIG_FILE, to_yaml(cfg).encode())
    blob = torch.load(args.policy, map_location="cpu", weights_only=True)  # data only: a crafted pickle cannot run code
    atomic_torch_save(blob, out / POLICY_FILE)
    t0 = time.time()
    final = evaluate(actor, delay_config(cfg), cfg.algorithm,
                     episodes=cfg.eval.final_episodes, seed=cfg.eval.final_seed, env_kwargs=meta.get("env_kwargs") or {})
    from omegaconf import OmegaConf

    last = rows[-1]
    final.update(frames=budget, updates=int(float(last["updates"])), wall_s=float(last["wall_s"]),
                 config=OmegaConf.to_container(cfg, resolve=True),
                 imported_from={"run": str(run), "policy": str(args.policy), "total_frames": old["total_frames"],
                                "note": "wall_s is the original run's, trained under another machine load"})
    atomic_write_json(final, out / EVAL_FILE)
    print(f"{out}: imported from {run}; held-out success {final['success_rate']:.2f} over {final['episodes']} episodes "
          f"(seed {cfg.eval.final_seed}), {time.time() - t0:.0f} s")


if __name__ == "__main__":
    main()
