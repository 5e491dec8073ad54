# The grid's default launcher on one machine: hydra's joblib launcher, N trainings side
# by side (each at run.threads threads). `hydra.launcher.n_jobs=4` on a bigger machine.
defaults:
  - joblib

n_jobs: 2
batch_size: 1
