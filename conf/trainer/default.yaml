# Arguments of lightning.Trainer. accelerator=auto runs on CUDA when present, else CPU.
accelerator: auto
devices: 1
max_epochs: 4
precision: auto       # auto: bf16 autocast where the CPU/GPU has native bf16, else fp32 (or fp16 on old GPUs)
log_every_n_steps: 10
gradient_clip_val: 1.0
deterministic: false
# validate (window and streaming, at full size) after every 2nd epoch: the best
# checkpoint is chosen among those. A pass over the val split costs about as much as an epoch
# of the default training on a 2-core CPU (docs/training.md)
check_val_every_n_epoch: 2
