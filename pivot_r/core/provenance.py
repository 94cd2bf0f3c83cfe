"""What a result was made with: the CPU and the versions of the libraries that decide its numbers.

Why: MuJoCo's and numpy's floating point differ across CPUs and releases, so the same command and seed can give
other demos elsewhere (README, *The dataset*), and the same benchmark differs several-fold between the AMX and the
AVX2 machines this project ran on. Datasets and benchmark results record this, so a difference can be traced.
"""
from __future__ import annotations

import os
import platform
from importlib import metadata
from pathlib import Path

LIBRARIES = ("numpy", "mujoco", "h5py", "torch")


def _cpuinfo(cpuinfo: str | None) -> tuple[str, set[str]]:
    """(model name, flags) from /proc/cpuinfo's text (read when None; empty where there is none)."""
    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text()
        except OSError:
            cpuinfo = ""
    name, flags = platform.processor() or platform.machine(), set()
    for line in cpuinfo.splitlines():
        key, _, value = line.partition(":")
        if key.strip() == "model name":
            name = value.strip()
        elif key.strip() == "flags":
            flags = set(value.split())
    return name, flags


def cpu_flags(cpuinfo: str | None = None) -> set[str]:
    return _cpuinfo(cpuinfo)[1]


# CPU flags of units that multiply bf16 natively. Without one, bf16 autocast is emulated and slower than fp32 on a
# CPU; with AVX-512 BF16 a cpu-preset training step ran 1.9x faster in bf16, with AMX about 1.4x (measured here).
BF16_UNITS = ("amx_bf16", "avx512_bf16")


def cpu_has_native_bf16(cpuinfo: str | None = None) -> bool:
    """The one rule for bf16 on a CPU, for SimCLIP's pretraining and the policies' training alike."""
    return any(u in cpu_flags(cpuinfo) for u in BF16_UNITS)


def cpu_description(cpuinfo: str | None = None) -> str:
    """The CPU's model name and the widest matrix/vector unit it has, e.g. 'AMD EPYC (avx2), 2 cores'."""
    name, flags = _cpuinfo(cpuinfo)
    unit = next((u for u in ("amx_bf16", "avx512_bf16", "avx512f", "avx2") if u in flags), "no avx2")
    return f"{name} ({unit}), {os.cpu_count()} cores"


def made_with() -> dict[str, str]:
    """The CPU, Python and the versions of LIBRARIES (those installed)."""
    out = {"machine": cpu_description(), "python": platform.python_version()}
    for lib in LIBRARIES:
        try:
            out[lib] = metadata.version(lib)
        except metadata.PackageNotFoundError:
            pass
    return out
