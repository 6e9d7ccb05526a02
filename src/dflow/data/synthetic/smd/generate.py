"""The public entry point generate_synthetic_smd: argument checks, a current set at root kept as is,
and the rendered set published atomically with its metadata."""

from __future__ import annotations

import os
import pathlib

from dflow.data.staging import check_int
from dflow.data.synthetic.publish import publish
from dflow.data.synthetic.smd.scene import FIRST_VIDEO_NUMBER, FPS
from dflow.data.synthetic.smd.write import _render_all

SYNTHETIC_SMD_VERSION = 1

VIS_FOLDER = "VIS_Onboard"
MAX_VIDEOS = 10000 - FIRST_VIDEO_NUMBER  # names keep four digits
_HORIZON_GT = (
    "structXML (1 x N): X, Y = the horizon at the middle column, Nx, Ny = its unit normal "
    "(pointing into the sea), MATLAB 1-based pixels; the sea is on or below the line"
)


def _parameters(num_videos, frames_per_video, width, height, seed) -> dict:
    return {
        "num_videos": check_int("num_videos", num_videos, 1, MAX_VIDEOS),
        "frames_per_video": check_int("frames_per_video", frames_per_video, 1),
        "width": check_int("width", width, 16, 8192),
        "height": check_int("height", height, 16, 8192),
        "seed": check_int("seed", seed, 0),
    }


def generate_synthetic_smd(
    root: str | os.PathLike,
    *,
    num_videos: int = 11,
    frames_per_video: int = 60,
    width: int = 640,
    height: int = 360,
    seed: int = 0,
) -> pathlib.Path:
    """Write the synthetic SMD under root and return root (as `dflow.data.synthetic.publish.publish` does).

    Raises ValueError naming the argument when a count is not a positive integer (num_videos at most
    MAX_VIDEOS, so names keep four digits), width or height is below 16, or seed is negative; OSError
    when this OpenCV cannot write an MJPG AVI.
    """
    params = _parameters(num_videos, frames_per_video, width, height, seed)

    def render(staging: pathlib.Path) -> dict:
        videos = _render_all(params, staging / VIS_FOLDER)
        return {"fps": FPS, "horizon_gt": _HORIZON_GT, "videos": videos}

    return publish(root, "dflow.data.synthetic.smd.generate_synthetic_smd", SYNTHETIC_SMD_VERSION, params, render)
