# Focal loss (Lin et al. 2017), the paper's "D-Flow_Focal"
name: focal
# the field's weight (1 - alpha the background's); balanced: 1 - the field's share of the training
# labels. Lin et al.'s 0.25: no other value did better on val for D-Flow_small (CHANGELOG.md)
alpha: 0.25
gamma: 2.0
from_logits: true
reduction: mean
