"""Fixed-size float64 scratch arrays on the stack, for numba kernels that must not allocate.

``stack_3x3()``, ``stack_3()`` and the other ``stack_*()`` return C-contiguous arrays backed by an ``alloca``
in the calling function's frame (so they are private to the thread running it and vanish on
return; never return them). Used by :mod:`femuscle.materials.kernels` to hold per-call
intermediates (indexing homogeneous tuples with loop variables compiles to branch tables and was
about 3x slower in the tangent loop) and by :mod:`femuscle.fem.kernels` for the per-element
scratch inside its ``prange`` loop: ``np.empty`` there is a heap allocation per element through
numba's reference-counted runtime, which cost about a fifth of the default knee mesh's
single-threaded tangent evaluation and, contended between threads, kept the second thread from
helping (benchmarks/bench_kernel.py). In a
``prange`` body the slot is allocated once per thread's chunk and reused by every element.
"""

from __future__ import annotations

from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic
from numba.np.numpy_support import carray


@intrinsic
def _alloca_f64(typingctx, n):
    """Pointer to ``n`` (a compile-time integer literal) float64 slots on the caller's stack."""
    if not isinstance(n, types.IntegerLiteral):
        return None
    size = n.literal_value

    def codegen(context, builder, sig, args):
        ty = context.get_value_type(types.float64)
        return cgutils.alloca_once(builder, ty, size=size)

    return types.CPointer(types.float64)(n), codegen


@njit(inline="always")
def stack_3x3():
    """A 3x3 float64 scratch array on the caller's stack (uninitialised)."""
    return carray(_alloca_f64(9), (3, 3))


@njit(inline="always")
def stack_3():
    """A length-3 float64 scratch vector on the caller's stack (uninitialised)."""
    return carray(_alloca_f64(3), (3,))


@njit(inline="always")
def stack_6x9():
    """A 6x9 float64 scratch array on the caller's stack (uninitialised)."""
    return carray(_alloca_f64(54), (6, 9))


@njit(inline="always")
def stack_8x3():
    """An 8x3 float64 scratch array on the caller's stack (uninitialised): one per hex8 node."""
    return carray(_alloca_f64(24), (8, 3))


@njit(inline="always")
def stack_24():
    """A length-24 float64 scratch vector on the caller's stack (uninitialised): hex8 dofs."""
    return carray(_alloca_f64(24), (24,))


@njit(inline="always")
def stack_9x9():
    """A 9x9 float64 scratch array on the caller's stack (uninitialised): dP/dF."""
    return carray(_alloca_f64(81), (9, 9))


@njit(inline="always")
def stack_8x3x9():
    """An 8x3x9 float64 scratch array on the caller's stack (uninitialised)."""
    return carray(_alloca_f64(216), (8, 3, 9))


@njit(inline="always")
def stack_24x24():
    """A 24x24 float64 scratch array on the caller's stack (uninitialised): a hex8 tangent."""
    return carray(_alloca_f64(576), (24, 24))
