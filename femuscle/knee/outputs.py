"""Outputs of a knee-flexion run (PHYSICS.md §7; seed 002 §2 end, eqs. 5-6), written per step.

:class:`KneeOutputs` is the solver callback of a knee run. It wraps a
:class:`femuscle.io.results.ResultsWriter` (VTU, run.pvd, reactions.csv, fibres.csv,
checkpoint), handing it each state with its time replaced by the knee flexion in degrees, and adds
``lengths.csv`` (long format: mtu, belly, each aponeurosis and tendon), ``forces.csv`` (muscle
force and knee-extension moment from the attachment reactions), ``steps/bones_NNNN.vtp`` and the
knee keys of ``summary.json`` (see :func:`muscle_summary`).
"""

from __future__ import annotations

import csv
import io
import json
import os
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from femuscle.analysis.excursions import excursion, max_excursion, moment_arm, part_changes
from femuscle.contact.overlap import OUTSIDE_DISTANCE_M, contact_outside, max_overlap
from femuscle.fem.assembly import scatter_vector
from femuscle.io.atomic import write_atomic, write_text_atomic
from femuscle.knee.assemble import REGIONS, KneeProblem, knee_deg

TRI = 5  # VTK_TRIANGLE


def _stats(a) -> dict[str, float] | None:
    a = np.asarray(a, dtype=np.float64)
    if a.size == 0:
        return None
    return {"min": float(a.min()), "median": float(np.median(a)), "max": float(a.max())}


def _last_per_angle(angles: np.ndarray) -> np.ndarray:
    """Mask of the states kept when several share an angle (held increments): the last of each."""
    a = np.asarray(angles, dtype=np.float64)
    return np.append(np.diff(a) > 1e-12, True) if a.size else np.zeros(0, bool)


def moment_arms(theta_rad: np.ndarray, length_m: np.ndarray) -> dict[str, Any]:
    """Knee-extension moment arm ma = d l_mt / d theta (seed 002 eq. 5, virtual work) by a 4th-order
    polynomial fit (m), and by the exact derivative of the computed lengths (second-order finite
    differences), as :func:`femuscle.analysis.excursions.moment_arm` computes them for
    ``femuscle compare``. Peaks in m and deg; None with fewer than 5 distinct angles. Where states
    share an angle (held increments) the last of them counts, as in ``femuscle compare``."""
    th = np.asarray(theta_rad, dtype=np.float64)
    ln = np.asarray(length_m, dtype=np.float64)
    out: dict[str, Any] = {"moment_arm_peak_m": None, "moment_arm_peak_deg": None,
                           "moment_arm_exact_peak_m": None, "moment_arm_exact_peak_deg": None}
    keep = _last_per_angle(th)
    if int(keep.sum()) < 5 or np.any(np.diff(th[keep]) <= 0.0):
        return out
    ma = moment_arm(np.degrees(th[keep]), ln[keep])
    out["moment_arm_peak_m"], out["moment_arm_peak_deg"] = ma.peak_polynomial_m, ma.peak_polynomial_deg
    out["moment_arm_exact_peak_m"], out["moment_arm_exact_peak_deg"] = ma.peak_exact_m, ma.peak_exact_deg
    return out


def muscle_summary(angles_deg: np.ndarray, parts: dict[str, np.ndarray], fibres: np.ndarray,
                   fibre_ref: np.ndarray, lambda_ofl: float, aponeuroses: list[str], tendons: list[str],
                   forces: np.ndarray | None = None, moments: np.ndarray | None = None) -> dict[str, Any]:
    """Summary of one muscle over the states from the activated start (index 0) on.

    angles_deg (S,); parts {part: (S,) m}; fibres (S, F) fibre lengths (m); fibre_ref (F,) their
    lengths in the meshed (unloaded) reference. Excursions are from state 0 (PHYSICS.md §6) to
    the last state, the normalised fibre excursion divides by the largest MTU excursion over the
    run (eq. 6), by the functions ``femuscle compare`` uses (femuscle.analysis.excursions); where
    states share an angle (held increments) the last of them counts.
    """
    keep = _last_per_angle(angles_deg)
    theta = np.asarray(angles_deg, dtype=np.float64)[keep]
    named = [*aponeuroses, *tendons]
    if theta.size >= 2:
        a, b = float(theta[0]), float(theta[-1])
        d_mtu_end = float(excursion(theta, parts["mtu"][keep], a, b))
        d_mtu_max = max_excursion(theta, parts["mtu"][keep], a, b)
        d_belly = float(excursion(theta, parts["belly"][keep], a, b))
        d_fib = np.atleast_1d(excursion(theta, fibres[keep], a, b))
        changes = part_changes(theta, {n: parts[n][keep] for n in named}, a, b)
    else:  # every state at one angle: nothing has moved yet
        d_mtu_end = d_mtu_max = d_belly = 0.0
        d_fib = np.zeros(fibres.shape[1])
        changes = {n: {"length_change_m": 0.0, "strain": 0.0} for n in named}
    stretch = fibres / fibre_ref[None, :]
    out: dict[str, Any] = {
        "mtu_excursion_m": d_mtu_end,
        "mtu_excursion_max_m": d_mtu_max,
        "belly_excursion_m": d_belly,
        "fibre_excursion_m": _stats(d_fib),
        "fibre_excursion_normalised": _stats(d_fib / d_mtu_max) if d_mtu_max > 0 else None,
        "fibre_excursion_spread_m": float(np.ptp(d_fib)),
        # seed 002 fig. 7: fibre excursion over optimal fibre length (l0 = reference length * lambda_ofl)
        "fibre_excursion_over_optimal": _stats(d_fib / (fibre_ref * lambda_ofl)),
        "fibre_stretch_range": {"min": float(stretch.min()), "max": float(stretch.max())},
        "normalised_fibre_length_range": {"min": float(stretch.min() / lambda_ofl),
                                          "max": float(stretch.max() / lambda_ofl)},
        "aponeuroses": {n: {k: changes[n][k] for k in ("length_change_m", "strain")} for n in aponeuroses},
        "tendons": {n: {k: changes[n][k] for k in ("length_change_m", "strain")} for n in tendons},
        "n_fibres": int(fibres.shape[1]),
    }
    out.update(moment_arms(np.radians(angles_deg), parts["mtu"]))
    if forces is not None and forces.size:
        out["force_n"] = {"start": float(forces[0]), "end": float(forces[-1]), "max": float(forces.max())}
    if moments is not None and moments.size:
        out["knee_extension_moment_nm"] = {"start": float(moments[0]), "end": float(moments[-1]),
                                           "max": float(moments.max())}
        ok = forces > 1e-9 if forces is not None else np.zeros(0, bool)
        if ok.any():
            r = moments[ok] / forces[ok]
            out["moment_arm_from_reactions_m"] = {"min": float(r.min()), "max": float(r.max())}
    return out


def write_bones_vtp(path: Path, bodies: list[tuple[str, np.ndarray, np.ndarray]]) -> None:
    """All bone surfaces in one .vtp (triangles), cell data ``bone`` = index in ``bodies``."""
    import pyvista as pv

    pts, faces, ids = [], [], []
    off = 0
    for i, (_, v, f) in enumerate(bodies):
        pts.append(v)
        faces.append(np.column_stack([np.full(len(f), 3), f + off]))
        ids.append(np.full(len(f), i, dtype=np.int32))
        off += len(v)
    poly = pv.PolyData(np.vstack(pts), np.vstack(faces).ravel())
    poly.cell_data["bone"] = np.concatenate(ids)
    poly.field_data["bone_names"] = np.array([b[0] for b in bodies])

    def _w(tmp: str) -> None:
        poly.save(tmp + ".vtp")
        os.replace(tmp + ".vtp", tmp)

    write_atomic(path, _w)


class KneeOutputs:
    """Solver callback for a knee run (see the module docstring)."""

    def __init__(self, kp: KneeProblem, writer, out_dir: Path, resume: bool = False,
                 progress: bool = False, t_start: float | None = None) -> None:
        self.kp = kp
        self.writer = writer
        self.out = Path(out_dir)
        self.progress = progress
        self.t_start = time.perf_counter() if t_start is None else t_start
        self.compile_time_s = 0.0
        self.length_rows: list[list[Any]] = []
        self.force_rows: list[list[Any]] = []
        self.states: list[dict[str, Any]] = []  # per state: step, time, knee, theta range, penetration
        self.extra: dict[str, Any] = {}
        self.fibre_lengths: dict[str, dict[str, list[float]]] = {n: {} for n in kp.muscles}
        self._fint = np.zeros(kp.model.n_dofs)
        self.start_deg = kp.case.knee.start_deg
        if resume and (self.out / "knee_state.json").exists():
            st = json.loads((self.out / "knee_state.json").read_text())
            self.length_rows, self.force_rows, self.states = st["lengths"], st["forces"], st["states"]
            self.fibre_lengths = st["fibres"]
            writer.step_rows = st.get("step_log", writer.step_rows)

    def _volume(self, g: dict) -> dict[str, dict[str, float]]:
        """Per region (muscle, aponeurosis, tendon; all muscles together): Gauss-point J range,
        the share of Gauss points with |J - 1| > 1 %, the median over elements of their largest
        |J - 1|, and the element dilatation theta range (dimensionless)."""
        J, theta = np.asarray(g["J"]), np.asarray(g["theta"])  # (E, G), (E,)
        rid = self.kp.region_id if self.kp.region_id is not None else np.zeros(len(theta), np.int32)
        out = {}
        for k, region in enumerate(REGIONS):
            sel = rid == k
            if not sel.any():
                continue
            dev = np.abs(J[sel] - 1.0)
            out[region] = {"J_min": float(J[sel].min()), "J_max": float(J[sel].max()),
                           "J_share_beyond_1pct": float((dev > 0.01).mean()),
                           "element_max_dev_median": float(np.median(dev.max(axis=1))),
                           "theta_min": float(theta[sel].min()), "theta_max": float(theta[sel].max())}
        return out

    @staticmethod
    def _outside_summary(states: list[dict]) -> dict[str, dict[str, float]]:
        out: dict[str, dict[str, float]] = {}
        for st in states:
            for label, r in st.get("contact_outside", {}).items():
                o = out.setdefault(label, {"outside_force_n_max": 0.0, "at_knee_flexion_deg": None,
                                           "outside_share": 0.0, "max_outside_m": 0.0})
                if o["at_knee_flexion_deg"] is None or r["outside_force_n"] > o["outside_force_n_max"]:
                    o["outside_force_n_max"] = r["outside_force_n"]
                    o["at_knee_flexion_deg"] = st["knee_flexion_deg"]
                    o["outside_share"] = r["outside_force_n"] / r["force_n"] if r["force_n"] > 0 else 0.0
                o["max_outside_m"] = max(o["max_outside_m"], r["max_outside_m"])
        return out

    @staticmethod
    def _volume_summary(states: list[dict]) -> dict[str, dict[str, float]]:
        regions = [r for r in REGIONS if any(r in s.get("volume", {}) for s in states)]
        out = {}
        for r in regions:
            v = [s["volume"][r] for s in states if r in s.get("volume", {})]
            out[r] = {"J_min": min(x["J_min"] for x in v), "J_max": max(x["J_max"] for x in v),
                      "J_share_beyond_1pct_max": max(x["J_share_beyond_1pct"] for x in v),
                      "element_max_dev_median_max": max(x["element_max_dev_median"] for x in v),
                      "theta_min": min(x["theta_min"] for x in v), "theta_max": max(x["theta_max"] for x in v)}
        return out

    # -- the solver's callback interface ------------------------------------------------------------
    def on_log(self, msg: str) -> None:
        self.writer.on_log(msg)

    def _overlap(self, x: np.ndarray, t: float) -> dict[str, tuple[float, int]]:
        """The geometric penetration check of this state; the log names the deepest node of
        every pair whose slaves sit deeper than 0.5 mm (the issue's bound)."""
        kp = self.kp
        bones = {c.bone: kp.bones[c.bone].surface_at(t) for c in kp.overlap_checks if c.bone is not None}
        out = max_overlap(kp.overlap_checks, x, bones)
        for label, (depth, node) in out.items():
            if depth > 5e-4:
                self.writer.on_log(f"  overlap check: {label}: node {node} lies {depth:.3e} m inside the "
                                   + ("bone (no contact pair keeps it out)" if label.endswith("(no contact)")
                                      else "body it presses on"))
        return out

    def _outside(self, x: np.ndarray, t: float) -> dict[str, dict[str, float]]:
        """Muscle pairs: the force on pressed slaves that lie more than 1 mm outside the body
        they press on (femuscle.contact.overlap.contact_outside); logged where there is any."""
        out = contact_outside(self.kp.overlap_checks, x, t)
        for label, r in out.items():
            if r["outside_force_n"] > 0.0:
                self.writer.on_log(f"  outside check: {label}: {r['outside_force_n']:.3g} N of {r['force_n']:.3g} N "
                                   f"presses nodes more than {OUTSIDE_DISTANCE_M * 1e3:g} mm outside the other "
                                   f"muscle (node {r['node']}: {r['max_outside_m']:.3e} m)")
        return out

    def on_step(self, res, solver=None) -> None:
        kp = self.kp
        knee = knee_deg(res.time, self.start_deg)
        x = kp.mesh.nodes + res.u
        idx = res.index
        self.length_rows = [r for r in self.length_rows if r[0] < idx]
        self.force_rows = [r for r in self.force_rows if r[0] < idx]
        self.states = [s for s in self.states if s["step"] < idx]
        for name, b in kp.muscles.items():
            for part, line in b.lines.items():
                self.length_rows.append([idx, knee, name, part, line.length(x)])
            fl = self.fibre_lengths[name]
            for k in [k for k in fl if int(k) >= idx]:
                del fl[k]
            fl[str(idx)] = b.fibres.lengths(x).tolist()
        f_muscle = self._forces(res, solver, knee, x)
        g = res.gauss
        overlap = self._overlap(x, res.time)
        outside = self._outside(x, res.time)
        f_stab = float(res.term_summary.get("stabilisation_force", 0.0))
        self.states.append({
            "step": idx, "load": float(res.time), "knee_flexion_deg": knee, "iterations": int(res.iterations),
            "theta_min": float(g["theta"].min()), "theta_max": float(g["theta"].max()),
            "J_min": float(g["J"].min()), "J_max": float(g["J"].max()),
            "volume": self._volume(g),
            "max_penetration_m": float(res.term_summary.get("max_penetration", 0.0)),
            # smoothed-master contact: how far master frames taken at this state would move the
            # contact of the held ones (m; the penetration above is measured with the held ones)
            "max_frame_shift_m": float(res.term_summary.get("max_frame_shift", 0.0)),
            # with smoothing_radius_max_m: the largest per-vertex smoothing radius of the held
            # frames (m), i.e. how far the master facets have stretched
            **({"max_smoothing_radius_m": float(res.term_summary["max_smoothing_radius"])}
               if "max_smoothing_radius" in res.term_summary else {}),
            # the independent check (femuscle.contact.overlap): how deep each pair's slave nodes
            # sit inside the closed surface of the body they press on (m)
            "overlap_m": {k: v[0] for k, v in overlap.items()},
            "max_overlap_m": max((v[0] for v in overlap.values()), default=0.0),
            # muscle pairs: the contact force on pressed slaves more than 1 mm outside the other
            # muscle (N), of the pair's whole force (N), and the farthest pressed slave (m)
            "contact_outside": outside,
            # viscous stabilisation (femuscle.solve.stabilisation): the damping force left in this
            # state (N), as a share of the muscles' insertion forces, and the work done so far (J)
            "stabilisation_force_n": f_stab,
            "stabilisation_force_fraction": f_stab / f_muscle if f_muscle > 0 else 0.0,
            "stabilisation_work_j": float(res.term_summary.get("stabilisation_work", 0.0)),
            # volume multipliers (femuscle.solve.volume; absent without volume_tolerance): max
            # |theta - 1| at this state and the multiplier updates its increment made
            **({"max_volume_error": float(res.term_summary["max_volume_error"]),
                "volume_updates": int(res.term_summary.get("volume_updates", 0))}
               if "max_volume_error" in res.term_summary else {}),
        })
        if kp.case.output["bones"] and kp.bones:
            write_bones_vtp(self.out / "steps" / f"bones_{idx:04d}.vtp",
                            [(n, b.surface_at(res.time), b.triangles) for n, b in kp.bones.items()])
        self._write_tables()
        self.extra = self.summary(res)
        self.writer.summary_extra.update(self.extra)
        self.writer.on_step(replace(res, time=knee), solver)
        # the writer's checkpoint holds the knee angle as time; --resume needs the load parameter
        # (and the contact multipliers, which the writer saves with the state)
        self.writer._checkpoint(res, solver)
        self._save_state()
        if self.progress:
            from tqdm import tqdm

            r = res.residual_history[-1] if res.residual_history else 0.0
            tqdm.write(f"knee {knee:6.2f} deg  step {idx:3d}  Newton iterations {res.iterations:2d}  "
                       f"|R| {r:.2e} N  elapsed {time.perf_counter() - self.t_start:6.1f} s")

    # -- pieces ------------------------------------------------------------------------------------
    def _nodal_reactions(self, res) -> np.ndarray:
        """Nodal internal + contact forces (N, 3) (N): at prescribed nodes, the force the bone
        exerts on the muscle (equilibrium: f_int + f_contact = reaction)."""
        kp = self.kp
        fe = kp.model.element_arrays(res.u, res.activation, False)[0]
        from femuscle.fem.assembly import element_dofs

        if not hasattr(self, "_edofs"):
            self._edofs = element_dofs(kp.model.element_cells)
        scatter_vector(fe, self._edofs, self._fint)
        f = self._fint.copy()
        x = kp.mesh.nodes + res.u
        for term in kp.problem.terms:
            f += term.evaluate(x, res.time)[1]
        return f.reshape(-1, 3)

    def _forces(self, res, solver, knee: float, x: np.ndarray) -> float:
        """Append this state's attachment forces and moments; returns the sum of the insertion
        force magnitudes (N)."""
        kp = self.kp
        fn = self._nodal_reactions(res)
        insertion = 0.0
        dtheta_dt = np.pi / 180.0  # the load parameter advances 1 per degree of flexion
        for label, (muscle, body) in kp.attachment_labels.items():
            nodes, x0 = kp.bodies[body].regions[label]
            f = fn[nodes]
            total = f.sum(axis=0)
            moment = 0.0
            if body in ("patella", "tibia") and res.time >= 1.0:
                # virtual work: the extension moment is sum f_i . dx_i/dtheta over the attached nodes
                v = kp.bodies[body].point_velocity(x0, max(res.time, 1.0 + 1e-5), dtheta_dt, h=1e-4)
                moment = float(np.sum(f * v))
            self.force_rows.append([res.index, knee, muscle, label, *map(float, total),
                                    float(np.linalg.norm(total)), moment])
            if label.endswith("insertion"):
                insertion += float(np.linalg.norm(total))
        return insertion

    def _write_tables(self) -> None:
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["step", "knee_flexion_deg", "muscle", "part", "length_m"])
        for r in self.length_rows:
            w.writerow([r[0], f"{r[1]:.12g}", r[2], r[3], f"{r[4]:.12g}"])
        write_text_atomic(self.out / "lengths.csv", buf.getvalue())
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["step", "knee_flexion_deg", "muscle", "attachment", "fx", "fy", "fz", "force_n",
                    "knee_extension_moment_nm"])
        for r in self.force_rows:
            w.writerow([r[0], f"{r[1]:.12g}", r[2], r[3], *(f"{v:.12g}" for v in r[4:])])
        write_text_atomic(self.out / "forces.csv", buf.getvalue())

    def _save_state(self) -> None:
        from femuscle.io.atomic import write_json_atomic

        write_json_atomic(self.out / "knee_state.json", {
            "lengths": self.length_rows, "forces": self.force_rows, "states": self.states,
            "fibres": self.fibre_lengths, "step_log": self.writer.step_rows})

    def summary(self, res=None) -> dict[str, Any]:
        """The knee keys of summary.json from the states so far."""
        kp = self.kp
        st = self.states
        flex = [s for s in st if s["load"] >= 1.0 - 1e-9]
        out: dict[str, Any] = {
            "case": kp.case.path, "notes": kp.case.notes,
            "knee_flexion_start_deg": kp.case.knee.start_deg, "knee_flexion_end_deg": kp.case.knee.end_deg,
            "hip_flexion_deg": kp.case.knee.hip_flexion_deg, "activation": kp.case.activation,
            # the knee is held at the start angle during step 0, so a run that stops there reports it
            "last_knee_flexion_deg": st[-1]["knee_flexion_deg"] if st else None,
            "last_activation": kp.case.activation * min(max(st[-1]["load"], 0.0), 1.0) if st else None,
            "activation_ramp_complete": bool(flex),
            "steps": max(0, len(st) - 1), "newton_iterations": int(sum(s["iterations"] for s in st)),
            "J_min": min(s["J_min"] for s in st), "J_max": max(s["J_max"] for s in st),
            "theta_min": min(s["theta_min"] for s in st), "theta_max": max(s["theta_max"] for s in st),
            # per region, over all kept states: the Gauss-point J and theta ranges, and the largest
            # share of Gauss points with |J - 1| > 1 % in any state (the issue-6 bound; docs/knee_notebook.md
            # "Volume")
            "volume": self._volume_summary(st),
            "max_penetration_m": max(s["max_penetration_m"] for s in st),
            "max_frame_shift_m": max(s.get("max_frame_shift_m", 0.0) for s in st),
            "max_smoothing_radius_m": max((s["max_smoothing_radius_m"] for s in st if "max_smoothing_radius_m" in s),
                                          default=None),
            # independent of the contact's gap functions (femuscle.contact.overlap); states
            # written before the check existed count as 0
            "max_overlap_m": max(s.get("max_overlap_m", 0.0) for s in st),
            "overlap_m": {k: max(s.get("overlap_m", {}).get(k, 0.0) for s in st)
                          for k in sorted({k for s in st for k in s.get("overlap_m", {})})},
            # per muscle pair, over the kept states (states written before the twenty-ninth
            # session have none): the largest force on pressed slaves > 1 mm outside the other
            # muscle (N), that state's knee angle and share of the pair's force, and the farthest
            # pressed slave (m)
            "contact_outside": self._outside_summary(st),
            # the volume multipliers' settings and what they reached over the kept states (None
            # without volume_tolerance; README "Volume multipliers")
            "volume_control": None if kp.case.volume_tolerance is None else {
                "tolerance": kp.case.volume_tolerance, "max_updates": kp.case.volume_max_updates,
                "anderson_depth": kp.case.volume_anderson_depth,
                "updates": int(sum(s.get("volume_updates", 0) for s in st)),
                "max_volume_error": max((s.get("max_volume_error", 0.0) for s in st), default=0.0),
                "states_beyond_tolerance": [s["step"] for s in st
                                            if s.get("max_volume_error", 0.0) > kp.case.volume_tolerance],
            },
            "stabilisation": {
                "zeta": float(kp.case.solver.get("stabilisation", 0.0)),
                "ramp_zeta": kp.case.ramp_zeta,
                "damped_steps": sum(1 for s in st if s.get("stabilisation_force_n", 0.0) > 0.0),
                "max_force_n": max(s.get("stabilisation_force_n", 0.0) for s in st),
                "max_force_fraction": max(s.get("stabilisation_force_fraction", 0.0) for s in st),
                "work_j": max(s.get("stabilisation_work_j", 0.0) for s in st),
            },
            "wall_time_s": time.perf_counter() - self.t_start, "compile_time_s": self.compile_time_s,
            "n_hex": int(kp.mesh.n_elements), "contact_excluded_nodes": dict(kp.contact_excluded_nodes), "step_log": self.writer.step_rows,
        }
        muscles: dict[str, Any] = {}
        if len(flex) >= 2:
            steps = [s["step"] for s in flex]
            angles = np.array([s["knee_flexion_deg"] for s in flex])
            fib = self._fibre_lengths(steps)
            for name, b in kp.muscles.items():
                rows = [r for r in self.length_rows if r[2] == name]
                parts = {p: np.array([next(r[4] for r in rows if r[0] == s and r[3] == p) for s in steps])
                         for p in b.lines}
                fr = [r for r in self.force_rows if r[2] == name and r[3].endswith("insertion")]
                forces = np.array([next((r[7] for r in fr if r[0] == s), np.nan) for s in steps])
                moments = np.array([sum(r[8] for r in self.force_rows if r[2] == name and r[0] == s)
                                    for s in steps])
                muscles[name] = muscle_summary(angles, parts, fib[name], b.fibres.reference_lengths, b.lambda_ofl,
                                               b.aponeuroses, b.tendons, forces, moments)
        out["muscles"] = muscles
        return out

    def _fibre_lengths(self, steps: list[int]) -> dict[str, np.ndarray]:
        """Tracked-fibre lengths (S, F) (m) per muscle at the given steps."""
        return {name: np.array([self.fibre_lengths[name][str(s)] for s in steps]) for name in self.kp.muscles}
