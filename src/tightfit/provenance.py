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


def git_commit(cwd: str | pathlib.Path | None = None, ignore: tuple[str, ...] = ()) -> tuple[str, bool]:
    """(short hash, dirty) of the checkout the package runs from ("unknown", False outside git).
    Dirty counts tracked files only (runs/ and other ignored or new files do not change a trial),
    and none under the ignore prefixes (paths from the repository's root)."""
    import subprocess

    where = pathlib.Path(cwd) if cwd is not None else pathlib.Path(__file__).resolve().parent
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                                cwd=where, check=True).stdout.strip()
        changed = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                                 text=True, cwd=where, check=True).stdout.splitlines()
    except (OSError, subprocess.CalledProcessError):
        return "unknown", False
    paths = [line[3:].split(" -> ")[-1] for line in changed if line.strip()]
    return commit, any(not p.startswith(ignore) for p in paths) if ignore else bool(paths)


def versions() -> dict[str, str]:
    """The versions of the libraries whose numerics decide a trial."""
    from importlib import metadata

    out = {}
    for name in ("tightfit", "numpy", "scipy", "mujoco", "torch", "open3d", "ompl"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "absent"
    return out
