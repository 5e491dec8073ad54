# @package _global_
# Long teleoperation links: 0.64 / 1.28 / 2.56 s round trip at T_m = 0.04 s, and
# r-32 (d_a = 16, d_o = 16 + U{0..16}). K = the link's largest lag (64 at c-64: x_t is
# 37 + 64 x 3 + 1 = 230 wide). The episode stays 250 steps.
#
#   python recipes/bsac_freefloating.py -m +grid=long_delay            # 2 side by side, 1 thread each
#
# Rerunning the command skips finished cells (eval.json), resumes partial ones from their
# checkpoints and starts the rest. Cells land in results/long_delay/<scenario>/<algorithm>-s<seed>/;
# delay-free SAC (the ceiling) in results/long_delay/none/sac-s<seed>. The budget can be raised
# on a rerun (collector.total_frames is a resumable change): finished cells then stay finished.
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
run:
  root: results/long_delay
  if_exists: resume
  threads: 1

hydra:
  sweeper:
    params:
      # seed first: the product varies the first key slowest, so seed 0 of every cell runs first;
      # then BSAC on every link before the baselines. Delay-free SAC (the ceiling, delay-independent)
      # trains once per seed, last.
      seed: 0,1,2
      algorithm: bsac,sacas,adsac,vdpo,sac
      delay: c-64,c-32,r-32,c-16
