"""The public entry point generate_synthetic_smd: argument checks, a current set at root kept as is,
and the rendered set published atomically with its metadata."""

from __future__ import annotations

import json
import os
import pathlib
import shutil
import tempfile

from dflow.data.staging import METADATA_FILE, check_int, is_current, move_into_place, read_metadata
from dflow.data.synthetic.smd.scene import FIRST_VIDEO_NUMBER, FPS
from dflow.data.synthetic.smd.write import _render_all

SYNTHETIC_SMD_VERSION = 1

VIS_FOLDER = "VIS_Onboard"
MAX_VIDEOS = 10000 - FIRST_VIDEO_NUMBER  # names keep four digits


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
    """Write the synthetic SMD under root and return root.

    A root already holding this version with the same parameters is returned as is. Otherwise
    everything is rendered into a temporary sibling folder that is then renamed to root, so root is
    never half-written and a failure leaves nothing behind; an outdated synthetic set at root is
    replaced, any other non-empty folder is refused with FileExistsError.

    Raises ValueError naming the argument when a count is not a positive integer (num_videos at most
    MAX_VIDEOS, so names keep four digits), width or height is below 16, or seed is negative; OSError
    when this OpenCV cannot write an MJPG AVI.
    """
    params = _parameters(num_videos, frames_per_video, width, height, seed)
    root = pathlib.Path(root)
    if is_current(root, SYNTHETIC_SMD_VERSION, params):
        return root
    if root.exists() and not root.is_dir():
        raise FileExistsError(f"{root} exists and is not a folder")
    if root.is_dir() and any(root.iterdir()) and read_metadata(root) is None:
        raise FileExistsError(f"{root} is a non-empty folder without {METADATA_FILE}; refusing to replace it")
    root.parent.mkdir(parents=True, exist_ok=True)
    staging = pathlib.Path(tempfile.mkdtemp(prefix=f".{root.name}.tmp-", dir=root.parent))
    try:
        videos = _render_all(params, staging / VIS_FOLDER)
        metadata = {
            "generator": "dflow.data.synthetic.smd.generate_synthetic_smd",
            "version": SYNTHETIC_SMD_VERSION,
            "params": params,
            "fps": FPS,
            "horizon_gt": (
                "structXML (1 x N): X, Y = the horizon at the middle column, Nx, Ny = its unit normal "
                "(pointing into the sea), MATLAB 1-based pixels; the sea is on or below the line"
            ),
            "videos": videos,
        }
        (staging / METADATA_FILE).write_text(json.dumps(metadata, indent=2) + "\n")
        move_into_place(staging, root, lambda r: is_current(r, SYNTHETIC_SMD_VERSION, params))
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return root
