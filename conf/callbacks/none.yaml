# No callbacks: no checkpoints, Lightning's plain progress bar
