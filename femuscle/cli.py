"""The ``femuscle`` command line.

    femuscle run CASE --out DIR [--resume] [--force] [--threads N] [--quiet]
    femuscle validate CASE
    femuscle mesh ...       (see femuscle mesh --help)
    femuscle compare DIR    (see femuscle compare --help)

Exit codes: 0 success; 2 bad input (one-line message, no traceback); 3 a run that stopped
without converging (finished steps kept on disk); 1 anything else (a bug: traceback printed).
"""

from __future__ import annotations

import argparse
import os
import sys


def _set_threads(n: int | None) -> None:
    """One thread setting for numba, MKL and OpenMP; must run before numba/MKL load."""
    if n is None:
        return
    if n < 1:
        raise SystemExit("femuscle: error: --threads must be >= 1")
    for var in ("NUMBA_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[var] = str(n)


def _optional_subcommand(sub, name: str, module: str, help_: str) -> None:
    """Register a sub-command whose module another part of the package provides."""
    import importlib

    try:
        mod = importlib.import_module(module)
    except ImportError:
        return
    p = sub.add_parser(name, help=help_)
    mod.add_arguments(p)
    p.set_defaults(func=mod.run)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="femuscle", description="3D finite-element muscle models (Blemker & Delp style).")
    ap.add_argument("--version", action="store_true",
                    help="print the version, and the Python, CPU and numerical packages a run would be computed with "
                         "(summary.json 'environment'), and exit")
    sub = ap.add_subparsers(dest="command")
    p = sub.add_parser("run", help="run a case file and write its results folder")
    p.add_argument("case", help="case file (TOML)")
    p.add_argument("--out", required=True, help="results folder")
    p.add_argument("--resume", action="store_true", help="continue from the last converged step in --out")
    p.add_argument("--force", action="store_true", help="overwrite an existing results folder")
    p.add_argument("--threads", type=int, default=None,
                   help="threads for numba's kernels and PARDISO (default: all cores; [solver] linear_threads "
                        "sets PARDISO's apart); the result does not depend on N")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_run)
    p = sub.add_parser("validate", help="check a case file without running it")
    p.add_argument("case")
    p.set_defaults(func=cmd_validate)
    _optional_subcommand(sub, "mesh", "femuscle.mesh.cli_mesh", "mesh a surface or a built-in muscle")
    _optional_subcommand(sub, "compare", "femuscle.analysis.cli_compare", "compare a knee run with lumped models")
    _optional_subcommand(sub, "render", "femuscle.render.cli_render", "headless PNG renders and plots of a results folder")
    _optional_subcommand(sub, "export", "femuscle.io.cli_export", "export a case (e.g. as FEBio .feb)")
    _optional_subcommand(sub, "sweep", "femuscle.study.cli_sweep", "run a parameter study on Dask")
    return ap


def cmd_validate(args) -> int:
    if str(args.case).lower().endswith(".feb"):
        from femuscle.io.febio import read_febio

        feb = read_febio(args.case)
        print(f"{args.case}: valid ({feb.model.mesh.n_elements} elements, {feb.model.n_dofs} dofs, {len(feb.steps)} steps)")
        return 0
    from femuscle.case import build_problem, load_case

    case = load_case(args.case)
    model, problem, steps = build_problem(case)
    print(f"{args.case}: valid ({model.mesh.n_elements} elements, {model.n_dofs} dofs, {len(steps)} steps)")
    return 0


def cmd_run(args) -> int:
    from femuscle.runner import run_case

    return run_case(args.case, args.out, resume=args.resume, force=args.force, quiet=args.quiet)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    # the BLAS kernels and the threads must be fixed before numpy, numba or MKL is imported
    from femuscle.blas_kernel import pin_openblas_kernel

    pin_openblas_kernel()
    if "--threads" in argv:
        i = argv.index("--threads")
        try:
            _set_threads(int(argv[i + 1]))
        except (IndexError, ValueError):
            print("femuscle: error: --threads needs an integer", file=sys.stderr)
            return 2
    ap = build_parser()
    args = ap.parse_args(argv)
    if args.version:
        from femuscle import __version__
        from femuscle.io.environment import describe, environment

        print(f"femuscle {__version__}")
        # what a bug report needs: a run's path hangs on these (femuscle.io.environment)
        print(describe(environment()))
        return 0
    if not getattr(args, "func", None):
        ap.print_help()
        return 2
    from femuscle.errors import FemuscleError, interrupt_cause

    previous = _terminate_as_interrupt()
    try:
        return int(args.func(args) or 0)
    except FemuscleError as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"femuscle: error: {msg}", file=sys.stderr)
        return exc.exit_code
    except BaseException as exc:
        if interrupt_cause(exc) is None:
            raise
        print("femuscle: interrupted; finished steps are kept", file=sys.stderr)
        return 130
    finally:
        # main() called from Python (tests, notebooks): the caller's SIGTERM handling comes back
        if previous is not None:
            import signal

            signal.signal(signal.SIGTERM, previous)


def _terminate_as_interrupt():
    """Treat SIGTERM (a batch system's or ``timeout``'s stop) like Ctrl-C, so that a run records
    how it ended in summary.json and keeps its finished steps instead of dying mid-write (the
    outputs are written atomically either way). Only possible from the main thread; returns the
    handler it replaced (None when it did not install one)."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return None

    def _raise(signum, frame):
        raise KeyboardInterrupt(f"terminated by signal {signum}")

    return signal.signal(signal.SIGTERM, _raise)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
