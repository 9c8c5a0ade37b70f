import pathlib
import platform

from tightfit.provenance import machine


def test_machine_names_the_architecture_the_cpu_and_its_widest_vector_extension() -> None:
    m = machine()
    assert m.startswith(platform.machine())
    cpuinfo = pathlib.Path("/proc/cpuinfo")
    lines = cpuinfo.read_text().splitlines() if cpuinfo.exists() else []
    models = [line.split(":", 1)[1].strip() for line in lines if line.startswith("model name")]
    if models:
        assert models[0] in m
    flags = next((line.split(":", 1)[1].split() for line in lines if line.startswith("flags")), [])
    widest = "avx512" if "avx512f" in flags else "avx2" if "avx2" in flags else None
    if widest:
        assert m.endswith(widest)
