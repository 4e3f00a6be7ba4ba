"""``DeformableContact(boundary_cut=...)``: a smoothed master with an open boundary (the hole a
region left out of contact leaves) stops pressing slave nodes that lie past the boundary.

Without the cut each master vertex's quadric counts within the smoothing radius h of the vertex,
so near an open boundary the blended surface reaches up to h past it ("phantom" contact, traced
on the knee case's RF tendon hole, docs/knee_notebook.md). Checked on a flat sheet (the top face of a
one-element-thick box, 3 x 6 elements, an open surface) with a small box pressed 5 % of L into it
across its edge x = L: its bottom nodes at x = 1.4 L lie 0.4 L past the sheet. The boundary frames
are the sheet's outward in-plane normal; the nodes past the edge are pressed without the cut and
free with it, the nodes over the sheet keep their gaps bitwise; the derivatives are exact where
the cut is partial; a closed master is not changed at all."""

from __future__ import annotations

import numpy as np
import pytest

from femuscle.contact.surfaces import QuadSurface
from femuscle.contact.term import DeformableContact
from femuscle.errors import ParameterError
from femuscle.mesh.box import box_mesh
from femuscle.mesh.hexmesh import HexMesh

from test_contact_common import fd_check, perturb

L = 0.01  # m
DEPTH = 0.05  # of L


def _sheet_and_block():
    a = box_mesh(3, 6, 1, (L, 2 * L, L))
    b = box_mesh(2, 2, 2, (0.8 * L, 0.6 * L, L), origin=(0.6 * L, 0.7 * L, L * (1 - DEPTH)))
    mesh = HexMesh(nodes=np.vstack([a.nodes, b.nodes]), cells=np.vstack([a.cells, b.cells + a.n_nodes]))
    ea, eb = np.arange(a.n_elements), a.n_elements + np.arange(b.n_elements)
    whole = QuadSurface.from_mesh(mesh, elements=ea, name="A")
    sheet = whole.subset(np.isclose(mesh.nodes[whole.faces, 2], L).all(axis=1))
    block = QuadSurface.from_mesh(mesh, elements=eb, name="B")
    bottom = block.nodes[np.isclose(mesh.nodes[block.nodes, 2], L * (1 - DEPTH))]
    return mesh, whole, sheet, block, bottom


def _term(slave, master, cut):
    # h = 1.2 L: the vertices one and two rows in from the edge reach past it too
    return DeformableContact(slave, master, two_pass=False, bulk_modulus=1e6, shear_modulus=1e4,
                             smooth_master=True, smoothing_radius=1.2 * L, boundary_cut=cut)


def _started(slave, master, cut, x):
    """The pair of :func:`_term`, its step begun (frames taken) at positions x."""
    t = _term(slave, master, cut)
    t.begin_step(x, 0.0)
    return t


def test_boundary_frames_of_an_open_sheet():
    mesh, whole, sheet, _, _ = _sheet_and_block()
    x = mesh.nodes
    vn, _ = sheet.vertex_frames(x)
    m, d = sheet.boundary_frames(x, vn, 1.2 * L)
    X = x[sheet.nodes]
    edge = np.isclose(X[:, 0], L) & (X[:, 1] > 0.1 * L) & (X[:, 1] < 1.9 * L)
    np.testing.assert_allclose(m[edge], np.tile([1.0, 0.0, 0.0], (edge.sum(), 1)), atol=1e-12)
    np.testing.assert_allclose(d[edge], 0.0, atol=1e-15)
    # one row in, away from the other edges: the same direction, the row spacing L / 3 away
    row = np.isclose(X[:, 0], 2 * L / 3) & (X[:, 1] > 0.6 * L) & (X[:, 1] < 1.4 * L)
    assert row.sum() >= 2
    np.testing.assert_allclose(m[row], np.tile([1.0, 0.0, 0.0], (row.sum(), 1)), atol=1e-12)
    np.testing.assert_allclose(d[row], L / 3, rtol=1e-12)
    # every frame is in the sheet's plane; a closed surface has none
    assert np.allclose(m[:, 2], 0.0)
    mc, dc = whole.boundary_frames(x, whole.vertex_frames(x)[0], 1.2 * L)
    assert not mc.any() and not dc.any()


def test_nodes_past_the_boundary_are_pressed_only_without_the_cut():
    mesh, _, sheet, block, bottom = _sheet_and_block()
    x = mesh.nodes.copy()
    gaps = {}
    for cut in (None, 0.2 * L):
        t = _started(block, sheet, cut, x)
        t.evaluate(x, 0.0)
        gaps[cut] = np.asarray(t.point_data(x)["contact_gap"])[bottom]
    past = np.isclose(x[bottom, 0], 1.4 * L)
    over = x[bottom, 0] <= L + 1e-12
    assert past.sum() == 3 and over.sum() == 6
    # without the cut the sheet's plane is extended 0.4 L past its edge: those nodes are "inside"
    np.testing.assert_allclose(gaps[None][past], -DEPTH * L, rtol=1e-9)
    # with it they are out of contact; over the sheet nothing changes
    assert np.all(gaps[0.2 * L][past] > 0.0)
    assert np.array_equal(gaps[None][over], gaps[0.2 * L][over])
    np.testing.assert_allclose(gaps[0.2 * L][over], -DEPTH * L, rtol=1e-9)


def test_derivatives_are_exact_where_the_cut_is_partial():
    """b_cut = 0.8 L: the nodes 0.4 L past the edge have their weights halved (psi = 1/2), which
    at a perturbed state changes the energy; residual and tangent against central differences."""
    mesh, _, sheet, block, _ = _sheet_and_block()
    x = perturb(mesh.nodes, 0.004 * L, seed=5)
    energies = []
    for cut in (None, 0.8 * L):
        t = _started(block, sheet, cut, x)
        e, _, k = t.evaluate(x, 0.0)
        assert e > 0.0 and k is not None
        energies.append(e)
        err_r, err_k, _, _ = fd_check(t, x, 0.0, h=1e-9)
        assert err_r < 1e-6 and err_k < 1e-6, (cut, err_r, err_k)
    assert abs(energies[1] - energies[0]) > 1e-3 * energies[0]


def test_a_closed_master_is_unchanged_and_bad_cuts_are_refused():
    mesh, whole, _, block, _ = _sheet_and_block()
    x = perturb(mesh.nodes, 0.004 * L, seed=2)
    out = []
    for cut in (None, 0.2 * L):
        out.append(_started(block, whole, cut, x).evaluate(x, 0.0))
    assert out[0][0] == out[1][0] > 0.0
    assert np.array_equal(out[0][1], out[1][1])
    assert np.array_equal(out[0][2].toarray(), out[1][2].toarray())
    with pytest.raises(ParameterError, match="boundary_cut"):
        _term(block, whole, -1e-3)
    with pytest.raises(ParameterError, match="smoothed master only"):
        DeformableContact(block, whole, two_pass=False, bulk_modulus=1e6, boundary_cut=1e-3)


def test_the_outside_check_finds_the_nodes_pressed_past_the_boundary():
    """``femuscle.contact.overlap.contact_outside``, the outputs' check for contact where nothing
    touches: without the cut the three bottom nodes 0.4 L = 4 mm past the sheet's edge are
    pressed while 4 mm outside box A's closed surface, and carry their share of the force (their
    residuals); with the
    cut nothing pressed lies outside. The forces add up to the term's own contact force (flat
    sheet: every pair's force is along z)."""
    from femuscle.contact.overlap import PairOverlap, boundary_triangles, contact_outside

    mesh, _, sheet, block, bottom = _sheet_and_block()
    x = mesh.nodes.copy()
    tri_a = boundary_triangles(mesh, np.arange(18))
    found, on_past = {}, {}
    past = bottom[np.isclose(x[bottom, 0], 1.4 * L)]
    for cut in (None, 0.2 * L):
        t = _started(block, sheet, cut, x)
        _, res, _ = t.evaluate(x, 0.0)
        on_past[cut] = float(np.abs(res.reshape(-1, 3)[past, 2]).sum())  # the force on those nodes
        check = PairOverlap("B/A", t.passes[0].slave, tri_a, term=t, pass_index=0)
        r = contact_outside([check], x, 0.0)["B/A"]
        fz = abs(t.contact_force(x, 0.0, block.nodes)[2])
        assert r["force_n"] == pytest.approx(fz, rel=1e-9) and fz > 0.0
        found[cut] = r
    r = found[None]
    assert r["max_outside_m"] == pytest.approx(0.4 * L, rel=1e-9) and r["node"] in past
    assert r["outside_force_n"] == pytest.approx(on_past[None], rel=1e-9)
    assert 0.2 < r["outside_force_n"] / r["force_n"] < 0.5  # 3 of the 9 pressed nodes
    assert found[0.2 * L]["outside_force_n"] == 0.0 and found[0.2 * L]["max_outside_m"] < 1e-12
