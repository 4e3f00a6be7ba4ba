"""A run's result does not depend on the thread count.

numba's kernels (elements, contact) write per element or per slave node and scatter serially,
so the residual, tangent and energy must be bitwise the same with one or two threads; PARDISO
runs in MKL's reproducibility mode, bitwise the same on any thread count (in its default mode the
count changes the round-off, which on a path through an instability leads Newton elsewhere:
femuscle.solve.linear)."""

from __future__ import annotations

from pathlib import Path

import numba
import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from femuscle.case import load_case
from femuscle.errors import FemuscleError, ParameterError
from femuscle.solve.newton import SolverSettings

ROOT = Path(__file__).resolve().parents[1]


def _evaluate_with(solver, u, t, act, n_threads: int):
    old = numba.get_num_threads()
    numba.set_num_threads(n_threads)
    try:
        R, data, k_terms, energy, jmin = solver._evaluate(u, t, act, True)
        return R.copy(), data.copy(), None if k_terms is None else k_terms.copy(), energy, jmin
    finally:
        numba.set_num_threads(old)


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="numba has one thread here: nothing to compare")
def test_knee_residual_tangent_and_energy_are_bitwise_the_same_with_one_or_two_threads():
    from femuscle.knee.assemble import assemble_knee
    from femuscle.solve.newton import NewtonSolver

    case = load_case(ROOT / "cases" / "rf_vi_knee_coarse.toml")
    kp = assemble_knee(case)
    solver = NewtonSolver(kp.problem, SolverSettings(progress=False, **case.solver))
    t = 0.0
    act = kp.problem.activation_at(t)
    u = kp.problem.prescribed(t)
    # the free nodes moved rigidly (attachments held): the VI 2.5 mm towards the femur (across its
    # long axis y), the RF with it and 20 mm further towards the VI (14-15 mm apart at rest), so
    # that a muscle-bone pair and the two-pass smoothed RF-VI pair are active
    x0 = kp.mesh.nodes
    rf, vi = kp.muscles["rectus_femoris"].nodes, kp.muscles["vastus_intermedius"].nodes

    def unit(v):
        return v / np.linalg.norm(v)

    to_femur = kp.bones["femur"].vertices.mean(axis=0) - x0[vi].mean(axis=0)
    to_femur[1] = 0.0
    push = np.zeros_like(x0)
    push[vi] = 2.5e-3 * unit(to_femur)
    push[rf] = 2.5e-3 * unit(to_femur) + 20e-3 * unit(x0[vi].mean(axis=0) - x0[rf].mean(axis=0))
    free = solver.free
    u[free] += push.reshape(-1)[free]
    x = x0 + u.reshape(-1, 3)
    energies = {}
    for term in kp.problem.terms:
        term.begin_step(x, t)
        energies[term.name] = term.evaluate(x, t)[0]
    # not vacuous: both kinds of contact kernel have work to do
    assert energies["vastus_intermedius/femur"] > 0.0 and energies["rectus_femoris/vastus_intermedius"] > 0.0
    one = _evaluate_with(solver, u, t, act, 1)
    two = _evaluate_with(solver, u, t, act, 2)
    assert one[4] > 0.0  # no element inverted by the push
    np.testing.assert_array_equal(one[0], two[0])
    np.testing.assert_array_equal(one[1], two[1])
    assert (one[2] != two[2]).nnz == 0
    assert one[3] == two[3] and one[4] == two[4]


def test_pardiso_solvers_keep_their_own_thread_count():
    """Two solvers in one process with 1 and 2 threads (each sets its count around its own
    calls): no crash, and every solution bitwise the first (the reproducibility mode; in the
    default mode, iparm(34) = 0, the 1-thread solver's next factorisation after the 2-thread one
    differed by 2e-16 in 14 % of the entries in the full test suite)."""
    pytest.importorskip("pypardiso")
    import scipy.sparse as sp

    from femuscle.solve.linear import PardisoSolver

    rng = np.random.default_rng(1)
    # a 3D Laplacian-like SPD matrix with enough fill-in for PARDISO to split the work
    m = 15
    lap1 = sp.diags([-np.ones(m - 1), 2.0 * np.ones(m), -np.ones(m - 1)], [-1, 0, 1])
    eye = sp.identity(m)
    A = (sp.kron(sp.kron(lap1, eye), eye) + sp.kron(sp.kron(eye, lap1), eye) + sp.kron(sp.kron(eye, eye), lap1))
    A = sp.triu(A + 0.01 * sp.identity(m ** 3), format="csr")
    b = rng.standard_normal(A.shape[0])
    s1, s2 = PardisoSolver(threads=1), PardisoSolver(threads=2)
    s1.factorize(A)
    x1 = s1.solve(b)
    s2.factorize(A)
    x2 = s2.solve(b)
    s1.factorize(A)
    x1_again = s1.solve(b)
    for x in (x1_again, x2):
        np.testing.assert_array_equal(x, x1)
    np.testing.assert_allclose(A @ x1 + sp.triu(A, k=1).T @ x1, b, rtol=0, atol=1e-10 * np.abs(b).max())


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="one core: nothing to compare")
def test_pardiso_factors_a_knee_tangent_bitwise_alike_on_any_threads():
    """MKL's conditional numerical reproducibility mode for PARDISO (iparm(34) > 0, a fixed
    value; femuscle's default since the twenty-first session): the coarse rf_vi tangent at its
    reference state factorised and solved with 1, 2 and 3 threads, twice each, inside the
    solver's BLAS limit, gives bitwise the same solutions and inertia. (In the default mode,
    iparm(34) = 0, the solutions differ in their last bits between 1 and 2 threads on this matrix
    here, and with 2 threads from one factorisation to the next: not asserted, as that is the
    machine's.)"""
    pytest.importorskip("pypardiso")
    from femuscle.knee.assemble import assemble_knee
    from femuscle.solve.linear import PardisoSolver
    from femuscle.solve.newton import NewtonSolver

    case = load_case(ROOT / "cases" / "rf_vi_knee_coarse.toml")
    kp = assemble_knee(case)
    solver = NewtonSolver(kp.problem, SolverSettings(progress=False, **case.solver))
    act = kp.problem.activation_at(1.0)
    _, data, k_terms, _, _ = solver._evaluate(kp.problem.prescribed(0.0), 1.0, act, True)
    A = solver._matrix(data, k_terms)
    b = np.random.default_rng(2).standard_normal(A.shape[0])

    def solve_with(threads):
        s = PardisoSolver(threads=threads)
        with threadpool_limits(limits=1, user_api="blas"):
            s.factorize(A)
            return s.solve(b), s.inertia

    runs = [solve_with(n) for n in (1, 2, 3, 1, 2, 3)]
    for x, inertia in runs[1:]:
        np.testing.assert_array_equal(x, runs[0][0])
        assert inertia == runs[0][1]


def test_pardiso_runs_on_its_own_thread_count_under_the_solvers_blas_limit():
    """The solver holds BLAS to one thread while it runs (threadpoolctl: mkl_set_num_threads(1)
    for MKL). PARDISO must still get its own count inside every call -- before the twenty-first
    session it did not (its domain count was overridden: every knee run factorised on one
    thread) -- and MKL's count must be the limit's again after the call."""
    pytest.importorskip("pypardiso")
    import ctypes

    import scipy.sparse as sp

    from femuscle.solve.linear import PardisoSolver

    A = sp.triu(sp.diags([-np.ones(199), 4.0 * np.ones(200), -np.ones(199)], [-1, 0, 1]), format="csr")
    s = PardisoSolver(threads=3)
    max_threads = s._ps.libmkl.MKL_Get_Max_Threads
    max_threads.restype = ctypes.c_int
    seen = []
    inner = s._pardiso

    def spy(phase, A_, b_):
        seen.append((phase, max_threads()))
        return inner(phase, A_, b_)

    s._pardiso = spy
    with threadpool_limits(limits=1, user_api="blas"):
        assert max_threads() == 1
        s.factorize(A)
        x = s.solve(np.ones(200))
        after = max_threads()
    assert [p for p, _ in seen] == [11, 22, 33]
    assert all(n == 3 for _, n in seen)
    assert after == 1
    np.testing.assert_allclose(A @ x + sp.triu(A, k=1).T @ x, 1.0, rtol=1e-12)


def test_the_linear_solver_takes_numbas_thread_count_unless_the_case_sets_one():
    pytest.importorskip("pypardiso")
    from femuscle.materials import NeoHookean
    from femuscle.mesh.box import box_mesh
    from femuscle.model import Model
    from femuscle.solve.newton import NewtonSolver
    from femuscle.solve.problem import Dirichlet, Problem

    mesh = box_mesh(1, 1, 2, (0.01, 0.01, 0.02))
    model = Model(mesh, {"m": NeoHookean(mu=1000.0, bulk_modulus=1e5)}, "m")
    pb = Problem(model, dirichlet=[Dirichlet("zmin", "xyz", 0.0)], activation=0.0)
    old = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        assert NewtonSolver(pb, SolverSettings(progress=False, linear_solver="pardiso")).linear.threads == 1
        if numba.config.NUMBA_NUM_THREADS >= 2:
            numba.set_num_threads(2)
            assert NewtonSolver(pb, SolverSettings(progress=False, linear_solver="pardiso")).linear.threads == 2
        settings = SolverSettings(progress=False, linear_solver="pardiso", linear_threads=3)
        assert NewtonSolver(pb, settings).linear.threads == 3
    finally:
        numba.set_num_threads(old)


def test_bad_thread_counts_are_rejected():
    pytest.importorskip("pypardiso")
    from femuscle.solve.linear import PardisoSolver

    with pytest.raises(FemuscleError, match="PARDISO threads"):
        PardisoSolver(threads=-1)
    with pytest.raises(ParameterError, match="linear_threads"):
        SolverSettings(linear_threads=-1)


def test_blas_runs_single_threaded_during_a_solve_and_as_before_after_it():
    """numpy's BLAS (OpenBLAS: threaded ddot above 10 000 entries) is held to one thread while
    the solver runs -- its dot products and norms then sum in one order whatever the cores --
    and given back afterwards."""
    from threadpoolctl import threadpool_info

    from femuscle.materials import NeoHookean
    from femuscle.mesh.box import box_mesh
    from femuscle.model import Model
    from femuscle.solve.newton import NewtonSolver
    from femuscle.solve.problem import Dirichlet, Problem, Step

    def blas_threads():
        return sorted({d["num_threads"] for d in threadpool_info() if d["user_api"] == "blas"})

    before = blas_threads()
    mesh = box_mesh(2, 2, 3, (0.01, 0.01, 0.03))
    model = Model(mesh, {"m": NeoHookean(mu=1000.0, bulk_modulus=1e5)}, "m")
    pb = Problem(model, dirichlet=[Dirichlet("zmin", "xyz", 0.0), Dirichlet("zmax", "z", lambda t: 0.003 * t)],
                 activation=0.0)
    seen = []

    class Spy:
        def on_step(self, res, solver):
            seen.append(blas_threads())

    NewtonSolver(pb, SolverSettings(progress=False), callbacks=[Spy()]).solve([Step(1.0, dt=0.5)])
    assert len(seen) >= 2 and all(t == [1] for t in seen)
    assert blas_threads() == before


def test_case_file_linear_threads_is_checked_on_load(tmp_path):
    from femuscle.errors import CaseError

    text = (ROOT / "cases" / "rf_vi_knee_coarse.toml").read_text()
    assert "[solver]\n" in text
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("[solver]\n", "[solver]\nlinear_threads = 0\n"))
    with pytest.raises(CaseError, match=r"solver\.linear_threads.*>= 1"):
        load_case(bad)
    good = tmp_path / "good.toml"
    good.write_text(text.replace("[solver]\n", "[solver]\nlinear_threads = 2\n"))
    assert load_case(good).solver["linear_threads"] == 2
