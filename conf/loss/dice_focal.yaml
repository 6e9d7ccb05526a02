# Soft Dice + focal loss, equal weights (dflow.losses.combined): Dice for the overlap of the whole
# area, focal for the pixels still wrong. loss.terms.1.alpha=0.5 and the like set a term's keys.
name: combined
from_logits: true
reduction: mean
terms:
  - name: dice
    weight: 1.0
    smooth: 1.0
  - name: focal
    weight: 1.0
    alpha: 0.25
    gamma: 2.0
