"""Shared fixtures and helpers for the femuscle tests."""

from __future__ import annotations

import os

# Tests must not open windows or use more threads than the CI machine has.
os.environ.setdefault("PYVISTA_OFF_SCREEN", "true")
os.environ.setdefault("MPLBACKEND", "Agg")

# The kernels of the command line (femuscle.blas_kernel), so in-process runs take its paths
from femuscle.blas_kernel import pin_openblas_kernel  # noqa: E402  (standard library only)

pin_openblas_kernel()
