"""What holds the pointwise volume in the Q1P0 element: the matrix shear modulus, not K.

The issue-6 bound |J - 1| <= 1 % at every Gauss point is not met by the knee cases (docs/knee_notebook.md
"Volume"). The explanation given there: the mean-dilatation element constrains one volume per
element, so inside an element only the deviatoric energy -- the matrix G1 = G2, two to three
decades below the fibre stress at the seed's 500 Pa -- resists a Gauss point's dilatation; and
pointwise control (full integration) holds J only by locking. Both halves are checked here on the
seed-parameter block (tests/robustness_case.py, 2 x 2 x 8 cells, activation 0 -> 0.2 with both ends
held), so the explanation can fail: if the spread did not shrink with G, or full integration did
not stiffen the soft block, the documented cause would be wrong. A third test checks that where
the solution is smooth (a bent block, away from its rigidly turned faces) the Gauss-point J does
converge to 1, at first order in the element size.
"""

from __future__ import annotations

import numpy as np
import pytest

from femuscle.solve.newton import SolverSettings, solve

from robustness_case import STEPS, robustness_problem


def _activated(formulation: str, G: float):
    pb = robustness_problem(2, formulation, matrix_shear=G)
    res = solve(pb, STEPS[:1], SolverSettings(progress=False, max_iter=100))[-1]
    assert res.time == pytest.approx(1.0)  # the activation ramp completed
    g = res.gauss
    return float(np.abs(g["J"] - 1.0).max()), float(np.abs(g["theta"] - 1.0).max()), \
        float(np.linalg.norm(res.reactions["zmin"]))


@pytest.fixture(scope="module")
def sweep():
    shears = (500.0, 5.0e3, 5.0e4, 5.0e5)  # Pa: the seed's matrix and 10x, 100x, 1000x
    return shears, {G: {f: _activated(f, G) for f in ("q1p0", "full")} for G in shears}


def test_gauss_point_volume_spread_is_set_by_the_matrix_shear_modulus(sweep):
    shears, r = sweep
    dev = [r[G]["q1p0"][0] for G in shears]
    # the element dilatation is held by K in every case (mean-dilatation constraint)
    assert max(r[G]["q1p0"][1] for G in shears) < 0.01
    # ... while the Gauss-point J strays by tens of % at the seed's G and shrinks as G grows
    assert dev[0] > 0.3
    assert all(a > b for a, b in zip(dev, dev[1:])), dev
    assert dev[-1] < 0.02  # G = 500 kPa, ~8x the active fibre stress 0.2 * 300 kPa


def test_pointwise_volume_control_locks_the_soft_matrix_only(sweep):
    _, r = sweep
    # full integration holds J far better than Q1P0 at the seed's G ...
    assert r[500.0]["full"][0] < 0.1 * r[500.0]["q1p0"][0]
    # ... by locking: the held end's force more than doubles (the seed's law resists the fibres'
    # shortening by shear only, which full integration forbids) ...
    assert r[500.0]["full"][2] > 2.0 * r[500.0]["q1p0"][2]
    # ... whereas with a stiff matrix the two elements carry the same force to within 10 %
    assert r[5.0e5]["full"][2] == pytest.approx(r[5.0e5]["q1p0"][2], rel=0.1)


def _bent_block(n: int) -> float:
    """Pure bending of a 10 x 10 x 40 mm neo-Hookean block (mu = 1 kPa, K = 2e7 Pa), n x n x 4n
    Q1P0 cells, its end faces turned rigidly by -/+ 0.25 rad about x (radius ~80 mm, surface
    strain ~6 %): max |J - 1| over its middle half (away from the rigidly turned faces, whose
    edges are singular for a nearly incompressible body)."""
    from femuscle.materials import NeoHookean
    from femuscle.mesh.box import box_mesh
    from femuscle.model import Model
    from femuscle.solve.problem import Dirichlet, Problem, Step

    W, H, L, phi = 0.01, 0.01, 0.04, 0.25
    mesh = box_mesh(n, n, 4 * n, (W, H, L))

    def turned(face: str, sign: float) -> Dirichlet:
        P = mesh.nodes[mesh.node_sets[face]]
        r = P - np.array([W / 2, H / 2, P[0, 2]])

        def value(t: float) -> np.ndarray:
            a = sign * phi * t
            c, s = np.cos(a), np.sin(a)
            return np.column_stack([np.zeros(len(P)), r[:, 1] * (c - 1) - r[:, 2] * s, r[:, 1] * s + r[:, 2] * (c - 1)])
        return Dirichlet(face, "xyz", value)

    model = Model(mesh, {"m": NeoHookean(mu=1000.0, bulk_modulus=2.0e7)}, "m")
    res = solve(Problem(model, dirichlet=[turned("zmin", -1.0), turned("zmax", 1.0)]), [Step(1.0, dt=0.25)],
                SolverSettings(progress=False, max_iter=60))[-1]
    dev = np.abs(res.gauss["J"] - 1.0).max(axis=1)
    zc = mesh.nodes[mesh.cells].mean(axis=1)[:, 2]
    middle = (zc > 0.25 * L) & (zc < 0.75 * L)
    return float(dev[middle].max())


def test_pointwise_volume_error_in_smooth_bending_is_first_order_in_h():
    """Where the solution is smooth the Q1P0 Gauss-point J converges to 1 like h (a trilinear
    element bent incompressibly keeps a linear through-thickness J of amplitude ~ h / (2 R));
    measured 4.8, 1.6, 0.78 % at 1, 2, 4 cells through the thickness."""
    m1, m2, m4 = (_bent_block(n) for n in (1, 2, 4))
    assert m1 > m2 > m4
    assert 1.7 < m2 / m4 < 2.4  # first order
    assert m4 < 0.01
