"""Triquadratic hex27 macro elements built from 2 x 2 x 2 hex8 cells of a hex8 mesh.

A Q2P1 element (``femuscle.fem.kernels_q2p1``) interpolates the displacement quadratically over
a *macro element* whose 27 nodes are the nodes of eight neighbouring hex8 cells (its
*sub-cells*). The hex8 mesh stays the model's mesh: its nodes are the unknowns, its cells carry
the materials, fibres and activation, its faces the contact surfaces and the VTK output. Only the
interpolation inside each macro element changes.

Natural coordinates xi in [-1, 1]^3; macro node m = ix + 3 iy + 9 iz (grid order, not VTK's
triquadratic order) sits at xi = (ix - 1, iy - 1, iz - 1). Sub-cell s = sx + 2 sy + 4 sz covers
xi_d in [sx_d - 1, sx_d] and is integrated with the hex8 Gauss rule mapped into it, so that
Gauss point (s, q) of a macro element is Gauss point q of hex8 cell ``sub[e, s]``.
"""

from __future__ import annotations

import numpy as np

from femuscle.errors import MeshQualityError
from femuscle.fem import hex8
from femuscle.mesh.hexmesh import HexMesh

#: (ix, iy, iz) of the 27 macro nodes, grid order.
NODE_GRID = np.array([[i, j, k] for k in range(3) for j in range(3) for i in range(3)], dtype=np.int64)
#: (sx, sy, sz) of the eight sub-cells.
SUB_OFFSET = np.array([[i, j, k] for k in range(2) for j in range(2) for i in range(2)], dtype=np.int64)
#: (ax, ay, az) in {0, 1} of the hex8 nodes in VTK order.
HEX8_OFFSET = ((hex8.NODE_XI + 1.0) / 2.0).astype(np.int64)


def _lagrange(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Quadratic Lagrange polynomials on the nodes -1, 0, 1 and their derivatives at x (n,):
    both (n, 3)."""
    x = np.asarray(x, dtype=np.float64)
    val = np.column_stack([0.5 * x * (x - 1.0), 1.0 - x * x, 0.5 * x * (x + 1.0)])
    der = np.column_stack([x - 0.5, -2.0 * x, x + 0.5])
    return val, der


def shape_functions_many(xi: np.ndarray) -> np.ndarray:
    """N_m at many points xi (n, 3): (n, 27)."""
    xi = np.atleast_2d(np.asarray(xi, dtype=np.float64))
    l = [_lagrange(xi[:, d])[0] for d in range(3)]
    return l[0][:, NODE_GRID[:, 0]] * l[1][:, NODE_GRID[:, 1]] * l[2][:, NODE_GRID[:, 2]]


def shape_derivatives_many(xi: np.ndarray) -> np.ndarray:
    """dN_m/dxi_j at many points xi (n, 3): (n, 27, 3)."""
    xi = np.atleast_2d(np.asarray(xi, dtype=np.float64))
    vd = [_lagrange(xi[:, d]) for d in range(3)]
    v = [vd[d][0][:, NODE_GRID[:, d]] for d in range(3)]
    g = [vd[d][1][:, NODE_GRID[:, d]] for d in range(3)]
    return np.stack([g[0] * v[1] * v[2], v[0] * g[1] * v[2], v[0] * v[1] * g[2]], axis=-1)


def gauss_points() -> tuple[np.ndarray, np.ndarray]:
    """The composite rule: the hex8 2x2x2 Gauss rule in each of the eight sub-cells.

    Returns points (64, 3) in macro natural coordinates, ordered (s, q) -> 8 s + q, and weights
    (64,) (summing to 8, the volume of [-1, 1]^3)."""
    pts, wts = hex8.gauss_points(2)
    out = np.empty((64, 3))
    for s in range(8):
        out[8 * s : 8 * s + 8] = (pts + (2.0 * SUB_OFFSET[s] - 1.0)) / 2.0
    return out, np.tile(wts / 8.0, 8)


def macro_cells(mesh: HexMesh, sub: np.ndarray) -> np.ndarray:
    """The 27 node numbers (E27, 27) of macro elements made of the hex8 cells ``sub`` (E27, 8).

    ``sub[e, s]`` is the hex8 cell in sub-cell position s (see the module docstring), all cells in
    the same orientation as the macro element. Raises MeshQualityError when the cells do not fit
    together as a 2 x 2 x 2 block (a shared node disagreeing)."""
    sub = np.asarray(sub, dtype=np.int64)
    if sub.ndim != 2 or sub.shape[1] != 8:
        raise MeshQualityError(f"macro elements need 8 hex8 cells each; got an array of shape {sub.shape}")
    if sub.min() < 0 or sub.max() >= mesh.n_elements:
        raise MeshQualityError("macro-element sub-cells refer to hex8 cells outside the mesh")
    grid_index = {tuple(g): m for m, g in enumerate(NODE_GRID)}
    out = np.full((sub.shape[0], 27), -1, dtype=np.int64)
    for s in range(8):
        for a in range(8):
            m = grid_index[tuple(SUB_OFFSET[s] + HEX8_OFFSET[a])]
            nodes = mesh.cells[sub[:, s], a]
            clash = (out[:, m] >= 0) & (out[:, m] != nodes)
            if clash.any():
                e = int(np.flatnonzero(clash)[0])
                raise MeshQualityError(
                    f"macro element {e}: its hex8 cells {sub[e].tolist()} do not form a 2x2x2 block "
                    f"(sub-cell {s}, node {a} is node {nodes[e]}, another sub-cell has {out[e, m]} there)"
                )
            out[:, m] = nodes
    return out


def box_groups(nx: int, ny: int, nz: int) -> np.ndarray:
    """Sub-cells (E27, 8) of the macro elements of ``box_mesh(nx, ny, nz)`` (all counts even)."""
    if nx % 2 or ny % 2 or nz % 2:
        raise MeshQualityError(f"a box of {nx} x {ny} x {nz} hex8 cells cannot be split into 2x2x2 macro elements")
    mi, mj, mk = np.meshgrid(np.arange(nx // 2), np.arange(ny // 2), np.arange(nz // 2), indexing="ij")
    mi, mj, mk = mi.ravel(order="F"), mj.ravel(order="F"), mk.ravel(order="F")
    cols = []
    for sx, sy, sz in SUB_OFFSET:
        i, j, k = 2 * mi + sx, 2 * mj + sy, 2 * mk + sz
        cols.append(i + nx * (j + ny * k))  # box_mesh's cell numbering
    return np.column_stack(cols).astype(np.int64)


def reference_data(nodes: np.ndarray, cells27: np.ndarray):
    """Reference shape gradients and weights at the 64 composite Gauss points.

    Returns (dN, detJ, wdet, phi, minv): dN (E, 64, 27, 3) = dN_m/dX (1/m); detJ (E, 64) of
    dX/dxi; wdet (E, 64) = weight * detJ (m^3); phi (E, 64, 4) the pressure basis
    [1, (X - Xc)/h, (Y - Yc)/h, (Z - Zc)/h] (Xc the element centroid, h = V^(1/3), so the basis is
    dimensionless and well conditioned); minv (E, 4, 4) the inverse of M = int phi phi^T dV (1/m^3).
    The basis is linear in the reference coordinates (the "unmapped" P1 of Q2P1)."""
    pts, wts = gauss_points()
    nval = shape_functions_many(pts)  # (64, 27)
    dxi = shape_derivatives_many(pts)  # (64, 27, 3)
    xe = nodes[cells27]  # (E, 27, 3)
    jac = np.einsum("gaj,eai->egij", dxi, xe)
    det = np.linalg.det(jac)
    inv = np.linalg.inv(jac)
    dn = np.einsum("gaj,egji->egai", dxi, inv)
    wdet = det * wts[None, :]
    xg = np.einsum("ga,eai->egi", nval, xe)  # reference Gauss-point positions
    vol = wdet.sum(axis=1)
    xc = np.einsum("eg,egi->ei", wdet, xg) / vol[:, None]
    h = np.cbrt(np.abs(vol))
    phi = np.empty(xg.shape[:2] + (4,))
    phi[..., 0] = 1.0
    phi[..., 1:] = (xg - xc[:, None, :]) / h[:, None, None]
    m = np.einsum("eg,ega,egb->eab", wdet, phi, phi)
    return dn, det, wdet, np.ascontiguousarray(phi), np.linalg.inv(m)
