"""Regression: the coarse rf_vi case end to end through the CLI (and, marked slow, the main job
``cases/rf_vi_knee.toml``, 4125 hex: ~6 min with two threads; ``python -m pytest -m slow
tests/test_knee_regression.py``).

The run must reach 100 deg (exit code 0) and satisfy the issue's invariants in every state it
kept: contact penetration <= 0.5 mm (as the contact terms measure it, and independently of them:
no node deeper than that inside the body it presses on), every tracked fibre reported in every
state, moment-arm peaks of 2-6 cm. The volume invariant |J - 1| <= 1 % is not met today: an expected failure (xfail,
strict).
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from femuscle.io.vtk import read_pvd

ROOT = Path(__file__).resolve().parents[1]
CASES = ROOT / "cases"


@pytest.fixture(scope="module", params=[pytest.param(("rf_vi_knee_coarse", 900), id="rf_vi_knee_coarse"),
                                        pytest.param(("rf_vi_knee", 5400), id="rf_vi_knee", marks=pytest.mark.slow)])
def run(request, tmp_path_factory):
    name, timeout_s = request.param
    out = tmp_path_factory.mktemp(name) / "run"
    r = subprocess.run([sys.executable, "-m", "femuscle.cli", "run", str(CASES / f"{name}.toml"), "--out", str(out),
                        "--quiet"], capture_output=True, text=True, timeout=timeout_s)
    # its duration is measured by benchmarks/bench_knee.py, not asserted here
    return r, out


def test_run_reaches_100_degrees(run):
    """Since the RF-VI pair sees the VI as a smooth surface (smooth_master) the coarse case runs
    0 -> 100 deg, and the main job since the case files allow 300 Newton iterations per solve; a
    stop (exit 3, which the CLI tests cover on a small case) is a regression."""
    r, out = run
    assert "Traceback" not in r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert r.returncode == 0, (r.stderr, s.get("last_knee_flexion_deg"))
    assert s["status"] == "converged" and s["last_knee_flexion_deg"] == pytest.approx(100.0)
    assert s["saddle_states"] == 0


def test_kept_states_are_complete(run):
    _, out = run
    s = json.loads((out / "summary.json").read_text())
    for _, f in read_pvd(out / "run.pvd"):
        assert (out / f).exists()
    with open(out / "fibres.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    steps = sorted({int(r["step"]) for r in rows})
    assert len(steps) == s["steps"] + 1  # the reference state and every converged increment
    for m in ("rectus_femoris", "vastus_intermedius"):
        per = [sum(1 for r in rows if r["muscle"] == m and int(r["step"]) == k) for k in steps]
        assert per == [15] * len(steps)  # every tracked fibre (5 x 3) in every state
        assert (out / "steps" / f"fibres_{m}_{steps[-1]:04d}.vtp").exists()
    for k in steps:
        assert (out / "steps" / f"bones_{k:04d}.vtp").exists()
    with open(out / "lengths.csv", newline="") as fh:
        parts = {(r["muscle"], r["part"]) for r in csv.DictReader(fh)}
    assert {("rectus_femoris", "mtu"), ("rectus_femoris", "belly"), ("vastus_intermedius", "mtu"),
            ("vastus_intermedius", "distal_aponeurosis")} <= parts


def test_invariants_of_kept_states(run):
    r, out = run
    s = json.loads((out / "summary.json").read_text())
    assert s["max_penetration_m"] <= 5e-4
    assert s["theta_min"] > 0 and s["J_min"] > 0
    for m in ("rectus_femoris", "vastus_intermedius"):
        assert 0.02 <= s["muscles"][m]["moment_arm_peak_m"] <= 0.06
        # the paper's first finding: excursions differ across fibres
        fe = s["muscles"][m]["fibre_excursion_m"]
        assert fe["max"] - fe["min"] > 0.02 * fe["median"] > 0


def test_no_node_inside_the_body_it_presses_on(run):
    """The penetration bound checked independently of the contact's gap functions: in every kept
    state no contact node lies deeper than 0.5 mm inside the closed surface of the body it
    presses on (femuscle.contact.overlap; muscle pairs both ways). With the RF-VI pair one-pass
    (before) it failed: the VI's nodes 0.54 mm inside the RF (coarse; main job 0.64 mm, and RF
    nodes 2.09 mm inside the VI at 100 deg). Every muscle is also checked against the bones it
    has no contact pair with (their attached nodes left out): nothing keeps a tendon out of the
    patella but the geometry."""
    from femuscle.case import load_case

    _, out = run
    s = json.loads((out / "summary.json").read_text())
    case = load_case(out / "case.toml")
    pairs = {f"{c.slave}/{c.master}" for c in case.contact}
    unpaired = {f"{m.name}/{b.name} (no contact)" for m in case.muscles for b in case.bones
                if f"{m.name}/{b.name}" not in pairs}
    assert len(unpaired) >= 2  # the patella and the tibia for each muscle, but the femur
    assert set(s["overlap_m"]) == pairs | unpaired
    assert s["max_overlap_m"] <= 5e-4, s["overlap_m"]


def test_contact_outside_is_reported_for_the_muscle_pair(run):
    """The outside check (femuscle.contact.overlap.contact_outside) runs on every kept state of the
    muscle pair: per state the force on pressed nodes more than 1 mm outside the other muscle is
    part of the pair's force, and summary.json holds the largest over the states. Not bounded: the
    coarse case's smoothed VI presses RF nodes beside its edge (docs/knee_notebook.md "Per-vertex
    smoothing radii, contact outside the other muscle (twenty-ninth session)")."""
    from femuscle.case import load_case

    _, out = run
    s = json.loads((out / "summary.json").read_text())
    states = json.loads((out / "knee_state.json").read_text())["states"]
    case = load_case(out / "case.toml")
    muscle_pairs = {f"{c.slave}/{c.master}" for c in case.contact if c.kind != "rigid"}
    assert muscle_pairs and set(s["contact_outside"]) == muscle_pairs
    for label in muscle_pairs:
        per = [st["contact_outside"][label] for st in states]
        assert all(0.0 <= r["outside_force_n"] <= r["force_n"] + 1e-12 and r["max_outside_m"] >= 0.0 for r in per)
        assert s["contact_outside"][label]["outside_force_n_max"] == max(r["outside_force_n"] for r in per)
        assert s["contact_outside"][label]["max_outside_m"] == max(r["max_outside_m"] for r in per)
        assert max(r["force_n"] for r in per) > 0.0  # the muscles do touch


def _gauss_J_from_vtu(path: Path):
    """Gauss-point J (2 x 2 x 2 points) of every hex recomputed from a step VTU's deformed points
    and its displacement field alone (det dx/dxi over det dX/dxi), and the cell data "region"."""
    import meshio
    import numpy as np

    from femuscle.fem.hex8 import gauss_points, shape_derivatives_many

    m = meshio.read(path)
    x = np.asarray(m.points, dtype=np.float64)
    X = x - m.point_data["displacement"]
    cells = m.cells_dict["hexahedron"]
    dxi = shape_derivatives_many(gauss_points(2)[0])  # (G, 8, 3)
    J = (np.linalg.det(np.einsum("gaj,eai->egij", dxi, x[cells]))
         / np.linalg.det(np.einsum("gaj,eai->egij", dxi, X[cells])))
    return J, m.cell_data_dict["region"]["hexahedron"]


def test_volume_figures_per_region_match_the_vtu(run):
    """summary.json's per-region volume figures (muscle, aponeurosis, tendon) are those of the
    states written: the last state's Gauss-point J range and share beyond 1 %, recomputed here
    from its VTU's nodes alone, and the run's ranges enclose them."""
    import numpy as np

    from femuscle.knee.assemble import REGIONS

    _, out = run
    s = json.loads((out / "summary.json").read_text())
    last = json.loads((out / "knee_state.json").read_text())["states"][-1]
    J, region = _gauss_J_from_vtu(out / "steps" / f"step_{last['step']:04d}.vtu")
    assert set(s["volume"]) == set(last["volume"]) == set(REGIONS)
    for k, name in enumerate(REGIONS):
        Jr = J[region == k]
        v = last["volume"][name]
        assert v["J_min"] == pytest.approx(Jr.min(), rel=1e-9)
        assert v["J_max"] == pytest.approx(Jr.max(), rel=1e-9)
        assert v["J_share_beyond_1pct"] == pytest.approx(float((np.abs(Jr - 1) > 0.01).mean()), abs=1e-12)
        run_v = s["volume"][name]
        assert run_v["J_min"] <= v["J_min"] and run_v["J_max"] >= v["J_max"]
        assert run_v["J_share_beyond_1pct_max"] >= v["J_share_beyond_1pct"]
    assert min(r["J_min"] for r in s["volume"].values()) == pytest.approx(s["J_min"])
    assert max(r["J_max"] for r in s["volume"].values()) == pytest.approx(s["J_max"])


@pytest.mark.xfail(strict=True, reason="known, not fixed: with G1 = G2 of 0.5-5 kPa the Q1P0 element's pointwise J "
                   "drifts far from its element dilatation (Gauss-point J 0.4-1.7 at theta ~ 1), and the tendons' "
                   "K = 2e7 Pa gives theta up to ~1.6 there; docs/knee_notebook.md 'Volume'")
def test_volume_within_one_percent_at_every_gauss_point(run):
    """The issue's invariant |J - 1| <= 1 % at every Gauss point of every kept state."""
    _, out = run
    s = json.loads((out / "summary.json").read_text())
    assert abs(s["J_min"] - 1) <= 0.01 and abs(s["J_max"] - 1) <= 0.01


def test_compare_on_the_knee_run(run):
    """`femuscle compare` on the real coarse run: the table's FE numbers are those of the run's own
    fibres.csv / lengths.csv (excursions from the activated 0 deg state to the last angle kept),
    and both figures are written."""
    import numpy as np

    from femuscle.analysis.comparison import compare_directory

    _, out = run
    compare_directory(out, parameter_sets=("rajagopal2016",))
    with open(out / "comparison.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    with open(out / "fibres.csv", newline="") as fh:
        fib = list(csv.DictReader(fh))
    with open(out / "lengths.csv", newline="") as fh:
        lens = list(csv.DictReader(fh))

    def pick(**match):
        hits = [float(r["value"]) for r in rows if all(r[k] == v for k, v in match.items())]
        assert len(hits) == 1, (match, len(hits))
        return hits[0]

    for m in ("rectus_femoris", "vastus_intermedius"):
        steps = sorted({int(r["step"]) for r in fib if r["muscle"] == m})
        angle = {int(r["step"]): float(r["knee_flexion_deg"]) for r in fib if r["muscle"] == m}
        ref = max(k for k in steps if angle[k] == 0.0)  # the activated 0 deg state: last ramp state
        last = steps[-1]
        length = {(int(r["step"]), r["fibre_id"]): float(r["length_m"]) for r in fib if r["muscle"] == m}
        ids = sorted({r["fibre_id"] for r in fib if r["muscle"] == m})
        exc = np.array([length[(last, i)] - length[(ref, i)] for i in ids])
        mtu = {int(r["step"]): float(r["length_m"]) for r in lens if r["muscle"] == m and r["part"] == "mtu"}
        span = max(abs(mtu[k] - mtu[ref]) for k in steps if k >= ref)
        assert pick(muscle=m, model="fe", quantity="mtu_excursion") == pytest.approx(span, rel=1e-9)
        for stat, fn in (("min", np.min), ("median", np.median), ("max", np.max)):
            assert pick(muscle=m, model="fe", quantity="fibre_excursion", statistic=stat) == pytest.approx(
                fn(exc), rel=1e-9, abs=1e-12)
    for png in ("comparison_excursions.png", "comparison_force_length.png"):
        data = (out / png).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
