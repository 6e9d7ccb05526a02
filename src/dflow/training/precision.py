"""The precision and compile policy every command shares: what `precision=auto` means on this
device, whether the CPU computes bf16 natively, and whether `torch.compile` can run here."""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

log = logging.getLogger(__name__)


def resolve_precision(precision: str, accelerator: str = "auto") -> str:
    """`auto`: bf16 autocast where the device computes bf16 natively (CPUs with AMX or AVX-512
    BF16, CUDA GPUs from Ampere on), 16-bit autocast on older GPUs, full fp32 otherwise."""
    import torch

    if str(precision) != "auto":
        return str(precision)
    if accelerator in ("auto", "gpu", "cuda") and torch.cuda.is_available():
        return "bf16-mixed" if torch.cuda.is_bf16_supported() else "16-mixed"
    return "bf16-mixed" if cpu_has_native_bf16() else "32-true"


def cpu_has_native_bf16() -> bool:
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    return any(flag in flags.split() for flag in ("amx_bf16", "avx512_bf16"))


def can_compile(accelerator: str) -> bool:
    """torch.compile's CPU backend builds C++ kernels: without a compiler, say so and run eagerly."""
    import torch

    on_cuda = accelerator in ("auto", "gpu", "cuda") and torch.cuda.is_available()
    if on_cuda or any(shutil.which(cc) for cc in ("c++", "g++", "clang++", "cl")):
        return True
    log.warning("compile=true but no C++ compiler was found for torch.compile on the CPU: running eagerly")
    return False
