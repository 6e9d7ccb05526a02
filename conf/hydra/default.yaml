# Run folders: logs/<task>/runs/<time> for one run, logs/<task>/multiruns/<time>/<n> for sweeps.
run:
  dir: ${paths.log_dir}/${task_name}/runs/${now:%Y-%m-%d}_${now:%H-%M-%S}
sweep:
  dir: ${paths.log_dir}/${task_name}/multiruns/${now:%Y-%m-%d}_${now:%H-%M-%S}
  subdir: ${hydra.job.num}
job:
  chdir: false
