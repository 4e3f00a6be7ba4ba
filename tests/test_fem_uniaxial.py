"""Homogeneous uniaxial stretch along the fibre: FE vs the closed form of PHYSICS.md §2.

The closed form is solved here independently of the package: B1 = B2 = 0, the lateral faces are
traction-free, so K ln J = S/3 with S = sigma_max (a f_active + f_passive) lam~/lambda_ofl,
lam~ = J^(-1/3) lam. Cauchy sigma_11 = S/J, lateral stretch sqrt(J/lam).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from femuscle.materials import BlemkerMuscle, BlemkerTendon
from femuscle.mesh.box import box_mesh
from femuscle.model import Model
from femuscle.solve.newton import SolverSettings, solve
from femuscle.solve.problem import Dirichlet, Problem, Step

L = 0.01  # m


def _f_active(t):
    if 0.4 < t <= 0.6:
        return 9 * (t - 0.4) ** 2
    if 0.6 < t < 1.4:
        return 1 - 4 * (1 - t) ** 2
    if 1.4 <= t < 1.6:
        return 9 * (t - 1.6) ** 2
    return 0.0


def _fibre_stress_muscle(lt, mat, a):
    t = lt / mat.lambda_ofl
    if lt <= mat.lambda_ofl:
        fp = 0.0
    elif lt < mat.lambda_star:
        fp = mat.P1 * (math.exp(mat.P2 * (t - 1)) - 1)
    else:
        ts = mat.lambda_star / mat.lambda_ofl
        P3 = mat.P1 * mat.P2 * math.exp(mat.P2 * (ts - 1))
        P4 = mat.P1 * (math.exp(mat.P2 * (ts - 1)) - 1) - P3 * ts
        fp = P3 * t + P4
    return mat.sigma_max * (a * _f_active(t) + fp) * lt / mat.lambda_ofl


def _fibre_stress_tendon(lt, mat, a):
    if lt <= 1:
        return 0.0
    if lt < mat.lambda_star:
        return mat.L1 * (math.exp(mat.L2 * (lt - 1)) - 1)
    L3 = mat.L1 * mat.L2 * math.exp(mat.L2 * (mat.lambda_star - 1))
    L4 = mat.L1 * (math.exp(mat.L2 * (mat.lambda_star - 1)) - 1) - L3 * mat.lambda_star
    return L3 * lt + L4


def closed_form(lam, mat, a, stress_fn):
    K = mat.bulk_modulus

    def g(J):
        return K * math.log(J) - stress_fn(lam * J ** (-1 / 3), mat, a) / 3

    J = brentq(g, 0.5, 1.5, xtol=1e-15, rtol=1e-15)
    S = stress_fn(lam * J ** (-1 / 3), mat, a)
    return J, S / J, math.sqrt(J / lam)


def run_uniaxial(mat, a, lam, n=2, formulation="q1p0", nz=None, **model_kw):
    """The L-cube, n x n x nz cells (nz = n unless given), activated then stretched to lam;
    ``model_kw`` go to Model (e.g. macro_elements for q2p1)."""
    mesh = box_mesh(n, n, nz or n, (L, L, L))
    model = Model(mesh, {"m": mat}, fibres=(0.0, 0.0, 1.0), formulation=formulation, **model_kw)
    pb = Problem(
        model,
        dirichlet=[
            Dirichlet("xmin", "x", 0.0), Dirichlet("ymin", "y", 0.0), Dirichlet("zmin", "z", 0.0),
            Dirichlet("zmax", "z", lambda t: (lam - 1) * L * max(t - 1.0, 0.0)),
        ],
        activation=lambda t: a * min(t, 1.0),
    )
    # step 1: activation ramp with the geometry held; step 2: the stretch
    res = solve(pb, [Step(1.0, dt=0.5), Step(2.0, dt=0.1)], SolverSettings(progress=False))
    return model, res[-1]


@pytest.mark.parametrize("a", [0.0, 0.2, 1.0])
def test_uniaxial_muscle_matches_closed_form(a):
    mat = BlemkerMuscle()
    lam = 1.3
    model, r = run_uniaxial(mat, a, lam)
    J_ref, s11_ref, lat_ref = closed_form(lam, mat, a, _fibre_stress_muscle)
    J = r.gauss["J"]
    sig = r.gauss["cauchy_stress"]
    np.testing.assert_allclose(J, J_ref, rtol=1e-6)
    np.testing.assert_allclose(sig[..., 2, 2], s11_ref, rtol=1e-6)
    # lateral faces traction-free
    assert np.abs(sig[..., 0, 0]).max() <= 1e-6 * abs(s11_ref)
    assert np.abs(sig[..., 1, 1]).max() <= 1e-6 * abs(s11_ref)
    xmax = model.mesh.node_sets["xmax"]
    lat = 1.0 + r.u[xmax, 0] / L
    np.testing.assert_allclose(lat, lat_ref, rtol=1e-6)
    # the default bulk modulus keeps the volume within 1 %
    assert abs(J_ref - 1.0) <= 0.01
    # K that 0.1 % would need: ln J = S/(3K) -> K = S/(3 ln 1.001); printed for the record
    print(f"a={a}: J-1 = {J_ref - 1:.3e}; K for 0.1 %: {abs(s11_ref * J_ref) / (3 * math.log(1.001)):.3e} Pa")


def test_uniaxial_tendon_matches_closed_form():
    mat = BlemkerTendon()
    lam = 1.05
    _, r = run_uniaxial(mat, 0.0, lam)
    J_ref, s11_ref, _ = closed_form(lam, mat, 0.0, _fibre_stress_tendon)
    np.testing.assert_allclose(r.gauss["J"], J_ref, rtol=1e-6)
    np.testing.assert_allclose(r.gauss["cauchy_stress"][..., 2, 2], s11_ref, rtol=1e-6)
    assert abs(J_ref - 1) <= 0.01


def test_reaction_equals_stress_times_area():
    """The reaction on the pulled face equals the nominal stress times the reference area."""
    mat = BlemkerMuscle()
    lam = 1.3
    _, r = run_uniaxial(mat, 0.2, lam)
    J_ref, s11_ref, lat_ref = closed_form(lam, mat, 0.2, _fibre_stress_muscle)
    area_current = (L * lat_ref) ** 2
    assert r.reactions["zmax"][2] == pytest.approx(s11_ref * area_current, rel=1e-6)
    assert r.reactions["zmin"][2] == pytest.approx(-s11_ref * area_current, rel=1e-6)
