# @package _global_
# The CrossQ learner (Bhatt et al., ICLR 2024) in BSAC, what `make run` trains:
# batch-normalised critics trained without target networks, the actor and temperature every
# 3rd update, Adam beta1 0.5, learning rate 1e-3, one-step targets; the policy that is
# evaluated and shipped is a Polyak average of the actor (rho 0.999 per update), which keeps
# the held-out success from dipping late in the run. 40,000 env steps, the budget measured in
# docs/benchmarks.md#training-efficiency (benchmarks/training_efficiency.py's variant "crossq_polyak").
#
#   python recipes/bsac_freefloating.py +preset=crossq                     # BSAC, constant delay 6
#   python recipes/bsac_freefloating.py +preset=crossq delay=c-8 seed=1
collector:
  total_frames: 40000
optim:
  crossq: true
  actor_every: 3
  adam_beta1: 0.5
  lr: 0.001
  actor_polyak: 0.999
