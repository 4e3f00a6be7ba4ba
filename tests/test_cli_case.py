"""Case files and the command line: validation messages, exit codes, results on disk."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from femuscle.case import load_case
from femuscle.cli import main
from femuscle.errors import CaseError
from femuscle.io.vtk import read_pvd

ROOT = Path(__file__).resolve().parents[1]
BLOCK = ROOT / "cases" / "examples" / "muscle_block.toml"
INVERT = ROOT / "cases" / "examples" / "inverting_block.toml"


def _write(tmp_path, text: str) -> Path:
    p = tmp_path / "case.toml"
    p.write_text(text)
    return p


def test_example_case_validates(capsys):
    assert main(["validate", str(BLOCK)]) == 0
    assert "valid" in capsys.readouterr().out


@pytest.mark.parametrize(
    "edit, message",
    [
        (("G1 = 500.0", "G1 = -500.0"), "materials.muscle"),
        (("G1 = 500.0", "G11 = 500.0"), "did you mean 'G1'"),
        (('components = "x"', 'components = "w"'), "boundary[0].components"),
        (("[[steps]]\nend = 2.0", "[[steps]]\nend = 0.5"), "steps[1].end"),
        (("kind = \"box\"", "kind = \"box\"\nsize = 3"), "mesh.size: unknown key"),
        (('law = "blemker_muscle"', 'law = "blemker_musle"'), "did you mean 'blemker_muscle'"),
        (("value = 0.2", "value = 1.2"), "activation.value"),
    ],
)
def test_invalid_case_names_file_key_and_expectation(tmp_path, edit, message):
    text = BLOCK.read_text()
    assert edit[0] in text
    p = _write(tmp_path, text.replace(edit[0], edit[1], 1))
    with pytest.raises(CaseError) as info:
        load_case(p)
    assert str(p) in str(info.value)
    assert message in str(info.value)


def test_cli_bad_case_exit_2_without_traceback(tmp_path):
    p = _write(tmp_path, BLOCK.read_text().replace("G1 = 500.0", "G1 = -1.0"))
    r = subprocess.run([sys.executable, "-m", "femuscle.cli", "run", str(p), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "G1" in r.stderr


def test_cli_unconverged_run_exit_3_keeps_steps(tmp_path):
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "femuscle.cli", "run", str(INVERT), "--out", str(out), "--quiet"],
                       capture_output=True, text=True)
    assert r.returncode == 3, r.stderr
    assert "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "unconverged"
    entries = read_pvd(out / "run.pvd")
    assert len(entries) == summary["n_steps"] >= 2
    for _, f in entries:
        assert (out / f).exists()
    assert entries[-1][0] < 1.0


def test_run_writes_results_folder_and_resume(tmp_path):
    import numpy as np
    import pyvista as pv

    out = tmp_path / "block"
    assert main(["run", str(BLOCK), "--out", str(out), "--quiet"]) == 0
    for name in ("case.toml", "run.pvd", "reactions.csv", "summary.json", "log.txt", "checkpoint/state.npz"):
        assert (out / name).exists(), name
    entries = read_pvd(out / "run.pvd")
    assert entries[-1][0] == pytest.approx(2.0)
    grid = pv.read(out / entries[-1][1])
    assert grid.n_cells == 3 * 3 * 6
    # VTK's own reader sees positive volumes in every (deformed) cell, in VTK hex order
    vols = grid.compute_cell_sizes(length=False, area=False, volume=True).cell_data["Volume"]
    assert np.all(vols > 0)
    for key in ("fibre_direction", "fibre_direction_current", "fibre_stretch", "J", "cauchy_stress", "material_id"):
        assert key in grid.cell_data, key
    assert "displacement" in grid.point_data
    # fibres pulled 10 %: fibre stretch ~1.1 and the current direction still along z
    assert np.allclose(grid.cell_data["fibre_stretch"], 1.1, rtol=2e-3)
    n_before = len(entries)
    # resume from the last checkpoint: nothing left to do, nothing lost
    assert main(["run", str(BLOCK), "--out", str(out), "--quiet", "--resume"]) == 0
    assert len(read_pvd(out / "run.pvd")) == n_before


def test_resume_continues_from_last_converged_step(tmp_path):
    """Stop after the activation step, then resume the full case: the final state equals that of
    an uninterrupted run and the earlier steps are kept."""
    import numpy as np

    full_text = BLOCK.read_text()
    cut = full_text.split("[[steps]]\nend = 2.0")[0]
    short = _write(tmp_path, cut)
    out = tmp_path / "resumed"
    assert main(["run", str(short), "--out", str(out), "--quiet"]) == 0
    n_short = len(read_pvd(out / "run.pvd"))
    assert main(["run", str(BLOCK), "--out", str(out), "--quiet", "--resume"]) == 0
    ref = tmp_path / "ref"
    assert main(["run", str(BLOCK), "--out", str(ref), "--quiet"]) == 0
    a = np.load(out / "checkpoint" / "state.npz")["u"]
    b = np.load(ref / "checkpoint" / "state.npz")["u"]
    np.testing.assert_allclose(a, b, atol=1e-10)
    entries = read_pvd(out / "run.pvd")
    assert len(entries) > n_short
    assert all((out / f).exists() for _, f in entries)


def test_existing_results_folder_needs_force(tmp_path):
    out = tmp_path / "o"
    assert main(["run", str(BLOCK), "--out", str(out), "--quiet"]) == 0
    stamp = (out / "summary.json").read_text()
    assert main(["run", str(BLOCK), "--out", str(out), "--quiet"]) == 2
    assert (out / "summary.json").read_text() == stamp  # nothing written over
    assert main(["run", str(BLOCK), "--out", str(out), "--quiet", "--force"]) == 0


def test_force_on_a_folder_that_cannot_be_emptied(tmp_path, monkeypatch, capsys):
    """--force on a folder another process is still writing into (rmtree fails with ENOTEMPTY):
    a one-line error and exit code 2, no traceback."""
    import errno
    import shutil

    out = tmp_path / "o"
    assert main(["run", str(BLOCK), "--out", str(out), "--quiet"]) == 0
    capsys.readouterr()

    def busy(path, *a, **k):
        raise OSError(errno.ENOTEMPTY, "Directory not empty", str(path))

    monkeypatch.setattr(shutil, "rmtree", busy)
    assert main(["run", str(BLOCK), "--out", str(out), "--quiet", "--force"]) == 2
    err = capsys.readouterr().err
    assert "could not empty the results folder" in err and "Directory not empty" in err
    assert "Traceback" not in err


def test_main_gives_the_callers_sigterm_handler_back(tmp_path):
    """main() turns SIGTERM into an interrupt only while it runs: called from Python (a test run,
    a notebook), the caller's handler is back afterwards, also after an error."""
    import signal

    def mine(signum, frame):  # pragma: no cover - never delivered
        pass

    old = signal.signal(signal.SIGTERM, mine)
    try:
        assert main(["run", str(BLOCK), "--out", str(tmp_path / "o"), "--quiet"]) == 0
        assert signal.getsignal(signal.SIGTERM) is mine
        assert main(["run", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "p"), "--quiet"]) == 2
        assert signal.getsignal(signal.SIGTERM) is mine
    finally:
        signal.signal(signal.SIGTERM, old)


def test_sigterm_is_recorded_and_keeps_finished_steps(tmp_path):
    """A run stopped with SIGTERM (batch systems, ``timeout``) ends like Ctrl-C: exit code 130,
    summary.json says how it ended, and every step it finished is kept."""
    import json
    import signal
    import subprocess
    import sys
    import time

    case = Path(__file__).resolve().parents[1] / "cases" / "rectus_femoris_coarse.toml"
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "femuscle.cli", "run", str(case), "--out", str(out),
                             "--quiet", "--threads", "1"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    t0 = time.time()
    while not (out / "steps" / "step_0004.vtu").exists():
        assert proc.poll() is None, proc.communicate()
        assert time.time() - t0 < 300
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "interrupted; finished steps are kept" in err and "Traceback" not in err
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "interrupted" and "terminated by signal" in s["message"]
    entries = read_pvd(out / "run.pvd")
    assert entries and all((out / f).exists() for _, f in entries)
    assert (out / "checkpoint" / "state.npz").exists()


def test_an_interrupt_wrapped_by_a_library_is_still_an_interrupt():
    """Ctrl-C / SIGTERM landing inside a library call can surface as another exception caused by
    the KeyboardInterrupt: it is reported as the interruption (exit 130), not as a failure."""
    from femuscle.errors import failure_message, interrupt_cause

    try:
        try:
            raise KeyboardInterrupt("terminated by signal 15")
        except KeyboardInterrupt as ki:
            raise SystemError("returned a result with an exception set") from ki
    except SystemError as exc:
        wrapped = exc
    assert isinstance(interrupt_cause(wrapped), KeyboardInterrupt)
    assert failure_message(wrapped) == "KeyboardInterrupt: terminated by signal 15"
    assert interrupt_cause(ValueError("x")) is None and failure_message(ValueError("x")) == "ValueError: x"
