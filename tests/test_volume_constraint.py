"""Augmented-Lagrangian control of the element volumes (femuscle.solve.volume).

References: the incompressible closed form of a tendon pulled along its fibres (J = 1, the
isochoric fibre stretch equals the stretch, Cauchy sigma_33 = S(lam), lateral faces free), and the
solver's own bookkeeping (a cut-back restarts from the accepted multipliers, a checkpoint
restores them). Residual and tangent with multipliers against finite differences:
tests/test_solver_convergence.py::test_global_tangent_is_derivative_of_residual.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from femuscle.errors import ParameterError
from femuscle.materials import BlemkerTendon
from femuscle.mesh.box import box_mesh
from femuscle.model import Model
from femuscle.solve.newton import SolverSettings, solve
from femuscle.solve.problem import Dirichlet, Problem, Step
from femuscle.solve.volume import VolumeConstraint

from test_fem_uniaxial import _fibre_stress_tendon  # seed 002 eq. 4, written out independently

L = 0.01  # m


def _pulled_tendon(lam: float, tolerance: float | None, depth: int = 1, max_updates: int = 60):
    """A 2 x 2 x 2 tendon cube (K = 2e7 Pa, the knee cases' choice) pulled along its fibres (z)
    to ``lam`` in 4 increments, lateral faces free; with ``tolerance`` the volume constraint."""
    mat = BlemkerTendon(bulk_modulus=2e7)
    mesh = box_mesh(2, 2, 2, (L, L, L))
    model = Model(mesh, {"t": mat}, fibres=(0.0, 0.0, 1.0))
    terms = [] if tolerance is None else [VolumeConstraint(model, tolerance, max_updates=max_updates,
                                                           depth=depth)]
    pb = Problem(model, dirichlet=[Dirichlet("xmin", "x", 0.0), Dirichlet("ymin", "y", 0.0),
                                   Dirichlet("zmin", "z", 0.0),
                                   Dirichlet("zmax", "z", lambda t: (lam - 1.0) * L * t)],
                 activation=0.0, terms=terms)
    res = solve(pb, [Step(1.0, dt=0.25, dt_max=0.25)], SolverSettings(progress=False, growth=1.0))
    return mat, model, terms, res


def test_pulled_tendon_is_held_at_the_incompressible_closed_form():
    lam = 1.05
    mat, model, (vc,), res = _pulled_tendon(lam, 1e-6)
    r = res[-1]
    theta = r.gauss["theta"]
    assert np.abs(theta - 1.0).max() <= 1e-6
    s_ref = _fibre_stress_tendon(lam, mat, 0.0)  # J = 1: lam~ = lam, sigma_33 = S
    sig = r.gauss["cauchy_stress"]
    # J within 1e-6 moves lam~ by 3e-7 relative; S's log-slope at 1.05 is ~30
    np.testing.assert_allclose(sig[..., 2, 2], s_ref, rtol=5e-5)
    assert np.abs(sig[..., 0, 0]).max() <= 1e-6 * s_ref
    assert np.abs(sig[..., 1, 1]).max() <= 1e-6 * s_ref
    # the multipliers carry the pressure S/3 that K alone would take as ln J = S / 3K
    np.testing.assert_allclose(model.volume_multipliers, s_ref / 3.0, rtol=1e-4)
    assert r.term_summary["max_volume_error"] <= 1e-6
    # without the constraint the same cube dilates by 8 %, as the closed form
    # K ln J = S(lam J^-1/3) / 3 says
    _, _, _, free = _pulled_tendon(lam, None)
    J_free = brentq(lambda J: 2e7 * math.log(J) - _fibre_stress_tendon(lam * J ** (-1 / 3), mat, 0.0) / 3, 1.0, 2.0,
                    xtol=1e-15, rtol=1e-15)
    np.testing.assert_allclose(free[-1].gauss["theta"], J_free, rtol=1e-6)
    assert J_free - 1.0 > 0.05


def test_anderson_mixing_needs_fewer_updates_than_plain_uzawa():
    """Plain Uzawa leaves c / (K + c) of the error per update (c ~ 3 K here); mixed with the
    last updates it converges in a few per increment."""
    _, _, (vc,), res = _pulled_tendon(1.05, 1e-6)
    _, _, (plain,), res_plain = _pulled_tendon(1.05, 1e-6, depth=0)
    assert res_plain[-1].term_summary["max_volume_error"] <= 1e-6
    assert vc.n_updates_total * 3 <= plain.n_updates_total, (vc.n_updates_total, plain.n_updates_total)


def test_a_cut_back_and_a_checkpoint_restart_from_the_accepted_multipliers():
    mat = BlemkerTendon(bulk_modulus=2e7)
    model = Model(box_mesh(1, 1, 1, (L, L, L)), {"t": mat}, fibres=(0.0, 0.0, 1.0))
    vc = VolumeConstraint(model, 1e-4)
    x = model.mesh.nodes.copy()
    x[:, 2] *= 1.1  # theta = 1.1
    vc.begin_step(x, 0.0)
    assert vc.augment(x, 0.0)  # an update within the increment ...
    assert model.volume_multipliers[0] == pytest.approx(2e7 * math.log(1.1))
    vc.begin_step(x, 0.0)  # ... is undone by the retried increment
    assert model.volume_multipliers[0] == 0.0
    assert vc.augment(x, 0.0)
    vc.commit(x, 0.0)
    saved = vc.get_state()
    other = VolumeConstraint(Model(box_mesh(1, 1, 1, (L, L, L)), {"t": mat}, fibres=(0.0, 0.0, 1.0)), 1e-4)
    other.set_state(saved)
    assert other.model.volume_multipliers[0] == model.volume_multipliers[0]
    other.begin_step(x, 0.0)
    assert other.model.volume_multipliers[0] == model.volume_multipliers[0]
    with pytest.raises(ParameterError, match="do not match"):
        VolumeConstraint(Model(box_mesh(2, 1, 1, (L, L, L)), {"t": mat}), 1e-4).set_state(saved)
    # within the tolerance nothing is updated
    assert not vc.augment(model.mesh.nodes.copy(), 0.0)


@pytest.mark.parametrize("kw, match", [
    ({"tolerance": 0.0}, "volume_tolerance must be in"),
    ({"tolerance": 0.7}, "volume_tolerance must be in"),
    ({"tolerance": 0.01, "max_updates": 0}, "volume_max_updates"),
    ({"tolerance": 0.01, "depth": -1}, "volume_anderson_depth"),
])
def test_bad_settings_are_refused(kw, match):
    model = Model(box_mesh(1, 1, 1, (L, L, L)), {"t": BlemkerTendon()})
    with pytest.raises(ParameterError, match=match):
        VolumeConstraint(model, **kw)


def test_needs_the_mean_dilatation_element():
    model = Model(box_mesh(1, 1, 1, (L, L, L)), {"t": BlemkerTendon()}, formulation="full")
    with pytest.raises(ParameterError, match="q1p0"):
        VolumeConstraint(model, 0.01)


def test_a_generic_case_file_turns_it_on(tmp_path):
    """``volume_tolerance`` in a box case: the pulled, activated muscle block of
    cases/examples ends with every element volume within 1e-5 (without: 1.3e-3)."""
    from pathlib import Path

    from femuscle.case import build_problem, load_case

    text = (Path(__file__).resolve().parents[1] / "cases" / "examples" / "muscle_block.toml").read_text()
    p = tmp_path / "block.toml"
    p.write_text("volume_tolerance = 1e-5\n" + text)
    model, problem, steps = build_problem(load_case(p))
    (vc,) = problem.terms
    assert isinstance(vc, VolumeConstraint) and vc.tolerance == 1e-5
    res = solve(problem, steps, SolverSettings(progress=False))
    assert np.abs(res[-1].gauss["theta"] - 1.0).max() <= 1e-5
    assert vc.n_updates_total >= 1
    model0, problem0, steps0 = build_problem(load_case(Path(__file__).resolve().parents[1] / "cases" / "examples"
                                                       / "muscle_block.toml"))
    assert problem0.terms == []
    free = solve(problem0, steps0, SolverSettings(progress=False))
    assert np.abs(free[-1].gauss["theta"] - 1.0).max() > 1e-3
