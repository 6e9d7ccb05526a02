# FCN-8s with a VGG16(-BN) encoder, single frame: 33,610,563 parameters (paper: 32M).
# fc6/fc7 as 1x1 convolutions at 4096 channels is the head nearest to 32M; fc_kernel: 7 gives the
# original FCN (134M); batch_norm: false gives plain VGG16 (33,602,115). Trained from scratch.
name: fcn_vgg
head: fcn8s          # fcn32s | fcn16s | fcn8s
fc_channels: 4096
fc_kernel: 1
batch_norm: true
dropout: 0.5
