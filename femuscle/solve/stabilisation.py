"""Viscous (pseudo-dynamic) stabilisation of a quasi-static solve.

A quasi-static path can reach a limit point where the equilibrium the solver follows ceases to
exist (a snap-through, a buckling mode, a band slipping off a convex support). Past it the static problem has no nearby solution and every increment fails, however
small. The standard remedy in implicit codes (Abaqus' ``*STATIC, STABILIZE``: volume-proportional
damping with a dissipated-energy check) adds a viscous force against the motion within an
increment,

    f_i = c_i (x_i - x_i^ref) / dt,        c_i = zeta * dt_ref * sum_{e ∋ i} mu_e h_e / 8,

dt the increment and dt_ref the step's nominal increment (both in load units), mu_e the
element's shear modulus (Pa; the first material parameter: G1 or mu), h_e = V_e^(1/3) (m).
``zeta`` is dimensionless: at the nominal increment a node's damping stiffness c_i/dt_ref is zeta
times the shear stiffness mu h of the elements around it. Each increment then minimises
E(x) + sum_i c_i |x_i - x_i^ref|^2 / (2 dt), a proximal-point step that stays well posed past a
limit point (the motion proceeds at a rate set by c); cut-backs make the damping stronger exactly
where the path is difficult. x^ref is the last converged state (``stabilise_about = "last"``,
the default, as Abaqus) or the increment's predicted state (``"predictor"``, the solver's tangent
predictor): on a smooth path the converged state differs from the prediction only at second
order in dt, so that damping does not drag on the motion the boundary drives (the test suite
measures the lag: ~14x smaller than about the last state), but it also holds a poor prediction
of a large increment (the coarse RF knee case stops at 36 deg that way with zeta = 0.1, against
100 deg about the last state). The damping force left in each converged state and the
work it did are reported, so that a user can see how far each reported state is from static
equilibrium.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp

from femuscle.errors import ParameterError

if TYPE_CHECKING:
    from femuscle.mesh.hexmesh import HexMesh


def nodal_damping_weights(mesh: "HexMesh", shear_modulus: np.ndarray) -> np.ndarray:
    """Per node sum_{e ∋ i} mu_e V_e^(1/3) / 8 (N/m) of a hex mesh; shear_modulus (E,) Pa."""
    from femuscle.mesh.quality import element_volumes

    vol = np.abs(element_volumes(mesh))
    per_elem = np.asarray(shear_modulus, dtype=np.float64) * np.cbrt(vol) / 8.0
    w = np.zeros(mesh.n_nodes)
    np.add.at(w, mesh.cells.ravel(), np.repeat(per_elem, mesh.cells.shape[1]))
    return w


class ViscousStabilisation:
    """The damping force above, evaluated by the Newton solver inside each increment.

    ``weights`` (3N,) N/m per dof: the nodal weights repeated per component, 0 on prescribed dofs
    (a damping force there would enter the reactions, i.e. the reported muscle forces)."""

    def __init__(self, weights: np.ndarray, zeta: float) -> None:
        if not (np.isfinite(zeta) and zeta > 0):
            raise ParameterError(f"stabilisation must be a positive number (dimensionless), got {zeta}")
        w = np.asarray(weights, dtype=np.float64)
        if w.ndim != 1 or not np.all(np.isfinite(w)) or np.any(w < 0):
            raise ParameterError("stabilisation weights must be finite and >= 0 N/m, one per dof")
        self.weights = w
        self.zeta = float(zeta)
        self._x_n: np.ndarray | None = None
        self._k = 0.0  # zeta dt_ref / dt of the current increment
        self.work = 0.0  # J, dissipated by the accepted increments

    def begin(self, x_n: np.ndarray, dt: float, dt_ref: float) -> None:
        """Start an increment of size dt (load units) damped about the positions x_n (N, 3) m."""
        if not dt > 0:
            raise ParameterError(f"stabilisation needs a positive increment, got {dt}")
        self._x_n = np.array(x_n, dtype=np.float64).reshape(-1)
        self._k = self.zeta * float(dt_ref) / float(dt)

    def _c(self) -> np.ndarray:
        return self._k * self.weights  # N/m per dof

    def _d(self, x: np.ndarray) -> np.ndarray:
        if self._x_n is None:
            raise ParameterError("stabilisation evaluated outside an increment (call begin first)")
        return np.asarray(x, dtype=np.float64).reshape(-1) - self._x_n

    def evaluate(self, x: np.ndarray) -> tuple[float, np.ndarray, sp.spmatrix]:
        """Energy (J), residual (3N,) N and diagonal tangent (3N, 3N) N/m at positions x (N, 3) m."""
        c, d = self._c(), self._d(x)
        return 0.5 * float(c @ (d * d)), c * d, sp.diags(c)

    def accept(self, x: np.ndarray) -> dict[str, float]:
        """Book-keeping at a converged increment; returns the force norm (N) and the total work (J)."""
        c, d = self._c(), self._d(x)
        # backward Euler: the force at the end of the increment times the motion within it
        self.work += float(c @ (d * d))
        return {"stabilisation_force": float(np.linalg.norm(c * d)), "stabilisation_work": self.work}
