algorithm: rbsac
seed: 1
delay:
  total: 32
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
  max_episode_steps: null
  w_time: 0.0
collector:
  total_frames: 120000
  frames_per_batch: 100
  init_random_frames: 0
optim:
  utd: 1.0
  batch_size: 256
  lr: 0.0003
  actor_lr: null
  gamma: 0.99
  tau: 0.005
  alpha_init: 0.1
  update_after: 5000
  actor_warmup: 5000
  target_entropy: -5.08
  n_step: 1
  actor_polyak: 0.0
  crossq: false
  actor_every: 1
  adam_beta1: 0.9
buffer:
  size: 1000000
network:
  hidden: 256
  layer_norm: false
  init: default
eval:
  every: 10000
  episodes: 20
  final_episodes: 100
  final_seed: 31337
run:
  out_dir: /work/main/results/long_delay/c-32/rbsac-ent-s1
  root: /work/main/results/long_delay
  resume: ''
  init_policy: ''
  if_exists: resume
  checkpoint_every: 10000
  threads: 1
  device: auto
logger:
  backend: csv
  train_every: 1000
