"""The Q2P1 macro element (femuscle.fem.hex27, femuscle.fem.kernels_q2p1) against independent
references: finite differences of its energy and forces, the homogeneous patch, the uniaxial
closed form (PHYSICS.md section 2), and Cook's membrane (published Q2 limit 14.33 mm; Pelteret &
McBride 2016, see tests/test_fem_cook.py)."""

from __future__ import annotations

import numpy as np
import pytest

from femuscle.errors import MeshQualityError, ParameterError
from femuscle.fem import hex27
from femuscle.fem.assembly import element_dofs
from femuscle.materials import BlemkerMuscle, BlemkerTendon, NeoHookean
from femuscle.mesh.box import box_mesh
from femuscle.mesh.hexmesh import HexMesh
from femuscle.model import Model
from femuscle.solve.newton import SolverSettings, solve
from femuscle.solve.problem import Dirichlet, NodalForce, Problem, Step

from fem_helpers import distorted_box
from test_fem_uniaxial import L, _fibre_stress_muscle, closed_form, run_uniaxial

F_PATCH = np.array([[1.15, 0.08, -0.03], [0.02, 0.93, 0.05], [-0.04, 0.06, 1.07]])


def test_shape_functions_are_a_quadratic_partition_of_unity():
    rng = np.random.default_rng(1)
    xi = rng.uniform(-1, 1, (50, 3))
    n = hex27.shape_functions_many(xi)
    d = hex27.shape_derivatives_many(xi)
    np.testing.assert_allclose(n.sum(axis=1), 1.0, atol=1e-14)
    np.testing.assert_allclose(d.sum(axis=1), 0.0, atol=1e-13)
    # reproduce a full quadratic in xi exactly (nodes at -1, 0, 1)
    nodes = (hex27.NODE_GRID - 1).astype(float)
    f = lambda p: 1 + p[..., 0] * p[..., 1] - 2 * p[..., 2] ** 2 + p[..., 0] ** 2 * p[..., 1] * p[..., 2] ** 2
    np.testing.assert_allclose(n @ f(nodes), f(xi), atol=1e-13)
    # Kronecker property at the nodes
    np.testing.assert_allclose(hex27.shape_functions_many(nodes), np.eye(27), atol=1e-15)
    pts, w = hex27.gauss_points()
    assert w.sum() == pytest.approx(8.0)
    assert np.all(np.abs(pts) < 1)


def _model(mesh, nx, ny, nz, fibres, mats, **kw):
    return Model(mesh, mats, fibres=fibres, formulation="q2p1", macro_elements=hex27.box_groups(nx, ny, nz), **kw)


def test_forces_and_tangent_are_the_derivatives_of_the_energy():
    """Central differences: d(energy) = f . du and d(f) = K du, on a distorted mesh with random
    fibres, activation, and two laws inside one macro element."""
    mesh = distorted_box(4, (0.02, 0.02, 0.03), amplitude=0.2, seed=1)
    rng = np.random.default_rng(0)
    fib = rng.normal(size=(mesh.n_elements, 3))
    mat_of = np.arange(mesh.n_elements) % 2
    model = Model(mesh, {"muscle": BlemkerMuscle(), "tendon": BlemkerTendon(bulk_modulus=1e8)},
                  element_material=mat_of, fibres=fib, formulation="q2p1", macro_elements=hex27.box_groups(4, 4, 4))
    u = rng.normal(size=(mesh.n_nodes, 3)) * 1e-4
    act = np.full(mesh.n_elements, 0.3)
    ed = element_dofs(model.element_cells)
    n_dof = 3 * mesh.n_nodes

    def total(uu, tangent=False):
        f, k, e, mj = model.element_arrays(uu, act, tangent)
        F = np.zeros(n_dof)
        np.add.at(F, ed.ravel(), f.ravel())
        K = None
        if tangent:
            K = np.zeros((n_dof, n_dof))
            for el in range(k.shape[0]):
                K[np.ix_(ed[el], ed[el])] += k[el]
        return e.sum(), F, K, mj.min()

    E0, F0, K0, jmin = total(u, True)
    assert jmin > 0.5
    d = rng.normal(size=u.shape) * 1e-4
    h = 1e-4
    Ep, Fp, _, _ = total(u + h * d)
    Em, Fm, _, _ = total(u - h * d)
    assert (Ep - Em) / (2 * h) == pytest.approx(F0 @ d.ravel(), rel=1e-7)
    fd = (Fp - Fm) / (2 * h)
    an = K0 @ d.ravel()
    assert np.abs(fd - an).max() <= 1e-7 * np.abs(an).max()
    assert np.abs(K0 - K0.T).max() <= 1e-12 * np.abs(K0).max()


def _skewed_box(n: int) -> HexMesh:
    """box_mesh(n, n, n) of 2 cm under a non-orthogonal affine map: every macro element is a
    parallelepiped. (On curved macro elements the composite Gauss rule does not integrate
    int grad N dV exactly, so the patch test holds there only to discretisation accuracy: 0.2 %
    of the displacement with the 25 % random node distortion of fem_helpers.distorted_box.)"""
    mesh = box_mesh(n, n, n, (0.02, 0.02, 0.02))
    A = np.array([[1.0, 0.3, -0.1], [0.05, 0.9, 0.2], [0.1, -0.15, 1.1]])
    mesh.nodes = mesh.nodes @ A.T + np.array([0.01, -0.02, 0.03])
    boundary = np.zeros(mesh.n_nodes, dtype=bool)
    for k in ("xmin", "xmax", "ymin", "ymax", "zmin", "zmax"):
        boundary[mesh.node_sets[k]] = True
    mesh.node_sets["boundary"] = np.flatnonzero(boundary)
    mesh.node_sets["interior"] = np.flatnonzero(~boundary)
    return mesh


@pytest.mark.parametrize("law", ["neo_hookean", "muscle"])
def test_patch_homogeneous_deformation_is_exact(law):
    """Boundary nodes follow u = (F - I) X on a skewed mesh; the interior nodes must land on
    F X, with uniform stress and J = det F at every Gauss point."""
    mesh = _skewed_box(4)
    X = mesh.nodes
    # the muscle with a stiffer matrix than the seed's 500 Pa: at G = 500 Pa the activated state
    # is unstable in this element (test_activated_soft_muscle_has_negative_modes below)
    mat, act = (BlemkerMuscle(G1=5e4, G2=5e4), 0.5) if law == "muscle" else (NeoHookean(mu=1e4, bulk_modulus=1e6), 0.0)
    model = _model(mesh, 4, 4, 4, np.array([0.3, 0.2, 0.9]), {"m": mat})
    bnd = mesh.node_sets["boundary"]
    target = X @ (F_PATCH - np.eye(3)).T
    pb = Problem(model, dirichlet=[Dirichlet(bnd, "xyz", lambda t: t * target[bnd])], activation=act)
    r = solve(pb, [Step(1.0, dt=0.25)], SolverSettings(progress=False))[-1]
    inner = mesh.node_sets["interior"]
    assert np.abs(r.u[inner] - target[inner]).max() <= 1e-10 * 0.02
    sig = r.gauss["cauchy_stress"].reshape(-1, 3, 3)
    assert np.abs(sig - sig[0]).max() <= 1e-8 * np.abs(sig).max()
    np.testing.assert_allclose(r.gauss["J"], np.linalg.det(F_PATCH), rtol=1e-10)
    np.testing.assert_allclose(r.gauss["theta_h"], np.linalg.det(F_PATCH), rtol=1e-10)
    # the same state has the same stored energy in the Q1P0 element
    q1 = Model(mesh, {"m": mat}, fibres=np.array([0.3, 0.2, 0.9]))
    a = np.full(mesh.n_elements, act)
    e2 = model.element_arrays(r.u, a, False)[2].sum()
    e1 = q1.element_arrays(r.u, a, False)[2].sum()
    assert e2 == pytest.approx(e1, rel=1e-10)


def test_uniaxial_muscle_matches_closed_form():
    # G1, G2 drop out of the closed form (B1 = B2 = 0); 50 kPa keeps the activated state stable
    # in this element (test_activated_soft_muscle_has_negative_modes)
    mat, a, lam = BlemkerMuscle(G1=5e4, G2=5e4), 0.2, 1.3
    model, r = run_uniaxial(mat, a, lam, 2, "q2p1", nz=4, macro_elements=hex27.box_groups(2, 2, 4))
    mesh = model.mesh
    J_ref, s33_ref, lat_ref = closed_form(lam, mat, a, _fibre_stress_muscle)
    np.testing.assert_allclose(r.gauss["J"], J_ref, rtol=1e-6)
    np.testing.assert_allclose(r.gauss["cauchy_stress"][..., 2, 2], s33_ref, rtol=1e-6)
    assert np.abs(r.gauss["cauchy_stress"][..., 0, 0]).max() <= 1e-6 * s33_ref
    lat = 1.0 + r.u[mesh.node_sets["xmax"], 0] / L
    np.testing.assert_allclose(lat, lat_ref, rtol=1e-6)


def _free_tangent_eigenvalues(model, mesh, act):
    _, k, _, _ = model.element_arrays(np.zeros((mesh.n_nodes, 3)), np.full(mesh.n_elements, act), True)
    ed = element_dofs(model.element_cells)
    K = np.zeros((3 * mesh.n_nodes, 3 * mesh.n_nodes))
    for el in range(k.shape[0]):
        K[np.ix_(ed[el], ed[el])] += k[el]
    free = (3 * mesh.node_sets["interior"][:, None] + np.arange(3)).ravel()
    return np.linalg.eigvalsh(K[np.ix_(free, free)])


def _acoustic_min(mat, act: float, a0: np.ndarray) -> float:
    """Smallest eigenvalue (Pa) of the acoustic tensor Q_ik(N) = A_iJkL N_J N_L of the whole
    pointwise law (isochoric part + U(J)) at F = I, over 2000 random directions N."""
    from femuscle.materials.kernels import iso_stress_tangent

    P = np.empty((3, 3))
    A = np.empty((9, 9))
    p = np.asarray(mat.to_array(), dtype=np.float64)
    iso_stress_tangent(mat.kind, np.eye(3), a0, act, p, P, A)
    K = mat.bulk_modulus
    # U = K/2 ln(J)^2 at F = I: dP_vol/dF = K I (x) I (the p-terms vanish with p = 0)
    A_vol = K * np.outer(np.eye(3).ravel(), np.eye(3).ravel())
    At = (A + A_vol).reshape(3, 3, 3, 3)
    rng = np.random.default_rng(0)
    n = rng.normal(size=(2000, 3))
    n /= np.linalg.norm(n, axis=1)[:, None]
    Q = np.einsum("iJkL,nJ,nL->nik", At, n, n)
    return float(np.linalg.eigvalsh(0.5 * (Q + Q.transpose(0, 2, 1)))[:, 0].min())


def test_activated_soft_muscle_has_negative_modes():
    """The seed's muscle (G1 = G2 = 500 Pa) at 50 % activation, undeformed: the law itself is
    strongly elliptic (acoustic tensor > 0), and the Q1P0 tangent is positive definite, but the
    Q2P1 tangent has negative eigenvalues. The isochoric fibre stress S (a (x) a - I/3) puts the
    cross-fibre directions under a compression S/3 (about 50 kPa, 100 G); its initial-stress
    stiffness makes the volume modes that the element's pressure space leaves free (pointwise J
    off the P1 projection) negative, while only G resists them. With a 100x stiffer matrix the
    same mesh is stable. This is why Q2P1 does not help the knee cases' pointwise J (docs/knee_notebook.md,
    "Volume")."""
    mesh = _skewed_box(4)
    a0 = np.array([0.3, 0.2, 0.9]) / np.linalg.norm([0.3, 0.2, 0.9])
    soft = BlemkerMuscle()
    assert soft.G1 == 500.0
    assert _acoustic_min(soft, 0.5, a0) > 0.0
    q1 = Model(mesh, {"m": soft}, fibres=a0)
    assert _free_tangent_eigenvalues(q1, mesh, 0.5)[0] > 0.0
    q2 = _model(mesh, 4, 4, 4, a0, {"m": soft})
    assert _free_tangent_eigenvalues(q2, mesh, 0.5)[0] < 0.0
    assert _free_tangent_eigenvalues(q2, mesh, 0.0)[0] > 0.0  # passive: stable
    stiff = _model(mesh, 4, 4, 4, a0, {"m": BlemkerMuscle(G1=5e4, G2=5e4)})
    assert _free_tangent_eigenvalues(stiff, mesh, 0.5)[0] > 0.0


# -- Cook's membrane, two hex8 layers thick (one macro element) -------------------------------
MU = 0.4225e6


def _cook(n: int) -> HexMesh:
    base = box_mesh(n, n, 2)
    xi, eta, zeta = base.template_uvw.T
    x = 48.0 * xi
    y = (1 - eta) * 44.0 * xi + eta * (44.0 + 16.0 * xi)
    z = (zeta - 0.5)
    tol = 1e-9
    sets = {"clamped": np.flatnonzero(xi < tol), "loaded": np.flatnonzero(xi > 1 - tol),
            "tip": np.flatnonzero((xi > 1 - tol) & (eta > 1 - tol) & (zeta > 1 - tol))}
    return HexMesh(nodes=np.column_stack([x, y, z]) * 1e-3, cells=base.cells, template_uvw=base.template_uvw, node_sets=sets)


def _simpson(t: np.ndarray, m: int) -> np.ndarray:
    """Consistent nodal weights of a uniform load on m quadratic edges over [0, 1] (1-4-2-4-...-1)."""
    k = np.round(t * 2 * m).astype(int)
    return np.where((k == 0) | (k == 2 * m), 1.0, np.where(k % 2 == 1, 4.0, 2.0))


def _cook_tip(n: int, nu: float, volumetric_form: float) -> float:
    mesh = _cook(n)
    kappa = 2 * MU * (1 + nu) / (3 * (1 - 2 * nu))
    model = _model(mesh, n, n, 2, (1.0, 0.0, 0.0), {"m": NeoHookean(mu=MU, bulk_modulus=kappa, volumetric_form=volumetric_form)})
    ld = mesh.node_sets["loaded"]
    uvw = mesh.template_uvw[ld]
    w = _simpson(uvw[:, 1], n // 2) * _simpson(uvw[:, 2], 1)
    f = np.zeros((ld.size, 3))
    f[:, 1] = w / w.sum()  # resultant 1 N in +y
    pb = Problem(model, dirichlet=[Dirichlet("clamped", "xyz", 0.0)], forces=[NodalForce(ld, lambda t: t * f)])
    r = solve(pb, [Step(1.0, dt=0.25)], SolverSettings(progress=False))[-1]
    return r.u[mesh.node_sets["tip"][0], 1] * 1e3


def test_cook_membrane_converges_to_the_published_q2_limit():
    tips = [_cook_tip(n, 0.3, 1.0) for n in (2, 4, 8)]
    errors = [abs(14.33 - t) for t in tips]
    assert errors[0] > errors[1] > errors[2], tips
    assert errors[-1] <= 0.002 * 14.33, tips


def test_cook_membrane_near_incompressible_does_not_lock():
    """nu = 0.4999: one macro element per edge already gives > 90 % of the value at two (full
    integration of hex8 gives about a third of it: tests/test_fem_cook.py)."""
    coarse, fine = _cook_tip(2, 0.4999, 0.0), _cook_tip(4, 0.4999, 0.0)
    assert 0.9 * fine < coarse < fine


# -- bad input ---------------------------------------------------------------------------------
def test_macro_elements_must_form_blocks_and_cover_every_cell():
    mesh = box_mesh(2, 2, 4)
    good = hex27.box_groups(2, 2, 4)
    with pytest.raises(ParameterError, match="needs macro_elements"):
        Model(mesh, {"m": BlemkerMuscle()}, formulation="q2p1")
    with pytest.raises(ParameterError, match="q2p1 formulation only"):
        Model(mesh, {"m": BlemkerMuscle()}, macro_elements=good)
    swapped = good.copy()
    swapped[0, [0, 1]] = swapped[0, [1, 0]]
    with pytest.raises(MeshQualityError, match="do not form a 2x2x2 block"):
        Model(mesh, {"m": BlemkerMuscle()}, formulation="q2p1", macro_elements=swapped)
    with pytest.raises(ParameterError, match="exactly one macro element"):
        Model(mesh, {"m": BlemkerMuscle()}, formulation="q2p1", macro_elements=good[:1])
    with pytest.raises(MeshQualityError, match="cannot be split"):
        hex27.box_groups(3, 2, 2)


# -- case files --------------------------------------------------------------------------------
def test_generic_case_runs_with_q2p1_and_matches_q1p0_on_the_homogeneous_pull(tmp_path):
    """The example block (fibres along the pull, symmetry planes: a homogeneous state) gives the
    same fibre stretch and J with both formulations; odd element counts are a case error."""
    from pathlib import Path

    from femuscle.case import build_problem, load_case
    from femuscle.errors import CaseError

    text = (Path(__file__).resolve().parents[1] / "cases" / "examples" / "muscle_block.toml").read_text()
    assert "elements = [3, 3, 6]" in text
    # a 100x stiffer matrix: at the example's G = 500 Pa the activated state is unstable in Q2P1
    # (test_activated_soft_muscle_has_negative_modes); the pull stays homogeneous, so both
    # formulations must give the same state
    assert "G1 = 500.0\nG2 = 500.0" in text
    even = text.replace("elements = [3, 3, 6]", "elements = [2, 2, 4]").replace("G1 = 500.0\nG2 = 500.0", "G1 = 5.0e4\nG2 = 5.0e4")
    out = {}
    for form in ("q1p0", "q2p1"):
        p = tmp_path / f"{form}.toml"
        p.write_text(f'formulation = "{form}"\n' + even)
        model, pb, steps = build_problem(load_case(p))
        assert model.formulation == form
        r = solve(pb, steps, SolverSettings(progress=False))[-1]
        out[form] = r
    np.testing.assert_allclose(out["q2p1"].gauss["J"], out["q1p0"].gauss["J"], rtol=1e-8)
    np.testing.assert_allclose(out["q2p1"].gauss["fibre_stretch"], out["q1p0"].gauss["fibre_stretch"], rtol=1e-8)
    bad = tmp_path / "odd.toml"
    bad.write_text('formulation = "q2p1"\n' + text)
    with pytest.raises(CaseError, match=r"mesh.elements: formulation q2p1 .* even counts"):
        load_case(bad)


def test_knee_case_refuses_q2p1_with_a_reason(tmp_path):
    from pathlib import Path

    from femuscle.case import load_case
    from femuscle.errors import CaseError

    knee = (Path(__file__).resolve().parents[1] / "cases" / "rf_vi_knee_coarse.toml").read_text()
    p = tmp_path / "knee.toml"
    p.write_text('formulation = "q2p1"\n' + knee)
    with pytest.raises(CaseError, match="formulation: q2p1 needs a mesh of 2 x 2 x 2 cell blocks"):
        load_case(p)
