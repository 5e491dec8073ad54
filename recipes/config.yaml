# The training recipe's defaults (schema: torchrl_teleop.train_config.TrainConfig).
# `python recipes/bsac_freefloating.py` trains BSAC at constant delay 6 (d_o = d_a = 3);
# override any field on the command line, e.g. `algorithm=sacas delay=r-4 seed=1`,
# `delay.total=8`, `collector.total_frames=70000`, `run.out_dir=runs/mine`.
defaults:
  - train_schema
  - delay: c-6
  - _self_

hydra:
  run:
    dir: runs/hydra/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: runs/hydra/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
