"""The rf_vi with the element volumes held, end to end through the CLI: the coarse mesh in both ways,
cases/rf_vi_knee_volume_coarse.toml (PHYSICS.md's rule K >= S_max / (3 tol): muscle 8e8 Pa, tendon
and aponeurosis 4e9 Pa) and cases/rf_vi_knee_volume_al_coarse.toml (volume multipliers with
volume_tolerance = 0.01 and K = 2e8 Pa; docs/knee_notebook.md "Volume multipliers"), and the same
multipliers on the default mesh, cases/rf_vi_knee_volume_al.toml (docs/knee_notebook.md "The hole in
the blend"). Marked slow (the coarse ones about 2 min each with two threads, the default-mesh one
about 50 min; ``python -m pytest -m slow tests/test_knee_volume_variant.py``).

Each must reach 100 deg with the element dilatation theta within 1 % of 1 in every element of
every kept state (the Q1P0 element's volume variable; rf_vi_knee_vi5kpa_coarse.toml, which these files
vary, reaches theta 2.65 in the tendons), recomputed here from every state's VTU displacements,
with the contact and moment-arm invariants of tests/test_knee_regression.py. The Gauss-point J is
not bounded by it (docs/knee_notebook.md "Volume"), and the fibre excursions are not the seed's (RF ~83 %
of the MTU excursion, nearly uniform), so neither is asserted here.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module", params=["rf_vi_knee_volume_coarse", "rf_vi_knee_volume_al_coarse",
                                        "rf_vi_knee_volume_al"])
def run(request, tmp_path_factory):
    out = tmp_path_factory.mktemp("volume") / "run"
    r = subprocess.run([sys.executable, "-m", "femuscle.cli", "run", str(ROOT / "cases" / f"{request.param}.toml"),
                        "--out", str(out), "--quiet"], capture_output=True, text=True,
                       timeout=3 * 3600 if request.param == "rf_vi_knee_volume_al" else 1800)
    return r, json.loads((out / "summary.json").read_text()), out


def test_reaches_100_degrees(run):
    r, s, _ = run
    assert "Traceback" not in r.stderr
    assert r.returncode == 0, (r.stderr, s.get("last_knee_flexion_deg"))
    assert s["last_knee_flexion_deg"] == pytest.approx(100.0)


def test_element_volume_within_one_percent_in_every_state(run):
    """summary.json's theta range is over every element of every kept state; the same from the
    VTUs' displacements, without the solver's figures."""
    import meshio

    from femuscle.mesh.hexmesh import HexMesh
    from femuscle.mesh.quality import element_volumes

    _, s, out = run
    assert s["steps"] >= 20
    assert 0.99 <= s["theta_min"] and s["theta_max"] <= 1.01, (s["theta_min"], s["theta_max"])
    if s["volume_control"] is not None:
        assert s["volume_control"]["states_beyond_tolerance"] == []
    ref = None
    for path in sorted((out / "steps").glob("step_*.vtu")):
        m = meshio.read(path)
        cells = m.cells_dict["hexahedron"]
        if ref is None:
            ref = element_volumes(HexMesh(nodes=m.points - m.point_data["displacement"], cells=cells))
        theta = element_volumes(HexMesh(nodes=m.points, cells=cells)) / ref
        assert np.abs(theta - 1.0).max() <= 0.01, path


def test_contact_and_moment_arms(run):
    _, s, _ = run
    assert s["max_penetration_m"] <= 5e-4
    assert s["max_overlap_m"] <= 5e-4, s["overlap_m"]
    for m in ("rectus_femoris", "vastus_intermedius"):
        assert 0.02 <= s["muscles"][m]["moment_arm_peak_m"] <= 0.06
