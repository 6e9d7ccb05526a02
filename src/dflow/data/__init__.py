"""Data sets and the data module: clips of consecutive frames, each labelled by its last frame's mask."""
