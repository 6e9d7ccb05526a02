"""What `precision=auto` and `compile=auto` mean for a training run on this device.

`compile=auto` compiles only where the cold compile is paid back: there is a compiler, the model
has weights to train, and the run plans at least COMPILE_MIN_STEPS optimiser steps (a resumed run:
those left; figures: docs/training.md, "On a CPU"). An explicit `compile=true` or `false` always wins.
"""

from __future__ import annotations

import logging

from dflow.deploy.cpu import EMULATED_BF16, bf16_native_here, can_compile, on_cuda

log = logging.getLogger(__name__)


def resolve_precision(precision: str, accelerator: str = "auto") -> str:
    """`auto`: bf16 autocast where the device computes bf16 natively (CPUs with AMX or AVX-512
    BF16, CUDA GPUs from Ampere on), 16-bit autocast on older GPUs, full fp32 otherwise. An explicit
    bf16 on a CPU without native bf16 is kept, with a warning: emulated, it runs many times slower."""
    import torch

    if str(precision) != "auto":
        cpu = accelerator in ("auto", "cpu") and not on_cuda(accelerator)
        if cpu and str(precision).startswith("bf16") and not bf16_native_here():
            log.warning("trainer.precision=%s: %s; use trainer.precision=auto or 32-true", precision, EMULATED_BF16)
        return str(precision)
    if on_cuda(accelerator):
        return "bf16-mixed" if torch.cuda.is_bf16_supported() else "16-mixed"
    return "bf16-mixed" if bf16_native_here() else "32-true"


# the fewest planned optimiser steps for which compile=auto compiles (see the module docstring)
COMPILE_MIN_STEPS = 100


def resolve_compile(setting: bool | str, accelerator: str, net, planned_steps: float) -> bool:
    """Whether to torch.compile the network for training: `setting` true/false as given, `auto`
    by the rule in the module docstring (logged, with the reason)."""
    if str(setting) != "auto":
        return bool(setting) and can_compile(accelerator)
    if not net.trainable:
        return False
    if planned_steps < COMPILE_MIN_STEPS:
        log.info(
            "compile=auto: eager, the run plans %s optimiser steps (it compiles from %d)",
            planned_steps,
            COMPILE_MIN_STEPS,
        )
        return False
    if not can_compile(accelerator, quiet=True):
        log.info("compile=auto: eager, torch.compile needs a C++ compiler on the CPU and none was found")
        return False
    log.info("compile=auto: compiling, the run plans %s optimiser steps", planned_steps)  # inf: no limit
    return True
