# ContextFlow: a context cell at 1/16 and a fine cell at 1/8, both ConvMGU (dflow.models.context_flow).
defaults:
  - /recipe@_global_: whole_frames   # the training keys this model trains best with (conf/recipe)
  - _self_

name: context_flow
colours: [rgb, y]
stem_channels: 16
stem_kernel_size: 7
fine_channels: 32
context_channels: 64
kernel_size: 3
global_context: true
context_layers: 2
batch_norm: true
