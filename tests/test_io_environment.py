"""The software record of a run: summary.json "environment", and the log line of a resume with
other versions."""

from __future__ import annotations

import json
from importlib import metadata

import numpy as np
import pytest

import femuscle.io.results as results_mod
from femuscle.io.environment import PACKAGES, VARIABLES, describe, environment, environment_changes
from femuscle.io.results import ResultsWriter
from femuscle.materials import BlemkerMuscle
from femuscle.mesh.box import box_mesh
from femuscle.model import Model
from femuscle.solve.newton import SolverSettings, solve
from femuscle.solve.problem import Dirichlet, Problem, Step


def test_environment_names_the_installed_versions():
    env = environment()
    assert env["packages"]["numpy"] == np.__version__
    assert env["packages"]["femuscle"] == metadata.version("femuscle")
    assert set(env["packages"]) == set(PACKAGES)
    assert env["python"].count(".") == 2 and env["cpu"]


def test_environment_names_the_loaded_blas_kernels():
    from threadpoolctl import threadpool_info

    blas = environment()["blas"]
    assert blas == sorted(blas)
    for lib in threadpool_info():
        if lib.get("internal_api") == "openblas":
            # OpenBLAS says which kernel set it picked (or OPENBLAS_CORETYPE chose)
            assert f"openblas {lib['version']} ({lib['architecture']})" in blas


def test_environment_changes_name_another_blas_kernel_but_not_a_missing_record():
    a = {"cpu": "A", "blas": ["openblas 0.3.31 (Haswell)"]}
    b = {"cpu": "A", "blas": ["openblas 0.3.31 (SkylakeX)"]}
    assert environment_changes(a, b) == ["blas openblas 0.3.31 (Haswell) -> openblas 0.3.31 (SkylakeX)"]
    # a summary written before the BLAS record existed
    assert environment_changes({"cpu": "A"}, b) == []


def test_environment_changes_lists_each_difference_in_order():
    a = {"python": "3.11.7", "machine": "x86_64", "cpu": "A",
         "packages": {"numpy": "2.4.6", "numba": "0.68.0", "mkl": "2026.1.0", "vtk": "9.7.2"}}
    b = {"python": "3.11.7", "machine": "x86_64", "cpu": "B",
         "packages": {"numpy": "2.4.6", "numba": "0.68.1", "mkl": None, "vtk": "9.7.2"}}
    assert environment_changes(a, b) == ["cpu A -> B", "numba 0.68.0 -> 0.68.1", "mkl 2026.1.0 -> None"]
    assert environment_changes(a, a) == []
    # a summary from before the record existed
    assert environment_changes(None, b) == []


def _block_problem():
    L = 0.02
    mesh = box_mesh(1, 1, 2, (0.01, 0.01, L))
    model = Model(mesh, {"m": BlemkerMuscle()}, fibres=(0, 0, 1.0))
    return Problem(model, dirichlet=[Dirichlet("xmin", "x", 0.0), Dirichlet("ymin", "y", 0.0),
                                     Dirichlet("zmin", "z", 0.0), Dirichlet("zmax", "z", lambda t: 0.05 * L * t)])


def test_summary_records_the_environment_and_a_resume_with_other_versions_says_so(tmp_path, monkeypatch):
    pb = _block_problem()
    w = ResultsWriter(tmp_path, pb.model)
    solve(pb, [Step(1.0, dt=0.5)], SolverSettings(progress=False), callbacks=[w])
    first = json.loads((tmp_path / "summary.json").read_text())
    assert first["environment"] == environment()
    assert "environment_before_resume" not in first
    # the log starts with what the run is computed with
    head = (tmp_path / "log.txt").read_text().splitlines()[0]
    assert head.startswith("started ") and describe(environment()) in head
    assert f"numpy {np.__version__}" in head and f"femuscle {metadata.version('femuscle')}" in head

    # the same software: nothing logged but the resume, nothing kept
    ResultsWriter(tmp_path, pb.model, resume=True)._write_summary()
    assert "resumed with other software" not in (tmp_path / "log.txt").read_text()
    assert (tmp_path / "log.txt").read_text().splitlines()[-1].startswith("resumed ")
    assert "environment_before_resume" not in json.loads((tmp_path / "summary.json").read_text())

    # resumed with another numba: the log says which, the summary keeps the earlier record
    other = environment()
    other["packages"]["numba"] = "0.0.1"
    monkeypatch.setattr(results_mod, "environment", lambda: other)
    w2 = ResultsWriter(tmp_path, pb.model, resume=True)
    w2._write_summary()
    log = (tmp_path / "log.txt").read_text()
    assert f"numba {first['environment']['packages']['numba']} -> 0.0.1" in log
    summ = json.loads((tmp_path / "summary.json").read_text())
    assert summ["environment"]["packages"]["numba"] == "0.0.1"
    assert summ["environment_before_resume"] == first["environment"]

    # a second resume keeps the first part's record, not the second's
    third = environment()
    third["packages"]["numba"] = "0.0.2"
    monkeypatch.setattr(results_mod, "environment", lambda: third)
    ResultsWriter(tmp_path, pb.model, resume=True)._write_summary()
    summ = json.loads((tmp_path / "summary.json").read_text())
    assert summ["environment_before_resume"] == first["environment"]
    assert "numba 0.0.1 -> 0.0.2" in (tmp_path / "log.txt").read_text()


def test_the_code_path_variables_are_recorded_when_set(monkeypatch):
    for k in VARIABLES:
        monkeypatch.delenv(k, raising=False)
    unset = environment()
    assert unset["variables"] == {}
    monkeypatch.setenv("MKL_CBWR", "AVX2")
    set_ = environment()
    assert set_["variables"] == {"MKL_CBWR": "AVX2"}
    assert "; MKL_CBWR=AVX2" in describe(set_) and "MKL_CBWR" not in describe(unset)
    assert environment_changes(unset, set_) == ["$MKL_CBWR (unset) -> AVX2"]
    assert environment_changes(set_, unset) == ["$MKL_CBWR AVX2 -> (unset)"]


@pytest.mark.parametrize("key", ["python", "machine", "cpu"])
def test_environment_changes_notices_the_interpreter_and_the_processor(key):
    a = environment()
    b = json.loads(json.dumps(a))
    b[key] = "other"
    assert environment_changes(a, b) == [f"{key} {a[key]} -> other"]


def test_version_prints_the_environment(capsys):
    from femuscle.cli import main

    assert main(["--version"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0] == f"femuscle {metadata.version('femuscle')}"
    assert out[1] == describe(environment())
