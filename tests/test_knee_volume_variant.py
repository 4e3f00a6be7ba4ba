"""The coarse rf_vi with volume-conserving bulk moduli (cases/rf_vi_knee_volume_coarse.toml:
PHYSICS.md's rule K >= S_max / (3 tol), muscle 8e8 Pa, tendon and aponeurosis 4e9 Pa), end to end
through the CLI. Marked slow (about 4 min single-threaded; ``python -m pytest -m slow
tests/test_knee_volume_variant.py``).

It must reach 100 deg with the element dilatation theta within 1 % of 1 in every element of every
kept state (the Q1P0 element's volume variable; the shipped coarse file reaches theta 2.65 in the
tendons), with the contact and moment-arm invariants of tests/test_knee_regression.py. The
Gauss-point J is not bounded by it (docs/knee_notebook.md "Volume"), and the fibre excursions are not the
seed's (RF ~82 % of the MTU excursion, nearly uniform), so neither is asserted here.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("volume") / "run"
    r = subprocess.run([sys.executable, "-m", "femuscle.cli", "run", str(ROOT / "cases" / "rf_vi_knee_volume_coarse.toml"),
                        "--out", str(out), "--quiet"], capture_output=True, text=True, timeout=1800)
    return r, json.loads((out / "summary.json").read_text())


def test_reaches_100_degrees(run):
    r, s = run
    assert "Traceback" not in r.stderr
    assert r.returncode == 0, (r.stderr, s.get("last_knee_flexion_deg"))
    assert s["last_knee_flexion_deg"] == pytest.approx(100.0)


def test_element_volume_within_one_percent_in_every_state(run):
    """summary.json's theta range is over every element of every kept state."""
    _, s = run
    assert s["steps"] >= 20
    assert 0.99 <= s["theta_min"] and s["theta_max"] <= 1.01, (s["theta_min"], s["theta_max"])


def test_contact_and_moment_arms(run):
    _, s = run
    assert s["max_penetration_m"] <= 5e-4
    assert s["max_overlap_m"] <= 5e-4, s["overlap_m"]
    for m in ("rectus_femoris", "vastus_intermedius"):
        assert 0.02 <= s["muscles"][m]["moment_arm_peak_m"] <= 0.06
