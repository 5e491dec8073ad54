# @package _global_
# The paper's Fig. 5 grid: seeds x scenarios x algorithms, 70k env steps per cell.
#
#   python recipes/bsac_freefloating.py -m +grid=fig5                       # 2 side by side, 1 thread each
#   python recipes/bsac_freefloating.py -m +grid=fig5 hydra/launcher=submitit_slurm   # on a Slurm cluster
#   python recipes/bsac_freefloating.py -m +grid=fig5 hydra/launcher=ray             # on a Ray cluster
#
# Rerunning the command skips finished cells (eval.json), resumes partial ones from
# their checkpoints and starts the rest. Cells land in results/grid/<scenario>/<algorithm>-s<seed>/.
# Random scenarios r-d: d_a = d/2, d_o = d/2 + U{0..d/2} (delay.obs_jitter = d/2).
# Delay-free SAC has one folder per seed (results/grid/none/sac-s<seed>): the sweep
# lists it under every scenario, the first entry trains it and the others skip it.
defaults:
  - override /hydra/launcher: local

collector:
  total_frames: 70000
  init_random_frames: 5000
# The paper's learner, pinned: the cells of this grid were trained with it (one-step targets,
# plain critics, learning rate 3e-4), whatever the recipe's defaults become.
optim:
  n_step: 1
  lr: 0.0003
  target_entropy: null  # auto: -dim(A)
network:
  layer_norm: false
run:
  root: results/grid
  if_exists: resume
  threads: 1

hydra:
  sweeper:
    params:
      # seed first: the product varies the first key slowest, so seed 0 of every cell runs first
      seed: 0,1,2
      delay: c-2,c-4,c-6,c-8,r-2,r-4,r-6,r-8
      algorithm: bsac,sacas,mapping,sac
