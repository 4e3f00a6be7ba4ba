"""Sparse pattern (built once) and scatter of element arrays into global vectors and CSR data.

The pattern lives on the *free* dofs only (prescribed dofs are eliminated); element entries
are scattered through a precomputed position array, so no COO matrix is built per iteration.
With ``upper=True`` only the upper triangle is stored (PARDISO's symmetric storage).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np
import scipy.sparse as sp


@dataclass
class SparsePattern:
    """CSR pattern over the free dofs plus the scatter map of every element entry.

    indptr, indices: CSR structure (n_free x n_free), int32 and sorted.
    position: (E, d, d) int64 (d = 3 x nodes per element: 24 for hex8) index into the CSR data, or -1 for entries not stored (prescribed
    dofs, or the lower triangle when ``upper``).
    edofs: (E, d) global dof numbers; free_index: (n_dof,) free number of each dof or -1.
    """

    indptr: np.ndarray
    indices: np.ndarray
    position: np.ndarray
    edofs: np.ndarray
    free_index: np.ndarray
    n_free: int
    upper: bool

    @property
    def nnz(self) -> int:
        return int(self.indices.shape[0])

    def matrix(self, data: np.ndarray) -> sp.csr_matrix:
        """A CSR matrix sharing this pattern (no copy of index arrays)."""
        m = sp.csr_matrix((data, self.indices, self.indptr), shape=(self.n_free, self.n_free))
        m.has_sorted_indices = True
        return m


def element_dofs(cells: np.ndarray) -> np.ndarray:
    """(E, 3 n) global dofs of elements with n nodes each, node-major (dof = 3*node + i)."""
    return (3 * cells[:, :, None] + np.arange(3)[None, None, :]).reshape(cells.shape[0], 3 * cells.shape[1])


def build_pattern(cells: np.ndarray, n_nodes: int, fixed_dofs: np.ndarray, upper: bool) -> SparsePattern:
    """The CSR pattern over free dofs for element connectivity ``cells`` (E, n) (hex8: n = 8;
    Q2P1 macro elements: n = 27), computed once per model.

    Built from the node adjacency graph (3x3 dof blocks per node pair), then every element entry
    is located in it by binary search, so no (E*576)-long sort is needed."""
    n_dof = 3 * n_nodes
    fixed = np.zeros(n_dof, dtype=bool)
    fixed[np.asarray(fixed_dofs, dtype=np.int64)] = True
    free_index = np.full(n_dof, -1, dtype=np.int64)
    n_free = int((~fixed).sum())
    free_index[~fixed] = np.arange(n_free)
    cells = np.ascontiguousarray(cells, dtype=np.int64)
    n_en = cells.shape[1]
    rows = np.repeat(cells, n_en, axis=1).ravel()
    cols = np.tile(cells, (1, n_en)).ravel()
    graph = sp.csr_matrix((np.ones(rows.size, dtype=np.int8), (rows, cols)), shape=(n_nodes, n_nodes))
    graph.sum_duplicates()
    graph.sort_indices()
    g_ptr = graph.indptr.astype(np.int64)
    g_idx = graph.indices.astype(np.int64)
    indptr, indices = _pattern_from_graph(g_ptr, g_idx, free_index, n_free, upper)
    edofs = element_dofs(cells)
    position = _positions(edofs, free_index, indptr, indices, upper)
    return SparsePattern(
        indptr=indptr.astype(np.int32), indices=indices.astype(np.int32), position=position, edofs=edofs,
        free_index=free_index, n_free=n_free, upper=upper,
    )


@nb.njit(cache=True)
def _pattern_from_graph(g_ptr, g_idx, free_index, n_free, upper):
    n_nodes = g_ptr.shape[0] - 1
    counts = np.zeros(n_free + 1, dtype=np.int64)
    for n in range(n_nodes):
        for i in range(3):
            r = free_index[3 * n + i]
            if r < 0:
                continue
            c = 0
            for p in range(g_ptr[n], g_ptr[n + 1]):
                m = g_idx[p]
                for k in range(3):
                    col = free_index[3 * m + k]
                    if col >= 0 and (not upper or col >= r):
                        c += 1
            counts[r + 1] = c
    indptr = np.cumsum(counts)
    indices = np.empty(indptr[-1], dtype=np.int64)
    for n in range(n_nodes):
        for i in range(3):
            r = free_index[3 * n + i]
            if r < 0:
                continue
            q = indptr[r]
            for p in range(g_ptr[n], g_ptr[n + 1]):
                m = g_idx[p]
                for k in range(3):
                    col = free_index[3 * m + k]
                    if col >= 0 and (not upper or col >= r):
                        indices[q] = col
                        q += 1
    return indptr, indices


@nb.njit(cache=True, inline="always")
def _find(indices, lo, hi, c):
    """Position of column c in the sorted slice indices[lo:hi] (binary search), or -1."""
    end = hi
    while lo < hi:
        mid = (lo + hi) // 2
        if indices[mid] < c:
            lo = mid + 1
        else:
            hi = mid
    return lo if lo < end and indices[lo] == c else -1


@nb.njit(cache=True)
def _positions(edofs, free_index, indptr, indices, upper):
    n_el, nd = edofs.shape
    pos = np.full((n_el, nd, nd), -1, dtype=np.int64)
    for e in range(n_el):
        for a in range(nd):
            r = free_index[edofs[e, a]]
            if r < 0:
                continue
            lo0 = indptr[r]
            hi0 = indptr[r + 1]
            for b in range(nd):
                c = free_index[edofs[e, b]]
                if c < 0 or (upper and c < r):
                    continue
                pos[e, a, b] = _find(indices, lo0, hi0, c)
    return pos


@nb.njit(cache=True)
def scatter_matrix(ke, position, data):
    """data[position[e, r, s]] += ke[e, r, s] for stored entries (data zeroed here)."""
    data[:] = 0.0
    n_el, nd = ke.shape[0], ke.shape[1]
    for e in range(n_el):
        for r in range(nd):
            for s in range(nd):
                p = position[e, r, s]
                if p >= 0:
                    data[p] += ke[e, r, s]


@nb.njit(cache=True)
def scatter_vector(fe, edofs, out):
    """out[edofs[e, r]] += fe[e, r] over all dofs (out zeroed here)."""
    out[:] = 0.0
    nd = fe.shape[1]
    for e in range(fe.shape[0]):
        for r in range(nd):
            out[edofs[e, r]] += fe[e, r]


@nb.njit(cache=True)
def element_matvec(ke, edofs, v, out):
    """out = K v with K given as element matrices (no global matrix needed); out zeroed here."""
    out[:] = 0.0
    nd = ke.shape[1]
    for e in range(ke.shape[0]):
        for r in range(nd):
            s = 0.0
            for c in range(nd):
                s += ke[e, r, c] * v[edofs[e, c]]
            out[edofs[e, r]] += s


@nb.njit(cache=True)
def _locate(indptr, indices, sub_ptr, sub_idx, out):
    """out[k] = position in (indptr, indices) of entry k of the sorted CSR structure (sub_ptr,
    sub_idx), or -1 where that entry is not stored; returns the number of missing entries."""
    missing = 0
    for r in range(sub_ptr.shape[0] - 1):
        lo0 = indptr[r]
        hi0 = indptr[r + 1]
        for k in range(sub_ptr[r], sub_ptr[r + 1]):
            out[k] = _find(indices, lo0, hi0, sub_idx[k])
            if out[k] < 0:
                missing += 1
    return missing


class GrowingPattern:
    """The element pattern plus every extra entry a force term (contact) has added so far.

    Contact couples nodes of different bodies, and which pairs are active changes from one
    Newton iteration to the next; a matrix whose sparsity follows them would make PARDISO redo
    its symbolic analysis (as costly as a factorisation) nearly every iteration. Here the pattern
    only grows: entries once seen stay stored (as zeros when inactive), so the analysis is redone
    only when a coupling appears that was never active before."""

    def __init__(self, base: SparsePattern) -> None:
        self.base = base
        self.indptr = base.indptr
        self.indices = base.indices
        self._base_pos = np.arange(base.nnz, dtype=np.int64)
        #: times the pattern grew (each costs one symbolic analysis in PARDISO)
        self.n_grown = 0

    @property
    def nnz(self) -> int:
        return int(self.indices.shape[0])

    def _grow(self, extra: sp.csr_matrix) -> None:
        n = self.base.n_free
        cur = sp.csr_matrix((np.ones(self.nnz, dtype=np.int8), self.indices, self.indptr), shape=(n, n))
        add = sp.csr_matrix((np.ones(extra.nnz, dtype=np.int8), extra.indices, extra.indptr), shape=(n, n))
        union = cur + add  # int8 ones: no entry cancels
        union.sort_indices()
        self.indptr = union.indptr.astype(np.int32)
        self.indices = union.indices.astype(np.int32)
        self._base_pos = np.empty(self.base.nnz, dtype=np.int64)
        _locate(self.indptr, self.indices, self.base.indptr, self.base.indices, self._base_pos)
        self.n_grown += 1

    def matrix(self, data: np.ndarray, extra: sp.csr_matrix | None) -> sp.csr_matrix:
        """The element matrix (``data`` on the base pattern) plus ``extra`` (free dofs, the
        stored triangle, canonical CSR), on the grown pattern."""
        if extra is None or extra.nnz == 0:
            if self.n_grown == 0:
                return self.base.matrix(data)  # nothing added yet: no copy
            out = np.zeros(self.nnz)
        else:
            pos = np.empty(extra.nnz, dtype=np.int64)
            if _locate(self.indptr, self.indices, extra.indptr, extra.indices, pos):
                self._grow(extra)
                _locate(self.indptr, self.indices, extra.indptr, extra.indices, pos)
            out = np.zeros(self.nnz)
            out[pos] = extra.data  # canonical: each entry once
        out[self._base_pos] += data
        m = sp.csr_matrix((out, self.indices, self.indptr), shape=(self.base.n_free, self.base.n_free))
        m.has_sorted_indices = True
        return m
