"""A procedural RoboCup SPL benchmark: a Nao's head-camera view of a soccer field, with weak, carpet and exact labels.

The real task (segmenting the field carpet in a walking robot's camera stream) has no freely
redistributable data set, so this package renders a stand-in for the paper's with the same
difficulties:

* Table. The 20 sequences of the paper's Table "Dataset Information" (DATASET_TABLE), each row
  (frame count, location, lighting, body motion, recording type) driving its scene. `scale`
  scales the frame counts, never below MIN_FRAMES, so every sequence yields clips of 8 frames.
* Venues. The location picks the surroundings every sequence recorded there shares: a German
  competition hall, the UNSW lab, a dark Sydney convention venue, or an outdoor Sydney site where
  trees, buildings and fences stand in front of the sky.
* Geometry. A pinhole with the Nao V6 top camera's field of view about 0.5 m above the ground. A
  Static robot stands while its head pans and tilts slowly; a Dynamic one walks while its head
  scans faster or tracks the ball, so a sequence sweeps from mostly-field to mostly-background views.
* Field. The 5 cm lines are drawn in ground coordinates (perspective-correct) and box-filtered by
  each pixel's footprint, so far lines fade instead of aliasing. The grass has grain, mottling,
  seams, mowing stripes whose lightness flips with the viewing direction, and glare.
* Lighting. Even light at a low, medium or high level; pools under a few lamps; sunlit window
  panes across a dim carpet; floodlit night; a low morning sun behind a tree line.
* Objects. Robots in jerseys, people, furniture, the ball and the goals with translucent nets,
  z-buffered so they occlude the field and each other; robots and people cast soft shadows. Green
  floors, posters, benches and trees keep colour alone from separating field and background.
* Sensor. Flicker, a slow auto-exposure that partly compensates the light, a wandering white
  balance, vignetting, optical and motion blur, noise amplified by the gain, YUV422 chroma.

Three labels per frame, all 0/255: `labels/` is weak, as the paper's hand labels are (polygons
drawn every few frames and carried between them, objects on the field included:
`dflow.data.synthetic.spl.annotator`); `carpet/` is the outline such a person aims at, every ray
that meets the carpet; `exact/` is the carpet actually visible, objects excluded, a subset of
`carpet/`.

Deterministic given the seed: sequence `i` depends only on `(seed, i)` and its frame count, and its
scene not on the resolution (only the auto-exposure's metering sees the rendered pixels). The order
of the random draws is part of the data set: drawing in another order changes every frame.
"""

from __future__ import annotations

from dflow.data.synthetic.spl.generate import (
    BACKGROUND_VALUE,
    CARPET_DIR,
    EXACT_DIR,
    FRAMES_DIR,
    LABELS_DIR,
    SYNTHETIC_VERSION,
    TARGET_VALUE,
    generate_synthetic_spl,
)
from dflow.data.synthetic.spl.table import (
    DATASET_TABLE,
    MIN_FRAMES,
    SEQUENCE_NAMES,
    SPLIT_ROWS,
    SequenceSpec,
    sequence_frame_counts,
)

__all__ = [
    "BACKGROUND_VALUE",
    "CARPET_DIR",
    "DATASET_TABLE",
    "EXACT_DIR",
    "FRAMES_DIR",
    "LABELS_DIR",
    "MIN_FRAMES",
    "SEQUENCE_NAMES",
    "SPLIT_ROWS",
    "SYNTHETIC_VERSION",
    "TARGET_VALUE",
    "SequenceSpec",
    "generate_synthetic_spl",
    "sequence_frame_counts",
]
