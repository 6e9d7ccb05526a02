"""A procedural stand-in for the Singapore Maritime Dataset's on-board videos, in its exact layout.

    <root>/VIS_Onboard/Videos/MVI_0788_VIS_OB.avi               MJPG, width x height, FPS frames/s
    <root>/VIS_Onboard/HorizonGT/MVI_0788_VIS_OB_HorizonGT.mat  odd videos: MVI_0789_VIS_OBHorizonGT.mat
    <root>/dflow_synthetic.json                                 parameters, version, per-video notes

Each video is a camera on a moving vessel looking out to sea:

* Camera. A pinhole whose roll and pitch follow slow sinusoids (the vessel in a swell) and whose
  heading drifts. At these small angles the horizon is a straight line: pixels are described by u
  along it and v from it (v > 0 below, the sea). The .mat holds that line per frame: where it
  crosses the middle column and its normal into the sea, in MATLAB's 1-based pixels.
* Sky. A gradient from a hazy horizon to the zenith, the sun's glow and disc, and clouds on a
  plane overhead drifting with the wind, flattening towards the horizon.
* Sea. A tileable, animated wave height field (swell and chop at their own speeds) laid on the
  water in perspective and pre-filtered by each pixel's footprint, so far water turns into fine
  streaks instead of aliasing; deep water near the vessel, reflected sky near the horizon, sun glint.
* Coast and boats. Sometimes a hazy coastline or skyline on the horizon; a few boats at their own
  ranges, those taller than the camera rising above the horizon as they do at sea.
* Weather. 'bright', 'overcast' or 'dusk' light per video with jittered colours, cloud cover, haze
  and sea state; then vignetting, slight optical blur and sensor noise.

The ground truth is the rendered horizon itself: the boundary between sky (or coast) and sea is
drawn antialiased exactly along the line the .mat describes; boats do not change it (as in SMD).
Deterministic: video i depends only on (seed, i) and the frame size, not on how many are generated;
the order of the random draws is part of the data set.
"""

from __future__ import annotations

from dflow.data.synthetic.smd.scene import FPS
from dflow.data.synthetic.smd.write import MAX_VIDEOS, SYNTHETIC_SMD_VERSION, VIS_FOLDER, generate_synthetic_smd

__all__ = ["FPS", "MAX_VIDEOS", "SYNTHETIC_SMD_VERSION", "VIS_FOLDER", "generate_synthetic_smd"]
