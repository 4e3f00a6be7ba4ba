"""FEBio export of knee cases: bones as rigid tri3 shell bodies with prescribed motion, attachments
as rigid node sets, contact pairs; structural check of the written XML, export -> import of the
coarse knee model (not solved: too expensive, and the knee runs do not converge yet), and
export -> import -> run against the direct run on a small synthetic problem with a rigid body,
an attachment and contact."""

from __future__ import annotations

import math
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from femuscle.case import load_case
from femuscle.cli import main
from femuscle.errors import CaseError
from femuscle.contact import QuadSurface, RigidContact, RigidTriSurface
from femuscle.io import load_results
from femuscle.io.febio import read_febio, run_febio
from femuscle.io.febio_export import RigidBodyExport, contact_export, febio_rigid_motion, knee_export_data, write_febio
from femuscle.materials import NeoHookeanCoupled
from femuscle.mesh.box import box_mesh
from femuscle.model import Model
from femuscle.solve.newton import SolverSettings, solve
from femuscle.solve.problem import Dirichlet, Problem, Step
from test_febio_export import structural_problems

ROOT = Path(__file__).resolve().parents[1]
CASE = ROOT / "cases" / "rf_vi_knee_coarse.toml"


def _rz(a: float) -> np.ndarray:
    return np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])


def test_febio_motion_convention_closed_form():
    """A rotation by theta about axis n through a pivot p plus a translation s: in FEBio's
    convention about a centre c, d = (R - I)(c - p) + s and xi = theta n, also past 180 deg
    (where a plain log of R would flip the axis)."""
    n = np.array([1.0, 2.0, 2.0]) / 3.0
    p, c, s = np.array([0.1, -0.2, 0.05]), np.array([0.03, 0.4, -0.1]), np.array([1e-3, -2e-3, 5e-4])
    times = np.linspace(0.0, 1.0, 41)

    def motion(t):
        r = Rotation.from_rotvec(1.5 * math.pi * t * n).as_matrix()
        return r, p - r @ p + s * t

    d, xi = febio_rigid_motion(motion, c, times)
    for k, t in enumerate(times):
        r = Rotation.from_rotvec(1.5 * math.pi * t * n).as_matrix()
        np.testing.assert_allclose(d[k], (r - np.eye(3)) @ (c - p) + s * t, rtol=0, atol=1e-15)
        np.testing.assert_allclose(xi[k], 1.5 * math.pi * t * n, rtol=0, atol=1e-12)


# -- the coarse knee case -------------------------------------------------------------------------
@pytest.fixture(scope="module")
def knee(tmp_path_factory):
    feb = tmp_path_factory.mktemp("knee") / "knee.feb"
    # the case's matrix continuation of step 0 has no FEBio counterpart: said, not silently dropped
    with pytest.warns(UserWarning, match="matrix_continuation = 100 is not exported"):
        assert main(["export", str(CASE), "--format", "febio", "--out", str(feb)]) == 0
    kp, bodies, contacts, times = knee_export_data(load_case(CASE))
    return feb, kp, bodies, contacts, times, read_febio(feb)


def test_export_refuses_keep_border_facets(tmp_path):
    """A second pass with its own master surface has no FEBio counterpart: a CaseError naming the
    key, and nothing written."""
    text = CASE.read_text()
    assert text.count('exclude_regions = ["tendon"]') == 1
    case = tmp_path / "c.toml"
    case.write_text(text.replace('exclude_regions = ["tendon"]', 'exclude_regions = ["tendon"]\nkeep_border_facets = true'))
    feb = tmp_path / "k.feb"
    with pytest.raises(CaseError, match="keep_border_facets"), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        knee_export_data(load_case(case))
    with pytest.warns(UserWarning, match="matrix_continuation = 100 is not exported"):
        assert main(["export", str(case), "--format", "febio", "--out", str(feb)]) == 2
    assert not feb.exists()


def test_export_refuses_volume_tolerance(tmp_path):
    """The volume multipliers have no FEBio counterpart in the export: a CaseError naming the key."""
    text = CASE.read_text()
    case = tmp_path / "c.toml"
    case.write_text(text.replace("[knee]", "volume_tolerance = 0.01\n[knee]", 1))
    with pytest.raises(CaseError, match="volume_tolerance: the volume multipliers"):
        knee_export_data(load_case(case))


def test_knee_export_xml_structure(knee):
    feb, kp, bodies, contacts, times, _ = knee
    assert structural_problems(feb) == []
    root = ET.parse(feb).getroot()
    n_bone_nodes = sum(3 if b.vertices is None else b.vertices.shape[0] for b in kp.bodies.values())
    assert len(list(root.iter("node"))) == kp.mesh.n_nodes + n_bone_nodes
    parts = {p.get("name"): p for p in root.iter("Elements")}
    hexes = [p for p in parts.values() if p.get("type") == "hex8"]
    shells = [p for p in parts.values() if p.get("type") == "tri3"]
    assert sum(len(p) for p in hexes) == kp.mesh.n_elements == 800
    # one rigid body (material, tri3 part, shell domain) per bone, plus the pelvis (marker triangle)
    rigid = {m.get("name") for m in root.iter("material") if m.get("type") == "rigid body"}
    assert rigid == {"femur", "patella", "tibia", "pelvis"}
    shell_dom = {d.get("name"): d.get("mat") for d in root.iter("ShellDomain")}
    assert sorted(shell_dom.values()) == sorted(rigid) and len(shells) == 4
    for p in shells:
        b = kp.bodies[shell_dom[p.get("name")]]
        assert len(p) == (1 if b.triangles is None else b.triangles.shape[0])
    # the three material regions of each muscle, with the right FEBio material
    types = {m.get("name"): m.get("type") for m in root.iter("material")}
    for muscle in ("rectus_femoris", "vastus_intermedius"):
        assert types[f"{muscle}.muscle"] == "muscle material"
        assert types[f"{muscle}.aponeurosis"] == types[f"{muscle}.tendon"] == "tendon material"
    solid = {d.get("mat") for d in root.iter("SolidDomain")}
    assert solid == set(kp.model.material_names)
    assert sum(len(e) for e in root.iter("ElementData")) == 800
    # attachments: node sets connected to their bodies
    rbc = {b.get("node_set"): b.findtext("rb") for b in root.iter("bc") if b.get("type") == "rigid"}
    assert rbc == {label: body for label, (_, body) in kp.attachment_labels.items()}
    # one per contact pair of the case (muscle-femur, muscle-patella, RF-VI)
    assert [c.get("type") for c in root.iter("contact")] == ["sliding-elastic"] * len(kp.case.contact) == \
        ["sliding-elastic"] * 5
    # femur fixed in all six dofs; patella and tibia prescribed in all six
    fixed = {r.findtext("rb"): {c.tag for c in r if c.text == "1"} for r in root.iter("rigid_bc")
             if r.get("type") == "rigid_fixed"}
    assert fixed["femur"] == {"Rx_dof", "Ry_dof", "Rz_dof", "Ru_dof", "Rv_dof", "Rw_dof"}
    rot = {(r.findtext("rb"), r.findtext("dof")) for r in root.iter("rigid_bc") if r.get("type") == "rigid_rotation"}
    assert {("patella", "Rw"), ("tibia", "Ru"), ("tibia", "Rv"), ("tibia", "Rw")} <= rot
    # must points: the step ends of the case (t = 1: end of the activation ramp; t = 101: 100 deg)
    must = root.find("Control/time_stepper/dtmax").get("lc")
    lc = next(c for c in root.iter("load_controller") if c.get("id") == must)
    assert [float(p.text.split(",")[0]) for p in lc.iter("pt")] == [0.0, 1.0, 101.0]


def test_knee_export_reimports_the_same_model(knee):
    feb, kp, bodies, contacts, times, (m2, p2, s2, info) = knee
    model = kp.model
    node = info.node_ids - 1  # exported node ids are index + 1
    np.testing.assert_array_equal(m2.mesh.nodes, model.mesh.nodes[node])
    exported_order = np.concatenate([np.flatnonzero(model.mat_of_elem == i) for i in range(len(model.materials))])
    orig = exported_order[info.element_ids - 1]
    np.testing.assert_array_equal(node[m2.mesh.cells], model.mesh.cells[orig])
    # fibres per element (the element mean of the Gauss-point directions is what is written)
    f = model.fibres[orig].mean(axis=1)
    np.testing.assert_allclose(m2.fibres[:, 0, :], f / np.linalg.norm(f, axis=1, keepdims=True), rtol=0, atol=1e-14)
    # materials and parameters per element
    assert [m2.material_names[i] for i in m2.mat_of_elem] == [model.material_names[model.mat_of_elem[e]] for e in orig]
    for name, mat in zip(model.material_names, model.materials):
        a = m2.materials[m2.material_names.index(name)]
        assert type(a) is type(mat)
        np.testing.assert_allclose(a.to_array(), mat.to_array(), rtol=1e-15)
    # sets
    for name, nodes in model.mesh.node_sets.items():
        assert set(node[m2.mesh.node_sets[name]]) == set(nodes)
    for name, els in model.mesh.element_sets.items():
        assert set(orig[m2.mesh.element_sets[name]]) == set(els)
    # rigid-body motion at the sampled loads: bone surfaces (reader's pose, and FEBio's formula
    # x = c + d + exp[xi] (X - c) applied here with scipy) and the attached nodes
    for name, b in kp.bodies.items():
        rb = info.rigid_bodies[name]
        for t in times:
            if b.vertices is not None:
                np.testing.assert_allclose(rb.surface_at(t), b.surface_at(t), rtol=0, atol=1e-14)
                d = np.array([rb.dofs[k](t) for k in ("x", "y", "z")])
                r = Rotation.from_rotvec([rb.dofs[k](t) for k in ("Ru", "Rv", "Rw")]).as_matrix()
                np.testing.assert_allclose(rb.center + d + (b.vertices - rb.center) @ r.T, b.surface_at(t),
                                           rtol=0, atol=1e-14)
    for t in times:
        u1 = kp.problem.prescribed(t).reshape(-1, 3)[node]
        np.testing.assert_allclose(p2.prescribed(t).reshape(-1, 3), u1, rtol=0, atol=1e-14)
        assert np.abs(u1).max() > 0 or t <= 1.0
        mus = np.array([isinstance(model.materials[model.mat_of_elem[e]], type(model.materials[0])) for e in orig])
        np.testing.assert_allclose(p2.activation_at(t)[mus], kp.problem.activation_at(t)[orig][mus], rtol=0,
                                   atol=1e-15)
    assert p2.activation_at(1.0).max() == pytest.approx(kp.case.activation)
    # between samples (1 deg apart) FEBio interpolates d and xi linearly: a few micrometres
    mids = 0.5 * (times[1:] + times[:-1])
    err = max(np.abs(info.rigid_bodies[n].surface_at(t) - kp.bodies[n].surface_at(t)).max()
              for n in ("patella", "tibia") for t in mids)
    assert 1e-7 < err < 2e-5
    # contact: same pairs, the written (area-weighted mean) traction penalty, AL and search settings
    assert [type(t).__name__ for t in p2.terms] == [type(t).__name__ for t in kp.contact_terms]
    for t2, t1, c in zip(p2.terms, kp.contact_terms, contacts):
        assert len(t2.passes) == len(t1.passes)
        for ps2, ps1 in zip(t2.passes, t1.passes):
            np.testing.assert_array_equal(np.sort(node[ps2.slave]), ps1.slave)
            np.testing.assert_allclose(ps2.eps / ps2.area, c.penalty, rtol=1e-12)
        assert t2.al_tolerance == t1.al_tolerance and t2.search_radius == t1.search_radius
    # load steps: activation ramp to t = 1, flexion to t = 1 + 100 deg, with the case's largest increments
    assert [s.end_time for s in s2] == [s.end_time for s in kp.steps]
    assert [s.dt_max for s in s2] == [s.dt_max for s in kp.steps]


# -- small synthetic problem: export -> import -> run = direct run --------------------------------
def _grid_triangles(n: int, x0: float, x1: float, z: float) -> tuple[np.ndarray, np.ndarray]:
    """A flat square (x0..x1)^2 at height z, n x n squares, two triangles each, normal +z."""
    g = np.linspace(x0, x1, n + 1)
    xx, yy = np.meshgrid(g, g, indexing="ij")
    v = np.column_stack([xx.ravel(), yy.ravel(), np.full(xx.size, z)])
    i = np.arange(n)[:, None] * (n + 1) + np.arange(n)[None, :]
    a, b, c, d = i.ravel(), i.ravel() + n + 1, i.ravel() + n + 2, i.ravel() + 1
    return v, np.vstack([np.column_stack([a, b, c]), np.column_stack([a, c, d])])


L, E, NU = 0.01, 1e4, 0.3
LIFT, RISE = 8e-4, 3e-4


def _synthetic(tmp_path, contact_type: str = "sliding-elastic"):
    """A block (4^3 hexes) whose top follows a rigid cap that twists 10 deg about z and rises,
    pressed by a triangulated rigid plate that rises from below (penalty contact with AL)."""
    mesh = box_mesh(4, 4, 4, (L, L, L))
    mat = NeoHookeanCoupled.from_young(E, NU)
    model = Model(mesh, {"block": mat}, formulation="full")
    pivot, ang = np.array([L / 2, L / 2, L]), math.radians(10.0)

    def cap_motion(t):
        r = _rz(ang * t)
        return r, pivot - r @ pivot + np.array([0.0, 0.0, RISE * t])

    def plate_motion(t):
        return np.eye(3), np.array([0.0, 0.0, LIFT * t])

    top = mesh.node_sets["zmax"]
    cap_v, cap_t = _grid_triangles(2, 0.0, L, L + 2e-3)
    plate_v, plate_t = _grid_triangles(6, -0.5 * L, 1.5 * L, 0.0)
    cap = RigidBodyExport("cap", cap_v, cap_t, cap_motion, center=pivot, node_sets={"top": top})
    plate = RigidBodyExport("plate", plate_v, plate_t, plate_motion)
    x0 = mesh.nodes[top]
    attach = Dirichlet(top, "xyz", lambda t: x0 @ (cap_motion(t)[0] - np.eye(3)).T + cap_motion(t)[1], name="top")
    plate_surface = RigidTriSurface(plate_v, plate_t, motion=plate_motion, name="plate")
    term = RigidContact(QuadSurface.from_mesh(mesh), plate_surface,
                        bulk_modulus=mat.lam + 2 * mat.mu / 3, shear_modulus=mat.mu, penalty_scale=0.5,
                        al_tolerance=1e-6, name="block/plate")
    pb = Problem(model, dirichlet=[attach], terms=[term])
    steps = [Step(1.0, dt=0.25, dt_max=0.25)]
    feb = write_febio(tmp_path / f"synthetic_{contact_type}.feb", model, pb, steps, rigid_bodies=[cap, plate],
                      contacts=[contact_export(term, [cap, plate])], contact_type=contact_type)
    return mesh, pb, steps, term, feb


def test_synthetic_rigid_bodies_export_import_run_equals_direct(tmp_path):
    mesh, pb, steps, term, feb = _synthetic(tmp_path)
    lift, rise = LIFT, RISE
    top = mesh.node_sets["zmax"]
    assert structural_problems(feb) == []
    direct = solve(pb, steps, SolverSettings(progress=False))
    assert run_febio(feb, tmp_path / "out", quiet=True) == 0
    res = load_results(tmp_path / "out")
    np.testing.assert_allclose(res.times, [r.time for r in direct])
    u = res.steps[-1].point_data["displacement"]
    ud = direct[-1].u
    np.testing.assert_allclose(u, ud, rtol=0, atol=1e-9 * np.abs(ud).max())
    # it twisted, and the plate pushed the bottom up by about the lift less the top's rise
    bottom = mesh.node_sets["zmin"]
    assert np.abs(ud[top, :2]).max() > 5e-4 and ud[bottom, 2].min() > 0.9 * lift
    # forces: on the attached top (node-set reaction, and the cap's total) and the plate's contact force
    ft = direct[-1].reactions["top"]
    np.testing.assert_allclose(res.reaction("top")[1][-1], ft, rtol=0, atol=1e-7 * np.linalg.norm(ft))
    np.testing.assert_allclose(res.reaction("rigid:cap")[1][-1], ft, rtol=0, atol=1e-7 * np.linalg.norm(ft))
    fc = term.contact_force(mesh.nodes + ud, 1.0)
    # the block is compressed by about (lift - rise) / L = 5 %: an upward push of the order E L^2 0.05
    assert 0.5 < fc[2] / (E * L * L * (lift - rise) / L) < 2.0
    np.testing.assert_allclose(res.reaction("rigid:plate")[1][-1], fc, rtol=0, atol=1e-6 * np.linalg.norm(fc))


def test_reader_refuses_what_the_rigid_shell_subset_does_not_cover(tmp_path):
    """Deformable shells, other shell formulations, a rigid bc without its body, a tri3 node
    shared with a hex: refused with the element and line."""
    from femuscle.errors import FebioImportError

    *_, feb = _synthetic(tmp_path)
    text = feb.read_text()
    cases = [
        (text.replace('name="plate" type="rigid body">', 'name="plate" type="neo-Hookean"><E>1</E><v>0.3</v>'
                      '</material><material id="9" name="unused" type="rigid body">'), "deformable shells"),
        (text.replace('<ShellDomain name="part_plate" mat="plate">', '<ShellDomain name="part_plate" mat="plate" '
                      'type="elastic-shell">'), "only rigid shells"),
        (text.replace("<rb>cap</rb></bc>", "</bc>"), "exactly one <rb>"),
        (text.replace('<elem id="65">', '<elem id="65">1,', 1), "needs 3 nodes"),
        (text.replace('<elem id="65">126,', '<elem id="65">1,', 1), "also a node of a deformable element"),
    ]
    for k, (bad, msg) in enumerate(cases):
        assert bad != text
        f = tmp_path / f"bad{k}.feb"
        f.write_text(bad)
        with pytest.raises(FebioImportError, match="line [0-9]+") as exc:
            read_febio(f)
        assert msg in str(exc.value)


def test_node_on_facet_export_reads_back_without_the_mapping_warning(tmp_path):
    mesh, pb, steps, term, feb = _synthetic(tmp_path, "sliding-node-on-facet")
    assert structural_problems(feb) == []
    m2, p2, s2, info = read_febio(feb)
    assert not any("formulation differs" in w for w in info.warnings)
    assert not any("no effect" in w for w in info.warnings if "contact" in w)
    ps = p2.terms[0].passes[0]
    # the exported penalty is the area-weighted mean of femuscle's; on this uniform mesh every
    # facet has the same K_n A / V, so the two agree node by node
    np.testing.assert_allclose(ps.eps, term.passes[0].eps, rtol=1e-12)
    assert p2.terms[0].al_tolerance == term.al_tolerance and p2.terms[0].al_max_iter == term.al_max_iter
