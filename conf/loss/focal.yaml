# Focal loss (Lin et al. 2017), the paper's "D-Flow_Focal"
name: focal
alpha: 0.25
gamma: 2.0
from_logits: true
reduction: mean
