# Run folders: logs/<task>/runs/<run_name> for one run, logs/<task>/multiruns/<run_name>/<n> for
# sweeps. run_name is the start time unless it is given: a named run has a folder that the same
# command finds again, which is what resuming with ckpt_path=last needs.
run:
  dir: ${paths.log_dir}/${task_name}/runs/${run_name}
sweep:
  dir: ${paths.log_dir}/${task_name}/multiruns/${run_name}
  subdir: ${hydra.job.num}
job:
  chdir: false
