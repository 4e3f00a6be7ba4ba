"""Knee-flexion benchmark: wall time (compile time apart), steps, Newton iterations, time per
iteration split into assembly / contact / linear solve / other, and peak memory, per case.

    python benchmarks/bench_knee.py                       # rf_vi_knee_coarse and rf_vi_knee
    python benchmarks/bench_knee.py cases/rectus_femoris_coarse.toml [--set activation.value=0.02]

Each case runs in its own process (peak memory = that process's max RSS). Targets (issue 6, this
2-core machine): default rf_vi (>= 4000 hex) 0 -> 100 deg in <= 10 min and <= 4 GB; coarse in
<= 90 s and <= 1.5 GB. A run that stops without converging is reported with the angle reached.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = [ROOT / "cases" / "rf_vi_knee_coarse.toml", ROOT / "cases" / "rf_vi_knee.toml"]


def _apply(data: dict, assignments: list[str]) -> None:
    for a in assignments:
        key, value = a.split("=", 1)
        node = data
        parts = key.split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = json.loads(value)


def run_one(case_path: str, assignments: list[str]) -> dict:
    import resource
    import tomllib

    from femuscle.case import parse_knee_case
    from femuscle.errors import ConvergenceError
    from femuscle.io.results import ResultsWriter
    from femuscle.knee.assemble import assemble_knee
    from femuscle.knee.outputs import KneeOutputs
    from femuscle.solve.newton import NewtonSolver, SolverSettings

    import numpy as np

    t0 = time.perf_counter()
    with open(case_path, "rb") as fh:
        data = tomllib.load(fh)
    _apply(data, assignments)
    case = parse_knee_case(data, case_path)
    kp = assemble_knee(case)
    t_build = time.perf_counter() - t0
    tc = time.perf_counter()
    z = np.zeros((kp.mesh.n_nodes, 3))
    kp.model.element_arrays(z, np.zeros(kp.mesh.n_elements), True)
    kp.model.gauss_output(z, np.zeros(kp.mesh.n_elements))
    compile_s = time.perf_counter() - tc
    contact = {"t": 0.0}
    for term in kp.problem.terms:
        # both ways the solver evaluates a term: with its tangent, and its residual alone
        for name in ("evaluate", "residual"):
            ev = getattr(term, name, None)
            if ev is None:
                continue

            def timed(x, t, _ev=ev):
                s = time.perf_counter()
                try:
                    return _ev(x, t)
                finally:
                    contact["t"] += time.perf_counter() - s

            setattr(term, name, timed)
    status = "converged"
    with tempfile.TemporaryDirectory() as tmp:
        writer = ResultsWriter(tmp, kp.model, time_name="knee_flexion_deg",
                               fibres={n: b.fibres for n, b in kp.muscles.items()})
        out = KneeOutputs(kp, writer, Path(tmp))
        solver = NewtonSolver(kp.problem, SolverSettings(progress=False, **case.solver), callbacks=[out])
        ts = time.perf_counter()
        try:
            solver.solve(kp.steps)
        except ConvergenceError as exc:
            status = f"stopped: {str(exc)[:120]}"
        t_solve = time.perf_counter() - ts
        summ = out.summary()
    tm = solver.timings
    # every Newton iteration, also those of increments that were cut back (the inertia
    # correction adds factorisations of shifted tangents: "factorisations")
    iters = max(1, tm["n_iterations"])
    # the solver's "assembly" timer includes the force terms' evaluation (contact)
    assembly = tm["assembly"] - contact["t"]
    linear = tm["factorize"] + tm["solve"]
    other = t_solve - tm["assembly"] - linear
    return {
        "case": Path(case_path).name, "set": assignments, "n_hex": kp.mesh.n_elements, "status": status,
        "last_knee_flexion_deg": summ["last_knee_flexion_deg"], "last_activation": summ["last_activation"],
        "build_s": t_build, "compile_s": compile_s, "solve_s": t_solve, "wall_s": time.perf_counter() - t0,
        "steps": summ["steps"], "newton_iterations": summ["newton_iterations"], "all_iterations": iters,
        "factorisations": tm["n_factorize"], "analyses": tm.get("n_analysis", 0),
        "ms_per_iteration": {"assembly": 1e3 * assembly / iters, "contact": 1e3 * contact["t"] / iters,
                             "linear_solve": 1e3 * linear / iters, "other": 1e3 * other / iters},
        "peak_memory_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }


def main() -> None:
    # the kernels of the command line (femuscle.blas_kernel), before numpy loads; the workers inherit them
    from femuscle.blas_kernel import pin_openblas_kernel

    pin_openblas_kernel()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cases", nargs="*", default=[str(p) for p in DEFAULT])
    ap.add_argument("--set", action="append", default=[], metavar="KEY=JSON",
                    help="override a case key, e.g. --set activation.value=0.02")
    ap.add_argument("--one", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        print(json.dumps(run_one(args.cases[0], args.set)))
        return
    rows = []
    for c in args.cases:
        cmd = [sys.executable, __file__, "--one", c] + [f"--set={s}" for s in args.set]
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            print(f"{c}: failed\n{r.stderr[-2000:]}")
            continue
        rows.append(json.loads(r.stdout.strip().splitlines()[-1]))
    # the iteration counts hang on round-off, i.e. on these (femuscle.io.environment)
    from femuscle.io.environment import describe, environment

    print(describe(environment()))
    print("| case | hex | status | knee reached (deg) | activation | wall (s) | compile (s) | steps | Newton its "
          "(all) | factorisations (analyses) | ms/it assembly | contact | linear | other | peak MB |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        m = r["ms_per_iteration"]
        print(f"| {r['case']} {' '.join(r['set'])} | {r['n_hex']} | {r['status'][:60]} | {r['last_knee_flexion_deg']} "
              f"| {r['last_activation']:.3g} | {r['wall_s']:.1f} | {r['compile_s']:.2f} | {r['steps']} "
              f"| {r['newton_iterations']} ({r['all_iterations']}) | {r['factorisations']} ({r['analyses']}) | {m['assembly']:.1f} | {m['contact']:.1f} | {m['linear_solve']:.1f} "
              f"| {m['other']:.1f} | {r['peak_memory_mb']:.0f} |")


if __name__ == "__main__":
    main()
