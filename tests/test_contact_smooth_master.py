"""Smoothed deformable master (``DeformableContact(smooth_master=True)``): the vertex blend of
moving master vertices with frozen normals. Exact derivatives by finite differences, the gap of
a flat master in closed form, a force that turns continuously round a convex edge (where the
closest-facet projection jumps), the normal refresh after convergence, and the solver."""

from __future__ import annotations

import numpy as np
import pytest

from femuscle.contact import penalty as pk
from femuscle.contact.surfaces import QuadSurface
from femuscle.contact.term import DeformableContact
from femuscle.errors import ParameterError
from femuscle.materials import NeoHookean
from femuscle.mesh.box import box_mesh
from femuscle.mesh.hexmesh import HexMesh
from femuscle.model import Model
from femuscle.solve.newton import SolverSettings, solve
from femuscle.solve.problem import Dirichlet, Problem, Step

from test_contact_common import fd_check, perturb, two_blocks

L = 0.01  # m
K, MU = 1.0e6, 1.0e4  # Pa
QUIET = SolverSettings(progress=False)
NO_AL = np.zeros(0)  # no multipliers / penalties: the kernel's derivatives for every slave
NO_CUT = np.zeros((0, 3))  # no boundary cut (its offsets: NO_AL)


def _box_and_point(n=4):
    """A master box [0, L]^3 (n^3 elements) and one extra free node (the slave) in one mesh;
    returns mesh, master surface (the whole box boundary) and the slave's node id."""
    box = box_mesh(n, n, n, (L, L, L))
    # a degenerate-free dummy element carries the slave node: a small cube far away whose first
    # node is moved next to the box by the tests (only its position matters to the kernel)
    far = box_mesh(1, 1, 1, (0.1 * L, 0.1 * L, 0.1 * L), origin=(5 * L, 5 * L, 5 * L))
    mesh = HexMesh(nodes=np.vstack([box.nodes, far.nodes]),
                   cells=np.vstack([box.cells, far.cells + box.n_nodes]))
    master = QuadSurface.from_mesh(mesh, elements=np.arange(box.n_elements), name="box")
    return mesh, master, box.n_nodes


def _gap(master, x, slave_id, h, slave_normal):
    """Blended gap, gradient and validity of one slave node (outward normal ``slave_normal``)
    against every vertex of the master at positions x."""
    vn, vc = master.vertex_frames(x)
    cand = np.arange(master.nodes.size, dtype=np.int64)
    ptr = np.array([0, cand.size], dtype=np.int64)
    sn = np.asarray(slave_normal, dtype=np.float64).reshape(1, 3)
    sn = sn / np.linalg.norm(sn)
    g, valid, _, grad, _, pn = pk.blend_deformable_pairs(
        x, np.array([slave_id], dtype=np.int64), sn, ptr, cand, master.nodes, vn, vc,
        np.full(master.nodes.size, 1.0 / h**2), 2 * h, NO_AL, NO_AL, NO_CUT, NO_AL, 0.0)
    return g[0], grad[0, :3], bool(valid[0])


def _pressed_blocks(two_pass: bool):
    """Two overlapping blocks (perturbed) with a smoothed-master pair between them, its normals
    taken at x by begin_step and held: returns mesh, x, slave and master surfaces, term."""
    mesh, ea, eb = two_blocks()
    x = perturb(mesh.nodes, 0.004 * L, seed=3)
    a = QuadSurface.from_mesh(mesh, elements=ea, name="A")
    b = QuadSurface.from_mesh(mesh, elements=eb, name="B")
    term = DeformableContact(a, b, two_pass=two_pass, bulk_modulus=K, shear_modulus=MU,
                             smooth_master=True)
    term.begin_step(x, 0.0)  # the normals are taken here and held through the evaluations
    return mesh, x, a, b, term


@pytest.mark.parametrize("two_pass", [False, True])
def test_fd_exact_derivatives_equal_opposite_forces(two_pass):
    mesh, x, a, b, term = _pressed_blocks(two_pass)
    e, _, k = term.evaluate(x, 0.0)
    assert e > 0 and k is not None
    err_r, err_k, r0, k0 = fd_check(term, x, 0.0, h=1e-9)
    assert err_r < 1e-6 and err_k < 1e-6, (err_r, err_k)
    assert np.abs(k0 - k0.T).max() <= 1e-10 * np.abs(k0).max()
    f = r0.reshape(-1, 3)
    fa, fb = f[a.nodes].sum(axis=0), f[b.nodes].sum(axis=0)
    # the gap depends on differences x_s - v_i only: exactly equal and opposite forces
    assert np.linalg.norm(fa) > 0 and np.linalg.norm(fa + fb) <= 1e-10 * np.linalg.norm(fa)
    # but the held normals do not rotate with the bodies, so the forces' net moment is not zero
    # (the closest-facet pair's is, to round-off: test_contact_tangent). Measured 0.16 % of
    # L sum|f| here; this bounds the defect, it is not a conservation check
    mom = np.linalg.norm(np.cross(x, f).sum(axis=0))
    assert 1e-8 * L * np.abs(f).sum() < mom <= 5e-3 * L * np.abs(f).sum()


def test_active_only_derivatives_give_the_full_assembly():
    """The assembly computes derivatives only for the active pairs (lam - eps g > 0): same
    energy, residual and tangent as with the derivatives of every slave in reach, and the
    selection leaves out slaves that are in reach but not pressed."""
    mesh, x, a, b, term = _pressed_blocks(two_pass=True)
    # a multiplier on some open pairs too: active by lam, not by penetration
    ps = term.passes[0]
    g_all, valid_all = term._gaps(x, 0.0)[0]
    open_pairs = np.nonzero(valid_all & (g_all > 0))[0]
    ps.lam = np.zeros(ps.slave.size)
    ps.lam[open_pairs[:2]] = 2.0 * ps.eps[open_pairs[:2]] * g_all[open_pairs[:2]]
    n_sel = n_valid = 0
    for ps, full, act in zip(term.passes, term._smooth_pairs(x, 0.0, "all"),
                             term._smooth_pairs(x, 0.0, "active")):
        g, grad, hess, valid, pn, sel = full
        e0, r0, ri, ci, vi, p0 = pk.assemble_pairs(g, grad, hess, valid, pn, ps.eps, ps.lam,
                                                   mesh.n_nodes, np.zeros(0, dtype=np.int64))
        ga, grada, hessa, valida, pna, sela = act
        np.testing.assert_array_equal(ga, g)
        np.testing.assert_array_equal(valida, valid)
        # and the padding columns left out of the triplets, as evaluate() does
        width = 1 + np.count_nonzero(pna[:, 1:] != pna[:, :1], axis=1)
        e1, r1, ri1, ci1, vi1, p1 = pk.assemble_pairs(ga[sela], grada, hessa, valida[sela], pna,
                                                      ps.eps[sela], ps.lam[sela], mesh.n_nodes,
                                                      width)
        n = 3 * mesh.n_nodes
        k0 = np.zeros((n, n))
        np.add.at(k0, (ri, ci), vi)
        k1 = np.zeros((n, n))
        np.add.at(k1, (ri1, ci1), vi1)
        assert e1 == pytest.approx(e0, rel=1e-14)
        np.testing.assert_allclose(r1, r0, rtol=0, atol=1e-14 * np.abs(r0).max())
        np.testing.assert_allclose(k1, k0, rtol=0, atol=1e-14 * np.abs(k0).max())
        assert np.all(p0[sela] > 0) and np.count_nonzero(p0) == sela.size
        assert vi1.size < vi.size  # the padding columns are not assembled
        n_sel += sela.size
        n_valid += int(valid.sum())
    assert 0 < n_sel < n_valid


@pytest.mark.parametrize("per_vertex", [False, True])
def test_kernel_fd_where_the_gap_fades_out_past_the_border(per_vertex):
    """Kernel-level finite differences of g, its gradient and Hessian over every pair node, for
    a slave past the border of an open master (the box's top face only), where the weights sum
    to less than b_fade and the gap is blended towards the reach (the fade branch), and for
    one well inside (the plain branch); with one smoothing radius, and with a radius of its own
    per vertex (``smoothing_radius_max``: 0.5-0.7 L here, at random)."""
    box = box_mesh(3, 3, 1, (L, L, L / 3))
    top = np.column_stack([np.arange(9), np.ones(9, dtype=int)])
    mesh = HexMesh(nodes=np.vstack([box.nodes, [[0.0, 0.0, 0.0]]]), cells=box.cells)
    master = QuadSurface.from_mesh(mesh, face_set=top, name="top")
    s = box.n_nodes
    x0 = perturb(mesh.nodes, 0.02 * L, seed=5)
    vn, vc = master.vertex_frames(x0)
    h, r = 0.6 * L, 0.4 * L
    hv = (np.random.default_rng(7).uniform(0.5 * L, 0.7 * L, master.nodes.size) if per_vertex
          else np.full(master.nodes.size, h))
    vih2 = 1.0 / hv**2
    cand = np.arange(master.nodes.size, dtype=np.int64)
    ptr = np.array([0, cand.size], dtype=np.int64)
    sn = np.array([[0.1, 0.0, -1.0]]) / np.hypot(0.1, 1.0)
    seen = set()
    for pos in ((1.45 * L, 0.5 * L, L / 3 - 0.01 * L), (0.5 * L, 0.45 * L, L / 3 - 0.02 * L)):
        x = x0.copy()
        x[s] = pos

        def kern(xx):
            g, valid, _, grad, hess, pn = pk.blend_deformable_pairs(
                xx, np.array([s], dtype=np.int64), sn, ptr, cand, master.nodes, vn, vc, vih2, r,
                NO_AL, NO_AL, NO_CUT, NO_AL, 0.0)
            return g, grad, hess, valid, pn

        g, grad, hess, valid, pn = kern(x)
        assert valid[0]
        # the weight sum, written out here (flat vertex neighbourhoods aside, s = u·n + u·C u/2)
        u = x[s] - x[master.nodes]
        un = np.einsum("ij,ij->i", u, vn)
        sv = un + 0.5 * np.einsum("ij,ijk,ik->i", u, vc, u)
        t2 = np.einsum("ij,ij->i", u, u) - un ** 2
        w = (np.clip(1 - t2 * vih2, 0, None) ** 3 * np.clip(1 - sv ** 2 / r ** 2, 0, None) ** 3
             * np.array([pk.facing_weight(sn[0], n) for n in vn]))
        seen.add(bool(w.sum() < 0.5))
        nodes = pn[0]
        k = 3 * nodes.size
        fd_g, fd_h = np.zeros(k), np.zeros((k, k))
        step = 1e-7 * L
        for c in range(k):
            xp, xm = x.copy(), x.copy()
            if c >= 3 and nodes[c // 3] == s:
                continue  # padding column
            xp[nodes[c // 3], c % 3] += step
            xm[nodes[c // 3], c % 3] -= step
            gp, grp, _, _, pnp = kern(xp)
            gm, grm, _, _, pnm = kern(xm)
            assert np.array_equal(pnp, pn) and np.array_equal(pnm, pn)
            fd_g[c] = (gp[0] - gm[0]) / (2 * step)
            fd_h[:, c] = (grp[0] - grm[0]) / (2 * step)
        used = np.ones(k, dtype=bool)
        used[3:] = np.repeat(nodes[1:] != s, 3)
        np.testing.assert_allclose(fd_g[used], grad[0][used], atol=1e-6 * np.abs(grad[0]).max())
        np.testing.assert_allclose(fd_h[np.ix_(used, used)], hess[0][np.ix_(used, used)],
                                   atol=1e-5 * np.abs(hess[0]).max())
    assert seen == {True, False}  # both branches were checked


def test_flat_master_gap_is_the_distance_to_the_plane():
    """All vertex normals of a flat face are equal and its curvature zero: the blend is the
    plane itself, above it and below it, where no edge vertex is within the smoothing radius
    (h just over one facet edge, L / 6; the vertices within h have flat neighbourhoods, so
    zero curvature). The side faces' vertices (perpendicular normals) and the bottom face's
    (a box thinner than the normal reach 2 h) have no weight: facing_weight."""
    mesh, master, s = _box_and_point(n=6)
    for px, py in ((0.5, 0.5), (0.45, 0.55), (0.53, 0.47)):
        for d in (0.1 * L, 0.02 * L, -0.05 * L):
            x = mesh.nodes.copy()
            x[s] = (px * L, py * L, L + d)
            g, grad, ok = _gap(master, x, s, h=0.18 * L, slave_normal=(0, 0, -1))
            assert ok
            assert g == pytest.approx(d, abs=1e-12 * L)
            np.testing.assert_allclose(grad, [0.0, 0.0, 1.0], atol=1e-12)


def test_a_facet_centre_is_seen_only_when_h_is_at_least_its_diagonal_over_sqrt2():
    """The smoothing radius h must cover the facets: at the centre of a flat square facet of
    diagonal d its four corners lie d / 2 away (tangentially), each weighs (1 - d^2 / 4 h^2)^3,
    and the four sum to the fade threshold 1/2 at h = d / sqrt(2). Above it the slave sees the
    plane exactly; below it the gap fades towards the normal reach and a slave inside the
    master is not pressed at all (the twenty-eighth session found an RF node 0.52 mm inside the
    VI this way, in the middle of a VI facet stretched to 15 mm with h = 10 mm;
    docs/knee_notebook.md "The hole in the blend"). The next vertices are 1.58 facet edges away,
    outside h here."""
    mesh, master, s = _box_and_point(n=6)
    d = np.sqrt(2.0) * L / 6  # the facet diagonal
    x = mesh.nodes.copy()
    depth = -0.02 * L
    x[s] = (2.5 / 6 * L, 2.5 / 6 * L, L + depth)  # over the centre of an interior top facet
    g, grad, ok = _gap(master, x, s, h=0.75 * d, slave_normal=(0, 0, -1))
    assert ok and g == pytest.approx(depth, abs=1e-12 * L)
    np.testing.assert_allclose(grad, [0.0, 0.0, 1.0], atol=1e-12)
    g, _, ok = _gap(master, x, s, h=0.65 * d, slave_normal=(0, 0, -1))
    assert ok and g > 0.0  # inside the master, yet no penetration: the blend has a hole here
    # off the centre, towards a corner, the same radius sees the plane again
    x[s] = (2.2 / 6 * L, 2.2 / 6 * L, L + depth)
    g, _, ok = _gap(master, x, s, h=0.65 * d, slave_normal=(0, 0, -1))
    assert ok and g == pytest.approx(depth, abs=1e-12 * L)


def _stretched_box_term(**kw):
    """The box (6 x 6 x 6 elements, edge L / 6) as a smoothed master with h = 0.95 d0 (d0 its
    facets' reference diagonal), the far dummy cube's surface as the slave; and the state x with
    the box stretched 1.6x in x and y (its top facets' diagonals 1.6 d0 > h sqrt(2); their centres
    0.8 d0 from their corners, within h: weights 0.025 each, sum 0.1) and the dummy
    cube's first node (outward normal (-1, -1, -1) / sqrt(3): facing the top face) 0.02 L under
    the centre of an interior top facet."""
    mesh, master, s = _box_and_point(n=6)
    far = QuadSurface.from_mesh(mesh, elements=np.array([mesh.n_elements - 1]), name="dummy")
    d0 = np.sqrt(2.0) * L / 6
    term = DeformableContact(far, master, two_pass=False, bulk_modulus=K, shear_modulus=MU,
                             smooth_master=True, smoothing_radius=0.95 * d0, search_radius=0.3 * L, **kw)
    x = mesh.nodes.copy()
    box = np.arange(s)
    x[box, :2] *= 1.6
    depth = -0.02 * L
    x[s] = (1.6 * 2.5 / 6 * L, 1.6 * 2.5 / 6 * L, L + depth)
    return term, master, x, s, d0, depth


def test_per_vertex_radii_close_the_hole_of_a_stretched_facet():
    """With one radius the blend of a master whose facets have stretched past h sqrt(2) has holes
    (the slave 0.02 L inside, under a facet centre, sees a positive gap: no contact); with
    ``smoothing_radius_max`` each vertex's radius follows its facets (0.8 x the longest adjacent
    diagonal, at least h, at most the cap) in the state the frames are taken at, and the same
    slave sees the plane's exact depth."""
    term, master, x, s, d0, depth = _stretched_box_term()
    term.begin_step(x, 0.0)
    g, valid = term._gaps(x, 0.0)[0]
    i = int(np.flatnonzero(term.passes[0].slave == s)[0])
    assert valid[i] and g[i] > 0.0  # inside, and not seen
    term.evaluate(x, 0.0)
    assert "max_smoothing_radius" not in term.step_summary()
    term, master, x, s, d0, depth = _stretched_box_term(smoothing_radius_max=0.05)
    # the reference: every facet a square of diagonal d0, 0.8 d0 < h: every radius h
    np.testing.assert_allclose(term.vertex_radii(master, master.ref_nodes), 0.95 * d0, rtol=1e-12)
    hv = term.vertex_radii(master, x)
    top = np.abs(x[master.nodes, 2] - L) < 1e-12
    np.testing.assert_allclose(hv[top], 0.8 * 1.6 * d0, rtol=1e-12)  # the top facets' diagonal 1.6 d0
    assert np.all(hv >= 0.95 * d0)
    term.begin_step(x, 0.0)
    g, valid = term._gaps(x, 0.0)[0]
    assert valid[i] and g[i] == pytest.approx(depth, abs=1e-12 * L)
    term.evaluate(x, 0.0)
    assert term.step_summary()["max_smoothing_radius"] == pytest.approx(hv.max(), rel=1e-12)
    # the cap: radii never exceed it
    term, master, x, *_ = _stretched_box_term(smoothing_radius_max=0.9 * 1.6 * 0.8 * d0)
    assert term.vertex_radii(master, x).max() == pytest.approx(0.9 * 1.6 * 0.8 * d0, rel=1e-12)


def test_fd_exact_derivatives_with_per_vertex_radii():
    """The term's residual and tangent against central differences where the master's vertices
    have radii of their own (``smoothing_radius_max``; the perturbed blocks' facets differ, so do
    the radii)."""
    mesh, ea, eb = two_blocks()
    x = perturb(mesh.nodes, 0.004 * L, seed=3)
    a = QuadSurface.from_mesh(mesh, elements=ea, name="A")
    b = QuadSurface.from_mesh(mesh, elements=eb, name="B")
    term = DeformableContact(a, b, two_pass=True, bulk_modulus=K, shear_modulus=MU, smooth_master=True,
                             smoothing_radius=0.5 * b.mean_edge_length(), smoothing_radius_max=10 * L)
    term.begin_step(x, 0.0)
    hv = term.vertex_radii(b, x)
    assert hv.std() > 0.01 * hv.mean() and hv.min() > 0.5 * b.mean_edge_length()
    e, _, k = term.evaluate(x, 0.0)
    assert e > 0 and k is not None
    err_r, err_k, _, k0 = fd_check(term, x, 0.0, h=1e-9)
    assert err_r < 1e-6 and err_k < 1e-6, (err_r, err_k)


def test_smoothing_radius_max_is_checked():
    mesh, ea, eb = two_blocks()
    a = QuadSurface.from_mesh(mesh, elements=ea, name="A")
    b = QuadSurface.from_mesh(mesh, elements=eb, name="B")
    with pytest.raises(ParameterError, match="smoothed master only"):
        DeformableContact(a, b, bulk_modulus=K, smoothing_radius_max=L)
    with pytest.raises(ParameterError, match="smoothing_radius_max must be a length >="):
        DeformableContact(a, b, bulk_modulus=K, smooth_master=True, smoothing_radius=L, smoothing_radius_max=0.5 * L)


def test_force_turns_continuously_round_a_convex_edge():
    """A slave node at 0.1 L from the box's edge x = L, z = L, swept round it from just above
    the top face through the inside of the corner to just outside the side face: the blended
    gap and its gradient (the force direction) turn smoothly from +z to +x; the closest-facet
    projection flips from one face normal to the other at the corner's bisector."""
    mesh, master, s = _box_and_point()
    edge = np.array([L, 0.5 * L, L])
    rho = 0.1 * L
    phis = np.radians(np.linspace(170.0, 280.0, 241))  # 180: on the top face, 270: on the side
    grads, gaps, facet_normals = [], [], []
    for phi in phis:
        x = mesh.nodes.copy()
        x[s] = edge + rho * np.array([np.cos(phi), 0.0, np.sin(phi)])
        g, grad, ok = _gap(master, x, s, h=0.5 * L, slave_normal=(-1, 0, -1))
        assert ok
        grads.append(grad / np.linalg.norm(grad))
        gaps.append(g)
        nf = master.faces.shape[0]
        _, gr, _, v, _, _, _ = pk.quad_pairs(x, np.array([s], dtype=np.int64),
                                             np.array([0, nf], dtype=np.int64),
                                             np.arange(nf, dtype=np.int64), master.faces, L, 1e-3)
        facet_normals.append(gr[0, :3] if v[0] else np.full(3, np.nan))
    grads = np.array(grads)
    turn = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", grads[1:], grads[:-1]), -1, 1)))
    assert turn.max() < 3.0, turn.max()  # 241 samples over 110 deg: a smooth turn
    assert np.abs(np.diff(gaps)).max() < 0.02 * rho
    # the direction turns one way only, from mostly +z to mostly +x (the blend rounds the edge
    # over about h, so the ends of a sweep at 0.1 L from it are not yet the face normals)
    ang = np.degrees(np.arctan2(grads[:, 0], grads[:, 2]))
    assert np.all(np.diff(ang) > 0) and ang[0] < 30.0 and ang[-1] > 60.0, (ang[0], ang[-1])
    assert np.abs(grads[:, 1]).max() < 1e-3
    assert min(gaps) < -0.5 * rho  # the sweep really goes inside
    fn = np.array(facet_normals)
    both = ~np.isnan(fn[1:, 0]) & ~np.isnan(fn[:-1, 0])
    fturn = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", fn[1:][both], fn[:-1][both]), -1, 1)))
    assert fturn.max() > 80.0  # the facet projection jumps by the edge angle


def test_normals_refresh_after_convergence_and_bad_values():
    mesh, ea, eb = two_blocks()
    a = QuadSurface.from_mesh(mesh, elements=ea, name="A")
    b = QuadSurface.from_mesh(mesh, elements=eb, name="B")
    term = DeformableContact(a, b, two_pass=False, bulk_modulus=K, shear_modulus=MU,
                             smooth_master=True, normal_tolerance=0.01)
    x0 = mesh.nodes.copy()
    term.begin_step(x0, 0.0)
    assert term.augment(x0, 0.0) is False  # nothing has turned
    # bend the master (B): its normals turn by more than the tolerance -> Newton again, once
    xb = x0.copy()
    xb[b.nodes, 2] += 0.05 * (xb[b.nodes, 0] - xb[b.nodes, 0].mean())
    assert term.augment(xb, 0.0) is True and term.n_normal_updates == 1
    # the log names the master node whose normal turned most
    assert "master normals turned by up to" in term.last_update
    assert int(term.last_update.split("(node ")[1].rstrip(")")) in b.nodes
    assert term.augment(xb, 0.0) is False
    term.evaluate(xb, 0.0)  # the summary is of the last evaluated state
    assert term.step_summary()["normal_updates"] == 1
    # at most normal_max_updates refreshes per step; the angle left is reported
    term.normal_max_updates = 1
    xc = xb.copy()
    xc[b.nodes, 2] -= 0.1 * (xb[b.nodes, 0] - xb[b.nodes, 0].mean())
    assert term.augment(xc, 0.0) is False
    term.evaluate(xc, 0.0)
    lag = term.step_summary()["max_normal_lag"]
    assert lag > 0.01
    term.begin_step(xc, 0.0)  # a new step takes the normals afresh and may refresh again
    assert term.step_summary()["normal_updates"] == 0
    for kw in ({"smoothing_radius": -1.0}, {"normal_tolerance": 0.0}, {"normal_max_updates": -1}):
        with pytest.raises(ParameterError):
            DeformableContact(a, b, bulk_modulus=K, smooth_master=True, **kw)


def test_frames_refresh_when_their_curvatures_move_the_contact():
    """A master bent into a shallow trough: its normals turn by less than the normal tolerance,
    but the held (flat) curvatures put the contact by more than the AL tolerance off where the
    current frames put it; augment then refreshes the frames (and only with an AL tolerance,
    which is the measure), and the step summary reports the shift left."""
    mesh, ea, eb = two_blocks()
    a = QuadSurface.from_mesh(mesh, elements=ea, name="A")
    b = QuadSurface.from_mesh(mesh, elements=eb, name="B")
    x0 = mesh.nodes.copy()
    xb = x0.copy()
    xm = xb[b.nodes, 0].mean()
    xb[b.nodes, 2] += 12.5 * (xb[b.nodes, 0] - xm) ** 2  # curvature 25 1/m, 0.2 mm at B's sides

    def term_(tol):
        # al_max_iter 0: no multiplier update, so only the frames can ask for another solve
        t = DeformableContact(a, b, two_pass=False, bulk_modulus=K, shear_modulus=MU, smooth_master=True,
                              normal_tolerance=0.5, al_tolerance=tol, al_max_iter=0)
        t.begin_step(x0, 0.0)
        return t

    held = term_(None)
    assert held.augment(xb, 0.0) is False  # the normals alone: turned by ~0.1 rad < 0.5
    held.evaluate(xb, 0.0)
    shift = held.step_summary()["max_frame_shift"]
    assert shift > 1e-5, shift
    fresh = term_(1e-5)
    assert fresh.augment(xb, 0.0) is True and "moved the contact" in fresh.last_update
    assert fresh.augment(xb, 0.0) is False  # the frames are now those of xb
    fresh.evaluate(xb, 0.0)
    assert fresh.step_summary()["max_frame_shift"] < 1e-3 * shift
    # a shift below the tolerance leaves the frames held
    assert term_(10.0 * shift).augment(xb, 0.0) is False


def _stacked_blocks():
    a = box_mesh(3, 3, 3, (L, L, L))
    b = box_mesh(2, 2, 2, (0.8 * L, 0.8 * L, L), origin=(0.1 * L, 0.1 * L, L))
    mesh = HexMesh(nodes=np.vstack([a.nodes, b.nodes]), cells=np.vstack([a.cells, b.cells + a.n_nodes]))
    sa = QuadSurface.from_mesh(mesh, elements=np.arange(a.n_elements), name="A")
    sb = QuadSurface.from_mesh(mesh, elements=a.n_elements + np.arange(b.n_elements), name="B")
    return mesh, a, b, sa, sb


def test_block_pressed_and_slid_over_the_masters_edge():
    """B pressed 0.2 mm into A (the master), then slid 2 mm along x so that part of it passes
    over A's edge at x = L: every step converges, penetration stays bounded by the AL
    tolerance, forces stay equal and opposite and the contact force balances B's support."""
    mesh, a, b, sa, sb = _stacked_blocks()
    delta = 2e-4
    a_bot = np.flatnonzero(mesh.nodes[:, 2] == 0.0)
    b_top = a.n_nodes + b.node_sets["zmax"]
    term = DeformableContact(sb, sa, two_pass=False, bulk_modulus=K, shear_modulus=MU,
                             al_tolerance=2e-2 * delta, smooth_master=True)
    model = Model(mesh, {"nh": NeoHookean(mu=MU, bulk_modulus=3 * MU)})

    def b_u(t):
        return np.array([0.002 * max(t - 1, 0), 0.0, -delta * min(t, 1)])

    pb = Problem(model, dirichlet=[Dirichlet(a_bot, "xyz", 0.0, name="a_bot"),
                                   Dirichlet(b_top, "xyz", b_u, name="b_top")], terms=[term])
    forces = {}

    class _Forces:
        # taken when each step is emitted: the master normals are those of that step's solve
        def on_step(self, r, solver):
            forces[r.index] = -term.evaluate(mesh.nodes + r.u, r.time)[1].reshape(-1, 3)

    res = solve(pb, [Step(1.0, dt=0.5), Step(2.0, dt=0.1, dt_max=0.1)], QUIET,
                callbacks=[_Forces()])
    assert abs(res[-1].time - 2.0) < 1e-12
    for r in res[1:]:
        assert r.term_summary["max_penetration"] <= 2e-2 * delta * 1.0001
        f = forces[r.index]
        fa, fb = f[: a.n_nodes].sum(axis=0), f[a.n_nodes:].sum(axis=0)
        assert np.linalg.norm(fa + fb) <= 1e-8 * np.linalg.norm(fa)
        np.testing.assert_allclose(fb, -r.reactions["b_top"], rtol=1e-6, atol=1e-6 * abs(fb[2]))
    x = mesh.nodes + res[-1].u
    assert x[a.n_nodes + b.node_sets["zmax"], 0].max() > L  # really over the edge
