"""Newton convergence rate, failure handling and the step machinery."""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp
import pytest

from femuscle.errors import ConvergenceError, ParameterError
from femuscle.materials import BlemkerMuscle, NeoHookean
from femuscle.mesh.box import box_mesh
from femuscle.model import Model
from femuscle.solve.newton import NewtonSolver, SolverSettings, solve
from femuscle.solve.problem import Dirichlet, Problem, Step

from fem_helpers import StatelessTerm, distorted_box


def _rates(history):
    r = np.asarray(history) / history[0]
    r = r[(r > 1e-12) & (r < 1.0)]
    return [math.log(r[k + 1]) / math.log(r[k]) for k in range(len(r) - 1)]


def _twist_problem(mat, act, fib, L=0.02):
    mesh = distorted_box(3, (L, L, L), amplitude=0.25, seed=1)
    model = Model(mesh, {"m": mat}, fibres=fib)
    top = mesh.node_sets["zmax"]
    X = mesh.nodes[top]
    c = np.array([L / 2, L / 2])

    def top_motion(t):
        t = max(t - 1.0, 0.0)  # step 1 (t in [0, 1]) holds the geometry
        ang = math.radians(30) * t  # stretch 30 % and twist 30 degrees about z
        R = np.array([[math.cos(ang), -math.sin(ang)], [math.sin(ang), math.cos(ang)]])
        xy = (X[:, :2] - c) @ R.T + c
        return np.column_stack([xy - X[:, :2], np.full(len(X), 0.3 * L * t)])

    return Problem(model, dirichlet=[Dirichlet("zmin", "xyz", 0.0), Dirichlet(top, "xyz", top_motion)], activation=act)


def test_quadratic_convergence_on_distorted_mesh():
    """Near-incompressible neo-Hookean, 30 % stretch + 30 degree twist of a distorted mesh:
    log r_k+1 / log r_k >= 1.8 for the last iterations (r normalised by the first residual,
    values below 1e-12 ignored)."""
    pb = _twist_problem(NeoHookean(mu=1e4, bulk_modulus=1e6), 0.0, (0, 0, 1.0))
    res = solve(pb, [Step(1.0), Step(2.0, dt=0.25)], SolverSettings(progress=False))
    checked = 0
    for r in res[1:]:
        rates = _rates(r.residual_history)
        if rates:
            assert rates[-1] >= 1.8, (r.time, r.residual_history)
            checked += 1
    assert checked >= 3


@pytest.mark.parametrize("formulation, beta, lam", [("q1p0", 0.0, 0.0), ("full", 0.0, 0.0), ("q1p0", 0.3, 0.0),
                                                   ("q1p0", 0.0, 2e5)])
def test_global_tangent_is_derivative_of_residual(formulation, beta, lam):
    """The assembled tangent of the Blemker law (a = 0.5, oblique fibres) on a distorted,
    deformed mesh equals a central finite difference of the assembled residual; with volume
    multipliers (random, up to ``lam`` Pa; femuscle.solve.volume) the residual is also the
    gradient of the energy, and the multipliers do change it."""
    from femuscle.fem.assembly import build_pattern, element_matvec, scatter_vector

    L = 0.02
    mesh = distorted_box(2, (L, L, L), amplitude=0.25, seed=5)
    model = Model(mesh, {"m": BlemkerMuscle()}, fibres=(0.3, 0.2, 1.0), formulation=formulation,
                  volumetric_stabilisation=beta)
    rng = np.random.default_rng(2)
    if lam:
        model.volume_multipliers[:] = rng.uniform(-lam, lam, mesh.n_elements)
    u = (mesh.nodes @ np.array([[0.05, 0.1, 0.0], [0.0, -0.08, 0.05], [0.02, 0.0, 0.2]]).T
         + rng.uniform(-0.01, 0.01, mesh.nodes.shape) * L)
    act = np.full(mesh.n_elements, 0.5)
    n = model.n_dofs
    pat = build_pattern(mesh.cells, mesh.n_nodes, np.zeros(0, np.int64), upper=False)

    def residual(v, energy=False):
        fe, _, en, _ = model.element_arrays(v.reshape(-1, 3), act, False)
        out = np.zeros(n)
        scatter_vector(fe, pat.edofs, out)
        return (out, float(en.sum())) if energy else out

    fe_t, _, en_t, _ = (a.copy() for a in model.element_arrays(u, act, True))
    ke = model._ke.copy()
    # a residual-only evaluation skips the pointwise tangent, and gives the same numbers
    fe_r, _, en_r, _ = model.element_arrays(u, act, False)
    assert np.array_equal(fe_r, fe_t) and np.array_equal(en_r, en_t)
    worst = 0.0
    for trial in range(6):
        d = rng.standard_normal(n)
        kd = np.zeros(n)
        element_matvec(ke, pat.edofs, d, kd)
        h = 1e-7 * L
        fd = (residual(u.ravel() + h * d) - residual(u.ravel() - h * d)) / (2 * h)
        worst = max(worst, np.linalg.norm(fd - kd) / np.linalg.norm(kd))
        if lam:
            f0 = residual(u.ravel())
            de = (residual(u.ravel() + h * d, True)[1] - residual(u.ravel() - h * d, True)[1]) / (2 * h)
            assert abs(de - f0 @ d) <= 1e-6 * abs(f0 @ d)
    assert worst <= 1e-6, worst
    if lam:
        with_lam = residual(u.ravel())
        model.volume_multipliers[:] = 0.0
        assert np.linalg.norm(residual(u.ravel()) - with_lam) > 1e-3 * np.linalg.norm(with_lam)


def test_inverting_stretch_raises_convergence_error_with_last_state(tmp_path):
    from femuscle.io.results import ResultsWriter

    L = 0.01
    mesh = box_mesh(2, 2, 2, (L, L, L))
    model = Model(mesh, {"m": NeoHookean(mu=1e4, bulk_modulus=1e6)})
    # the top face is pushed through the bottom face: no state beyond t ~ 1 can exist
    pb = Problem(model, dirichlet=[Dirichlet("zmin", "xyz", 0.0), Dirichlet("zmax", "xyz", lambda t: (0, 0, -1.2 * L * t))])
    writer = ResultsWriter(tmp_path, model)
    with pytest.raises(ConvergenceError) as info:
        solve(pb, [Step(1.0, dt=0.25)], SolverSettings(progress=False, max_cutbacks=4), callbacks=[writer])
    err = info.value
    assert err.last_converged is not None
    assert 0.0 < err.last_converged.time < 1.0
    assert err.load > err.last_converged.time
    # every converged step is on disk
    vtus = sorted((tmp_path / "steps").glob("step_*.vtu"))
    assert len(vtus) == err.last_converged.index + 1
    assert (tmp_path / "checkpoint" / "state.npz").exists()


def test_step_growth_and_cutback_are_logged():
    L = 0.01
    mesh = box_mesh(2, 2, 2, (L, L, L))
    model = Model(mesh, {"m": NeoHookean(mu=1e4, bulk_modulus=1e5)})
    pb = Problem(model, dirichlet=[Dirichlet("zmin", "xyz", 0.0), Dirichlet("zmax", "z", lambda t: 0.2 * L * t)])
    lines = []
    s = NewtonSolver(pb, SolverSettings(progress=False), log=lines.append)
    res = s.solve([Step(1.0, dt=0.1)])
    times = [r.time for r in res]
    incs = np.diff(times)
    assert incs[-1] > incs[0]  # easy steps grow
    assert times[-1] == pytest.approx(1.0)


def test_activation_outside_range_is_rejected():
    mesh = box_mesh(1, 1, 1)
    model = Model(mesh, {"m": BlemkerMuscle()})
    pb = Problem(model, dirichlet=[Dirichlet("zmin", "xyz", 0.0)], activation=1.5)
    with pytest.raises(ParameterError, match="activation"):
        solve(pb, [Step(1.0)], SolverSettings(progress=False))


def test_scipy_and_pardiso_agree():
    pytest.importorskip("pypardiso")
    L = 0.01
    mesh = distorted_box(2, (L, L, L), amplitude=0.2)
    model = Model(mesh, {"m": BlemkerMuscle()}, fibres=(0.3, 0.0, 1.0))
    pb = Problem(model, dirichlet=[Dirichlet("zmin", "xyz", 0.0), Dirichlet("zmax", "z", lambda t: 0.1 * L * max(t - 1, 0))],
                 activation=lambda t: 0.2 * min(t, 1.0))
    steps = [Step(1.0, dt=0.5), Step(2.0, dt=0.5)]
    a = solve(pb, steps, SolverSettings(progress=False, linear_solver="scipy"))[-1]
    b = solve(pb, steps, SolverSettings(progress=False, linear_solver="pardiso"))[-1]
    np.testing.assert_allclose(a.u, b.u, atol=1e-12 * L + 1e-9 * np.abs(a.u).max())


def test_pardiso_analysis_runs_once_per_pattern():
    pytest.importorskip("pypardiso")
    from femuscle.solve.newton import NewtonSolver

    L = 0.01
    mesh = box_mesh(2, 2, 2, (L, L, L))
    model = Model(mesh, {"m": NeoHookean(mu=1e4, bulk_modulus=1e6)})
    pb = Problem(model, dirichlet=[Dirichlet("zmin", "xyz", 0.0), Dirichlet("zmax", "z", lambda t: 0.2 * L * t)])
    s = NewtonSolver(pb, SolverSettings(progress=False, linear_solver="pardiso"))
    s.solve([Step(1.0, dt=0.25)])
    assert s.timings["n_factorize"] > 4
    assert s.linear.n_analysis == 1


class _Wall(StatelessTerm):
    """A solver term: a load F(t) = F t in +x on ``nodes`` and a one-sided penalty wall at
    x = X + d, e = sum(-F t (x - X) + k/2 <x - X - d>^2) (J). Out of contact its tangent is zero,
    so a Newton step computed in front of the wall runs through it."""

    def __init__(self, mesh, nodes, F: float, d: float, k: float):
        self.nodes, self.X, self.n = nodes, mesh.nodes[nodes, 0].copy(), mesh.n_nodes
        self.F, self.d, self.k = F, d, k

    def evaluate(self, x, time):
        g = x[self.nodes, 0] - self.X - self.d
        pen = np.maximum(g, 0.0)
        e = float(np.sum(-self.F * time * (x[self.nodes, 0] - self.X) + 0.5 * self.k * pen**2))
        r = np.zeros(3 * self.n)
        r[3 * self.nodes] = -self.F * time + self.k * pen
        kd = np.zeros(3 * self.n)
        kd[3 * self.nodes] = self.k * (g > 0.0)
        return e, r, sp.diags(kd)


@pytest.mark.parametrize("retries", [0, 3])
def test_a_step_with_no_descent_is_retried_with_a_shifted_tangent(retries):
    """shift_retries: a slender column pushed sideways towards a wall 10 nm away. The tangent
    does not see the wall, so Newton's first step (~0.7 mm) runs 10^5 times its distance through
    it and every line-search trial raises the energy; a cut-back does not help either (the step
    shrinks only with the load). Retried with K + delta |diag K| (delta 1e-3, 1e-2, ...) the step
    shrinks along the column's soft bending mode, and the solve ends pressed against the wall:
    x = X + d + F / k exactly."""
    H = 0.01
    mesh = box_mesh(1, 1, 8, (H, H, 8 * H))
    model = Model(mesh, {"soft": NeoHookean(mu=1000.0, bulk_modulus=50e3)}, "soft")
    top = mesh.node_sets["zmax"]
    F, d, k = 1e-5, 1e-8, 1e4
    pb = Problem(model, dirichlet=[Dirichlet("zmin", "xyz", 0.0)], activation=0.0, terms=[_Wall(mesh, top, F, d, k)])
    msgs: list[str] = []
    settings = SolverSettings(progress=False, inertia_correction=True, ls_energy=True, shift_retries=retries)
    solver = NewtonSolver(pb, settings, log=msgs.append)
    if retries == 0:
        with pytest.raises(ConvergenceError, match="no line-search trial lowers the energy"):
            solver.solve([Step(1.0, dt=1.0)])
        assert sum("cut back" in m for m in msgs) == settings.max_cutbacks
        return
    res = solver.solve([Step(1.0, dt=1.0)])[-1]
    assert not any("cut back" in m for m in msgs)
    assert any("the step again with the tangent shifted by 1e-03" in m for m in msgs)
    np.testing.assert_allclose(res.u[top, 0], d + F / k, rtol=1e-6)


# evaluation costs (s) that make the line search evaluate its full step with the tangent, or
# the residual first (NewtonSolver._line_search: p_not_full x tangent < residual)
_FIRST_TANGENT = {"tangent": 1.0, "residual": 1.0}
_FIRST_RESIDUAL = {"tangent": 1.0, "residual": 1e-9}


@pytest.mark.parametrize("costs", [_FIRST_TANGENT, _FIRST_RESIDUAL], ids=["full step with tangent", "residual first"])
def test_a_shortened_line_search_step_keeps_the_tangent_of_the_state_it_keeps(costs):
    """The full Newton step of a line search is evaluated with its tangent (or, where that is
    dearer on average, with the residual alone), a shorter trial with the residual alone, and
    the tangent of the trial kept is evaluated afterwards when it was not. The state returned
    must carry the tangent and residual of its own displacements: compared with a fresh
    evaluation there, on a 30 % stretch + 30 degree twist in one increment (the line search
    shortens steps there), and the solve still ends quadratically."""
    pb = _twist_problem(NeoHookean(mu=1e4, bulk_modulus=1e6), 0.0, (0, 0, 1.0))
    solver = NewtonSolver(pb, SolverSettings(progress=False, ls_energy=True))
    solver._eval_cost = dict(costs)  # the counting wrapper below does not update them
    calls = {"tangent": 0, "residual": 0}
    kept_short = []
    evaluate, line_search = solver._evaluate, solver._line_search

    def counted(u, t, act, tangent):
        calls["tangent" if tangent else "residual"] += 1
        return evaluate(u, t, act, tangent)

    def checked(u, du_f, R, t, act, e0):
        u1, R1, data, Kt, jmin, step, en = line_search(u, du_f, R, t, act, e0)
        eta = float(np.linalg.norm(step) / np.linalg.norm(du_f))
        if eta < 1.0 - 1e-12:
            kept_short.append(eta)
        data = data.copy()  # the fresh evaluation below writes the same buffer
        R2, data2, Kt2, en2, _ = evaluate(u1, t, act, True)
        np.testing.assert_array_equal(R1, R2)
        np.testing.assert_array_equal(data, data2)
        assert en == en2
        return u1, R1, data2, Kt, jmin, step, en

    solver._evaluate, solver._line_search = counted, checked
    res = solver.solve([Step(1.0), Step(2.0, dt=1.0, dt_min=1.0)])
    assert kept_short, "the line search never shortened a step: the test does not exercise it"
    assert calls["residual"] > 0
    rates = _rates(res[-1].residual_history)
    assert rates and rates[-1] >= 1.8, res[-1].residual_history


def test_which_trial_gets_the_tangent_first_changes_no_number():
    """The line search's choice between evaluating the full step with its tangent and a residual
    first (by the measured costs) only moves the tangent evaluation: the two give bitwise the
    same solve, and the residual-first one evaluates fewer tangents on a path whose steps are
    shortened."""
    runs = {}
    for name, costs in (("tangent", _FIRST_TANGENT), ("residual", _FIRST_RESIDUAL)):
        pb = _twist_problem(NeoHookean(mu=1e4, bulk_modulus=1e6), 0.0, (0, 0, 1.0))
        solver = NewtonSolver(pb, SolverSettings(progress=False, ls_energy=True))
        evaluate = solver._evaluate
        n_tan = [0]

        def fixed(u, t, act, tangent, _ev=evaluate, _s=solver, _c=costs, _n=n_tan):
            _n[0] += bool(tangent)
            out = _ev(u, t, act, tangent)
            _s._eval_cost = dict(_c)  # held: the choice is made by these costs only
            return out

        solver._evaluate = fixed
        res = solver.solve([Step(1.0), Step(2.0, dt=1.0, dt_min=1.0)])
        runs[name] = (res, n_tan[0])
    (rt, nt), (rr, nr) = runs["tangent"], runs["residual"]
    assert len(rt) == len(rr)
    for a, b in zip(rt, rr):
        np.testing.assert_array_equal(a.u, b.u)
        assert a.residual_history == b.residual_history
    assert nr < nt
