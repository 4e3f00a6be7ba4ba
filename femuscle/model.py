"""A finite-element model assembled from arrays: mesh + materials + fibres + formulation.

The model owns everything the element kernels need (reference shape gradients, material tables,
fibre directions per Gauss point) and evaluates internal forces, tangents and per-Gauss-point
output for a displacement field. Boundary conditions and loads live in
:class:`femuscle.solve.problem.Problem`.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, Mapping, Sequence

import numpy as np

from femuscle.errors import MeshQualityError, ParameterError
from femuscle.fem import hex8, hex27
from femuscle.fem.kernels import FULL, Q1P0, element_forces, gauss_point_output
from femuscle.fem.kernels_q2p1 import element_forces_q2p1, gauss_point_output_q2p1
from femuscle.materials.kernels import bulk_modulus
from femuscle.mesh.hexmesh import HexMesh
from femuscle.mesh.quality import element_volumes

#: formulation name -> the hex8 kernels' pointwise volumetric weight (None: q2p1 has its own kernels)
FORMULATIONS = {"q1p0": Q1P0, "full": FULL, "q2p1": None}


class Model:
    """Hex8 model in total Lagrangian form.

    Parameters
    ----------
    mesh: the hex mesh (nodes in m, cells in VTK order).
    materials: ``{name: material}`` with femuscle.materials parameter objects (``.kind``,
        ``.to_array()``).
    element_material: (E,) integer index into ``list(materials)``, or a mapping
        ``{element_set_name: material_name}`` (elements in no set get the first material), or a
        single material name for all elements.
    fibres: unit reference fibre direction(s): (3,), (E, 3) or (E, G, 3) per Gauss point.
    formulation: "q1p0" (mean dilatation, default), "full" (plain displacement, full integration)
        or "q2p1" (triquadratic macro elements of 2 x 2 x 2 hex8 cells with a discontinuous linear
        pressure, femuscle.fem.kernels_q2p1; needs ``macro_elements``).
    macro_elements: for "q2p1", (E27, 8) hex8 cell numbers of each macro element in sub-cell order
        (femuscle.fem.hex27; ``hex27.box_groups`` for box meshes). Every cell in exactly one.
    volumetric_stabilisation: beta in [0, 1) for "q1p0": the volumetric energy becomes
        (1 - beta) V_e U(theta) + beta int U(J) dV. 0 (default) is the plain mean-dilatation element;
        a small beta penalises the intra-element volume modes that soft laws with an active fibre
        term exploit (README, "Known difficulty"), at the price of some locking (stiffness beta K
        against pointwise volume change). Homogeneous states are unchanged.
    """

    def __init__(
        self,
        mesh: HexMesh,
        materials: Mapping[str, Any],
        element_material: np.ndarray | Mapping[str, str] | str | None = None,
        fibres: Sequence[float] | np.ndarray = (1.0, 0.0, 0.0),
        formulation: str = "q1p0",
        quadrature_order: int = 2,
        volumetric_stabilisation: float = 0.0,
        macro_elements: np.ndarray | None = None,
    ) -> None:
        if formulation not in FORMULATIONS:
            raise ParameterError(f"unknown formulation {formulation!r}: expected one of {sorted(FORMULATIONS)}")
        if not materials:
            raise ParameterError("a model needs at least one material")
        self.mesh = mesh
        self.formulation = formulation
        if not 0.0 <= volumetric_stabilisation < 1.0:
            raise ParameterError(f"volumetric_stabilisation must be in [0, 1), got {volumetric_stabilisation}")
        if volumetric_stabilisation and formulation != "q1p0":
            raise ParameterError("volumetric_stabilisation applies to the q1p0 formulation only")
        self.volumetric_stabilisation = float(volumetric_stabilisation)
        # weight of the pointwise volumetric term in the kernels (0 = Q1P0, 1 = full integration)
        self.formulation_code = FORMULATIONS[formulation] if formulation == "full" else self.volumetric_stabilisation
        self.material_names = list(materials)
        self.materials = [materials[k] for k in self.material_names]
        n_el = mesh.n_elements
        self.mat_of_elem = self._element_materials(element_material, n_el)
        self.kinds = np.array([m.kind for m in self.materials], dtype=np.int64)
        arrays = [np.asarray(m.to_array(), dtype=np.float64) for m in self.materials]
        width = max(a.size for a in arrays)
        self.params = np.zeros((len(arrays), width))
        for i, a in enumerate(arrays):
            self.params[i, : a.size] = a
        self.gauss_xi, self.gauss_w = hex8.gauss_points(quadrature_order)
        self.dN, detj, self.wdet = hex8.reference_gradients(mesh.nodes, mesh.cells, quadrature_order)
        bad = np.flatnonzero((detj <= 0).any(axis=1))
        if bad.size:
            e = int(bad[0])
            c = mesh.nodes[mesh.cells[e]].mean(axis=0)
            raise MeshQualityError(
                f"{bad.size} element(s) inverted or degenerate in the reference mesh; first: element {e} "
                f"at ({c[0]:.4g}, {c[1]:.4g}, {c[2]:.4g}) m (min detJ {detj[e].min():.3g})"
            )
        self.vol0 = self.wdet.sum(axis=1)
        self.fibres = self._fibres(fibres, n_el, self.dN.shape[1])
        n_gp = self.dN.shape[1]
        #: connectivity of the elements the kernels integrate: the hex8 cells, or (q2p1) the
        #: 27 nodes of each macro element; the sparse pattern and the element arrays follow it
        self.element_cells = mesh.cells
        if formulation == "q2p1":
            self._setup_q2p1(macro_elements, quadrature_order)
        elif macro_elements is not None:
            raise ParameterError("macro_elements applies to the q2p1 formulation only")
        n_int, n_dof_el = self.element_cells.shape[0], 3 * self.element_cells.shape[1]
        self._fe = np.zeros((n_int, n_dof_el))
        self._ke = np.zeros((n_int, n_dof_el, n_dof_el))
        self._energy = np.zeros(n_int)
        self._minj = np.zeros(n_int)
        #: augmented-Lagrangian volume multipliers per hex8 element (Pa, a Kirchhoff pressure):
        #: the element's volumetric energy gains V_e lam ln(theta); zero unless a
        #: femuscle.solve.volume.VolumeConstraint drives them (q1p0 only)
        self.volume_multipliers = np.zeros(n_el)
        self.n_gauss = n_gp
        # Round-off level of nodal forces (N): stresses carry relative noise ~eps * K; a node
        # collects it over about one element face; the residual norm adds it over sqrt(N) nodes.
        k_max = max(float(bulk_modulus(int(k), self.params[i])) for i, k in enumerate(self.kinds))
        face = float(np.mean(self.vol0)) ** (2.0 / 3.0)
        self.force_roundoff = 100.0 * np.finfo(float).eps * k_max * face * np.sqrt(mesh.n_nodes)

    # -- set-up helpers -------------------------------------------------------------------
    def _setup_q2p1(self, macro_elements, quadrature_order: int) -> None:
        if macro_elements is None:
            raise ParameterError("the q2p1 formulation needs macro_elements: (E27, 8) hex8 cells per macro element")
        if quadrature_order != 2:
            raise ParameterError("the q2p1 formulation integrates each sub-cell with the 2x2x2 rule (quadrature_order 2)")
        sub = np.ascontiguousarray(macro_elements, dtype=np.int64)
        cells27 = hex27.macro_cells(self.mesh, sub)
        count = np.bincount(sub.ravel(), minlength=self.mesh.n_elements)
        if (count != 1).any():
            c = int(np.flatnonzero(count != 1)[0])
            raise ParameterError(
                f"q2p1: every hex8 cell must be in exactly one macro element; cell {c} is in {count[c]}"
            )
        dn, det, wdet, phi, minv = hex27.reference_data(self.mesh.nodes, cells27)
        bad = np.flatnonzero((det <= 0).any(axis=1))
        if bad.size:
            e = int(bad[0])
            c = self.mesh.nodes[cells27[e]].mean(axis=0)
            raise MeshQualityError(
                f"{bad.size} macro element(s) inverted in the quadratic reference map; first: element {e} "
                f"at ({c[0]:.4g}, {c[1]:.4g}, {c[2]:.4g}) m (min detJ {det[e].min():.3g})"
            )
        self.macro_sub = sub
        self.element_cells = cells27
        self.q2_dN, self.q2_wdet, self.q2_phi, self.q2_minv = dn, wdet, phi, minv

    def _element_materials(self, spec, n_el: int) -> np.ndarray:
        if spec is None:
            return np.zeros(n_el, dtype=np.int64)
        if isinstance(spec, str):
            if spec not in self.material_names:
                raise ParameterError(f"unknown material {spec!r}; defined: {self.material_names}")
            return np.full(n_el, self.material_names.index(spec), dtype=np.int64)
        if isinstance(spec, Mapping):
            out = np.zeros(n_el, dtype=np.int64)
            for set_name, mat_name in spec.items():
                if set_name not in self.mesh.element_sets:
                    raise ParameterError(f"element set {set_name!r} not in the mesh; sets: {sorted(self.mesh.element_sets)}")
                if mat_name not in self.material_names:
                    raise ParameterError(f"unknown material {mat_name!r} for set {set_name!r}; defined: {self.material_names}")
                out[self.mesh.element_sets[set_name]] = self.material_names.index(mat_name)
            return out
        arr = np.asarray(spec, dtype=np.int64)
        if arr.shape != (n_el,) or arr.min() < 0 or arr.max() >= len(self.materials):
            raise ParameterError("element_material must be (E,) indices into the material list")
        return arr

    @staticmethod
    def _fibres(fibres, n_el: int, n_gp: int) -> np.ndarray:
        f = np.asarray(fibres, dtype=np.float64)
        if f.shape == (3,):
            f = np.broadcast_to(f, (n_el, n_gp, 3))
        elif f.shape == (n_el, 3):
            f = np.broadcast_to(f[:, None, :], (n_el, n_gp, 3))
        elif f.shape != (n_el, n_gp, 3):
            raise ParameterError(f"fibres must have shape (3,), ({n_el}, 3) or ({n_el}, {n_gp}, 3); got {f.shape}")
        norm = np.linalg.norm(f, axis=-1)
        if not np.all(np.isfinite(norm)) or np.any(norm < 1e-12):
            e = int(np.argwhere(~(norm >= 1e-12))[0][0])
            raise ParameterError(f"fibre direction of element {e} is zero or not finite")
        return np.ascontiguousarray(f / norm[..., None])

    # -- evaluation ----------------------------------------------------------------------
    @property
    def n_nodes(self) -> int:
        return self.mesh.n_nodes

    @property
    def n_dofs(self) -> int:
        return 3 * self.mesh.n_nodes

    def element_arrays(self, u: np.ndarray, activation: np.ndarray, tangent: bool = True):
        """Element internal forces (E, d) (N), tangents (E, d, d) (N/m), energies (E,) (J) and
        smallest Gauss-point J (E,) of the integrated elements (``element_cells``: hex8, d = 24;
        q2p1 macro elements, d = 81) for displacements ``u`` (N, 3) (m). Arrays are reused between
        calls: copy them if you keep them."""
        x = self.mesh.nodes + u.reshape(-1, 3)
        if self.formulation == "q2p1":
            element_forces_q2p1(
                x, self.element_cells, self.macro_sub, self.q2_dN, self.q2_wdet, self.q2_phi, self.q2_minv,
                self.kinds, self.params, self.mat_of_elem, self.fibres, activation, tangent,
                self._fe, self._ke, self._energy, self._minj,
            )
            return self._fe, self._ke, self._energy, self._minj
        element_forces(
            x, self.mesh.cells, self.dN, self.wdet, self.vol0, self.kinds, self.params, self.mat_of_elem,
            self.fibres, activation, self.formulation_code, self.volume_multipliers, tangent, self._fe, self._ke,
            self._energy, self._minj,
        )
        return self._fe, self._ke, self._energy, self._minj

    def dilatation(self, u: np.ndarray) -> np.ndarray:
        """Element dilatation theta = v_e / V_e (E,) (current over reference volume, 2 x 2 x 2
        Gauss rule) of the hex8 cells for displacements ``u`` (N, 3) (m)."""
        return element_volumes(replace(self.mesh, nodes=self.mesh.nodes + u.reshape(-1, 3))) / self.vol0

    def gauss_output(self, u: np.ndarray, activation: np.ndarray) -> dict[str, np.ndarray]:
        """Per-Gauss-point Cauchy stress (Pa), J, fibre stretch |F a0|, current fibre direction,
        and per-element dilatation theta, for displacements ``u`` (N, 3)."""
        n_el, n_gp = self.mesh.n_elements, self.n_gauss
        out = {
            "cauchy_stress": np.zeros((n_el, n_gp, 3, 3)),
            "J": np.zeros((n_el, n_gp)),
            "fibre_stretch": np.zeros((n_el, n_gp)),
            "fibre_direction_current": np.zeros((n_el, n_gp, 3)),
            "theta": np.zeros(n_el),
        }
        x = self.mesh.nodes + u.reshape(-1, 3)
        if self.formulation == "q2p1":
            out["theta_h"] = np.zeros((n_el, n_gp))
            gauss_point_output_q2p1(
                x, self.element_cells, self.macro_sub, self.q2_dN, self.q2_wdet, self.q2_phi, self.q2_minv,
                self.kinds, self.params, self.mat_of_elem, self.fibres, activation, out["cauchy_stress"],
                out["J"], out["fibre_stretch"], out["fibre_direction_current"], out["theta"], out["theta_h"],
            )
            return out
        gauss_point_output(
            x, self.mesh.cells, self.dN, self.wdet, self.vol0, self.kinds, self.params, self.mat_of_elem,
            self.fibres, activation, self.formulation_code, self.volume_multipliers, out["cauchy_stress"], out["J"],
            out["fibre_stretch"],
            out["fibre_direction_current"], out["theta"],
        )
        return out
