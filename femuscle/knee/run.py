"""Run a knee-flexion case into a results folder (called by :func:`femuscle.runner.run_case`)."""

from __future__ import annotations

import time

import numpy as np

from femuscle.case import KneeCase
from femuscle.errors import run_ending


def _set_threads(n: int | None) -> None:
    """Numba threads at run time (the environment variables are too late once numba is loaded)."""
    if n is None:
        return
    import numba

    numba.set_num_threads(max(1, min(int(n), numba.config.NUMBA_NUM_THREADS)))


def run_knee(case: KneeCase, case_path: str, out: str, resume: bool = False, force: bool = False,
             quiet: bool = False) -> int:
    """Assemble and solve a knee case; returns 0, raises ConvergenceError (exit 3) after recording
    the finished steps. An existing non-empty ``out`` is never written over without ``force``."""
    from femuscle.io.results import ResultsWriter, check_results_folder, prepare_results_folder
    from femuscle.knee.assemble import assemble_knee
    from femuscle.knee.outputs import KneeOutputs
    from femuscle.solve.newton import NewtonSolver, SolverSettings

    t0 = time.perf_counter()
    check_results_folder(out, resume, force)
    _set_threads(case.threads)
    kp = assemble_knee(case)  # bad input raises here, before anything is written
    settings = SolverSettings(progress=not quiet, **case.solver)
    out_dir, start = prepare_results_folder(out, case_path, "case.toml", resume, force)
    region = {"region": kp.region_id}
    writer = ResultsWriter(out_dir, kp.model, cell_data=region, time_name="knee_flexion_deg", resume=resume,
                           fibres={n: b.fibres for n, b in kp.muscles.items()} if case.output["fibres"] else None)
    outputs = KneeOutputs(kp, writer, out_dir, resume=resume, progress=not quiet, t_start=t0)
    # numba compilation (or cache load) of the element kernels, timed apart from the run
    tc = time.perf_counter()
    kp.model.element_arrays(np.zeros((kp.mesh.n_nodes, 3)), np.zeros(kp.mesh.n_elements), True)
    kp.model.gauss_output(np.zeros((kp.mesh.n_nodes, 3)), np.zeros(kp.mesh.n_elements))
    outputs.compile_time_s = time.perf_counter() - tc
    solver = NewtonSolver(kp.problem, settings, callbacks=[outputs])
    try:
        solver.solve(kp.steps, start=start)
    except BaseException as exc:
        extra = outputs.summary() if outputs.states else {}
        extra["solver_timings"] = dict(solver.timings)
        writer.finish(*run_ending(exc), extra)
        raise
    extra = outputs.summary()
    extra["solver_timings"] = dict(solver.timings)
    writer.finish("converged", "", extra)
    if not quiet:
        print(f"femuscle: knee flexion reached {extra['last_knee_flexion_deg']:g} deg in {extra['steps']} steps "
              f"({extra['wall_time_s']:.1f} s); results in {out_dir}")
    return 0
