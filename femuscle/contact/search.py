"""Candidate search for node-to-surface contact: Verlet lists from KD-trees (scipy cKDTree).

Deformable masters: for every slave point the list holds the master facets whose centroid lies
within ``r_search + R_max + margin`` of the point at the last rebuild (R_max = the largest
centroid-to-corner distance of a facet). A facet with any point within ``r_search`` of the slave
point is then guaranteed to be in the list as long as the slave point and the facet nodes together
have moved less than ``margin`` since the rebuild, so the lists are exact until then; they are
rebuilt when that bound is exceeded.

Rigid bones are searched in their own body frame: the tree of the bone's vertices is built once
and only the slave points (transformed into the body frame) move.
"""

from __future__ import annotations

import itertools

import numpy as np
from scipy.spatial import cKDTree


def ball_candidates(tree: cKDTree, points: np.ndarray, radius: float,
                    ) -> tuple[np.ndarray, np.ndarray]:
    """CSR lists (ptr (n+1,), idx) of the tree's points within ``radius`` of each of ``points``."""
    lists = tree.query_ball_point(points, radius, return_sorted=False)
    lens = np.fromiter(map(len, lists), dtype=np.int64, count=len(lists))
    ptr = np.zeros(len(lists) + 1, dtype=np.int64)
    np.cumsum(lens, out=ptr[1:])
    idx = (np.fromiter(itertools.chain.from_iterable(lists), dtype=np.int64, count=int(ptr[-1]))
           if ptr[-1] else np.zeros(0, dtype=np.int64))
    return ptr, idx


def brute_force_candidates(n_points: int, n_facets: int) -> tuple[np.ndarray, np.ndarray]:
    """CSR lists with every facet for every point (the reference the search is tested against)."""
    ptr = np.arange(n_points + 1, dtype=np.int64) * n_facets
    idx = np.tile(np.arange(n_facets, dtype=np.int64), n_points)
    return ptr, idx


class RigidSearch:
    """Verlet lists of the vertices of a rigid triangulated surface for body-frame slave points.

    Parameters: vertices (V, 3) (body frame, m); reach (m): a vertex farther than this from a
    point has no influence on its gap (for the blended-plane gap, sqrt(h^2 + r^2)); margin (m) the
    travel allowed between rebuilds. The lists hold the vertices within reach + margin of the
    points at the last rebuild, hence every vertex within reach of the current points as long as
    no point has moved more than margin.

    With ``normals`` (V, 3) and ``tangential`` (m, the blend's h) the lists also leave out the
    vertices whose normal line is farther than tangential + margin from the point: the distance
    to a fixed line changes no faster than the point moves, so such a vertex stays outside its
    tangential support (weight 0) until the next rebuild. On the coarse rf_vi's VI-femur pair this
    keeps a third of the ball's vertices (56 k of 165 k at the reference state).
    """

    def __init__(self, vertices: np.ndarray, reach: float, margin: float,
                 normals: np.ndarray | None = None, tangential: float | None = None) -> None:
        self.tree = cKDTree(vertices)  # built once: the surface does not deform
        self.normals = normals
        self.tangential = tangential
        self.radius = float(reach + margin)
        self.margin = float(margin)
        self._ref: np.ndarray | None = None
        self.ptr = np.zeros(1, dtype=np.int64)
        self.idx = np.zeros(0, dtype=np.int64)
        self.n_rebuilds = 0

    def update(self, xb: np.ndarray) -> bool:
        """Refresh the lists for body-frame points xb (n, 3) if needed; True when rebuilt."""
        if self._ref is not None and self._ref.shape == xb.shape:
            moved = np.sqrt(np.max(np.sum((xb - self._ref) ** 2, axis=1)))
            if moved <= self.margin:
                return False
        ptr, idx = ball_candidates(self.tree, xb, self.radius)
        if self.normals is not None and self.tangential is not None and idx.size:
            row = np.repeat(np.arange(xb.shape[0]), np.diff(ptr))
            u = xb[row] - self.tree.data[idx]
            un = np.einsum("ij,ij->i", u, self.normals[idx])
            keep = np.einsum("ij,ij->i", u, u) - un * un < (self.tangential + self.margin) ** 2
            idx = idx[keep]
            ptr = np.zeros_like(ptr)
            np.cumsum(np.bincount(row[keep], minlength=xb.shape[0]), out=ptr[1:])
        self.ptr, self.idx = ptr, idx
        self._ref = xb.copy()
        self.n_rebuilds += 1
        return True


class _MovingLists:
    """Verlet lists (CSR ptr, idx per slave node) of a deforming master: the state and the
    rebuild test the two deformable searches share."""

    def __init__(self, slave: np.ndarray, margin: float) -> None:
        self.slave = slave
        self.margin = float(margin)
        self._xs: np.ndarray | None = None
        self._xm: np.ndarray | None = None
        self.ptr = np.zeros(1, dtype=np.int64)
        self.idx = np.zeros(0, dtype=np.int64)
        self.n_rebuilds = 0

    def _moved(self, xs: np.ndarray, xm: np.ndarray) -> bool:
        """True (and the positions recorded) when the slave points xs and master points xm have
        together moved more than ``margin`` since the last rebuild (or there was none)."""
        if self._xs is not None:
            ds = np.sqrt(np.max(np.sum((xs - self._xs) ** 2, axis=1)))
            dm = np.sqrt(np.max(np.sum((xm - self._xm) ** 2, axis=1)))
            if ds + dm <= self.margin:
                return False
        self._xs = xs.copy()
        self._xm = xm.copy()
        return True


class DeformableSearch(_MovingLists):
    """Verlet lists of master quad facets for slave nodes, both deforming.

    Parameters: faces (F, 4) master facets (global node ids), slave (n,) slave node ids,
    r_search (m), margin (m).
    """

    def __init__(self, faces: np.ndarray, slave: np.ndarray, r_search: float,
                 margin: float) -> None:
        super().__init__(slave, margin)
        self.faces = faces
        self.master_nodes = np.unique(faces)
        self.r_search = float(r_search)

    def update(self, x: np.ndarray) -> bool:
        """Refresh the lists for nodal positions x (N, 3) if needed; True when rebuilt."""
        if not self._moved(x[self.slave], x[self.master_nodes]):
            return False
        xf = x[self.faces]  # (F, 4, 3)
        cen = xf.mean(axis=1)
        rad = np.sqrt(np.max(np.sum((xf - cen[:, None, :]) ** 2, axis=2)))
        tree = cKDTree(cen)
        self.ptr, self.idx = ball_candidates(tree, x[self.slave], self.r_search + rad + self.margin)
        self.n_rebuilds += 1
        return True


class DeformableVertexSearch(_MovingLists):
    """Verlet lists of master surface vertices for slave nodes, both deforming (the candidates
    of the smoothed deformable master, see ``DeformableContact(smooth_master=True)``).

    Parameters: vertices (V,) global node ids of the master vertices, slave (n,) slave node ids,
    reach (m): a vertex farther than this from a slave node has no weight in its gap
    (sqrt(h^2 + r^2)), margin (m). The lists (rows of ``vertices``) hold the vertices within
    reach + margin at the last rebuild, so they are exact while the slave and master nodes
    together have moved less than ``margin``.
    """

    def __init__(self, vertices: np.ndarray, slave: np.ndarray, reach: float,
                 margin: float) -> None:
        super().__init__(slave, margin)
        self.vertices = vertices
        self.radius = float(reach + margin)

    def update(self, x: np.ndarray) -> bool:
        """Refresh the lists for nodal positions x (N, 3) if needed; True when rebuilt."""
        if not self._moved(x[self.slave], x[self.vertices]):
            return False
        self.ptr, self.idx = ball_candidates(cKDTree(x[self.vertices]), x[self.slave], self.radius)
        self.n_rebuilds += 1
        return True
