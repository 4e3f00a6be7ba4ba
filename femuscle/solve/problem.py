"""Boundary conditions, loads and load steps of a quasi-static problem.

Everything is a function of the load parameter ``time`` (dimensionless, or knee flexion in
degrees for knee runs): prescribed displacements, nodal forces and muscle activation, so a step
can ramp activation with the geometry held and a later step can move the boundary.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

from femuscle.errors import ParameterError
from femuscle.model import Model

ValueFn = Callable[[float], Any]


def _as_fn(value) -> ValueFn:
    if callable(value):
        return value
    const = np.asarray(value, dtype=np.float64)
    return lambda t: const


def _components(spec: str | Sequence[int]) -> np.ndarray:
    if isinstance(spec, str):
        bad = set(spec) - set("xyz")
        if bad or not spec:
            raise ParameterError(f"components {spec!r}: use letters from 'xyz'")
        return np.array(["xyz".index(c) for c in spec], dtype=np.int64)
    comps = np.asarray(spec, dtype=np.int64)
    if comps.size == 0 or comps.min() < 0 or comps.max() > 2:
        raise ParameterError(f"components {spec!r}: use indices 0, 1, 2")
    return comps


@dataclass
class Dirichlet:
    """Prescribed displacement of ``nodes`` (indices or a node-set name) in ``components``.

    ``value(time)`` returns the displacement (m): a scalar, (n_components,) or
    (n_nodes, n_components); a constant may be given instead of a function. ``name`` labels the
    reaction force in reactions.csv (defaults to the set name).
    """

    nodes: Any
    components: str | Sequence[int] = "xyz"
    value: Any = 0.0
    name: str | None = None


@dataclass
class NodalForce:
    """Force on ``nodes`` (N per node): ``value(time)`` -> (3,) or (n_nodes, 3)."""

    nodes: Any
    value: Any
    name: str | None = None


@dataclass
class Step:
    """A load step: the load parameter runs from the previous step's end to ``end_time``.

    ``dt`` is the initial increment, ``dt_min`` the smallest allowed after cut-backs and
    ``dt_max`` the largest after growth (default: the whole step). ``stabilisation``: the viscous
    stabilisation zeta of this step (None: the solver setting's).
    """

    end_time: float
    dt: float | None = None
    dt_min: float | None = None
    dt_max: float | None = None
    name: str = ""
    stabilisation: float | None = None


@dataclass
class Problem:
    """A model with its boundary conditions, loads, activation and extra force terms.

    ``activation(time)`` returns a scalar or an (E,) array in [0, 1] (ignored by passive laws).
    ``terms`` are :class:`femuscle.solve.terms.ForceTerm` objects (contact, ...).
    ``reaction_sets`` names node sets whose total reaction force is reported (prescribed sets
    are reported anyway). ``material_params(time)``, when given, returns the model's whole
    parameter array (shape of ``model.params``) at that load parameter: a continuation in the
    material parameters (e.g. a stiffer matrix early in a step, relaxed to the real values
    before the state that is reported); the solver sets it at the start of every increment.
    """

    model: Model
    dirichlet: list[Dirichlet] = field(default_factory=list)
    forces: list[NodalForce] = field(default_factory=list)
    activation: Any = 0.0
    terms: list[Any] = field(default_factory=list)
    reaction_sets: dict[str, np.ndarray] = field(default_factory=dict)
    material_params: Any = None

    def __post_init__(self) -> None:
        self._bc = []
        fixed = []
        for i, bc in enumerate(self.dirichlet):
            nodes, label = self._nodes(bc.nodes, f"dirichlet[{i}]")
            comps = _components(bc.components)
            self._bc.append((nodes, comps, _as_fn(bc.value), bc.name or label))
            fixed.append((3 * nodes[:, None] + comps[None, :]).ravel())
        self.fixed_dofs = np.unique(np.concatenate(fixed)) if fixed else np.zeros(0, dtype=np.int64)
        self._forces = []
        for i, f in enumerate(self.forces):
            nodes, label = self._nodes(f.nodes, f"forces[{i}]")
            self._forces.append((nodes, _as_fn(f.value), f.name or label))
        self._activation = _as_fn(self.activation)
        self.reaction_groups: dict[str, np.ndarray] = {}
        for nodes, _, _, label in self._bc:
            self.reaction_groups[label] = np.union1d(self.reaction_groups.get(label, np.zeros(0, np.int64)), nodes)
        for label, nodes in self.reaction_sets.items():
            self.reaction_groups[label] = self._nodes(nodes, label)[0]

    def _nodes(self, spec, where: str) -> tuple[np.ndarray, str]:
        mesh = self.model.mesh
        if isinstance(spec, str):
            if spec not in mesh.node_sets:
                raise ParameterError(f"{where}: node set {spec!r} not in the mesh; sets: {sorted(mesh.node_sets)}")
            return np.asarray(mesh.node_sets[spec], dtype=np.int64), spec
        nodes = np.asarray(spec, dtype=np.int64).ravel()
        if nodes.size and (nodes.min() < 0 or nodes.max() >= mesh.n_nodes):
            raise ParameterError(f"{where}: node index out of range 0..{mesh.n_nodes - 1}")
        return nodes, where

    # -- evaluation at a load parameter -------------------------------------------------
    def prescribed(self, time: float) -> np.ndarray:
        """(3N,) displacement vector holding the prescribed values at ``time`` (others 0)."""
        u = np.zeros(self.model.n_dofs)
        for nodes, comps, fn, label in self._bc:
            val = np.broadcast_to(np.asarray(fn(time), dtype=np.float64), (nodes.size, comps.size))
            u[(3 * nodes[:, None] + comps[None, :]).ravel()] = val.ravel()
        return u

    def external_force(self, time: float) -> np.ndarray:
        f = np.zeros(self.model.n_dofs)
        for nodes, fn, _ in self._forces:
            val = np.broadcast_to(np.asarray(fn(time), dtype=np.float64), (nodes.size, 3))
            np.add.at(f, (3 * nodes[:, None] + np.arange(3)).ravel(), val.ravel())
        return f

    def params_at(self, time: float) -> np.ndarray | None:
        """The model's parameter array at ``time`` (None: the model's own, unchanged)."""
        if self.material_params is None:
            return None
        p = np.asarray(self.material_params(time), dtype=np.float64)
        if p.shape != self.model.params.shape or not np.all(np.isfinite(p)):
            raise ParameterError(f"material_params at load parameter {time:g}: expected a finite array of shape "
                                 f"{self.model.params.shape}, got {p.shape}")
        return p

    def activation_at(self, time: float) -> np.ndarray:
        a = np.asarray(self._activation(time), dtype=np.float64)
        a = np.broadcast_to(a, (self.model.mesh.n_elements,)).copy()
        if not np.all(np.isfinite(a)) or a.min() < 0.0 or a.max() > 1.0:
            raise ParameterError(
                f"activation at load parameter {time:g} is outside [0, 1] (min {a.min():g}, max {a.max():g})"
            )
        return a
