# The training recipe's defaults (schema: recipes/train_config.py: TrainConfig).
# `python recipes/bsac_freefloating.py` trains BSAC at constant delay 6 (d_o = d_a = 3);
# override any field on the command line, e.g. `algorithm=sacas delay=r-4 seed=1`,
# `delay.total=8`, `collector.total_frames=70000`, `run.out_dir=runs/mine`.
# `+preset=smoke` (recipes/preset/smoke.yaml) trains and evaluates in under a minute.
defaults:
  - train_schema
  - delay: c-6
  - _self_
  # Hydra's own output off: a run writes only into its run folder (run.out_dir), nothing
  # under runs/hydra/ and no <script>.log in the working directory; logs go to stdout.
  - override hydra/job_logging: stdout

# The learner (measured in docs/benchmarks.md#training-efficiency): 3-step targets, LayerNorm
# critics, learning rate 1e-3, entropy target -6, 40k env steps. The schema's own defaults (recipes/train_config.py)
# are the paper's one-step learner at 3e-4, which is what a stored run config without these
# keys means; the grids of recipes/grid/ pin it. `optim.n_step=1 network.layer_norm=false
# optim.lr=0.0003 collector.total_frames=100000` trains the paper's way.
collector:
  total_frames: 40000
optim:
  n_step: 3
  lr: 0.001
  target_entropy: -6.0  # -2 dim(A): a less random policy, whose mean (the deterministic evaluation) captures sooner
network:
  layer_norm: true

hydra:
  output_subdir: null
  run:
    dir: .
  sweep:  # a multirun (-m) keeps only its multirun.yaml here, overwritten by the next one
    dir: runs/hydra
    subdir: .
  job:
    chdir: false
