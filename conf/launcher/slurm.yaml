# @package _global_
# A multirun's jobs on a SLURM cluster: one sbatch job per sweep job (submitted as a job array),
# through submitit. Needs the launchers extra (pip install 'dflow[launchers]').
#   python -m dflow.train -m launcher=slurm experiment=spl_cell_comparison hydra.launcher.partition=gpu
#   python -m dflow.train -m launcher=slurm trainer=ddp trainer.devices=4 trainer.num_nodes=2 ...
# The command waits until every job has finished (run it in tmux on the login node). Each job's
# stdout/stderr is in <sweep dir>/.submitit/<job id>/, its run folder in <sweep dir>/<job num>/.
# The resources below are resolved once for the whole sweep, from the command line's values: a sweep
# over trainer.devices or trainer.num_nodes would ask every job for the same allocation.
defaults:
  - override /hydra/launcher: submitit_slurm

hydra:
  launcher:
    timeout_min: 240         # sbatch --time, minutes; submitit signals the job signal_delay_s before it
    partition: null          # null: the cluster's default partition
    # Lightning's SLURMEnvironment takes every srun task as one DDP process (global rank
    # SLURM_PROCID, GPU SLURM_LOCALID) and stops with a ValueError unless --ntasks-per-node equals
    # trainer.devices and --nodes equals trainer.num_nodes: so one task per GPU. trainer.devices must
    # be a count here, not auto (trainer=ddp's default) or a list of ids: give trainer.devices=4.
    nodes: ${oc.select:trainer.num_nodes,1}
    tasks_per_node: ${trainer.devices}
    gpus_per_node: ${trainer.devices}  # 0 on a CPU-only partition (with trainer=cpu)
    cpus_per_task: 8         # per GPU process: data.num_workers loader workers and torch's own threads
    mem_gb: 32               # per node; memory caching (data.cache) keeps a decoded set in every process
    submitit_folder: ${hydra.sweep.dir}/.submitit/%j
    array_parallelism: 16    # at most this many of the sweep's jobs run at once (sbatch --array=...%16)
    setup:
      # torch's intra-op threads: as many as the CPUs SLURM gave each task, not one per core of the
      # node (where SLURM does not bind tasks to their CPUs, torch sees them all). Plain $VAR: Hydra
      # resolves the launcher's settings twice, so an escaped \${...} would come back as an interpolation.
      - if [ -n "$SLURM_CPUS_PER_TASK" ]; then export OMP_NUM_THREADS=$SLURM_CPUS_PER_TASK; fi
