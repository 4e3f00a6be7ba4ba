"""The seed-parameter robustness problem (issue 2): a block of Blemker muscle (G1 = G2 = 500 Pa,
fibres at 20 degrees to the long axis) between two tendon end slabs, one end fixed, activation
ramped to 0.2 as its own step (load 0 -> 1), then the other end pulled 10 % (load 1 -> 2)."""

from __future__ import annotations

import math

import numpy as np

from femuscle.fem import hex27
from femuscle.materials import BlemkerMuscle, BlemkerTendon
from femuscle.mesh.box import box_mesh
from femuscle.model import Model
from femuscle.solve.problem import Dirichlet, Problem, Step

W, H, LZ = 0.01, 0.01, 0.04  # m


def robustness_problem(n: int, formulation: str = "q1p0", angle_deg: float = 20.0, beta: float = 0.0,
                       total_fibre_stretch: float = 0.0, matrix_shear: float = 500.0) -> Problem:
    """The block with ``n`` x ``n`` x ``4n`` cells; ``beta`` the pointwise volumetric weight (Q1P0 only);
    ``total_fibre_stretch = 1`` evaluates both laws' fibre term at |F a0| (not the seed's law);
    ``matrix_shear`` the muscle's G1 = G2 (Pa; the seed's 500 Pa by default)."""
    mesh = box_mesh(n, n, 4 * n, (W, H, LZ))
    zc = mesh.nodes[mesh.cells].mean(axis=1)[:, 2]
    mesh.element_sets["tendon"] = np.flatnonzero((zc < 0.125 * LZ) | (zc > 0.875 * LZ))
    ang = math.radians(angle_deg)
    fib = np.tile([math.sin(ang), 0.0, math.cos(ang)], (mesh.n_elements, 1))
    fib[mesh.element_sets["tendon"]] = [0.0, 0.0, 1.0]
    # q2p1: macro elements of 2 x 2 x 2 cells (n even)
    macro = hex27.box_groups(n, n, 4 * n) if formulation == "q2p1" else None
    model = Model(mesh, {"muscle": BlemkerMuscle(G1=matrix_shear, G2=matrix_shear, total_fibre_stretch=total_fibre_stretch),
                   "tendon": BlemkerTendon(total_fibre_stretch=total_fibre_stretch)},
                  {"tendon": "tendon"}, fibres=fib, formulation=formulation,
                  volumetric_stabilisation=beta, macro_elements=macro)
    return Problem(
        model,
        dirichlet=[Dirichlet("zmin", "xyz", 0.0),
                   Dirichlet("zmax", "xyz", lambda t: (0.0, 0.0, 0.1 * LZ * max(t - 1.0, 0.0)))],
        activation=lambda t: 0.2 * min(t, 1.0),
    )


STEPS = [Step(1.0, dt=0.25), Step(2.0, dt=0.05)]
