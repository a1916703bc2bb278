"""What a benchmark ran on: CPU model, core counts, ISA flags, library versions, peak memory (Linux /proc).

Imports only the standard library, so the coordinating process stays light; library versions are read from the
installed distributions' metadata without importing them.
"""

from __future__ import annotations

import os
import platform
import resource
import sys
from importlib import metadata
from pathlib import Path

#: ISA flags that matter for the kernels onnxruntime and torch pick (vector width, FMA, int8 dot products, AMX).
ISA_FLAGS = ("sse4_2", "avx", "avx2", "fma", "avx_vnni", "avx512f", "avx512bw", "avx512vl", "avx512_vnni",
             "avx512_bf16", "avx512_fp16", "amx_tile", "amx_int8", "amx_bf16")
#: Distributions whose versions a report records (absent ones are left out).
LIBRARIES = ("numpy", "onnxruntime", "onnx", "torch", "opencv-python-headless", "opencv-python", "catfree3d")


def cpu_info(cpuinfo: Path = Path("/proc/cpuinfo")) -> dict[str, object]:
    """CPU model name, logical CPUs, physical cores (distinct (physical id, core id) pairs), CPUs this process may
    use, and which of :data:`ISA_FLAGS` the CPU reports. Fields that /proc/cpuinfo lacks are None."""
    model, flags, cores = None, set(), set()
    physical = core = None
    try:
        text = cpuinfo.read_text(encoding="utf-8", errors="replace")
    except OSError:
        text = ""
    for line in text.splitlines():
        key, _, value = (part.strip() for part in line.partition(":"))
        if key == "model name" and model is None:
            model = value
        elif key == "flags" and not flags:
            flags = set(value.split())
        elif key == "physical id":
            physical = value
        elif key == "core id":
            core = value
            cores.add((physical, core))
    affinity = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return {"model": model or platform.processor() or None, "logical_cpus": os.cpu_count(),
            "physical_cores": len(cores) or None, "usable_cpus": affinity,
            "isa_flags": [f for f in ISA_FLAGS if f in flags], "machine": platform.machine()}


def library_versions() -> dict[str, str]:
    """Python and the installed versions of :data:`LIBRARIES` (name -> version)."""
    versions = {"python": platform.python_version()}
    for name in LIBRARIES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return versions


def load_average() -> list[float] | None:
    """The 1, 5 and 15 minute load averages (other work on a shared machine skews timings), None if unknown."""
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:
        return None


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far, MiB (ru_maxrss: KiB on Linux, bytes on macOS)."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (1 << 20) if sys.platform == "darwin" else peak / 1024
