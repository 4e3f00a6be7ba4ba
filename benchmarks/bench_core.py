"""Core solver benchmark: an n x n x n cube of Blemker muscle pulled along its fibres.

Prints elements, dofs, numba compile/load time, seconds per element-kernel call with the tangent
and without it (residual and energy only, as in line-search trials), per assembly in the solve,
per factorisation and per solve, Newton iterations per step and peak memory.

    python benchmarks/bench_core.py            # n = 10, 20, 30
    python benchmarks/bench_core.py 10 20      # chosen sizes
    python benchmarks/bench_core.py --compare-nonsym 20   # also time pypardiso's default path

Run it twice: the first process compiles the numba kernels (cache=True writes them to
__pycache__), the second loads them from the cache.
"""

from __future__ import annotations

import argparse
import resource
import time

t_start = time.perf_counter()

import numpy as np  # noqa: E402

from femuscle.materials import BlemkerMuscle  # noqa: E402
from femuscle.mesh.box import box_mesh  # noqa: E402
from femuscle.model import Model  # noqa: E402
from femuscle.solve.newton import NewtonSolver, SolverSettings  # noqa: E402
from femuscle.solve.problem import Dirichlet, Problem, Step  # noqa: E402


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def first_assembly_time() -> float:
    """Seconds from process start to the end of a first (tiny) assembly: import + compile/load."""
    mesh = box_mesh(1, 1, 1, (0.01, 0.01, 0.01))
    model = Model(mesh, {"m": BlemkerMuscle()}, fibres=(0, 0, 1.0))
    model.element_arrays(np.zeros((mesh.n_nodes, 3)), np.zeros(1), True)
    return time.perf_counter() - t_start


def bench(n: int, linear: str, steps: int = 3) -> dict:
    L = 0.03
    mesh = box_mesh(n, n, n, (L, L, L))
    model = Model(mesh, {"m": BlemkerMuscle()}, fibres=(0, 0, 1.0))
    pb = Problem(
        model,
        # symmetry planes x = 0, y = 0, z = 0; the z = L face pulled 10 % along the fibres (z)
        dirichlet=[Dirichlet("xmin", "x", 0.0), Dirichlet("ymin", "y", 0.0), Dirichlet("zmin", "z", 0.0),
                   Dirichlet("zmax", "z", lambda t: 0.1 * L * max(t - 1, 0))],
        activation=lambda t: 0.2 * min(t, 1.0),
    )
    u = np.zeros((mesh.n_nodes, 3))
    act = np.full(mesh.n_elements, 0.2)
    model.element_arrays(u, act, True)  # warm
    reps = 3
    t0 = time.perf_counter()
    for _ in range(reps):
        model.element_arrays(u, act, True)
    t_kernel = (time.perf_counter() - t0) / reps
    model.element_arrays(u, act, False)
    t0 = time.perf_counter()
    for _ in range(reps):
        model.element_arrays(u, act, False)
    t_residual = (time.perf_counter() - t0) / reps
    t_setup = time.perf_counter()
    solver = NewtonSolver(pb, SolverSettings(progress=False, linear_solver=linear, opt_iter=0))
    t_setup = time.perf_counter() - t_setup
    t0 = time.perf_counter()
    res = solver.solve([Step(1.0, dt=0.25, dt_max=0.25), Step(2.0, dt=1.0 / steps, dt_max=1.0 / steps)])
    t_total = time.perf_counter() - t0
    tm = solver.timings
    iters = [r.iterations for r in res[1:]]
    n_newton = max(tm["n_factorize"], 1)
    return {
        "n": n, "elements": mesh.n_elements, "dofs": model.n_dofs, "free_dofs": solver.pattern.n_free,
        "nnz": solver.pattern.nnz, "linear": solver.linear.name,
        "kernel_s": t_kernel, "residual_s": t_residual, "assembly_s": tm["assembly"] / max(tm["n_assembly"], 1),
        "factor_s": tm["factorize"] / n_newton, "solve_s": tm["solve"] / n_newton,
        "iteration_s": t_total / n_newton, "setup_s": t_setup, "iters": iters, "total_s": t_total,
        "peak_mb": peak_rss_mb(),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sizes", nargs="*", type=int, default=[10, 20, 30])
    ap.add_argument("--linear", default="auto")
    ap.add_argument("--compare-nonsym", action="store_true", help="also run pypardiso's default (mtype 11) path")
    args = ap.parse_args()
    t_first = first_assembly_time()
    print(f"process start -> first assembly (import + numba compile or cache load): {t_first:.2f} s")
    hdr = (f"{'n':>3} {'elements':>8} {'dofs':>7} {'nnz':>9} {'linear':>14} {'kernel s':>9} {'resid. s':>9} {'assembly s':>10} "
           f"{'factor s':>9} {'solve s':>8} {'iter s':>7} {'setup s':>7} {'iters/step':>12} {'peak MB':>8}")
    print(hdr)
    runs = [(n, args.linear) for n in args.sizes]
    if args.compare_nonsym:
        runs += [(n, "pardiso-nonsym") for n in args.sizes]
    for n, lin in runs:
        r = bench(n, lin)
        print(f"{r['n']:>3} {r['elements']:>8} {r['dofs']:>7} {r['nnz']:>9} {r['linear']:>14} {r['kernel_s']:>9.3f} {r['residual_s']:>9.4f} "
              f"{r['assembly_s']:>10.3f} {r['factor_s']:>9.3f} {r['solve_s']:>8.3f} {r['iteration_s']:>7.3f} "
              f"{r['setup_s']:>7.2f} {str(r['iters']):>12} {r['peak_mb']:>8.0f}", flush=True)


if __name__ == "__main__":
    main()
