# Eval-only: watershed background extraction's distance-transform threshold step on the luma:
# Otsu (inverted), 3x3 opening, L2 distance transform, keep > fraction * max distance.
name: distance_transform
fraction: 0.7
opening_iterations: 2
invert: true
