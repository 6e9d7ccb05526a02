"""What this machine computes with: its CPU class (the widest vector and matrix hardware PyTorch's
kernels use), the robot-class profile, and whether torch.compile can build kernels here.

oneDNN, ATen and MKL each read their ISA cap once, at first use, so a capped class needs a process
started with it set (`emulated_env`); at SSE, MKL takes `MKL_CBWR=COMPATIBLE`, the only cap it
honours on AMD CPUs. Usage: docs/deploy.md#measure-speed-dflow-bench.
"""

from __future__ import annotations

import argparse
import logging
import os
import shutil
import sys
from pathlib import Path

log = logging.getLogger(__name__)

CPU_CLASSES = ("AMX-bf16", "AVX-512", "AVX2", "SSE")
# the environment that caps a process at a class (None: the machine's own)
CLASS_ENV: dict[str, dict[str, str]] = {
    "AVX-512": {
        "ONEDNN_MAX_CPU_ISA": "AVX512_CORE",
        "ATEN_CPU_CAPABILITY": "avx512",
        "MKL_ENABLE_INSTRUCTIONS": "AVX512",
    },
    "AVX2": {"ONEDNN_MAX_CPU_ISA": "AVX2", "ATEN_CPU_CAPABILITY": "avx2", "MKL_ENABLE_INSTRUCTIONS": "AVX2"},
    "SSE": {
        "ONEDNN_MAX_CPU_ISA": "SSE41",
        "ATEN_CPU_CAPABILITY": "default",
        "MKL_ENABLE_INSTRUCTIONS": "SSE4_2",
        "MKL_CBWR": "COMPATIBLE",
    },
}
# every setting a cap may set, in the order a description names them
CAP_KEYS = tuple(dict.fromkeys(key for env in CLASS_ENV.values() for key in env))
ROBOT_THREADS = 1
# why an explicit bf16 on such a CPU is kept with a warning (training and Segmenter)
EMULATED_BF16 = "this CPU has no native bf16 (AMX or AVX512-BF16): emulated, it runs many times slower than fp32"

# oneDNN's ISA names, narrowest first, by the class each reaches (AMX from AVX512_CORE_AMX; AVX
# without AVX2 has no FMA and counts with SSE)
_ONEDNN_NAMES = {
    "SSE": ("SSE41", "AVX"),
    "AVX2": ("AVX2", "AVX2_VNNI", "AVX2_VNNI_2"),
    "AVX-512": ("AVX512_CORE", "AVX512_CORE_VNNI", "AVX512_CORE_BF16", "AVX10_1_512", "AVX512_CORE_FP16"),
    "AMX-bf16": ("AVX10_1_512_AMX", "AVX512_CORE_AMX", "AVX10_1_512_AMX_FP16", "AVX512_CORE_AMX_FP16", "DEFAULT"),
}
_ONEDNN_CLASS = {name: cpu for cpu, names in _ONEDNN_NAMES.items() for name in names}  # narrowest first
_ATEN_CLASS = {"default": "SSE", "avx2": "AVX2", "avx512": "AVX-512"}


def cpuinfo_field(key: str, cpuinfo: str | None = None) -> str:
    """The value of the first `key` line of /proc/cpuinfo (or of `cpuinfo`); '' where unreadable or absent."""
    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text()
        except OSError:
            return ""
    return next((line.split(":", 1)[1].strip() for line in cpuinfo.splitlines() if line.startswith(key)), "")


def cpu_flags(cpuinfo: str | None = None) -> set[str]:
    """The processor's feature flags (the first `flags` line of /proc/cpuinfo); empty where unreadable."""
    return set(cpuinfo_field("flags", cpuinfo).split())


def hardware_class(flags: set[str]) -> str:
    """The class the processor's own flags reach."""
    if "amx_bf16" in flags and "amx_tile" in flags:
        return "AMX-bf16"
    if "avx512f" in flags:
        return "AVX-512"
    if "avx2" in flags and "fma" in flags:
        return "AVX2"
    return "SSE"


def cpu_class(flags: set[str] | None = None, env: dict[str, str] | None = None) -> str:
    """The class this process computes in: the hardware's, capped by ONEDNN_MAX_CPU_ISA and
    ATEN_CPU_CAPABILITY where they are set (an unknown value caps nothing)."""
    flags = cpu_flags() if flags is None else flags
    env = dict(os.environ) if env is None else env
    onednn = _ONEDNN_CLASS.get(env.get("ONEDNN_MAX_CPU_ISA", "").strip().upper())
    aten = _ATEN_CLASS.get(env.get("ATEN_CPU_CAPABILITY", "").strip().lower())
    # the narrowest of the hardware's class and the caps that are set
    return max((c for c in (hardware_class(flags), onednn, aten) if c), key=CPU_CLASSES.index)


def describe_class(flags: set[str] | None = None, env: dict[str, str] | None = None, robot: bool = False) -> str:
    """The class in words, as figures are labelled: e.g. 'AVX-512' or 'SSE, emulated on an AMX-bf16
    CPU (ONEDNN_MAX_CPU_ISA=SSE41, ATEN_CPU_CAPABILITY=default)'; robot=True names the profile."""
    flags = cpu_flags() if flags is None else flags
    env = dict(os.environ) if env is None else env
    found = cpu_class(flags, env)
    text = f"robot-class profile ({found}, {ROBOT_THREADS} thread, fp32)" if robot else found
    if found != hardware_class(flags):  # emulated: capped below the hardware's class
        caps = ", ".join(f"{k}={env[k]}" for k in CAP_KEYS if k in env)
        text += f", emulated on an {hardware_class(flags)} CPU ({caps})"
    return text


def bf16_native_here(flags: set[str] | None = None, env: dict[str, str] | None = None) -> bool:
    """Whether bf16 runs natively in this process: AMX or AVX512-BF16 in the hardware and not
    capped away by ONEDNN_MAX_CPU_ISA."""
    flags = cpu_flags() if flags is None else flags
    env = dict(os.environ) if env is None else env
    if not ({"amx_bf16", "avx512_bf16"} & flags):
        return False
    onednn = env.get("ONEDNN_MAX_CPU_ISA", "").strip().upper()
    names = list(_ONEDNN_CLASS)
    return onednn not in names or names.index(onednn) >= names.index("AVX512_CORE_BF16")


def check_cap(cpu: str, flags: set[str] | None = None) -> None:
    """Refuse a cap wider than the processor: its kernels would run instructions the CPU lacks
    (SIGILL), not emulate anything."""
    found = hardware_class(cpu_flags() if flags is None else flags)
    if CPU_CLASSES.index(cpu) < CPU_CLASSES.index(found):
        narrower = [c for c in CPU_CLASSES[CPU_CLASSES.index(found) :] if c != "AMX-bf16"]
        raise ValueError(
            f"this CPU is of the {found} class and cannot run as {cpu}, a wider one: a cap can only narrow it; "
            f"choose {' or '.join(narrower)}"
        )


def thread_counts(runtime_choice: bool = False):
    """An argparse type: the comma-separated thread counts of dflow bench's and dflow runtime bench's
    --threads, each `all` (this machine's CPUs) or a whole number >= 1; in order, each once. With
    `runtime_choice`, 0 or less is 0, the runtime's own choice, as contract.thread_count reads it."""
    from dflow.deploy.contract import thread_count

    def count(item: str) -> int | None:
        if item == "all":
            return os.cpu_count() or 1
        if not item.removeprefix("-").isdigit():
            return None
        if runtime_choice:
            return thread_count(int(item)) or 0
        return int(item) if int(item) >= 1 else None

    def parse(text: str) -> list[int]:
        items = [item.strip() for item in text.split(",") if item.strip()]
        counts = [count(item) for item in items]
        wrong = [item for item, c in zip(items, counts, strict=True) if c is None]
        if wrong or not items:
            shown = ", ".join(wrong) or repr(text)
            numbers = "whole numbers (0 or less: the runtime's choice)" if runtime_choice else "whole numbers >= 1"
            raise argparse.ArgumentTypeError(f"{shown}: give thread counts, comma-separated: all or {numbers}")
        return list(dict.fromkeys(counts))

    return parse


def thread_values_joined(argv: list[str] | None) -> list[str]:
    """argv (None: the command line's) with `--threads -3,1` as `--threads=-3,1`: argparse takes a value
    that starts with '-' and is not one number for an option, and stopped with "expected one argument"."""
    joined = list(sys.argv[1:] if argv is None else argv)
    for i in range(len(joined) - 2, -1, -1):
        if joined[i] == "--threads" and joined[i + 1][:1] == "-" and joined[i + 1][1:2].isdigit():
            joined[i : i + 2] = [f"--threads={joined[i + 1]}"]
    return joined


def emulated_env(cpu: str, base: dict[str, str] | None = None) -> dict[str, str]:
    """The environment of a process capped at class `cpu` (one of CPU_CLASSES; AMX-bf16: uncapped)."""
    if cpu not in CPU_CLASSES:
        raise ValueError(f"unknown CPU class {cpu!r}; known: {', '.join(CPU_CLASSES)}")
    return {**(os.environ if base is None else base), **CLASS_ENV.get(cpu, {})}


def cuda_missing(asked: str) -> bool:
    """Whether `asked` (trainer.accelerator, or a --device) names a CUDA GPU and none is visible."""
    import torch

    return asked in ("gpu", "cuda") and not torch.cuda.is_available()


def device_flag(text: str) -> str:
    """An argparse type: the --device of dflow predict and dflow bench, cpu or cuda (where visible)."""
    if text not in ("cpu", "cuda"):
        raise argparse.ArgumentTypeError(f"{text}: choose from cpu, cuda (or leave --device out: cuda when present)")
    if cuda_missing(text):
        raise argparse.ArgumentTypeError("cuda asks for a CUDA GPU and none is visible; use --device cpu")
    return text


def on_cuda(accelerator: str) -> bool:
    """Whether `trainer.accelerator` puts the run on a CUDA GPU here."""
    import torch

    return accelerator in ("auto", "gpu", "cuda") and torch.cuda.is_available()


def can_compile(accelerator: str, quiet: bool = False) -> bool:
    """torch.compile's CPU backend builds C++ kernels with the compiler inductor searches for ($CXX,
    else g++ on Linux): without it, say so and run eagerly."""
    from torch._inductor import config

    searched = config.cpp.cxx if isinstance(config.cpp.cxx, list | tuple) else (config.cpp.cxx,)
    if on_cuda(accelerator) or any(cc and shutil.which(cc) for cc in searched):
        return True
    if not quiet:
        log.warning("compile=true but no C++ compiler was found for torch.compile on the CPU: running eagerly")
    return False
