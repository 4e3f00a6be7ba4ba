"""Knee case files: the shipped cases load, bad inputs give one-line errors naming the key (exit 2)
and nothing is written over an existing results folder."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from femuscle.case import KneeCase, load_case
from femuscle.cli import main
from femuscle.errors import CaseError

ROOT = Path(__file__).resolve().parents[1]
CASES = ROOT / "cases"
RF = CASES / "rectus_femoris_coarse.toml"
SHIPPED = ["rectus_femoris", "vastus_intermedius", "rf_vi_knee", "rf_vi_knee_vi5kpa"]


def matrix_g(case_name: str, muscle: str) -> float:
    """The muscle matrix G1 = G2 (Pa) of a shipped case: the seed's 500 Pa (seed 002 eq. 2) except
    the VI of the single-VI files, changed to 5 kPa because the VI alone does not converge with
    500 Pa, and of the *_vi5kpa rf_vi files (the main job until the thirty-first session); both named
    in the files and the README."""
    changed = case_name.startswith("vastus_intermedius") or "_vi5kpa" in case_name
    return 5000.0 if muscle == "vastus_intermedius" and changed else 500.0


@pytest.mark.parametrize("name", SHIPPED + [n + "_coarse" for n in SHIPPED] + ["rf_vi_knee_fine", "rf_vi_knee_vi5kpa_fine"])
def test_shipped_cases_load(name):
    case = load_case(CASES / f"{name}.toml")
    assert isinstance(case, KneeCase)
    assert case.knee.end_deg == 100.0 and case.activation == 0.2
    text = (CASES / f"{name}.toml").read_text()
    for m in case.muscles:
        g = matrix_g(name, m.name)
        assert m.materials["muscle"].params["G1"] == g == m.materials["muscle"].params["G2"]
        if g != 500.0:  # a changed seed parameter is named in the file
            assert "NOT the seed's 500 Pa" in text
        assert m.fibres.template == "ruled"
    if name.startswith("rf_vi"):
        assert {m.name for m in case.muscles} == {"rectus_femoris", "vastus_intermedius"}
        pairs = sorted((c.slave, c.master, c.kind) for c in case.contact)
        # muscle-femur, muscle-patella (the quadriceps tendons, since the fourteenth session) and RF-VI
        assert pairs == [("rectus_femoris", "femur", "rigid"), ("rectus_femoris", "patella", "rigid"),
                         ("rectus_femoris", "vastus_intermedius", "deformable"),
                         ("vastus_intermedius", "femur", "rigid"), ("vastus_intermedius", "patella", "rigid")]


@pytest.mark.parametrize("path", sorted(p for p in CASES.glob("*.toml") if not p.name.startswith("_")),
                         ids=lambda p: p.stem)
def test_every_case_file_loads(path):
    """Every case file shipped in cases/ (scratch copies start with "_") passes the loader."""
    assert isinstance(load_case(path), KneeCase)


@pytest.mark.parametrize("name, at_least", [("rf_vi_knee", 4000), ("rf_vi_knee_vi5kpa", 4000), ("rf_vi_knee_fine", 7000)])
def test_default_rf_vi_meshes_have_the_issues_size(name, at_least):
    """The issue's default rf_vi has >= 4000 hex in total (its benchmark targets are for that
    size); the fine variants keep the 7360-hex mesh of the sessions before the seventeenth."""
    from femuscle.geometry.anatomy import builtin_muscle_mesh

    case = load_case(CASES / f"{name}.toml")
    n = sum(builtin_muscle_mesh(m.builtin, m.resolution).n_elements for m in case.muscles)
    assert n >= at_least


def _edit(tmp_path, old: str, new: str) -> Path:
    text = RF.read_text()
    assert old in text, old
    p = tmp_path / "case.toml"
    p.write_text(text.replace(old, new, 1))
    return p


BAD = [
    (('builtin = "rectus_femoris"', 'surface = "no_such.stl"\nelements = [3, 3, 8]\norigin_m = [0, 0, 0]\n'
      'insertion_m = [0, -0.4, 0]'), "muscles.rectus_femoris.surface", "does not exist"),
    (('template = "ruled"', 'template = "ruld"'), "muscles.rectus_femoris.fibres.template", "did you mean 'ruled'"),
    (("step_deg = 5.0", "step_deg = 150.0"), "knee.step_deg", "flexion range"),
    (("value = 0.2", "value = 1.5"), "activation.value", "[0, 1]"),
    (("end_deg = 100.0", "end_degs = 100.0"), "knee.end_degs", "did you mean 'end_deg'"),
    (('law = "blemker_muscle"', 'law = "blemker_muscle"\nsigma_mx = 1.0'), "materials.muscle.sigma_mx", "did you mean 'sigma_max'"),
    (('body = "patella"', 'body = "patela"'), "attachments[1].body", "patella"),
    (("max_iter = 300", "max_iter = 300\nstabilisation = -0.1"), "solver.stabilisation", "must be >= 0"),
    (("value = 0.2", "value = 0.2\nramp_stabilisation = -1.0"), "activation.ramp_stabilisation", ">= 0"),
    (("max_iter = 300", 'max_iter = 300\nstabilise_about = "previous"'), "solver.stabilise_about", "'predictor' or 'last'"),
    (('master = "femur"', 'master = "femur"\nsmooth_master = true'), "contact[0].smooth_master", "muscle-muscle contact only"),
    (('master = "femur"', 'master = "femur"\nsmoothing_radius_m = 0.01'), "contact[0].smoothing_radius_m", "muscle-muscle"),
    (('master = "femur"', 'master = "femur"\nboundary_cut_m = 0.003'), "contact[0].boundary_cut_m", "needs smooth_master"),
    (('master = "femur"', 'master = "femur"\nboundary_cut_m = -0.003'), "contact[0].boundary_cut_m", "positive length"),
    (('master = "femur"', 'master = "femur"\nframe_refreshes = 5'), "contact[0].frame_refreshes", "needs smooth_master"),
    (('master = "femur"', 'master = "femur"\nsmoothing_radius_max_m = 0.02'), "contact[0].smoothing_radius_max_m", "needs smooth_master"),
    (('master = "femur"', 'master = "femur"\nsmoothing_radius_max_m = 0.0'), "contact[0].smoothing_radius_max_m", "positive length"),
    (("[knee]", "volume_tolerance = 0.0\n[knee]"), "volume_tolerance", "fraction in (0, 0.5)"),
    (("[knee]", "volume_tolerance = 1.0\n[knee]"), "volume_tolerance", "fraction in (0, 0.5)"),
    (("[knee]", "volume_max_updates = 5\n[knee]"), "volume_max_updates", "needs volume_tolerance"),
    (("[knee]", "volume_tolerance = 0.01\nvolume_max_updates = 0\n[knee]"), "volume_max_updates", ">= 1"),
    (("[knee]", 'volume_tolerance = 0.01\nformulation = "full"\n[knee]'), "volume_tolerance", "needs formulation 'q1p0'"),
]


@pytest.mark.parametrize("edit, key, expect", BAD)
def test_bad_case_names_file_and_key(tmp_path, edit, key, expect):
    p = _edit(tmp_path, *edit)
    with pytest.raises(CaseError) as info:
        load_case(p)
    msg = str(info.value)
    assert str(p) in msg and key in msg and expect in msg, msg
    assert "\n" not in msg


def test_smoothing_radius_max_below_the_radius_is_rejected(tmp_path):
    """In the rf_vi pair (smooth_master, smoothing_radius_m = 10 mm) a cap below the radius is an
    error naming the key; a cap above it loads and reaches the contact spec."""
    text = (CASES / "rf_vi_knee.toml").read_text()
    assert text.count("smoothing_radius_m = 0.010\n") == 1
    p = tmp_path / "case.toml"
    p.write_text(text.replace("smoothing_radius_m = 0.010\n", "smoothing_radius_m = 0.010\nsmoothing_radius_max_m = 0.008\n"))
    with pytest.raises(CaseError) as info:
        load_case(p)
    msg = str(info.value)
    assert "smoothing_radius_max_m" in msg and ">= smoothing_radius_m" in msg and str(p) in msg, msg
    p.write_text(text.replace("smoothing_radius_m = 0.010\n", "smoothing_radius_m = 0.010\nsmoothing_radius_max_m = 0.02\n"))
    assert [c.smoothing_radius_max_m for c in load_case(p).contact if c.smooth_master] == [0.02]


def test_empty_attachment_set_is_rejected_before_anything_is_written(tmp_path):
    p = _edit(tmp_path, 'set = "origin"', 'set = "nothing"')
    p.write_text(p.read_text().replace('vertices = 30', 'vertices = 30\n\n[muscles.rectus_femoris.node_sets]\n'
                                       'nothing = "w > 2"', 1).replace(
        "[muscles.rectus_femoris.fibres]\n", "[muscles.rectus_femoris.fibres]\n", 1))
    # the node_sets table must belong to the muscle, not to its fibres table
    text = p.read_text()
    text = text.replace('\n\n[muscles.rectus_femoris.node_sets]\nnothing = "w > 2"', "", 1)
    text = text.replace("[muscles.rectus_femoris.fibres]",
                        '[muscles.rectus_femoris.node_sets]\nnothing = "w > 2"\n\n[muscles.rectus_femoris.fibres]', 1)
    p.write_text(text)
    out = tmp_path / "existing"
    out.mkdir()
    (out / "keep.txt").write_text("old")
    assert main(["run", str(p), "--out", str(out), "--quiet", "--force"]) == 2
    assert sorted(x.name for x in out.iterdir()) == ["keep.txt"]
    assert (out / "keep.txt").read_text() == "old"
    with pytest.raises(CaseError, match=r"attachments\[0\]\.set: node set 'nothing' .* is empty"):
        main_validate(p)


def main_validate(p):
    from femuscle.case import build_problem

    return build_problem(load_case(p))


def test_cli_bad_key_exit_2_one_line_and_existing_folder_untouched(tmp_path):
    p = _edit(tmp_path, "end_deg = 100.0", "end_degs = 100.0")
    out = tmp_path / "results"
    out.mkdir()
    (out / "summary.json").write_text("{}")
    r = subprocess.run([sys.executable, "-m", "femuscle.cli", "run", str(p), "--out", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "knee.end_degs" in lines[0]
    assert [x.name for x in out.iterdir()] == ["summary.json"] and (out / "summary.json").read_text() == "{}"


def test_existing_results_folder_needs_force(tmp_path):
    out = tmp_path / "results"
    out.mkdir()
    (out / "summary.json").write_text("{}")
    assert main(["run", str(RF), "--out", str(out), "--quiet"]) == 2
    assert (out / "summary.json").read_text() == "{}"


def test_validate_builds_the_coarse_case(capsys):
    assert main(["validate", str(RF)]) == 0
    assert "valid" in capsys.readouterr().out


def test_volume_tolerance_adds_the_volume_constraint_after_the_contact_terms(tmp_path):
    from femuscle.knee.assemble import assemble_knee
    from femuscle.solve.volume import VolumeConstraint

    p = _edit(tmp_path, "[knee]", "volume_tolerance = 0.01\nvolume_max_updates = 7\nvolume_anderson_depth = 3\n[knee]")
    kp = assemble_knee(load_case(p))
    last = kp.problem.terms[-1]
    assert isinstance(last, VolumeConstraint)
    assert (last.tolerance, last.max_updates, last.depth) == (0.01, 7, 3)
    assert last not in kp.contact_terms and len(kp.problem.terms) == len(kp.contact_terms) + 1
    assert not any(isinstance(t, VolumeConstraint) for t in assemble_knee(load_case(RF)).problem.terms)


def test_frame_refreshes_reach_the_smoothed_pair(tmp_path):
    from femuscle.contact.term import DeformableContact
    from femuscle.knee.assemble import assemble_knee

    text = (CASES / "rf_vi_knee_coarse.toml").read_text()
    assert text.count("smooth_master = true") == 1
    p = tmp_path / "c.toml"
    p.write_text(text.replace("smooth_master = true", "smooth_master = true\nframe_refreshes = 7"))
    (pair,) = [t for t in assemble_knee(load_case(p)).contact_terms if isinstance(t, DeformableContact)]
    assert pair.normal_max_updates == 7
    p.write_text(text.replace("smooth_master = true", "smooth_master = true\nframe_refreshes = -1"))
    with pytest.raises(CaseError, match="frame_refreshes.*>= 0"):
        load_case(p)


def test_assembled_case_attachments_follow_their_bodies():
    """The prescribed displacements of the patella attachment are the patella's rigid motion."""
    from femuscle.kinematics.knee import KneeKinematics
    from femuscle.knee.assemble import assemble_knee

    kp = assemble_knee(load_case(RF))
    nodes = kp.mesh.node_sets["rectus_femoris.insertion"]
    x0 = kp.mesh.nodes[nodes]
    t = 1.0 + 60.0  # 60 deg flexion after the activation step
    u = kp.problem.prescribed(t).reshape(-1, 3)[nodes]
    r, tv = KneeKinematics().motion("patella", np.radians(60.0))
    assert np.allclose(x0 + u, x0 @ r.T + tv, atol=1e-12)
    # during step 0 (t <= 1) nothing moves; with matrix_continuation = 100 the activation ramps
    # linearly over t in [0, 1/2] and the muscle's G1, G2 relax from 100x to the case's values
    # over t in [1/2, 1] (geometric), the other materials untouched
    assert kp.case.matrix_continuation == 100.0
    assert np.allclose(kp.problem.prescribed(0.5), 0.0)
    assert np.allclose(kp.problem.activation_at(0.25), 0.1)
    assert np.allclose(kp.problem.activation_at(0.5), 0.2) and np.allclose(kp.problem.activation_at(30.0), 0.2)
    base = kp.model.params.copy()
    muscle = [i for i, m in enumerate(kp.model.materials) if type(m).__name__ == "BlemkerMuscle"]
    others = [i for i in range(len(kp.model.materials)) if i not in muscle]
    for t, factor in ((0.0, 100.0), (0.5, 100.0), (0.75, 10.0), (1.0, 1.0), (30.0, 1.0)):
        p = kp.problem.params_at(t)
        np.testing.assert_allclose(p[muscle, :2], factor * base[muscle, :2], rtol=1e-12)
        np.testing.assert_array_equal(p[muscle, 2:], base[muscle, 2:])
        np.testing.assert_array_equal(p[others], base[others])
    origin = kp.mesh.node_sets["rectus_femoris.origin"]
    assert np.allclose(kp.problem.prescribed(t).reshape(-1, 3)[origin], 0.0)


def test_hip_angle_moves_the_rf_origin_during_step_0(tmp_path):
    """hip_flexion_deg: the pelvis (RF origin) reaches the hip angle over step 0 and stays there;
    its nodes keep their distances to the hip centre (the femur-frame origin)."""
    from femuscle.knee.assemble import assemble_knee

    p = _edit(tmp_path, "hip_flexion_deg = 0.0", "hip_flexion_deg = 30.0")
    kp = assemble_knee(load_case(p))
    o = kp.mesh.node_sets["rectus_femoris.origin"]
    x0 = kp.mesh.nodes[o]
    for t, frac in ((0.5, 0.5), (1.0, 1.0), (50.0, 1.0)):
        x = x0 + kp.problem.prescribed(t).reshape(-1, 3)[o]
        assert np.allclose(np.linalg.norm(x, axis=1), np.linalg.norm(x0, axis=1))
        a0 = np.arctan2(x0[:, 1], x0[:, 0])
        a1 = np.arctan2(x[:, 1], x[:, 0])
        assert np.allclose(np.angle(np.exp(1j * (a1 - a0))), -np.radians(30.0) * frac)


def test_contact_exclude_regions_thins_the_slave_only(tmp_path):
    """exclude_regions: the slave muscle's tendon nodes are no slaves, the master keeps its facets;
    an unknown set name is a CaseError naming the key."""
    from femuscle.knee.assemble import assemble_knee

    case = load_case(CASES / "rf_vi_knee_coarse.toml")
    kp = assemble_knee(case)
    pair = [t for t in kp.problem.terms if "vastus_intermedius" in t.name and "rectus_femoris" in t.name][0]
    rf = kp.muscles["rectus_femoris"]
    spec = [c for c in case.contact if c.master == "vastus_intermedius"][0]
    lo, hi = spec.exclude_w_range
    tendon_el = rf.mesh.element_sets["tendon"]
    w = rf.mesh.template_uvw[rf.mesh.cells[tendon_el]][:, :, 2].mean(axis=1)
    tendon_nodes = np.unique(kp.mesh.cells[tendon_el[(w >= lo) & (w <= hi)] + rf.element_offset])
    slaves = pair.passes[0].slave
    assert slaves.size > 0 and not np.isin(slaves, tendon_nodes).any()
    vi = kp.muscles["vastus_intermedius"]
    master = pair.sides[0][1]
    vi_tendon_el = vi.mesh.element_sets["tendon"] + vi.element_offset
    assert np.isin(master.elements, vi_tendon_el).any()
    text = (CASES / "rf_vi_knee_coarse.toml").read_text().replace('exclude_regions = ["tendon"]', 'exclude_regions = ["tendom"]')
    p = tmp_path / "c.toml"
    p.write_text(text)
    with pytest.raises(CaseError, match=r"exclude_regions.*no element set 'tendom'.*did you mean 'tendon'"):
        assemble_knee(load_case(p))


def test_contact_exclude_w_range_keeps_the_rest_of_the_region(tmp_path):
    """exclude_w_range = [0.9, 1]: only the tendon elements with centroid w >= 0.9 (the distal end
    of the RF's distal tendon) lose their slave nodes; the proximal tendon and the rest of the
    distal one stay slaves. Bad ranges, or a range without exclude_regions, are CaseErrors."""
    import re

    from femuscle.knee.assemble import assemble_knee

    base = (CASES / "rf_vi_knee_coarse.toml").read_text()
    base = re.sub(r"exclude_w_range = \[[^\]]*\]\n", "", base)

    def case_with(line: str, drop_regions: bool = False):
        text = base.replace('exclude_regions = ["tendon"]', "" if drop_regions else 'exclude_regions = ["tendon"]\n' + line)
        if drop_regions:
            text = text.replace("two_pass = true", "two_pass = true\n" + line)
        p = tmp_path / "c.toml"
        p.write_text(text)
        return load_case(p)

    def slaves_of(case):
        kp = assemble_knee(case)
        pair = [t for t in kp.problem.terms if t.name == "rectus_femoris/vastus_intermedius"][0]
        return kp, pair.passes[0].slave

    kp, slaves = slaves_of(case_with("exclude_w_range = [0.9, 1.0]"))
    rf = kp.muscles["rectus_femoris"]
    tendon_el = rf.mesh.element_sets["tendon"]
    w = rf.mesh.template_uvw[rf.mesh.cells[tendon_el]][:, :, 2].mean(axis=1)
    near = np.unique(rf.mesh.cells[tendon_el[w >= 0.9]]) + rf.node_offset
    rest = np.setdiff1d(np.unique(rf.mesh.cells[tendon_el[w < 0.9]]) + rf.node_offset, near)
    assert near.size and not np.isin(slaves, near).any()
    kept = np.isin(rest, slaves)
    assert kept.sum() > 0.3 * rest.size  # the surface ones of the rest (interior nodes are never slaves)
    _, all_excluded = slaves_of(case_with("exclude_w_range = [0.0, 1.0]"))
    assert all_excluded.size < slaves.size
    for bad in ("[0.9]", "[1.0, 0.9]", "[-0.1, 1.0]", "[0.5, 1.5]", '["a", 1.0]'):
        with pytest.raises(CaseError, match=r"exclude_w_range.*expected \[lo, hi\]"):
            case_with(f"exclude_w_range = {bad}")
    with pytest.raises(CaseError, match=r"exclude_w_range.*needs exclude_regions"):
        case_with("exclude_w_range = [0.9, 1.0]", drop_regions=True)


def test_keep_border_facets_gives_the_second_pass_the_border_of_the_excluded_region(tmp_path):
    """keep_border_facets = true: the RF (slave) keeps its first pass bitwise (slaves and their
    penalties), while the second pass's master holds the RF's facets but those of its tendon
    elements -- the slave facets and the border facets that carry tendon nodes. On a bone pair,
    or without exclude_regions, the key is a CaseError naming it."""
    from femuscle.knee.assemble import assemble_knee

    base = (CASES / "rf_vi_knee_coarse.toml").read_text()
    assert base.count('exclude_regions = ["tendon"]') == 1

    def pair_of(text):
        p = tmp_path / "c.toml"
        p.write_text(text)
        kp = assemble_knee(load_case(p))
        return kp, [t for t in kp.problem.terms if t.name == "rectus_femoris/vastus_intermedius"][0]

    _, plain = pair_of(base)
    kp, wide = pair_of(base.replace('exclude_regions = ["tendon"]', 'exclude_regions = ["tendon"]\nkeep_border_facets = true'))
    assert np.array_equal(plain.passes[0].slave, wide.passes[0].slave)
    assert np.array_equal(plain.passes[0].eps, wide.passes[0].eps)
    assert plain.sides[1][1] is plain.sides[0][0]  # without the key: the slave surface itself
    rf = kp.muscles["rectus_femoris"]
    tendon_el = np.asarray(rf.mesh.element_sets["tendon"]) + rf.element_offset
    tendon_nodes = np.unique(kp.mesh.cells[tendon_el])
    slave_f, master_f = wide.sides[0][0], wide.sides[1][1]
    key = lambda f: {tuple(sorted(r)) for r in f.faces.tolist()}  # noqa: E731
    extra = key(master_f) - key(slave_f)
    assert key(slave_f) <= key(master_f) and len(extra) > 0
    assert all(np.isin(list(f), tendon_nodes).any() for f in extra)  # the border facets
    assert not np.isin(master_f.elements, tendon_el).any()  # no tendon element's own facet
    # every RF boundary facet of a non-tendon element is there
    from femuscle.contact.surfaces import QuadSurface
    whole = QuadSurface.from_mesh(kp.mesh, None, elements=rf.elements, name="rf")
    assert len(key(master_f)) == int((~np.isin(whole.elements, tendon_el)).sum())
    with pytest.raises(CaseError, match=r"keep_border_facets.*two-pass muscle-muscle pair with exclude_regions"):
        pair_of(base.replace('exclude_regions = ["tendon"]', "keep_border_facets = true"))
    with pytest.raises(CaseError, match=r"contact\[0\]\.keep_border_facets"):
        pair_of(base.replace('master = "femur"', 'master = "femur"\nkeep_border_facets = true', 1))


def test_ramp_stabilisation_absent_zero_or_set(tmp_path):
    """Step 0's damping: absent -> the [solver] stabilisation (None on the step), 0 -> none even
    where the flexion is damped, > 0 -> that zeta."""
    from femuscle.knee.assemble import assemble_knee

    base = (CASES / "rectus_femoris_coarse.toml").read_text()
    damped = base.replace("max_iter = 300", "max_iter = 300\nstabilisation = 0.1", 1)
    for extra, expect in (("", None), ("\nramp_stabilisation = 0.0", 0.0),
                          ("\nramp_stabilisation = 0.02", 0.02)):
        p = tmp_path / "c.toml"
        p.write_text(damped.replace("value = 0.2", "value = 0.2" + extra, 1))
        kp = assemble_knee(load_case(p))
        assert kp.steps[0].stabilisation == expect
        assert kp.steps[1].stabilisation is None  # the flexion: the solver's zeta = 0.1


def test_every_bone_is_written_also_a_second_one_on_the_femur(tmp_path):
    """A bone riding on a body that already has a surface (here a box fixed to the femur, away
    from the muscle) is drawn in steps/bones_NNNN.vtp under its own name and moves with its body."""
    import trimesh

    from femuscle.io import load_results
    from femuscle.runner import run_case

    box = trimesh.creation.box(extents=(0.02, 0.02, 0.02))
    box.apply_translation((-0.10, -0.20, 0.10))
    box.export(tmp_path / "box.stl")
    text = RF.read_text()
    text = text.replace('[bones.tibia]\nsurface = "builtin:tibia"\n',
                        '[bones.tibia]\nsurface = "builtin:tibia"\n\n[bones.extra]\nsurface = "box.stl"\nbody = "femur"\n', 1)
    text = text.replace("end_deg = 100.0", "end_deg = 2.0", 1).replace("step_deg = 5.0", "step_deg = 2.0", 1)
    p = tmp_path / "case.toml"
    p.write_text(text)
    assert run_case(str(p), str(tmp_path / "out"), quiet=True) == 0
    res = load_results(tmp_path / "out")
    first, last = res.steps[0].bones(), res.steps[-1].bones()
    names = list(last.field_data["bone_names"])
    assert names == ["femur", "patella", "tibia", "extra"]
    k = names.index("extra")
    pts0 = first.extract_cells(np.flatnonzero(first.cell_data["bone"] == k)).points
    pts1 = last.extract_cells(np.flatnonzero(last.cell_data["bone"] == k)).points
    np.testing.assert_allclose(np.sort(pts1, axis=0), np.sort(np.asarray(box.vertices), axis=0), atol=1e-12)
    np.testing.assert_allclose(pts1, pts0, atol=1e-12)
    kp_ = names.index("patella")
    p0 = first.extract_cells(np.flatnonzero(first.cell_data["bone"] == kp_)).points
    p1 = last.extract_cells(np.flatnonzero(last.cell_data["bone"] == kp_)).points
    assert np.abs(p1 - p0).max() > 1e-4  # the patella moved with 2 deg of flexion
