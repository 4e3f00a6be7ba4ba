"""Contact force terms for the Newton solver (``femuscle.solve.terms.ForceTerm``).

:class:`RigidContact`: slave nodes of a hex mesh surface against a rigid plane, cylinder or
triangulated bone with prescribed motion. :class:`DeformableContact`: slave surface against a
deformable master surface of the same mesh (bilinear quads), optionally two-pass (each surface is
slave once). Both are frictionless node-to-surface penalty contact with optional
augmented-Lagrangian (AL) multipliers; see :mod:`femuscle.contact.penalty` for the gap, the
energy and the default penalty rule.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from femuscle.contact import penalty as pk
from femuscle.contact.search import DeformableSearch, DeformableVertexSearch, RigidSearch
from femuscle.contact.surfaces import (
    QuadSurface, RigidCylinder, RigidPlane, RigidSurface, RigidTriSurface,
)
from femuscle.errors import ContactError, ParameterError
from femuscle.mesh.hexmesh import HexMesh


@dataclass
class _Pass:
    """One slave set against one master: per-slave penalties, areas and multipliers."""

    slave: np.ndarray  # (n,) global node ids, sorted
    eps: np.ndarray  # (n,) N/m
    area: np.ndarray  # (n,) m^2 tributary reference area
    lam: np.ndarray  # (n,) N current AL multipliers
    lam_committed: np.ndarray  # (n,) N multipliers of the last accepted step
    eps_base: np.ndarray | None = None  # (n,) N/m the penalties as built (eps grows from them)
    eps_committed: np.ndarray | None = None  # (n,) N/m penalties of the last accepted step

    def __post_init__(self) -> None:
        self.eps_base = self.eps.copy()
        self.eps_committed = self.eps.copy()


def _moduli_per_facet(value, surface: QuadSurface, label: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        out = np.full(surface.elements.size, float(arr))
    else:
        if arr.ndim != 1 or arr.size <= surface.elements.max():
            raise ParameterError(
                f"{label}: need a scalar or one value per element (at least "
                f"{surface.elements.max() + 1}), got shape {arr.shape}"
            )
        out = arr[surface.elements]
    if not np.all(np.isfinite(out)) or np.any(out < 0):
        raise ParameterError(f"{label}: moduli must be finite and >= 0 Pa")
    return out


def _make_pass(surface: QuadSurface, nodes: np.ndarray | None, penalty: float | None,
               penalty_scale: float, bulk_modulus, shear_modulus, label: str) -> _Pass:
    """Slave set of ``surface`` (or its subset ``nodes``) with nodal penalties by the default rule
    (or from a traction penalty ``penalty`` in Pa/m times the tributary area)."""
    fna = surface.facet_node_areas()
    fa = fna.sum(axis=1)
    if penalty is not None:
        if not (np.isfinite(penalty) and penalty > 0):
            raise ParameterError(f"{label}: penalty must be > 0 Pa/m, got {penalty}")
        kn = np.full(fa.size, float(penalty))
        vol = fa.copy()  # kappa_f = 1 * penalty * A_f / A_f = penalty
        scale = 1.0
    else:
        if bulk_modulus is None:
            raise ContactError(
                f"{label}: give either penalty (Pa/m) or the moduli (bulk_modulus, shear_modulus) "
                "of the slave elements for the default penalty rule"
            )
        if not (np.isfinite(penalty_scale) and penalty_scale > 0):
            raise ParameterError(f"{label}: penalty_scale must be > 0, got {penalty_scale}")
        kn = (_moduli_per_facet(bulk_modulus, surface, label + " bulk_modulus")
              + 4.0 / 3.0 * _moduli_per_facet(shear_modulus, surface, label + " shear_modulus"))
        if np.any(kn <= 0):
            raise ParameterError(f"{label}: normal modulus K + 4/3 mu must be > 0 Pa")
        vol = surface.element_volumes()
        scale = float(penalty_scale)
    eps, area = pk.auto_penalty(surface.nodes, surface.faces, fna, fa, vol, kn, scale)
    if nodes is not None:
        nodes = np.unique(np.asarray(nodes, dtype=np.int64))
        pos = np.searchsorted(surface.nodes, nodes)
        if np.any(pos >= surface.nodes.size) or np.any(surface.nodes[np.minimum(
                pos, surface.nodes.size - 1)] != nodes):
            raise ContactError(f"{label}: slave nodes must lie on the slave surface")
        eps, area, slave = eps[pos], area[pos], nodes
    else:
        slave = surface.nodes
    z = np.zeros(slave.size)
    return _Pass(slave=slave, eps=eps, area=area, lam=z.copy(), lam_committed=z.copy())


_NO_WIDTH = np.zeros(0, dtype=np.int64)  # assemble_pairs: every column of pair_nodes in use
#: a smoothed master vertex's radius per longest adjacent facet diagonal with
#: ``smoothing_radius_max``: at the centre of a rectangular facet of diagonal d the four corners'
#: weights (1 - (d/2)^2 / h^2)^3 sum to 1/2 (the fade threshold) at h = d / sqrt(2) = 0.707 d and to
#: 4 (1 - 1 / 2.56)^3 = 0.91 at h = 0.8 d (docs/knee_notebook.md "The hole in the blend")
RADIUS_PER_DIAGONAL = 0.8


def _normal_force(ps, g: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """The AL normal force (N) on each slave of pass ``ps`` with gaps g (m): max(lam - eps g, 0),
    0 where a node has no master point."""
    return np.where(valid, np.maximum(ps.lam - ps.eps * g, 0.0), 0.0)


class _ContactTerm(abc.ABC):
    """Shared ForceTerm machinery: assembly, AL updates, outputs."""

    #: AL updates per step after which the penetration may not have fallen (see augment)
    al_max_rises: int = 5
    #: an AL update that leaves more than this share of the previous update's penetration
    #: multiplies the penalty of the nodes still beyond the tolerance by ``al_penalty_growth``,
    #: up to ``al_penalty_max`` times their base penalty (see augment)
    al_slow_ratio: float = 0.5
    al_penalty_growth: float = 2.0
    al_penalty_max: float = 16.0
    #: further rounds of AL updates per step for a term whose loop stalled, each started once
    #: every other term has settled (see al_retry)
    al_rounds: int = 1

    def __init__(self, n_nodes: int, passes: list[_Pass], al_tolerance: float | None,
                 al_max_iter: int, name: str) -> None:
        if al_tolerance is not None and not (np.isfinite(al_tolerance) and al_tolerance > 0):
            raise ParameterError(f"{name}: al_tolerance must be > 0 m or None")
        if al_max_iter < 0:
            raise ParameterError(f"{name}: al_max_iter must be >= 0")
        self.n_nodes = int(n_nodes)
        self.passes = passes
        self.al_tolerance = al_tolerance
        self.al_max_iter = int(al_max_iter)
        self.name = name
        self._n_aug = 0
        self._n_rounds = 0
        self._restart_al_history()
        self._summary: dict[str, float] = {}
        self._last: tuple[np.ndarray, float] | None = None

    @abc.abstractmethod
    def _pairs(self, x: np.ndarray, time: float) -> list[tuple]:
        """Per pass: (g, grad, hess, valid, pair_nodes) at positions x and ``time``."""

    def _prepare(self, x: np.ndarray, time: float) -> None:
        """Hook for search updates at the start of a step."""

    def _gaps(self, x: np.ndarray, time: float) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per pass: (g, valid) only (the AL update and the outputs need no derivatives)."""
        return [(p[0], p[3]) for p in self._pairs(x, time)]

    def _active_pairs(self, x: np.ndarray, time: float) -> list[tuple]:
        """Per pass: (g, grad, hess, valid, pair_nodes, sel) for the assembly; sel (S,) are the
        rows of the pass's slaves that grad, hess, pair_nodes hold (None: all of them)."""
        return [p + (None,) for p in self._pairs(x, time)]

    def _check_x(self, x: np.ndarray) -> np.ndarray:
        x = np.ascontiguousarray(x, dtype=np.float64)
        if x.shape != (self.n_nodes, 3):
            raise ContactError(f"{self.name}: positions must be ({self.n_nodes}, 3), got {x.shape}")
        return x

    # -- ForceTerm -----------------------------------------------------------------------------
    def evaluate(self, x: np.ndarray, time: float):
        """Energy (J), residual (3N,) (N) and tangent (3N, 3N) (N/m) or None when no pair is
        active."""
        return self._assemble(x, time, True)

    def residual(self, x: np.ndarray, time: float) -> tuple[float, np.ndarray]:
        """Energy (J) and residual (3N,) (N) alone, the same numbers as :meth:`evaluate`
        without building its sparse tangent (the solver's line-search trials)."""
        energy, res, _ = self._assemble(x, time, False)
        return energy, res

    def _assemble(self, x: np.ndarray, time: float, tangent: bool):
        x = self._check_x(x)
        self._last = (x.copy(), float(time))
        energy = 0.0
        res = np.zeros(3 * self.n_nodes)
        rows, cols, vals = [], [], []
        for ps, (g, grad, hess, valid, pn, sel) in zip(self.passes, self._active_pairs(x, time)):
            eps, lam, width = ps.eps, ps.lam, _NO_WIDTH
            if sel is not None:
                g, valid, eps, lam = g[sel], valid[sel], eps[sel], lam[sel]
                # columns that repeat the slave node are padding (a pair's own vertices never do)
                width = 1 + np.count_nonzero(pn[:, 1:] != pn[:, :1], axis=1)
            e, r, ri, ci, vi, _ = pk.assemble_pairs(g, grad, hess, valid, pn, eps, lam,
                                                    self.n_nodes, width)
            energy += e
            res += r
            rows.append(ri)
            cols.append(ci)
            vals.append(vi)
        nnz = sum(v.size for v in vals)
        if nnz == 0 or not tangent:
            return energy, res, None
        n = 3 * self.n_nodes
        tan = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                            shape=(n, n))
        return energy, res, tan

    def begin_step(self, x: np.ndarray, time: float) -> None:
        """Restore the multipliers of the last accepted step (a cut-back retries from them) and
        refresh the search."""
        for ps in self.passes:
            ps.lam = ps.lam_committed.copy()
            ps.eps = ps.eps_committed.copy()
        self._n_aug = 0
        self._n_rounds = 0
        self._restart_al_history()
        self._prepare(self._check_x(x), time)

    def _restart_al_history(self) -> None:
        """Forget the AL loop's penetration history (the stall test of :meth:`augment`)."""
        self._pen_last_update = np.inf  # penetration (m) at the last AL update
        self._n_rises = 0  # AL updates after which the penetration did not fall
        self._al_stalled = False

    def augment(self, x: np.ndarray, time: float) -> bool:
        """AL update lam <- <lam - eps g> when the largest penetration exceeds ``al_tolerance``
        (and fewer than ``al_max_iter`` updates were made in this step); True when updated.
        Updates stop for the step when, for the ``al_max_rises``-th (5th) time in it, the
        penetration has not decreased since the previous update (the multipliers then push a node that slides into
        deeper overlap rather than out of it: seen where the RF presses on the VI's edge); the
        step summary says so (``al_stalled``) and its max_penetration is what remains.
        An update after which more than ``al_slow_ratio`` (1/2) of the previous update's
        penetration is left also doubles the penalty of the nodes still deeper than the
        tolerance (``al_penalty_growth``), up to ``al_penalty_max`` (16) times their base
        penalty; grown penalties are committed with the step (``max_penalty_growth`` in the step
        summary) and saved in checkpoints."""
        if self.al_tolerance is None:
            return False
        x = self._check_x(x)
        pairs = self._gaps(x, time)
        pen = 0.0
        for g, valid in pairs:
            if valid.any():
                pen = max(pen, float(np.max(-g[valid])))
        if pen <= self.al_tolerance or self._n_aug >= self.al_max_iter or self._al_stalled:
            return False
        if pen >= self._pen_last_update:
            # other terms' updates and the refreshed normals of a smoothed master can raise it
            # now and then; the fifth time in a step it is a loop that does not converge
            self._n_rises += 1
            if self._n_rises >= self.al_max_rises:
                self._al_stalled = True
                return False
        slow = pen > self.al_slow_ratio * self._pen_last_update
        self._pen_last_update = pen
        for ps, (g, valid) in zip(self.passes, pairs):
            ps.lam = np.where(valid, np.maximum(ps.lam - ps.eps * g, 0.0), 0.0)
            if slow:
                # the method of multipliers with a growing penalty (Bertsekas 1982, ch. 2): where
                # the multipliers alone do not pull a penetration in (a node that slides between
                # updates carries its multiplier to where it is not needed), a stiffer penalty
                # does, and it acts at once; only the nodes still too deep, and held (committed)
                # for the next steps
                deep = valid & (-g > self.al_tolerance)
                ps.eps = np.where(deep, np.minimum(ps.eps * self.al_penalty_growth,
                                                   self.al_penalty_max * ps.eps_base), ps.eps)
        self._n_aug += 1
        #: why the last update was made (the solver's log shows it)
        self.last_update = f"{self.name}: AL update {self._n_aug}, penetration {pen:.3e} m"
        return True

    def al_retry(self, x: np.ndarray, time: float) -> bool:
        """A new round of AL updates for a term whose loop stalled in this step (see augment):
        the penetration history starts over and the update is tried again; True when it was
        made (Newton again). The solver asks only at a converged state where no term wanted an
        update, at most ``al_rounds`` times per step. Why: a stall is counted when the
        penetration has not fallen since this term's last update, and in a step where another
        term keeps updating (a smoothed muscle-muscle pair refreshing its frames) those rises can
        be the other term's doing; once it has settled, this term's own updates may converge
        (the seed-parameter rf_vi's RF-femur pair at 95 deg stalled at 0.73 mm in the RF-VI snap). The
        step summary counts the rounds (``al_rounds``)."""
        if not self._al_stalled or self._n_rounds >= self.al_rounds:
            return False
        self._n_rounds += 1
        self._restart_al_history()
        if not self.augment(x, time):
            return False
        self.last_update += f" (round {self._n_rounds + 1}: the last one stalled)"
        return True

    def get_state(self) -> list[np.ndarray]:
        """The accepted AL multipliers (N) and then the penalties (N/m) of every pass, for
        checkpoints."""
        return ([ps.lam_committed.copy() for ps in self.passes]
                + [ps.eps_committed.copy() for ps in self.passes])

    def set_state(self, state: list[np.ndarray]) -> None:
        """Restore multipliers and penalties saved by :meth:`get_state` (resume from a
        checkpoint; one with multipliers only, written before the penalties were saved, leaves
        the penalties as they are: the base ones in a fresh run)."""
        n = len(self.passes)
        shapes = [ps.lam.shape for ps in self.passes] * (len(state) // max(n, 1))
        if len(state) not in (n, 2 * n) or any(s.shape != sh for s, sh in zip(state, shapes)):
            from femuscle.errors import ContactError

            raise ContactError("checkpointed contact multipliers do not match this contact definition")
        for k, ps in enumerate(self.passes):
            ps.lam_committed = np.asarray(state[k], dtype=np.float64).copy()
            ps.lam = ps.lam_committed.copy()
            if len(state) == 2 * n:
                ps.eps_committed = np.asarray(state[n + k], dtype=np.float64).copy()
                ps.eps = ps.eps_committed.copy()

    def commit(self, x: np.ndarray, time: float) -> None:
        """Accept the multipliers and record the step summary."""
        for ps in self.passes:
            ps.lam_committed = ps.lam.copy()
            ps.eps_committed = ps.eps.copy()
        self._summary = self._compute_summary(self._check_x(x), time)

    def _state(self, x: np.ndarray, time: float):
        """Per node gap (m, NaN without a master point) and pressure (Pa, nodal force over the
        reference tributary area), max penetration (m) and the active pair count."""
        gap = np.full(self.n_nodes, np.nan)
        pres = np.zeros(self.n_nodes)
        pen = 0.0
        nact = 0
        for ps, (g, valid) in zip(self.passes, self._gaps(x, time)):
            p = _normal_force(ps, g, valid)
            gv = np.where(valid, g, np.nan)
            gap[ps.slave] = np.fmin(gap[ps.slave], gv)
            pres[ps.slave] += p / ps.area
            act = p > 0
            nact += int(act.sum())
            if valid.any():
                pen = max(pen, float(np.max(-g[valid])))
        return gap, pres, pen, nact

    def slave_forces(self, x: np.ndarray, time: float) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per pass: its slave node ids (n,) and the normal force (n,) (N) each receives at
        positions ``x``, max(lam - eps g, 0) (0 where a node has no master point), with the
        multipliers, penalties and (smoothed master) frames the term holds."""
        x = self._check_x(x)
        return [(ps.slave, _normal_force(ps, g, valid)) for ps, (g, valid) in zip(self.passes, self._gaps(x, time))]

    def point_data(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """``contact_gap`` (N,) (m; NaN where a node has no master point within the search
        radius) and ``contact_pressure`` (N,) (Pa) at the time of the last step seen."""
        gap, pres, _, _ = self._state(self._check_x(x), self._time)
        return {"contact_gap": gap, "contact_pressure": pres}

    def contact_force(self, x: np.ndarray, time: float, nodes: np.ndarray | None = None,
                      ) -> np.ndarray:
        """Total contact force (3,) (N) received by ``nodes`` (default: all nodes; for a rigid
        master that is the force the bone exerts on the mesh)."""
        _, res, _ = self.evaluate(x, time)
        r = res.reshape(-1, 3)
        if nodes is not None:
            r = r[np.asarray(nodes, dtype=np.int64)]
        return -r.sum(axis=0)

    def _compute_summary(self, x: np.ndarray, time: float) -> dict[str, float]:
        _, _, pen, nact = self._state(x, time)
        f = self.contact_force(x, time, self._force_nodes())
        return {
            "max_penetration": max(pen, 0.0),
            "active_pairs": float(nact),
            "augmentations": float(self._n_aug),
            "al_stalled": float(self._al_stalled),
            "al_rounds": float(self._n_rounds),
            # largest penalty over its base value (AL penalty growth, see augment)
            "max_penalty_growth": max((float(np.max(ps.eps / ps.eps_base)) for ps in self.passes
                                   if ps.eps.size), default=1.0),
            "force_x": float(f[0]),
            "force_y": float(f[1]),
            "force_z": float(f[2]),
        }

    def _force_nodes(self) -> np.ndarray | None:
        return None

    @property
    def pattern_key(self) -> int:
        """Changes whenever :meth:`coupling_nodes` may change (a candidate-list rebuild of a
        deformable pair); constant for a rigid master."""
        return 0

    def coupling_nodes(self) -> np.ndarray:
        """(P, k) node groups whose dofs the tangent may couple until ``pattern_key`` changes: a
        superset of the tangent's sparsity (for a solver that wants a fixed matrix pattern).
        Rigid masters: one slave node per row (3 x 3 diagonal blocks, already in every element
        pattern)."""
        return np.concatenate([ps.slave for ps in self.passes])[:, None]

    def step_summary(self) -> dict[str, float]:
        """Scalars at the most recently evaluated state (the solver evaluates the converged state
        last, before it asks for the summary) or else the last committed one: max_penetration (m),
        active_pairs, augmentations (AL updates in this step), force_x/y/z (N, the contact force
        on the slave-side body)."""
        if self._last is not None:
            x, t = self._last
            return self._compute_summary(x, t)
        return dict(self._summary)


class RigidContact(_ContactTerm):
    """Slave nodes of a hex-mesh surface against a rigid surface with prescribed motion.

    Parameters
    ----------
    slave: a HexMesh (all its boundary nodes are slaves) or a QuadSurface.
    surface: RigidPlane, RigidCylinder or RigidTriSurface.
    bulk_modulus, shear_modulus: K and mu (Pa), scalars or per element (E,), for the default
        penalty rule (see :mod:`femuscle.contact.penalty`); ``penalty_scale`` multiplies it.
    penalty: a traction penalty (Pa/m) that overrides the rule (nodal eps = penalty * area).
    nodes: optional subset of the slave surface's nodes.
    search_radius: normal reach r (m) of a triangulated surface: nodes farther than this from it
        (outside or inside) see no contact (default twice the slave's mean facet edge);
        smoothing_radius: tangential smoothing radius h (m) of its blended vertex surfaces
        (default twice its mean edge; see :func:`femuscle.contact.penalty.blend_gap`);
        search_margin: travel allowed between list rebuilds as a fraction of search_radius.
    al_tolerance: penetration (m) the AL updates drive below (None: pure penalty);
        al_max_iter: AL updates per step at most.
    """

    def __init__(self, slave: HexMesh | QuadSurface, surface: RigidSurface, *,
                 bulk_modulus=None, shear_modulus=0.0, penalty: float | None = None,
                 penalty_scale: float = 1.0, nodes: np.ndarray | None = None,
                 search_radius: float | None = None, smoothing_radius: float | None = None,
                 search_margin: float = 0.5, al_tolerance: float | None = None,
                 al_max_iter: int = 20, name: str | None = None) -> None:
        name = name or f"contact({getattr(surface, 'name', 'rigid')})"
        if isinstance(slave, HexMesh):
            slave = QuadSurface.from_mesh(slave)
        if not isinstance(slave, QuadSurface):
            raise ContactError(f"{name}: slave must be a HexMesh or a QuadSurface")
        if not isinstance(surface, (RigidPlane, RigidCylinder, RigidTriSurface)):
            raise ContactError(f"{name}: surface must be a RigidPlane, RigidCylinder or "
                               "RigidTriSurface")
        ps = _make_pass(slave, nodes, penalty, penalty_scale, bulk_modulus, shear_modulus, name)
        super().__init__(slave.n_nodes, [ps], al_tolerance, al_max_iter, name)
        self.slave_surface = slave
        self.surface = surface
        self._time = 0.0
        self._search: RigidSearch | None = None
        if isinstance(surface, RigidTriSurface):
            r = 2.0 * slave.mean_edge_length() if search_radius is None else float(search_radius)
            h = 2.0 * surface.mean_edge if smoothing_radius is None else float(smoothing_radius)
            for v, lab in ((r, "search_radius"), (h, "smoothing_radius"),
                           (search_margin, "search_margin")):
                if not (np.isfinite(v) and v > 0):
                    raise ParameterError(f"{name}: {lab} must be > 0, got {v}")
            self.search_radius = r
            self.smoothing_radius = h
            self._search = RigidSearch(surface.vertices, float(np.hypot(h, r)), search_margin * r,
                                       normals=surface.vertex_normals, tangential=h)

    def _pairs(self, x: np.ndarray, time: float):
        self._time = time
        ps = self.passes[0]
        rot, tr = self.surface.pose(time)
        xb = np.ascontiguousarray((x[ps.slave] - tr) @ rot)
        s = self.surface
        if isinstance(s, RigidPlane):
            g, grad, hess, valid = pk.plane_pairs(xb, s.point, s.normal)
        elif isinstance(s, RigidCylinder):
            g, grad, hess, valid = pk.cylinder_pairs(xb, s.point, s.axis, s.radius, s.sign)
        else:
            self._search.update(xb)
            g, grad, hess, valid = pk.blend_pairs(
                xb, self._search.ptr, self._search.idx, s.vertices, s.vertex_normals,
                s.vertex_curvature, self.smoothing_radius, self.search_radius)
        grad, hess = pk.rotate_pairs(grad, hess, rot, valid)
        return [(g, grad, hess, valid, ps.slave[:, None].copy())]

    def _prepare(self, x: np.ndarray, time: float) -> None:
        self._time = time
        if self._search is not None:
            ps = self.passes[0]
            rot, tr = self.surface.pose(time)
            self._search.update(np.ascontiguousarray((x[ps.slave] - tr) @ rot))


class DeformableContact(_ContactTerm):
    """Slave surface against a deformable master surface (bilinear quads) of the same mesh.

    ``two_pass=True`` adds the symmetric pass (master nodes against slave facets) with its own
    penalties from the master side's elements. Moduli (Pa) are per element (E,) or scalars and
    apply to both surfaces. Other parameters as in :class:`RigidContact`; search_radius (m) is the
    largest |gap| accepted, by default twice the larger mean facet edge of the two surfaces;
    facet_tolerance is how far outside [-1, 1]^2 a projection may fall and still count (so that
    nodes right over a facet edge are not lost between the two facets).

    ``smooth_master=True`` replaces the closest-facet projection by the vertex blend of the
    rigid bones (:func:`femuscle.contact.penalty.blend_deformable_pairs`): the gap is a C2 blend
    of the master vertices' osculating quadrics (vertices whose normal faces the same way as
    the slave node's are left out), so the contact force turns smoothly round the
    master's edges instead of switching between facets (a node pressed onto a convex edge of
    the closest-facet master sees its force jump by the angle between the facets and, deeper
    than a facet, falls through the edge). The vertices move with the mesh; their normals and
    curvatures are held fixed within a Newton solve (taken at the start of each trial step),
    so the energy that Newton minimises is exact and smooth. After convergence they are
    recomputed, and Newton runs again (as for an AL update, at most ``normal_max_updates``
    times in a step) while any normal has turned by more than ``normal_tolerance`` (rad).
    smoothing_radius (m): the blend's tangential radius h (default twice the master's mean
    facet edge).

    ``smoothing_radius_max`` (m, smoothed master only; default None: every vertex has radius
    h): each master vertex's radius is taken, with its normal, as
    ``RADIUS_PER_DIAGONAL`` (0.8) x the longest diagonal of its adjacent facets in the state
    the frames are taken at (:meth:`QuadSurface.vertex_diagonals`), at least h and at most
    this. With one radius a facet stretched past a diagonal of h sqrt(2) has a hole at its
    centre: its corners' weights there sum to less than the fade threshold 1/2 and a slave
    inside the master is not pressed (docs/knee_notebook.md "The hole in the blend"); with
    0.8 x the diagonal they sum to >= 0.9 at the centre of any rectangular facet.

    ``second_master``: the slave side's surface as the symmetric pass's master (default: the
    slave surface itself). It must hold every slave facet and may hold more: where a region of
    the slave muscle is left out of contact (its nodes no slaves, e.g. a tendon), the facets of
    the elements next to it touch its nodes and so are not in the slave surface, but the other
    muscle still presses on them (femuscle.knee.assemble keeps them here).

    ``boundary_cut`` (m, smoothed master only; default None: no cut): where a master surface has
    an open boundary (the hole a left-out region leaves), the weights of the vertices within the
    smoothing radius of it fade to zero within this distance past the boundary
    (``blend_deformable_pairs``' b_cut, :meth:`QuadSurface.boundary_frames`); without it their
    quadrics reach up to the smoothing radius past the boundary and press slave nodes there that
    no facet is near ("phantom" contact, docs/knee_notebook.md).
    """

    def __init__(self, slave_surface: QuadSurface, master_surface: QuadSurface, *,
                 two_pass: bool = True, bulk_modulus=None, shear_modulus=0.0,
                 penalty: float | None = None, penalty_scale: float = 1.0,
                 search_radius: float | None = None, search_margin: float = 0.5,
                 facet_tolerance: float = 1e-3, al_tolerance: float | None = None,
                 al_max_iter: int = 20, smooth_master: bool = False,
                 smoothing_radius: float | None = None, normal_tolerance: float = 0.02,
                 normal_max_updates: int = 3, second_master: QuadSurface | None = None,
                 boundary_cut: float | None = None, smoothing_radius_max: float | None = None,
                 name: str | None = None) -> None:
        name = name or f"contact({slave_surface.name}/{master_surface.name})"
        if boundary_cut is not None and not smooth_master:
            raise ParameterError(f"{name}: boundary_cut applies to the smoothed master only (smooth_master=True)")
        if smoothing_radius_max is not None and not smooth_master:
            raise ParameterError(f"{name}: smoothing_radius_max applies to the smoothed master only "
                                 "(smooth_master=True)")
        second_master = slave_surface if second_master is None else second_master
        for s in (slave_surface, master_surface, second_master):
            if not isinstance(s, QuadSurface):
                raise ContactError(f"{name}: surfaces must be QuadSurface objects")
        if not slave_surface.n_nodes == master_surface.n_nodes == second_master.n_nodes:
            raise ContactError(f"{name}: slave and master surfaces must belong to the same mesh")

        def facet_keys(surf: QuadSurface) -> np.ndarray:
            return np.unique(np.sort(surf.faces, axis=1), axis=0).view([("", np.int64)] * 4).ravel()

        shared = np.intersect1d(facet_keys(second_master), facet_keys(master_surface))
        if shared.size:
            raise ContactError(
                f"{name}: slave and master surfaces share {shared.size} facet(s): self-contact is "
                "not supported (use two disjoint face sets)"
            )
        if second_master is not slave_surface and np.setdiff1d(facet_keys(slave_surface),
                                                             facet_keys(second_master)).size:
            raise ContactError(f"{name}: second_master must hold every facet of the slave surface")
        r = (2.0 * max(slave_surface.mean_edge_length(), master_surface.mean_edge_length())
             if search_radius is None else float(search_radius))
        if not (r > 0 and np.isfinite(r)) or not (0 < search_margin and np.isfinite(search_margin)):
            raise ParameterError(f"{name}: search_radius and search_margin must be > 0")
        sides = [(slave_surface, master_surface)]
        if two_pass:
            sides.append((master_surface, second_master))
        passes = [_make_pass(s, None, penalty, penalty_scale, bulk_modulus, shear_modulus,
                             f"{name} slave {s.name!r}") for s, _ in sides]
        super().__init__(slave_surface.n_nodes, passes, al_tolerance, al_max_iter, name)
        self.sides = sides
        self.search_radius = r
        self.facet_tolerance = float(facet_tolerance)
        self.two_pass = bool(two_pass)
        self._time = 0.0
        self.smooth_master = bool(smooth_master)
        if self.smooth_master:
            # from the two muscles' own surfaces (second_master's extra facets do not change it)
            h = (2.0 * max(m.mean_edge_length() for m in ((master_surface, slave_surface) if two_pass
                                                          else (master_surface,)))
                 if smoothing_radius is None else float(smoothing_radius))
            for v, lab in ((h, "smoothing_radius"), (normal_tolerance, "normal_tolerance")):
                if not (np.isfinite(v) and v > 0):
                    raise ParameterError(f"{name}: {lab} must be > 0, got {v}")
            self.smoothing_radius = h
            hmax = None if smoothing_radius_max is None else float(smoothing_radius_max)
            if hmax is not None and not (np.isfinite(hmax) and hmax >= h):
                raise ParameterError(f"{name}: smoothing_radius_max must be a length >= the smoothing radius "
                                     f"{h:g} m, got {smoothing_radius_max}")
            #: the per-vertex radii's cap (None: one radius h for every vertex)
            self.smoothing_radius_max = hmax
            self.normal_tolerance = float(normal_tolerance)
            bc = 0.0 if boundary_cut is None else float(boundary_cut)
            if not (np.isfinite(bc) and bc >= 0.0):
                raise ParameterError(f"{name}: boundary_cut must be a length >= 0 in m, got {boundary_cut}")
            self.boundary_cut = bc
            h_reach = h if hmax is None else hmax  # the largest radius any vertex can take
            self._searches = [DeformableVertexSearch(m.nodes, ps.slave, float(np.hypot(h_reach, r)),
                                                     search_margin * r)
                              for (s, m), ps in zip(sides, passes)]
            self.normal_max_updates = int(normal_max_updates)
            if self.normal_max_updates < 0:
                raise ParameterError(f"{name}: normal_max_updates must be >= 0")
            # per side: master vertex normals, curvatures, slave normals and the master's
            # boundary frames, held in a solve
            self._frames: list[tuple[np.ndarray, ...]] | None = None
            self.n_normal_updates = 0  # over the whole run
            self._n_normal = 0  # in the current step
            self._normal_lag = 0.0
            # (positions, frame shift in m) of the last converged state augment checked
            self._frame_lag: tuple[np.ndarray, float] | None = None
        else:
            self._searches = [DeformableSearch(m.faces, ps.slave, r, search_margin * r)
                              for (s, m), ps in zip(sides, passes)]

    def vertex_radii(self, m: QuadSurface, x: np.ndarray) -> np.ndarray:
        """(V,) the smoothing radius (m) of each vertex of master surface ``m`` in configuration
        ``x``: h, or with ``smoothing_radius_max`` RADIUS_PER_DIAGONAL x its longest adjacent
        facet diagonal, clipped to [h, smoothing_radius_max]."""
        h = self.smoothing_radius
        if self.smoothing_radius_max is None:
            return np.full(m.nodes.size, h)
        return np.clip(RADIUS_PER_DIAGONAL * m.vertex_diagonals(x), h, self.smoothing_radius_max)

    def _master_frames(self, x: np.ndarray) -> list[tuple[np.ndarray, ...]]:
        """Per side: master vertex normals and curvatures, the slave nodes' normals, the
        master's boundary frames (normals, offsets; empty arrays without ``boundary_cut``) and
        its vertices' 1/h^2 (1/m^2; :meth:`vertex_radii`)."""
        out = []
        for (s, m), ps in zip(self.sides, self.passes):
            vn, vc = m.vertex_frames(x)
            sn, _ = s.vertex_frames(x, curvature=False)
            hv = self.vertex_radii(m, x)
            if self.boundary_cut > 0.0:
                # every vertex whose support can reach past the boundary
                bn, bo = m.boundary_frames(x, vn, float(hv.max()))
            else:
                bn, bo = np.zeros((0, 3)), np.zeros(0)
            out.append((vn, vc, np.ascontiguousarray(sn[np.searchsorted(s.nodes, ps.slave)]), bn, bo,
                        1.0 / (hv * hv)))
        return out

    def _pairs(self, x: np.ndarray, time: float):
        if self.smooth_master:
            return [p[:5] for p in self._smooth_pairs(x, time, "all")]
        self._time = time
        out = []
        for (s, m), ps, se in zip(self.sides, self.passes, self._searches):
            se.update(x)
            g, grad, hess, valid, pn, _, _ = pk.quad_pairs(
                x, ps.slave, se.ptr, se.idx, m.faces, self.search_radius, self.facet_tolerance)
            out.append((g, grad, hess, valid, pn))
        return out

    def _gaps(self, x: np.ndarray, time: float):
        if self.smooth_master:
            return [(p[0], p[3]) for p in self._smooth_pairs(x, time, "none")]
        return super()._gaps(x, time)

    def _active_pairs(self, x: np.ndarray, time: float):
        if self.smooth_master:
            return self._smooth_pairs(x, time, "active")
        return super()._active_pairs(x, time)

    def _smooth_pairs(self, x: np.ndarray, time: float, derivs: str) -> list[tuple]:
        """The smoothed master's pairs per pass as (g, grad, hess, valid, pair_nodes, sel), with
        derivatives for ``derivs`` = "all" slaves, the "active" ones only (what the assembly
        needs; most slaves in reach are not pressed) or "none"."""
        self._time = time
        if self._frames is None:
            self._frames = self._master_frames(x)
        out = []
        for k, ((s, m), ps, se) in enumerate(zip(self.sides, self.passes, self._searches)):
            se.update(x)
            vn, vc, sn, bn, bo, vih2 = self._frames[k]
            if derivs == "all":
                lam = eps = np.zeros(0)
            elif derivs == "active":
                lam, eps = ps.lam, ps.eps
            else:  # lam - eps g > 0 for no pair
                lam = eps = np.zeros(ps.slave.size)
            g, valid, sel, grad, hess, pn = pk.blend_deformable_pairs(
                x, ps.slave, sn, se.ptr, se.idx, m.nodes, vn, vc, vih2,
                self.search_radius, lam, eps, bn, bo, self.boundary_cut)
            out.append((g, grad, hess, valid, pn, sel))
        return out

    def _prepare(self, x: np.ndarray, time: float) -> None:
        self._time = time
        if self.smooth_master:
            self._frames = self._master_frames(x)
            self._n_normal = 0
            self._normal_lag = 0.0
        for se in self._searches:
            se.update(x)

    def _frame_shift(self, x: np.ndarray, time: float, new) -> float:
        """How far (m) the frames ``new`` would move the contact of the held frames: the largest
        change over the slaves of max(lam / eps - g, 0) (the penetration of a node without a
        multiplier; 0 for a node out of contact with both)."""
        held = self._frames
        g_held = self._gaps(x, time)
        self._frames = new
        try:
            g_new = self._gaps(x, time)
        finally:
            self._frames = held
        out = 0.0
        for ps, (ga, va), (gb, vb) in zip(self.passes, g_held, g_new):
            fa = np.where(va, np.maximum(ps.lam / ps.eps - ga, 0.0), 0.0)
            fb = np.where(vb, np.maximum(ps.lam / ps.eps - gb, 0.0), 0.0)
            if fa.size:
                out = max(out, float(np.max(np.abs(fa - fb))))
        return out

    def augment(self, x: np.ndarray, time: float) -> bool:
        """The AL update of the base class; with ``smooth_master`` also the refresh of the
        master's vertex normals and curvatures at the converged state: with every AL update,
        and on its own (True: Newton again) when any normal has turned by more than
        ``normal_tolerance`` since they were taken, or (with an AL tolerance) when the frames of
        the converged state would move some slave's contact by more than ``al_tolerance`` (see
        :meth:`_frame_shift`; docs/knee_notebook.md "Smoothed RF-VI contact"), at most
        ``normal_max_updates`` times per step (the refresh can cycle where a slave corner presses
        on a master edge: the edge's normals follow the force that they direct). The angle and
        the shift left at the end are reported as ``max_normal_lag`` (rad) and
        ``max_frame_shift`` (m) in the step summary. (Refreshing only once the multipliers had
        settled stopped the seed-parameter coarse rf_vi at 94.1 deg; with them it reaches 100.)"""
        updated = super().augment(x, time)
        if not self.smooth_master:
            return updated
        new = self._master_frames(self._check_x(x))
        if updated:
            # the multipliers' new solve starts from the current normals too (not counted)
            self._frames = new
            self._normal_lag = 0.0
            return True
        # master normals only (the slave normals enter through the facing weight, whose ramp
        # is 60 deg wide); 1 - cos(angle) compared, no arccos round-off near 0
        cos_min, at = 1.0, -1
        for (s, m), a, b in zip(self.sides, new, self._frames):
            c = np.einsum("ij,ij->i", a[0], b[0])
            k = int(np.argmin(c))
            if c[k] < cos_min:
                cos_min, at = float(c[k]), int(m.nodes[k])
        turned = float(np.arccos(np.clip(cos_min, -1.0, 1.0)))
        refresh = 1.0 - cos_min > 1.0 - np.cos(self.normal_tolerance)
        # the node whose normal turned most: where the master surface changes fastest
        why = f"master normals turned by up to {np.degrees(turned):.2f} deg (node {at})"
        shift = self._frame_shift(x, time, new)
        if not refresh and self.al_tolerance is not None and shift > self.al_tolerance:
            # the curvatures can go stale while the normals barely turn (the RF rolling over the
            # VI's edge: normals turned by 1.8 deg, contact moved by mm): compare the contact
            refresh = True
            why = f"master frames moved the contact by {shift:.2e} m"
        if refresh and self._n_normal < self.normal_max_updates:
            self._frames = new
            self._normal_lag = 0.0
            # a new master surface: the AL loop's history (its stall test) starts over
            self._restart_al_history()
            self._n_normal += 1
            self.n_normal_updates += 1
            self.last_update = f"{self.name}: {why}"
            return True
        self._normal_lag = turned
        # kept with its state: the step summary of this (accepted) state reports it
        self._frame_lag = (x.copy(), shift)
        return False

    def _compute_summary(self, x: np.ndarray, time: float) -> dict[str, float]:
        out = super()._compute_summary(x, time)
        if self.smooth_master:
            out["normal_updates"] = float(self._n_normal)
            out["max_normal_lag"] = float(self._normal_lag)
            if self.smoothing_radius_max is not None and self._frames is not None:
                # the largest radius of the held frames (m): how far the facets have stretched
                out["max_smoothing_radius"] = float(max(1.0 / np.sqrt(f[5].min()) for f in self._frames))
            # the held frames' error at the accepted state, as a gap (m): the master's normals
            # and curvatures taken at this state would move some slave's contact by this much
            # (found by the last augment at this state; computed here when there was none, e.g.
            # an increment converged without an iteration)
            lag = self._frame_lag
            out["max_frame_shift"] = (lag[1] if lag is not None and np.array_equal(lag[0], x)
                                      else self._frame_shift(x, time, self._master_frames(x)))
        return out

    def _force_nodes(self) -> np.ndarray:
        # the slave muscle's nodes: with two passes its second_master's, which hold the slaves
        # and the nodes that only its extra facets carry
        return self.sides[-1][1].nodes if self.two_pass else self.sides[0][0].nodes

    @property
    def pattern_key(self) -> int:
        return sum(se.n_rebuilds for se in self._searches)

    def coupling_nodes(self) -> np.ndarray:
        """(P, 5) rows (slave, facet nodes) over every slave and every facet of its current
        candidate list (see the base class)."""
        rows = []
        for (s, m), ps, se in zip(self.sides, self.passes, self._searches):
            if se.idx.size == 0:
                continue
            if self.smooth_master:
                # (P, 2): every pair within {slave} + its candidate vertices
                for i in range(ps.slave.size):
                    grp = np.concatenate([[ps.slave[i]], m.nodes[se.idx[se.ptr[i]:se.ptr[i + 1]]]])
                    a, b = np.meshgrid(grp, grp, indexing="ij")
                    rows.append(np.column_stack([a.ravel(), b.ravel()]))
                continue
            sl = np.repeat(ps.slave, np.diff(se.ptr))
            rows.append(np.column_stack([sl, m.faces[se.idx]]))
        width = 2 if self.smooth_master else 5
        return np.vstack(rows) if rows else np.zeros((0, width), dtype=np.int64)
