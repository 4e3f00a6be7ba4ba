"""A short knee run end to end (coarse RF with femur contact, passive, 0 -> 10 deg): the results-folder layout,
lengths and reactions that obey the kinematics, and --resume giving the uninterrupted result."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from femuscle.cli import main
from femuscle.io.vtk import read_pvd

ROOT = Path(__file__).resolve().parents[1]
RF = ROOT / "cases" / "rectus_femoris_coarse.toml"


def _case(tmp_path: Path, end: float, name: str) -> Path:
    text = RF.read_text().replace("value = 0.2", "value = 0.0").replace("end_deg = 100.0", f"end_deg = {end}")
    # strict convergence (no absolute floor), so that two increment sequences reach one state
    assert "atol = 1.0e-3" in text
    text = text.replace("atol = 1.0e-3", "atol = 0.0")
    p = tmp_path / name
    p.write_text(text)
    return p


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def passive_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("knee")
    out = tmp / "full"
    assert main(["run", str(_case(tmp, 10.0, "c10.toml")), "--out", str(out), "--quiet"]) == 0
    return tmp, out


def test_results_folder_layout(passive_run):
    _, out = passive_run
    for name in ("case.toml", "run.pvd", "reactions.csv", "fibres.csv", "lengths.csv", "forces.csv",
                 "summary.json", "log.txt", "checkpoint/state.npz"):
        assert (out / name).exists(), name
    entries = read_pvd(out / "run.pvd")
    assert entries[0][0] == 0.0 and entries[-1][0] == pytest.approx(10.0)
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "converged" and s["last_knee_flexion_deg"] == pytest.approx(10.0)
    for key in ("schema_version", "femuscle_version", "max_penetration_m", "J_min", "J_max", "wall_time_s",
                "compile_time_s", "steps", "newton_iterations", "theta_min", "theta_max", "stabilisation"):
        assert key in s, key
    # the case runs without viscous stabilisation: its summary says so
    assert s["stabilisation"]["zeta"] == 0.0 and s["stabilisation"]["damped_steps"] == 0
    m = s["muscles"]["rectus_femoris"]
    for key in ("mtu_excursion_m", "fibre_excursion_m", "fibre_excursion_normalised", "fibre_stretch_range",
                "moment_arm_peak_m", "moment_arm_peak_deg", "aponeuroses", "tendons"):
        assert key in m, key
    assert set(m["aponeuroses"]) == {"proximal_aponeurosis", "distal_aponeurosis"}
    assert set(m["tendons"]) == {"proximal_tendon", "distal_tendon"}
    steps = sorted({int(r["step"]) for r in _rows(out / "fibres.csv")})
    for k in steps:
        assert (out / "steps" / f"step_{k:04d}.vtu").exists()
        assert (out / "steps" / f"bones_{k:04d}.vtp").exists()
        assert (out / "steps" / f"fibres_{k:04d}.vtp").exists()
    # every tracked fibre (5 x 3) in every state
    fr = _rows(out / "fibres.csv")
    assert len(fr) == 15 * len(steps)


def test_passive_flexion_lengthens_rf_like_its_end_points(passive_run):
    """RF crosses the front of the knee: flexion lengthens it (positive moment arm dl/dθ). The
    distance between its attached ends is prescribed by the kinematics; the centreline between them
    can never be shorter than that chord (it may lengthen less than the chord when the tensioned
    belly straightens its anterior bow)."""
    _, out = passive_run
    rows = [r for r in _rows(out / "lengths.csv") if r["part"] == "mtu"]
    ang = np.array([float(r["knee_flexion_deg"]) for r in rows])
    ln = np.array([float(r["length_m"]) for r in rows])
    d_fe = ln[-1] - ln[ang <= 0][-1]
    import pyvista as pv

    entries = read_pvd(out / "run.pvd")
    g0, g1 = pv.read(out / entries[0][1]), pv.read(out / entries[-1][1])
    from femuscle.case import load_case
    from femuscle.knee.assemble import assemble_knee

    kp = assemble_knee(load_case(out / "case.toml"))
    o = kp.mesh.node_sets["rectus_femoris.origin"]
    i = kp.mesh.node_sets["rectus_femoris.insertion"]
    chord0 = np.linalg.norm(g0.points[i].mean(0) - g0.points[o].mean(0))
    chord1 = np.linalg.norm(g1.points[i].mean(0) - g1.points[o].mean(0))
    assert d_fe > 0 and chord1 > chord0
    # the centreline starts and ends at the centres of the end faces, the chord joins the mean
    # positions of their nodes: allow 1 mm for that difference
    assert ln[ang <= 0][-1] > chord0 - 1e-3 and ln[-1] > chord1 - 1e-3
    # the attached nodes sit exactly where the kinematics put them
    from femuscle.kinematics.knee import KneeKinematics

    r, t = KneeKinematics().motion("patella", np.radians(10.0))
    assert np.allclose(g1.points[i], kp.mesh.nodes[i] @ r.T + t, atol=1e-9)


def test_patella_reaction_balances_origin_reaction(passive_run):
    """No other loads (no contact): the two attachment reactions are equal and opposite."""
    _, out = passive_run
    rows = _rows(out / "reactions.csv")
    last = max(int(r["step"]) for r in rows)
    f = {r["set"]: np.array([float(r[k]) for k in ("fx", "fy", "fz")]) for r in rows if int(r["step"]) == last}
    a, b = f["rectus_femoris.origin"], f["rectus_femoris.insertion"]
    assert np.linalg.norm(b) > 1e-6
    assert np.allclose(a, -b, atol=1e-6 * np.linalg.norm(b) + 1e-9)


def test_resume_continues_to_the_same_state(passive_run, tmp_path):
    tmp, full = passive_run
    out = tmp_path / "resumed"
    assert main(["run", str(_case(tmp_path, 5.0, "c5.toml")), "--out", str(out), "--quiet"]) == 0
    n5 = len(read_pvd(out / "run.pvd"))
    assert main(["run", str(_case(tmp_path, 10.0, "c10.toml")), "--out", str(out), "--quiet", "--resume"]) == 0
    with np.load(out / "checkpoint" / "state.npz") as ck:
        # the load parameter (1 + knee angle), not the angle, and every contact term's AL
        # multipliers (the case's pairs: femur and patella)
        assert float(ck["time"]) == pytest.approx(11.0)
        n_pairs = RF.read_text().count("[[contact]]")
        assert n_pairs == 2
        assert int(ck["n_terms"]) == n_pairs and all(f"term{i}_0" in ck.files for i in range(n_pairs))
    a = np.load(out / "checkpoint" / "state.npz")["u"]
    b = np.load(full / "checkpoint" / "state.npz")["u"]
    np.testing.assert_allclose(a, b, atol=1e-9)
    assert len(read_pvd(out / "run.pvd")) > n5
    ang = [float(r["knee_flexion_deg"]) for r in _rows(out / "lengths.csv") if r["part"] == "mtu"]
    assert ang == sorted(ang) and ang[-1] == pytest.approx(10.0)
    # every table keeps the steps of the first run (fibres.csv was once rewritten with the
    # resumed steps only): all cover the same steps, from step 0 on
    steps = sorted({int(r["step"]) for r in _rows(out / "lengths.csv")})
    assert steps == list(range(len(steps)))
    for name in ("fibres.csv", "reactions.csv"):
        assert sorted({int(r["step"]) for r in _rows(out / name)}) == steps, name
    assert len(_rows(out / "fibres.csv")) == len(_rows(full / "fibres.csv"))


def test_interrupted_run_records_interrupted_and_keeps_its_steps(tmp_path, monkeypatch, capsys):
    """Ctrl-C (here: a KeyboardInterrupt after the second flexion state) ends the run with exit
    code 130, status "interrupted" in summary.json (not "failed") and every finished step kept."""
    from femuscle.knee.outputs import KneeOutputs

    orig = KneeOutputs.on_step
    seen = []
    times = []

    def on_step(self, res, solver=None):
        orig(self, res, solver)
        seen.append(res.index)
        times.append(res.time)
        if sum(1 for t in times if t > 1.0) == 2:  # load parameter = 1 + knee angle (deg)
            raise KeyboardInterrupt

    monkeypatch.setattr(KneeOutputs, "on_step", on_step)
    out = tmp_path / "run"
    assert main(["run", str(_case(tmp_path, 10.0, "c10.toml")), "--out", str(out), "--quiet"]) == 130
    assert "interrupted; finished steps are kept" in capsys.readouterr().err
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "interrupted" and s["message"].startswith("KeyboardInterrupt")
    assert s["steps"] == seen[-1] and "solver_timings" in s
    # the step files of the activated 0 deg state and of every flexion state reached
    entries = read_pvd(out / "run.pvd")
    assert len(entries) == 3 and all((out / f).exists() for _, f in entries)
    assert entries[-1][0] == pytest.approx(s["last_knee_flexion_deg"]) and s["last_knee_flexion_deg"] > 0.0


def test_a_run_resumed_inside_the_flexion_takes_the_uninterrupted_runs_increments(tmp_path, monkeypatch):
    """A run stopped (Ctrl-C) inside the flexion step and resumed goes on with the increment it had
    reached (saved in the checkpoint as ``next_dt``), not with ``step_deg``: the resumed run's
    knee angles are the uninterrupted run's, state for state, and so is its end state. (Until the
    twenty-ninth session a resume restarted at ``step_deg``; docs/knee_notebook.md.)"""
    from femuscle.knee.outputs import KneeOutputs

    def case(name):
        p = _case(tmp_path, 10.0, name)
        text = p.read_text()
        assert text.count("step_deg = 5.0") == 1
        text = text.replace("step_deg = 5.0", "step_deg = 1.0")  # room to grow: 1, 1.5, 2.25, ...
        assert text.count("[solver]\n") == 1
        p.write_text(text.replace("[solver]\n", "[solver]\nopt_iter = 50\n"))  # every increment lets the next grow
        return p

    full = tmp_path / "full"
    assert main(["run", str(case("c.toml")), "--out", str(full), "--quiet"]) == 0
    angles = [t for t, _ in read_pvd(full / "run.pvd")]  # the activated 0 deg state, then each flexion state
    assert angles[0] == 0.0
    inc = np.diff(angles)
    assert inc.size >= 4 and inc[2] > inc[0] * 1.2  # the increments grew: a restart at 1 deg differs

    orig = KneeOutputs.on_step
    times = []

    def on_step(self, res, solver=None):
        orig(self, res, solver)
        times.append(res.time)
        if sum(1 for t in times if t > 1.0) == 2:  # load parameter = 1 + knee angle (deg)
            raise KeyboardInterrupt

    monkeypatch.setattr(KneeOutputs, "on_step", on_step)
    out = tmp_path / "resumed"
    assert main(["run", str(case("c.toml")), "--out", str(out), "--quiet"]) == 130
    with np.load(out / "checkpoint" / "state.npz") as ck:
        assert float(ck["next_dt"]) == pytest.approx(inc[2])
    monkeypatch.setattr(KneeOutputs, "on_step", orig)
    assert main(["run", str(case("c.toml")), "--out", str(out), "--quiet", "--resume"]) == 0
    resumed = [t for t, _ in read_pvd(out / "run.pvd")]
    np.testing.assert_allclose(resumed, angles, atol=1e-9)
    a = np.load(out / "checkpoint" / "state.npz")["u"]
    b = np.load(full / "checkpoint" / "state.npz")["u"]
    np.testing.assert_allclose(a, b, atol=1e-12)


def test_volume_multipliers_hold_every_element_and_survive_a_resume(tmp_path):
    """The activated coarse RF, 0 -> 10 deg, with ``volume_tolerance = 0.002``: every kept state's
    element dilatations (recomputed from the VTU's displacements, not the solver's figure) lie
    within the tolerance, where without it the tendons dilate by tens of per cent; summary.json
    reports the updates; a run resumed at 5 deg ends at the uninterrupted state, its multipliers
    restored from the checkpoint."""
    import meshio

    from femuscle.mesh.quality import element_volumes
    from femuscle.mesh.hexmesh import HexMesh

    def case(end):
        text = RF.read_text().replace("end_deg = 100.0", f"end_deg = {end}").replace("atol = 1.0e-3", "atol = 0.0")
        text = text.replace("[knee]", "volume_tolerance = 0.002\n[knee]", 1)
        p = tmp_path / f"v{end}.toml"
        p.write_text(text)
        return p

    full = tmp_path / "full"
    assert main(["run", str(case(10.0)), "--out", str(full), "--quiet"]) == 0
    summary = json.loads((full / "summary.json").read_text())
    vc = summary["volume_control"]
    assert vc["tolerance"] == 0.002 and vc["updates"] >= 1 and vc["states_beyond_tolerance"] == []

    def theta_max(folder):
        worst, ref = 0.0, None
        for path in sorted((folder / "steps").glob("step_*.vtu")):
            m = meshio.read(path)
            cells = m.cells_dict["hexahedron"]
            if ref is None:
                ref = element_volumes(HexMesh(nodes=m.points - m.point_data["displacement"], cells=cells))
            worst = max(worst, float(np.abs(element_volumes(HexMesh(nodes=m.points, cells=cells)) / ref - 1.0).max()))
        return worst

    assert theta_max(full) <= 0.002 + 1e-9
    # without the multipliers the same run's tendons dilate far beyond it
    plain = tmp_path / "plain"
    text = case(10.0).read_text().replace("volume_tolerance = 0.002\n", "")
    (tmp_path / "plain.toml").write_text(text)
    assert main(["run", str(tmp_path / "plain.toml"), "--out", str(plain), "--quiet"]) == 0
    assert json.loads((plain / "summary.json").read_text())["volume_control"] is None
    assert theta_max(plain) > 0.05
    resumed = tmp_path / "resumed"
    assert main(["run", str(case(5.0)), "--out", str(resumed), "--quiet"]) == 0
    with np.load(resumed / "checkpoint" / "state.npz") as ck:
        lam = ck[f"term{int(ck['n_terms']) - 1}_0"]
        assert lam.shape == (summary["n_hex"],) and np.abs(lam).max() > 0.0
    assert main(["run", str(case(10.0)), "--out", str(resumed), "--quiet", "--resume"]) == 0
    a = np.load(resumed / "checkpoint" / "state.npz")["u"]
    b = np.load(full / "checkpoint" / "state.npz")["u"]
    np.testing.assert_allclose(a, b, atol=1e-9)
