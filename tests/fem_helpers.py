"""Small builders shared by the FE tests."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from femuscle.mesh.box import box_mesh
from femuscle.mesh.hexmesh import HexMesh


def distorted_box(n: int, lengths=(1.0, 1.0, 1.0), amplitude: float = 0.2, seed: int = 0) -> HexMesh:
    """A box mesh whose interior nodes are moved randomly by up to ``amplitude`` of the element size."""
    mesh = box_mesh(n, n, n, lengths)
    rng = np.random.default_rng(seed)
    h = np.asarray(lengths) / n
    boundary = np.zeros(mesh.n_nodes, dtype=bool)
    for s in mesh.node_sets.values():
        boundary[s] = True
    interior = ~boundary
    mesh.nodes[interior] += (rng.uniform(-1, 1, (interior.sum(), 3)) * amplitude * h)
    mesh.node_sets["boundary"] = np.flatnonzero(boundary)
    mesh.node_sets["interior"] = np.flatnonzero(interior)
    return mesh


def cook_membrane(n: int, thickness: float = 1e-3) -> HexMesh:
    """Cook's membrane (corners (0,0), (48,44), (48,60), (0,44) mm) as an n x n x 1 hex mesh in m.

    Node sets: ``clamped`` (x = 0), ``loaded`` (x = 48 mm), ``zfaces`` (both z faces) and
    ``tip`` (the corner (48, 60) mm on the +z face)."""
    base = box_mesh(n, n, 1, (1.0, 1.0, 1.0))
    xi, eta, zeta = base.template_uvw.T
    x = 48.0 * xi
    y = (1 - eta) * 44.0 * xi + eta * (44.0 + 16.0 * xi)
    z = (zeta - 0.5) * thickness * 1e3
    nodes = np.column_stack([x, y, z]) * 1e-3
    tol = 1e-9
    sets = {
        "clamped": np.flatnonzero(xi < tol),
        "loaded": np.flatnonzero(xi > 1 - tol),
        "zfaces": np.flatnonzero((zeta < tol) | (zeta > 1 - tol)),
        "tip": np.flatnonzero((xi > 1 - tol) & (eta > 1 - tol) & (zeta > 1 - tol)),
    }
    return HexMesh(nodes=nodes, cells=base.cells, template_uvw=base.template_uvw, node_sets=sets)


def cook_load(mesh: HexMesh, total: float = 1.0) -> np.ndarray:
    """Consistent nodal forces (n_loaded, 3) of a uniform +y traction of resultant ``total`` (N)
    on the x = 48 mm face (a plane of equal rectangles, so corner shares are exact)."""
    loaded = mesh.node_sets["loaded"]
    uvw = mesh.template_uvw[loaded]
    # tributary weight: half at the ends of each template direction
    w = np.where((uvw[:, 1] < 1e-9) | (uvw[:, 1] > 1 - 1e-9), 0.5, 1.0)
    w = w * np.where((uvw[:, 2] < 1e-9) | (uvw[:, 2] > 1 - 1e-9), 0.5, 1.0)
    f = np.zeros((loaded.size, 3))
    f[:, 1] = total * w / w.sum()
    return f


class StatelessTerm:
    """Base of the test solver terms: the ForceTerm hooks of a term without state (no search, no
    multipliers, no output); subclasses supply ``evaluate``."""

    def begin_step(self, x, time):
        pass

    def augment(self, x, time):
        return False

    def commit(self, x, time):
        pass

    def point_data(self, x):
        return {}

    def step_summary(self):
        return {}


class WellTerm(StatelessTerm):
    """A solver term (the contact terms' interface): a double-well potential on the x motion of
    ``nodes``, e = A (q^4/4 - q^2/2) - load(t) B q per node with q = (x - X)/S + q0; wells at
    q = +-1, hilltop at q = 0. A, B in J, S in m."""

    def __init__(self, mesh, nodes, q0: float, A: float = 5e-5, B: float = 0.0, S: float = 1e-3,
                 load=lambda t: min(t, 1.0)):
        self.X = mesh.nodes[nodes, 0].copy()
        self.nodes = nodes
        self.n = mesh.n_nodes
        self.q0, self.A, self.B, self.S, self.load = q0, A, B, S, load

    def q(self, x):
        return (x[self.nodes, 0] - self.X) / self.S + self.q0

    def evaluate(self, x, time):
        q = self.q(x)
        lt = self.load(time)
        e = float(np.sum(self.A * (q**4 / 4 - q**2 / 2) - lt * self.B * q))
        r = np.zeros(3 * self.n)
        r[3 * self.nodes] = (self.A * (q**3 - q) - lt * self.B) / self.S
        kd = np.zeros(3 * self.n)
        kd[3 * self.nodes] = self.A * (3 * q**2 - 1) / self.S**2
        return e, r, sp.diags(kd)
