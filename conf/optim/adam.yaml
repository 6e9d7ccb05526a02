name: adam
lr: 0.003
weight_decay: 0.0
scheduler: cosine      # cosine | none (cosine anneals over trainer.max_epochs, or trainer.max_steps where it ends the run first)
