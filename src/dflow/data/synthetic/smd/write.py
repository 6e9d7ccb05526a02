"""Writing the videos: each one rendered into an MJPG AVI with its horizon ground truth as a MAT file,
the videos in parallel threads."""

from __future__ import annotations

import io
import pathlib
import threading
from functools import partial

import cv2
import numpy as np
import scipy.io

from dflow.data.synthetic.publish import Cancelled, render_in_threads
from dflow.data.synthetic.smd.render import _Horizon, _render_frames
from dflow.data.synthetic.smd.scene import FPS, _sample_video

# A MAT 5 file starts with 116 bytes of free text: scipy's names the creation time, ours the writer.
_MAT_HEADER_TEXT = b"MATLAB 5.0 MAT-file, written by dflow.data.synthetic.smd".ljust(116)


def _struct_xml(horizons: list[_Horizon]) -> np.ndarray:
    """A (1, N) struct array as MATLAB saves one: fields X, Y, Nx, Ny of 1x1 doubles, 1-based pixels."""
    struct = np.zeros((1, len(horizons)), dtype=[(name, object) for name in ("X", "Y", "Nx", "Ny")])
    for i, h in enumerate(horizons):
        nx, ny = h.normal
        struct[0, i] = tuple(np.array([[value]], dtype=np.float64) for value in (h.x0 + 0.5, h.y0 + 0.5, nx, ny))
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
    roll = np.asarray(video.roll_deg)
    return {
        "name": video.name,
        "horizon_gt": f"{video.gt_name}.mat",
        "weather": video.weather,
        "hfov_deg": round(video.hfov_deg, 2),
        "camera_height_m": round(video.camera_height_m, 2),
        "roll_deg": [round(float(roll.min()), 2), round(float(roll.max()), 2)],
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
