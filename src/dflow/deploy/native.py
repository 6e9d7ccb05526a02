"""The C++ runtime (`runtime/`) from Python: finding its sources, building it (`build`) against
the `openvino` wheel, which ships OpenVINO's headers, libraries and CMake config, and running its
`dflow-stream` (`stream`). The build needs CMake and a C++17 compiler too; each one missing stops
it with a line naming what to install.
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

from dflow.deploy.contract import is_export, thread_count
from dflow.errors import UserError

COMMAND = "dflow-stream"
TWIN = [sys.executable, "-m", "dflow", "runtime", "segment"]  # its twin in Python, with the same flags
CHECKS = "dflow-runtime-checks"


class NativeError(UserError, RuntimeError):
    """The C++ runtime cannot be built or run; the message says what to install or change."""


def source_dir() -> Path:
    """The runtime's CMake project: `dflow/cpp` in an installed wheel, `runtime/` in a checkout."""
    package = Path(__file__).resolve().parents[1]
    for candidate in (package / "cpp", package.parents[1] / "runtime"):
        if (candidate / "CMakeLists.txt").is_file():
            return candidate
    raise NativeError(f"the C++ runtime's sources are not under {package} or its checkout; reinstall dflow")


def openvino_cmake_dir() -> Path:
    """The folder of OpenVINOConfig.cmake in the installed openvino wheel."""
    spec = importlib.util.find_spec("openvino")
    if spec is None or not spec.submodule_search_locations:
        raise NativeError("OpenVINO is not installed: pip install 'dflow[openvino]' (or pip install openvino)")
    folder = Path(next(iter(spec.submodule_search_locations))) / "cmake"
    if not (folder / "OpenVINOConfig.cmake").is_file():
        raise NativeError(
            f"{folder} has no OpenVINOConfig.cmake: this openvino package ships no C++ development files; "
            "install the PyPI wheel (pip install openvino) or OpenVINO's archive and pass -DOpenVINO_DIR"
        )
    return folder


def tool_path() -> str:
    """PATH with this Python's own bin folder first: where `pip install cmake ninja` puts them."""
    return os.pathsep.join([str(Path(sys.executable).parent), os.environ.get("PATH", "")])


def tool(name: str) -> str | None:
    return shutil.which(name, path=tool_path())


def compiler() -> str | None:
    """The C++ compiler CMake would find: $CXX, else c++, g++ or clang++ on PATH."""
    if os.environ.get("CXX"):
        return shutil.which(os.environ["CXX"])
    return next((found for name in ("c++", "g++", "clang++") if (found := shutil.which(name))), None)


def build(out: str | Path, *, checks: bool = False, build_type: str = "Release") -> Path:
    """Configure and build the runtime in `out`; returns the folder holding `dflow-stream`."""
    out = Path(out).expanduser().resolve()
    cmake = tool("cmake")
    if cmake is None:
        raise NativeError("CMake is not installed: pip install cmake (or apt install cmake)")
    if compiler() is None:
        raise NativeError("no C++ compiler found: install one with C++17 (apt install g++, or clang), or set CXX")
    configure = [cmake, "-S", str(source_dir()), "-B", str(out), f"-DCMAKE_BUILD_TYPE={build_type}"]
    configure += [f"-DOpenVINO_DIR={openvino_cmake_dir()}", f"-DDFLOW_RUNTIME_CHECKS={'ON' if checks else 'OFF'}"]
    if tool("ninja") and not (out / "CMakeCache.txt").is_file():
        configure += ["-G", "Ninja"]
    for step in (configure, [cmake, "--build", str(out), "--parallel"]):
        done = subprocess.run(step, capture_output=True, text=True, env={**os.environ, "PATH": tool_path()})
        if done.returncode != 0:
            tail = "\n".join((done.stdout + done.stderr).strip().splitlines()[-15:])
            raise NativeError(f"building the C++ runtime failed ({' '.join(step[:3])} ...):\n{tail}")
    return out


def binary(build_dir: str | Path, name: str = COMMAND) -> Path:
    path = Path(build_dir) / name
    if not path.is_file():
        raise NativeError(f"{path} does not exist: build the runtime first (dflow runtime build --out {build_dir})")
    return path


def stream_command(
    build_dir: str | Path,
    model: str | Path,
    frames: str | Path,
    size: tuple[int, int],
    fmt: str,
    twin: bool = False,
    **options: Any,
) -> list[str]:
    """The `dflow-stream` command line (`twin`: its Python twin's, which needs no build); options
    are its flags (masks="m.raw", reset_every=30, ...)."""
    head = TWIN if twin else [str(binary(build_dir))]
    command = [*head, str(model), "--input", str(frames), "--size", f"{size[0]}x{size[1]}"]
    command += ["--format", fmt]
    for key, value in options.items():
        if value is not None:
            command += [f"--{key.replace('_', '-')}", str(value)]
    return command


def summary_of(output: str) -> dict[str, Any]:
    """The JSON summary `dflow-stream` prints on its last line."""
    for line in reversed(output.strip().splitlines()):
        if line.startswith("{"):
            return json.loads(line)
    raise NativeError(f"{COMMAND} printed no summary:\n{output[-2000:]}")


def stream(
    build_dir: str | Path,
    model: str | Path,
    frames: str | Path,
    size: tuple[int, int],
    fmt: str,
    *,
    env: dict[str, str] | None = None,
    twin: bool = False,
    **options: Any,
) -> dict[str, Any]:
    """Run `dflow-stream` (`twin`: `dflow runtime segment`) to the end; its summary (frames,
    median_ms, p90_ms, rss_kb, ...)."""
    command = stream_command(build_dir, model, frames, size, fmt, twin, **options)
    done = subprocess.run(command, capture_output=True, text=True, env=env)
    if done.returncode != 0:
        raise NativeError(f"{' '.join(TWIN[2:]) if twin else COMMAND} failed: {done.stderr.strip()[-2000:]}")
    return summary_of(done.stdout)


def limit_threads(threads: int | None) -> None:
    """A Python process compared with dflow-stream on `threads` threads: OpenCV's and torch's too."""
    if thread_count(threads):  # 0 or less: the runtimes' own choice, as dflow-stream's
        import cv2
        import torch

        cv2.setNumThreads(int(threads))
        torch.set_num_threads(int(threads))


def memory_kb() -> tuple[int, int]:
    """This process's resident and peak resident memory in kB (Linux /proc), as dflow-stream reads its own."""
    status = dict(line.partition(":")[::2] for line in Path("/proc/self/status").read_text().splitlines())
    return tuple(int(status[key].split()[0]) if key in status else -1 for key in ("VmRSS", "VmHWM"))


def synthetic_camera(size: tuple[int, int], frames: int, fmt: str, seed: int = 0) -> np.ndarray:
    """Camera-like frames (a field whose horizon moves, a bright bar crossing it, sensor noise) in `fmt`."""
    import cv2

    width, height = size
    rng = np.random.default_rng(seed)
    out = []
    for t in range(frames):
        rgb = np.full((height, width, 3), (70, 80, 90), np.int16)
        rgb[height // 3 + int(8 * math.sin(t / 5)) :] = (40, 150, 50)
        bar = (t * 7) % width
        rgb[:, bar : bar + width // 10] = (220, 220, 220)
        rgb += rng.integers(-12, 13, rgb.shape, dtype=np.int16)
        rgb = np.clip(rgb, 0, 255).astype(np.uint8)
        if fmt == "yuyv":
            rgb = cv2.cvtColor(rgb, cv2.COLOR_RGB2YUV_YUYV)
        elif fmt == "bgr":
            rgb = np.ascontiguousarray(rgb[..., ::-1])
        out.append(rgb)
    return np.stack(out)


def export_ir(spec: str, folder: Path) -> Path:
    """An .xml (or .onnx) as it is; a checkpoint or Hydra overrides (`model=<name>` for a bare name) exported
    streaming to an OpenVINO IR in `folder`, untrained for overrides."""
    from dflow.deploy.runtimes import save_ir
    from dflow.deploy.segmenter import Segmenter
    from dflow.deploy.specs import is_overrides

    if is_export(spec):
        return Path(spec)
    known = Path(spec).suffix == ".ckpt" or is_overrides(spec) or spec.startswith("pretrained:")
    spec = spec if known else f"model={spec}"
    opened = Segmenter.from_overrides if is_overrides(spec) else Segmenter.from_checkpoint
    seg = opened(spec, device="cpu", fold="none")
    name = Path(spec).stem if Path(spec).suffix == ".ckpt" else spec.replace(":", "=").split("=", 1)[-1].split()[0]
    folder.mkdir(parents=True, exist_ok=True)
    onnx = folder / f"{name}.onnx"
    seg.export_onnx(onnx)
    return save_ir(onnx, onnx.with_suffix(".xml"))
