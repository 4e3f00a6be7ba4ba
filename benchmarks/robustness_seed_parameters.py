"""How far the seed-parameter robustness problem gets, per mesh and formulation, and why it stops.

    python benchmarks/robustness_seed_parameters.py [n ...]       # default: 3 4 6
    python benchmarks/robustness_seed_parameters.py 2 4 8 --activation-only \
        --formulations q1p0 q1p0:0.01 q1p0:0.1 full q2p1           # the pointwise-volume table
    python benchmarks/robustness_seed_parameters.py 2 4 --activation-only --total-fibre-stretch \
        --max-iter 100 --formulations q1p0 q1p0:0.1 full q2p1      # the same, fibre term at |F a0|
    python benchmarks/robustness_seed_parameters.py 2 4 --activation-only --max-iter 100 \
        --formulations q1p0 full --matrix-shear 500 5000 50000 500000  # the muscle's G1 = G2 swept

For each run: the last converged load (activation ramp is load 0 -> 1, the 10 % pull 1 -> 2), the
number of increments and cut-backs, and at the last converged state the range of pointwise J (all
cells, and the share of Gauss points with |J - 1| > 1 %), of the element dilatation theta, of the
fibre stretch, the force on the fixed end (N), and the PARDISO inertia (positive, negative
eigenvalues of the tangent: a negative count means the equilibrium has become unstable).
Formulations: ``q1p0``, ``full``, ``q2p1`` (macro elements of 2x2x2 cells, n even), and
``q1p0:BETA`` (Q1P0 with the pointwise volumetric weight ``volumetric_stabilisation = BETA``).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from femuscle.errors import ConvergenceError  # noqa: E402
from femuscle.solve.newton import NewtonSolver, SolverSettings  # noqa: E402

from robustness_case import STEPS, robustness_problem  # noqa: E402


def run(n: int, formulation: str, max_iter: int, activation_only: bool, total_stretch: bool = False,
        matrix_shear: float = 500.0) -> None:
    form, _, beta = formulation.partition(":")
    pb = robustness_problem(n, form, beta=float(beta or 0.0), total_fibre_stretch=float(total_stretch),
                            matrix_shear=matrix_shear)
    lines: list[str] = []
    s = NewtonSolver(pb, SolverSettings(progress=False, max_iter=max_iter), log=lines.append)
    t0 = time.perf_counter()
    status = "converged"
    try:
        s.solve(STEPS[:1] if activation_only else STEPS)
    except ConvergenceError as exc:
        status = f"stopped: {exc}"
    r = s.results[-1]
    g = r.gauss
    cut = sum("cut back" in ln for ln in lines)
    its = sum(x.iterations for x in s.results)
    off = 100.0 * float((np.abs(g["J"] - 1.0) > 0.01).mean())
    print(f"n={n} ({pb.model.mesh.n_elements} el, {pb.model.n_dofs} dofs) {formulation:9s}{' total stretch' if total_stretch else ''} G {matrix_shear:g} Pa max_iter={max_iter}: "
          f"last load {r.time:.4f} (activation {r.activation.max():.3f}), {len(s.results) - 1} increments, "
          f"{its} iterations, {cut} cut-backs, {time.perf_counter() - t0:.1f} s")
    print(f"    J [{g['J'].min():.3f}, {g['J'].max():.3f}] (|J-1| > 1 % at {off:.1f} % of Gauss points)  "
          f"theta [{g['theta'].min():.4f}, {g['theta'].max():.4f}]  fibre stretch [{g['fibre_stretch'].min():.3f}, "
          f"{g['fibre_stretch'].max():.3f}]  fixed-end force {np.linalg.norm(r.reactions['zmin']):.3f} N  inertia {r.inertia}")
    print(f"    {status[:200]}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sizes", type=int, nargs="*", default=[3, 4, 6], help="cells across (4n along)")
    ap.add_argument("--formulations", nargs="+", default=None,
                    help="default: q1p0 and full with max_iter 25, then q1p0 with 60")
    ap.add_argument("--max-iter", type=int, default=25)
    ap.add_argument("--activation-only", action="store_true", help="stop after the activation ramp (load 1)")
    ap.add_argument("--total-fibre-stretch", action="store_true",
                    help="fibre term at |F a0| in both laws (total_fibre_stretch = 1; not the seed's law)")
    ap.add_argument("--matrix-shear", type=float, nargs="+", default=[500.0],
                    help="the muscle's G1 = G2 in Pa, one run per value (default: the seed's 500)")
    args = ap.parse_args()
    for g in args.matrix_shear:
        for n in args.sizes:
            if args.formulations is None:
                for form in ("q1p0", "full"):
                    run(n, form, 25, args.activation_only, args.total_fibre_stretch, g)
                run(n, "q1p0", 60, args.activation_only, args.total_fibre_stretch, g)
            else:
                for form in args.formulations:
                    run(n, form, args.max_iter, args.activation_only, args.total_fibre_stretch, g)
