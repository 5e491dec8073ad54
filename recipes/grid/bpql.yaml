# @package _global_
# BPQL's setting (Kim et al., NeurIPS 2023; issue 22): a constant total delay of 9 steps,
# d_o = 5 and d_a = 4, on Gymnasium MuJoCo tasks, BSAC beside SACAS ("Augmented SAC") and
# Mapping, seeds 0-2. The tasks and their budgets are recipes/grid/bpql/*.yaml:
# InvertedPendulum-v5 for 150k env steps, HalfCheetah-v5 for 200k.
#
#   python recipes/bsac_freefloating.py -m +grid=bpql
#   python recipes/bsac_freefloating.py -m +grid=bpql +grid/bpql=half_cheetah algorithm=bsac   # a part of it
#
# BPQL's hyper-parameters where they state them: 2 x 256 networks, batch 256, replay 1M,
# updates after 10k random steps, one update per env step (UTD 1), one env. Deterministic
# evaluation every 5k steps on 10 episodes (each as long as the task's TimeLimit, 1000
# steps). Rerunning the command skips finished cells (eval.json), resumes partial ones and
# starts the rest. Cells land in results/gym_benchmark/<task>/d9-o5-jo0-ja0/<algorithm>-s<seed>/.
defaults:
  - override /hydra/launcher: local

delay:
  total: 9
  obs: 5
env:
  name: gym
  num_envs: 1
collector:
  frames_per_batch: 100
  init_random_frames: 10000
optim:  # BPQL's learner: one-step targets, plain critics, learning rate 3e-4
  utd: 1.0
  batch_size: 256
  n_step: 1
  lr: 0.0003
  target_entropy: null  # auto: -dim(A)
buffer:
  size: 1000000
network:
  hidden: 256
  layer_norm: false
eval:
  every: 5000
  episodes: 10
  final_episodes: 10
run:
  root: results/gym_benchmark
  if_exists: resume
  threads: 1

hydra:
  sweeper:
    params:
      # seed first: the product varies the first key slowest, so seed 0 of every cell runs first
      seed: 0,1,2
      +grid/bpql: inverted_pendulum,half_cheetah
      algorithm: bsac,sacas,mapping
