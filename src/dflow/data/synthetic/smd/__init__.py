"""A procedural stand-in for the Singapore Maritime Dataset's on-board videos, in its exact layout.

    <root>/VIS_Onboard/Videos/MVI_0788_VIS_OB.avi               MJPG, width x height, FPS frames/s
    <root>/VIS_Onboard/HorizonGT/MVI_0788_VIS_OB_HorizonGT.mat  odd videos: MVI_0789_VIS_OBHorizonGT.mat
    <root>/dflow_synthetic.json                                 parameters, version, per-video notes

Each video is a camera on a moving vessel looking out to sea:

* Camera. A pinhole (per video a horizontal field of view and a height above the water) whose
  roll and pitch follow a few slow sinusoids (the vessel rolling and pitching in a swell) and whose
  heading drifts, so the horizon tilts, rises and falls smoothly. With the small angles involved the
  horizon is a straight line: pixels are described by u, the distance along it, and v, the signed
  distance from it (v > 0 below, the sea). The .mat holds that line for every frame: the point
  where it crosses the middle column and its normal, which points into the sea, both in MATLAB's
  1-based pixel coordinates (a 0-based pixel centre j + 0.5 is MATLAB's j + 1).
* Sky. A gradient from a hazy horizon colour to the zenith, the sun's glow and disc, and clouds on
  a plane overhead drifting with the wind, in perspective (bands flatten towards the horizon).
* Sea. An animated, tileable wave height field (two layers of filtered noise travelling at their
  own speeds) laid on the water plane in perspective and pre-filtered along the view direction
  by the pixel's footprint, so far water turns into fine streaks instead of aliasing. Its colour
  goes from a deep tone near the vessel to the reflected sky near the horizon, plus sun glint
  (sparkles on the wave crests in a path below the sun) and haze.
* Coast. On some videos a distant coastline or city skyline sits on the horizon, washed out by haze.
* Boats. A few hulls with superstructure on the water, each at its own range, bearing and drift;
  those taller than the camera height rise above the horizon, as they do at sea.
* Weather. Per video 'bright', 'overcast' or 'dusk' light with jittered colours, cloud cover, haze
  and sea state; then vignetting, slight optical blur and sensor noise.

The ground truth is the rendered horizon itself: the boundary between sky (or coast) and sea is
drawn antialiased exactly along the line the .mat describes. Boats do not change it (as in SMD).
Everything is vectorised numpy/OpenCV and deterministic: video i depends only on (seed, i) and the
frame size, not on how many videos are generated.
"""

from __future__ import annotations

from dflow.data.synthetic.smd.generate import MAX_VIDEOS, SYNTHETIC_SMD_VERSION, VIS_FOLDER, generate_synthetic_smd
from dflow.data.synthetic.smd.scene import FPS

__all__ = ["FPS", "MAX_VIDEOS", "SYNTHETIC_SMD_VERSION", "VIS_FOLDER", "generate_synthetic_smd"]
