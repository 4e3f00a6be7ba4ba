"""Viscous stabilisation (femuscle.solve.stabilisation): exact tangent, weights, a limit point
that plain Newton cannot pass and the stabilised solve can, and relaxation to static equilibrium
when the load is held."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from femuscle.errors import ConvergenceError, ParameterError
from femuscle.materials import NeoHookean
from femuscle.mesh.box import box_mesh
from femuscle.mesh.quality import element_volumes
from femuscle.model import Model
from femuscle.solve.newton import NewtonSolver, SolverSettings
from femuscle.solve.problem import Dirichlet, Problem, Step
from femuscle.solve.stabilisation import ViscousStabilisation, nodal_damping_weights
from fem_helpers import WellTerm

MU = 1000.0  # Pa
H = 0.01  # m


def test_weights_add_up_to_mu_h_per_element():
    mesh = box_mesh(3, 2, 4, (0.03, 0.01, 0.02))
    mesh.nodes[:, 0] += 0.002 * np.sin(40 * mesh.nodes[:, 2])  # not a uniform grid
    mu = np.linspace(500.0, 5000.0, mesh.n_elements)
    w = nodal_damping_weights(mesh, mu)
    assert w.shape == (mesh.n_nodes,)
    np.testing.assert_allclose(w.sum(), np.sum(mu * np.cbrt(element_volumes(mesh))), rtol=1e-12)
    corner = int(np.argmin(np.linalg.norm(mesh.nodes - mesh.nodes.min(axis=0), axis=1)))
    assert w[corner] == pytest.approx(mu[0] * np.cbrt(element_volumes(mesh)[0]) / 8.0, rel=1e-12)


def test_residual_and_tangent_are_consistent():
    rng = np.random.default_rng(3)
    n = 7
    w = rng.uniform(0.0, 2.0, 3 * n)
    st = ViscousStabilisation(w, zeta=0.3)
    xn = rng.normal(size=(n, 3))
    st.begin(xn, dt=0.25, dt_ref=1.0)
    x = xn + 0.1 * rng.normal(size=(n, 3))
    e, r, k = st.evaluate(x)
    h = 1e-6
    for i in rng.choice(3 * n, 6, replace=False):
        dx = np.zeros(3 * n)
        dx[i] = h
        ep, rp, _ = st.evaluate(x + dx.reshape(n, 3))
        em, rm, _ = st.evaluate(x - dx.reshape(n, 3))
        assert r[i] == pytest.approx((ep - em) / (2 * h), rel=1e-6, abs=1e-12)
        np.testing.assert_allclose(sp.csr_matrix(k) @ dx, 0.5 * (rp - rm), rtol=1e-8, atol=1e-14)
    # the damping stiffness is zeta dt_ref / dt times the weights: four times larger at dt = 1/4
    np.testing.assert_allclose(sp.csr_matrix(k).diagonal(), 0.3 * 4.0 * w)


def test_bad_settings_are_refused():
    with pytest.raises(ParameterError, match="positive"):
        ViscousStabilisation(np.ones(3), zeta=0.0)
    with pytest.raises(ParameterError, match="stabilisation"):
        SolverSettings(stabilisation=-1.0)
    st = ViscousStabilisation(np.ones(3), zeta=1.0)
    with pytest.raises(ParameterError, match="outside an increment"):
        st.evaluate(np.zeros((1, 3)))


def double_well(mesh, nodes):
    """A load pushing the free nodes along x through a double-well potential (a force term):
    e(q) = A (q^4/4 - q^2/2) - t_load(t) B q per node, q = (x - X)/S - 1, so the reference (q = -1)
    is the bottom of the left well. Past the fold (B t = 2A/(3 sqrt 3) plus the block's elastic
    share) the left branch ends and the only equilibrium is in the right well: a limit point."""
    return WellTerm(mesh, nodes, q0=-1.0, A=5e-5, B=5e-5, S=1e-3)


def _problem():
    mesh = box_mesh(1, 1, 1, (H, H, H))
    model = Model(mesh, {"soft": NeoHookean(mu=MU, bulk_modulus=50 * MU)}, "soft")
    top = mesh.node_sets["zmax"]
    well = double_well(mesh, top)
    pb = Problem(model, dirichlet=[Dirichlet("zmin", "xyz", 0.0)], activation=0.0, terms=[well])
    return pb, top, well


def _q(res, top, well):
    return (res.u[top, 0]) / well.S - 1.0


def test_limit_point_stops_plain_newton_and_the_stabilised_solve_passes_and_relaxes():
    steps = [Step(1.0, dt=0.1, dt_min=1e-4), Step(3.0, dt=0.25, dt_max=0.25)]  # load, then held
    pb, top, well = _problem()
    with pytest.raises(ConvergenceError) as info:
        # plain Newton (no inertia correction: it would walk over the fold into the right well)
        NewtonSolver(pb, SolverSettings(progress=False, max_iter=30, inertia_correction=False,
                                        ls_energy=False)).solve(steps)
    last = info.value.last_converged
    assert last is not None and last.time < 0.7
    assert np.all(_q(last, top, well) < 0.0)  # still in the left well when the branch ended

    pb, top, well = _problem()
    solver = NewtonSolver(pb, SolverSettings(progress=False, max_iter=30, stabilisation=1.0,
                                             relax_at_step_end=False))
    res = solver.solve(steps)
    end = res[-1]
    assert end.time == pytest.approx(3.0)
    q = _q(end, top, well)
    assert np.all(q > 0.9)  # snapped into the right well
    # held load: the damping force has decayed and the end state is a static equilibrium
    load = well.B / well.S  # N per node at full load
    assert end.term_summary["stabilisation_force"] < 1e-6 * load
    solver._stab_on = False
    R, *_ = solver._evaluate(end.u.reshape(-1), end.time, np.zeros(pb.model.mesh.n_elements), False)
    assert np.linalg.norm(R[solver.free]) < 1e-6 * load
    # the snap dissipated energy (the work of the damping force is positive and was booked)
    assert end.term_summary["stabilisation_work"] > 0.0
    # and the damping force never acts on prescribed dofs (it would enter the reactions)
    assert np.all(solver._stab.weights[pb.fixed_dofs] == 0.0)


def _stretch_problem():
    from femuscle.materials import BlemkerMuscle

    mesh = box_mesh(2, 2, 4, (0.01, 0.01, 0.03))
    model = Model(mesh, {"m": BlemkerMuscle(G1=500.0, G2=500.0)}, "m", fibres=(0.0, 0.0, 1.0))
    # pull and shear the top face: the free nodes follow the boundary along a smooth path
    return Problem(model, dirichlet=[Dirichlet("zmin", "xyz", 0.0),
                                     Dirichlet("zmax", "xyz", lambda t: (0.002 * t, 0.0, 0.006 * t))],
                   activation=0.0)


@pytest.mark.parametrize("zeta", [1.0, 10.0])
def test_damping_about_the_predictor_does_not_drag_on_driven_motion(zeta):
    steps = [Step(1.0, dt=0.25, dt_max=0.25)]
    ref = NewtonSolver(_stretch_problem(), SolverSettings(progress=False)).solve(steps)[-1].u
    err = {}
    for about in ("last", "predictor"):
        st = SolverSettings(progress=False, stabilisation=zeta, stabilise_about=about, relax_at_step_end=False)
        end = NewtonSolver(_stretch_problem(), st).solve(steps)[-1]
        err[about] = np.abs(end.u - ref).max() / np.abs(ref).max()
    # damping about the last state lags behind the driven motion by a share that grows with zeta;
    # about the predicted state the lag is second order in the increment
    assert err["last"] > 1e-3
    assert err["predictor"] < 0.1 * err["last"]


def test_stabilise_about_is_checked():
    with pytest.raises(ParameterError, match="stabilise_about"):
        SolverSettings(stabilisation=0.1, stabilise_about="previous")


def test_step_ends_are_relaxed_to_static_equilibrium():
    steps = [Step(1.0, dt=0.1, dt_min=1e-4), Step(1.5, dt=0.25)]
    pb, top, well = _problem()
    solver = NewtonSolver(pb, SolverSettings(progress=False, max_iter=30, stabilisation=1.0))
    res = solver.solve(steps)
    load = well.B / well.S
    ends = [r for r in res if any(abs(r.time - st.end_time) < 1e-12 for st in steps)]
    inner = [r for r in res if r not in ends and r.time > 0]
    assert len(ends) == 2 and inner
    # inside a step the states carry the damping force (the snap); the step ends are static
    assert max(r.term_summary["stabilisation_force"] for r in inner) > 1e-3 * load
    solver._stab_on = False
    for r in ends:
        assert r.term_summary["stabilisation_force"] == 0.0
        R, *_ = solver._evaluate(r.u.reshape(-1), r.time, np.zeros(pb.model.mesh.n_elements), False)
        assert np.linalg.norm(R[solver.free]) < 1e-6 * load
    assert np.all(_q(ends[0], top, well) > 0.9)


def test_a_step_of_its_own_can_be_stabilised():
    # the solver setting is off; only the step with the snap carries a stabilisation of its own
    steps = [Step(1.0, dt=0.1, dt_min=1e-4, stabilisation=1.0), Step(1.5, dt=0.25)]
    pb, top, well = _problem()
    solver = NewtonSolver(pb, SolverSettings(progress=False, max_iter=30))
    res = solver.solve(steps)
    assert res[-1].time == pytest.approx(1.5)
    assert np.all(_q(res[-1], top, well) > 0.9)
    # the second step is undamped: no damping force is booked after the first step's end
    assert all("stabilisation_force" not in r.term_summary for r in res if r.time > 1.0 + 1e-12)
    with pytest.raises(ParameterError, match="stabilisation must be >= 0"):
        NewtonSolver(_problem()[0], SolverSettings(progress=False)).solve([Step(1.0, stabilisation=-1.0)])


class _WildPredictor(NewtonSolver):
    """The predictor's linear solve returns 10^4 times its answer (as a near-singular tangent would)."""

    def _increment(self, u_n, t_n, t1, hold_dt=None):
        self._wild = True
        return super()._increment(u_n, t_n, t1, hold_dt)

    def _solve(self, data, Kterm, rhs_f, correct_inertia=False, **kw):
        x = super()._solve(data, Kterm, rhs_f, correct_inertia, **kw)
        if getattr(self, "_wild", False):
            self._wild = False
            return 1e4 * x
        return x


def test_a_wild_predictor_is_discarded_and_newton_still_converges():
    steps = [Step(1.0, dt=0.5, dt_max=0.5)]
    ref = NewtonSolver(_stretch_problem(), SolverSettings(progress=False)).solve(steps)[-1].u
    msgs: list[str] = []
    res = _WildPredictor(_stretch_problem(), SolverSettings(progress=False), log=msgs.append).solve(steps)
    assert sum("predictor discarded" in m for m in msgs) >= 2  # every increment (and its cut-backs)
    np.testing.assert_allclose(res[-1].u, ref, atol=1e-9 * np.abs(ref).max())
    # and a plain predictor is kept (the bound does not fire on a smooth path)
    msgs.clear()
    NewtonSolver(_stretch_problem(), SolverSettings(progress=False), log=msgs.append).solve(steps)
    assert not any("predictor discarded" in m for m in msgs)


def test_held_increments_settle_a_state_the_direct_solve_cannot_relax():
    # the step ends just past the snap; with max_iter = 2 the undamped solve from the damped state
    # fails, so damped increments at the held load must settle it first
    steps = [Step(0.5, dt=0.1, dt_min=1e-5)]
    pb, top, well = _problem()
    direct = NewtonSolver(pb, SolverSettings(progress=False, max_iter=6, stabilisation=1.0)).solve(steps)[-1]
    pb, top, well = _problem()
    msgs: list[str] = []
    held = NewtonSolver(pb, SolverSettings(progress=False, max_iter=2, stabilisation=1.0), log=msgs.append).solve(steps)[-1]
    relaxed = [m for m in msgs if "relaxed to static equilibrium" in m]
    assert relaxed and " 0 damped holds" not in relaxed[-1]
    assert held.term_summary["stabilisation_force"] == 0.0
    np.testing.assert_allclose(held.u, direct.u, atol=1e-9 * np.abs(direct.u).max())
    assert np.all(_q(held, top, well) > 0.9)
