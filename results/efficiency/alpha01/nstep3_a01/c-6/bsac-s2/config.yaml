algorithm: bsac
seed: 2
delay:
  total: 6
  obs: null
  obs_jitter: 0
  action_jitter: 0
  initial: zeros
  history: null
  age_scale: link
env:
  name: freefloating
  id: ''
  kwargs: {}
  num_envs: 4
  obstacles: false
  obstacle_layout: side
  c_obs: -1.0
  terminate_on_collision: false
  randomize_faults: false
  randomize_friction: false
collector:
  total_frames: 40000
  frames_per_batch: 100
  init_random_frames: 5000
optim:
  utd: 1.0
  batch_size: 256
  lr: 0.001
  actor_lr: null
  gamma: 0.99
  tau: 0.005
  alpha_init: 0.1
  actor_warmup: 0
  target_entropy: -6.0
  n_step: 3
  actor_polyak: 0.0
buffer:
  size: 1000000
network:
  hidden: 256
  layer_norm: true
eval:
  every: 5000
  episodes: 20
  final_episodes: 100
  final_seed: 31337
run:
  out_dir: /work/main/runs/eff_a01/fast/c-6/bsac-s2
  root: ''
  resume: ''
  init_policy: ''
  if_exists: resume
  checkpoint_every: 5000
  threads: 1
  device: auto
logger:
  backend: csv
  train_every: 1000
