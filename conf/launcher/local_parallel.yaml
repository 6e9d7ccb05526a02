# @package _global_
# A multirun's jobs, n_jobs at a time on this machine, each in a worker process of its own (joblib's
# loky backend). Needs the launchers extra (pip install 'dflow[launchers]').
#   python -m dflow.train -m launcher=local_parallel loss=bce,focal,dice
#   python -m dflow.train -m launcher=local_parallel hydra.launcher.n_jobs=4 experiment=spl_cell_comparison
# Threads: joblib starts each worker with OMP_NUM_THREADS (and MKL_, OPENBLAS_... NUM_THREADS) set to
# max(cores // n_jobs, 1), and torch takes OMP_NUM_THREADS as its intra-op thread count, so the jobs
# share the cores instead of each spinning a thread per core; nothing needs setting here. An
# OMP_NUM_THREADS exported in the shell is passed to the workers instead.
# GPUs: every job trains on the same device(s) (trainer.devices), so n_jobs > 1 on one GPU only pays
# for models small enough to leave it idle part of the time, as D-Flow's are.
defaults:
  - override /hydra/launcher: joblib

hydra:
  launcher:
    n_jobs: 2        # jobs at once; -1: one per core (each then gets one torch thread)
