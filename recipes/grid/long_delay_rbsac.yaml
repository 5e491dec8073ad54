# @package _global_
# Residual predictive BSAC (algorithm=rbsac: the actor is a residual policy on a box of
# +-0.25 around the tuned predictive controller's command, modules.ResidualBox) on the long
# links, started warm so that the first updates meet a critic of the predictor's behaviour:
# the residual actor collects from the first frame (no uniform random phase), the updates
# start after 5k frames, the first 5k of them train the critic alone (actor and temperature
# frozen), and the temperature starts small (docs/algorithms.md).
#
#   python recipes/bsac_freefloating.py -m +grid=long_delay_rbsac
#   python recipes/bsac_freefloating.py -m +grid=long_delay_rbsac delay=c-32 seed=0      # one cell
#
# Cells land beside the long_delay grid's: results/long_delay/<scenario>/rbsac-s<seed>/.
defaults:
  - override /hydra/launcher: local

collector:
  total_frames: 120000
  init_random_frames: 0
# The paper's learner, pinned, as in the other long-delay grids; the warm start on top.
optim:
  n_step: 1
  lr: 0.0003
  target_entropy: null  # auto: -dim(A)
  update_after: 5000
  actor_warmup: 5000
  alpha_init: 0.1
network:
  layer_norm: false
run:
  root: results/long_delay
  if_exists: resume
  threads: 1

hydra:
  sweeper:
    params:
      seed: 0,1,2
      algorithm: rbsac
      delay: c-32,r-32,c-64,c-16
