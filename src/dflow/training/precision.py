"""The precision and compile policy every command shares: what `precision=auto` and
`compile=auto` mean on this device, whether the CPU computes bf16 natively, and whether
`torch.compile` can run here.

`compile=auto` compiles a training run when the compile time is paid back within the run. The
rule and its measurement (D-Flow_small at 320x240, a training step of 4 clips x 4 frames, 2 cores):

    CPU class                       eager s/step   compiled s/step   first compiled step
    AMX-bf16 (bf16 autocast)        4.40           2.13              45.7 s
    AVX-512 without AMX (fp32)      7.75           3.13              29.1 s

so on both classes a compiled step saves 2.3 to 4.6 s, and the compile (the first step, plus the
validation graph) is paid back after about 20 to 40 steps. The default run's steps (2 crops of
8 frames at 80x60) on a 2-core Xeon at 2.0 GHz with AVX-512 and no AMX: about 1.1 s eager (40
steps in 44 s), 0.65 s compiled (85 steps an epoch in 54-56 s), after a cold compile of about
2 min, so its 340 steps take about 5:40 compiled against 6:15 eager (4 crops of 8 frames: 2.1 s
eager, 1.15 s compiled, 168 steps in 5:15 against 5:55; 4 crops of 4 frames: 1.1 s eager, 0.61 s
compiled, a 75 s compile, 376 steps in 5:05 against 6:55). `auto` therefore compiles where there is
a compiler (CUDA, or a C++ compiler for the CPU backend), the model has weights to train, and the
run plans at least COMPILE_MIN_STEPS optimiser steps; a short or debugging run stays eager. An
explicit `compile=true` or `false` always wins. Streaming inference (`dflow.bench`,
`dflow.Segmenter`) is a different trade, measured per engine by `dflow.bench`.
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
    if accelerator in ("auto", "gpu", "cuda") and torch.cuda.is_available():
        return "bf16-mixed" if torch.cuda.is_bf16_supported() else "16-mixed"
    return "bf16-mixed" if cpu_has_native_bf16() else "32-true"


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
    import torch

    on_cuda = accelerator in ("auto", "gpu", "cuda") and torch.cuda.is_available()
    if on_cuda or any(shutil.which(cc) for cc in ("c++", "g++", "clang++", "cl")):
        return True
    if not quiet:
        log.warning("compile=true but no C++ compiler was found for torch.compile on the CPU: running eagerly")
    return False
