"""The software a run was computed with, recorded in its summary.json.

A run's path through an instability (the knee cases' snap) hangs on round-off, and round-off
hangs on the numerical libraries and on the processor they dispatch for (MKL picks its code path
by the CPU): the same case and code took 2202 Newton iterations on the twenty-ninth session's
machine and 2204 on a fresh installation on the thirtieth's, neither of which was recorded. So
every summary names the versions, the CPU and the OpenBLAS kernels loaded (OpenBLAS picks them by
the processor unless ``OPENBLAS_CORETYPE`` is set, and they move a run's path too; the command
line fixes them, :mod:`femuscle.blas_kernel`), and a resumed run says in its log when they differ
from those its first part ran with.
"""

from __future__ import annotations

import os
import platform
import sys
from importlib import metadata
from typing import Any, Mapping

from femuscle.blas_kernel import cpuinfo_field

#: distributions whose versions can move a run's numbers (solvers, kernels, geometry)
PACKAGES = ("femuscle", "numpy", "scipy", "numba", "llvmlite", "pypardiso", "mkl", "meshio", "trimesh",
            "pyvista", "vtk")

#: environment variables that choose the code path of the numerical libraries (MKL's instruction
#: set branch, OpenBLAS's kernel, the CPU numba compiles for); recorded when set
VARIABLES = ("MKL_CBWR", "MKL_ENABLE_INSTRUCTIONS", "OPENBLAS_CORETYPE", "NUMBA_CPU_NAME", "NUMBA_CPU_FEATURES",
             "NUMBA_OPT")


def _cpu() -> str:
    """The processor's model name (Linux: /proc/cpuinfo), else what :mod:`platform` says."""
    return cpuinfo_field("model name") or platform.processor() or "unknown"


def _blas() -> list[str]:
    """numpy's and scipy's OpenBLAS, "openblas <version> (<kernel set>)" each, as threadpoolctl
    reports them: the kernels OpenBLAS picked for the processor, or those ``OPENBLAS_CORETYPE``
    chose. [] where threadpoolctl is missing or the BLAS is another (MKL's version is in
    ``packages``; its code path is chosen by ``MKL_CBWR``)."""
    try:
        import numpy  # noqa: F401  (both libraries loaded, so the record does not hang on
        import scipy.linalg  # noqa: F401  what the process happened to import before)
        from threadpoolctl import threadpool_info
    except ImportError:
        return []
    out = set()
    for lib in threadpool_info():
        if lib.get("internal_api") == "openblas":
            out.add(f"openblas {lib.get('version')} ({lib.get('architecture')})")
    return sorted(out)


def environment() -> dict[str, Any]:
    """Python version, platform, CPU, the installed version of each of :data:`PACKAGES` (None
    where a package is not installed), the loaded BLAS libraries with their kernel set (``blas``)
    and the :data:`VARIABLES` that are set."""
    versions: dict[str, str | None] = {}
    for name in PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return {
        "python": platform.python_version(),
        "implementation": sys.implementation.name,
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpu": _cpu(),
        "packages": versions,
        "blas": _blas(),
        "variables": {k: os.environ[k] for k in VARIABLES if k in os.environ},
    }


def environment_changes(before: Mapping[str, Any] | None, after: Mapping[str, Any]) -> list[str]:
    """What differs between two :func:`environment` records, one "name old -> new" string per
    difference (Python, machine, CPU, the OpenBLAS kernels, packages in :data:`PACKAGES` order, then
    the variables);
    [] when ``before`` is None (a summary written before the record existed) or equal."""
    if not before:
        return []
    top = ("python", "machine", "cpu")
    # "blas" is compared only where both records have it (older summaries lack it)
    both = "blas" in before and "blas" in after
    blas = ("; ".join(before["blas"]), "; ".join(after["blas"])) if both else ("", "")
    return (_changes({k: before.get(k) for k in top}, {k: after.get(k) for k in top}, order=top)
            + _changes({"blas": blas[0]}, {"blas": blas[1]})
            + _changes(before.get("packages") or {}, after.get("packages") or {}, order=PACKAGES)
            + _changes(before.get("variables") or {}, after.get("variables") or {}, prefix="$", unset="(unset)"))


def _changes(old: Mapping[str, Any], new: Mapping[str, Any], order: tuple[str, ...] = (), prefix: str = "",
             unset: Any = None) -> list[str]:
    """"<prefix>name old -> new" for every key whose value differs (``unset`` for a missing one),
    the keys of ``order`` first, in that order, then the others sorted."""
    keys = set(old) | set(new)
    names = [k for k in order if k in keys] + sorted(keys - set(order))
    return [f"{prefix}{k} {old.get(k, unset)} -> {new.get(k, unset)}" for k in names
            if old.get(k, unset) != new.get(k, unset)]


def describe(env: Mapping[str, Any]) -> str:
    """One line for a log: femuscle's version, Python, the CPU and the installed numerical
    packages of an :func:`environment` record."""
    pk = env.get("packages", {}) or {}
    libs = ", ".join(f"{n} {pk[n]}" for n in PACKAGES if n != "femuscle" and pk.get(n))
    var = "".join(f"; {k}={v}" for k, v in (env.get("variables", {}) or {}).items())
    blas = "".join(f"; BLAS {b}" for b in env.get("blas", []) or [])
    return (f"femuscle {pk.get('femuscle')}; Python {env.get('python')} on {env.get('cpu')} "
            f"({env.get('machine')}); {libs}{blas}{var}")
