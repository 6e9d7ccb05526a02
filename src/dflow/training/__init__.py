"""Training: the LightningModule (`task`), checkpoints and resume, optimisers, and the precision and
compile policy the commands share."""
