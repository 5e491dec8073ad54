algorithm: bsac
seed: 1
delay:
  total: 9
  obs: 5
  obs_jitter: 0
  action_jitter: 0
  initial: zeros
  history: null
  age_scale: link
env:
  name: gym
  id: HalfCheetah-v5
  kwargs: {}
  num_envs: 1
  obstacles: false
  obstacle_layout: side
  c_obs: -1.0
  terminate_on_collision: false
  randomize_faults: false
  randomize_friction: false
  max_episode_steps: null
collector:
  total_frames: 200000
  frames_per_batch: 100
  init_random_frames: 10000
optim:
  utd: 1.0
  batch_size: 256
  lr: 0.0003
  actor_lr: null
  gamma: 0.99
  tau: 0.005
  alpha_init: 1.0
  update_after: null
  actor_warmup: 0
  target_entropy: null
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
  init: orthogonal
eval:
  every: 5000
  episodes: 10
  final_episodes: 10
  final_seed: 31337
run:
  out_dir: ''
  root: /work/main/results/gym_benchmark/orthogonal
  resume: ''
  init_policy: ''
  if_exists: resume
  checkpoint_every: 10000
  threads: 1
  device: auto
logger:
  backend: csv
  train_every: 1000
