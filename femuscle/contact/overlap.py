"""An independent check of the contact: how deep contact slave nodes sit inside the body they
press on, measured on the bodies' actual closed surfaces.

The contact terms measure penetration with their own gap functions (a smoothed blend of the
master's vertex quadrics, or a closest-facet projection) and only for the slave nodes those
functions see. Where a gap function is wrong (a slave whose normal turns past the master's
edge drops out of the smoothed blend's facing test and sees no master at all) the term reports
no penetration while the node sits millimetres inside the other muscle; a one-pass pair does not
stop the master's nodes at all. This module measures the same thing without any contact
machinery: how deep the contact nodes lie inside the closed boundary of the body they press on
(the deformed boundary of a muscle's hexahedra, or a bone's triangulated surface in its current
pose; the knee runs check muscle pairs both ways, femuscle.knee.assemble). A node is inside
when the surface's generalised winding number at it is above 1/2 (solid angles, van Oosterom &
Strackee 1983, IEEE Trans Biomed Eng 30:125; Jacobson et al. 2013, ACM TOG 32:33), and its depth
is its distance to the surface (VTK's implicit distance, :func:`femuscle.geometry.anatomy.signed_distance`, whose
own sign is not used: VTK takes it from the closest cell's normal, which is wrong for points
whose closest point is a sharp corner of the hexahedral boundary).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np
import trimesh

from femuscle.contact.surfaces import boundary_faces
from femuscle.errors import ContactError
from femuscle.fem.hex8 import FACES
from femuscle.geometry.anatomy import signed_distance
from femuscle.mesh.hexmesh import HexMesh


def boundary_triangles(mesh: HexMesh, elements: np.ndarray | None = None) -> np.ndarray:
    """The closed boundary of a hex mesh (or of its ``elements``) as outward triangles (T, 3) of
    global node ids: its boundary faces (:func:`femuscle.contact.surfaces.boundary_faces`), each
    quad split in two."""
    ef = boundary_faces(mesh, elements)
    quads = mesh.cells[ef[:, 0][:, None], FACES[ef[:, 1]]]
    return np.vstack([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])


@nb.njit(cache=True, parallel=True)
def winding_numbers(points: np.ndarray, vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """The generalised winding number (P,) of a triangle surface at each point: the sum of the
    triangles' signed solid angles over 4 pi (1 inside a closed outward surface, 0 outside).
    Points outside the surface's bounding box get 0 without the sum."""
    lo = np.empty(3)
    hi = np.empty(3)
    for k in range(3):
        lo[k] = vertices[:, k].min()
        hi[k] = vertices[:, k].max()
    out = np.zeros(points.shape[0])
    for p in nb.prange(points.shape[0]):
        px, py, pz = points[p, 0], points[p, 1], points[p, 2]
        if px < lo[0] or px > hi[0] or py < lo[1] or py > hi[1] or pz < lo[2] or pz > hi[2]:
            continue
        acc = 0.0
        for t in range(triangles.shape[0]):
            i0, i1, i2 = triangles[t, 0], triangles[t, 1], triangles[t, 2]
            ax, ay, az = vertices[i0, 0] - px, vertices[i0, 1] - py, vertices[i0, 2] - pz
            bx, by, bz = vertices[i1, 0] - px, vertices[i1, 1] - py, vertices[i1, 2] - pz
            cx, cy, cz = vertices[i2, 0] - px, vertices[i2, 1] - py, vertices[i2, 2] - pz
            la = np.sqrt(ax * ax + ay * ay + az * az)
            lb = np.sqrt(bx * bx + by * by + bz * bz)
            lc = np.sqrt(cx * cx + cy * cy + cz * cz)
            det = ax * (by * cz - bz * cy) - ay * (bx * cz - bz * cx) + az * (bx * cy - by * cx)
            den = (la * lb * lc + (ax * bx + ay * by + az * bz) * lc + (bx * cx + by * cy + bz * cz) * la
                   + (cx * ax + cy * ay + cz * az) * lb)
            acc += 2.0 * np.arctan2(det, den)
        out[p] = acc / (4.0 * np.pi)
    return out


def _inside_closed(points: np.ndarray, vertices: np.ndarray, triangles: np.ndarray, who: str):
    """The closed surface as an outward trimesh and which points (P, 3) lie inside it (winding
    number > 1/2). The winding is taken from the signed volume, so either orientation works; the
    surface must be closed (every edge shared by two triangles), else ContactError naming ``who``."""
    surf = trimesh.Trimesh(np.asarray(vertices, dtype=np.float64), np.asarray(triangles, dtype=np.int64),
                           process=False)
    if not surf.is_watertight:
        raise ContactError(f"{who}: the surface is not closed (an edge does not have exactly two triangles)")
    if surf.volume < 0.0:
        surf = trimesh.Trimesh(surf.vertices, surf.faces[:, ::-1], process=False)
    inside = winding_numbers(points, np.ascontiguousarray(surf.vertices, dtype=np.float64),
                             np.ascontiguousarray(surf.faces, dtype=np.int64)) > 0.5
    return surf, inside


def depth_inside(points: np.ndarray, vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """How deep (m, >= 0; 0 outside) each point (P, 3) lies inside the closed surface (vertices,
    triangles). The surface's winding is taken from its signed volume, so either orientation
    works; it must be closed (every edge shared by two triangles)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if pts.shape[0] == 0:
        return np.zeros(0)
    surf, inside = _inside_closed(pts, vertices, triangles, "depth_inside")
    depth = np.zeros(pts.shape[0])
    if inside.any():
        depth[inside] = np.abs(signed_distance(pts[inside], surf))
    return depth


def distance_outside(points: np.ndarray, vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """How far (m, >= 0; 0 inside) each point (P, 3) lies outside the closed surface (vertices,
    triangles): the mirror of :func:`depth_inside`, by the same winding-number test."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if pts.shape[0] == 0:
        return np.zeros(0)
    surf, inside = _inside_closed(pts, vertices, triangles, "distance_outside")
    dist = np.zeros(pts.shape[0])
    if (~inside).any():
        dist[~inside] = np.abs(signed_distance(pts[~inside], surf))
    return dist


#: a pressed slave node farther than this (m) outside the body it presses on counts as pressed
#: where nothing touches it (:func:`contact_outside`): some ten times the penetrations the AL
#: updates leave (al_tolerance_m = 0.2 mm in the knee cases)
OUTSIDE_DISTANCE_M = 1.0e-3


@dataclass(frozen=True)
class PairOverlap:
    """One side of a contact pair: ``slave_nodes`` (global ids) checked against the closed
    surface of the master, given by ``master_triangles`` over mesh nodes (a muscle) or by a
    bone (``bone``: its name; the triangles are then the bone's, over its own vertices).

    For a muscle pair, ``term`` and ``pass_index`` name the contact term and the pass whose
    slaves press on this master (None: not checked by :func:`contact_outside`)."""

    label: str
    slave_nodes: np.ndarray
    master_triangles: np.ndarray
    bone: str | None = None
    term: object = None
    pass_index: int | None = None

    def depths(self, x: np.ndarray, bone_vertices: np.ndarray | None = None) -> np.ndarray:
        """Depth (m) of every slave node inside the master at mesh positions x (N, 3) (and, for
        a bone, its vertices (V, 3) in the current pose)."""
        verts = x if self.bone is None else bone_vertices
        if verts is None:
            raise ContactError(f"{self.label}: the bone's current vertices are needed")
        return depth_inside(x[self.slave_nodes], verts, self.master_triangles)


def max_overlap(checks: list[PairOverlap], x: np.ndarray, bones: dict[str, np.ndarray]) -> dict[str, tuple[float, int]]:
    """Per check label: (largest depth in m, the node that has it; -1 when none is inside).
    ``bones``: the current vertices of each bone a check refers to."""
    out: dict[str, tuple[float, int]] = {}
    for c in checks:
        d = c.depths(x, bones.get(c.bone) if c.bone is not None else None)
        out.setdefault(c.label, (0.0, -1))
        if d.size and d.max() > out[c.label][0]:
            k = int(np.argmax(d))
            out[c.label] = (float(d[k]), int(c.slave_nodes[k]))
    return out


def contact_outside(checks: list[PairOverlap], x: np.ndarray, time: float,
                    threshold: float = OUTSIDE_DISTANCE_M) -> dict[str, dict[str, float]]:
    """The other half of the independent check, for muscle pairs: where the contact presses
    slave nodes that do not touch the other body. Per check label (both passes of a pair
    together): ``force_n`` the normal force (N) on all pressed slaves, ``outside_force_n`` the
    part on slaves more than ``threshold`` (m) outside the closed surface of the body they press
    on, ``max_outside_m`` the largest distance outside of any pressed slave and ``node`` its id
    (-1 when none is pressed). A smoothed master's vertex quadrics reach up to the smoothing
    radius past an open boundary of its surface (docs/knee_notebook.md "The hole in the
    blend": "phantom" contact); a facet master presses only within its facets' reach."""
    out: dict[str, dict[str, float]] = {}
    for c in checks:
        if c.term is None or c.pass_index is None:
            continue
        slaves, f = c.term.slave_forces(x, time)[c.pass_index]
        on = f > 0.0
        d = distance_outside(x[slaves[on]], x, c.master_triangles)
        r = out.setdefault(c.label, {"force_n": 0.0, "outside_force_n": 0.0, "max_outside_m": 0.0, "node": -1})
        r["force_n"] += float(f[on].sum())
        r["outside_force_n"] += float(f[on][d > threshold].sum())
        if d.size and (r["node"] < 0 or d.max() > r["max_outside_m"]):
            k = int(np.argmax(d))
            r["max_outside_m"], r["node"] = float(d[k]), int(slaves[on][k])
    return out
