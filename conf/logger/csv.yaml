csv:
  _target_: lightning.pytorch.loggers.CSVLogger
  save_dir: ${paths.output_dir}
  name: csv
  version: null  # csv/version_N per session: a resume (ckpt_path=last) keeps the earlier sessions' rows
