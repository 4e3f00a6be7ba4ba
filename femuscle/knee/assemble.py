"""A knee-flexion case -> one Model (all muscles in one mesh) + Problem + contact terms + tracked
fibres + the lines whose lengths are reported.

Load parameter ``t`` (dimensionless, the solver's "time"): t in [0, 1] is step 0, the activation
ramp from 0 to its value with the knee held at 0° (and the pelvis moved to the hip angle, when
it is not 0); t in [1, 1 + end_deg] is knee flexion θ = t - 1 degrees (PHYSICS.md §6). Writers
report knee flexion max(t - 1, 0) in degrees, so the ramp states sit at 0°.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from femuscle.case import KneeCase, KneeMuscleSpec, _suggest
from femuscle.contact.overlap import PairOverlap, boundary_triangles
from femuscle.errors import CaseError, FemuscleError, ParameterError
from femuscle.kinematics.bodies import RigidBody
from femuscle.kinematics.knee import KneeKinematics
from femuscle.mesh.hexmesh import HexMesh


#: the regions of a knee muscle, in the order of KneeProblem.region_id (cell data "region")
REGIONS = ("muscle", "aponeurosis", "tendon")


def knee_deg(t: float, start_deg: float = 0.0) -> float:
    """Knee flexion (deg) at load parameter t (``start_deg``: the angle of the given geometry)."""
    return start_deg + max(float(t) - 1.0, 0.0)


@dataclass
class EmbeddedLine:
    """A polyline embedded in the mesh: vertex v at sum_a shp[v, a] x[conn[v, a]]."""

    conn: np.ndarray  # (V, 8) global node ids
    shp: np.ndarray  # (V, 8)

    def points(self, x: np.ndarray) -> np.ndarray:
        return np.einsum("va,vai->vi", self.shp, x[self.conn])

    def length(self, x: np.ndarray) -> float:
        return float(np.linalg.norm(np.diff(self.points(x), axis=0), axis=1).sum())


@dataclass
class MuscleBlock:
    """One muscle inside the combined mesh."""

    name: str
    mesh: HexMesh  # its own mesh (local numbering)
    node_offset: int
    element_offset: int
    fibres: object  # TrackedFibres in global numbering
    lines: dict[str, EmbeddedLine]  # part -> line: "mtu", "belly", aponeuroses, tendons
    aponeuroses: list[str]
    tendons: list[str]
    lambda_ofl: float

    @property
    def nodes(self) -> np.ndarray:
        return np.arange(self.node_offset, self.node_offset + self.mesh.n_nodes)

    @property
    def elements(self) -> np.ndarray:
        return np.arange(self.element_offset, self.element_offset + self.mesh.n_elements)


@dataclass
class KneeProblem:
    case: KneeCase
    model: object
    problem: object
    steps: list
    mesh: HexMesh
    muscles: dict[str, MuscleBlock]
    bodies: dict[str, RigidBody]
    attachment_labels: dict[str, tuple[str, str]]  # reaction label -> (muscle, body)
    contact_terms: list = field(default_factory=list)
    region_id: np.ndarray | None = None
    contact_excluded_nodes: dict[str, int] = field(default_factory=dict)
    #: every bone of the case by its name, carrying its surface and its body's motion (several
    #: bones may ride on one body, e.g. a second surface fixed to the femur)
    bones: dict[str, RigidBody] = field(default_factory=dict)
    #: the contact pairs' slave nodes against their masters' closed surfaces: the independent
    #: penetration check of every kept state (femuscle.contact.overlap)
    overlap_checks: list = field(default_factory=list)


def _muscle_mesh(spec: KneeMuscleSpec, where: str) -> HexMesh:
    from femuscle.geometry.anatomy import builtin_muscle_mesh
    from femuscle.mesh.mapping import mesh_surface
    from femuscle.mesh.sets import add_rule_sets

    if spec.builtin:
        mesh = builtin_muscle_mesh(spec.builtin, spec.resolution)
    else:
        mesh = mesh_surface(spec.surface, elements=spec.elements, origin=np.array(spec.origin_m),
                            insertion=np.array(spec.insertion_m))
    try:
        add_rule_sets(mesh, element_rules=spec.element_sets, node_rules=spec.node_sets)
    except FemuscleError as exc:
        raise CaseError(f"{where}: sets: {exc}") from None
    return mesh


def _locate(mesh: HexMesh, uvw: np.ndarray, offset: int) -> EmbeddedLine:
    from femuscle.fem.hex8 import shape_functions_many
    from femuscle.fibres.locate import locate_template_points

    elem, xi = locate_template_points(mesh.template_uvw, mesh.cells, uvw)
    return EmbeddedLine(mesh.cells[elem] + offset, shape_functions_many(xi))


def _w_range(mesh: HexMesh, elements: np.ndarray) -> tuple[float, float]:
    w = mesh.template_uvw[np.unique(mesh.cells[elements]), 2]
    return float(w.min()), float(w.max())


def _lines(mesh: HexMesh, offset: int, n: int) -> tuple[dict[str, EmbeddedLine], list[str], list[str]]:
    """Centreline (u = v = 1/2) parts and aponeurosis lines (u = 1/2, mid-layer v) in template
    coordinates; tendon and belly ranges from the element sets' w extents (PHYSICS.md §7)."""
    es = mesh.element_sets
    eps = 1e-9

    def centre(w0: float, w1: float, k: int) -> np.ndarray:
        w = np.linspace(w0, w1, k)
        return np.column_stack([np.full(k, 0.5), np.full(k, 0.5), np.clip(w, eps, 1 - eps)])

    lines = {"mtu": _locate(mesh, centre(0.0, 1.0, n), offset)}
    w_pt = _w_range(mesh, es["proximal_tendon"])[1] if es.get("proximal_tendon") is not None and len(
        es["proximal_tendon"]) else 0.0
    w_dt = _w_range(mesh, es["distal_tendon"])[0] if es.get("distal_tendon") is not None and len(
        es["distal_tendon"]) else 1.0
    lines["belly"] = _locate(mesh, centre(w_pt, w_dt, n), offset)
    tendons, apos = [], []
    for name in sorted(es):
        if name.endswith("_tendon") and len(es[name]):
            w0, w1 = _w_range(mesh, es[name])
            lines[name] = _locate(mesh, centre(w0, w1, max(4, n // 4)), offset)
            tendons.append(name)
        elif name.endswith("_aponeurosis") and len(es[name]):
            w0, w1 = _w_range(mesh, es[name])
            v = mesh.template_uvw[np.unique(mesh.cells[es[name]]), 1]
            k = max(4, n // 3)
            pts = np.column_stack([np.full(k, 0.5), np.full(k, np.clip(0.5 * (v.min() + v.max()), eps, 1 - eps)),
                                   np.clip(np.linspace(w0, w1, k), eps, 1 - eps)])
            lines[name] = _locate(mesh, pts, offset)
            apos.append(name)
    return lines, apos, tendons


def _fibre_mesh(mesh: HexMesh, plane: str) -> HexMesh:
    """The mesh as the fibre template sees it: plane "vw" swaps the template's u and v,
    "vw_reversed" also reverses it (template u = 1 - mesh v)."""
    if plane == "uw":
        return mesh
    uvw = mesh.template_uvw[:, [1, 0, 2]].copy()
    if plane == "vw_reversed":
        uvw[:, 0] = 1.0 - uvw[:, 0]
    return HexMesh(nodes=mesh.nodes, cells=mesh.cells, template_uvw=np.ascontiguousarray(uvw),
                   node_sets=mesh.node_sets, element_sets=mesh.element_sets, face_sets=mesh.face_sets)


def _bone_surface(spec) -> tuple[np.ndarray, np.ndarray]:
    if spec.surface.startswith("builtin:"):
        from femuscle.geometry.anatomy import builtin_surface

        s = builtin_surface(spec.surface[8:])
    else:
        from femuscle.geometry.surface import load_surface

        s = load_surface(spec.surface)
    return np.asarray(s.vertices, dtype=np.float64), np.asarray(s.faces, dtype=np.int64)


def assemble_knee(case: KneeCase) -> KneeProblem:
    """Build everything a knee run needs; raises CaseError for inputs that only the built mesh can
    reject (unknown or empty attachment sets)."""
    from femuscle.contact import DeformableContact, QuadSurface, RigidContact, RigidTriSurface
    from femuscle.fibres.field import gauss_point_directions
    from femuscle.fibres.templates import load_template
    from femuscle.fibres.tracked import sample_fibres
    from femuscle.materials import BlemkerMuscle, make_material
    from femuscle.model import Model
    from femuscle.solve.problem import Dirichlet, Problem, Step

    path = case.path
    blocks: dict[str, MuscleBlock] = {}
    nodes, cells, uvw, fib = [], [], [], []
    mat_names: list[str] = []
    materials = {}
    mat_index: list[np.ndarray] = []
    region_id: list[np.ndarray] = []
    n_off = e_off = 0
    parallel = load_template("parallel")
    for spec in case.muscles:
        where = f"{path}: muscles.{spec.name}"
        mesh = _muscle_mesh(spec, where)
        template = load_template(spec.fibres.template, **spec.fibres.params)
        fmesh = _fibre_mesh(mesh, spec.fibres.plane)
        a0 = np.array(gauss_point_directions(fmesh, template), dtype=np.float64)
        # tendons and aponeuroses: collagen along the muscle's long axis (template w)
        sheet = np.union1d(mesh.element_sets.get("tendon", np.zeros(0, np.int64)),
                           mesh.element_sets.get("aponeurosis", np.zeros(0, np.int64))).astype(np.int64)
        if sheet.size:
            a0[sheet] = np.asarray(gauss_point_directions(mesh, parallel))[sheet]
        tracked = sample_fibres(fmesh, template, spec.fibres.tracked, spec.fibres.vertices)
        tracked = replace(tracked, connectivity=np.ascontiguousarray(tracked.connectivity + n_off),
                          elements=tracked.elements + e_off)
        lines, apos, tendons = _lines(mesh, n_off, case.output["centreline_vertices"])
        # materials per region
        rid = np.zeros(mesh.n_elements, dtype=np.int32)
        mi = np.zeros(mesh.n_elements, dtype=np.int64)
        for k, region in enumerate(REGIONS):
            ms = spec.materials[region]
            materials[ms.name] = make_material(ms.law, **ms.params)
            mat_names.append(ms.name)
            if region == "muscle":
                mi[:] = len(mat_names) - 1
            else:
                sel = mesh.element_sets.get(region, np.zeros(0, np.int64))
                mi[sel] = len(mat_names) - 1
                rid[sel] = k
        lam = float(spec.materials["muscle"].params.get("lambda_ofl", 1.0))
        blocks[spec.name] = MuscleBlock(spec.name, mesh, n_off, e_off, tracked, lines, apos, tendons, lam)
        nodes.append(mesh.nodes)
        cells.append(mesh.cells + n_off)
        uvw.append(mesh.template_uvw)
        fib.append(a0)
        mat_index.append(mi)
        region_id.append(rid)
        n_off += mesh.n_nodes
        e_off += mesh.n_elements

    node_sets, element_sets = {}, {}
    for b in blocks.values():
        for k, v in b.mesh.node_sets.items():
            node_sets[f"{b.name}.{k}"] = np.asarray(v, dtype=np.int64) + b.node_offset
        for k, v in b.mesh.element_sets.items():
            element_sets[f"{b.name}.{k}"] = np.asarray(v, dtype=np.int64) + b.element_offset
        element_sets[b.name] = b.elements
    mesh = HexMesh(nodes=np.vstack(nodes), cells=np.vstack(cells), template_uvw=np.vstack(uvw),
                   node_sets=node_sets, element_sets=element_sets, face_sets={})
    model = Model(mesh, materials, np.concatenate(mat_index), fibres=np.concatenate(fib),
                  formulation=case.formulation, volumetric_stabilisation=case.volumetric_stabilisation)

    # -- bodies and their motion ---------------------------------------------------------------
    hip = np.radians(case.knee.hip_flexion_deg)
    kin = KneeKinematics(hip)

    start = case.knee.start_deg

    def theta(t: float) -> float:
        return np.radians(knee_deg(t, start))

    def body_motion(name: str):
        if name == "pelvis":
            # the hip angle is reached during step 0 (t: 0 -> 1), then held
            return lambda t: KneeKinematics(hip * min(max(t, 0.0), 1.0)).motion("pelvis", 0.0)
        if name == "femur":
            return lambda t: (np.eye(3), np.zeros(3))
        return lambda t: kin.motion(name, theta(t), reference_theta=np.radians(start))

    bodies: dict[str, RigidBody] = {}
    for bname in ("femur", "patella", "tibia", "pelvis"):
        bodies[bname] = RigidBody(bname, motion=body_motion(bname))
    bone_of: dict[str, RigidBody] = {}
    for bs in case.bones:
        v, f = _bone_surface(bs)
        body = bodies[bs.body]
        if body.vertices is None:
            body.vertices, body.triangles = v, f
        bone_of[bs.name] = RigidBody(bs.name, v, f, motion=body.motion)

    # -- attachments -> prescribed displacements ---------------------------------------------
    dirichlet, labels = [], {}
    for i, a in enumerate(case.attachments):
        b = blocks[a.muscle]
        sets = b.mesh.node_sets
        if a.set not in sets:
            raise CaseError(f"{path}: attachments[{i}].set: muscle {a.muscle!r} has no node set {a.set!r}"
                            f"{_suggest(a.set, sets)}; sets: {', '.join(sorted(sets))}")
        local = np.asarray(sets[a.set], dtype=np.int64)
        if local.size == 0:
            raise CaseError(f"{path}: attachments[{i}].set: node set {a.set!r} of muscle {a.muscle!r} is empty")
        g = local + b.node_offset
        label = f"{a.muscle}.{a.set}"
        bodies[a.body].attach(label, g, mesh.nodes[g])
        dirichlet.append(Dirichlet(g, "xyz", bodies[a.body].displacement_fn(label), name=label))
        labels[label] = (a.muscle, a.body)

    # -- contact -----------------------------------------------------------------------------
    K = np.array([getattr(m, "bulk_modulus", 0.0) for m in model.materials])[model.mat_of_elem]
    mu = np.array([getattr(m, "G1", getattr(m, "mu", 0.0)) for m in model.materials])[model.mat_of_elem]
    terms = []
    excluded: dict[str, int] = {}
    x0 = mesh.nodes
    for i, c in enumerate(case.contact):
        label = f"{c.slave}/{c.master}"
        whole = QuadSurface.from_mesh(mesh, None, elements=blocks[c.slave].elements, name=c.slave)
        slave = _without_regions(whole, blocks[c.slave], c.exclude_regions, f"{path}: contact[{i}]",
                                 c.exclude_w_range)
        try:
            if c.kind == "rigid":
                bone = bone_of[c.master]
                surf = RigidTriSurface(bone.vertices, bone.triangles, motion=bone.motion, name=c.master)

                def make(nodes=None):
                    return RigidContact(slave, surf, bulk_modulus=K, shear_modulus=mu, nodes=nodes,
                                        penalty_scale=c.penalty_scale, search_radius=c.search_radius_m,
                                        al_tolerance=c.al_tolerance_m, name=label)
                term, bad = _without_initial_overlap(
                    lambda bad: make(np.setdiff1d(slave.nodes, bad) if bad.size else None), x0, c.exclude_initial_overlap)
            else:
                # exclude_regions thins the slave side only: the master keeps all its facets, so
                # that slave nodes sliding over the master's excluded region stay in contact
                master = QuadSurface.from_mesh(mesh, None, elements=blocks[c.master].elements, name=c.master)
                # ... and with keep_border_facets the slave muscle, as the second pass's master,
                # loses only the excluded elements' own facets: those of the elements next to an
                # excluded region touch its nodes (so are not in the slave surface) but bound
                # the muscle all the same, and the other muscle must not sink into them
                body = (_without_elements(whole, blocks[c.slave], c.exclude_regions, f"{path}: contact[{i}]",
                                          c.exclude_w_range) if c.keep_border_facets else slave)

                def make(s_, m_, b_):
                    return DeformableContact(s_, m_, two_pass=c.two_pass, bulk_modulus=K, shear_modulus=mu,
                                             penalty_scale=c.penalty_scale, search_radius=c.search_radius_m,
                                             al_tolerance=c.al_tolerance_m, smooth_master=c.smooth_master,
                                             smoothing_radius=c.smoothing_radius_m, second_master=b_,
                                             boundary_cut=c.boundary_cut_m, normal_max_updates=c.frame_refreshes,
                                             smoothing_radius_max=c.smoothing_radius_max_m, name=label)
                term, bad = _without_initial_overlap(
                    lambda bad: make(_drop_nodes(slave, bad), _drop_nodes(master, bad), _drop_nodes(body, bad))
                    if bad.size else make(slave, master, body), x0, c.exclude_initial_overlap)
        except (ParameterError,) as exc:
            raise CaseError(f"{path}: contact[{i}]: {exc}") from None
        excluded[label] = int(bad.size)
        terms.append(term)
    attached = np.unique(np.concatenate([d.nodes for d in dirichlet])) if dirichlet else np.zeros(0, np.int64)
    checks = _overlap_checks(case, blocks, mesh, terms, bone_of, attached)
    contact_terms = list(terms)
    if case.volume_tolerance is not None:
        # after the contact terms: with al_update "first" the volume multipliers update once
        # the contact has settled at a converged state
        from femuscle.solve.volume import VolumeConstraint

        terms.append(VolumeConstraint(model, case.volume_tolerance, case.volume_max_updates,
                                      case.volume_anderson_depth))

    a_val = case.activation
    F = case.matrix_continuation
    if F > 1.0:
        # continuation in the matrix stiffness during step 0: activation ramps over t in [0, 1/2]
        # with the muscles' G1, G2 x F (a slack belly at a ~ 0 has almost no lateral stiffness
        # otherwise), then G1, G2 relax geometrically to their values over t in [1/2, 1] with
        # the activation held; from t = 1 on (the reported activated 0 deg state) they are the
        # case's own
        base = model.params.copy()
        muscle_rows = np.array([isinstance(m, BlemkerMuscle) for m in model.materials])

        def activation(t: float) -> float:
            return a_val * min(max(2.0 * t, 0.0), 1.0)

        def material_params(t: float) -> np.ndarray:
            s = min(max(2.0 * t - 1.0, 0.0), 1.0)
            p = base.copy()
            p[muscle_rows, 0:2] *= F ** (1.0 - s)  # G1, G2 are the first two Blemker parameters
            return p
    else:
        def activation(t: float) -> float:
            return a_val * min(max(t, 0.0), 1.0)

        material_params = None
    problem = Problem(model, dirichlet=dirichlet, activation=activation, terms=terms,
                      material_params=material_params)
    k = case.knee
    steps = [Step(1.0, dt=1.0 / case.ramp_increments, dt_min=1e-3 / case.ramp_increments,
                  dt_max=1.0 / case.ramp_increments, name="activation",
                  stabilisation=case.ramp_stabilisation),
             Step(1.0 + k.end_deg - k.start_deg, dt=k.step_deg, dt_min=k.min_step_deg, dt_max=k.max_step_deg, name="flexion")]
    return KneeProblem(case, model, problem, steps, mesh, blocks, bodies, labels, contact_terms,
                       np.concatenate(region_id), excluded, bone_of, checks)


def _overlap_checks(case, blocks, mesh: HexMesh, terms, bone_of, attached: np.ndarray) -> list:
    """Per contact pair: its slave nodes and the closed surface of the body they press on (the
    other muscle's whole boundary, or the bone), and for muscle pairs also the other way round,
    for the geometric penetration check. Every muscle and bone without a contact pair between
    them is checked as well (label "<muscle>/<bone> (no contact)"): the muscle's surface nodes,
    but those of any attachment (``attached``: they follow their bone rigidly, and an insertion
    may sit inside its bone by construction), against the bone -- nothing else would notice a
    tendon that passes into the patella."""
    out = []
    paired = {(c.slave, c.master) for c in case.contact if c.kind == "rigid"}
    for m, block in blocks.items():
        surface_nodes = np.setdiff1d(np.unique(boundary_triangles(mesh, block.elements)), attached)
        for bone, body in bone_of.items():
            if (m, bone) not in paired:
                out.append(PairOverlap(f"{m}/{bone} (no contact)", surface_nodes, body.triangles, bone=bone))
    for c, term in zip(case.contact, terms):
        label = f"{c.slave}/{c.master}"
        if c.kind == "rigid":
            out.append(PairOverlap(label, term.passes[0].slave, bone_of[c.master].triangles, bone=c.master))
            continue
        # both ways, whether the pair has one pass or two: the slaves in the master muscle, and
        # the master's surface nodes in the slave muscle without its excluded regions (where two
        # tendons merge they are one body, not two in contact)
        slave_body = np.setdiff1d(blocks[c.slave].elements,
                                  _excluded_elements(blocks[c.slave], c.exclude_regions, label, c.exclude_w_range))
        out.append(PairOverlap(label, term.passes[0].slave, boundary_triangles(mesh, blocks[c.master].elements),
                               term=term, pass_index=0))
        out.append(PairOverlap(label, term.sides[0][1].nodes, boundary_triangles(mesh, slave_body),
                               term=term, pass_index=1 if c.two_pass else None))
    return out


def _without_initial_overlap(make, x0, exclude: bool):
    """Build a contact term with ``make(excluded_nodes)`` and, when ``exclude``, leave out the
    nodes that already penetrate in the reference state; dropping some exposes the ones behind
    them, so repeat until nothing overlaps. Returns (term, excluded nodes)."""
    bad = np.zeros(0, np.int64)
    term = make(bad)
    for _ in range(20 if exclude else 0):
        new = _initial_overlap(term, x0)
        if not new.size:
            break
        bad = np.union1d(bad, new)
        term = make(bad)
    return term, bad


def _initial_overlap(term, x0: np.ndarray, tol: float = 1e-4) -> np.ndarray:
    """Nodes that already penetrate the other body by more than ``tol`` (m) in the meshed
    reference. Where the built-in RF and VI quadriceps-tendon ends overlap they merge into one
    tendon in reality; those nodes are left out of the contact pair (counted in summary.json)."""
    term.begin_step(x0, 0.0)
    term.evaluate(x0, 0.0)
    g = np.asarray(term.point_data(x0)["contact_gap"])
    return np.flatnonzero(np.nan_to_num(g, nan=1.0) < -tol)


def _excluded_facets(surface, block: "MuscleBlock", regions: tuple[str, ...], where: str,
                     w_range: tuple[float, float] = (0.0, 1.0)) -> np.ndarray:
    """Mask (F,) of the surface's facets that belong to the block's excluded elements (those of
    :func:`_excluded_elements`)."""
    return np.isin(surface.elements, _excluded_elements(block, regions, where, w_range))


def _without_regions(surface, block: "MuscleBlock", regions: tuple[str, ...], where: str,
                     w_range: tuple[float, float] = (0.0, 1.0)):
    """The surface without the facets of the block's elements in the named element sets whose
    centroid's template w lies in ``w_range`` (and without the nodes those facets carry, so that
    no node of an excluded region is a slave)."""
    cut = _excluded_facets(surface, block, regions, where, w_range)
    return _drop_nodes(surface, np.unique(surface.faces[cut])) if cut.any() else surface


def _without_elements(surface, block: "MuscleBlock", regions: tuple[str, ...], where: str,
                      w_range: tuple[float, float] = (0.0, 1.0)):
    """The surface without the facets of the excluded elements themselves: the boundary of the
    rest of the muscle, whose facets next to an excluded region keep the region's nodes as
    vertices."""
    return surface.subset(~_excluded_facets(surface, block, regions, where, w_range))


def _excluded_elements(block: "MuscleBlock", regions: tuple[str, ...], where: str,
                       w_range: tuple[float, float] = (0.0, 1.0)) -> np.ndarray:
    """Global ids of the block's elements in the named element sets whose centroid's template w
    lies in ``w_range`` (a contact pair's ``exclude_regions``)."""
    sets = block.mesh.element_sets
    drop = [np.zeros(0, dtype=np.int64)]
    for r in regions:
        if r not in sets:
            raise CaseError(f"{where}.exclude_regions: muscle {block.name!r} has no element set {r!r}"
                            f"{_suggest(r, sets)}; sets: {', '.join(sorted(sets))}")
        el = np.asarray(sets[r], dtype=np.int64)
        w = block.mesh.template_uvw[block.mesh.cells[el]][:, :, 2].mean(axis=1)
        drop.append(el[(w >= w_range[0]) & (w <= w_range[1])] + block.element_offset)
    return np.concatenate(drop)


def _drop_nodes(surface, nodes: np.ndarray):
    """The surface without the facets that touch ``nodes``."""
    keep = ~np.isin(surface.faces, nodes).any(axis=1)
    if not keep.any():
        raise CaseError(f"contact surface {surface.name!r}: every facet overlaps the other body initially")
    return surface.subset(keep)
