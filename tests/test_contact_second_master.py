"""``DeformableContact(second_master=...)``: the slave muscle's surface that the symmetric pass
uses as its master may hold more facets than the slave surface (the facets next to a region
left out of contact). Checked on two pressed blocks: the first pass is bitwise unchanged, the
second sees the extra facets (a master node pressed into them is pushed out only with them), the
derivatives are exact (finite differences) and the forces equal and opposite; a second master
that lacks a slave facet is refused."""

from __future__ import annotations

import numpy as np
import pytest

from femuscle.contact.surfaces import QuadSurface
from femuscle.contact.term import DeformableContact
from femuscle.errors import ContactError

from test_contact_common import fd_check, perturb, two_blocks

L = 0.01  # m
K, MU = 1.0e6, 1.0e4  # Pa


def _surfaces():
    """Block A (3^3 elements) under block B (2^3), B's bottom 2 % of L inside A. A's whole
    surface, and A's surface without the facets that touch A's top-face nodes under B's middle
    (as if those nodes belonged to an excluded region)."""
    mesh, ea, eb = two_blocks()
    whole = QuadSurface.from_mesh(mesh, elements=ea, name="A")
    b = QuadSurface.from_mesh(mesh, elements=eb, name="B")
    top = whole.nodes[np.isclose(mesh.nodes[whole.nodes, 2], L)]
    xy = mesh.nodes[top, :2]
    centre = np.array([0.13 * L + 0.4 * L, 0.07 * L + 0.4 * L])  # B's footprint's middle
    cut = top[np.linalg.norm(xy - centre, axis=1) < 0.3 * L]
    assert cut.size >= 1
    keep = ~np.isin(whole.faces, cut).any(axis=1)
    thin = whole.subset(keep)
    return mesh, whole, thin, b, cut


def _term(thin, b, second=None, smooth=False):
    return DeformableContact(thin, b, two_pass=True, bulk_modulus=K, shear_modulus=MU, smooth_master=smooth,
                             second_master=second)


@pytest.mark.parametrize("smooth", [False, True])
def test_first_pass_unchanged_second_pass_sees_the_extra_facets(smooth):
    mesh, whole, thin, b, cut = _surfaces()
    x = mesh.nodes.copy()
    plain, wide = _term(thin, b, smooth=smooth), _term(thin, b, whole, smooth=smooth)
    for t in (plain, wide):
        t.begin_step(x, 0.0)
    # pass 0 (A's nodes against B) is the same: slaves and penalties bitwise
    assert np.array_equal(plain.passes[0].slave, wide.passes[0].slave)
    assert np.array_equal(plain.passes[0].eps, wide.passes[0].eps)
    assert not np.isin(wide.passes[0].slave, cut).any()
    # pass 1: B's bottom nodes are 0.02 L inside A; those over the cut-out facets have no master
    # facet without them
    gaps = []
    for t in (plain, wide):
        t.evaluate(x, 0.0)
        gaps.append(np.asarray(t.point_data(x)["contact_gap"]))
    bottom = b.nodes[np.isclose(mesh.nodes[b.nodes, 2], 0.98 * L)]
    # within a third of L (A's element) of a cut node in x and y: over the four facets round it,
    # all of them cut out
    cheb = np.abs(mesh.nodes[bottom, None, :2] - mesh.nodes[None, cut, :2]).max(axis=2)
    over_cut = bottom[cheb.min(axis=1) < 0.3 * L]
    assert over_cut.size >= 1
    g_plain, g_wide = gaps[0][over_cut], gaps[1][over_cut]
    if not smooth:
        # without the extra facets they find some other facet of A (its sides, 0.07 L away for
        # the outer ones) and are pushed out the wrong way, or none
        assert np.all(np.isnan(g_plain) | (np.abs(g_plain + 0.02 * L) > 1e-3 * L))
        np.testing.assert_allclose(g_wide, -0.02 * L, rtol=1e-6)  # the flat top face, 0.02 L deep
    else:
        # the blend of a 3 x 3 x 3 box's vertex quadrics is no plane (its corner vertices'
        # normals are averages): only that the extra vertices change these nodes' gaps
        assert np.all(np.abs(np.nan_to_num(g_wide - g_plain, nan=1.0)) > 1e-3 * L)
        # ... and here without them no pair is active at all
        e_plain, _, _ = plain.evaluate(x, 0.0)
        e_wide, _, _ = wide.evaluate(x, 0.0)
        assert e_plain == 0.0 < e_wide


@pytest.mark.parametrize("smooth", [False, True])
def test_second_master_derivatives_and_forces(smooth):
    mesh, whole, thin, b, _ = _surfaces()
    x = perturb(mesh.nodes, 0.004 * L, seed=5)
    term = _term(thin, b, whole, smooth=smooth)
    term.begin_step(x, 0.0)
    e, _, k = term.evaluate(x, 0.0)
    assert e > 0 and k is not None
    err_r, err_k, r0, _ = fd_check(term, x, 0.0, h=1e-9)
    assert err_r < 1e-6 and err_k < 1e-6, (err_r, err_k)
    f = r0.reshape(-1, 3)
    fa, fb = f[whole.nodes].sum(axis=0), f[b.nodes].sum(axis=0)
    assert np.linalg.norm(fa) > 0 and np.linalg.norm(fa + fb) <= 1e-10 * np.linalg.norm(fa)
    # the force the slave body receives counts the nodes only the extra facets carry
    np.testing.assert_allclose(term.contact_force(x, 0.0, whole.nodes), -fa, rtol=1e-12)
    s = term._compute_summary(x, 0.0)
    np.testing.assert_allclose([s["force_x"], s["force_y"], s["force_z"]], -fa, rtol=1e-12, atol=1e-14)


def test_second_master_must_hold_the_slave_facets():
    mesh, whole, thin, b, _ = _surfaces()
    with pytest.raises(ContactError, match="second_master must hold every facet of the slave surface"):
        _term(whole, b, thin)
    with pytest.raises(ContactError, match="share"):
        DeformableContact(thin, b, bulk_modulus=K, second_master=QuadSurface(
            faces=np.vstack([whole.faces, b.faces[:1]]), elements=np.concatenate([whole.elements, b.elements[:1]]),
            ref_nodes=whole.ref_nodes, cells=whole.cells, name="A"))
