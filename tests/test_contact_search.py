"""Contact search vs brute force, the default penalty rule, augmented-Lagrangian updates on a
closed-form spring system, surfaces and error messages."""

from __future__ import annotations

import numpy as np
import pytest

from femuscle.contact import penalty as pk
from femuscle.contact.search import ball_candidates, brute_force_candidates
from femuscle.contact.surfaces import (
    QuadSurface, RigidCylinder, RigidPlane, RigidTriSurface, boundary_faces,
)
from femuscle.contact.term import DeformableContact, RigidContact
from femuscle.errors import ContactError, GeometryError, ParameterError
from femuscle.mesh.box import box_mesh

from test_contact_common import cylinder_patch, perturb, rotation, two_blocks

L = 0.01


def test_boundary_faces_of_box_outward():
    mesh = box_mesh(3, 2, 4, (0.03, 0.02, 0.04))
    surf = QuadSurface.from_mesh(mesh)
    assert surf.faces.shape[0] == 2 * (3 * 2 + 2 * 4 + 3 * 4)
    assert surf.facet_areas().sum() == pytest.approx(2 * (6e-4 + 8e-4 + 12e-4), rel=1e-12)
    # outward: the normal of every facet points away from the box centre
    x = mesh.nodes[surf.faces]
    nrm = np.cross(x[:, 1] - x[:, 0], x[:, 3] - x[:, 0])
    out = x.mean(axis=1) - np.array([0.015, 0.01, 0.02])
    assert np.all(np.einsum("ij,ij->i", nrm, out) > 0)
    # node tributary areas sum to the surface area
    assert surf.node_areas().sum() == pytest.approx(surf.facet_areas().sum(), rel=1e-12)
    # the boundary of a sub-mesh includes the internal interface
    sub = boundary_faces(mesh, np.arange(6))  # the bottom layer (3 x 2 elements)
    assert sub.shape[0] == 2 * 6 + 2 * (3 + 2)


def test_default_penalty_rule_closed_form():
    nx, ny, nz = 4, 3, 5
    a, b, c = 0.02, 0.015, 0.03
    mesh = box_mesh(nx, ny, nz, (a, b, c))
    bottom = np.column_stack([np.arange(nx * ny), np.zeros(nx * ny, dtype=int)])
    surf = QuadSurface.from_mesh(mesh, face_set=bottom)
    kb, mu, s = 2.0e7, 3.0e3, 0.5
    term = RigidContact(surf, RigidPlane([0, 0, 0], [0, 0, 1]), bulk_modulus=kb,
                        shear_modulus=mu, penalty_scale=s)
    ps = term.passes[0]
    kappa = s * (kb + 4 / 3 * mu) * (a / nx * b / ny) / (a / nx * b / ny * c / nz)  # Pa/m
    assert ps.eps.sum() == pytest.approx(kappa * a * b, rel=1e-12)
    corner = np.flatnonzero(ps.slave == 0)[0]
    assert ps.eps[corner] == pytest.approx(kappa * a / nx * b / ny / 4, rel=1e-12)
    # a subset of the slave nodes keeps their penalties; nodes off the surface are refused
    sub = ps.slave[::3]
    term_sub = RigidContact(surf, RigidPlane([0, 0, 0], [0, 0, 1]), bulk_modulus=kb,
                            shear_modulus=mu, penalty_scale=s, nodes=sub)
    np.testing.assert_array_equal(term_sub.passes[0].slave, sub)
    np.testing.assert_allclose(term_sub.passes[0].eps, ps.eps[::3], rtol=1e-15)
    with pytest.raises(ContactError, match="slave nodes must lie"):
        RigidContact(surf, RigidPlane([0, 0, 0], [0, 0, 1]), penalty=1.0,
                     nodes=[mesh.n_nodes - 1])
    # override: traction penalty times tributary area
    term2 = RigidContact(surf, RigidPlane([0, 0, 0], [0, 0, 1]), penalty=1e9)
    assert term2.passes[0].eps.sum() == pytest.approx(1e9 * a * b, rel=1e-12)


def test_deformable_search_matches_brute_force_while_sliding():
    mesh, ea, eb = two_blocks(n_a=4, n_b=3)
    a = QuadSurface.from_mesh(mesh, elements=ea, name="A")
    b = QuadSurface.from_mesh(mesh, elements=eb, name="B")
    term = DeformableContact(a, b, two_pass=True, bulk_modulus=1e6)
    x0 = perturb(mesh.nodes, 0.003 * L, seed=5)
    top = np.isin(np.arange(mesh.n_nodes), b.nodes)
    n_checked = 0
    for k in range(12):
        # B slides over A and rotates slightly; A's top nodes wobble
        x = x0.copy()
        x[top] = (x0[top] - [0.5 * L, 0.5 * L, L]) @ rotation([0, 0, 1], 0.02 * k).T + [
            0.5 * L + 0.0006 * k, 0.5 * L - 0.0003 * k, L]
        x = perturb(x, 0.0005 * L, seed=10 + k)
        pairs = term._pairs(x, 0.0)
        for (s, m), ps, (g, _, _, valid, pn) in zip(term.sides, term.passes, pairs):
            ptr, idx = brute_force_candidates(ps.slave.size, m.faces.shape[0])
            gb, _, _, vb, pnb, _, _ = pk.quad_pairs(x, ps.slave, ptr, idx, m.faces,
                                                    term.search_radius, term.facet_tolerance)
            np.testing.assert_array_equal(valid, vb)
            np.testing.assert_array_equal(pn[valid], pnb[vb])
            np.testing.assert_allclose(g[valid], gb[vb], rtol=0, atol=1e-15)
            n_checked += int(valid.sum())
    assert n_checked > 50
    rebuilds = [se.n_rebuilds for se in term._searches]
    assert all(1 < r < 12 for r in rebuilds), rebuilds  # lists reused, and refreshed


def test_rigid_search_matches_brute_force_in_body_frame():
    rad = 0.02
    v, tris = cylinder_patch(rad, 0.04, 60, 12)
    motion = lambda t: (rotation([0.3, 1.0, 0.1], 0.4 * t), np.array([0.002, 0.0, -0.001]) * t)
    surf = RigidTriSurface(v, tris, motion=motion)
    mesh = box_mesh(4, 4, 2, (L, L, 0.4 * L))
    term = RigidContact(mesh, surf, bulk_modulus=1e6)
    ps = term.passes[0]
    tree = term._search.tree
    n_valid = 0
    for k in range(10):
        t = 0.1 * k
        r, tr = motion(t)
        xb = mesh.nodes + [0.004 - 0.001 * k, -0.005, rad - 0.0008]
        x = perturb(xb, 1e-4, seed=k) @ r.T + tr
        g, grad, hess, valid, _ = term._pairs(x, t)[0]
        xb_now = (x[ps.slave] - tr) @ r
        ptr, idx = brute_force_candidates(ps.slave.size, v.shape[0])
        gb, grb, hb, vb = pk.blend_pairs(xb_now, ptr, idx, surf.vertices, surf.vertex_normals,
                                         surf.vertex_curvature,
                                         term.smoothing_radius, term.search_radius)
        np.testing.assert_array_equal(valid, vb)
        np.testing.assert_allclose(g[valid], gb[vb], rtol=0, atol=1e-15)
        np.testing.assert_allclose(grad[valid], (grb @ r.T)[vb], rtol=0, atol=1e-12)
        n_valid += int(valid.sum())
    assert n_valid > 100
    assert 1 < term._search.n_rebuilds < 10
    assert term._search.tree is tree  # the bone's tree is built once (body frame)
    # the lists leave out the ball's vertices whose normal line is out of reach (and the gaps
    # above still match brute force over all vertices, between rebuilds as well)
    s = term._search
    ball_ptr, _ = ball_candidates(tree, s._ref, s.radius)
    assert 0 < s.idx.size < 0.8 * ball_ptr[-1]


def test_augmented_lagrangian_on_springs_closed_form():
    """Nodes held by springs k and pushed by a force f onto a plane: the penalty solution has
    penetration f / (k + eps); every AL update multiplies it by k / (k + eps)."""
    mesh = box_mesh(2, 2, 1, (L, L, L))
    bottom = np.column_stack([np.arange(4), np.zeros(4, dtype=int)])
    surf = QuadSurface.from_mesh(mesh, face_set=bottom)
    plane = RigidPlane([0, 0, 0], [0, 0, 1])
    term = RigidContact(surf, plane, penalty=4e10, al_tolerance=1e-12, al_max_iter=50)
    eps = np.zeros(mesh.n_nodes)
    eps[term.passes[0].slave] = term.passes[0].eps
    ks = 2.0e3 * (1 + np.arange(mesh.n_nodes) % 3)  # N/m, different per node
    f = 0.5 * np.ones(mesh.n_nodes)  # N downwards
    x0 = mesh.nodes.copy()
    is_bot = x0[:, 2] == 0

    def solve_newton(x):
        for _ in range(30):
            e, r, kc = term.evaluate(x, 0.0)
            res = r.reshape(-1, 3).copy()
            res += ks[:, None] * (x - x0)
            res[:, 2] += f
            kk = np.kron(np.diag(ks), np.eye(3)) + (kc.toarray() if kc is not None else 0)
            dx = np.linalg.solve(kk, -res.ravel()).reshape(-1, 3)
            x = x + dx
            if np.abs(dx).max() < 1e-16:
                break
        return x

    term.begin_step(x0, 0.0)
    x = solve_newton(x0.copy())
    pen = -x[is_bot, 2]
    expect = f[is_bot] / (ks[is_bot] + eps[is_bot])
    np.testing.assert_allclose(pen, expect, rtol=1e-10)
    ratio = ks[is_bot] / (ks[is_bot] + eps[is_bot])
    for it in range(3):
        assert term.augment(x, 0.0)
        x = solve_newton(x)
        expect = expect * ratio
        np.testing.assert_allclose(-x[is_bot, 2], expect, rtol=1e-8)
    # free nodes are not touched; at the end the contact force equals the applied force
    np.testing.assert_allclose(x[~is_bot], x0[~is_bot] - [0, 0, 0] - np.column_stack(
        [0 * ks, 0 * ks, f / ks])[~is_bot], rtol=1e-12, atol=1e-15)
    while term.augment(x, 0.0):
        x = solve_newton(x)
    assert -x[is_bot, 2].min() <= 1e-12
    term.commit(x, 0.0)
    summ = term.step_summary()
    assert summ["force_z"] == pytest.approx(f[is_bot].sum(), rel=1e-6)
    assert summ["active_pairs"] == is_bot.sum()
    pd = term.point_data(x)
    area = term.passes[0].area
    np.testing.assert_allclose(pd["contact_pressure"][term.passes[0].slave],
                               f[term.passes[0].slave] / area, rtol=1e-6)
    # a cut-back restarts from the committed multipliers
    term.augment(x, 0.0)
    term.begin_step(x, 0.0)
    np.testing.assert_array_equal(term.passes[0].lam, term.passes[0].lam_committed)


def test_errors_name_the_problem():
    mesh = box_mesh(1, 1, 1)
    with pytest.raises(ContactError, match="moduli"):
        RigidContact(mesh, RigidPlane([0, 0, 0], [0, 0, 1]))
    surf = QuadSurface.from_mesh(mesh)
    with pytest.raises(ContactError, match="share 6 facet"):
        DeformableContact(surf, surf, bulk_modulus=1.0)
    with pytest.raises(ContactError, match="face set 'nope'"):
        QuadSurface.from_mesh(mesh, face_set="nope")
    with pytest.raises(GeometryError, match="radius"):
        RigidCylinder([0, 0, 0], [0, 1, 0], -1.0)
    with pytest.raises(GeometryError, match="degenerate"):
        RigidTriSurface(np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0.0]]), np.array([[0, 1, 2]]))
    with pytest.raises(ParameterError, match="penalty"):
        RigidContact(mesh, RigidPlane([0, 0, 0], [0, 0, 1]), penalty=-1.0)
    bad_motion = lambda t: (2 * np.eye(3), np.zeros(3))
    term = RigidContact(mesh, RigidPlane([0, 0, 0], [0, 0, 1], motion=bad_motion), penalty=1.0)
    with pytest.raises(ContactError, match="rotation"):
        term.evaluate(mesh.nodes, 0.0)
    with pytest.raises(ContactError, match="positions"):
        RigidContact(mesh, RigidPlane([0, 0, 0], [0, 0, 1]), penalty=1.0).evaluate(
            mesh.nodes[:3], 0.0)


def test_terms_implement_the_solver_protocol():
    from femuscle.solve.terms import ForceTerm

    mesh, ea, eb = two_blocks()
    a = QuadSurface.from_mesh(mesh, elements=ea)
    b = QuadSurface.from_mesh(mesh, elements=eb)
    terms = [RigidContact(mesh, RigidPlane([0, 0, 0], [0, 0, 1]), penalty=1e9),
             RigidContact(mesh, RigidCylinder([0, 0, 0], [0, 1, 0], 0.02), penalty=1e9),
             RigidContact(mesh, RigidTriSurface(*cylinder_patch(0.02, 0.05, 8, 2)), penalty=1e9),
             DeformableContact(a, b, penalty=1e9)]
    for t in terms:
        assert isinstance(t, ForceTerm)
        t.begin_step(mesh.nodes, 0.0)
        e, r, k = t.evaluate(mesh.nodes, 0.0)
        assert r.shape == (3 * mesh.n_nodes,)
        pd = t.point_data(mesh.nodes)
        assert set(pd) == {"contact_gap", "contact_pressure"}
        assert pd["contact_gap"].shape == (mesh.n_nodes,)
        t.commit(mesh.nodes, 0.0)
        assert {"max_penetration", "active_pairs"} <= set(t.step_summary())
        assert t.augment(mesh.nodes, 0.0) is False  # no AL tolerance given


def test_tangent_stays_inside_the_coupling_pattern():
    mesh, ea, eb = two_blocks()
    a = QuadSurface.from_mesh(mesh, elements=ea)
    b = QuadSurface.from_mesh(mesh, elements=eb)
    x = perturb(mesh.nodes, 0.004 * L, seed=3)
    rigid = RigidContact(mesh, RigidPlane([0, 0, 0.002], [0, 0, 1]), penalty=1e9)
    deform = DeformableContact(a, b, penalty=1e9)
    for term in (rigid, deform):
        _, _, k = term.evaluate(x, 0.0)
        key = term.pattern_key
        groups = term.coupling_nodes()
        allowed = set()
        for grp in groups:
            dofs = (3 * grp[:, None] + np.arange(3)).ravel()
            allowed.update((int(i), int(j)) for i in dofs for j in dofs)
        kc = k.tocoo()
        nz = kc.data != 0
        assert nz.sum() > 0
        assert all((int(i), int(j)) in allowed for i, j in zip(kc.row[nz], kc.col[nz]))
        term.evaluate(x + 1e-7, 0.0)  # a small move does not rebuild the lists
        assert term.pattern_key == key
    deform.evaluate(x + 0.01, 0.0)  # a large one does
    assert deform.pattern_key != key


def test_augmented_lagrangian_stops_when_penetration_stops_falling():
    """The AL loop gives up for the step (al_stalled) the al_max_rises-th time an update has not
    reduced the penetration: a state that keeps sinking deeper after updates is not pushed
    further."""
    mesh = box_mesh(1, 1, 1, (L, L, L))
    surf = QuadSurface.from_mesh(mesh, face_set=np.array([[0, 0]]))
    term = RigidContact(surf, RigidPlane([0, 0, 0], [0, 0, 1]), penalty=1e9, al_tolerance=1e-6)
    assert term.al_max_rises == 5
    term.al_max_rises = 3
    x = mesh.nodes.copy()
    term.begin_step(x, 0.0)
    bottom = x[:, 2] == 0
    for depth, expect in ((1e-4, True), (5e-5, True), (6e-5, True), (4e-5, True), (7e-5, True),
                          (8e-5, False)):
        x[bottom, 2] = -depth
        # the third rise (6e-5 > 5e-5, 7e-5 > 4e-5, 8e-5 > 7e-5) stops the loop
        assert term.augment(x, 0.0) is expect, depth
    term.evaluate(x, 0.0)
    s = term.step_summary()
    assert s["al_stalled"] == 1.0 and s["augmentations"] == 5.0
    x[x[:, 2] < 0, 2] = -1e-5
    assert not term.augment(x, 0.0)  # stays stopped for this step
    # ... until the solver offers a new round (al_rounds = 1 per step): one update, then no more
    assert term.al_rounds == 1
    assert term.al_retry(x, 0.0)
    assert "round 2" in term.last_update
    x[x[:, 2] < 0, 2] = -2e-5
    assert term.augment(x, 0.0)  # the round's own history: the first rise is not a stall
    assert not term.al_retry(x, 0.0)  # not stalled
    term.evaluate(x, 0.0)
    assert term.step_summary()["al_rounds"] == 1.0
    term.begin_step(x, 0.0)  # the next step starts afresh
    assert term.augment(x, 0.0)
    assert term.step_summary()["al_rounds"] == 0.0


def _al_loop_on_springs(growth: float, k_s: float = 2e4, force: float = 1.0, tol: float = 1e-8):
    """The AL loop of a one-facet slave on a rigid plane whose four nodes sit on springs k_s
    (N/m) under a force (N) each: in equilibrium the contact force lam + eps d balances
    force - k_s d, so d = (force - lam) / (eps + k_s) (closed form, no solver). Returns the term
    and the penetrations after each update."""
    mesh = box_mesh(1, 1, 1, (L, L, L))
    surf = QuadSurface.from_mesh(mesh, face_set=np.array([[0, 0]]))
    term = RigidContact(surf, RigidPlane([0, 0, 0], [0, 0, 1]), penalty=1e8, al_tolerance=tol,
                        al_max_iter=20)
    term.al_penalty_growth = growth
    ps = term.passes[0]
    x = mesh.nodes.copy()
    bottom = np.isin(np.arange(mesh.n_nodes), ps.slave)
    term.begin_step(x, 0.0)
    depths = []
    while True:
        d = (force - ps.lam) / (ps.eps + k_s)
        x[bottom, 2] = -d
        depths.append(float(d.max()))
        if not term.augment(x, 0.0):
            break
    return term, np.array(depths), x


def test_augmented_lagrangian_penalty_grows_where_the_updates_are_slow():
    """Where an AL update leaves more than half of the penetration (a penalty soft against the
    structure), the penalty of the nodes still too deep doubles, up to 16 x its base, and is
    kept for the next step: the loop then reaches the tolerance that it misses with a fixed
    penalty within its 20 updates."""
    fixed, d_fixed, _ = _al_loop_on_springs(growth=1.0)
    # eps = 2500 N/m per node against k_s = 2e4 N/m: each update keeps 89 % of the penetration
    assert fixed._n_aug == 20 and d_fixed[-1] > 1e-8
    term, d, x = _al_loop_on_springs(growth=2.0)
    ps = term.passes[0]
    assert d[-1] <= 1e-8 and len(d) - 1 < 20
    ratio = ps.eps / ps.eps_base
    assert np.all(ratio > 1.0) and np.all(ratio <= 16.0 + 1e-12)
    assert np.allclose(np.log2(ratio), np.round(np.log2(ratio)))  # doublings only
    term.commit(x, 0.0)
    assert term.step_summary()["max_penalty_growth"] == pytest.approx(ratio.max())
    # kept for the next step (and by a cut-back retry), and through a checkpoint
    term.begin_step(x, 0.0)
    np.testing.assert_array_equal(ps.eps, ps.eps_base * ratio)
    state = term.get_state()
    fresh = RigidContact(term.slave_surface, term.surface, penalty=1e8, al_tolerance=1e-8)
    fresh.set_state(state)
    np.testing.assert_array_equal(fresh.passes[0].eps, ps.eps)
    np.testing.assert_array_equal(fresh.passes[0].lam, ps.lam)
    older = RigidContact(term.slave_surface, term.surface, penalty=1e8, al_tolerance=1e-8)
    older.set_state(state[:1])  # a checkpoint written before the penalties were saved
    np.testing.assert_array_equal(older.passes[0].eps, older.passes[0].eps_base)
    np.testing.assert_array_equal(older.passes[0].lam, ps.lam)
