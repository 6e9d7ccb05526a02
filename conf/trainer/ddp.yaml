# Distributed data parallel: one process per device, gradients averaged every step.
#   one machine, all its GPUs:  python -m dflow.train trainer=ddp
#   on CPU (gloo), 2 processes: python -m dflow.train trainer=ddp trainer.accelerator=cpu trainer.devices=2
#   several machines: trainer.num_nodes=N, started by torchrun on each node or by SLURM (launcher=slurm)
# data.batch_size stays the batch of one optimiser step, shared among the processes, so the same
# experiment gives the same training on 1 or N devices; metrics are computed over all processes.
defaults:
  - default
strategy: ddp
devices: auto
num_nodes: 1
# batch norm statistics over the whole batch, as on one device (Fast-SCNN, FCN); needs CUDA, so
# it is turned off, with a log line, when the processes run on CPUs
sync_batchnorm: true
