"""A procedural RoboCup SPL benchmark: a Nao's head-camera view of a soccer field, with weak, carpet and exact labels.

The real task (the field carpet in a walking robot's camera stream) has no freely redistributable
data set, so this renders a stand-in with its difficulties, a module each: the 20 sequences of the
paper's Table "Dataset Information" (`table`; `scale` scales their frame counts), each row choosing
its venue, lighting, and the robot's walk and head scan (views sweeping from mostly field to mostly
background); a perspective-correct field whose far lines fade instead of aliasing; occluding,
shadow-casting objects and green distractors, so colour alone cannot separate field and background;
and the Nao camera's sensor faults.

Three labels per frame, all 0/255: `labels/` is weak, as the paper's hand labels are (polygons
drawn every few frames and carried between them, objects on the field included: `annotator`);
`carpet/` is the outline such a person aims at, every ray that meets the carpet; `exact/` is the
carpet actually visible, objects excluded, a subset of `carpet/`.

Sequence `i` depends only on `(seed, i)` and its frame count, its scene not on the resolution (only
the auto-exposure's metering sees the pixels). The order of the random draws is part of the data
set: drawing in another order changes every frame.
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
