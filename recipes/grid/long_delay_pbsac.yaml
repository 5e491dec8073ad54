# @package _global_
# Predictive BSAC (algorithm=pbsac: the actor also reads the nominal-model forecast of the
# state at which its command acts, controllers.NominalForecast) trained with the fault
# randomisation of long_delay_dr.yaml (weak actuators and a periodic joint failure per robot
# and episode), so that it learns where the forecast is wrong. Compared in
# recipes/evaluate_long_delay.py with BSAC, fault-randomised BSAC and the predictor itself.
#
#   python recipes/bsac_freefloating.py -m +grid=long_delay_pbsac
#   python recipes/bsac_freefloating.py -m +grid=long_delay_pbsac delay=c-32 seed=0      # one cell
#   python recipes/bsac_freefloating.py -m +grid=long_delay algorithm=pbsac delay=c-32   # without the faults
#
# Cells land beside the long_delay grid's: results/long_delay/<scenario>/pbsac-dr-s<seed>/.
defaults:
  - override /hydra/launcher: local

collector:
  total_frames: 120000
  init_random_frames: 5000
# The paper's learner, pinned, as in the other long-delay grids.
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
      algorithm: pbsac
      delay: c-32,c-64,r-32,c-16
