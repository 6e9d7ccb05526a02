# Soft Dice loss: 1 - Dice per image
name: dice
smooth: 1.0
from_logits: true
reduction: mean
