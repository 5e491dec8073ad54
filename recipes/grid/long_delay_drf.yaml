# @package _global_
# BSAC with domain randomisation over the faults of long_delay_dr.yaml (weak actuators, a
# periodic joint failure) and, on half the training robots, unmodelled joint friction
# (env.randomize_friction: dry friction U[0, 0.15] N m and viscous damping U[0, 0.75] N m s
# per joint, envs.FaultRandomization(friction_prob=0.5)). The nominal-model predictor keeps
# friction-free dynamics; this variant is trained to meet robots that have it.
#
#   python recipes/bsac_freefloating.py -m +grid=long_delay_drf
#
# Cells land beside the long_delay grid's: results/long_delay/<scenario>/bsac-drf-s<seed>/.
defaults:
  - override /hydra/launcher: local

collector:
  total_frames: 120000
  init_random_frames: 5000
# The paper's learner, pinned: the cells of this grid were trained with it (one-step targets,
# plain critics, learning rate 3e-4), whatever the recipe's defaults become.
optim:
  n_step: 1
  lr: 0.0003
  target_entropy: null  # auto: -dim(A)
network:
  layer_norm: false
env:
  randomize_faults: true
  randomize_friction: true
run:
  root: results/long_delay
  if_exists: resume
  threads: 1

hydra:
  sweeper:
    params:
      seed: 0,1,2
      algorithm: bsac
      delay: c-64,c-32,r-32,c-16
