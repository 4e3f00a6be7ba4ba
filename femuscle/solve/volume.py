"""Augmented-Lagrangian control of the element volumes (the Q1P0 dilatation theta).

In the uncoupled law of PHYSICS.md §2 the fibre stress itself changes volume (ln J = S / 3K in
uniaxial tension), so a bulk modulus K that keeps the tangent well conditioned lets tendons and
aponeuroses, whose fibre stresses reach 1e7-1e8 Pa, dilate by tens of per cent; a K large enough
to hold them (K >= S_max / 3 tol) makes Newton crawl. The method of multipliers (Uzawa's
iteration; what the "laugon" / "atol" parameters of FEBio's uncoupled materials switch on)
keeps K and adds per element a Kirchhoff pressure lam_e that carries the part of the pressure K
does not: the element's volumetric energy becomes V_e (U(theta) + lam_e ln theta). After each
converged Newton solve

    lam_e <- lam_e + theta_e U'(theta_e)          (K ln theta_e for U = K/2 ln^2)

(the element's whole Kirchhoff pressure), and Newton solves again, until max |theta_e - 1| is
within the tolerance in every element.

Plain Uzawa converges slowly here. For an element pulled along its fibres, equilibrium asks
lam + K l = S(lam~)/3 (l = ln theta, lam~ = lam_f e^(-l/3) the isochoric fibre stretch), so
each update leaves c / (K + c) of the multiplier's error, c = (1/9) dS/dln(lam~): in a tendon
at S ~ 3e7 Pa (slope L2 ~ 46) c ~ 1.7e8 Pa against K = 2e7 Pa, 0.9 per update; and the
mean-dilatation element's near-checkerboard pressure modes (Q1P0 is not inf-sup stable) converge
more slowly still. The updates are therefore accelerated by Anderson mixing over the multiplier
vector (Walker & Ni 2011, SIAM J. Numer. Anal. 49: 1715, "Anderson acceleration for fixed-point
iterations"): with the plain updates f_i = q(lam_i) of the last m solves of the increment,
gamma = argmin |f_k - dF gamma| and lam <- lam_k + f_k - (dLam + dF) gamma, which is a secant
method on the collective modes as well as on each element (m = 0: plain Uzawa). The history
starts anew with every increment, and whenever the update's norm has grown past twice the
smallest in it.

What it controls is the element volume (the mean dilatation). Inside an element the pointwise J
still follows the deviatoric energy alone (README, "Known difficulty"; docs/knee.md "Volume").
"""

from __future__ import annotations

import numba as nb
import numpy as np

from femuscle.errors import ParameterError
from femuscle.materials.kernels import bulk_modulus, volumetric


@nb.njit(cache=True)
def _kirchhoff_pressure(theta, kinds, params, mat_of_elem, weight, out):
    """theta U'(theta) of each element's volumetric law, times ``weight`` (Pa)."""
    for e in range(theta.shape[0]):
        m = mat_of_elem[e]
        if theta[e] > 0.0:
            _, dU, _ = volumetric(kinds[m], theta[e], params[m])
            out[e] = weight * theta[e] * dU
        else:
            out[e] = 0.0


class VolumeConstraint:
    """A force term without forces of its own that drives the model's volume multipliers
    (``model.volume_multipliers``, read by the element kernels) so that every element's
    dilatation theta ends within ``tolerance`` of 1 at each accepted state.

    Parameters
    ----------
    model: a :class:`femuscle.model.Model` with the "q1p0" formulation.
    tolerance: the largest |theta - 1| accepted (dimensionless, e.g. 0.01 for 1 %).
    max_updates: multiplier updates per increment at most; a state that still exceeds the
        tolerance then is accepted and its ``max_volume_error`` says so.
    depth: Anderson history m (updates remembered; 0: plain Uzawa updates).

    Elements whose law has no volumetric energy (the coupled neo-Hookean) are not constrained.
    The multipliers of the last accepted state are what a cut-back restarts from, and what a
    checkpoint saves (:meth:`get_state`).
    """

    name = "volume"

    def __init__(self, model, tolerance: float, max_updates: int = 20, depth: int = 1) -> None:
        if model.formulation != "q1p0":
            raise ParameterError(f"volume_tolerance needs the q1p0 formulation (its element dilatation); "
                                 f"the model uses {model.formulation!r}")
        if not (np.isfinite(tolerance) and 0.0 < tolerance < 0.5):
            raise ParameterError(f"volume_tolerance must be in (0, 0.5) (a fraction: 0.01 is 1 %), got {tolerance}")
        if int(max_updates) < 1:
            raise ParameterError(f"volume_max_updates must be >= 1, got {max_updates}")
        if int(depth) < 0:
            raise ParameterError(f"volume_anderson_depth must be >= 0, got {depth}")
        self.model = model
        self.tolerance = float(tolerance)
        self.max_updates = int(max_updates)
        self.depth = int(depth)
        k = np.array([bulk_modulus(int(kd), model.params[i]) for i, kd in enumerate(model.kinds)])
        #: elements whose law has a volumetric energy (the others are not constrained)
        self.constrained = k[model.mat_of_elem] > 0.0
        n_el = model.mesh.n_elements
        self._committed = model.volume_multipliers.copy()
        # (multipliers, plain update) over the constrained elements at this increment's updates
        self._history: list[tuple[np.ndarray, np.ndarray]] = []
        self._zero = np.zeros(model.n_dofs)
        self._x: np.ndarray | None = None
        self._n_updates = 0
        self._pressure = np.zeros(n_el)
        #: multiplier updates over the whole run (accepted increments and retried ones)
        self.n_updates_total = 0
        self.last_update = ""

    # -- ForceTerm -------------------------------------------------------------------------
    def evaluate(self, x: np.ndarray, time: float):
        """No energy, force or tangent of its own (the multipliers act inside the element
        kernels); the state is kept for the step summary."""
        self._x = x
        return 0.0, self._zero, None

    def residual(self, x: np.ndarray, time: float):
        self._x = x
        return 0.0, self._zero

    def begin_step(self, x: np.ndarray, time: float) -> None:
        """Restore the multipliers of the last accepted state (a cut-back retries from them)."""
        self.model.volume_multipliers[:] = self._committed
        self._n_updates = 0
        self._history = []

    def commit(self, x: np.ndarray, time: float) -> None:
        self._committed = self.model.volume_multipliers.copy()

    def volume_error(self, x: np.ndarray) -> float:
        """max |theta_e - 1| over the constrained elements at positions ``x`` (N, 3) (m)."""
        return self._max_error(self.model.dilatation(x - self.model.mesh.nodes))

    def _max_error(self, theta: np.ndarray) -> float:
        c = self.constrained
        return float(np.abs(theta[c] - 1.0).max()) if c.any() else 0.0

    def augment(self, x: np.ndarray, time: float) -> bool:
        """At a converged state: when some element's |theta - 1| exceeds the tolerance (and fewer
        than ``max_updates`` updates were made in this increment), update the multipliers (the
        Anderson-mixed Uzawa step of the module docstring) and return True (Newton again)."""
        model = self.model
        c = self.constrained
        theta = model.dilatation(x - model.mesh.nodes)
        if not c.any() or not (theta[c] > 0.0).all():
            return False
        err = self._max_error(theta)
        if err <= self.tolerance or self._n_updates >= self.max_updates:
            return False
        _kirchhoff_pressure(theta, model.kinds, model.params, model.mat_of_elem,
                            1.0 - model.volumetric_stabilisation, self._pressure)
        lam = model.volume_multipliers[c].copy()
        f = self._pressure[c].copy()
        hist = self._history
        if hist and np.linalg.norm(f) > 2.0 * min(np.linalg.norm(h[1]) for h in hist):
            hist.clear()  # the mixing made it worse: start again from a plain step
        new = lam + f
        if hist and self.depth > 0:
            d_lam = np.column_stack([lam - h[0] for h in hist])
            d_f = np.column_stack([f - h[1] for h in hist])
            gamma = np.linalg.lstsq(d_f, f, rcond=None)[0]
            new = new - (d_lam + d_f) @ gamma
        hist.append((lam, f))
        del hist[: max(len(hist) - self.depth, 0)]
        model.volume_multipliers[c] = new
        self._n_updates += 1
        self.n_updates_total += 1
        self.last_update = f"volume: AL update {self._n_updates}, largest |theta - 1| {err:.3e}"
        return True

    def point_data(self, x: np.ndarray) -> dict[str, np.ndarray]:
        return {}

    def step_summary(self) -> dict[str, float]:
        """``max_volume_error``: max |theta - 1| at the most recently evaluated state (the solver
        evaluates the converged state last); ``volume_updates``: the multiplier updates of the
        increment; ``max_volume_multiplier``: the largest |lam| (Pa)."""
        out = {"volume_updates": float(self._n_updates),
               "max_volume_multiplier": float(np.abs(self.model.volume_multipliers).max())}
        if self._x is not None:
            out["max_volume_error"] = self.volume_error(self._x)
        return out

    # -- checkpoints -----------------------------------------------------------------------
    def get_state(self) -> list[np.ndarray]:
        """The accepted multipliers (Pa), for checkpoints."""
        return [self._committed.copy()]

    def set_state(self, state: list[np.ndarray]) -> None:
        """Restore multipliers saved by :meth:`get_state` (resume from a checkpoint)."""
        if len(state) != 1 or np.shape(state[0]) != self._committed.shape:
            raise ParameterError("checkpointed volume multipliers do not match this model "
                                 f"({self._committed.size} elements)")
        self._committed = np.asarray(state[0], dtype=np.float64).copy()
        self.model.volume_multipliers[:] = self._committed
