"""femuscle.analysis.comparison and the `compare` CLI module on a synthetic results folder with
the CSV layout of ARCHITECTURE.md; the numbers in the table are checked against the arrays they
came from."""

from __future__ import annotations

import argparse
import csv
import json

import numpy as np
import pytest

from femuscle.analysis import cli_compare
from femuscle.analysis.comparison import (compare_directory, ligament_length, lumped_mtu_length,
                                          model_mtu_length, patella_segment_length, read_results)
from femuscle.errors import CaseError
from femuscle.lumped.hill import equilibrium, parameters

ANGLES = np.arange(0.0, 101.0, 10.0)
SHARES = {"rectus_femoris": [0.55, 0.6, 0.62, 0.7, 0.8], "vastus_intermedius": [0.5, 0.7, 0.9, 0.95]}


def fe_mtu(muscle: str, theta: np.ndarray) -> np.ndarray:
    """An FE path to the patella base chosen so that the fe_derived path equals Rajagopal's."""
    return model_mtu_length(muscle, theta) - patella_segment_length(muscle) - ligament_length(muscle, theta)


def write_run(root, muscles=("rectus_femoris", "vastus_intermedius"), summary=True):
    """Steps 0 (0°, before activation: different lengths) and 1 (0°, activated) then 10°..100°."""
    steps = [(0, 0.0)] + [(i + 1, a) for i, a in enumerate(ANGLES)]
    with open(root / "fibres.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["step", "knee_flexion_deg", "muscle", "fibre_id", "length_m", "stretch"])
        for m in muscles:
            d = fe_mtu(m, ANGLES) - fe_mtu(m, ANGLES)[0]
            for s, a in steps:
                k = int(round(a / 10.0))
                for j, share in enumerate(SHARES[m]):
                    length = 0.07 + 0.004 * j + share * d[k] + (0.01 if s == 0 else 0.0)
                    w.writerow([s, a, m, f"f{j}", repr(float(length)), repr(float(length / (0.07 + 0.004 * j)))])
    with open(root / "lengths.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["step", "knee_flexion_deg", "muscle", "part", "length_m"])
        for m in muscles:
            mtu = fe_mtu(m, ANGLES)
            d = mtu - mtu[0]
            for s, a in steps:
                k = int(round(a / 10.0))
                extra = 0.02 if s == 0 else 0.0
                w.writerow([s, a, m, "mtu", repr(float(mtu[k] + extra))])
                w.writerow([s, a, m, "belly", repr(float(0.25 + 0.9 * d[k] + extra))])
                w.writerow([s, a, m, "distal_aponeurosis", repr(float(0.15 + 0.02 * d[k]))])
                w.writerow([s, a, m, "quadriceps_tendon", repr(float(0.05 + 0.01 * d[k]))])
    if summary:
        (root / "summary.json").write_text(json.dumps({"schema_version": 1, "muscles": {
            m: {"aponeuroses": {"distal_aponeurosis": {}}, "tendons": {"quadriceps_tendon": {}}} for m in muscles}}))


def _table(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _pick(rows, **match):
    hits = [float(r["value"]) for r in rows if all(r[k] == v for k, v in match.items())]
    assert len(hits) == 1, (match, len(hits))
    return hits[0]


def test_path_pieces_from_knee_data():
    # RF: P2 -> P3 -> P4 on the patella (KNEE.md), hand-computed segment lengths
    p2, p3, p4 = np.array([0.01, 0.049, 0.0007]), np.array([0.0121, 0.0437, -0.001]), np.array([0.005, 0.00247, 3e-05])
    assert patella_segment_length("rectus_femoris") == pytest.approx(
        np.linalg.norm(p3 - p2) + np.linalg.norm(p4 - p3), rel=1e-14)
    assert float(ligament_length("vastus_intermedius", np.array([50.0]))[0]) == pytest.approx(0.0519)
    theta = np.array([0.0, 30.0, 100.0])
    np.testing.assert_allclose(lumped_mtu_length("rectus_femoris", theta, fe_mtu("rectus_femoris", theta)),
                               [0.5121, 0.5368, 0.5793], atol=1e-12)


def test_compare_table_matches_arrays(tmp_path):
    write_run(tmp_path)
    runs = read_results(tmp_path)
    assert runs["rectus_femoris"].knee_flexion_deg.tolist() == ANGLES.tolist()  # reference = step 1
    c = compare_directory(tmp_path, parameter_sets=("delp1990", "rajagopal2016"))
    rows = _table(tmp_path / "comparison.csv")
    for name in ("rectus_femoris", "vastus_intermedius"):
        mtu = fe_mtu(name, ANGLES)
        span = np.max(np.abs(mtu - mtu[0]))
        assert _pick(rows, muscle=name, model="fe", quantity="mtu_excursion") == pytest.approx(span, rel=1e-12)
        shares = np.array(SHARES[name])
        exc = shares * (mtu[-1] - mtu[0])
        for stat, fn in (("min", np.min), ("median", np.median), ("max", np.max)):
            assert _pick(rows, muscle=name, model="fe", quantity="fibre_excursion", statistic=stat) == \
                pytest.approx(fn(exc), rel=1e-10)
            assert _pick(rows, muscle=name, model="fe", quantity="fibre_excursion_normalised", statistic=stat) == \
                pytest.approx(fn(shares) * (mtu[-1] - mtu[0]) / span, rel=1e-10)
        assert _pick(rows, muscle=name, model="fe", quantity="belly_excursion_normalised") == pytest.approx(
            0.9 * (mtu[-1] - mtu[0]) / span, rel=1e-10)
        assert _pick(rows, muscle=name, model="fe", quantity="aponeurosis:distal_aponeurosis:strain") == \
            pytest.approx(0.02 * (mtu[-1] - mtu[0]) / 0.15, rel=1e-10)
        gamma = _pick(rows, muscle=name, model="fe", quantity="gamma_apon")
        assert gamma == pytest.approx(0.15 / 0.20, rel=1e-12)
        # the lumped rows are the hill.equilibrium numbers on the tabulated Rajagopal path
        lmt = model_mtu_length(name, ANGLES)
        p = parameters("rajagopal2016", name)
        eq = equilibrium(p, lmt, 0.2, tendon="elastic", curves="zajac1989")
        key = dict(muscle=name, model="lumped", parameter_set="rajagopal2016", curves="zajac1989", tendon="elastic")
        for path in ("fe_derived", "rajagopal2016_model"):
            fexc = _pick(rows, quantity="fibre_excursion", mtu_path=path, **key)
            assert fexc == pytest.approx(eq.fibre_length[-1] - eq.fibre_length[0], rel=1e-9)
            assert _pick(rows, quantity="fibre_excursion_normalised", mtu_path=path, **key) == pytest.approx(
                fexc / (lmt[-1] - lmt[0]), rel=1e-9)
            belly = eq.belly_length(gamma)
            assert _pick(rows, quantity="belly_excursion", mtu_path=path, **key) == pytest.approx(
                belly[-1] - belly[0], rel=1e-9)
        # seed 002 figure 7 ratio for the FE fibres: normalised x lumped MTU excursion / l0
        assert _pick(rows, muscle=name, model="fe", quantity="fibre_excursion_over_l0", statistic="max",
                     parameter_set="rajagopal2016") == pytest.approx(
            shares.max() * (mtu[-1] - mtu[0]) / span * (lmt[-1] - lmt[0]) / p.optimal_fibre_length, rel=1e-10)
    fibres = _table(tmp_path / "comparison_fibres.csv")
    assert len(fibres) == sum(len(v) for v in SHARES.values())
    md = (tmp_path / "comparison.md").read_text()
    assert "## rectus_femoris" in md and "## vastus_intermedius" in md and "rajagopal2016_model" in md
    mtu = fe_mtu("vastus_intermedius", ANGLES)
    exc = np.array(SHARES["vastus_intermedius"]) * (mtu[-1] - mtu[0])
    assert f"| FE | – | – | – | fe | {100 * exc.min():.2f} / {100 * np.median(exc):.2f} / {100 * exc.max():.2f} |" in md
    for png in ("comparison_excursions.png", "comparison_force_length.png"):
        data = (tmp_path / png).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    assert c.lumped and c.end_deg["rectus_femoris"] == 100.0


def test_cli_module(tmp_path, capsys):
    write_run(tmp_path, muscles=("vastus_intermedius",), summary=False)
    parser = argparse.ArgumentParser()
    cli_compare.add_arguments(parser)
    args = parser.parse_args([str(tmp_path), "--no-figures", "--parameter-sets", "gait2392", "--curves", "thelen2003"])
    assert cli_compare.run(args) == 0
    rows = _table(tmp_path / "comparison.csv")
    # without summary.json the part names decide: 'distal_aponeurosis' is an aponeurosis
    assert _pick(rows, muscle="vastus_intermedius", model="fe", quantity="gamma_apon") == pytest.approx(0.75)
    assert not (tmp_path / "comparison_excursions.png").exists()
    bad = parser.parse_args([str(tmp_path / "missing")])
    assert cli_compare.run(bad) == 2
    assert "not a results folder" in capsys.readouterr().err


def test_bad_results_folder(tmp_path):
    write_run(tmp_path)
    text = (tmp_path / "fibres.csv").read_text().replace("length_m", "len")
    (tmp_path / "fibres.csv").write_text(text)
    with pytest.raises(CaseError, match="missing column"):
        read_results(tmp_path)


def test_shifted_path_puts_rigid_fibres_at_optimum(tmp_path):
    write_run(tmp_path, muscles=("rectus_femoris",))
    from femuscle.analysis.comparison import compare
    c = compare(read_results(tmp_path), parameter_sets=("delp1990",), curve_families=("thelen2003",),
                tendons=("rigid",), optimum_deg=50.0)
    shifted = [lc for lc in c.lumped if lc.mtu_path == "shifted"]
    assert len(shifted) == 1
    k = int(np.flatnonzero(ANGLES == 50.0)[0])
    assert shifted[0].result.normalised_fibre_length[k] == pytest.approx(1.0, rel=1e-12)
    own = [lc for lc in c.lumped if lc.mtu_path == "rajagopal2016_model"][0]
    # same excursion as Rajagopal's own path, only the operating point moves
    np.testing.assert_allclose(np.diff(shifted[0].mtu_length), np.diff(own.mtu_length), atol=1e-14)


def test_fe_path_ending_at_the_tibia_is_used_as_is(tmp_path):
    """Told that the FE path already ends at the tibia, compare must not add the patella pieces:
    the synthetic path (which really ends at the patella base) is then shorter than the tendon
    slack length and the rigid-tendon model has no solution, which the notes say."""
    write_run(tmp_path, muscles=("vastus_intermedius",))
    from femuscle.analysis.comparison import compare
    runs = read_results(tmp_path)
    kw = dict(parameter_sets=("rajagopal2016",), curve_families=("zajac1989",), tendons=("rigid",),
              paths=("fe_derived",))
    assert np.min(runs["vastus_intermedius"].parts["mtu"]) < parameters("rajagopal2016", "vastus_intermedius").tendon_slack_length
    c = compare(runs, fe_mtu_ends="tibia", **kw)
    assert not c.lumped and any("tendon slack length" in n for n in c.notes)
    c = compare(runs, **kw)
    np.testing.assert_allclose(c.lumped[0].mtu_length, model_mtu_length("vastus_intermedius", ANGLES), atol=1e-12)


def test_reference_steps_start_at_the_activated_state_and_keep_the_last_held_state():
    """Step 0 and 1 at 0° (before / after activation), step 4 holds step 3's angle."""
    from femuscle.analysis.comparison import _reference_steps

    assert _reference_steps({0: 0.0, 1: 0.0, 2: 5.0, 3: 10.0, 4: 10.0, 5: 15.0}) == [1, 2, 4, 5]
