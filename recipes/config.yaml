# The training recipe's defaults (schema: torchrl_teleop/trainers/config.py: TrainConfig).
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

# The learner is the paper's one-step SAC (the schema's defaults), the configuration of every
# committed grid. `make run` trains `+preset=crossq` (recipes/preset/crossq.yaml: CrossQ critics
# and a Polyak-averaged actor, 40k env steps), measured in docs/benchmarks.md#training-efficiency
# to reach a held-out 0.95 in under half the env steps and wall clock of these defaults.

hydra:
  output_subdir: null
  run:
    dir: .
  sweep:  # a multirun (-m) keeps only its multirun.yaml here, overwritten by the next one
    dir: runs/hydra
    subdir: .
  job:
    chdir: false
