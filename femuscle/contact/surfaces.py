"""Contact surfaces: boundary quads of a hex mesh and rigid (bone) surfaces with prescribed motion.

Deformable surfaces are :class:`QuadSurface` objects: bilinear quad facets (global node ids, ordered
so that ``x_,1 x x_,2`` points out of the body, the order of ``femuscle.fem.hex8.FACES``) plus the
element under each facet (used by the default penalty rule).

Rigid surfaces live in their own *body frame* and move with a prescribed rigid motion
``motion(time) -> (R (3, 3), t (3,))``: a body point X is at ``x = R X + t`` (m). Three kinds:
:class:`RigidPlane`, :class:`RigidCylinder` (analytic) and :class:`RigidTriSurface` (triangulated,
with smoothed vertex normals whose tangent planes are blended into a smooth surface, so the
contact normal is continuous across edges).
"""

from __future__ import annotations

from functools import cached_property

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from scipy.spatial import cKDTree

from femuscle.errors import ContactError, GeometryError
from femuscle.fem.hex8 import FACES, reference_gradients
from femuscle.mesh.hexmesh import HexMesh

Motion = Callable[[float], tuple[np.ndarray, np.ndarray]]

# 2x2 Gauss rule on [-1, 1]^2 for facet areas and tributary areas.
_G = 1.0 / np.sqrt(3.0)
_QUAD_GP = np.array([[-_G, -_G], [_G, -_G], [_G, _G], [-_G, _G]])
_QUAD_XI = np.array([-1.0, 1.0, 1.0, -1.0])
_QUAD_ETA = np.array([-1.0, -1.0, 1.0, 1.0])


def static_motion(time: float) -> tuple[np.ndarray, np.ndarray]:
    """The identity motion (a fixed rigid surface)."""
    return np.eye(3), np.zeros(3)


def boundary_faces(mesh: HexMesh, elements: np.ndarray | None = None) -> np.ndarray:
    """Boundary faces of a hex mesh (or of the sub-mesh of ``elements``) as (F, 2) rows of
    (element, local face index into ``FACES``). A face is on the boundary when no other element of
    the (sub-)mesh shares its four nodes."""
    cells = mesh.cells
    elems = np.arange(cells.shape[0]) if elements is None else np.asarray(elements, dtype=np.int64)
    if elems.size == 0:
        raise ContactError("boundary_faces: empty element selection")
    fn = cells[elems][:, FACES]  # (E, 6, 4)
    key = np.sort(fn.reshape(-1, 4), axis=1)
    _, inv, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    once = counts[inv.ravel()] == 1
    idx = np.flatnonzero(once)
    return np.column_stack([elems[idx // 6], idx % 6]).astype(np.int64)


@dataclass
class QuadSurface:
    """Bilinear quad facets of a hex mesh, outward-oriented.

    Attributes
    ----------
    faces: (F, 4) global node ids; local order (-1,-1), (1,-1), (1,1), (-1,1) in (xi, eta), so that
        the normal x_,xi x x_,eta points outward.
    elements: (F,) element under each facet.
    ref_nodes: (N, 3) reference coordinates of the whole mesh (m).
    cells: (E, 8) the mesh's cells (for element volumes).
    name: label used in messages.
    """

    faces: np.ndarray
    elements: np.ndarray
    ref_nodes: np.ndarray
    cells: np.ndarray
    name: str = "surface"
    nodes: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.faces = np.ascontiguousarray(self.faces, dtype=np.int64)
        self.elements = np.ascontiguousarray(self.elements, dtype=np.int64)
        if self.faces.ndim != 2 or self.faces.shape[1] != 4 or self.faces.shape[0] == 0:
            raise ContactError(f"surface {self.name!r}: faces must be a non-empty (F, 4) array")
        if self.elements.shape != (self.faces.shape[0],):
            raise ContactError(f"surface {self.name!r}: need one element per facet")
        self.nodes = np.unique(self.faces)

    @property
    def n_nodes(self) -> int:
        """Number of nodes of the whole mesh (the dof space is 3 * n_nodes)."""
        return int(self.ref_nodes.shape[0])

    def subset(self, keep: np.ndarray) -> "QuadSurface":
        """The surface of the facets where the boolean mask ``keep`` (F,) is true (itself when
        it is true everywhere)."""
        keep = np.asarray(keep, dtype=bool)
        if keep.all():
            return self
        return QuadSurface(faces=self.faces[keep], elements=self.elements[keep], ref_nodes=self.ref_nodes,
                           cells=self.cells, name=self.name)

    @classmethod
    def from_mesh(
        cls, mesh: HexMesh, face_set: str | np.ndarray | None = None,
        elements: np.ndarray | None = None, name: str | None = None,
    ) -> "QuadSurface":
        """The surface of a named face set (or an explicit (F, 2) array of (element, local face)),
        or, when ``face_set`` is None, all boundary faces of the mesh or of ``elements``."""
        if face_set is None:
            ef = boundary_faces(mesh, elements)
            label = name or ("boundary" if elements is None else "boundary(elements)")
        elif isinstance(face_set, str):
            if face_set not in mesh.face_sets:
                raise ContactError(
                    f"face set {face_set!r} not in the mesh (has: {sorted(mesh.face_sets)})"
                )
            ef = np.asarray(mesh.face_sets[face_set], dtype=np.int64)
            label = name or face_set
        else:
            ef = np.asarray(face_set, dtype=np.int64)
            label = name or "faces"
        if ef.ndim != 2 or ef.shape[1] != 2 or ef.shape[0] == 0:
            raise ContactError(f"surface {label!r}: need a non-empty (F, 2) (element, face) array")
        if ef[:, 0].min() < 0 or ef[:, 0].max() >= mesh.n_elements or ef[:, 1].min() < 0 or (
            ef[:, 1].max() > 5
        ):
            raise ContactError(f"surface {label!r}: element or local face index out of range")
        faces = mesh.cells[ef[:, 0][:, None], FACES[ef[:, 1]]]
        return cls(faces=faces, elements=ef[:, 0], ref_nodes=mesh.nodes, cells=mesh.cells,
                   name=label)

    def facet_node_areas(self, x: np.ndarray | None = None) -> np.ndarray:
        """(F, 4) integrals of the facet shape functions over each facet, ∫ N_a dA (m^2), in the
        configuration ``x`` (reference when None); their row sums are the facet areas."""
        xs = (self.ref_nodes if x is None else x)[self.faces]  # (F, 4, 3)
        out = np.zeros((self.faces.shape[0], 4))
        for xi, eta in _QUAD_GP:
            n = 0.25 * (1 + _QUAD_XI * xi) * (1 + _QUAD_ETA * eta)
            dxi = 0.25 * _QUAD_XI * (1 + _QUAD_ETA * eta)
            deta = 0.25 * _QUAD_ETA * (1 + _QUAD_XI * xi)
            t1 = np.einsum("a,fai->fi", dxi, xs)
            t2 = np.einsum("a,fai->fi", deta, xs)
            da = np.linalg.norm(np.cross(t1, t2), axis=1)  # Gauss weight 1
            out += da[:, None] * n[None, :]
        return out

    def facet_areas(self, x: np.ndarray | None = None) -> np.ndarray:
        """(F,) facet areas (m^2)."""
        return self.facet_node_areas(x).sum(axis=1)

    def element_volumes(self) -> np.ndarray:
        """(F,) reference volume of the element under each facet (m^3)."""
        ue, inv = np.unique(self.elements, return_inverse=True)
        _, det, wdet = reference_gradients(self.ref_nodes, self.cells[ue])
        vol = wdet.sum(axis=1)
        if np.any(det <= 0):
            bad = ue[np.flatnonzero((det <= 0).any(axis=1))[0]]
            raise GeometryError(f"surface {self.name!r}: element {bad} under a facet is inverted")
        return vol[inv.ravel()]

    def node_areas(self) -> np.ndarray:
        """(n_surface_nodes,) tributary reference area of every surface node (m^2), in the order of
        ``self.nodes``."""
        na = self.facet_node_areas()
        pos = np.searchsorted(self.nodes, self.faces)
        out = np.zeros(self.nodes.size)
        np.add.at(out, pos.ravel(), na.ravel())
        return out

    def mean_edge_length(self) -> float:
        """Mean facet edge length in the reference configuration (m)."""
        xs = self.ref_nodes[self.faces]
        e = np.linalg.norm(np.roll(xs, -1, axis=1) - xs, axis=2)
        return float(e.mean())

    def vertex_frames(self, x: np.ndarray, curvature: bool = True,
                      ) -> tuple[np.ndarray, np.ndarray]:
        """Smoothed vertex normals (n_surface_nodes, 3) and curvature tensors (.., 3, 3) (1/m) of
        the surface in configuration ``x`` (N, 3), in the order of ``self.nodes``.

        Normals: normalised sums of the adjacent facets' area vectors (1/2 of the cross product
        of the diagonals); curvatures: :func:`vertex_curvatures` over the facet edges and both
        diagonals, clamped to 0.5 / (mean edge) as for rigid surfaces (zero when
        ``curvature`` is False)."""
        loc = np.searchsorted(self.nodes, self.faces)  # (F, 4) local vertex ids
        v = np.ascontiguousarray(x[self.nodes], dtype=np.float64)
        xf = v[loc]
        av = 0.5 * np.cross(xf[:, 2] - xf[:, 0], xf[:, 3] - xf[:, 1])
        vn = np.zeros_like(v)
        for k in range(4):
            np.add.at(vn, loc[:, k], av)
        nrm = np.linalg.norm(vn, axis=1)
        if np.any(nrm <= 1e-12 * max(float(nrm.max()), 1e-300)):
            bad = int(self.nodes[np.argmin(nrm)])
            raise GeometryError(f"surface {self.name!r}: node {bad} has no defined normal "
                                "(its facets cancel out: a fold or an inverted facet)")
        vn /= nrm[:, None]
        if not curvature:
            return vn, np.zeros((v.shape[0], 3, 3))
        # both diagonal splits: the edge set (quad edges + both diagonals) does not depend on
        # which corner a facet's numbering starts at
        tris = np.vstack([loc[:, [0, 1, 2]], loc[:, [0, 2, 3]], loc[:, [1, 2, 3]], loc[:, [1, 3, 0]]])
        edge = float(np.linalg.norm(np.roll(xf, -1, axis=1) - xf, axis=2).mean())
        return vn, vertex_curvatures(v, tris, vn, 0.5 / edge)

    def vertex_diagonals(self, x: np.ndarray) -> np.ndarray:
        """(n_surface_nodes,) the longest facet diagonal (m) among each vertex's adjacent facets
        in configuration ``x`` (N, 3), in the order of ``self.nodes``: what a vertex blend's
        smoothing radius must cover so that no facet centre falls out of its corners' support
        (``DeformableContact(smoothing_radius_max=...)``)."""
        loc = np.searchsorted(self.nodes, self.faces)
        xf = np.asarray(x, dtype=np.float64)[self.faces]
        d = np.maximum(np.linalg.norm(xf[:, 2] - xf[:, 0], axis=1), np.linalg.norm(xf[:, 3] - xf[:, 1], axis=1))
        out = np.zeros(self.nodes.size)
        for k in range(4):
            np.maximum.at(out, loc[:, k], d)
        return out

    def boundary_frames(self, x: np.ndarray, vnormals: np.ndarray, reach: float,
                        ) -> tuple[np.ndarray, np.ndarray]:
        """Where the surface has an open boundary: for every vertex within ``reach`` (m) of a
        boundary vertex, the outward in-plane unit normal m of the boundary at the nearest
        boundary vertex (n_surface_nodes, 3) and the vertex's distance to the boundary along it,
        (v_b - v) . m (m) (n_surface_nodes,); zero rows and offsets elsewhere (a closed surface:
        everywhere). Configuration ``x`` (N, 3), order of ``self.nodes``; ``vnormals`` from
        :meth:`vertex_frames`. The offsets of interior vertices are clipped at 0."""
        m = self.boundary_normals(x, vnormals)
        off = np.zeros(m.shape[0])
        bnd = np.flatnonzero(np.abs(m).sum(axis=1) > 0.0)
        if bnd.size == 0:
            return m, off
        v = np.asarray(x[self.nodes], dtype=np.float64)
        inner = np.setdiff1d(np.arange(v.shape[0]), bnd)
        if inner.size:
            # nearest boundary vertex by a k-d tree (a dense inner x boundary distance matrix
            # grows with the square of the surface size)
            dist, near = cKDTree(v[bnd]).query(v[inner])
            ok = dist < reach
            vi, vb = inner[ok], bnd[near[ok]]
            m[vi] = m[vb]
            off[vi] = np.maximum(np.einsum("vi,vi->v", v[vb] - v[vi], m[vb]), 0.0)
        return m, off

    @cached_property
    def boundary_edges(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The open boundary's edges (those of one facet only): their two end vertices (local
        ids, order of ``self.nodes``) and their facet, each (n_edges,); empty for a closed
        surface. Topology only, computed once."""
        loc = np.searchsorted(self.nodes, self.faces)  # (F, 4) local vertex ids
        a = loc.ravel()
        b = np.roll(loc, -1, axis=1).ravel()
        key = np.minimum(a, b) * self.nodes.size + np.maximum(a, b)
        _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
        once = cnt[inv] == 1
        return a[once], b[once], np.repeat(np.arange(loc.shape[0]), 4)[once]

    def boundary_normals(self, x: np.ndarray, vnormals: np.ndarray) -> np.ndarray:
        """(n_surface_nodes, 3) outward in-plane unit normals of the surface's open boundary at
        its boundary vertices, in configuration ``x`` (N, 3); zero rows for interior vertices
        (a closed surface has none). A boundary edge belongs to one facet only; its outward
        direction is from the facet's centroid to the edge's midpoint, summed over a vertex's
        boundary edges and projected onto the plane of its normal ``vnormals`` (from
        :meth:`vertex_frames`)."""
        v = np.asarray(x[self.nodes], dtype=np.float64)
        out = np.zeros_like(v)
        ea, eb, facet = self.boundary_edges
        if ea.size == 0:
            return out
        centroid = v[np.searchsorted(self.nodes, self.faces)].mean(axis=1)
        d = 0.5 * (v[ea] + v[eb]) - centroid[facet]
        np.add.at(out, ea, d)
        np.add.at(out, eb, d)
        out -= np.einsum("vi,vi->v", out, vnormals)[:, None] * vnormals
        nrm = np.linalg.norm(out, axis=1)
        ok = nrm > 1e-12 * max(float(nrm.max()), 1e-300)
        out[ok] /= nrm[ok, None]
        out[~ok] = 0.0
        return out


def _check_motion(motion: Motion | None, label: str) -> Motion:
    if motion is None:
        return static_motion
    if not callable(motion):
        raise ContactError(f"{label}: motion must be a callable time -> (R, t)")
    return motion


def _pose(motion: Motion, time: float, label: str) -> tuple[np.ndarray, np.ndarray]:
    r, t = motion(time)
    r = np.asarray(r, dtype=np.float64).reshape(3, 3)
    t = np.asarray(t, dtype=np.float64).reshape(3)
    if not np.allclose(r.T @ r, np.eye(3), atol=1e-9) or np.linalg.det(r) <= 0:
        raise ContactError(f"{label}: motion({time}) did not return a proper rotation matrix")
    return r, t


class RigidSurface:
    """Base of rigid surfaces: a body-frame geometry moved by ``motion(time) -> (R, t)``."""

    kind = "rigid"

    def __init__(self, motion: Motion | None, name: str) -> None:
        self.name = name
        self.motion = _check_motion(motion, name)
        self._pose_cache: tuple | None = None  # (motion, time, (R, t)) of the last pose

    def pose(self, time: float) -> tuple[np.ndarray, np.ndarray]:
        """Rotation R (3, 3) and translation t (3,) (m) at ``time``: x = R X + t (read-only
        arrays)."""
        # a Newton solve evaluates every term at one time many times: the last pose is kept
        # (motions are functions of time; the knee's interpolates its tables per call)
        cached = self._pose_cache
        if cached is not None and cached[0] is self.motion and cached[1] == float(time):
            return cached[2]
        r, t = (a.copy() for a in _pose(self.motion, time, self.name))
        r.setflags(write=False)
        t.setflags(write=False)
        self._pose_cache = (self.motion, float(time), (r, t))
        return r, t

    def to_body(self, x: np.ndarray, time: float) -> np.ndarray:
        """World points (n, 3) -> body-frame points (n, 3) (m)."""
        r, t = self.pose(time)
        return (np.asarray(x) - t) @ r


class RigidPlane(RigidSurface):
    """The half-space boundary {X : (X - point)·normal = 0} in the body frame; the slave side is
    the side ``normal`` points to (gap g = (X - point)·normal, m)."""

    kind = "plane"

    def __init__(self, point, normal, motion: Motion | None = None, name: str = "plane") -> None:
        super().__init__(motion, name)
        self.point = np.asarray(point, dtype=np.float64).reshape(3)
        n = np.asarray(normal, dtype=np.float64).reshape(3)
        nn = np.linalg.norm(n)
        if not np.isfinite(nn) or nn == 0.0:
            raise GeometryError(f"{name}: plane normal must be a non-zero vector")
        self.normal = n / nn


class RigidCylinder(RigidSurface):
    """An infinite circular cylinder (axis through ``point`` along ``axis``, ``radius`` m) in the
    body frame. ``side="outside"``: slave nodes stay outside (a bone), g = rho - radius;
    ``side="inside"``: slave nodes stay inside (a tube), g = radius - rho; rho = distance from the
    axis."""

    kind = "cylinder"

    def __init__(self, point, axis, radius: float, motion: Motion | None = None,
                 side: str = "outside", name: str = "cylinder") -> None:
        super().__init__(motion, name)
        self.point = np.asarray(point, dtype=np.float64).reshape(3)
        a = np.asarray(axis, dtype=np.float64).reshape(3)
        na = np.linalg.norm(a)
        if not np.isfinite(na) or na == 0.0:
            raise GeometryError(f"{name}: cylinder axis must be a non-zero vector")
        self.axis = a / na
        if not (np.isfinite(radius) and radius > 0):
            raise GeometryError(f"{name}: cylinder radius must be > 0 m, got {radius}")
        self.radius = float(radius)
        if side not in ("outside", "inside"):
            raise ContactError(f"{name}: side must be 'outside' or 'inside', got {side!r}")
        self.side = side
        self.sign = 1.0 if side == "outside" else -1.0


class RigidTriSurface(RigidSurface):
    """A triangulated rigid surface in its body frame, outward = right-hand rule of each
    triangle's vertex order. Vertex normals are the normalised area-weighted sums of the adjacent
    facet normals; contact sees a smooth (C2) blend of local surfaces at the vertices (see
    :func:`femuscle.contact.penalty.blend_gap`), so nodes sliding over edges do not chatter.
    ``curvature=True`` (default) makes those local surfaces the vertices' osculating quadrics,
    with curvature tensors from :func:`vertex_curvatures` (clamped to 0.5 / mean edge length);
    False uses the tangent planes (which cut a convex surface's gap by ~ h^2 / (2R))."""

    kind = "trisurface"

    def __init__(self, vertices, triangles, motion: Motion | None = None,
                 name: str = "trisurface", curvature: bool = True) -> None:
        super().__init__(motion, name)
        v = np.ascontiguousarray(vertices, dtype=np.float64)
        f = np.ascontiguousarray(triangles, dtype=np.int64)
        if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or f.shape[0] == 0:
            raise GeometryError(f"{name}: need vertices (V, 3) and triangles (T, 3)")
        if f.min() < 0 or f.max() >= v.shape[0]:
            raise GeometryError(f"{name}: triangle vertex index out of range")
        if not np.all(np.isfinite(v)):
            raise GeometryError(f"{name}: non-finite vertex coordinates")
        cr = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        a2 = np.linalg.norm(cr, axis=1)
        scale = np.ptp(v, axis=0).max()
        if np.any(a2 <= 1e-14 * scale * scale):
            bad = int(np.flatnonzero(a2 <= 1e-14 * scale * scale)[0])
            raise GeometryError(f"{name}: triangle {bad} is degenerate (zero area)")
        vn = np.zeros_like(v)
        for k in range(3):
            np.add.at(vn, f[:, k], cr)  # area weighting: |cr| = 2 * area
        nrm = np.linalg.norm(vn, axis=1)
        used = np.zeros(v.shape[0], dtype=bool)
        used[f.ravel()] = True
        if np.any(nrm[used] <= 1e-12 * np.max(nrm)):
            bad = int(np.flatnonzero(used & (nrm <= 1e-12 * np.max(nrm)))[0])
            raise GeometryError(
                f"{name}: vertex {bad} has no defined normal (adjacent triangles cancel out: "
                "inconsistent winding?)"
            )
        nrm[~used] = 1.0
        self.vertices = v
        self.triangles = f
        self.vertex_normals = vn / nrm[:, None]
        self.face_normals = cr / a2[:, None]
        self.centroids = v[f].mean(axis=1)
        self.tri_radius = np.linalg.norm(v[f] - self.centroids[:, None, :], axis=2).max(axis=1)
        self.mean_edge = float(
            np.linalg.norm(v[f] - v[np.roll(f, -1, axis=1)], axis=2).mean()
        )
        self.vertex_curvature = (vertex_curvatures(v, f, self.vertex_normals, 0.5 / self.mean_edge)
                                 if curvature else np.zeros((v.shape[0], 3, 3)))

    @classmethod
    def from_trimesh(cls, tm, motion: Motion | None = None, name: str = "trisurface",
                     curvature: bool = True) -> "RigidTriSurface":
        """From a ``trimesh.Trimesh`` (vertices in m). A closed mesh with inward winding is
        flipped; an inconsistently wound mesh raises GeometryError."""
        if not tm.is_winding_consistent:
            raise GeometryError(f"{name}: triangle winding is inconsistent")
        faces = np.asarray(tm.faces, dtype=np.int64)
        if tm.is_watertight and tm.volume < 0:
            faces = faces[:, ::-1]
        return cls(np.asarray(tm.vertices), faces, motion=motion, name=name, curvature=curvature)


def vertex_curvatures(vertices: np.ndarray, triangles: np.ndarray, normals: np.ndarray,
                      kappa_max: float) -> np.ndarray:
    """Curvature tensors (V, 3, 3) (1/m) at the vertices of a triangulation: the symmetric
    tangential tensor C with n_j - n_i ~= C (v_j - v_i) over the edges at vertex i (Weingarten
    relation, least squares in the vertex's tangent plane); eigenvalues clamped to
    [-kappa_max, kappa_max]; zero where the neighbours do not determine it. Convex (outward
    normals) gives positive curvature: a sphere of radius R has C = (I - n n) / R."""
    nv = vertices.shape[0]
    e = np.vstack([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    e = np.unique(np.sort(e, axis=1), axis=0)
    e = np.vstack([e, e[:, ::-1]])  # both directions
    # tangent basis per vertex
    ref = np.where(np.abs(normals[:, [0]]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    t1 = np.cross(normals, ref)
    t1 /= np.linalg.norm(t1, axis=1)[:, None]
    t2 = np.cross(normals, t1)
    i, j = e[:, 0], e[:, 1]
    d = vertices[j] - vertices[i]
    dn = normals[j] - normals[i]
    d1 = np.einsum("ij,ij->i", d, t1[i])
    d2 = np.einsum("ij,ij->i", d, t2[i])
    b1 = np.einsum("ij,ij->i", dn, t1[i])
    b2 = np.einsum("ij,ij->i", dn, t2[i])
    # unknowns (c11, c12, c22): b1 = c11 d1 + c12 d2, b2 = c12 d1 + c22 d2
    rows = np.zeros((e.shape[0], 2, 3))
    rows[:, 0, 0], rows[:, 0, 1] = d1, d2
    rows[:, 1, 1], rows[:, 1, 2] = d1, d2
    rhs = np.stack([b1, b2], axis=1)
    m = np.zeros((nv, 3, 3))
    q = np.zeros((nv, 3))
    np.add.at(m, i, np.einsum("eki,ekj->eij", rows, rows))
    np.add.at(q, i, np.einsum("eki,ek->ei", rows, rhs))
    scale = np.einsum("vii->v", m)
    ok = np.abs(np.linalg.det(m)) > 1e-10 * np.maximum(scale, 1e-300) ** 3
    c = np.zeros((nv, 3))
    c[ok] = np.linalg.solve(m[ok], q[ok][:, :, None])[:, :, 0]
    s2 = np.zeros((nv, 2, 2))
    s2[:, 0, 0], s2[:, 0, 1], s2[:, 1, 0], s2[:, 1, 1] = c[:, 0], c[:, 1], c[:, 1], c[:, 2]
    w, vec = np.linalg.eigh(s2)
    w = np.clip(w, -kappa_max, kappa_max)
    s2 = np.einsum("vik,vk,vjk->vij", vec, w, vec)
    tb = np.stack([t1, t2], axis=2)  # (V, 3, 2)
    return np.einsum("vai,vij,vbj->vab", tb, s2, tb)
