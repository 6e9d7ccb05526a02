"""The precision and compile policy every command shares: what `precision=auto` and
`compile=auto` mean on this device, whether the CPU computes bf16 natively, and whether
`torch.compile` can run here.

`compile=auto` compiles a training run when the compile time is paid back within the run: a
compiled step is much cheaper than an eager one (the cells' element-wise gate arithmetic is
fused), but the first compiled step pays a cold compile, so a short run is faster eager. `auto`
therefore compiles where there is a compiler (CUDA, or a C++ compiler for the CPU backend), the
model has weights to train, and the run plans at least COMPILE_MIN_STEPS optimiser steps; a short
or debugging run stays eager. An explicit `compile=true` or `false` always wins. Streaming
inference (`dflow.bench`, `dflow.Segmenter`) is a different trade, measured per engine by
`dflow.bench`. Figures: docs/training.md ("On a CPU").
"""

from __future__ import annotations

import logging
import shutil

log = logging.getLogger(__name__)


def resolve_precision(precision: str, accelerator: str = "auto") -> str:
    """`auto`: bf16 autocast where the device computes bf16 natively (CPUs with AMX or AVX-512
    BF16, CUDA GPUs from Ampere on), 16-bit autocast on older GPUs, full fp32 otherwise."""
    import torch

    if str(precision) != "auto":
        return str(precision)
    if on_cuda(accelerator):
        return "bf16-mixed" if torch.cuda.is_bf16_supported() else "16-mixed"
    return "bf16-mixed" if cpu_has_native_bf16() else "32-true"


def on_cuda(accelerator: str) -> bool:
    """Whether `trainer.accelerator` puts the run on a CUDA GPU here."""
    import torch

    return accelerator in ("auto", "gpu", "cuda") and torch.cuda.is_available()


def cpu_has_native_bf16() -> bool:
    """AMX or AVX512-BF16 in the processor, and not capped away by ONEDNN_MAX_CPU_ISA (an emulated
    narrower CPU class computes bf16 the slow way, so precision=auto gives fp32 there)."""
    from dflow.evaluation.cpu import bf16_native_here

    return bf16_native_here()


# the fewest planned optimiser steps for which compile=auto compiles (see the module docstring)
COMPILE_MIN_STEPS = 100


def resolve_compile(setting: bool | str, accelerator: str, net, planned_steps: int) -> bool:
    """Whether to torch.compile the network for training: `setting` true/false as given, `auto`
    by the rule in the module docstring (logged, with the reason)."""
    if str(setting) != "auto":
        return bool(setting) and can_compile(accelerator)
    if not net.trainable:
        return False
    if planned_steps < COMPILE_MIN_STEPS:
        log.info(
            "compile=auto: eager, the run plans %d optimiser steps (it compiles from %d)",
            planned_steps,
            COMPILE_MIN_STEPS,
        )
        return False
    if not can_compile(accelerator, quiet=True):
        log.info("compile=auto: eager, torch.compile needs a C++ compiler on the CPU and none was found")
        return False
    log.info("compile=auto: compiling, the run plans %d optimiser steps", planned_steps)
    return True


def can_compile(accelerator: str, quiet: bool = False) -> bool:
    """torch.compile's CPU backend builds C++ kernels: without a compiler, say so and run eagerly."""
    if on_cuda(accelerator) or any(shutil.which(cc) for cc in ("c++", "g++", "clang++", "cl")):
        return True
    if not quiet:
        log.warning("compile=true but no C++ compiler was found for torch.compile on the CPU: running eagerly")
    return False
