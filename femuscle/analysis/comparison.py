"""FE-versus-lumped comparison of a knee-flexion run (seed 002 §2 end, figures 6 and 7;
PHYSICS.md §7–8; the results-folder layout of ARCHITECTURE.md).

Inputs, from a results folder ``DIR``:

* ``fibres.csv``  — step, knee_flexion_deg, muscle, fibre_id, length_m, stretch
* ``lengths.csv`` — step, knee_flexion_deg, muscle, part, length_m (part = ``mtu``, ``belly``
  or an aponeurosis / tendon name)
* ``summary.json`` (optional) — its ``muscles.<m>.aponeuroses`` and ``.tendons`` name the parts;
  without it, part names containing ``apon`` are aponeuroses and the others tendons.

The reference state is the last step at the smallest knee angle (the activated 0° state; the
activation ramp of step 0 happens at that angle), and the series runs on from there.

**The MTU length given to the lumped models.** The lumped parameter sets were fitted to paths
that run on past the patella to the tibial tuberosity (KNEE.md). The FE ``mtu`` length ends on
the patella base, so the ``fe_derived`` lumped path adds the patella-fixed segments (RF: P2→P3→P4,
VI: P3→P4, constant) and the patellar ligament P4→P5 (against knee flexion, Rajagopal 2016).
The ``rajagopal2016_model`` path is that model's own line-segment path (its wrap cylinder
included) — the path the rajagopal2016 parameters belong to; for the delp1990 and gait2392
sets it is only a stand-in (their own Delp 1990 geometry is not in this package), which the
report says. On that path the delp1990 and gait2392 fibres sit far beyond optimum (ℓ̃ ≈ 1.6–2.4:
their tendon slack lengths belong to shorter paths), so a third, labelled sensitivity path
``shifted`` (only when ``optimum_deg`` is given) moves Rajagopal's path by a constant so that
the rigid-tendon fibre is at ℓ0 at knee flexion ``optimum_deg``: same excursion, an operating
point chosen by the user.

Outputs: ``DIR/comparison.csv`` (long format), ``DIR/comparison_fibres.csv`` (per FE fibre),
``DIR/comparison.md``, ``DIR/comparison_excursions.png`` (seed 002 figure 6) and
``DIR/comparison_force_length.png`` (figure 7).
"""

from __future__ import annotations

import csv
import json
import math
import tomllib
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import resources
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline

from femuscle.analysis.excursions import (excursion, max_excursion, moment_arm, normalised_excursion_curve,
                                          part_changes)
from femuscle.errors import CaseError, FemuscleError, ParameterError
from femuscle.lumped.curves import curve_family
from femuscle.lumped.hill import Equilibrium, equilibrium, parameters

__all__ = [
    "MuscleRun",
    "LumpedCase",
    "Comparison",
    "read_results",
    "patella_segment_length",
    "ligament_length",
    "model_mtu_length",
    "lumped_mtu_length",
    "aponeurosis_fraction",
    "compare",
    "write_comparison",
    "compare_directory",
    "PATHS",
]

#: The MTU paths the lumped models can be driven with ("shifted" needs ``optimum_deg``).
PATHS = ("fe_derived", "rajagopal2016_model", "shifted")


# --------------------------------------------------------------------------- results folder
@dataclass
class MuscleRun:
    """One muscle of an FE knee run, from the reference (activated, smallest-angle) step on.

    knee_flexion_deg (n,), fibre_lengths and fibre_stretch (n, f) in m and dimensionless,
    fibre_ids (f), parts: name → (n,) lengths in m (``mtu``, ``belly``, aponeuroses, tendons).
    """

    name: str
    knee_flexion_deg: np.ndarray
    fibre_ids: list[str]
    fibre_lengths: np.ndarray
    fibre_stretch: np.ndarray
    parts: dict[str, np.ndarray]
    aponeuroses: list[str] = field(default_factory=list)
    tendons: list[str] = field(default_factory=list)


def _read_csv(path: Path, columns: tuple[str, ...]) -> list[dict[str, str]]:
    if not path.is_file():
        raise CaseError(f"{path}: missing (a results folder needs fibres.csv and lengths.csv)")
    with path.open(newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        missing = [c for c in columns if c not in (reader.fieldnames or [])]
        if missing:
            raise CaseError(f"{path}: missing column(s) {', '.join(missing)}; expected {','.join(columns)}")
        return list(reader)


def _float(row: dict[str, str], key: str, path: Path, line: int) -> float:
    try:
        value = float(row[key])
    except (TypeError, ValueError):
        raise CaseError(f"{path}:{line}: column {key!r} is not a number: {row.get(key)!r}") from None
    if not math.isfinite(value):
        raise CaseError(f"{path}:{line}: column {key!r} is not finite: {row[key]!r}")
    return value


def _reference_steps(step_angle: dict[int, float]) -> list[int]:
    """Steps from the last one at the smallest angle on, with strictly increasing angles: where
    later steps repeat an angle (held increments) the last of them is kept, as summary.json does."""
    steps = sorted(step_angle)
    lowest = min(step_angle.values())
    start = max(s for s in steps if step_angle[s] <= lowest + 1e-9)
    kept = [start]
    for s in steps:
        if s <= start:
            continue
        if step_angle[s] > step_angle[kept[-1]] + 1e-12:
            kept.append(s)
        elif abs(step_angle[s] - step_angle[kept[-1]]) <= 1e-12:
            kept[-1] = s
    return kept


def read_results(directory: str | Path) -> dict[str, MuscleRun]:
    """Load ``fibres.csv``, ``lengths.csv`` and (optionally) ``summary.json`` of a results folder."""
    root = Path(directory)
    if not root.is_dir():
        raise CaseError(f"{root}: not a results folder (no such directory)")
    fpath, lpath = root / "fibres.csv", root / "lengths.csv"
    frows = _read_csv(fpath, ("step", "knee_flexion_deg", "muscle", "fibre_id", "length_m", "stretch"))
    lrows = _read_csv(lpath, ("step", "knee_flexion_deg", "muscle", "part", "length_m"))
    summary: dict = {}
    spath = root / "summary.json"
    if spath.is_file():
        try:
            summary = json.loads(spath.read_text(encoding="utf-8"))
        except json.JSONDecodeError as exc:
            raise CaseError(f"{spath}: not valid JSON ({exc})") from None

    fibres: dict[str, dict[int, dict[str, tuple[float, float]]]] = {}
    angles: dict[str, dict[int, float]] = {}
    for i, row in enumerate(frows, start=2):
        m = row["muscle"]
        step = int(_float(row, "step", fpath, i))
        angles.setdefault(m, {})[step] = _float(row, "knee_flexion_deg", fpath, i)
        fibres.setdefault(m, {}).setdefault(step, {})[row["fibre_id"]] = (
            _float(row, "length_m", fpath, i), _float(row, "stretch", fpath, i))
    parts: dict[str, dict[int, dict[str, float]]] = {}
    for i, row in enumerate(lrows, start=2):
        m = row["muscle"]
        step = int(_float(row, "step", lpath, i))
        parts.setdefault(m, {}).setdefault(step, {})[row["part"]] = _float(row, "length_m", lpath, i)
        angles.setdefault(m, {}).setdefault(step, _float(row, "knee_flexion_deg", lpath, i))

    runs: dict[str, MuscleRun] = {}
    for m in sorted(set(fibres) | set(parts)):
        if m not in fibres:
            raise CaseError(f"{fpath}: no fibres for muscle {m!r} (it is in lengths.csv)")
        if m not in parts:
            raise CaseError(f"{lpath}: no lengths for muscle {m!r} (it is in fibres.csv)")
        steps = [s for s in _reference_steps(angles[m]) if s in fibres[m] and s in parts[m]]
        if len(steps) < 2:
            raise CaseError(f"{root}: muscle {m!r} has fewer than two steps after the reference state")
        ids = sorted(fibres[m][steps[0]])
        for s in steps:
            if sorted(fibres[m][s]) != ids:
                raise CaseError(f"{fpath}: muscle {m!r}, step {s}: the tracked fibres differ from step {steps[0]}")
        names = sorted(parts[m][steps[0]])
        if "mtu" not in names:
            raise CaseError(f"{lpath}: muscle {m!r} has no part 'mtu'")
        for s in steps:
            if sorted(parts[m][s]) != names:
                raise CaseError(f"{lpath}: muscle {m!r}, step {s}: the parts differ from step {steps[0]}")
        lengths = np.array([[fibres[m][s][f][0] for f in ids] for s in steps])
        stretch = np.array([[fibres[m][s][f][1] for f in ids] for s in steps])
        part_series = {p: np.array([parts[m][s][p] for s in steps]) for p in names}
        sm = summary.get("muscles", {}).get(m, {}) if isinstance(summary, dict) else {}
        others = [p for p in names if p not in ("mtu", "belly")]
        if isinstance(sm, dict) and ("aponeuroses" in sm or "tendons" in sm):
            apon = [p for p in others if p in (sm.get("aponeuroses") or {})]
            tend = [p for p in others if p in (sm.get("tendons") or {})]
        else:
            apon = [p for p in others if "apon" in p.lower()]
            tend = [p for p in others if p not in apon]
        runs[m] = MuscleRun(m, np.array([angles[m][s] for s in steps]), ids, lengths, stretch, part_series,
                            apon, tend)
    if not runs:
        raise CaseError(f"{root}: the results tables are empty")
    return runs


# --------------------------------------------------------------------------- lumped MTU paths
@lru_cache(maxsize=1)
def _paths() -> dict:
    return tomllib.loads(resources.files("femuscle.lumped").joinpath("data/paths.toml").read_text("utf-8"))


def _muscle_path(muscle: str) -> dict:
    table = _paths()
    if muscle not in table:
        raise ParameterError(f"no knee path data for muscle {muscle!r}; known: "
                             f"{', '.join(k for k in table if isinstance(table[k], dict))}")
    return table[muscle]


def patella_segment_length(muscle: str) -> float:
    """Length (m) of the patella-fixed path from the patella base to its apex (KNEE.md)."""
    pts = np.asarray(_muscle_path(muscle)["patella_points"], dtype=np.float64)
    return float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))


def _spline(muscle: str, key: str) -> CubicSpline:
    knots = np.asarray(_paths()["knee_flexion_deg"], dtype=np.float64)
    return CubicSpline(knots, np.asarray(_muscle_path(muscle)[key], dtype=np.float64), bc_type="natural")


def _check_range(knee_flexion_deg: np.ndarray) -> np.ndarray:
    theta = np.asarray(knee_flexion_deg, dtype=np.float64)
    knots = _paths()["knee_flexion_deg"]
    if np.any(theta < knots[0] - 1e-9) or np.any(theta > knots[-1] + 1e-9):
        raise ParameterError(f"knee flexion outside the tabulated range {knots[0]}–{knots[-1]} deg")
    return theta


def ligament_length(muscle: str, knee_flexion_deg: np.ndarray) -> np.ndarray:
    """Patellar ligament P4→P5 (m) at knee flexion (deg): natural cubic spline of KNEE.md's table."""
    return _spline(muscle, "ligament_length")(_check_range(knee_flexion_deg))


def model_mtu_length(muscle: str, knee_flexion_deg: np.ndarray) -> np.ndarray:
    """Rajagopal 2016's own MTU length (m) at knee flexion (deg), spline of KNEE.md's table."""
    return _spline(muscle, "model_mtu_length")(_check_range(knee_flexion_deg))


def lumped_mtu_length(muscle: str, knee_flexion_deg: np.ndarray, fe_mtu_length: np.ndarray) -> np.ndarray:
    """FE path to the patella base + patella-fixed segments + patellar ligament, m."""
    fe = np.asarray(fe_mtu_length, dtype=np.float64)
    return fe + patella_segment_length(muscle) + ligament_length(muscle, knee_flexion_deg)


def aponeurosis_fraction(run: MuscleRun, start_deg: float | None = None) -> float:
    """γ_apon = Σ aponeurosis / (Σ aponeurosis + Σ tendon) lengths of the FE run at the reference."""
    if not run.aponeuroses or not run.tendons:
        raise ParameterError(f"muscle {run.name!r}: gamma_apon needs aponeurosis and tendon lengths in "
                             "lengths.csv; give it explicitly")
    apon = sum(run.parts[p][0] for p in run.aponeuroses)
    tend = sum(run.parts[p][0] for p in run.tendons)
    return float(apon / (apon + tend))


# --------------------------------------------------------------------------- comparison
@dataclass
class LumpedCase:
    """One lumped evaluation along a muscle's knee series."""

    muscle: str
    parameter_set: str
    curves: str
    tendon: str
    mtu_path: str
    gamma_apon: float
    knee_flexion_deg: np.ndarray
    mtu_length: np.ndarray
    result: Equilibrium


@dataclass
class Comparison:
    """Rows of the comparison table plus the arrays behind them (for figures and tests)."""

    rows: list[dict]
    fibre_rows: list[dict]
    runs: dict[str, MuscleRun]
    lumped: list[LumpedCase]
    start_deg: float
    end_deg: dict[str, float]
    activation: float
    notes: list[str]


def _row(muscle, model, quantity, value, unit, statistic="", parameter_set="", curves="", tendon="",
         mtu_path="") -> dict:
    return {"muscle": muscle, "model": model, "parameter_set": parameter_set, "curves": curves,
            "tendon": tendon, "mtu_path": mtu_path, "quantity": quantity, "statistic": statistic,
            "value": float(value), "unit": unit}


def compare(runs: dict[str, MuscleRun], activation: float = 0.2,
            parameter_sets: tuple[str, ...] = ("delp1990", "gait2392", "rajagopal2016"),
            curve_families: tuple[str, ...] = ("zajac1989", "thelen2003"),
            tendons: tuple[str, ...] = ("rigid", "elastic"), paths: tuple[str, ...] = PATHS,
            gamma_apon: float | None = None, start_deg: float = 0.0, end_deg: float = 100.0,
            optimum_deg: float | None = None, fe_mtu_ends: str = "patella_base") -> Comparison:
    """Build the comparison of every muscle of ``runs`` with the lumped models.

    ``fe_mtu_ends``: where the FE ``mtu`` path ends — ``"patella_base"`` (the quadriceps tendon's
    insertion; the patella segments and the ligament are added) or ``"tibia"`` (used as is)."""
    if fe_mtu_ends not in ("patella_base", "tibia"):
        raise ParameterError(f"compare: fe_mtu_ends must be 'patella_base' or 'tibia', got {fe_mtu_ends!r}")
    if not 0.0 <= activation <= 1.0:
        raise ParameterError(f"compare: activation must be in [0, 1], got {activation}")
    for p in paths:
        if p not in PATHS:
            raise ParameterError(f"compare: unknown MTU path {p!r}; known: {', '.join(PATHS)}")
    if optimum_deg is None:
        paths = tuple(p for p in paths if p != "shifted")
    rows: list[dict] = []
    fibre_rows: list[dict] = []
    lumped: list[LumpedCase] = []
    notes: list[str] = []
    ends: dict[str, float] = {}
    for name, run in runs.items():
        theta = run.knee_flexion_deg
        if theta[0] > start_deg + 1e-9:
            raise ParameterError(f"muscle {name!r}: the run starts at {theta[0]:g} deg, after {start_deg:g} deg")
        end = min(end_deg, float(theta[-1]))
        if end < end_deg - 1e-9:
            notes.append(f"{name}: the run ends at {theta[-1]:g} deg; excursions are to {end:g} deg, not {end_deg:g}.")
        ends[name] = end
        mtu = run.parts["mtu"]
        span = max_excursion(theta, mtu, start_deg, end)
        exc = np.atleast_1d(excursion(theta, run.fibre_lengths, start_deg, end))
        stats = {"min": np.min(exc), "median": np.median(exc), "max": np.max(exc)}
        rows.append(_row(name, "fe", "mtu_excursion", span, "m", mtu_path="fe"))
        for k, v in stats.items():
            rows.append(_row(name, "fe", "fibre_excursion", v, "m", k, mtu_path="fe"))
            rows.append(_row(name, "fe", "fibre_excursion_normalised", v / span, "1", k, mtu_path="fe"))
        if "belly" in run.parts:
            b = float(excursion(theta, run.parts["belly"], start_deg, end))
            rows.append(_row(name, "fe", "belly_excursion", b, "m", mtu_path="fe"))
            rows.append(_row(name, "fe", "belly_excursion_normalised", b / span, "1", mtu_path="fe"))
        pc = part_changes(theta, {p: run.parts[p] for p in run.aponeuroses + run.tendons}, start_deg, end)
        for p, d in pc.items():
            kind = "aponeurosis" if p in run.aponeuroses else "tendon"
            rows.append(_row(name, "fe", f"{kind}:{p}:length_change", d["length_change_m"], "m", mtu_path="fe"))
            rows.append(_row(name, "fe", f"{kind}:{p}:strain", d["strain"], "1", mtu_path="fe"))
        rows.append(_row(name, "fe", "fibre_stretch", np.min(run.fibre_stretch), "1", "min", mtu_path="fe"))
        rows.append(_row(name, "fe", "fibre_stretch", np.max(run.fibre_stretch), "1", "max", mtu_path="fe"))
        if theta.size >= 5:
            ma = moment_arm(theta, mtu)
            rows.append(_row(name, "fe", "moment_arm_peak_polynomial", ma.peak_polynomial_m, "m", mtu_path="fe"))
            rows.append(_row(name, "fe", "moment_arm_peak_polynomial_angle", ma.peak_polynomial_deg, "deg", mtu_path="fe"))
            rows.append(_row(name, "fe", "moment_arm_peak_exact", ma.peak_exact_m, "m", mtu_path="fe"))
            rows.append(_row(name, "fe", "moment_arm_peak_exact_angle", ma.peak_exact_deg, "deg", mtu_path="fe"))

        if gamma_apon is not None:
            gamma = float(gamma_apon)
        else:
            try:
                gamma = aponeurosis_fraction(run)
            except ParameterError:
                gamma = 0.0
                notes.append(f"{name}: no aponeurosis/tendon lengths in the run; gamma_apon = 0 "
                             "(lumped belly = fibre projection only).")
        rows.append(_row(name, "fe", "gamma_apon", gamma, "1", mtu_path="fe"))

        mtu_paths = {}
        if "fe_derived" in paths:
            mtu_paths["fe_derived"] = (lumped_mtu_length(name, theta, mtu) if fe_mtu_ends == "patella_base"
                                       else mtu.copy())
        if "rajagopal2016_model" in paths:
            mtu_paths["rajagopal2016_model"] = model_mtu_length(name, theta)
        per_fibre = {f: {"muscle": name, "fibre_id": f, "fibre_excursion_m": float(e),
                         "fibre_excursion_normalised": float(e / span)}
                     for f, e in zip(run.fibre_ids, exc)}
        for set_name in parameter_sets:
            p = parameters(set_name, name)
            if "shifted" in paths:
                own = model_mtu_length(name, theta)
                at_opt = float(model_mtu_length(name, np.array([optimum_deg]))[0])
                mtu_paths["shifted"] = own - at_opt + p.tendon_slack_length + \
                    p.optimal_fibre_length * math.cos(p.pennation_at_optimal)
            # seed 002 figure 7: Δℓ_fibre/ℓ0 with the lumped model's MTU excursion for both models
            if "fe_derived" in mtu_paths:
                lspan = max_excursion(theta, mtu_paths["fe_derived"], start_deg, end)
                for k, v in stats.items():
                    rows.append(_row(name, "fe", "fibre_excursion_over_l0", v / span * lspan / p.optimal_fibre_length,
                                     "1", k, parameter_set=set_name, mtu_path="fe_derived"))
                for f, e in zip(run.fibre_ids, exc):
                    per_fibre[f][f"over_l0_{set_name}"] = float(e / span * lspan / p.optimal_fibre_length)
            for path_name, lmt in mtu_paths.items():
                lspan = max_excursion(theta, lmt, start_deg, end)
                for fam in curve_families:
                    for tendon in tendons:
                        key = dict(parameter_set=set_name, curves=fam, tendon=tendon, mtu_path=path_name)
                        try:
                            eq = equilibrium(p, lmt, activation, tendon=tendon, curves=fam)
                        except FemuscleError as exc_:
                            notes.append(f"{name} {set_name} {fam} {tendon} {path_name}: no lumped solution ({exc_}).")
                            continue
                        lumped.append(LumpedCase(name, set_name, fam, tendon, path_name, gamma, theta, lmt, eq))
                        fexc = float(excursion(theta, eq.fibre_length, start_deg, end))
                        bexc = float(excursion(theta, eq.belly_length(gamma), start_deg, end))
                        texc = float(excursion(theta, eq.tendon_length, start_deg, end))
                        rows += [
                            _row(name, "lumped", "mtu_excursion", lspan, "m", **key),
                            _row(name, "lumped", "fibre_excursion", fexc, "m", **key),
                            _row(name, "lumped", "fibre_excursion_normalised", fexc / lspan, "1", **key),
                            _row(name, "lumped", "fibre_excursion_over_l0", fexc / p.optimal_fibre_length, "1", **key),
                            _row(name, "lumped", "belly_excursion", bexc, "m", **key),
                            _row(name, "lumped", "belly_excursion_normalised", bexc / lspan, "1", **key),
                            _row(name, "lumped", "tendon_length_change", texc, "m", **key),
                            _row(name, "lumped", "aponeurosis_length_change", gamma * texc, "m", **key),
                            _row(name, "lumped", "external_tendon_length_change", (1.0 - gamma) * texc, "m", **key),
                            _row(name, "lumped", "normalised_fibre_length", np.min(eq.normalised_fibre_length), "1",
                                 "min", **key),
                            _row(name, "lumped", "normalised_fibre_length", np.max(eq.normalised_fibre_length), "1",
                                 "max", **key),
                        ]
                        if eq.multiple_equilibria.any():
                            notes.append(f"{name} {set_name} {fam} {tendon} {path_name}: several equilibria at "
                                         f"{int(eq.multiple_equilibria.sum())} angle(s); the branch continuous with "
                                         "the previous angle was taken.")
        fibre_rows.extend(per_fibre.values())
    return Comparison(rows, fibre_rows, runs, lumped, start_deg, ends, activation, notes)


# --------------------------------------------------------------------------- writers
def _value(rows, **match) -> float | None:
    for r in rows:
        if all(r.get(k) == v for k, v in match.items()):
            return r["value"]
    return None


def _markdown(c: Comparison) -> str:
    out = ["# FE versus lumped fibre excursions", "",
           f"Activation {c.activation:g} for the lumped models; excursions from {c.start_deg:g}° to the end "
           "angle below. Normalised = excursion / maximum MTU excursion of the same model and path "
           "(seed 002 eqs. 6 and 8). Δℓ/ℓ0 uses each parameter set's optimal fibre length ℓ0 and, as in "
           "seed 002 §4, the lumped (fe_derived) MTU excursion for both models. Seed 002: RF fibres "
           "3.1–4.0 cm = 55–70 % (lumped 86 %), VI 2.7–4.7 cm = 55–98 % (lumped 97 %); Δℓ/ℓ0 RF "
           "0.46–0.59 vs 0.73, VI 0.41–0.73 vs 0.73 (its ℓ0 from Wickiewicz et al. 1983).", "",
           "MTU paths: `fe` = the FE centreline to the patella base; `fe_derived` = that plus the "
           "patella-fixed segments and the patellar ligament (KNEE.md); `rajagopal2016_model` = "
           "Rajagopal 2016's own path — the path of the rajagopal2016 set only, a stand-in for the "
           "others (Delp 1990's geometry is not available here); `shifted` = Rajagopal's path moved "
           "so that the rigid-tendon fibre is at ℓ0 at the chosen angle (a sensitivity check of the "
           "operating point, not a published path).", ""]
    for name, run in c.runs.items():
        rows = [r for r in c.rows if r["muscle"] == name]
        out += [f"## {name} (0–{c.end_deg[name]:g}°)", ""]
        span = _value(rows, model="fe", quantity="mtu_excursion")
        g = _value(rows, model="fe", quantity="gamma_apon")
        out += [f"FE: MTU excursion {100 * span:.2f} cm, {len(run.fibre_ids)} fibres, γ_apon = {g:.3f}.", ""]
        out += ["| model | set | curves | tendon | MTU path | Δℓ_fibre (cm) min / median / max | % of MTU | "
                "belly % | Δℓ/ℓ0 min / median / max |", "|---|---|---|---|---|---|---|---|---|"]
        fe = [_value(rows, model="fe", quantity="fibre_excursion", statistic=s) for s in ("min", "median", "max")]
        fen = [_value(rows, model="fe", quantity="fibre_excursion_normalised", statistic=s) for s in ("min", "median", "max")]
        belly = _value(rows, model="fe", quantity="belly_excursion_normalised")
        btxt = f"{100 * belly:.0f}" if belly is not None else "–"
        out.append(f"| FE | – | – | – | fe | {' / '.join(f'{100 * v:.2f}' for v in fe)} | "
                   f"{' / '.join(f'{100 * v:.0f}' for v in fen)} | {btxt} | see below |")
        for r in rows:
            if r["model"] == "fe" and r["quantity"] == "fibre_excursion_over_l0" and r["statistic"] == "min":
                vals = [_value(rows, model="fe", quantity="fibre_excursion_over_l0", statistic=s,
                               parameter_set=r["parameter_set"]) for s in ("min", "median", "max")]
                out.append(f"| FE | {r['parameter_set']} (ℓ0) | – | – | fe_derived | – | – | – | "
                           f"{' / '.join(f'{v:.2f}' for v in vals)} |")
        for lc in c.lumped:
            if lc.muscle != name:
                continue
            key = dict(model="lumped", parameter_set=lc.parameter_set, curves=lc.curves, tendon=lc.tendon,
                       mtu_path=lc.mtu_path)
            fx = _value(rows, quantity="fibre_excursion", **key)
            fn = _value(rows, quantity="fibre_excursion_normalised", **key)
            bn = _value(rows, quantity="belly_excursion_normalised", **key)
            fl = _value(rows, quantity="fibre_excursion_over_l0", **key)
            out.append(f"| lumped | {lc.parameter_set} | {lc.curves} | {lc.tendon} | {lc.mtu_path} | "
                       f"{100 * fx:.2f} | {100 * fn:.0f} | {100 * bn:.0f} | {fl:.2f} |")
        parts = [r for r in rows if r["model"] == "fe" and r["quantity"].endswith(":length_change")]
        if parts:
            out += ["", "| FE part | length change (cm) | strain (%) |", "|---|---|---|"]
            for r in parts:
                strain = _value(rows, model="fe", quantity=r["quantity"].replace(":length_change", ":strain"))
                out.append(f"| {r['quantity'].rsplit(':', 1)[0]} | {100 * r['value']:.2f} | {100 * strain:.1f} |")
        ma = _value(rows, model="fe", quantity="moment_arm_peak_polynomial")
        if ma is not None:
            out += ["", f"FE moment-arm peak: {100 * ma:.2f} cm at "
                    f"{_value(rows, model='fe', quantity='moment_arm_peak_polynomial_angle'):.1f}° (4th-order "
                    f"polynomial), {100 * _value(rows, model='fe', quantity='moment_arm_peak_exact'):.2f} cm at "
                    f"{_value(rows, model='fe', quantity='moment_arm_peak_exact_angle'):g}° (finite differences)."]
        out.append("")
    if c.notes:
        out += ["## Notes", ""] + [f"- {n}" for n in c.notes] + [""]
    return "\n".join(out)


def _figures(c: Comparison, directory: Path, figure_set: str, figure_curves: str) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(c.runs)
    written = []
    fig, axes = plt.subplots(len(names), 2, figsize=(10, 3.6 * len(names)), squeeze=False, sharey="row")
    for i, name in enumerate(names):
        run = c.runs[name]
        theta = run.knee_flexion_deg
        end = c.end_deg[name]
        mtu = run.parts["mtu"]
        ax = axes[i, 0]
        fib = normalised_excursion_curve(theta, run.fibre_lengths, mtu, c.start_deg, end)
        ax.plot(theta, fib, color="0.7", lw=0.6)
        ax.plot(theta, np.median(fib, axis=1), color="C2", lw=2, label="fibres (median; grey: each)")
        ax.plot(theta, normalised_excursion_curve(theta, mtu, mtu, c.start_deg, end), "k", lw=2, label="MTU")
        if "belly" in run.parts:
            ax.plot(theta, normalised_excursion_curve(theta, run.parts["belly"], mtu, c.start_deg, end), "C0",
                    lw=2, label="belly")
        ax.set_title(f"{name}: FE")
        ax.set_ylabel("excursion / max MTU excursion")
        ax.legend(fontsize=7)
        ax = axes[i, 1]
        first = True
        for lc in c.lumped:
            if lc.muscle != name or lc.curves != figure_curves or lc.mtu_path != "fe_derived":
                continue
            style = "-" if lc.tendon == "elastic" else ":"
            colour = {"delp1990": "C3", "gait2392": "C1", "rajagopal2016": "C4"}.get(lc.parameter_set, "C5")
            if first:
                ax.plot(theta, normalised_excursion_curve(theta, lc.mtu_length, lc.mtu_length, c.start_deg, end),
                        "k", lw=2, label="MTU (fe_derived)")
                first = False
            if lc.parameter_set == figure_set and lc.tendon == "elastic":
                ax.plot(theta, normalised_excursion_curve(theta, lc.result.belly_length(lc.gamma_apon),
                                                          lc.mtu_length, c.start_deg, end), "C0", lw=2,
                        label=f"belly ({figure_set})")
            ax.plot(theta, normalised_excursion_curve(theta, lc.result.fibre_length, lc.mtu_length, c.start_deg, end),
                    style, color=colour, label=f"fibres {lc.parameter_set} {lc.tendon}")
        ax.set_title(f"{name}: lumped ({figure_curves}, a = {c.activation:g})")
        ax.legend(fontsize=7)
        for ax in axes[i]:
            ax.set_xlabel("knee flexion (deg)")
            ax.grid(alpha=0.3)
    fig.tight_layout()
    p6 = directory / "comparison_excursions.png"
    fig.savefig(p6, dpi=110)
    plt.close(fig)
    written.append(p6)

    fam = curve_family(figure_curves)
    fig, axes = plt.subplots(1, len(names), figsize=(5.5 * len(names), 4), squeeze=False)
    for i, name in enumerate(names):
        ax = axes[0, i]
        hi = 1.6
        rows = [r for r in c.fibre_rows if r["muscle"] == name]
        key = f"over_l0_{figure_set}"
        lcs = [lc for lc in c.lumped if lc.muscle == name and lc.parameter_set == figure_set
               and lc.curves == figure_curves and lc.tendon == "elastic" and lc.mtu_path == "fe_derived"]
        if lcs and rows and key in rows[0]:
            lc = lcs[0]
            x0 = float(lc.result.normalised_fibre_length[0])
            ratio = float(excursion(lc.knee_flexion_deg, lc.result.fibre_length, c.start_deg, c.end_deg[name])
                          / lc.result.params.optimal_fibre_length)
            ratios = np.array([r[key] for r in rows])
            levels = np.linspace(0.15, 0.85, ratios.size)
            for y, rr in zip(levels, np.sort(ratios)):
                ax.plot([x0, x0 + rr], [y, y], color="0.5", lw=2)
            ax.plot([x0, x0 + ratio], [0.95, 0.95], color="C3", lw=4,
                    label=f"lumped {figure_set}: {ratio:.2f}")
            ax.plot([], [], color="0.5", lw=2, label=f"FE fibres: {ratios.min():.2f}–{ratios.max():.2f}")
            hi = max(hi, x0 + max(ratio, float(ratios.max())) + 0.05)
            ax.set_title(f"{name}: Δℓ_fibre/ℓ0 (ℓ0 of {figure_set}); bars start at the\n"
                         "lumped fibre length at the start angle (conceptual, as seed 002 fig. 7)", fontsize=8)
            ax.legend(fontsize=7, loc="lower center")
        else:
            ax.set_title(f"{name}: no lumped solution for {figure_set}", fontsize=8)
        x = np.linspace(0.4, hi, 400)
        ax.plot(x, fam.active(x), "k", lw=1)
        ax.set_xlim(0.4, hi)
        ax.set_xlabel("normalised fibre length ℓ/ℓ0")
        ax.set_ylabel("normalised active force")
        ax.set_ylim(0, 1.05)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    p7 = directory / "comparison_force_length.png"
    fig.savefig(p7, dpi=110)
    plt.close(fig)
    written.append(p7)
    return written


def write_comparison(c: Comparison, directory: str | Path, figures: bool = True,
                     figure_set: str = "rajagopal2016", figure_curves: str = "zajac1989") -> list[Path]:
    """Write comparison.csv, comparison_fibres.csv, comparison.md (and the two PNGs) into ``directory``."""
    root = Path(directory)
    root.mkdir(parents=True, exist_ok=True)
    written = []
    path = root / "comparison.csv"
    columns = ["muscle", "model", "parameter_set", "curves", "tendon", "mtu_path", "quantity", "statistic",
               "value", "unit"]
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=columns)
        w.writeheader()
        for r in c.rows:
            w.writerow({**r, "value": repr(r["value"])})
    written.append(path)
    path = root / "comparison_fibres.csv"
    keys: list[str] = []
    for r in c.fibre_rows:
        keys += [k for k in r if k not in keys]
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in c.fibre_rows:
            w.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in r.items()})
    written.append(path)
    path = root / "comparison.md"
    path.write_text(_markdown(c), encoding="utf-8")
    written.append(path)
    if figures:
        written += _figures(c, root, figure_set, figure_curves)
    return written


def compare_directory(directory: str | Path, figures: bool = True, **kwargs) -> Comparison:
    """Read a results folder, compare, and write the outputs into it."""
    figure_set = kwargs.pop("figure_set", "rajagopal2016")
    figure_curves = kwargs.pop("figure_curves", "zajac1989")
    c = compare(read_results(directory), **kwargs)
    write_comparison(c, directory, figures=figures, figure_set=figure_set, figure_curves=figure_curves)
    return c
