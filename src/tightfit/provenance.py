"""Which machine a result came from, for result files and manifests.

A trial is repeatable bit for bit on one machine, but not across CPUs: the numeric libraries pick
their kernels by the instruction set (AVX2, AVX-512), their last bits differ, and a 300 s closed-loop
trial amplifies them into a different outcome for the same seed (learned large circle seed 3: 62.4 s
in a committed row, 78.3 s on an AVX-512 EPYC, 53.1 s there with the libraries held to AVX2). So
results name the CPU and its widest vector extension.
"""
from __future__ import annotations

import pathlib
import platform


def machine() -> str:
    """E.g. "x86_64 AMD EPYC avx512": architecture, CPU model, widest vector extension."""
    model, flags = "", set()
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name" and not model:
                model = value.strip()
            elif key.strip() == "flags" and not flags:
                flags = set(value.split())
    except OSError:
        pass
    simd = next((name for name, flag in (("avx512", "avx512f"), ("avx2", "avx2"), ("avx", "avx"))
                 if flag in flags), "")
    return " ".join(p for p in (platform.machine(), model or platform.processor(), simd) if p)
