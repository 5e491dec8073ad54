# @package _global_
# BSAC with domain randomisation over the faults that break a nominal-model predictor
# (env.randomize_faults: each training robot draws weak actuators and a periodic joint
# failure at every reset, envs.FaultRandomization), on the long links of long_delay.yaml.
# Evaluated on the nominal robot (eval.json) and, by recipes/evaluate_long_delay.py, under
# the mismatch cases, including faults it was not trained on (friction, other periods).
#
#   python recipes/bsac_freefloating.py -m +grid=long_delay_dr
#
# Cells land beside the long_delay grid's: results/long_delay/<scenario>/bsac-dr-s<seed>/.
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
