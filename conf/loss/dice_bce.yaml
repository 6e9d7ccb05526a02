# Soft Dice + binary cross-entropy, equal weights (dflow.losses.combined).
name: combined
from_logits: true
reduction: mean
terms:
  - name: dice
    weight: 1.0
    smooth: 1.0
  - name: bce
    weight: 1.0
    pos_weight: null
