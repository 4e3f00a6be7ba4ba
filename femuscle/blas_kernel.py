"""One OpenBLAS kernel set for every run, chosen before numpy loads.

Standard library only: :func:`pin_openblas_kernel` must run before numpy or scipy is imported
(the ``femuscle`` command line calls it first thing; so do the benchmarks' worker processes).
"""

from __future__ import annotations

import os
import platform
import sys

#: OpenBLAS kernel set fixed when the user has not chosen one
OPENBLAS_KERNEL = "Haswell"


def cpuinfo_field(name: str) -> str | None:
    """The value of the first /proc/cpuinfo line whose key is ``name`` (case-insensitive, e.g.
    "model name", "flags"); None where there is no such line or file (not Linux)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as fh:
            for line in fh:
                key, sep, value = line.partition(":")
                if sep and key.strip().lower() == name:
                    return value.strip()
    except OSError:
        pass
    return None


def cpu_flags() -> set[str]:
    """The processor's feature flags (Linux: /proc/cpuinfo; empty elsewhere)."""
    return set((cpuinfo_field("flags") or "").split())


def pin_openblas_kernel() -> None:
    """Fix OpenBLAS's kernels (numpy's and scipy's BLAS and LAPACK, also behind numba's matrix
    products) to its Haswell set, unless ``OPENBLAS_CORETYPE`` is already set, numpy is already
    loaded (too late to choose) or the processor cannot run them (x86-64 with AVX2 and FMA needed).

    Why: OpenBLAS picks its kernels by the processor when it loads, and different kernels add in
    different orders. A knee run's path through its instabilities follows those last bits: on one
    machine the coarse rf_vi case took 1862 Newton iterations with the Haswell kernels and 1845 with
    the SkylakeX ones that the same machine picks by itself (docs/knee_notebook.md "The same commit
    on an Intel processor (thirty-second and thirty-third sessions)"). The shipped figures were
    computed with Haswell's (the workplace sets the variable), so a fresh machine follows them."""
    if "OPENBLAS_CORETYPE" in os.environ or "numpy" in sys.modules or "scipy" in sys.modules:
        return
    if platform.machine().lower() not in ("x86_64", "amd64") or not {"avx2", "fma"} <= cpu_flags():
        return
    os.environ["OPENBLAS_CORETYPE"] = OPENBLAS_KERNEL
