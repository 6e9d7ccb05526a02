# @package _global_
# An Optuna (TPE) search for D-Flow_small on SPL: learning rate, loss and width, maximising the
# val Dice that dflow.train returns. Needs the optuna extra (pip install 'dflow[optuna]').
#   python -m dflow.train -m hparams_search=spl_optuna
#   python -m dflow.train -m experiment=spl_dflow_small_bce hparams_search=spl_optuna  # its 20 epochs
#   python -m dflow.train -m hparams_search=spl_optuna launcher=local_parallel hydra.sweeper.n_jobs=2
# Each trial is a job folder <sweep dir>/<n>/ (its .hydra/overrides.yaml holds the sampled values);
# <sweep dir>/optimization_results.yaml holds best_params and best_value.
defaults:
  - override /data: spl
  - override /model: dflow_small
  - override /hydra/sweeper: optuna

hydra:
  hydra_logging:
    loggers:
      alembic:                   # optuna imports it, and it logs a line per plugin it loads
        level: WARNING
  sweeper:
    direction: maximize          # dflow.train returns its best epoch's val/dice_stream (val/dice without sequences)
    study_name: spl_dflow_small
    # null: in memory, the study lives as long as the command. sqlite:///<file>.db keeps it, and the
    # same command then adds n_trials to it; give it another sampler seed, or its first random
    # trials are drawn again
    storage: null
    n_trials: 20
    # trials asked for (and handed to the launcher) at once; more than 1 only pays with a launcher
    # that runs them side by side (launcher=local_parallel, launcher=slurm)
    n_jobs: 1
    sampler:
      _target_: optuna.samplers.TPESampler
      seed: 42                   # the same trials again for the same command
      n_startup_trials: 10       # random trials before TPE models the good ones
    params:
      optim.lr: tag(log, interval(0.0003, 0.03))   # log scale: as many tries per decade
      loss: choice(bce, focal, dice)
      # a list value is one choice; Optuna keeps it as its override text, "[10,10]"
      model.hidden_channels: choice([10,10], [20,20], [30,30])
