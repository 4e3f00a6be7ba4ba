"""The tangent's sparse pattern: element entries plus force-term (contact) entries that come and go.

The reference is the dense sum of the element matrix and the extra matrix; the point of
:class:`GrowingPattern` is that the pattern (and so PARDISO's symbolic analysis) only changes
when a coupling appears that was never stored before."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from femuscle.fem.assembly import GrowingPattern, build_pattern, scatter_matrix
from femuscle.mesh.box import box_mesh


def _extra(n: int, pairs: list[tuple[int, int]], rng, upper: bool) -> sp.csr_matrix:
    """A symmetric coupling matrix on the given (row, col) pairs (and their mirrors)."""
    r = np.array([p[0] for p in pairs] + [p[1] for p in pairs])
    c = np.array([p[1] for p in pairs] + [p[0] for p in pairs])
    v = np.tile(rng.uniform(-1.0, 1.0, len(pairs)), 2)
    m = sp.csr_matrix((v, (r, c)), shape=(n, n))
    if upper:
        m = sp.triu(m, format="csr")
    m.sum_duplicates()
    return m


@pytest.mark.parametrize("upper", [True, False])
def test_grown_pattern_matrix_equals_the_dense_sum_and_grows_only_for_new_entries(upper):
    rng = np.random.default_rng(3)
    mesh = box_mesh(3, 1, 1, (3.0, 1.0, 1.0))
    pat = build_pattern(mesh.cells, mesh.n_nodes, np.arange(6), upper=upper)
    ke = rng.uniform(-1.0, 1.0, (mesh.n_elements, 24, 24))
    ke = ke + ke.transpose(0, 2, 1)
    data = np.zeros(pat.nnz)
    scatter_matrix(ke, pat.position, data)
    n = pat.n_free
    # dof pairs that no element couples (3 elements in a row: nodes of the two end layers)
    dense = pat.matrix(np.ones(pat.nnz)).toarray()
    dense = dense + dense.T
    rows, cols = np.nonzero(np.triu(dense == 0.0))
    far = [(int(rows[k]), int(cols[k])) for k in (0, len(rows) // 2, len(rows) - 1)]
    g = GrowingPattern(pat)

    def check(extra):
        A = g.matrix(data, extra)
        ref = pat.matrix(data).toarray() + (0.0 if extra is None else extra.toarray())
        np.testing.assert_allclose(A.toarray(), ref, rtol=0, atol=1e-14)
        # sorted CSR, as PARDISO requires
        assert all(np.all(np.diff(A.indices[A.indptr[i]:A.indptr[i + 1]]) > 0) for i in range(n))

    check(None)
    assert g.n_grown == 0 and g.nnz == pat.nnz
    inside = [(r, int(pat.indices[pat.indptr[r + 1] - 1])) for r in (0, 4)]
    check(_extra(n, inside, rng, upper))  # couplings the elements already have
    assert g.n_grown == 0
    check(_extra(n, far[:2], rng, upper))  # new couplings: the pattern grows
    assert g.n_grown == 1
    grown = (g.indptr, g.indices)
    check(_extra(n, far[1:2], rng, upper))  # a subset: stored entries kept (as zeros)
    check(None)
    assert g.n_grown == 1 and g.indptr is grown[0] and g.indices is grown[1]
    check(_extra(n, far, rng, upper))  # one more new coupling
    assert g.n_grown == 2
    assert g.nnz == pat.nnz + (3 if upper else 6)


def test_pardiso_analysis_is_reused_while_contact_pairs_come_and_go():
    pytest.importorskip("pypardiso")
    from femuscle.solve.linear import PardisoSolver

    rng = np.random.default_rng(5)
    mesh = box_mesh(3, 1, 1, (3.0, 1.0, 1.0))
    pat = build_pattern(mesh.cells, mesh.n_nodes, np.arange(12), upper=True)
    ke = np.zeros((mesh.n_elements, 24, 24))
    for e in range(mesh.n_elements):
        b = rng.uniform(-1.0, 1.0, (24, 24))
        ke[e] = b @ b.T + 24.0 * np.eye(24)  # positive definite element matrices
    data = np.zeros(pat.nnz)
    scatter_matrix(ke, pat.position, data)
    n = pat.n_free
    g = GrowingPattern(pat)
    lin = PardisoSolver()
    sets = [[(0, n - 1)], [], [(0, n - 1), (1, n - 2)], [(1, n - 2)], [(0, n - 1)]]
    for pairs in sets:
        extra = None if not pairs else _extra(n, pairs, rng, True) * 0.1
        A = g.matrix(data, extra)
        lin.factorize(A)
        b = rng.uniform(-1.0, 1.0, n)
        full = A + sp.triu(A, k=1).T
        np.testing.assert_allclose(full @ lin.solve(b), b, rtol=0, atol=1e-10)
    # one analysis per pattern that appeared: the element pattern grown by (0, n-1), then by
    # (1, n-2); the sets without them reuse the grown pattern
    assert lin.n_analysis == 2 and g.n_grown == 2
