# Where things go. Override with the environment variables or on the command line.
log_dir: ${oc.env:DFLOW_LOG_DIR,logs}
cache_dir: ${oc.env:DFLOW_CACHE_DIR,'~/.cache/dflow'}
output_dir: ${hydra:runtime.output_dir}
checkpoint_dir: ${paths.output_dir}/checkpoints   # where a run's checkpoints go, and ckpt_path=last looks
