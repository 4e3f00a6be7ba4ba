"""femuscle render: headless PNGs of a results folder, each checked to exist and to show something."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import pyvista as pv  # a declared dependency: no skip
from PIL import Image  # noqa: E402

from femuscle.cli import main  # noqa: E402
from femuscle.fibres.templates import load_template  # noqa: E402
from femuscle.fibres.tracked import sample_fibres  # noqa: E402
from femuscle.io.results import ResultsWriter  # noqa: E402
from femuscle.materials import BlemkerMuscle, BlemkerTendon  # noqa: E402
from femuscle.mesh.box import box_mesh  # noqa: E402
from femuscle.model import Model  # noqa: E402
from femuscle.solve.newton import SolverSettings, solve  # noqa: E402
from femuscle.solve.problem import Dirichlet, Problem, Step  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _not_blank(path: Path) -> None:
    img = np.asarray(Image.open(path).convert("RGB"), dtype=np.float64)
    assert img.shape[0] > 50 and img.shape[1] > 50, path
    # a blank picture is one colour; a drawing has many pixels away from the background
    bg = np.median(img.reshape(-1, 3), axis=0)
    drawn = np.abs(img - bg).sum(axis=2) > 30
    assert img.std() > 5.0, f"{path.name}: pixel standard deviation {img.std():.2f}"
    assert drawn.mean() > 0.01, f"{path.name}: only {100 * drawn.mean():.2f} % of pixels drawn"


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    out = tmp_path_factory.mktemp("render_run")
    L = 0.02
    mesh = box_mesh(2, 2, 4, (0.01, 0.01, L))
    zc = mesh.nodes[mesh.cells].mean(axis=1)[:, 2]
    model = Model(mesh, {"muscle": BlemkerMuscle(G1=5e3, G2=5e3), "tendon": BlemkerTendon()},
                  (zc > 0.75 * L).astype(np.int64), fibres=(0, 0, 1.0))
    fib = sample_fibres(mesh, load_template("parallel"), (2, 2), n_vertices=9)
    pb = Problem(model, dirichlet=[Dirichlet("xmin", "x", 0.0), Dirichlet("ymin", "y", 0.0), Dirichlet("zmin", "z", 0.0),
                                   Dirichlet("zmax", "z", lambda t: 0.1 * L * t)])
    w = ResultsWriter(out, model, fibres={"block": fib})
    solve(pb, [Step(1.0, dt=0.25)], SolverSettings(progress=False), callbacks=[w])
    w.finish("converged")
    return out


def test_render_writes_non_blank_pictures(results, tmp_path):
    from femuscle.render.cli_render import render_results

    files = render_results(results, tmp_path / "pics", frames=4, size=(400, 300))
    names = {f.name for f in files}
    expected = {"regions.png", "fibre_field.png", "tracked_fibres.png", "fibre_stretch.png", "J.png",
                "frames.png", "frames.gif", "sections.png", "fibre_lengths.png", "reactions.png"}
    assert expected <= names
    for f in files:
        assert f.exists() and f.stat().st_size > 0
        if f.suffix == ".png":
            _not_blank(f)
    gif = Image.open(tmp_path / "pics" / "frames.gif")
    assert gif.n_frames == 4
    strip = np.asarray(Image.open(tmp_path / "pics" / "frames.png").convert("RGB"), dtype=float)
    w = strip.shape[1] // 4
    # the block stretches 10 % and its colour (fibre stretch) changes: first and last frames differ
    assert np.abs(strip[:, :w] - strip[:, -w:]).mean() > 1.0


def test_render_cli(results, tmp_path, capsys):
    assert main(["render", str(results), "--out", str(tmp_path / "cli"), "--frames", "2", "--no-gif",
                 "--size", "320", "240"]) == 0
    assert (tmp_path / "cli" / "regions.png").exists()
    assert not (tmp_path / "cli" / "frames.gif").exists()
    assert "regions.png" in capsys.readouterr().out
    assert main(["render", str(tmp_path / "missing")]) == 2


@pytest.mark.slow
def test_render_knee(tmp_path):
    """The coarse RF knee case (reaches 100 deg, ~1 min) rendered, and its series read by VTK."""
    from femuscle.render.cli_render import render_results
    from femuscle.runner import run_case

    run_case(str(ROOT / "cases" / "rectus_femoris_coarse.toml"), str(tmp_path / "knee"), quiet=True)
    files = render_results(tmp_path / "knee", frames=3, size=(400, 300))
    for f in files:
        if f.suffix == ".png":
            _not_blank(f)
    # ParaView series: time = knee flexion in degrees (the fibres.csv column), all volumes positive
    from femuscle.io import load_results

    res = load_results(tmp_path / "knee")
    reader = pv.get_reader(str(tmp_path / "knee" / "run.pvd"))
    np.testing.assert_allclose(reader.time_values, res.times)
    tab = res.tables["fibres"]
    assert list(tab)[1] == "knee_flexion_deg"
    np.testing.assert_allclose(np.unique(tab["knee_flexion_deg"]), np.unique(res.times))
    assert res.times.max() == pytest.approx(100.0)
    for t in reader.time_values:
        reader.set_active_time_value(t)
        grid = reader.read()[0]
        assert grid.compute_cell_sizes(length=False, area=False).cell_data["Volume"].min() > 0


def test_render_contact_run_with_bones(tmp_path):
    """A FEBio run of a block pressed on a rigid plate: contact pressure picture, plate drawn as a bone."""
    from femuscle.io import load_results
    from femuscle.io.febio import run_febio
    from femuscle.render.cli_render import render_results
    from test_febio import _plate_feb

    feb, _ = _plate_feb(tmp_path, 0.001)
    run_febio(feb, tmp_path / "run", quiet=True)
    res = load_results(tmp_path / "run")
    bones = res.steps[-1].bones()
    assert bones is not None and bones.n_cells == 12  # the plate's six faces, two triangles each
    assert res.steps[-1].point_data["contact_pressure"].max() > 0
    files = render_results(tmp_path / "run", tmp_path / "pics", frames=2, gif=False, size=(320, 240))
    assert "contact_pressure.png" in {f.name for f in files}
    for f in files:
        if f.suffix == ".png":
            _not_blank(f)


def test_colour_range_of_constant_fields():
    """A field constant up to round-off is drawn in one colour (not stretched noise)."""
    from femuscle.render.scenes import _color_range

    lo, hi = _color_range(np.array([1.1 - 2e-16, 1.1, 1.1 + 4e-16]))
    assert lo < 1.1 - 1e-4 and hi > 1.1 + 1e-4
    assert _color_range(np.array([0.0, 2.0])) == (0.0, 2.0)
    assert _color_range(np.zeros(3)) == (-1.0, 1.0)


def test_sections_of_a_stretched_box_have_its_cross_section():
    """Plane cuts of a hex grid: a box 10 x 10 x 20 mm (2 x 2 x 4 hex, two materials split at
    z = 15 mm) stretched by 1.2 along x and sheared (x += 0.2 z) is cut by z = const into 4
    polygons of total area 1.2 x 100 mm^2, with the material of the cut level; the long axis is z."""
    from femuscle.render.sections import long_axis, polygon_area, section_polygons

    L = 0.02
    mesh = box_mesh(2, 2, 4, (0.01, 0.01, L))
    X = mesh.nodes
    x = np.column_stack([1.2 * X[:, 0] + 0.2 * X[:, 2], X[:, 1], X[:, 2]])
    grid = pv.UnstructuredGrid({pv.CellType.HEXAHEDRON: mesh.cells}, x)
    zc = X[mesh.cells].mean(axis=1)[:, 2]
    grid.cell_data["material_id"] = (zc > 0.75 * L).astype(np.int64)
    assert long_axis(x) == 2
    for level, mat in ((0.0123, 0), (0.0181, 1)):
        polys = section_polygons(grid, 2, level)
        assert len(polys) == 4
        assert {m for _, m in polys} == {mat}
        assert sum(polygon_area(p) for p, _ in polys) == pytest.approx(1.2e-4, rel=1e-10)
        # the cut lies where the shear puts it: x in [0.2 z, 0.2 z + 12 mm]
        allp = np.vstack([p for p, _ in polys])
        assert allp[:, 0].min() == pytest.approx(0.2 * level, abs=1e-12)
        assert allp[:, 0].max() == pytest.approx(0.2 * level + 0.012, abs=1e-12)
    assert section_polygons(grid, 2, 0.03) == []  # a plane beyond the box cuts nothing
