"""A procedural stand-in for the Singapore Maritime Dataset's on-board videos, in its exact layout.

    <root>/VIS_Onboard/Videos/MVI_0788_VIS_OB.avi               MJPG, width x height, FPS frames/s
    <root>/VIS_Onboard/HorizonGT/MVI_0788_VIS_OB_HorizonGT.mat  odd videos: MVI_0789_VIS_OBHorizonGT.mat
    <root>/dflow_synthetic.json                                 parameters, version, per-video notes

Each video is a camera on a vessel in a swell (roll and pitch slow sinusoids, the heading
drifting), so the horizon is a straight line: pixels are u along it and v from it (v > 0 below,
the sea), and the .mat holds it per frame as where it crosses the middle column and its normal into
the sea, in MATLAB's 1-based pixels. Sky, footprint-filtered waves, coast, boats and per-video
weather are drawn in `scene` and `render`; the sky (or coast) meets the sea antialiased exactly
along that line, which boats do not change (as in SMD).

Video i depends only on (seed, i) and the frame size, not on how many are generated; the order of
the random draws is part of the data set.
"""

from __future__ import annotations

from dflow.data.synthetic.smd.scene import FPS
from dflow.data.synthetic.smd.write import MAX_VIDEOS, SYNTHETIC_SMD_VERSION, VIS_FOLDER, generate_synthetic_smd

__all__ = ["FPS", "MAX_VIDEOS", "SYNTHETIC_SMD_VERSION", "VIS_FOLDER", "generate_synthetic_smd"]
