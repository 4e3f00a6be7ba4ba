"""PARDISO with one thread against more: time per factorisation and the change in the solution.

Factorises the tangent of a knee case's reference state (activation 0, load 0) with one
:class:`femuscle.solve.linear.PardisoSolver` per thread count, alternately, and prints dofs,
the best and median time per numerical factorisation and per solve, and the largest relative
difference of each solution from the one-thread solution: 0 in femuscle's PARDISO mode (MKL's
reproducibility mode, iparm(34) = femuscle.solve.linear.CNR_THREADS); ``--iparm34 0`` shows the
default mode, whose round-off changes with the thread count. All inside the Newton solver's BLAS
limit (threadpoolctl, one BLAS thread), as in a run.

    python benchmarks/bench_pardiso_threads.py                       # cases/rf_vi_knee.toml, 1 and 2
    python benchmarks/bench_pardiso_threads.py cases/rf_vi_knee_coarse.toml --threads 1 2 --repeat 10
    python benchmarks/bench_pardiso_threads.py --iparm34 0           # PARDISO's default mode
"""

from __future__ import annotations

import argparse
import time
import tomllib

import numpy as np
from threadpoolctl import threadpool_limits

from femuscle.case import parse_knee_case
from femuscle.knee.assemble import assemble_knee
from femuscle.solve.linear import CNR_THREADS, PardisoSolver
from femuscle.solve.newton import NewtonSolver, SolverSettings


def reference_tangent(case_path: str):
    """The free-dof tangent (upper triangle, CSR) of the case's reference state."""
    with open(case_path, "rb") as f:
        case = parse_knee_case(tomllib.load(f), case_path)
    kp = assemble_knee(case)
    solver = NewtonSolver(kp.problem, SolverSettings(progress=False, **case.solver))
    u = np.zeros(kp.mesh.n_nodes * 3)
    _, data, k_terms, _, _ = solver._evaluate(u, 0.0, kp.problem.activation_at(0.0), True)
    return solver._matrix(data, k_terms)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("case", nargs="?", default="cases/rf_vi_knee.toml")
    ap.add_argument("--threads", nargs="+", type=int, default=[1, 2])
    ap.add_argument("--repeat", type=int, default=6)
    ap.add_argument("--iparm34", type=int, default=CNR_THREADS, help="PARDISO iparm(34); 0: its default mode")
    args = ap.parse_args()
    A = reference_tangent(args.case)
    b = np.random.default_rng(0).standard_normal(A.shape[0])
    limit = threadpool_limits(limits=1, user_api="blas")  # as in NewtonSolver.solve
    solvers = {n: PardisoSolver(threads=n, iparm={34: args.iparm34}) for n in args.threads}
    times = {n: ([], []) for n in args.threads}
    x = {}
    for n, lin in solvers.items():
        lin.factorize(A)  # analysis + first factorisation, not timed
    for _ in range(args.repeat):
        for n, lin in solvers.items():
            t0 = time.perf_counter()
            lin.factorize(A)
            t1 = time.perf_counter()
            x[n] = lin.solve(b)
            times[n][0].append(t1 - t0)
            times[n][1].append(time.perf_counter() - t1)
    ref = x[args.threads[0]]
    limit.restore_original_limits()
    print(f"{args.case}: {A.shape[0]} free dofs, {A.nnz} stored entries (upper triangle), iparm(34) = {args.iparm34}")
    for n in args.threads:
        tf, ts = times[n]
        diff = float(np.abs(x[n] - ref).max() / np.abs(ref).max())
        print(f"  {n} thread(s): factorise {1e3 * min(tf):7.1f} ms best, {1e3 * float(np.median(tf)):7.1f} ms median; "
              f"solve {1e3 * float(np.median(ts)):6.1f} ms; max |x - x_{args.threads[0]}| / max |x| = {diff:.1e}")


if __name__ == "__main__":
    main()
