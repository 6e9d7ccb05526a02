# The domain-shifted test set: the synthetic SPL's 20 sequences in a second look (other grass,
# wall colours, warm light, a higher camera behind a wider lens, dark-shelled robots; see
# dflow.data.synthetic.spl.look), drawn from another seed, every sequence in the test split.
# For testing generalisation only: python -m dflow.eval runs=<run> data=spl_shifted
# Training or validating on it is refused, so it never takes part in model selection.
defaults:
  - spl
  - _self_

root: null             # the synthetic shifted set; data.root=<folder> scores real frames instead
synthetic: &shifted
  look: shifted
  seed: 1
smoke_synthetic: *shifted   # debug=smoke's tiny stand-in keeps the look and seed
