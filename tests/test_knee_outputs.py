"""Knee outputs against closed forms: moment arms (seed 002 eq. 5), excursions and normalised
excursions (eq. 6), embedded lengths under a homogeneous stretch, bone surfaces on disk."""

from __future__ import annotations

import numpy as np
import pytest

from femuscle.knee.assemble import _lines
from femuscle.analysis.excursions import excursion, max_excursion, moment_arm
from femuscle.knee.outputs import moment_arms, muscle_summary, write_bones_vtp
from femuscle.mesh.box import box_mesh


def test_moment_arm_of_a_quartic_path_is_its_derivative():
    """l(θ) a quartic: the 4th-order fit is exact, so the peak of dl/dθ is known in closed form."""
    th = np.radians(np.linspace(0, 100, 21))
    c = [0.003, -0.02, 0.01, 0.04, 0.45]  # m, per rad^k
    ln = np.polyval(c, th)
    out = moment_arms(th, ln)
    grid = np.linspace(0, th[-1], 200001)
    d = np.polyval(np.polyder(c), grid)
    assert out["moment_arm_peak_m"] == pytest.approx(d.max(), rel=1e-9)
    assert out["moment_arm_peak_deg"] == pytest.approx(np.degrees(grid[np.argmax(d)]), abs=1e-3)
    # central differences of a smooth series: within O(h^2) of the true derivative
    assert out["moment_arm_exact_peak_m"] == pytest.approx(d.max(), rel=5e-3)


def test_constant_moment_arm_pulley():
    """A pulley of radius r: l = l0 + r θ, ma = r everywhere."""
    th = np.radians(np.linspace(0, 100, 11))
    out = moment_arms(th, 0.4 + 0.035 * th)
    assert out["moment_arm_peak_m"] == pytest.approx(0.035, rel=1e-9)
    assert out["moment_arm_exact_peak_m"] == pytest.approx(0.035, rel=1e-9)
    assert moment_arms(th[:4], th[:4])["moment_arm_peak_m"] is None  # too few states



def test_summary_moment_arms_are_the_comparisons_and_take_the_last_held_state():
    """summary.json's moment arms are femuscle compare's (femuscle.analysis.excursions), and a state
    that repeats an angle (a held increment) replaces the one before it."""
    deg = np.arange(0.0, 101.0, 5.0)
    th = np.radians(deg)
    ln = 0.4 + 0.05 * np.sin(1.2 * th)
    ref = moment_arm(deg, ln)
    out = moment_arms(th, ln)
    assert out["moment_arm_peak_m"] == ref.peak_polynomial_m
    assert out["moment_arm_peak_deg"] == ref.peak_polynomial_deg
    assert out["moment_arm_exact_peak_m"] == ref.peak_exact_m
    # the 50 deg state held twice: the first copy is off by 1 mm, the last is the series' value
    held = np.insert(th, 10, th[10])
    lh = np.insert(ln, 10, ln[10] + 1e-3)
    assert moment_arms(held, lh) == out

def test_muscle_summary_excursions_and_normalisation():
    ang = np.array([0.0, 50.0, 100.0])
    mtu = np.array([0.40, 0.43, 0.45])
    parts = {"mtu": mtu, "belly": mtu - 0.1, "distal_aponeurosis": np.array([0.18, 0.19, 0.198]),
             "distal_tendon": np.array([0.05, 0.0502, 0.0504])}
    ref = np.array([0.08, 0.10])
    fib = np.array([[0.081, 0.100], [0.095, 0.120], [0.110, 0.135]])
    s = muscle_summary(ang, parts, fib, ref, 1.2, ["distal_aponeurosis"], ["distal_tendon"])
    assert s["mtu_excursion_m"] == pytest.approx(0.05)
    assert s["fibre_excursion_m"]["min"] == pytest.approx(0.029)
    assert s["fibre_excursion_m"]["max"] == pytest.approx(0.035)
    assert s["fibre_excursion_normalised"]["max"] == pytest.approx(0.035 / 0.05)
    assert s["fibre_excursion_spread_m"] == pytest.approx(0.006)
    assert s["fibre_stretch_range"]["max"] == pytest.approx(1.375)
    assert s["normalised_fibre_length_range"]["max"] == pytest.approx(1.375 / 1.2)
    assert s["fibre_excursion_over_optimal"]["min"] == pytest.approx(min(0.029 / 0.096, 0.035 / 0.12))
    assert s["aponeuroses"]["distal_aponeurosis"]["strain"] == pytest.approx(0.1)
    assert s["tendons"]["distal_tendon"]["length_change_m"] == pytest.approx(0.0004)
    # the same through femuscle compare's functions
    assert s["mtu_excursion_max_m"] == pytest.approx(max_excursion(ang, mtu))
    assert s["fibre_excursion_m"]["max"] == pytest.approx(excursion(ang, fib).max())
    # a held increment: the 50 deg state twice, the first copy's MTU 3 cm longer than any kept
    # state's; the last copy counts (counting the first would make the largest MTU excursion 6 cm)
    held = muscle_summary(np.insert(ang, 1, 50.0), {k: np.insert(v, 1, v[1] + 0.03) for k, v in parts.items()},
                          np.insert(fib, 1, fib[1] + 0.03, axis=0), ref, 1.2, ["distal_aponeurosis"],
                          ["distal_tendon"])
    def flat(d, pre=""):
        return ({f"{pre}{k}/{kk}": vv for k, v in d.items() for kk, vv in flat(v).items()}
                if isinstance(d, dict) else {"": d})

    for key in ("mtu_excursion_m", "mtu_excursion_max_m", "fibre_excursion_m", "fibre_excursion_normalised",
                "aponeuroses", "tendons", "belly_excursion_m"):
        assert flat({key: held[key]}) == pytest.approx(flat({key: s[key]})), key


def test_embedded_lengths_follow_a_homogeneous_stretch():
    """On a box whose template w is z, the centreline and the tendon/belly parts stretch with the
    mesh: a homogeneous stretch s along z multiplies every length by s."""
    mesh = box_mesh(2, 2, 10, (0.01, 0.01, 0.1))
    mesh.template_uvw = mesh.nodes / np.array([0.01, 0.01, 0.1])
    w = mesh.template_uvw[mesh.cells].mean(axis=1)[:, 2]
    mesh.element_sets["distal_tendon"] = np.flatnonzero(w > 0.8)
    mesh.element_sets["distal_aponeurosis"] = np.flatnonzero((w > 0.5) & (w < 0.8)
                                                             & (mesh.template_uvw[mesh.cells].mean(axis=1)[:, 1] > 0.5))
    lines, apos, tendons = _lines(mesh, 0, 21)
    x0 = mesh.nodes
    assert lines["mtu"].length(x0) == pytest.approx(0.1, rel=1e-8)
    assert lines["belly"].length(x0) == pytest.approx(0.08, rel=1e-8)
    assert lines["distal_tendon"].length(x0) == pytest.approx(0.02, rel=1e-7)
    assert lines["distal_aponeurosis"].length(x0) == pytest.approx(0.03, rel=1e-7)
    assert apos == ["distal_aponeurosis"] and tendons == ["distal_tendon"]
    x1 = x0 * np.array([0.95, 0.95, 1.1])
    for k in ("mtu", "belly", "distal_tendon", "distal_aponeurosis"):
        assert lines[k].length(x1) == pytest.approx(1.1 * lines[k].length(x0), rel=1e-9)


def test_bones_vtp_round_trip(tmp_path):
    import pyvista as pv

    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    p = tmp_path / "bones_0001.vtp"
    write_bones_vtp(p, [("femur", v, f), ("patella", v + 2.0, f)])
    poly = pv.read(p)
    assert poly.n_cells == 8 and poly.n_points == 8
    assert np.array_equal(np.asarray(poly.cell_data["bone"]), np.repeat([0, 1], 4))
    assert np.allclose(poly.points[4:], v + 2.0)
