"""Writing the data set: each video rendered into an MJPG AVI with its horizon ground truth as a MAT
file, the videos in parallel threads, and the public entry point generate_synthetic_smd."""

from __future__ import annotations

import io
import os
import pathlib
import threading
from functools import partial

import cv2
import numpy as np
import scipy.io

from dflow.data.staging import check_int
from dflow.data.synthetic.publish import Cancelled, publish, render_in_threads
from dflow.data.synthetic.smd.render import _Horizon, _render_frames
from dflow.data.synthetic.smd.scene import FIRST_VIDEO_NUMBER, FPS, _sample_video

SYNTHETIC_SMD_VERSION = 1

VIS_FOLDER = "VIS_Onboard"
MAX_VIDEOS = 10000 - FIRST_VIDEO_NUMBER  # names keep four digits
_HORIZON_GT = (
    "structXML (1 x N): X, Y = the horizon at the middle column, Nx, Ny = its unit normal "
    "(pointing into the sea), MATLAB 1-based pixels; the sea is on or below the line"
)

# A MAT 5 file starts with 116 bytes of free text: scipy's names the creation time, ours the writer.
_MAT_HEADER_TEXT = b"MATLAB 5.0 MAT-file, written by dflow.data.synthetic.smd".ljust(116)


def _struct_xml(horizons: list[_Horizon]) -> np.ndarray:
    """A (1, N) struct array as MATLAB saves one: fields X, Y, Nx, Ny of 1x1 doubles, 1-based pixels."""
    struct = np.zeros((1, len(horizons)), dtype=[(name, object) for name in ("X", "Y", "Nx", "Ny")])
    for i, h in enumerate(horizons):
        struct[0, i] = tuple(np.array([[value]], dtype=np.float64) for value in (h.x0 + 0.5, h.y0 + 0.5, *h.normal))
    return struct


def _write_mat(path: pathlib.Path, struct: np.ndarray) -> None:
    """savemat with a fixed header text, so that the files do not differ from run to run."""
    buffer = io.BytesIO()
    scipy.io.savemat(buffer, {"structXML": struct})
    path.write_bytes(_MAT_HEADER_TEXT + buffer.getvalue()[len(_MAT_HEADER_TEXT) :])


def _write_video(
    seed: int, index: int, frames: int, width: int, height: int, folder: pathlib.Path, stop: threading.Event
) -> dict:
    """Render video `index` into folder/Videos and its ground truth into folder/HorizonGT."""
    video = _sample_video(seed, index, frames)
    path = folder / "Videos" / f"{video.name}.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), FPS, (width, height))
    if not writer.isOpened():
        raise OSError(
            f"OpenCV cannot write an MJPG AVI at {path} ({width}x{height}); this OpenCV build lacks a video writer"
        )
    horizons = []
    try:
        for image, horizon in _render_frames(video, width, height, seed, index):
            if stop.is_set():
                raise Cancelled
            writer.write(cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
            horizons.append(horizon)
    finally:
        writer.release()
    capture = cv2.VideoCapture(str(path))
    count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) if capture.isOpened() else -1
    capture.release()
    if count != frames:
        raise OSError(f"OpenCV wrote {path} but reads back {count} frames instead of {frames}")
    _write_mat(folder / "HorizonGT" / f"{video.gt_name}.mat", _struct_xml(horizons))
    return {
        "name": video.name,
        "horizon_gt": f"{video.gt_name}.mat",
        "weather": video.weather,
        "hfov_deg": round(video.hfov_deg, 2),
        "camera_height_m": round(video.camera_height_m, 2),
        "roll_deg": [round(float(video.roll_deg.min()), 2), round(float(video.roll_deg.max()), 2)],
        "coast": video.coast is not None,
        "boats": len(video.boats),
    }


def _render_all(params: dict, folder: pathlib.Path) -> list[dict]:
    """Render every video into folder, in parallel threads; returns their descriptions in order."""
    (folder / "Videos").mkdir(parents=True)
    (folder / "HorizonGT").mkdir()
    size = (params["width"], params["height"])
    jobs = [
        partial(_write_video, params["seed"], index, params["frames_per_video"], *size, folder)
        for index in range(params["num_videos"])
    ]
    return render_in_threads(jobs)


def generate_synthetic_smd(
    root: str | os.PathLike,
    *,
    num_videos: int = 11,
    frames_per_video: int = 60,
    width: int = 640,
    height: int = 360,
    seed: int = 0,
) -> pathlib.Path:
    """Write the synthetic SMD under root and return root (as `dflow.data.synthetic.publish.publish`
    does). Raises ValueError naming the argument when a count is not a positive integer (num_videos at
    most MAX_VIDEOS, so names keep four digits), width or height is below 16, or seed is negative;
    OSError when this OpenCV cannot write an MJPG AVI."""
    params = {
        "num_videos": check_int("num_videos", num_videos, 1, MAX_VIDEOS),
        "frames_per_video": check_int("frames_per_video", frames_per_video, 1),
        "width": check_int("width", width, 16, 8192),
        "height": check_int("height", height, 16, 8192),
        "seed": check_int("seed", seed, 0),
    }

    def render(staging: pathlib.Path) -> dict:
        videos = _render_all(params, staging / VIS_FOLDER)
        return {"fps": FPS, "horizon_gt": _HORIZON_GT, "videos": videos}

    return publish(root, "dflow.data.synthetic.smd.generate_synthetic_smd", SYNTHETIC_SMD_VERSION, params, render)
