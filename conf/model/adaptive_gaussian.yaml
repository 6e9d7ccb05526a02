# Eval-only: as adaptive_mean against a Gaussian-weighted window (cv2 ADAPTIVE_THRESH_GAUSSIAN_C).
name: adaptive_gaussian
block_size: 51
relative_offset: 0.2
offset: 0.0
