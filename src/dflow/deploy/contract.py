"""The contract of an exported model, without torch: its `dflow` metadata, the inputs and outputs
it declares, and the preprocessing contract of docs/deploy.md (what `frame` expects, and what a
runtime does to a camera frame before and after the model). `dflow.Segmenter`, `dflow.deploy.lite`
and the C++ runtime (`runtime/`) all follow it."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Literal, get_args

import cv2
import numpy as np

from dflow.data.frame_size import smaller_than_model
from dflow.errors import UserError

# what a runtime feeds `frame`; every export records it in its metadata as "input"
INPUT = {"colour_order": "rgb", "layout": "nchw", "scale": 255, "resize": "area"}
ColourOrder = Literal["rgb", "bgr", "yuyv"]
COLOUR_ORDERS = get_args(ColourOrder)
# the number formats a model runs in (int8: an int8 export)
Precision = Literal["fp32", "bf16", "int8"]
PRECISIONS = get_args(Precision)


def thread_count(threads: int | None) -> int | None:
    """threads= (--threads) as dflow-stream reads it: a count above 0, else None, the runtime's own choice."""
    return int(threads) if threads is not None and int(threads) > 0 else None


class ExportError(UserError, ValueError):
    """An export that cannot be done or run; the message says why and what to change."""


def is_export(path: str | Path) -> bool:
    """Whether `path` names an exported model (.onnx, .xml, any case), as the C++ runtime tells one."""
    return Path(path).suffix.lower() in (".onnx", ".xml")


def write_metadata(path: str | Path, meta: dict[str, Any]) -> None:
    """Set the `dflow` metadata entry of an ONNX file in place."""
    import onnx

    model = onnx.load(str(path))
    props = {entry.key: entry.value for entry in model.metadata_props}
    onnx.helper.set_model_props(model, {**props, "dflow": json.dumps(meta)})
    onnx.save(model, str(path))


def parse_metadata(text: str, path: str | Path) -> dict[str, Any]:
    """The `dflow` metadata in `text`; JSON that is not an object, or an entry the runtimes read that
    is missing or not of its JSON type, is refused by name in the C++ runtime's words (metadata.cpp)."""
    again = "export the model again with python -m dflow.export"
    try:
        meta = json.loads(text)
    except json.JSONDecodeError as err:
        raise ExportError(
            f"{path}: its dflow metadata is not valid JSON ({err.msg} at character {err.pos}); {again}"
        ) from None
    if not isinstance(meta, dict):
        raise ExportError(f"{path}: its dflow metadata is not a JSON object; {again}")

    def no_entry(key: str) -> ExportError:
        return ExportError(f"{path}: its dflow metadata has no valid '{key}' entry; {again}")

    # a JSON number for the threshold: bool is an int in Python, not in JSON
    for key, kind in {"mode": str, "size": list, "threshold": (int, float), "state": list}.items():
        if not isinstance(meta.get(key), kind) or isinstance(meta.get(key), bool):
            raise no_entry(key)
    if len(meta["size"]) != 2 or not all(type(v) in (int, float) for v in meta["size"]):  # bool: not a number
        raise ExportError(f"{path}: its dflow metadata 'size' is not [width, height]; {again}")
    for state in meta["state"]:
        for key, kind in (("input", str), ("output", str), ("shape", list)):
            if not isinstance(state, dict) or not isinstance(state.get(key), kind):
                raise no_entry(key)
    return meta


def read_metadata(path: str | Path) -> dict[str, Any]:
    """The `dflow` metadata entry of an ONNX file."""
    import onnx

    try:
        model = onnx.load(str(path), load_external_data=False)
    except Exception as err:  # protobuf and onnx raise several kinds for a damaged file
        raise ExportError(f"{path} cannot be read as an ONNX model ({type(err).__name__}); export it again") from None
    for entry in model.metadata_props:
        if entry.key == "dflow":
            return parse_metadata(entry.value, path)
    raise ExportError(f"{path} has no dflow metadata; export it with python -m dflow.export")


def read_ir_metadata(model: Any, path: Path) -> dict[str, Any]:
    """The `dflow` metadata of an OpenVINO model read from an IR (its rt_info) or an .onnx."""
    if path.suffix.lower() != ".xml":
        return read_metadata(path)
    if not model.has_rt_info(["dflow"]):
        raise ExportError(f"{path} has no dflow metadata; export it with python -m dflow.export --engine openvino")
    return parse_metadata(model.get_rt_info(["dflow"]).astype(str), path)


def check_contract(path: Path, meta: dict[str, Any], inputs: dict[str, list], outputs: dict[str, list]) -> None:
    """Refuse a file whose inputs or outputs are not the ones its metadata declares, or whose
    preprocessing is not the contract's (a file written before the contract was recorded has none)."""
    if meta.get("input", INPUT) != INPUT:
        raise ExportError(f"{path}: its input is {meta['input']}; dflow prepares frames as {INPUT}")
    size = meta["size"]
    if meta["mode"] == "window":
        want_in = {"clip": [1, meta["window"], 3, size[1], size[0]], "valid": [1, meta["window"]]}
    else:
        want_in = {"frame": [1, 3, size[1], size[0]]}
    want_out = {"logits": [1, 1, size[1], size[0]]}
    for s in meta.get("state", []):
        want_in[s["input"]] = list(s["shape"])
        want_out[s["output"]] = list(s["shape"])
    for kind, want, found in (("inputs", want_in, inputs), ("outputs", want_out, outputs)):
        if want != found:
            show = lambda d: ", ".join(f"{k} {tuple(v)}" for k, v in d.items()) or "none"  # noqa: E731
            raise ExportError(
                f"{path}: its {kind} do not match its dflow metadata: expected {show(want)}; found {show(found)}. "
                "Export the model again with python -m dflow.export"
            )


def runs_in(path: Path, meta: dict[str, Any], precision: str) -> str:
    """The precision a file runs in, as the C++ runtime takes it: an int8 file runs int8 whatever is
    asked; int8 asked of a float file is refused."""
    if precision == "int8" and meta.get("precision") != "int8":
        raise ExportError(
            f"{path} is an fp32 export; int8 runs an int8 file, written by "
            "python -m dflow.export <ckpt> --int8 --calibration train"
        )
    return "int8" if meta.get("precision") == "int8" else precision


def to_rgb(frame: np.ndarray, colour_order: str) -> np.ndarray:
    """A camera frame as contiguous 8-bit RGB: (H, W, 3) RGB or BGR, or (H, W, 2) YUYV 4:2:2; a
    frame of another shape is a user's error (one line from a command), as the C++ runtime's is."""
    if colour_order == "yuyv":
        if frame.ndim != 3 or frame.shape[2] != 2 or frame.dtype != np.uint8 or frame.shape[1] % 2:
            raise ExportError(
                f"a YUYV frame must be (H, W, 2) uint8 with an even W; got {frame.dtype} of shape {frame.shape}"
            )
        return cv2.cvtColor(np.ascontiguousarray(frame), cv2.COLOR_YUV2RGB_YUYV)
    if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
        raise ExportError(f"a frame must be an (H, W, 3) uint8 image; got {frame.dtype} of shape {frame.shape}")
    return np.ascontiguousarray(frame[..., ::-1] if colour_order == "bgr" else frame)


def resize_area(rgb: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """The model-size frame: OpenCV's INTER_AREA on the 8-bit frame (as the data sets decode theirs);
    a frame smaller than the model is refused, as the C++ runtime refuses it."""
    if small := smaller_than_model(rgb.shape[1::-1], size):
        raise ExportError(
            f"{small}; export the model at the camera's size or smaller (python -m dflow.export --size WxH)"
        )
    return cv2.resize(rgb, tuple(size), interpolation=cv2.INTER_AREA)


def at_frame_size(prob: np.ndarray, height: int, width: int) -> np.ndarray:
    """Model-size probabilities at the frame's size: OpenCV's INTER_LINEAR on float."""
    if prob.shape == (height, width):
        return prob
    return cv2.resize(prob, (int(width), int(height)), interpolation=cv2.INTER_LINEAR)
