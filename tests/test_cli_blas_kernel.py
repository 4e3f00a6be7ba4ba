"""The command line fixes OpenBLAS's kernel set (``femuscle.blas_kernel.pin_openblas_kernel``, called by ``femuscle.cli.main``), so a run's
path does not hang on the kernels OpenBLAS would pick for the processor.

Each check runs ``femuscle`` in a fresh interpreter: the kernels are chosen when numpy loads."""

from __future__ import annotations

import os
import platform
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from threadpoolctl import threadpool_info

from femuscle.blas_kernel import OPENBLAS_KERNEL, cpu_flags, pin_openblas_kernel

ROOT = Path(__file__).resolve().parents[1]

X86 = platform.machine().lower() in ("x86_64", "amd64")
OPENBLAS = any(lib.get("internal_api") == "openblas" for lib in threadpool_info())
needs_pin = pytest.mark.skipif(
    not (X86 and OPENBLAS and {"avx2", "fma"} <= cpu_flags()),
    reason="the kernel is pinned on x86-64 processors with AVX2 and FMA whose numpy uses OpenBLAS")


def _env(**set_: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_CORETYPE"}
    env.update(set_)
    return env


def _cli(args: list[str], env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "femuscle.cli", *args], env=env, capture_output=True, text=True,
                          cwd=ROOT)


@needs_pin
def test_an_unset_kernel_is_pinned_and_openblas_loads_it():
    out = _cli(["--version"], _env())
    assert out.returncode == 0, out.stderr
    line = out.stdout.splitlines()[1]
    assert f"OPENBLAS_CORETYPE={OPENBLAS_KERNEL}" in line
    # what OpenBLAS itself reports it loaded (threadpoolctl), not only the variable
    assert f"({OPENBLAS_KERNEL})" in line


@pytest.mark.skipif(not (X86 and OPENBLAS), reason="OpenBLAS on x86-64 needed")
def test_a_users_own_choice_is_kept():
    out = _cli(["--version"], _env(OPENBLAS_CORETYPE="Nehalem"))
    assert out.returncode == 0, out.stderr
    line = out.stdout.splitlines()[1]
    assert "OPENBLAS_CORETYPE=Nehalem" in line and "(Nehalem)" in line


def test_nothing_is_pinned_once_numpy_is_loaded(monkeypatch):
    # here numpy is loaded: setting the variable now would change nothing but the record
    monkeypatch.delenv("OPENBLAS_CORETYPE", raising=False)
    assert "numpy" in sys.modules
    pin_openblas_kernel()
    assert "OPENBLAS_CORETYPE" not in os.environ


@needs_pin
def test_a_run_takes_the_path_of_the_pinned_kernel_bitwise(tmp_path):
    """The coarse RF to 5 deg, once with the variable unset and once set to the pinned kernel by
    hand: the same state to the last bit. Without the pin the unset run takes the kernels this
    processor picks, and on an AVX-512 machine (SkylakeX kernels) its state differs by ~1e-9 m."""
    text = (ROOT / "cases" / "rectus_femoris_coarse.toml").read_text()
    assert text.count("end_deg = 100.0") == 1
    case = tmp_path / "rf5.toml"
    case.write_text(text.replace("end_deg = 100.0", "end_deg = 5.0"))
    states = []
    for name, env in (("unset", _env()), ("by_hand", _env(OPENBLAS_CORETYPE=OPENBLAS_KERNEL))):
        out = _cli(["run", str(case), "--out", str(tmp_path / name), "--threads", "1", "--quiet"], env)
        assert out.returncode == 0, out.stderr
        states.append(np.load(tmp_path / name / "checkpoint" / "state.npz")["u"])
    assert np.array_equal(states[0], states[1])
