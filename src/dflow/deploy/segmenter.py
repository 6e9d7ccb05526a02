"""Frame-by-frame segmentation for deployment: `dflow.Segmenter` (usage: docs/deploy.md).

Streaming (the default) carries a recurrent model's state, so a frame costs one step; window mode
(the paper's) re-runs the last `window` frames from a fresh state, about `window` times the work;
a model without a state sees the newest frame only. `engine`: "torch" (a checkpoint's default),
"onnxruntime" (an .onnx's) or "openvino" (an .xml's; it runs .onnx too); a checkpoint asked for
another engine is exported to ONNX on loading. int8 runs files of `dflow.export --int8` only, as
quantizing needs calibration frames. Frames follow the preprocessing contract
(`dflow.deploy.contract`) at the model's training size: saved in the checkpoint, read from an
older checkpoint's run `.hydra/config.yaml`, or given.
"""

from __future__ import annotations

import collections
import copy
import logging
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import torch
from torch import Tensor, nn

from dflow.cells.base import channels_last_weights
from dflow.config.schema import Note, Range, check_arguments
from dflow.deploy.contract import (
    ColourOrder,
    ExportError,
    Precision,
    at_frame_size,
    is_export,
    resize_area,
    thread_count,
    to_rgb,
)
from dflow.deploy.cpu import EMULATED_BF16, bf16_native_here
from dflow.deploy.folds import auto_fold
from dflow.deploy.folds import fold as fold_model
from dflow.deploy.runtimes import ENGINES, ExportedModel, open_model
from dflow.deploy.specs import is_overrides
from dflow.models.base import SegmentationModel

log = logging.getLogger(__name__)

Mode = Literal["streaming", "window"]
DEFAULT_SIZE = (320, 240)


class Segmenter:
    """A trained model run one frame at a time (module docstring). net: a dflow model or an
    `ExportedModel`; size: (width, height) it runs at; window: frames per window-mode prediction;
    fold: a D-Flow rewritten to the same logits, faster (`dflow.deploy.folds`; `auto` picks);
    precision bf16: autocast in PyTorch, OpenVINO's bf16 inference."""

    def __init__(
        self,
        net: SegmentationModel | ExportedModel,
        *,
        size: tuple[int, int] = DEFAULT_SIZE,
        mode: Mode = "streaming",
        window: Annotated[int, Range(1), Note("frames")] = 4,
        threshold: float = 0.5,
        colour_order: ColourOrder = "rgb",
        device: str | torch.device | None = None,
        precision: Precision = "fp32",
        fold: str = "auto",
    ):
        check_arguments(Segmenter.__init__, mode=mode, window=window, colour_order=colour_order, precision=precision)
        if precision == "int8" and not (isinstance(net, ExportedModel) and net.precision == "int8"):
            raise ExportError(
                "int8 runs an int8 file: write one with python -m dflow.export <ckpt> --int8 --calibration train"
            )
        width, height = (int(v) for v in size)
        if width < 1 or height < 1:
            raise ValueError(f"size must be a positive (width, height); got {size}")
        if isinstance(net, nn.Module):
            self.fold = auto_fold(net) if fold == "auto" else fold
            net = fold_model(net, self.fold)
        elif fold not in ("auto", "none"):
            raise ValueError(f"fold={fold} rewrites a PyTorch model; export the folded one: dflow.export --fold {fold}")
        else:
            self.fold = "none"  # an exported model is folded, or not, when it is exported
        self.device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
        self.net = net.to(self.device).eval()
        if precision == "bf16" and self.device.type == "cpu" and isinstance(net, nn.Module) and not bf16_native_here():
            log.warning("precision bf16: %s; use precision fp32", EMULATED_BF16)
        # on a CPU the fast convolution layout is channels-last (dflow.bench measures in it): the
        # weights here, the frames in `prepare`, the state in the cells' step (it follows the frame)
        self.channels_last = self.device.type == "cpu" and isinstance(net, nn.Module)
        if self.channels_last:
            self.net = channels_last_weights(self.net)
        self.size = (width, height)
        self.mode = mode
        self.window = int(window)
        self.threshold = float(threshold)
        self.colour_order = colour_order
        self.recurrent = net.recurrent
        self.precision = precision
        self.engine = getattr(net, "engine", "torch")
        self.reset()

    @classmethod
    def from_checkpoint(
        cls,
        path: str | Path,
        *,
        size: tuple[int, int] | None = None,
        window: int | None = None,
        **kwargs: Any,
    ) -> Segmenter:
        """A checkpoint of `dflow.train`; size and window default to the run's data config."""
        from dflow.models.checkpoint import net_from_checkpoint, run_data_config

        kwargs = {k: v for k, v in kwargs.items() if v is not None}  # unset options keep their defaults
        path = Path(path).expanduser()
        # without Lightning; a missing, damaged or foreign file: one line that says so
        net, checkpoint = net_from_checkpoint(path)
        # the checkpoint's own deployment settings; a checkpoint written before them: the run's config
        data = (checkpoint.get("dflow") or {}).get("deploy") or run_data_config(path.parent.parent)
        if size is None and isinstance(data.get("width"), int) and isinstance(data.get("height"), int):
            size = (int(data["width"]), int(data["height"]))
        elif size is None:
            size = DEFAULT_SIZE
            warning = "%s names no frame size and has no run config beside it: running the model at %dx%d (pass size=)"
            log.warning(warning, path, *size)
        if window is None:
            window = data["clip_len"] if isinstance(data.get("clip_len"), int) else 4
        threshold = float(checkpoint["hyper_parameters"].get("threshold", 0.5))
        return cls(net, size=size, window=window, threshold=threshold, **kwargs)

    @classmethod
    def from_overrides(cls, spec: str, *, size=None, window=None, **kwargs: Any) -> Segmenter:
        """The untrained model that Hydra overrides of the training config compose
        ("model=dflow cell=convlstm"), at the composed data size (`dflow.deploy.specs`): for
        timing and for trying a runtime before a model is trained."""
        from dflow.deploy.specs import model_from_overrides

        net, data = model_from_overrides(spec)
        log.warning("%s: untrained weights (overrides, not a checkpoint): its masks mean nothing", spec)
        kwargs = {k: v for k, v in kwargs.items() if v is not None}
        window = data["clip_len"] if window is None else window  # 0 is refused, not the default
        return cls(net.eval(), size=size or (data["width"], data["height"]), window=window, **kwargs)

    @classmethod
    def from_exported(
        cls,
        path: str | Path,
        *,
        engine: str | None = None,
        precision: str | None = None,
        threads: int | None = None,
        **kwargs: Any,
    ) -> Segmenter:
        """A model written by `python -m dflow.export` (.onnx, or an OpenVINO .xml), run by
        ONNX Runtime or OpenVINO; its size, window, threshold and mode come from its metadata."""
        model = open_model(Path(path).expanduser(), engine=engine, precision=precision or "fp32", threads=threads)
        return cls.around(model, **kwargs)

    @classmethod
    def around(cls, model: ExportedModel, **kwargs: Any) -> Segmenter:
        """A Segmenter over an exported model, with its metadata's size, window, threshold and mode;
        a size (or a window-mode export's window) other than the file's is refused, as the C++ runtime
        runs a file at its own."""
        meta = model.meta
        kept = {"size": "x".join(map(str, meta["size"]))}  # what the file runs at, as the --flags write it
        if meta["mode"] == "window":
            kept["window"] = str(meta["window"])
        for key, value in kept.items():
            asked = kwargs.get(key)
            asked = None if asked is None else "x".join(map(str, asked)) if key == "size" else str(asked)
            if asked not in (None, value):
                raise ExportError(
                    f"{model.path} was exported at {key} {value} and runs at it: drop --{key} ({key}=), "
                    f"or export it again with python -m dflow.export --{key} {asked}"
                )
        defaults = {
            "size": tuple(meta["size"]),
            "window": meta["window"],
            "threshold": meta["threshold"],
            "mode": "window" if meta["mode"] == "window" else "streaming",
            "device": "cpu",
            "precision": model.precision,
        }
        return cls(model, **{**defaults, **{k: v for k, v in kwargs.items() if v is not None}})

    @classmethod
    def load(
        cls,
        path: str | Path,
        *,
        engine: str | None = None,
        precision: str | None = None,
        threads: int | None = None,
        **kwargs: Any,
    ) -> Segmenter:
        """A checkpoint (.ckpt), an exported model (.onnx, .xml), or Hydra overrides of the training
        config (`from_overrides`), in `engine` (see the module docstring)."""
        if engine not in (None, "torch", *ENGINES):
            raise ValueError(f"engine must be one of torch, {', '.join(ENGINES)}; got {engine!r}")
        threads = thread_count(threads)
        if is_export(path):
            if engine == "torch":
                raise ValueError(f"{path} is an exported model: run it with engine=onnxruntime or openvino")
            return cls.from_exported(path, engine=engine, precision=precision, threads=threads, **kwargs)
        if engine in (None, "torch"):
            if threads:
                torch.set_num_threads(int(threads))
            if is_overrides(str(path)):
                return cls.from_overrides(str(path), precision=precision, **kwargs)
            return cls.from_checkpoint(path, precision=precision, **kwargs)
        return cls.exported_from_checkpoint(path, engine, precision, threads, **kwargs)

    @classmethod
    def exported_from_checkpoint(
        cls, path: str | Path, engine: str, precision: str | None, threads: int | None, **kwargs: Any
    ) -> Segmenter:
        """A checkpoint exported to ONNX (streaming, or window with mode="window") in a scratch
        folder and opened in `engine`; the runtime holds the model, so the folder is removed."""
        import tempfile

        if precision == "int8":
            raise ExportError(
                "int8 needs calibration frames: write the int8 model with "
                f"python -m dflow.export {path} --int8 --calibration train, then load that file"
            )
        mode = kwargs.get("mode") or "streaming"
        sized = {k: v for k, v in kwargs.items() if k in ("size", "window")}
        opened = cls.from_overrides if is_overrides(str(path)) else cls.from_checkpoint
        torch_side = opened(path, **sized, fold="none")
        with tempfile.TemporaryDirectory(prefix="dflow-export-") as scratch:
            out = Path(scratch) / "model.onnx"
            torch_side.export_onnx(out, mode=mode, fold=kwargs.get("fold") or "auto")
            model = open_model(out, engine=engine, precision=precision or "fp32", threads=threads)
        return cls.around(model, **{k: v for k, v in kwargs.items() if k not in ("size", "window", "fold")})

    def export_onnx(self, out: Path, *, mode: str = "streaming", fold: str = "auto") -> dict[str, Any]:
        """This PyTorch model written as ONNX at its size, window and threshold, rewritten by `fold`
        first (`auto`: the folds `auto_fold` picks for an exported file); returns the metadata."""
        from dflow.deploy.onnx import export_onnx

        net = fold_model(self.net, auto_fold(self.net, exported=True) if fold == "auto" else fold)
        return export_onnx(net, out, size=self.size, mode=mode, window=self.window, threshold=self.threshold)

    def stream(self) -> Segmenter:
        """Another Segmenter on this loaded model from a fresh state of its own: one per camera, as
        the C++ runtime's `model.stream()`."""
        other = copy.copy(self)
        if isinstance(self.net, ExportedModel):
            other.net = self.net.stream()
        other.reset()
        return other

    def reset(self) -> None:
        """Forget the sequence: a fresh state (streaming) and an empty window."""
        self.state: Any = None
        self.frames: collections.deque[Tensor] = collections.deque(maxlen=self.window)

    def prepare(self, frame: np.ndarray | Tensor) -> Tensor:
        """(H, W, 3) uint8 image ((H, W, 2) for YUYV), or a float (3, H, W) RGB tensor in [0, 1] ->
        (1, 3, height, width) float in [0, 1] at the model's size."""
        if isinstance(frame, Tensor):
            if frame.dim() != 3 or frame.shape[0] != 3:
                raise ValueError(f"a frame tensor must be (3, H, W) RGB in [0, 1]; got shape {tuple(frame.shape)}")
            frame = np.ascontiguousarray(frame.permute(1, 2, 0).detach().cpu().numpy(), dtype=np.float32)
        else:
            frame = to_rgb(frame, self.colour_order)
        # uint8 frames are resized before scaling, as the data sets decode theirs (INTER_AREA on uint8)
        resized = resize_area(frame, self.size)
        x = torch.from_numpy(resized).permute(2, 0, 1)[None].float()
        x = (x.div_(255) if resized.dtype == np.uint8 else x).to(self.device)
        return x.contiguous(memory_format=torch.channels_last) if self.channels_last else x.contiguous()

    @torch.no_grad()
    def logits(self, x_t: Tensor) -> Tensor:
        """(1, 3, height, width) prepared frame -> (1, 1, height, width) logits, advancing the state."""
        bf16 = self.precision == "bf16" and isinstance(self.net, nn.Module)  # an exported model: its runtime's
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=bf16):
            if self.mode == "streaming" and self.recurrent:
                logits, self.state = self.net.step(x_t, self.state)
            elif self.mode == "window" and self.recurrent:
                self.frames.append(x_t)
                logits = self.net(torch.stack(list(self.frames), dim=1))
            else:
                logits = self.net(x_t[:, None])  # no state: the newest frame alone
            return logits.float()

    def segment(self, frame: np.ndarray | Tensor) -> tuple[np.ndarray, np.ndarray]:
        """One new frame -> (mask: (H, W) bool, probability: (H, W) float32), at the frame's size."""
        height, width = frame.shape[1:] if isinstance(frame, Tensor) else frame.shape[:2]
        prob = at_frame_size(torch.sigmoid(self.logits(self.prepare(frame)))[0, 0].cpu().numpy(), height, width)
        return prob > self.threshold, prob
