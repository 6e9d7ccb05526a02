# Binary cross-entropy (the paper's default loss)
name: bce
from_logits: true
reduction: mean
pos_weight: null
