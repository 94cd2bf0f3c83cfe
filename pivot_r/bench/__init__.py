"""Benchmarks: `python -m pivot_r.bench sim` and `python -m pivot_r.bench model`.

Each prints figures and ratios measured in one run and writes data/results/bench_<name>.json. Timings
live here rather than in tests: machines are shared and noisy, so a ratio measured in one run is the
only comparison worth printing.
"""
from __future__ import annotations

import os
import platform
from pathlib import Path


def cpu_description(cpuinfo: str | None = None) -> str:
    """The CPU's model name and the widest matrix/vector units it has. Why: the same 2-core figures differ
    several-fold between the machines this project ran on (bf16 AMX against AVX2 only), so a result must say
    which one produced it."""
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
    units = [u for u in ("amx_bf16", "avx512f", "avx2") if u in flags][:1]
    return f"{name} ({units[0] if units else 'no avx2'}), {os.cpu_count()} cores"
