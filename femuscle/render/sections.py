"""Cross-sections of a results folder: where each muscle sits against the bones, step by step.

A 3D picture hides where a muscle has gone relative to its neighbours (a belly that leaves the
muscle under it, or wraps round a bone, looks much the same from outside). Plane sections at fixed
levels show it directly: each panel is the cut of the deformed mesh (filled, one colour per
muscle; tendon and aponeurosis darker) and of the bone surfaces (black outlines) by one plane
normal to the long axis, at one step. Knee runs are cut normal to the femur's long axis y.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from femuscle.render.plots import _save, plt

_AXES = "xyz"


def long_axis(points: np.ndarray) -> int:
    """Index (0, 1, 2) of the coordinate axis along which ``points`` (n, 3) m extend furthest."""
    p = np.asarray(points, dtype=np.float64)
    return int(np.argmax(p.max(axis=0) - p.min(axis=0)))


def _in_plane(axis: int) -> list[int]:
    """The two coordinate indices of a plane normal to ``axis``, ascending."""
    return [i for i in range(3) if i != axis]


def _cut(data, axis: int, level: float, **kw):
    """pyvista's plane cut of ``data`` by x[axis] = level (m)."""
    normal = np.zeros(3)
    normal[axis] = 1.0
    origin = np.asarray(data.center, dtype=np.float64)
    origin[axis] = level
    return data.slice(normal=normal, origin=origin, **kw)


def _vtk_cells(flat: np.ndarray) -> list[np.ndarray]:
    """Point-id lists of VTK's flat cell layout (n, i0 .. i(n-1), n, ...)."""
    out, k = [], 0
    while k < len(flat):
        n = int(flat[k])
        out.append(np.asarray(flat[k + 1:k + 1 + n]))
        k += n + 1
    return out


def section_polygons(grid, axis: int, level: float) -> list[tuple[np.ndarray, int]]:
    """The cut of a hexahedral pyvista grid by the plane x[axis] = level (m): one (k, 2) polygon
    per cut cell, in the plane's other two coordinates (m, ascending axis order), with the cell's
    ``material_id`` (-1 when the grid has none)."""
    cut = _cut(grid, axis, level, generate_triangles=False)
    if cut.n_cells == 0:
        return []
    pts = np.asarray(cut.points)[:, _in_plane(axis)]
    mats = np.asarray(cut.cell_data["material_id"]) if "material_id" in cut.cell_data else np.full(cut.n_cells, -1)
    return [(pts[ids], int(m)) for ids, m in zip(_vtk_cells(np.asarray(cut.faces)), mats)]


def polygon_area(poly: np.ndarray) -> float:
    """Area (m^2) of a simple planar polygon (k, 2) (shoelace formula)."""
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def _outline_segments(surface, axis: int, level: float) -> list[np.ndarray]:
    """The cut of a triangulated surface (pyvista PolyData) by the plane: (2, 2) segments (m)."""
    cut = _cut(surface, axis, level)
    if cut.n_cells == 0:
        return []
    pts = np.asarray(cut.points)[:, _in_plane(axis)]
    return [pts[ids[j:j + 2]] for ids in _vtk_cells(np.asarray(cut.lines)) for j in range(len(ids) - 1)]


def sections_png(steps, material_names: list[str], out: Path, levels=None, axis: int | None = None,
                 time_label: str = "time") -> Path | None:
    """A grid of cross-sections: one row per level, one column per step (``steps``: the reader's
    StepData). ``material_names`` ("muscle.region", index = material_id) give the colours (one per
    muscle; non-muscle regions darker). ``levels`` (m) default to 25 / 45 / 65 % of the first
    step's extent along ``axis`` (default: its long axis). Returns None when nothing is cut."""
    from femuscle.render.scenes import grid_of

    if not steps:
        return None
    grids = [grid_of(s) for s in steps]
    p0 = np.asarray(grids[0].points)
    axis = long_axis(p0) if axis is None else int(axis)
    if levels is None:
        lo, hi = p0[:, axis].min(), p0[:, axis].max()
        levels = [hi - f * (hi - lo) for f in (0.25, 0.45, 0.65)]
    muscles = list(dict.fromkeys(n.split(".")[0] for n in material_names)) or [""]
    cmap = plt.get_cmap("tab10")

    def colour(mat: int):
        if mat < 0 or mat >= len(material_names):
            return (0.6, 0.6, 0.6)
        muscle, _, region = material_names[mat].partition(".")
        rgb = np.asarray(cmap(muscles.index(muscle) % 10)[:3])
        return tuple(rgb if region in ("", "muscle") else 0.55 * rgb)

    keep = [_AXES[i] for i in _in_plane(axis)]
    fig, axes = plt.subplots(len(levels), len(steps), figsize=(2.6 * len(steps), 2.6 * len(levels)),
                             squeeze=False)
    drawn = 0
    for j, (step, grid) in enumerate(zip(steps, grids)):
        bones = step.bones()
        for i, level in enumerate(levels):
            ax = axes[i][j]
            for poly, mat in section_polygons(grid, axis, level):
                ax.fill(1e3 * poly[:, 0], 1e3 * poly[:, 1], color=colour(mat), lw=0.2, ec="k")
                drawn += 1
            if bones is not None:
                for seg in _outline_segments(bones, axis, level):
                    ax.plot(1e3 * seg[:, 0], 1e3 * seg[:, 1], "k-", lw=0.8)
            ax.set_aspect("equal", adjustable="datalim")
            ax.tick_params(labelsize=6)
            ax.set_title(f"{time_label} {step.time:g}, {_AXES[axis]} = {1e3 * level:.0f} mm", fontsize=7)
            if j == 0:
                ax.set_ylabel(f"{keep[1]} (mm)", fontsize=7)
            if i == len(levels) - 1:
                ax.set_xlabel(f"{keep[0]} (mm)", fontsize=7)
    if drawn == 0:
        plt.close(fig)
        return None
    handles = [plt.Rectangle((0, 0), 1, 1, color=cmap(k % 10)) for k in range(len(muscles))]
    axes[0][0].legend(handles, muscles, loc="best", fontsize=6)
    return _save(fig, out)
