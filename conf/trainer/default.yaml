# Arguments of lightning.Trainer. accelerator=auto runs on CUDA when present, else CPU.
accelerator: auto
devices: 1
max_epochs: 4
precision: auto       # auto: bf16 autocast where the CPU/GPU has native bf16, else fp32 (or fp16 on old GPUs)
log_every_n_steps: 10
gradient_clip_val: 1.0
deterministic: false
# validate (window and streaming, at full size) after every 4th epoch and after the last
# (SegmentationTask): the best checkpoint is chosen among those. The default run's 4 epochs
# validate once, at the end: on a CPU a pass over the val split at 320x240 costs more than an
# epoch of its training. The paper's experiment recipes validate every epoch
check_val_every_n_epoch: 4
