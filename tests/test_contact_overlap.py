"""The geometric penetration check (femuscle.contact.overlap) against closed forms: the boundary
of a hex block is its box (area, volume), points inside a box lie at their distance to the
nearest face, and a check of slave nodes against a moved bone finds the deepest one."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from femuscle.contact.overlap import PairOverlap, boundary_triangles, depth_inside, max_overlap, winding_numbers
from femuscle.errors import ContactError
from femuscle.mesh.box import box_mesh
from femuscle.mesh.hexmesh import HexMesh

L = (0.03, 0.02, 0.05)  # m


def test_boundary_of_a_hex_block_is_its_box():
    mesh = box_mesh(3, 2, 4, L)
    tri = boundary_triangles(mesh)
    # 2 (3*2 + 3*4 + 2*4) boundary quads, two triangles each
    assert tri.shape == (4 * (3 * 2 + 3 * 4 + 2 * 4), 3)
    surf = trimesh.Trimesh(mesh.nodes, tri, process=False)
    assert surf.is_watertight
    assert surf.volume == pytest.approx(np.prod(L), rel=1e-12)  # positive: wound outward
    assert surf.area == pytest.approx(2 * (L[0] * L[1] + L[0] * L[2] + L[1] * L[2]), rel=1e-12)


@pytest.mark.parametrize("flip", [False, True])
def test_depth_of_points_inside_a_box(flip):
    mesh = box_mesh(2, 2, 2, L)
    tri = boundary_triangles(mesh)
    if flip:  # inward winding: the check takes the orientation from the signed volume
        tri = tri[:, ::-1]
    pts = np.array([
        [0.015, 0.010, 0.045],  # 5 mm below the top face (z = 0.05); 10 mm from the y faces
        [0.002, 0.010, 0.025],  # 2 mm inside the x = 0 face
        [0.015, 0.010, 0.025],  # the centre: 10 mm from the y faces
        [0.015, 0.010, 0.060],  # outside, above
        [-0.001, 0.010, 0.025],  # outside, beside
    ])
    d = depth_inside(pts, mesh.nodes, tri)
    np.testing.assert_allclose(d, [0.005, 0.002, 0.010, 0.0, 0.0], atol=1e-9)


def test_an_open_surface_is_refused():
    mesh = box_mesh(1, 1, 1, L)
    tri = boundary_triangles(mesh)[:-2]  # one face missing
    with pytest.raises(ContactError, match="not closed"):
        depth_inside(np.zeros((1, 3)), mesh.nodes, tri)
    with pytest.raises(ContactError, match="empty element selection"):
        boundary_triangles(mesh, np.zeros(0, dtype=np.int64))


def test_slaves_against_a_moved_bone_and_a_muscle():
    """Two blocks: the slave block's top nodes reach 3 mm into a bone box above it once the bone
    has moved down by 4 mm (1 mm gap before), and 1 mm into a muscle block beside it."""
    slave = box_mesh(2, 2, 2, (0.01, 0.01, 0.01))
    bone = box_mesh(1, 1, 1, (0.02, 0.02, 0.02), origin=(-0.005, -0.005, 0.011))
    bone_tri = boundary_triangles(bone)
    top = np.asarray(slave.node_sets["zmax"])
    check_bone = PairOverlap("slave/bone", top, bone_tri, bone="bone")
    x = slave.nodes.copy()
    assert max_overlap([check_bone], x, {"bone": bone.nodes})["slave/bone"] == (0.0, -1)
    moved = bone.nodes - [0.0, 0.0, 0.004]
    depth, node = max_overlap([check_bone], x, {"bone": moved})["slave/bone"]
    assert depth == pytest.approx(0.003, abs=1e-9) and node in top
    with pytest.raises(ContactError, match="current vertices"):
        check_bone.depths(x)
    # a muscle master over mesh nodes: a second block 1 mm into the slave's x = 0.01 face
    other = box_mesh(1, 1, 1, (0.01, 0.01, 0.01), origin=(0.009, 0.0, 0.0))
    both = HexMesh(nodes=np.vstack([x, other.nodes]), cells=np.vstack([slave.cells, other.cells + x.shape[0]]))
    xs = both.nodes
    tri = boundary_triangles(both, np.arange(slave.n_elements, both.n_elements))
    xmax = np.asarray(slave.node_sets["xmax"])
    # the slave face's corner and edge nodes lie on the other block's faces (depth 0); its
    # interior nodes 1 mm inside it
    depth, node = max_overlap([PairOverlap("slave/other", xmax, tri)], xs, {})["slave/other"]
    assert depth == pytest.approx(0.001, abs=1e-9) and node in xmax


def test_winding_numbers_of_a_distorted_block():
    """Inside/outside comes from the winding number (1 / 0), not from the sign of VTK's implicit
    distance (taken from the closest cell's normal, which was wrong for a point off a sharp corner
    of the deformed RF's boundary: docs/knee_notebook.md). On a block with non-planar boundary quads the
    winding number is 1 at interior nodes and 0 at points outside, and the depth of an inside
    point is its distance to the surface (trimesh's brute-force closest point as reference)."""
    from test_contact_common import perturb

    mesh = box_mesh(3, 3, 3, L)
    x = perturb(mesh.nodes, 0.08 * min(L), seed=7)
    tri = boundary_triangles(mesh)
    boundary = np.unique(tri)
    interior = np.setdiff1d(np.arange(mesh.n_nodes), boundary)
    outside = np.array(L) * np.array([[1.3, 0.5, 0.5], [-0.2, -0.2, -0.2], [1.2, 1.2, 1.2], [0.5, 0.5, 1.4]])
    w = winding_numbers(np.vstack([x[interior], outside]), x, tri)
    np.testing.assert_allclose(w, [1.0] * interior.size + [0.0] * len(outside), atol=1e-9)
    d = depth_inside(np.vstack([x[interior], outside]), x, tri)
    surf = trimesh.Trimesh(x, tri, process=False)
    ref = trimesh.proximity.closest_point_naive(surf, x[interior])[1]
    np.testing.assert_allclose(d[:interior.size], ref, rtol=1e-9, atol=1e-12)
    assert np.all(d[interior.size:] == 0.0)


def test_muscles_are_checked_against_the_bones_they_have_no_contact_pair_with():
    """The knee case checks each muscle also against every bone without a contact pair (the
    tibia; the femur and the patella have pairs), its attached nodes left out: a free RF surface
    node moved to a point inside the tibia (in its pose at 60 deg) is reported as deep as trimesh
    puts that point."""
    from pathlib import Path

    from femuscle.case import load_case
    from femuscle.knee.assemble import assemble_knee

    kp = assemble_knee(load_case(Path(__file__).resolve().parents[1] / "cases" / "rf_vi_knee_coarse.toml"))
    checks = {c.label: c for c in kp.overlap_checks}
    for m in ("rectus_femoris", "vastus_intermedius"):
        for bone in ("femur", "patella"):  # paired: checked as a pair
            assert f"{m}/{bone} (no contact)" not in checks and f"{m}/{bone}" in checks
        for bone in ("tibia",):
            c = checks[f"{m}/{bone} (no contact)"]
            assert c.bone == bone
            for body in kp.bodies.values():
                for nodes, _ in body.regions.values():
                    assert not np.isin(nodes, c.slave_nodes).any()
    t = 61.0  # load 61: 60 deg of flexion
    tibia = kp.bones["tibia"]
    v = tibia.surface_at(t)
    tm = trimesh.Trimesh(v, tibia.triangles, process=False)
    inner = v.mean(axis=0)
    # the naive closest point (every triangle): trimesh's indexed one needs the optional rtree
    expected = float(abs(trimesh.proximity.closest_point_naive(tm, inner[None])[1][0]))
    x = kp.mesh.nodes.copy()
    rf = checks["rectus_femoris/tibia (no contact)"]
    node = int(rf.slave_nodes[len(rf.slave_nodes) // 2])
    bones = {c.bone: kp.bones[c.bone].surface_at(t) for c in kp.overlap_checks if c.bone is not None}
    before = max_overlap(kp.overlap_checks, x, bones)["rectus_femoris/tibia (no contact)"]
    x[node] = inner
    depth, at = max_overlap(kp.overlap_checks, x, bones)["rectus_femoris/tibia (no contact)"]
    assert before[0] == 0.0 and expected > 5e-3
    assert at == node and depth == pytest.approx(expected, rel=1e-9)
