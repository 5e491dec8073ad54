"""Train BSAC (or a baseline) on FreeFloating (or any Gymnasium / dm_control task) under teleoperation delays.

A Hydra app: the schema is :class:`torchrl_teleop.trainers.TrainConfig`, the defaults are
``recipes/config.yaml`` beside this file, the loop is
:class:`torchrl_teleop.trainers.OffPolicyTrainer`.

    python recipes/bsac_freefloating.py                             # BSAC, constant delay 6 (d_o = d_a = 3)
    python recipes/bsac_freefloating.py algorithm=sacas             # or mapping, sac (delay-free), adsac, vdpo
    python recipes/bsac_freefloating.py delay=r-6 seed=1            # random delay: d_a = 3, d_o = 3 + U{0..3}
    python recipes/bsac_freefloating.py delay.total=8 delay.obs_jitter=2 collector.total_frames=200000
    python recipes/bsac_freefloating.py env.obstacles=true env.c_obs=-10   # the obstacle task
    python recipes/bsac_freefloating.py env.name=gym env.id=HalfCheetah-v5 delay.total=9 delay.obs=5   # any Gymnasium id
    python recipes/bsac_freefloating.py env.name=dm_control env.id=cartpole/swingup   # any dm_control suite task
    python recipes/bsac_freefloating.py run.resume=runs/bsac-c-6-s0       # continue a stopped run
    python recipes/bsac_freefloating.py -m +grid=fig5                     # the paper's Fig. 5 grid (resumable)
    python recipes/evaluate.py runs/bsac-c-6-s0/policy.pt --episodes 100 --seed 7 --json runs/eval.json

A run writes into its folder (``run.out_dir``, default ``runs/<algorithm>-<scenario>-s<seed>``):
``config.yaml`` (the full resolved config), ``metrics.csv`` (a row per evaluation),
``train_metrics.csv`` (a row every ``logger.train_every`` frames), ``checkpoint.pt``
(atomic, every ``run.checkpoint_every`` frames), ``policy.pt`` (the latest policy, small),
``policy_best.pt`` (the best periodic evaluation so far), ``snapshots/policy_<frames>.pt``
(the policy at every evaluation), ``eval.json`` (the final evaluation on
``eval.final_episodes`` episodes of the held-out seed ``eval.final_seed``) and, for
``logger.backend`` tensorboard, wandb or mlflow, ``logs/`` (rebuilt from the csv files at
every start and resume; the csv backend is ``metrics.csv`` and ``train_metrics.csv``).

A folder that already holds a run is never overwritten silently: ``run.if_exists=error``
(the default) refuses, ``resume`` skips a finished run and continues a partial one,
``overwrite`` starts again.
"""

from __future__ import annotations

import os
from pathlib import Path

import hydra
from omegaconf import DictConfig

from torchrl_teleop.trainers import compose_config, register_configs, run
from torchrl_teleop.trainers.run_folder import LAUNCHER_ENV

HERE = Path(__file__).resolve().parent
register_configs()


def main(overrides=None) -> dict | None:
    """Runs the recipe with command-line style ``overrides`` (for tests and scripts)."""
    overrides = list(overrides or [])
    return run(compose_config(overrides, config_dir=HERE), overrides)


@hydra.main(version_base="1.3", config_path=".", config_name="config")
def cli(cfg: DictConfig) -> float | None:
    from hydra.core.hydra_config import HydraConfig

    final = run(cfg, HydraConfig.get().overrides.task)
    if final is None:
        return None
    return final["return_mean"] if final["success_rate"] is None else final["success_rate"]


if __name__ == "__main__":
    os.environ[LAUNCHER_ENV] = str(os.getpid())  # the jobs of a grid end with this process
    cli()
