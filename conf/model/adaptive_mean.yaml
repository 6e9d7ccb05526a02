# Eval-only: field = luma at least relative_offset below the mean of a block_size window
# (rUNSWift's handcrafted thresholding). relative_offset: 0 is cv2.adaptiveThreshold(MEAN_C, offset).
name: adaptive_mean
block_size: 51
relative_offset: 0.2
offset: 0.0
