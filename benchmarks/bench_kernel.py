"""Element-kernel benchmark on a case's own mesh: ms per call of the hex8 residual + tangent and
of the residual alone (line-search trials), on one and on all numba threads.

    python benchmarks/bench_kernel.py                         # cases/rf_vi_knee.toml
    python benchmarks/bench_kernel.py cases/rf_vi_knee_coarse.toml --reps 50

The state is the reference mesh plus a random displacement (0.1 mm, seed 0) at 20 % activation;
each figure is the mean over ``--reps`` calls after one warm-up call, taken in ``--batches`` batches:
the fastest batch is printed first, the median after it. This machine's timings vary by tens of per
cent between runs (the median more than the fastest batch): compare codes by alternating runs.
"""

from __future__ import annotations

import argparse
import time
import tomllib
from pathlib import Path

import numba
import numpy as np

from femuscle.case import parse_knee_case
from femuscle.knee.assemble import assemble_knee

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("case", nargs="?", default=str(ROOT / "cases" / "rf_vi_knee.toml"))
    ap.add_argument("--reps", type=int, default=20, help="calls per batch")
    ap.add_argument("--batches", type=int, default=5, help="batches; fastest and median printed")
    args = ap.parse_args()
    with open(args.case, "rb") as fh:
        case = parse_knee_case(tomllib.load(fh), args.case)
    model = assemble_knee(case).model
    u = 1e-4 * np.random.default_rng(0).standard_normal((model.n_nodes, 3))
    act = np.full(model.mesh.n_elements, 0.2)
    print(f"{Path(args.case).name}: {model.mesh.n_elements} hex, {model.mesh.n_elements * model.n_gauss} Gauss points")
    print("threads | tangent (ms): fastest batch, median | residual only (ms): fastest batch, median")
    for nt in sorted({1, numba.config.NUMBA_NUM_THREADS}):
        numba.set_num_threads(nt)
        row = []
        for tangent in (True, False):
            model.element_arrays(u, act, tangent)
            batches = []
            for _ in range(args.batches):
                t0 = time.perf_counter()
                for _ in range(args.reps):
                    model.element_arrays(u, act, tangent)
                batches.append(1e3 * (time.perf_counter() - t0) / args.reps)
            row.append(f"{min(batches):.1f}, {float(np.median(batches)):.1f}")
        print(f"{nt} | {row[0]} | {row[1]}")


if __name__ == "__main__":
    main()
