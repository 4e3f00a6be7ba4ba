"""Sparse direct solvers behind one small interface.

* :class:`PardisoSolver` — MKL PARDISO through pypardiso's ctypes wrapper, in the real
  symmetric-indefinite mode (mtype -2, upper triangle). pypardiso's own ``spsolve`` runs phase
  13 (analysis + factorisation + solve) whenever the matrix values change, i.e. it repeats the
  symbolic analysis every Newton iteration; here the analysis (phase 11) runs once per pattern
  and each new matrix only gets numerical factorisation (22) and solves (33).
* :class:`ScipySolver` — SciPy's SuperLU on the full matrix (used where MKL is unavailable).

``make_solver("auto")`` returns PARDISO when pypardiso imports and works, SciPy otherwise.

Threads and reproducibility. In its default mode PARDISO's thread count changes its round-off
(the order of its sums: 4e-11 relative in a solution of the default knee tangent between one and
two threads, benchmarks/bench_pardiso_threads.py), and on a path through an instability (the
knee cases' snap at 90-95 deg) that is enough to send Newton to another state, or to none.
:class:`PardisoSolver` therefore runs in MKL's conditional-numerical-reproducibility mode for
PARDISO (iparm(34) = :data:`CNR_THREADS`, a fixed value): its factorisations and solutions were
bitwise the same on 1, 2, 3 and 4 threads for every knee tangent tried
(tests/test_thread_independence.py), so it can use the cores (55 instead of 90 ms per
factorisation of the default knee tangent on two) and a run's result still does not depend on
them -- with numba's kernels (per-element writes, serial scatter) and BLAS held to one thread
during a solve (:meth:`femuscle.solve.newton.NewtonSolver.solve`). The mode's round-off differs
from the default mode's (1e-13..1e-11 relative in those solutions); ``iparm={34: 0}`` turns it off.
"""

from __future__ import annotations

import ctypes

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from femuscle.errors import FemuscleError


#: iparm(34) of :class:`PardisoSolver`: > 0 switches on MKL's reproducibility mode for PARDISO
#: (bitwise the same result on 1-4 threads for each fixed value tried; 1 and 2 gave the same
#: numbers, 4 and 8 others, all at the same speed on the two-core development machine)
CNR_THREADS = 2


class LinearSolverError(FemuscleError):
    """The linear system could not be factorised (singular or numerically broken)."""


class ScipySolver:
    """SuperLU on the full (both triangles) matrix."""

    name = "scipy"
    upper = False

    def __init__(self) -> None:
        self._lu = None
        self.inertia: tuple[int, int] | None = None

    def factorize(self, A: sp.csr_matrix) -> None:
        try:
            self._lu = spla.splu(A.tocsc())
        except RuntimeError as exc:  # "Factor is exactly singular"
            raise LinearSolverError(f"SciPy factorisation failed: {exc}") from exc

    def solve(self, b: np.ndarray) -> np.ndarray:
        return self._lu.solve(np.asarray(b, dtype=np.float64))

    def new_pattern(self) -> None:
        self._lu = None


class PardisoSolver:
    """MKL PARDISO, symmetric indefinite (mtype -2), upper-triangle CSR, analysis reused, in the
    reproducibility mode (module docstring) on ``threads`` OpenMP threads.

    Attributes: ``inertia`` = (positive, negative) eigenvalue counts of the last factorised
    matrix (PARDISO iparm(22), iparm(23)); a negative count on a stable equilibrium branch means
    the tangent lost positive definiteness (buckling or a lost equilibrium)."""

    name = "pardiso"
    upper = True

    def __init__(self, mtype: int = -2, iparm: dict[int, int] | None = None, threads: int = 1) -> None:
        import pypardiso  # noqa: F401  (import error -> caller falls back)

        if threads < 1:
            raise FemuscleError(f"PARDISO threads must be >= 1, got {threads}")
        #: OpenMP threads of PARDISO
        self.threads = int(threads)

        #: extra iparm settings, 1-based as in the MKL manual, applied before the analysis
        self.iparm_overrides = dict(iparm or {})

        self._ps = pypardiso.PyPardisoSolver(mtype=mtype)
        #: mkl_set_num_threads_local (returns the previous thread-local count; 0 = none set)
        self._set_local_threads = self._ps.libmkl.MKL_Set_Num_Threads_Local
        self._set_local_threads.restype = ctypes.c_int
        self.mtype = mtype
        self._analysed = False
        self._A = None
        self.inertia: tuple[int, int] | None = None
        self._ia = None
        self._ja = None
        self._pattern = (np.zeros(0), np.zeros(0))
        self.n_analysis = 0

    def _call(self, phase: int, A: sp.csr_matrix, b: np.ndarray) -> np.ndarray:
        # The thread count is set thread-locally around every call (mkl_set_num_threads_local,
        # which takes precedence over MKL's global and domain counts, and restored after it), so
        # that each solver runs all its phases with its own count (a count changed between the
        # analysis and the factorisation of one handle crashed MKL here). The PARDISO domain's
        # count, used before the twenty-first session, did not do: the Newton solver holds BLAS to
        # one thread (threadpoolctl calls mkl_set_num_threads(1)), and under that limit PARDISO
        # ran single-threaded whatever its domain said -- so no knee run had ever factorised on
        # two threads (docs/knee_notebook.md, twenty-first session).
        previous = self._set_local_threads(ctypes.c_int(self.threads))
        try:
            return self._pardiso(phase, A, b)
        finally:
            self._set_local_threads(ctypes.c_int(previous))

    def _pardiso(self, phase: int, A: sp.csr_matrix, b: np.ndarray) -> np.ndarray:
        ps = self._ps
        x = np.zeros_like(b)
        err = ctypes.c_int32(0)
        i32 = ctypes.POINTER(ctypes.c_int32)
        f64 = ctypes.POINTER(ctypes.c_double)
        ps._mkl_pardiso(
            ps.pt.ctypes.data_as(ctypes.POINTER(ps._pt_type[0])),
            ctypes.byref(ctypes.c_int32(1)), ctypes.byref(ctypes.c_int32(1)),
            ctypes.byref(ctypes.c_int32(self.mtype)), ctypes.byref(ctypes.c_int32(phase)),
            ctypes.byref(ctypes.c_int32(A.shape[0])), A.data.ctypes.data_as(f64),
            self._ia.ctypes.data_as(i32), self._ja.ctypes.data_as(i32),
            ps.perm.ctypes.data_as(i32), ctypes.byref(ctypes.c_int32(1)),
            ps.iparm.ctypes.data_as(i32), ctypes.byref(ctypes.c_int32(0)),
            b.ctypes.data_as(f64), x.ctypes.data_as(f64), ctypes.byref(err),
        )
        if err.value != 0:
            raise LinearSolverError(f"PARDISO phase {phase} failed with error {err.value}")
        return x

    def new_pattern(self) -> None:
        if self._analysed:
            self._ps.free_memory(everything=True)
        self._analysed = False

    def factorize(self, A: sp.csr_matrix) -> None:
        # the symbolic analysis is reused while the pattern is unchanged; contact terms that add
        # entries outside the element pattern change it, and only then is it redone
        if self._analysed and not (
            A.indptr.shape == self._pattern[0].shape and A.indices.shape == self._pattern[1].shape
            and np.array_equal(A.indptr, self._pattern[0]) and np.array_equal(A.indices, self._pattern[1])
        ):
            self.new_pattern()
        if not self._analysed:
            self._pattern = (A.indptr.copy(), A.indices.copy())
            self.n_analysis += 1
            self._ia = (A.indptr + 1).astype(np.int32)
            self._ja = (A.indices + 1).astype(np.int32)
            self._ps.iparm[:] = 0
            self._ps.iparm[0] = 1  # we set the parameters ourselves
            self._ps.iparm[1] = 2  # METIS nested dissection ordering
            self._ps.iparm[9] = 8  # pivot perturbation 1e-8 (default for symmetric indefinite)
            self._ps.iparm[10] = 0  # no scaling
            self._ps.iparm[12] = 0  # no weighted matching
            self._ps.iparm[33] = CNR_THREADS  # iparm(34): reproducible on any thread count
            self._ps.iparm[34] = 0  # one-based indices
            for k, v in self.iparm_overrides.items():
                self._ps.iparm[k - 1] = v
            self._call(11, A, np.zeros(A.shape[0]))
            self._analysed = True
        self._A = A
        self._call(22, A, np.zeros(A.shape[0]))
        self.inertia = (int(self._ps.iparm[21]), int(self._ps.iparm[22]))
        self.perturbed_pivots = int(self._ps.iparm[13])

    def solve(self, b: np.ndarray) -> np.ndarray:
        b = np.ascontiguousarray(b, dtype=np.float64)
        return self._call(33, self._A, b)


class PardisoNonsymmetric:
    """pypardiso as it comes (mtype 11, full matrix, its spsolve path) — for the benchmark only."""

    name = "pardiso-nonsym"
    upper = False

    def __init__(self) -> None:
        import pypardiso

        self._ps = pypardiso.PyPardisoSolver()
        self._A = None
        self.inertia = None

    def factorize(self, A: sp.csr_matrix) -> None:
        self._A = A
        self._ps.factorize(A)

    def solve(self, b: np.ndarray) -> np.ndarray:
        return self._ps.solve(self._A, b)

    def new_pattern(self) -> None:
        pass


def make_solver(name: str = "auto", threads: int = 1):
    """A linear solver by name: "auto" (PARDISO if available, else SciPy), "pardiso", "scipy";
    ``threads``: PARDISO's thread count (its result does not depend on it: module docstring)."""
    if name not in ("auto", "pardiso", "scipy", "pardiso-nonsym"):
        raise FemuscleError(f"unknown linear solver {name!r}: expected 'auto', 'pardiso' or 'scipy'")
    if name in ("auto", "pardiso"):
        try:
            return PardisoSolver(threads=threads)
        except (ImportError, OSError) as exc:
            if name == "pardiso":
                raise FemuscleError(f"PARDISO (pypardiso/MKL) is not available here: {exc}") from exc
    if name == "pardiso-nonsym":
        return PardisoNonsymmetric()
    return ScipySolver()
