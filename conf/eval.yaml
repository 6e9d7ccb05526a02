# python -m dflow.eval [ckpt_path=...] [runs=<run or sweep dir>] [models=[...]] [overrides]
# Scores every model on the same clips of one split; writes metrics.json, results.md and
# qualitative.png to the run folder.
defaults:
  - data: spl
  - model: dflow        # evaluated when neither ckpt_path, runs nor models is given (eval-only models)
  - cell: convmgu
  - colour: null
  - loss: bce           # for the loss column only
  - trainer: default
  - paths: default
  - hydra: default
  - experiment: null
  - debug: null
  - _self_              # last: the eval settings below win over the groups' own

task_name: eval
run_name: ${now:%Y-%m-%d}_${now:%H-%M-%S}   # the results folder: logs/eval/runs/<run_name>
seed: 42
ckpt_path: null         # a checkpoint of dflow.train
runs: null              # a run or sweep folder of dflow.train (or a list): each run's best checkpoint
models: null            # eval-only models by config name, e.g. [adaptive_mean, adaptive_gaussian, distance_transform]
split: test             # test | val
allow_other_data: false # true: score runs on other data than they trained on (data=spl_shifted, another root)
figure_frames: 4        # rows of qualitative.png: evenly spaced clips of the split
allocator: reuse        # reuse | system: see dflow.training.memory
engines: []             # also stream each trained model in these engines: onnxruntime, openvino,
                        # onnxruntime-int8, openvino-int8, openvino-bf16 (dflow.evaluation.engines)

data:
  eval_clip_stride: 1   # every frame: temporal agreement then compares consecutive frames

trainer:
  precision: 32-true    # reference numbers in fp32; precision=auto uses bf16 where the CPU has it

quality:                # dflow.callbacks.quality.SegmentationQuality
  sample_size: 1024
  features: rgb
  seed: 0
streaming:              # dflow.callbacks.streaming.StreamingQuality
  drift_frames: 10
  window_drift: true    # window-mode Dice on the same first / last frames: drift against harder frames
profile:                # dflow.callbacks.profiler.InferenceProfiler
  frames: 30
  warmup: 5
progress_bar:
  _target_: dflow.callbacks.progress.progress_bar
  refresh_rate: 1
  log_refresh_rate: 20
