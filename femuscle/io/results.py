"""The results folder of a run (layout in ARCHITECTURE.md), written as each step converges.

:class:`ResultsWriter` is a solver callback: ``on_step`` writes ``steps/step_NNNN.vtu``, rewrites
``run.pvd`` and ``summary.json``, appends ``reactions.csv`` and saves ``checkpoint/state.npz``;
``on_log`` appends to ``log.txt``. Every file is replaced atomically, so a run that fails or is
killed keeps every step it finished, and ``load_checkpoint`` restarts from the last one.
"""

from __future__ import annotations

import csv
import io
import os
import time
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from femuscle import __version__
from femuscle.io.atomic import write_atomic, write_json_atomic, write_text_atomic
from femuscle.io.environment import describe, environment, environment_changes
from femuscle.io.vtk import write_pvd, write_vtu

SCHEMA_VERSION = 1


class ResultsWriter:
    """Writes a results folder for a model; pass it in the solver's ``callbacks``.

    ``cell_data`` holds extra constant cell arrays (e.g. region ids); ``summary_extra`` is merged
    into summary.json. ``time_name`` labels the load parameter in the CSV files. ``fibres`` maps
    a muscle name to its :class:`femuscle.fibres.tracked.TrackedFibres`: each step then writes
    ``steps/fibres_NNNN.vtp`` and appends the fibre lengths to ``fibres.csv``.
    """

    def __init__(self, out_dir: str | os.PathLike, model, cell_data: Mapping[str, np.ndarray] | None = None,
                 summary_extra: Mapping[str, Any] | None = None, time_name: str = "time",
                 resume: bool = False, fibres: Mapping[str, Any] | None = None) -> None:
        self.out = Path(out_dir)
        self.model = model
        self.steps_dir = self.out / "steps"
        self.steps_dir.mkdir(parents=True, exist_ok=True)
        (self.out / "checkpoint").mkdir(exist_ok=True)
        self.cell_data = dict(cell_data or {})
        self.summary_extra = dict(summary_extra or {})
        self.time_name = time_name
        self.entries: list[tuple[float, str]] = []
        self.reaction_rows: list[list[Any]] = []
        self.step_rows: list[dict[str, Any]] = []
        self.fibres = dict(fibres or {})
        self.fibre_rows: list[list[Any]] = []
        self.status = "running"
        self.message = ""
        #: the software of this process (summary.json "environment"); on a resume with other
        #: versions, the record of the run's earlier part is kept as "environment_before_resume"
        self.environment = environment()
        self.environment_before_resume: dict[str, Any] | None = None
        changes: list[str] = []
        if resume and (self.out / "summary.json").exists():
            import json

            from femuscle.io.vtk import read_pvd

            self.entries = read_pvd(self.out / "run.pvd") if (self.out / "run.pvd").exists() else []
            self.reaction_rows = [[int(r[0]), float(r[1]), r[2], *map(float, r[3:])]
                                  for r in _csv_rows(self.out / "reactions.csv")]
            # fibres.csv is rewritten whole at every step: without its earlier rows a resumed run
            # would keep only the fibre lengths of the steps it adds
            if (self.out / "fibres.csv").exists():
                self.fibre_rows = [[int(r[0]), float(r[1]), r[2], int(r[3]), float(r[4]), float(r[5])]
                                   for r in _csv_rows(self.out / "fibres.csv")]
            previous = json.loads((self.out / "summary.json").read_text())
            self.step_rows = previous.get("steps", [])
            self.environment_before_resume = previous.get("environment_before_resume")
            changes = environment_changes(previous.get("environment"), self.environment)
            if changes and self.environment_before_resume is None:
                self.environment_before_resume = previous["environment"]
        else:
            with open(self.out / "log.txt", "w", encoding="utf-8"):
                pass
        # what the run is computed with, first in the log of each part of a run
        self.on_log(f"{'resumed' if resume else 'started'} {time.strftime('%Y-%m-%d %H:%M:%S %Z')}: "
                    f"{describe(self.environment)}")
        if changes:
            self.on_log("resumed with other software than the run's earlier part: " + "; ".join(changes)
                        + " (round-off, and with it the path through an instability, may differ)")
        fib = model.fibres.mean(axis=1)
        self._fibre_ref = fib / np.linalg.norm(fib, axis=1, keepdims=True)

    # -- callbacks -----------------------------------------------------------------------
    def on_log(self, msg: str) -> None:
        with open(self.out / "log.txt", "a", encoding="utf-8") as fh:
            fh.write(msg + "\n")

    def on_step(self, res, solver=None) -> None:
        g = res.gauss
        name = f"steps/step_{res.index:04d}.vtu"
        cur = g["fibre_direction_current"].mean(axis=1)
        cur /= np.maximum(np.linalg.norm(cur, axis=1, keepdims=True), 1e-300)
        cell = {
            "material_id": self.model.mat_of_elem.astype(np.int32),
            "fibre_direction": self._fibre_ref,
            "fibre_direction_current": cur,
            "fibre_stretch": g["fibre_stretch"].mean(axis=1),
            "J": g["J"].mean(axis=1),
            "theta": g["theta"],
            "cauchy_stress": g["cauchy_stress"].mean(axis=1).reshape(-1, 9),
            "activation": res.activation if res.activation is not None else np.zeros(self.model.mesh.n_elements),
        }
        cell.update(self.cell_data)
        point = {"displacement": res.u}
        point.update(res.point_data)
        write_vtu(self.out / name, self.model.mesh.nodes + res.u, self.model.mesh.cells, point, cell)
        self.entries = [e for e in self.entries if e[0] < res.time - 1e-12] + [(res.time, name)]
        write_pvd(self.out / "run.pvd", self.entries)
        self.reaction_rows = [r for r in self.reaction_rows if r[0] < res.index]
        for label, f in res.reactions.items():
            self.reaction_rows.append([res.index, res.time, label, *map(float, f)])
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["step", self.time_name, "set", "fx", "fy", "fz"])
        for r in self.reaction_rows:
            w.writerow([r[0], f"{r[1]:.12g}", r[2], *(f"{v:.12g}" for v in r[3:])])
        write_text_atomic(self.out / "reactions.csv", buf.getvalue())
        Js = g["J"]
        if self.fibres:
            self._write_fibres(res)
        self.step_rows = [r for r in self.step_rows if r["step"] < res.index]
        row = {
            "step": res.index, self.time_name: res.time, "iterations": res.iterations,
            "J_min": float(np.nanmin(Js)), "J_max": float(np.nanmax(Js)),
            "fibre_stretch_min": float(g["fibre_stretch"].min()), "fibre_stretch_max": float(g["fibre_stretch"].max()),
            "energy_J": res.energy,
        }
        if res.inertia is not None:
            # negative eigenvalues of the tangent at the last Newton iteration (PARDISO): > 0
            # means the converged state is a saddle of the energy, not a stable equilibrium
            row["negative_eigenvalues"] = int(res.inertia[1])
        row.update({k: float(v) for k, v in res.term_summary.items()})
        self.step_rows.append(row)
        self._write_summary()
        self._checkpoint(res, solver)

    def _write_fibres(self, res) -> None:
        from femuscle.io.vtp import write_fibre_state

        x = self.model.mesh.nodes + res.u
        self.fibre_rows = [r for r in self.fibre_rows if r[0] < res.index]
        for i, (muscle, fib) in enumerate(self.fibres.items()):
            suffix = f"_{muscle}" if len(self.fibres) > 1 else ""
            write_fibre_state(self.steps_dir / f"fibres{suffix}_{res.index:04d}.vtp", fib, x)
            lengths = fib.lengths(x)
            ref = fib.reference_lengths if fib.reference_lengths is not None else np.full_like(lengths, np.nan)
            for fid, ln, l0 in zip(fib.fibre_ids, lengths, ref):
                self.fibre_rows.append([res.index, res.time, muscle, int(fid), float(ln), float(ln / l0)])
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["step", self.time_name, "muscle", "fibre_id", "length_m", "stretch"])
        for r in self.fibre_rows:
            w.writerow([r[0], f"{r[1]:.12g}", r[2], r[3], f"{r[4]:.12g}", f"{r[5]:.12g}"])
        write_text_atomic(self.out / "fibres.csv", buf.getvalue())

    def record_run(self, run, quiet: bool = False) -> int:
        """Call ``run()`` (the solve) and record in summary.json how it ended: "converged",
        "unconverged" (ConvergenceError, re-raised), "interrupted" (Ctrl-C or SIGTERM, however
        wrapped; re-raised) or "failed" (anything else, re-raised)."""
        from femuscle.errors import run_ending

        try:
            run()
        except BaseException as exc:
            self.finish(*run_ending(exc))
            raise
        self.finish("converged")
        if not quiet:
            print(f"femuscle: finished {len(self.step_rows)} steps; results in {self.out}")
        return 0

    def finish(self, status: str, message: str = "", extra: Mapping[str, Any] | None = None) -> None:
        """Record how the run ended ("converged", "unconverged", "interrupted", "failed") in
        summary.json."""
        self.status = status
        self.message = message
        if extra:
            self.summary_extra.update(extra)
        self._write_summary()

    # -- files ---------------------------------------------------------------------------
    def _write_summary(self) -> None:
        data = {
            "femuscle_version": __version__,
            "schema_version": SCHEMA_VERSION,
            "status": self.status,
            "message": self.message,
            "n_elements": self.model.mesh.n_elements,
            "n_nodes": self.model.mesh.n_nodes,
            "formulation": self.model.formulation,
            "materials": {n: type(m).__name__ for n, m in zip(self.model.material_names, self.model.materials)},
            "n_steps": len(self.step_rows),
            "J_min": min((r["J_min"] for r in self.step_rows), default=None),
            "J_max": max((r["J_max"] for r in self.step_rows), default=None),
            "max_penetration_m": max((r["max_penetration"] for r in self.step_rows if "max_penetration" in r),
                                     default=None),
            "steps": self.step_rows,
            "saddle_states": sum(1 for r in self.step_rows if r.get("negative_eigenvalues", 0) > 0),
            "environment": self.environment,
        }
        if self.environment_before_resume is not None:
            data["environment_before_resume"] = self.environment_before_resume
        data.update(self.summary_extra)
        write_json_atomic(self.out / "summary.json", data)

    def _checkpoint(self, res, solver=None) -> None:
        # force terms with a state of their own (contact multipliers) are saved with the displacements
        extra: dict[str, np.ndarray] = {}
        terms = solver.problem.terms if solver is not None else []
        for i, term in enumerate(terms):
            if hasattr(term, "get_state"):
                for j, arr in enumerate(term.get_state()):
                    extra[f"term{i}_{j}"] = np.asarray(arr)
        extra["n_terms"] = np.array(len(terms))
        if getattr(res, "next_dt", None) is not None:
            extra["next_dt"] = np.array(float(res.next_dt))

        def _w(tmp: str) -> None:
            with open(tmp, "wb") as fh:
                np.savez(fh, index=res.index, time=res.time, u=res.u,
                         activation=res.activation if res.activation is not None else np.zeros(0), **extra)

        write_atomic(self.out / "checkpoint" / "state.npz", _w)


def _csv_rows(path: Path) -> list[list[str]]:
    """The rows of a CSV file written by :class:`ResultsWriter`, without its header."""
    with open(path, newline="") as fh:
        return list(csv.reader(fh))[1:]


def check_results_folder(out: str | os.PathLike, resume: bool, force: bool) -> Path:
    """Refuse to write over a non-empty results folder unless ``resume`` or ``force``; call it
    before building anything so bad input never touches an existing folder."""
    from femuscle.errors import CaseError

    out_dir = Path(out)
    if out_dir.exists() and any(out_dir.iterdir()) and not (resume or force):
        raise CaseError(f"{out}: results folder exists and is not empty; use --resume to continue it or --force "
                        "to overwrite it")
    return out_dir


def prepare_results_folder(out: str | os.PathLike, input_file: str | os.PathLike, copy_name: str,
                           resume: bool, force: bool):
    """Create (or, with ``force``, empty) the results folder and copy the input into it as
    ``copy_name``; with ``resume`` keep it and return its last checkpoint. Returns
    (folder, start state or None)."""
    import shutil

    out_dir = check_results_folder(out, resume, force)
    start = load_checkpoint(out_dir) if resume else None
    if force and not resume and out_dir.exists():
        try:
            shutil.rmtree(out_dir)
        except OSError as exc:  # seen: a second run started with --force on a folder the first still writes
            from femuscle.errors import FemuscleError

            raise FemuscleError(f"{out}: --force could not empty the results folder ({exc.strerror or exc}); "
                                "is another run writing into it?") from None
    out_dir.mkdir(parents=True, exist_ok=True)
    if not resume:
        shutil.copyfile(input_file, out_dir / copy_name)
    return out_dir, start


def load_checkpoint(out_dir: str | os.PathLike):
    """The last converged state of a results folder as a StepResult (for ``start=``)."""
    from femuscle.errors import FemuscleError
    from femuscle.solve.newton import StepResult

    path = Path(out_dir) / "checkpoint" / "state.npz"
    if not path.exists():
        raise FemuscleError(f"no checkpoint in {out_dir}: nothing to resume")
    with np.load(path) as d:
        n_terms = int(d["n_terms"]) if "n_terms" in d else 0
        term_state = []
        for i in range(n_terms):
            keys = sorted((k for k in d.files if k.startswith(f"term{i}_")), key=lambda k: int(k.split("_")[1]))
            term_state.append([d[k] for k in keys] if keys else None)
        return StepResult(index=int(d["index"]), time=float(d["time"]), u=d["u"], reactions={},
                          iterations=0, residual_history=[], activation=d["activation"],
                          term_state=term_state or None,
                          next_dt=float(d["next_dt"]) if "next_dt" in d.files else None)
