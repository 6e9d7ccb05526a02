# python -m dflow.summary model=NAME [overrides]: parameters per module and FLOPs per frame
defaults:
  - _self_
  - data: spl
  - model: dflow
  - cell: convmgu
  - colour: null
  - loss: bce           # unused here; an experiment overrides it (dflow summary experiment=spl_fastscnn)
  - paths: default
  - experiment: null
  - override hydra/hydra_logging: disabled
  - override hydra/job_logging: disabled

task_name: summary
profile: false   # also time ms per frame at batch 1 (dflow.evaluation.profiling)

hydra:
  output_subdir: null
  run:
    dir: .
