"""``femuscle render DIR``: headless PNGs (and a GIF) of a results folder.

Writes into ``DIR/render`` (or ``--out``): regions.png, fibre_field.png, tracked_fibres.png
(first and last step; knee runs: 0 and 100 degrees), fibre_stretch.png, J.png, contact_pressure.png (when the run has
contact), frames.png (a strip over the run) and frames.gif, sections.png (cross-sections at three
levels over the same steps: where each muscle sits against the others and the bones),
fibre_lengths.png and reactions.png. Works without a display (pyvista off-screen, matplotlib Agg).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from femuscle.errors import FemuscleError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", help="results folder (written by femuscle run)")
    p.add_argument("--out", default=None, help="folder for the pictures (default DIR/render)")
    p.add_argument("--frames", type=int, default=6, help="frames in the strip and GIF (default 6)")
    p.add_argument("--no-gif", action="store_true", help="do not write frames.gif")
    p.add_argument("--size", type=int, nargs=2, default=(800, 600), metavar=("W", "H"),
                   help="picture size in pixels (default 800 600)")


def render_results(results_dir, out=None, frames: int = 6, gif: bool = True,
                   size: tuple[int, int] = (800, 600)) -> list[Path]:
    """Render the results folder; returns the written files. Raises FemuscleError when the folder
    has no steps."""
    from femuscle.io.reader import load_results
    from femuscle.render import plots, scenes, sections

    res = load_results(results_dir)
    if not res.steps:
        raise FemuscleError(f"{results_dir}: no converged steps to render")
    out = Path(out) if out else Path(results_dir) / "render"
    out.mkdir(parents=True, exist_ok=True)
    tab = res.tables.get("fibres") or res.reactions
    time_label = list(tab)[1] if tab else "time"
    first, last = res.steps[0], res.steps[-1]
    if "knee" in time_label:  # knee runs: tracked fibres at 0 and 100 degrees of flexion (seed 002 fig. 3)
        first, last = _nearest_last(res, 0.0), _nearest_last(res, 100.0)
    names = list(res.summary.get("materials", {}))
    written: list[Path | None] = [
        scenes.regions_png(first, names, scenes.bones_of(first), out / "regions.png", size),
        scenes.fibre_field_png(first, out / "fibre_field.png", size),
        scenes.tracked_fibres_png(first, last, out / "tracked_fibres.png", time_label, (2 * size[0], size[1])),
        scenes.field_png(last, "fibre_stretch", out / "fibre_stretch.png", scenes.bones_of(last), size,
                         "fibre stretch (-)"),
        scenes.field_png(last, "J", out / "J.png", scenes.bones_of(last), size, "J = volume ratio (-)"),
    ]
    if "contact_pressure" in last.point_data:
        # seen from below through the (translucent) bones: contact is mostly on the far side
        written.append(scenes.field_png(last, "contact_pressure", out / "contact_pressure.png", scenes.bones_of(last),
                                        size, "contact pressure (Pa)", from_below=True))
    n = max(1, min(frames, len(res.steps)))
    pick = [res.steps[i] for i in np.unique(np.linspace(0, len(res.steps) - 1, n).round().astype(int))]
    images = scenes.frame_images(pick, "fibre_stretch", size=(size[0] // 2, size[1] // 2))
    written.append(_save_strip(images, out / "frames.png"))
    if gif:
        written.append(_save_gif(images, out / "frames.gif"))
    # knee runs: cut normal to the femur's long axis (y); others: normal to the mesh's long axis
    axis = 1 if "knee" in time_label else None
    written.append(sections.sections_png(pick, names, out / "sections.png", axis=axis, time_label=time_label))
    written.append(plots.fibre_lengths_png(res.tables.get("fibres", {}), out / "fibre_lengths.png"))
    written.append(plots.reactions_png(res.reactions, out / "reactions.png"))
    return [w for w in written if w is not None]


def _nearest_last(res, t: float):
    """The last step whose time is nearest ``t`` (so 0 degrees means after activation is ramped)."""
    d = np.abs(res.times - t)
    return res.steps[int(np.flatnonzero(d == d.min())[-1])]


def _save_strip(images: list[np.ndarray], path: Path) -> Path:
    from PIL import Image

    Image.fromarray(np.concatenate(images, axis=1)).save(path)
    return path


def _save_gif(images: list[np.ndarray], path: Path) -> Path:
    from PIL import Image

    frames = [Image.fromarray(im) for im in images]
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=400, loop=0)
    return path


def run(args) -> int:
    files = render_results(args.dir, args.out, frames=args.frames, gif=not args.no_gif, size=tuple(args.size))
    for f in files:
        print(f)
    return 0
