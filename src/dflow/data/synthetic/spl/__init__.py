"""A procedural RoboCup SPL benchmark: a Nao's head-camera view of a soccer field, with weak, carpet and exact labels.

The real task (segmenting the field carpet in a walking robot's camera stream) has no freely
redistributable data set, so this package renders a stand-in that mirrors the paper's data set and
exercises the same difficulties:

* Table. The 20 sequences follow the paper's Table "Dataset Information" (DATASET_TABLE): in that
  order, each with its frame count, location, lighting, body motion and recording type, and each
  row drives its scene. `scale` scales the frame counts, never below MIN_FRAMES so that every
  sequence yields clips of up to 8 frames: scale=1 renders the table's counts (2,585 frames), except
  that its three rows of 5, 6 and 7 frames are padded to 8 (2,591 in all).
* Venues. The location picks the surroundings, shared by every sequence recorded there: a German
  competition hall (sports floor, banners, audience), the UNSW lab (low ceiling, desks,
  whiteboards, windows), a dark Sydney convention venue (drapes, spectators) or an outdoor Sydney
  site where trees, buildings and fences stand in front of the sky instead of walls.
* Geometry. A pinhole camera with the Nao V6 top camera's field of view (56.3 x 43.7 deg) sits
  about 0.5 m above the ground. A Static robot stands while its head pans and tilts slowly; a
  Dynamic one walks (drift, bob and sway) while the head scans faster or tracks the ball, so
  consecutive frames differ a little and a sequence sweeps from mostly-field to mostly-background
  views. Every pixel's ray is cast into the venue: floor, walls or backdrop, ceiling or sky.
* Field. The SPL carpet (9 m x 6 m field plus a 0.7 m border strip) carries 5 cm white lines drawn
  in ground coordinates, so they are perspective-correct, and box-filtered by each pixel's ground
  footprint, so far lines fade instead of aliasing. The artificial grass has grain, mottling, seams
  and mowing stripes (bands across the field length whose pile leans alternately, so their
  lightness flips with the viewing direction), and it reflects lamps and the sun as white glare.
* Lighting. Constant rows are evenly lit at a low, medium or high level; Uneven(medium) has pools
  under a few lamps; Extremely uneven has sunlight falling through windows in bright panes across
  a dim carpet; Night is dark with the pools of four floodlight masts; Morning(uneven) has a low
  sun, a brightness gradient, the long shadow of the tree line and strong glare.
* Recording. Single-testing has no robot on the field but the camera's own (maybe a ball, maybe a
  team member on the border strip), Multi-testing several robots, Game ten robots of two teams
  chasing a kicked ball with referees on the border strip. Robots in jerseys, people, benches and
  tables are vertical boxes, the ball a patterned sphere, the goals posts, bars and translucent
  nets; all are ray-cast and z-buffered, so they occlude the field and each other. Robots and
  people cast soft shadows.
* Distractors. Off-field floors (sometimes green: a green sports floor, a lawn), posters, benches,
  trees and audience, so colour alone does not separate field from background.
* Sensor. Per frame the scene light flickers a little; a slow auto-exposure meters the view and
  partly compensates (a view of the bright sky darkens the field, night stays darker than a bright
  hall); the white balance wanders; then a light gradient that turns with the head, vignetting,
  optical blur, motion blur along the head's image motion (longer exposures in the dark), shot and
  read noise amplified by the gain, and the Nao's YUV422 chroma subsampling.

Three labels per frame, all 0/255:

* `labels/` is weak, as the paper's hand labels are: what a person draws with a polygon tool on
  the video (`dflow.data.synthetic.spl.annotator`): a few jittered vertices per field outline,
  corners cut or overshot, drawn every few frames and carried between them while the camera moves,
  the robots, ball, goals and people standing on the field included.
* `carpet/` is the outline such a person aims at: 255 wherever a pixel's ray meets the carpet
  rectangle on the ground plane, i.e. the carpet polygon as the camera sees it, including the lines
  and whatever stands in front of carpet.
* `exact/` is the field actually visible: the pixels whose rendered surface is the carpet itself
  (lines and shadows included, every object excluded, goal nets too). It is a subset of `carpet/`
  and equal to it wherever nothing stands in front of the carpet.

Everything is vectorised numpy/OpenCV and deterministic given the seed: sequence `i` depends only
on `(seed, i)` and its frame count, not on the other sequences; its scene does not depend on the
resolution (only the auto-exposure's metering sees the rendered pixels).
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
