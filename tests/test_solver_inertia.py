"""Inertia-corrected Newton (SolverSettings.inertia_correction, with the energy line search
ls_energy): from a state near a hilltop plain Newton converges to the unstable equilibrium (a
saddle of the energy: the tangent there has negative eigenvalues), the corrected solve walks
down into the well; on a problem whose tangent stays positive definite the correction changes
nothing; and its caveat with the seed's law on Q1P0 hex8: the homogeneous uniaxial state (the
closed form) is a discrete saddle at full activation, and the corrected solve finds a spurious
lower-energy state with intra-element volume modes."""

from __future__ import annotations

import numpy as np
import pytest

from femuscle.materials import NeoHookean
from femuscle.mesh.box import box_mesh
from femuscle.model import Model
from femuscle.solve.newton import NewtonSolver, SolverSettings
from femuscle.solve.problem import Dirichlet, Problem, Step
from fem_helpers import WellTerm

pytest.importorskip("pypardiso")  # the inertia (eigenvalue signs) comes from PARDISO's factorisation

MU = 1000.0  # Pa
H = 0.01  # m


def hilltop(mesh, nodes):
    """The double well with the reference just right of the hilltop q = 0 (an unstable
    equilibrium), no load: its curvature at the top, -A/S^2 = -50 N/m per node, beats the block's
    shear stiffness (~ MU H = 10 N/m)."""
    return WellTerm(mesh, nodes, q0=0.05, A=5e-5, S=1e-3)


def _hill_problem():
    mesh = box_mesh(1, 1, 1, (H, H, H))
    model = Model(mesh, {"soft": NeoHookean(mu=MU, bulk_modulus=50 * MU)}, "soft")
    well = hilltop(mesh, mesh.node_sets["zmax"])
    return Problem(model, dirichlet=[Dirichlet("zmin", "xyz", 0.0)], activation=0.0, terms=[well]), well


def test_plain_newton_lands_on_the_hilltop_and_the_corrected_solve_in_the_well():
    steps = [Step(1.0, dt=1.0)]
    pb, well = _hill_problem()
    plain_settings = SolverSettings(progress=False, linear_solver="pardiso", inertia_correction=False, ls_energy=False)
    plain = NewtonSolver(pb, plain_settings).solve(steps)[-1]
    x = pb.model.mesh.nodes + plain.u
    assert np.all(np.abs(well.q(x)) < 0.05)  # the unstable equilibrium near q = 0 ...
    assert plain.inertia is not None and plain.inertia[1] > 0  # ... a saddle: negative eigenvalues

    pb, well = _hill_problem()
    solver = NewtonSolver(pb, SolverSettings(progress=False, linear_solver="pardiso",
                                             inertia_correction=True, ls_energy=True))
    res = solver.solve(steps)[-1]
    x = pb.model.mesh.nodes + res.u
    assert np.all(well.q(x) > 0.9)  # walked down into the right well
    assert res.inertia is not None and res.inertia[1] == 0  # a stable equilibrium
    R, *_ = solver._evaluate(res.u.reshape(-1), 1.0, np.zeros(pb.model.mesh.n_elements), False)
    assert np.linalg.norm(R[solver.free]) < 1e-6 * well.A / well.S  # converged, not just stopped


def _stretch_problem():
    mesh = box_mesh(2, 2, 4, (0.01, 0.01, 0.03))
    model = Model(mesh, {"m": NeoHookean(mu=MU, bulk_modulus=100 * MU)}, "m")
    return Problem(model, dirichlet=[Dirichlet("zmin", "xyz", 0.0),
                                     Dirichlet("zmax", "xyz", lambda t: (0.002 * t, 0.0, 0.006 * t))],
                   activation=0.0)


def test_correction_is_inactive_where_the_tangent_is_positive_definite():
    steps = [Step(1.0, dt=0.25, dt_max=0.25)]
    ref_solver = NewtonSolver(_stretch_problem(), SolverSettings(progress=False, linear_solver="pardiso",
                                                                 inertia_correction=False))
    ref = ref_solver.solve(steps)
    assert all(r.inertia[1] == 0 for r in ref if r.time > 0)  # load 0: the reference, nothing solved
    got = NewtonSolver(_stretch_problem(), SolverSettings(progress=False, linear_solver="pardiso",
                                                          inertia_correction=True)).solve(steps)
    assert [r.iterations for r in got] == [r.iterations for r in ref]
    np.testing.assert_allclose(got[-1].u, ref[-1].u, rtol=0.0, atol=1e-12 * np.abs(ref[-1].u).max())  # round-off


@pytest.mark.parametrize("total,G,negative", [(0.0, 500.0, True), (0.0, 5.0e4, True),
                                              (1.0, 500.0, False), (1.0, 5.0e4, False)])
def test_activated_reference_of_the_seed_law_is_a_saddle(total, G, negative):
    """Why the correction matters for Blemker's law (PHYSICS.md §3, "Known difficulty"): with the
    fibre term at the isochoric stretch (seed 002) the active stress enters as dev(T a (x) a),
    a lateral compression T/3 (20 kPa at a = 0.2) that no pressure balances yet in the meshed
    reference, and the tangent of a block held at both ends has negative eigenvalues there (10
    at G = 500 Pa, still 1 at G = 50 kPa); with the fibre term at the total stretch
    (total_fibre_stretch = 1) the active stress is a plain tension and the tangent is positive."""
    from femuscle.materials import BlemkerMuscle

    mesh = box_mesh(2, 2, 4, (0.01, 0.01, 0.03))
    model = Model(mesh, {"m": BlemkerMuscle(G1=G, G2=G, total_fibre_stretch=total)}, "m", fibres=(0.0, 0.0, 1.0))
    pb = Problem(model, dirichlet=[Dirichlet("zmin", "xyz", 0.0), Dirichlet("zmax", "xyz", 0.0)], activation=0.2)
    solver = NewtonSolver(pb, SolverSettings(progress=False, linear_solver="pardiso"))
    u = np.zeros(model.n_dofs)
    R, data, Kt, _, _ = solver._evaluate(u, 0.0, np.full(mesh.n_elements, 0.2), True)
    solver._solve(data, Kt, -R[solver.free])  # plain factorisation: its inertia
    assert (solver.linear.inertia[1] > 0) == negative, solver.linear.inertia


def test_caveat_with_the_seed_law_the_homogeneous_state_is_a_discrete_saddle():
    """Uniaxial stretch 1.3 of a fully activated Blemker block (the closed-form problem of
    tests/test_fem_uniaxial.py): plain Newton converges to the homogeneous state, which matches
    the closed form, but its tangent has negative eigenvalues (the fibre stress, 3.7e5 Pa, beats
    G = 500 Pa in the element's intra-element volume modes); the inertia-corrected solve leaves
    that saddle for a state of lower discrete energy in which the Gauss-point J alternates
    0.78 / 1.24 within every element at unchanged element volume - a spurious mode of the
    mean-dilatation element, not a property of the continuum (there J is pinned pointwise)."""
    from femuscle.materials import BlemkerMuscle

    L = 0.01
    lam = 1.3

    def run(correct):
        mesh = box_mesh(2, 2, 2, (L, L, L))
        model = Model(mesh, {"m": BlemkerMuscle()}, fibres=(0.0, 0.0, 1.0))
        pb = Problem(model, dirichlet=[
            Dirichlet("xmin", "x", 0.0), Dirichlet("ymin", "y", 0.0), Dirichlet("zmin", "z", 0.0),
            Dirichlet("zmax", "z", lambda t: (lam - 1) * L * max(t - 1.0, 0.0))],
            activation=lambda t: min(t, 1.0))
        st = SolverSettings(progress=False, linear_solver="pardiso", inertia_correction=correct, ls_energy=correct)
        return NewtonSolver(pb, st).solve([Step(1.0, dt=0.5), Step(2.0, dt=0.1)])[-1]

    plain, corrected = run(False), run(True)
    assert np.ptp(plain.gauss["J"]) < 1e-9 and plain.inertia[1] > 0  # homogeneous, a saddle
    assert np.ptp(corrected.gauss["J"]) > 0.3 and corrected.inertia[1] == 0  # modes, a minimum
    np.testing.assert_allclose(corrected.gauss["theta"], plain.gauss["theta"], rtol=1e-3)  # same element volumes
    assert corrected.energy < plain.energy


def test_summary_counts_the_saddle_states(tmp_path):
    """summary.json: every step row carries the tangent's negative-eigenvalue count and
    ``saddle_states`` counts the converged states that are saddles (plain Newton on the hilltop:
    the load-0 equilibrium and the step's state; inertia-corrected: none)."""
    import json

    from femuscle.io.results import ResultsWriter

    for correct in (False, True):
        pb, _ = _hill_problem()
        out = tmp_path / f"corrected_{correct}"
        st = SolverSettings(progress=False, linear_solver="pardiso", inertia_correction=correct, ls_energy=correct)
        NewtonSolver(pb, st, callbacks=[ResultsWriter(out, pb.model)]).solve([Step(1.0, dt=1.0)])
        s = json.loads((out / "summary.json").read_text())
        solved = [r for r in s["steps"] if "negative_eigenvalues" in r]
        assert solved and (solved[-1]["negative_eigenvalues"] > 0) == (not correct)
        assert s["saddle_states"] == (len(solved) if not correct else 0)


def _block_tangent(n: int, b: float):
    """Upper triangle of I (n x n) with the coupling b between dofs 0 and 1: eigenvalues 1 +- b,
    so for b > 1 one is negative, and K + delta |diag K| = (1 + delta) I + b (e01 + e10) is
    positive definite exactly when delta > b - 1."""
    import scipy.sparse as sp

    A = sp.identity(n, format="lil")
    A[0, 1] = b
    return sp.csr_matrix(A)


@pytest.mark.parametrize("b,cold", [(1.5, 1.0), (1.0005, 1e-3)])
def test_inertia_shift_is_the_smallest_decade_that_removes_the_negative_eigenvalue(b, cold):
    solver = NewtonSolver(_stretch_problem(), SolverSettings(progress=False, linear_solver="pardiso",
                                                             inertia_correction=True))
    n = solver.free.size
    solver._matrix = lambda data, Kterm: _block_tangent(n, b)
    before = solver.timings["n_factorize"]
    solver._solve(None, None, np.ones(n), correct_inertia=True)
    assert solver.last_correction == pytest.approx(cold)
    assert solver.tangent_inertia[1] == 1 and solver.linear.inertia[1] == 0
    # one plain factorisation, then the shifts 1e-6, 1e-5, ... up to the one that works
    assert solver.timings["n_factorize"] - before == 1 + round(np.log10(cold / 1e-6)) + 1


@pytest.mark.parametrize("skip", [False, True])
def test_inertia_shift_search_starts_a_decade_below_the_last_shift_that_worked(skip):
    solver = NewtonSolver(_stretch_problem(), SolverSettings(progress=False, linear_solver="pardiso",
                                                             inertia_correction=True,
                                                             inertia_skip_unshifted=skip))
    n = solver.free.size
    counts, shifts = [], []
    for b in (1.5, 1.5, 1.05, 1.0005, 3.0):  # needed shifts > 0.5, 0.5, 0.05, 5e-4, 2
        solver._matrix = lambda data, Kterm, b=b: _block_tangent(n, b)
        before = solver.timings["n_factorize"]
        du = solver._solve(None, None, np.ones(n), correct_inertia=True)
        counts.append(solver.timings["n_factorize"] - before)
        shifts.append(solver.last_correction)
        assert solver.linear.inertia[1] == 0  # the factorised matrix is positive definite
        # and the step solves the shifted system (1 + delta) I + b (e01 + e10)
        r = (1 + shifts[-1]) * du + np.r_[b * du[1], b * du[0], np.zeros(n - 2)] - 1.0
        assert np.abs(r).max() < 1e-10
    # cold search 1e-6 .. 1 (8 factorisations with the plain one); then from 0.1: fails, 1 works (3);
    # from 0.1: works (2, the cold search's own 0.1); from 0.01: works, though 1e-3 would do
    # (the shift needed fell by more than a decade); from 1e-3: ... 10 (6)
    assert shifts == pytest.approx([1.0, 1.0, 0.1, 0.01, 10.0])
    # inertia_skip_unshifted: from the third corrected solve in a row the unshifted tangent is not
    # factorised (the same shifts, one factorisation fewer each)
    assert counts == ([8, 3, 1, 1, 5] if skip else [8, 3, 2, 2, 6])


def test_skipping_the_unshifted_factorisation_saves_factorisations_and_reports_the_inertia():
    """inertia_skip_unshifted: after a corrected iteration the next one factorises the shifted
    tangent only; the walk ends in the same well with fewer factorisations, and the converged
    state's inertia (a stable minimum: no negative eigenvalue) is still reported."""
    steps = [Step(1.0, dt=1.0)]
    runs = {}
    for skip in (False, True):
        pb, well = _hill_problem()
        solver = NewtonSolver(pb, SolverSettings(progress=False, linear_solver="pardiso", inertia_correction=True,
                                                 ls_energy=True, inertia_skip_unshifted=skip))
        logged: list[str] = []
        solver.log = logged.append
        res = solver.solve(steps)[-1]
        runs[skip] = (res, solver.timings, logged, well.q(pb.model.mesh.nodes + res.u))
    (r0, t0, log0, q0), (r1, t1, log1, q1) = runs[False], runs[True]
    assert np.all(q0 > 0.9) and np.all(q1 > 0.9)
    assert r1.inertia is not None and r1.inertia[1] == 0
    np.testing.assert_allclose(r1.u, r0.u, rtol=0.0, atol=1e-6 * np.abs(r0.u).max())
    assert not any("neg.eig ?" in m for m in log0) and any("neg.eig ?" in m for m in log1)
    assert t1["n_factorize"] / t1["n_iterations"] < t0["n_factorize"] / t0["n_iterations"]
