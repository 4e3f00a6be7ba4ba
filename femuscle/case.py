"""Case files (TOML) -> validated, frozen objects.

Every error names the file, the key path and what was expected; unknown keys are errors with a
"did you mean". This module knows the *generic* problem layout (mesh, materials, regions,
fibres, boundary conditions, activation, steps, solver, output); the knee-flexion cases extend
it with muscles, bones and contact.

Example (a block of muscle pulled 10 %)::

    [mesh]
    kind = "box"
    elements = [4, 4, 8]
    lengths_m = [0.01, 0.01, 0.02]

    [materials.muscle]
    law = "blemker_muscle"

    [fibres]
    direction = [0.0, 0.0, 1.0]

    [[boundary]]
    nodes = "zmin"
    components = "xyz"

    [[boundary]]
    nodes = "zmax"
    components = "z"
    displacement_m = 0.002
    ramp = [1.0, 2.0]          # linear from 0 at load 1 to the value at load 2

    [activation]
    value = 0.2
    ramp = [0.0, 1.0]

    [[steps]]
    end = 1.0
    dt = 0.5

    [[steps]]
    end = 2.0
    dt = 0.25
"""

from __future__ import annotations

import difflib
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from femuscle.errors import CaseError, ParameterError


class _Reader:
    """Typed access to a TOML table with key-path error messages."""

    def __init__(self, path: str, data: dict, where: str = "") -> None:
        self.path = path
        self.data = data
        self.where = where
        self.used: set[str] = set()

    def key(self, k: str) -> str:
        return f"{self.where}.{k}" if self.where else k

    def fail(self, k: str | None, msg: str) -> CaseError:
        at = self.key(k) if k else (self.where or "(top level)")
        return CaseError(f"{self.path}: {at}: {msg}")

    def get(self, k: str, kind, default: Any = ..., choices=None):
        self.used.add(k)
        if k not in self.data:
            if default is ...:
                raise self.fail(k, f"missing (expected {_kind_name(kind)})")
            return default
        v = self.data[k]
        if kind is float and isinstance(v, int) and not isinstance(v, bool):
            v = float(v)
        if not isinstance(v, kind) or (kind in (int, float) and isinstance(v, bool)):
            raise self.fail(k, f"expected {_kind_name(kind)}, got {v!r}")
        if choices is not None and v not in choices:
            raise self.fail(k, f"expected one of {sorted(choices)}, got {v!r}{_suggest(str(v), choices)}")
        return v

    def floats(self, k: str, n: int | None = None, default: Any = ...):
        v = self.get(k, (list, int, float), default)
        if v is default and default is not ...:
            return v
        vals = v if isinstance(v, list) else [v]
        try:
            out = [float(x) for x in vals if not isinstance(x, bool)]
        except (TypeError, ValueError):
            raise self.fail(k, f"expected numbers, got {v!r}") from None
        if len(out) != len(vals) or (n is not None and isinstance(v, list) and len(out) != n):
            raise self.fail(k, f"expected {n if n else 'a list of'} numbers, got {v!r}")
        return out

    def table(self, k: str, default: Any = ...) -> "_Reader | None":
        v = self.get(k, dict, default)
        if v is None:
            return None
        return _Reader(self.path, v, self.key(k))

    def tables(self, k: str) -> list["_Reader"]:
        v = self.get(k, list, [])
        out = []
        for i, item in enumerate(v):
            if not isinstance(item, dict):
                raise self.fail(k, f"item {i}: expected a table")
            out.append(_Reader(self.path, item, f"{self.key(k)}[{i}]"))
        return out

    def finish(self) -> None:
        for k in self.data:
            if k not in self.used:
                raise self.fail(k, f"unknown key{_suggest(k, self.used | set(self.known_extra))}")

    known_extra: tuple[str, ...] = ()


def _kind_name(kind) -> str:
    if isinstance(kind, tuple):
        return " or ".join(_kind_name(k) for k in kind)
    return {float: "a number", int: "an integer", str: "a string", dict: "a table", list: "a list",
            bool: "true or false"}.get(kind, str(kind))


def _suggest(word: str, options) -> str:
    m = difflib.get_close_matches(word, [str(o) for o in options], n=1)
    return f" (did you mean {m[0]!r}?)" if m else ""


# -- the objects ---------------------------------------------------------------------------
@dataclass(frozen=True)
class MeshSpec:
    kind: str  # "box"
    elements: tuple[int, int, int]
    lengths_m: tuple[float, float, float]


@dataclass(frozen=True)
class MaterialSpec:
    name: str
    law: str
    params: dict[str, float]


@dataclass(frozen=True)
class BoundarySpec:
    nodes: str
    components: str
    displacement_m: tuple[float, ...]
    ramp: tuple[float, float] | None


@dataclass(frozen=True)
class StepSpec:
    end: float
    dt: float | None
    dt_min: float | None
    dt_max: float | None


@dataclass(frozen=True)
class Case:
    path: str
    mesh: MeshSpec
    materials: tuple[MaterialSpec, ...]
    regions: dict[str, str]
    fibre_direction: tuple[float, float, float]
    boundary: tuple[BoundarySpec, ...]
    activation: float
    activation_ramp: tuple[float, float] | None
    steps: tuple[StepSpec, ...]
    solver: dict[str, Any]
    formulation: str = "q1p0"
    raw: dict = field(default_factory=dict, compare=False, repr=False)
    #: ``volume_tolerance``: max |theta - 1| per element held by augmented-Lagrangian volume
    #: multipliers (femuscle.solve.volume); None: off
    volume_tolerance: float | None = None
    volume_max_updates: int = 20
    volume_anderson_depth: int = 1


SOLVER_KEYS = {"rtol": float, "etol": float, "dtol": float, "atol": float, "max_iter": int,
               "line_search": bool, "max_cutbacks": int, "opt_iter": int, "growth": float,
               "predictor": bool, "linear_solver": str, "stabilisation": float,
               "stabilise_after": int, "stabilise_about": str, "relax_at_step_end": bool,
               "relax_holds": int, "ls_energy": bool, "inertia_correction": bool,
               "inertia_delta0": float, "al_update": str, "inertia_skip_unshifted": bool,
               "shift_retries": int, "linear_threads": int}


def _read_solver(top: "_Reader") -> dict:
    """The optional [solver] table: known keys of the right types, values the solver accepts."""
    solver: dict = {}
    sr = top.table("solver", None)
    if sr is not None:
        for k in sr.data:
            if k not in SOLVER_KEYS:
                raise sr.fail(k, f"unknown solver setting{_suggest(k, SOLVER_KEYS)}")
            solver[k] = sr.get(k, SOLVER_KEYS[k])
        _check_solver(sr, solver)
    return solver


def _read_volume(top: "_Reader", formulation: str) -> tuple[float | None, int, int]:
    """The optional top-level ``volume_tolerance`` (max |theta - 1| per element, a fraction),
    ``volume_max_updates`` (multiplier updates per increment) and ``volume_anderson_depth`` (the
    updates the Anderson mixing remembers; 0: plain Uzawa) of femuscle.solve.volume."""
    tol = top.get("volume_tolerance", float, None)
    n = top.get("volume_max_updates", int, 20)
    depth = top.get("volume_anderson_depth", int, 1)
    if depth < 0:
        raise top.fail("volume_anderson_depth", f"expected an integer >= 0 (0: plain Uzawa updates), got {depth}")
    if tol is not None and not 0.0 < tol < 0.5:
        raise top.fail("volume_tolerance", f"expected a fraction in (0, 0.5) (0.01 is 1 %), got {tol}")
    if n < 1:
        raise top.fail("volume_max_updates", f"expected an integer >= 1, got {n}")
    for k in ("volume_max_updates", "volume_anderson_depth"):
        if k in top.data and tol is None:
            raise top.fail(k, "needs volume_tolerance")
    if tol is not None and formulation != "q1p0":
        raise top.fail("volume_tolerance", f"needs formulation 'q1p0' (its element dilatation), not {formulation!r}")
    return tol, n, depth


def _check_solver(reader: "_Reader", solver: dict) -> None:
    """Values the solver itself refuses (e.g. a negative stabilisation) fail at load, naming the key."""
    from femuscle.errors import ParameterError
    from femuscle.solve.newton import SolverSettings

    try:
        SolverSettings(**solver)
    except ParameterError as exc:
        key = next((k for k in sorted(solver, key=len, reverse=True) if k in str(exc)), None)
        raise reader.fail(key, str(exc)) from None


def load_case(path: str | os.PathLike) -> "Case | KneeCase":
    """Read and validate a case file; raises CaseError naming file, key path and expectation.

    A file with a ``[knee]`` or ``[muscles]`` table is a knee-flexion case (:class:`KneeCase`, see
    :func:`parse_knee_case`); any other is a generic box problem (:class:`Case`)."""
    path = str(path)
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        raise CaseError(f"{path}: no such case file") from None
    except tomllib.TOMLDecodeError as exc:
        raise CaseError(f"{path}: not valid TOML: {exc}") from None
    if "knee" in data or "muscles" in data:
        return parse_knee_case(data, path)
    return parse_case(data, path)


def parse_case(data: dict, path: str = "<case>") -> Case:
    from femuscle.materials import MATERIALS

    top = _Reader(path, data)
    formulation = top.get("formulation", str, "q1p0", choices={"q1p0", "full", "q2p1"})
    m = top.table("mesh")
    kind = m.get("kind", str, "box", choices={"box"})
    el = m.get("elements", list)
    if len(el) != 3 or not all(isinstance(x, int) and not isinstance(x, bool) and x >= 1 for x in el):
        raise m.fail("elements", f"expected three integers >= 1, got {el!r}")
    if formulation == "q2p1" and any(x % 2 for x in el):
        raise m.fail("elements", f"formulation q2p1 groups 2 x 2 x 2 cells into one element: expected even counts, got {el!r}")
    lengths = m.floats("lengths_m", 3)
    if len(lengths) != 3 or min(lengths) <= 0:
        raise m.fail("lengths_m", f"expected three positive lengths in m, got {lengths!r}")
    m.finish()
    mesh = MeshSpec(kind, tuple(el), tuple(lengths))

    mats_r = top.table("materials")
    materials = []
    for name in mats_r.data:
        mr = mats_r.table(name)
        law = mr.get("law", str, choices=set(MATERIALS))
        cls = MATERIALS[law]
        allowed = set(cls.parameter_names())
        params = {}
        for k, v in mr.data.items():
            if k == "law":
                continue
            if k not in allowed:
                raise mr.fail(k, f"not a parameter of {law}{_suggest(k, allowed)}; parameters: {sorted(allowed)}")
            params[k] = mr.floats(k, None)[0]
        try:
            cls(**params)
        except ParameterError as exc:
            raise mr.fail(None, str(exc)) from None
        materials.append(MaterialSpec(name, law, params))
    if not materials:
        raise top.fail("materials", "define at least one material")

    regions_r = top.table("regions", None)
    regions = {}
    if regions_r is not None:
        for k in regions_r.data:
            regions[k] = regions_r.get(k, str, choices={mm.name for mm in materials})
    fib = top.table("fibres", None)
    direction = (0.0, 0.0, 1.0)
    if fib is not None:
        direction = tuple(fib.floats("direction", 3, [0.0, 0.0, 1.0]))
        if sum(x * x for x in direction) < 1e-24:
            raise fib.fail("direction", "must not be the zero vector")
        fib.finish()

    bcs = []
    for b in top.tables("boundary"):
        nodes = b.get("nodes", str)
        comps = b.get("components", str, "xyz")
        if not comps or set(comps) - set("xyz") or len(set(comps)) != len(comps):
            raise b.fail("components", f"expected distinct letters from 'xyz', got {comps!r}")
        disp = b.floats("displacement_m", None, [0.0])
        if len(disp) not in (1, len(comps)):
            raise b.fail("displacement_m", f"expected 1 or {len(comps)} values, got {len(disp)}")
        ramp = b.floats("ramp", 2, None)
        if ramp is not None and not ramp[1] > ramp[0]:
            raise b.fail("ramp", f"expected [start, end] with end > start, got {ramp}")
        b.finish()
        bcs.append(BoundarySpec(nodes, comps, tuple(disp), tuple(ramp) if ramp else None))

    act_r = top.table("activation", None)
    activation, act_ramp = 0.0, None
    if act_r is not None:
        activation = act_r.get("value", float, 0.0)
        if not 0.0 <= activation <= 1.0:
            raise act_r.fail("value", f"activation must be in [0, 1], got {activation}")
        r = act_r.floats("ramp", 2, None)
        act_ramp = tuple(r) if r else None
        act_r.finish()

    steps = []
    last = 0.0
    for s in top.tables("steps"):
        end = s.get("end", float)
        if end <= last:
            raise s.fail("end", f"steps must end at increasing load values; {end} follows {last}")
        dt = s.get("dt", float, None)
        dt_min = s.get("dt_min", float, None)
        dt_max = s.get("dt_max", float, None)
        for k, v in (("dt", dt), ("dt_min", dt_min), ("dt_max", dt_max)):
            if v is not None and v <= 0:
                raise s.fail(k, f"must be positive, got {v}")
        s.finish()
        steps.append(StepSpec(end, dt, dt_min, dt_max))
        last = end
    if not steps:
        raise top.fail("steps", "define at least one [[steps]] table")

    solver = _read_solver(top)
    vol_tol, vol_n, vol_depth = _read_volume(top, formulation)
    top.finish()
    return Case(path=path, mesh=mesh, materials=tuple(materials), regions=regions, fibre_direction=direction,
                boundary=tuple(bcs), activation=activation, activation_ramp=act_ramp, steps=tuple(steps),
                solver=solver, formulation=formulation, raw=data, volume_tolerance=vol_tol,
                volume_max_updates=vol_n, volume_anderson_depth=vol_depth)


def _ramp_fn(value, ramp):
    import numpy as np

    v = np.asarray(value, dtype=np.float64)
    if ramp is None:
        return lambda t: v
    t0, t1 = ramp
    return lambda t: v * min(max((t - t0) / (t1 - t0), 0.0), 1.0)


def build_problem(case: "Case | KneeCase"):
    """Model, Problem and steps for a case (a knee case is assembled by :mod:`femuscle.knee`)."""
    if isinstance(case, KneeCase):
        from femuscle.knee.assemble import assemble_knee

        kp = assemble_knee(case)
        return kp.model, kp.problem, kp.steps
    from femuscle.materials import make_material
    from femuscle.mesh.box import box_mesh
    from femuscle.model import Model
    from femuscle.solve.problem import Dirichlet, Problem, Step

    mesh = box_mesh(*case.mesh.elements, case.mesh.lengths_m)
    mats = {m.name: make_material(m.law, **m.params) for m in case.materials}
    for set_name in case.regions:
        if set_name not in mesh.element_sets:
            raise CaseError(f"{case.path}: regions.{set_name}: no such element set; sets: {sorted(mesh.element_sets)}")
    element_material = dict(case.regions) if case.regions else None
    macro = None
    if case.formulation == "q2p1":
        from femuscle.fem.hex27 import box_groups

        macro = box_groups(*case.mesh.elements)
    model = Model(mesh, mats, element_material, fibres=case.fibre_direction, formulation=case.formulation,
                  macro_elements=macro)
    dirichlet = []
    for i, b in enumerate(case.boundary):
        if b.nodes not in mesh.node_sets:
            raise CaseError(f"{case.path}: boundary[{i}].nodes: no node set {b.nodes!r}{_suggest(b.nodes, mesh.node_sets)}; "
                            f"sets: {sorted(mesh.node_sets)}")
        dirichlet.append(Dirichlet(b.nodes, b.components, _ramp_fn(b.displacement_m, b.ramp), name=b.nodes))
    act = _ramp_fn(case.activation, case.activation_ramp)
    terms = []
    if case.volume_tolerance is not None:
        from femuscle.solve.volume import VolumeConstraint

        terms.append(VolumeConstraint(model, case.volume_tolerance, case.volume_max_updates,
                                      case.volume_anderson_depth))
    problem = Problem(model, dirichlet=dirichlet, activation=lambda t: float(act(t)), terms=terms)
    steps = [Step(s.end, dt=s.dt, dt_min=s.dt_min, dt_max=s.dt_max) for s in case.steps]
    return model, problem, steps


# == knee-flexion cases =======================================================================
# A knee case (seed 002: 0 -> 100 deg knee flexion at 20 % activation) names its muscles, bones,
# attachments and contact pairs. Example (see cases/rectus_femoris.toml for a full one):
#
#     [knee]
#     start_deg = 0.0
#     end_deg = 100.0
#     step_deg = 5.0
#     max_step_deg = 10.0
#     hip_flexion_deg = 0.0
#
#     [activation]
#     value = 0.2
#     ramp_increments = 4          # step 0: activation 0 -> value with the geometry held
#     matrix_continuation = 1.0    # > 1: muscle G1, G2 start that many times stiffer in step 0
#     ramp_stabilisation = 0.0     # zeta of step 0 (absent: [solver] stabilisation; 0: none)
#
#     [muscles.rectus_femoris]
#     builtin = "rectus_femoris"   # or surface = "my_rf.stl" with origin_m, insertion_m, elements
#     resolution = 0.5
#     [muscles.rectus_femoris.fibres]
#     template = "bipennate"
#     plane = "vw"                 # the template's (u, w) plane is the mesh's (v, w) plane
#     params = { angle_deg = 15.0, aspect = 6.0 }
#     tracked = [5, 3]
#     [muscles.rectus_femoris.materials.muscle]
#     law = "blemker_muscle"
#     lambda_ofl = 1.2
#
#     [bones.femur]
#     surface = "builtin:femur"
#     body = "femur"
#
#     [[attachments]]
#     muscle = "rectus_femoris"
#     set = "origin"
#     body = "pelvis"
#
#     [[contact]]
#     slave = "rectus_femoris"
#     master = "femur"

KNEE_BODIES = ("femur", "patella", "tibia", "pelvis")
MUSCLE_REGIONS = ("muscle", "aponeurosis", "tendon")
DEFAULT_REGION_LAW = {"muscle": "blemker_muscle", "aponeurosis": "blemker_tendon", "tendon": "blemker_tendon"}


@dataclass(frozen=True)
class KneeMotionSpec:
    start_deg: float
    end_deg: float
    step_deg: float
    max_step_deg: float
    min_step_deg: float
    hip_flexion_deg: float


@dataclass(frozen=True)
class FibreSpec:
    template: str
    params: dict[str, float]
    plane: str  # "uw", "vw" or "vw_reversed"
    tracked: tuple[int, int]
    vertices: int


@dataclass(frozen=True)
class KneeMuscleSpec:
    name: str
    builtin: str | None
    surface: str | None
    resolution: float
    elements: tuple[int, int, int] | None
    origin_m: tuple[float, float, float] | None
    insertion_m: tuple[float, float, float] | None
    element_sets: dict[str, str]
    node_sets: dict[str, str]
    fibres: FibreSpec
    materials: dict[str, MaterialSpec]  # region -> material


@dataclass(frozen=True)
class BoneSpec:
    name: str
    surface: str  # "builtin:NAME" or a file path
    body: str


@dataclass(frozen=True)
class AttachmentSpec:
    muscle: str
    set: str
    body: str


@dataclass(frozen=True)
class ContactSpec:
    slave: str
    master: str
    kind: str  # "rigid" (muscle on bone) or "deformable" (muscle on muscle)
    penalty_scale: float
    al_tolerance_m: float | None
    search_radius_m: float | None
    two_pass: bool
    exclude_initial_overlap: bool = True
    #: element sets of the slave muscle (e.g. "tendon") whose boundary nodes are not slaves and
    #: whose facets are not masters of the second pass: where two muscles' tendons merge into one
    #: (the quadriceps tendon) they are not two bodies in contact; the master keeps every facet
    exclude_regions: tuple[str, ...] = ()
    #: only the elements of ``exclude_regions`` whose centroid's template coordinate w (0 at the
    #: muscle's origin end, 1 at its insertion end) lies in [lo, hi] are excluded, e.g. the last
    #: part of a tendon near the attachment where two tendons merge
    exclude_w_range: tuple[float, float] = (0.0, 1.0)
    #: muscle-muscle only: the master seen as the smooth vertex blend instead of its facets
    #: (femuscle.contact.term.DeformableContact smooth_master), with tangential radius (m)
    smooth_master: bool = False
    smoothing_radius_m: float | None = None
    #: with ``exclude_regions`` and two passes: the slave muscle, as the second pass's master,
    #: keeps the facets of the elements that border an excluded region (they carry its nodes, so
    #: they are no slave facets), and the master muscle's nodes cannot sink into that border
    #: (femuscle.contact.term.DeformableContact second_master; docs/knee_notebook.md)
    keep_border_facets: bool = False
    #: smooth_master only: where the master has an open boundary (e.g. the hole exclude_regions
    #: leaves), its vertex quadrics end this far (m) past it (default: no cut;
    #: femuscle.contact.term.DeformableContact boundary_cut; docs/knee_notebook.md)
    boundary_cut_m: float | None = None
    #: smooth_master only: refreshes of the master's frames after convergence per step at most
    #: (femuscle.contact.term.DeformableContact normal_max_updates; default 3)
    frame_refreshes: int = 3
    #: smooth_master only: each master vertex's radius grows with its facets (0.8 x its longest
    #: adjacent facet diagonal, at least smoothing_radius_m) up to this (m); default: one radius
    #: (femuscle.contact.term.DeformableContact smoothing_radius_max; docs/knee.md)
    smoothing_radius_max_m: float | None = None


@dataclass(frozen=True)
class KneeCase:
    path: str
    knee: KneeMotionSpec
    activation: float
    ramp_increments: int
    muscles: tuple[KneeMuscleSpec, ...]
    bones: tuple[BoneSpec, ...]
    attachments: tuple[AttachmentSpec, ...]
    contact: tuple[ContactSpec, ...]
    solver: dict[str, Any]
    formulation: str
    volumetric_stabilisation: float
    threads: int | None
    output: dict[str, Any]
    notes: str = ""
    raw: dict = field(default_factory=dict, compare=False, repr=False)
    #: [activation] matrix_continuation: 1 = off; F > 1: during step 0 the muscles' G1, G2 start
    #: F times larger while the activation ramps (first half of step 0) and relax geometrically to
    #: their values over its second half, activation held (see femuscle.knee.assemble)
    matrix_continuation: float = 1.0
    #: [activation] ramp_stabilisation: viscous stabilisation zeta of step 0 (None, the key
    #: absent: the solver's own ``stabilisation``, as every step; 0: no damping in step 0 even
    #: where the flexion is damped); its end state is relaxed
    ramp_stabilisation: float | None = None
    #: ``volume_tolerance`` (max |theta - 1| per element, held by augmented-Lagrangian volume
    #: multipliers, femuscle.solve.volume; None: off), ``volume_max_updates`` (per increment)
    #: and ``volume_anderson_depth`` (0: plain Uzawa updates)
    volume_tolerance: float | None = None
    volume_max_updates: int = 20
    volume_anderson_depth: int = 1

    @property
    def ramp_zeta(self) -> float:
        """The stabilisation zeta step 0 runs with: ``ramp_stabilisation``, or the solver's when absent."""
        if self.ramp_stabilisation is None:
            return float(self.solver.get("stabilisation", 0.0))
        return float(self.ramp_stabilisation)

    def muscle(self, name: str) -> KneeMuscleSpec:
        return next(m for m in self.muscles if m.name == name)


def _positive_int(r: _Reader, k: str, default: Any = ...) -> int:
    v = r.get(k, int, default)
    if v is not default and v < 1:
        raise r.fail(k, f"expected an integer >= 1, got {v}")
    return v


def _material(r: _Reader, region: str, muscle: str) -> MaterialSpec:
    from femuscle.materials import MATERIALS

    law = r.get("law", str, DEFAULT_REGION_LAW[region], choices=set(MATERIALS))
    allowed = set(MATERIALS[law].parameter_names())
    params = {}
    for k in r.data:
        if k == "law":
            continue
        if k not in allowed:
            raise r.fail(k, f"not a parameter of {law}{_suggest(k, allowed)}; parameters: {sorted(allowed)}")
        params[k] = r.floats(k, None)[0]
    try:
        MATERIALS[law](**params)
    except (ParameterError, TypeError) as exc:
        raise r.fail(None, str(exc)) from None
    return MaterialSpec(f"{muscle}.{region}", law, params)


def _file(r: _Reader, k: str, value: str) -> str:
    """A file named in the case, relative to the case file's folder; must exist."""
    p = Path(value)
    if not p.is_absolute():
        p = Path(r.path).resolve().parent / p
    if not p.is_file():
        raise r.fail(k, f"file {value!r} does not exist (looked for {p})")
    return str(p)


def _fibres(r: _Reader) -> FibreSpec:
    from femuscle.errors import TemplateError
    from femuscle.fibres.templates import available_templates, load_template

    name = r.get("template", str)
    if name.endswith(".toml") or "/" in name:
        name = _file(r, "template", name)
    elif name not in available_templates():
        raise r.fail("template", f"unknown fibre template {name!r}{_suggest(name, available_templates())}; "
                                 f"built-in: {', '.join(available_templates())}")
    pr = r.table("params", {})
    params = {k: pr.floats(k, None)[0] for k in pr.data}
    try:
        load_template(name, **params)
    except TemplateError as exc:
        raise r.fail("params", str(exc)) from None
    plane = r.get("plane", str, "uw", choices={"uw", "vw", "vw_reversed"})
    tr = r.get("tracked", (list, int), [5, 3])
    tr = [tr, 1] if isinstance(tr, int) else tr
    if len(tr) != 2 or not all(isinstance(x, int) and not isinstance(x, bool) and x >= 1 for x in tr):
        raise r.fail("tracked", f"expected an integer or two integers >= 1, got {tr!r}")
    nv = r.get("vertices", int, 30)
    if nv < 2:
        raise r.fail("vertices", f"a tracked fibre needs at least 2 vertices, got {nv}")
    r.finish()
    return FibreSpec(name, params, plane, (tr[0], tr[1]), nv)


def _knee_muscle(r: _Reader, name: str) -> KneeMuscleSpec:
    from femuscle.geometry.anatomy import MUSCLES

    builtin = r.get("builtin", str, None)
    if builtin is not None and builtin not in MUSCLES:
        raise r.fail("builtin", f"unknown built-in muscle {builtin!r}{_suggest(builtin, MUSCLES)}; "
                                f"built-in: {', '.join(MUSCLES)}")
    surface = r.get("surface", str, None)
    if (builtin is None) == (surface is None):
        raise r.fail(None, "give exactly one of builtin (a built-in muscle name) or surface (a file)")
    if surface is not None:
        surface = _file(r, "surface", surface)
    resolution = r.get("resolution", float, 1.0)
    if not resolution > 0:
        raise r.fail("resolution", f"expected a positive number, got {resolution}")
    el = r.get("elements", list, None)
    if el is not None and (len(el) != 3 or not all(isinstance(x, int) and not isinstance(x, bool) and x >= 1
                                                   for x in el)):
        raise r.fail("elements", f"expected three integers >= 1, got {el!r}")
    if surface is not None and el is None:
        raise r.fail("elements", "missing (a surface file needs elements = [nu, nv, nw])")
    o = r.floats("origin_m", 3, None)
    ins = r.floats("insertion_m", 3, None)
    if surface is not None and (o is None or ins is None):
        raise r.fail("origin_m" if o is None else "insertion_m", "missing (a surface file needs the origin "
                                                                 "and insertion points in m)")
    sets: dict[str, dict[str, str]] = {}
    for k in ("element_sets", "node_sets"):
        t = r.table(k, {})
        sets[k] = {n: t.get(n, str) for n in t.data}
    fibres = _fibres(r.table("fibres"))
    mr = r.table("materials", {})
    materials = {}
    for region in mr.data:
        if region not in MUSCLE_REGIONS:
            raise mr.fail(region, f"unknown region{_suggest(region, MUSCLE_REGIONS)}; regions: {', '.join(MUSCLE_REGIONS)}")
    for region in MUSCLE_REGIONS:
        sub = mr.table(region, {}) if region in mr.data else _Reader(r.path, {}, mr.key(region))
        materials[region] = _material(sub, region, name)
    mr.finish()
    r.finish()
    return KneeMuscleSpec(name, builtin, surface, resolution, tuple(el) if el else None,
                          tuple(o) if o else None, tuple(ins) if ins else None, sets["element_sets"],
                          sets["node_sets"], fibres, materials)


def parse_knee_case(data: dict, path: str = "<case>") -> KneeCase:
    """Validate a knee-flexion case (layout in the comment block above and in docs/knee.md)."""
    from femuscle.geometry.anatomy import BONES

    top = _Reader(path, data)
    if data.get("formulation") == "q2p1":
        raise top.fail("formulation", "q2p1 needs a mesh of 2 x 2 x 2 cell blocks, which only the generic box "
                       "cases have; knee cases take 'q1p0' or 'full'")
    formulation = top.get("formulation", str, "q1p0", choices={"q1p0", "full"})
    beta = top.get("volumetric_stabilisation", float, 0.0)
    if not 0.0 <= beta < 1.0:
        raise top.fail("volumetric_stabilisation", f"expected a number in [0, 1), got {beta}")
    vol_tol, vol_n, vol_depth = _read_volume(top, formulation)
    threads = top.get("threads", int, None)
    if threads is not None and threads < 1:
        raise top.fail("threads", f"expected an integer >= 1, got {threads}")
    notes = top.get("notes", str, "")

    kr = top.table("knee")
    start = kr.get("start_deg", float, 0.0)
    end = kr.get("end_deg", float, 100.0)
    if not 0.0 <= start < end <= 120.0:
        raise kr.fail("end_deg", f"expected 0 <= start_deg < end_deg <= 120 (the range of the knee data), "
                                 f"got start_deg = {start}, end_deg = {end}")
    step = kr.get("step_deg", float, 5.0)
    if not 0.0 < step <= end - start:
        raise kr.fail("step_deg", f"expected a step in (0, {end - start:g}] deg (the flexion range), got {step}")
    max_step = kr.get("max_step_deg", float, step)
    if not max_step >= step:
        raise kr.fail("max_step_deg", f"expected max_step_deg >= step_deg ({step:g} deg), got {max_step}")
    min_step = kr.get("min_step_deg", float, step / 256.0)
    if not 0.0 < min_step <= step:
        raise kr.fail("min_step_deg", f"expected 0 < min_step_deg <= step_deg, got {min_step}")
    hip = kr.get("hip_flexion_deg", float, 0.0)
    if not -90.0 <= hip <= 90.0:
        raise kr.fail("hip_flexion_deg", f"expected a hip flexion within +-90 deg, got {hip}")
    kr.finish()
    knee = KneeMotionSpec(start, end, step, max_step, min_step, hip)

    ar = top.table("activation", None) or _Reader(path, {}, "activation")
    activation = ar.get("value", float, 0.0)
    if not 0.0 <= activation <= 1.0:
        raise ar.fail("value", f"activation must be in [0, 1], got {activation}")
    ramp_n = _positive_int(ar, "ramp_increments", 4)
    cont = ar.get("matrix_continuation", float, 1.0)
    ramp_stab = ar.get("ramp_stabilisation", float, None)
    if ramp_stab is not None and not (ramp_stab >= 0.0 and ramp_stab != float("inf")):
        raise ar.fail("ramp_stabilisation", f"expected a number >= 0 (0 = off), got {ramp_stab}")
    if not (cont >= 1.0 and cont != float("inf")):
        raise ar.fail("matrix_continuation", f"expected a factor >= 1 (1 = off), got {cont}")
    ar.finish()

    mr = top.table("muscles")
    muscles = tuple(_knee_muscle(mr.table(n), n) for n in mr.data)
    if not muscles:
        raise top.fail("muscles", "define at least one [muscles.NAME] table")
    if start != 0.0 and any(m.builtin for m in muscles):
        raise kr.fail("start_deg", "the built-in anatomy is given at 0 deg knee flexion; start_deg must be 0")
    names = {m.name for m in muscles}

    br = top.table("bones", {})
    bones = []
    for n in br.data:
        b = br.table(n)
        surf = b.get("surface", str, f"builtin:{n}")
        if surf.startswith("builtin:"):
            if surf[8:] not in BONES:
                raise b.fail("surface", f"unknown built-in bone {surf[8:]!r}{_suggest(surf[8:], BONES)}; "
                                        f"built-in: {', '.join(BONES)}")
        else:
            surf = _file(b, "surface", surf)
        body = b.get("body", str, n if n in KNEE_BODIES else ..., choices=set(KNEE_BODIES))
        b.finish()
        bones.append(BoneSpec(n, surf, body))
    bone_names = {b.name for b in bones}
    if names & bone_names:
        raise top.fail("bones", f"names used for both a muscle and a bone: {sorted(names & bone_names)}")

    attachments = []
    for a in top.tables("attachments"):
        m = a.get("muscle", str, choices=names)
        s = a.get("set", str)
        body = a.get("body", str, choices=set(KNEE_BODIES))
        a.finish()
        attachments.append(AttachmentSpec(m, s, body))
    if not attachments:
        raise top.fail("attachments", "define at least one [[attachments]] table (a muscle with no attachment "
                                      "has no equilibrium)")

    contacts = []
    for c in top.tables("contact"):
        slave = c.get("slave", str, choices=names)
        master = c.get("master", str, choices=names | bone_names)
        if master == slave:
            raise c.fail("master", "a muscle cannot be in contact with itself (self-contact is not supported)")
        kind = "deformable" if master in names else "rigid"
        ps = c.get("penalty_scale", float, 1.0)
        if not ps > 0:
            raise c.fail("penalty_scale", f"expected a positive number, got {ps}")
        alt = c.get("al_tolerance_m", float, None)
        if alt is not None and not alt > 0:
            raise c.fail("al_tolerance_m", f"expected a positive length in m, got {alt}")
        sr = c.get("search_radius_m", float, None)
        if sr is not None and not sr > 0:
            raise c.fail("search_radius_m", f"expected a positive length in m, got {sr}")
        two = c.get("two_pass", bool, True)
        excl = c.get("exclude_initial_overlap", bool, True)
        regions = c.get("exclude_regions", list, [])
        if not all(isinstance(r, str) and r for r in regions):
            raise c.fail("exclude_regions", f"expected a list of element-set names, got {regions!r}")
        try:
            w_range = c.floats("exclude_w_range", 2, None)
        except CaseError:
            w_range = []  # not two numbers: reported below with the range it must be
        if w_range is not None:
            if not (len(w_range) == 2 and 0.0 <= w_range[0] < w_range[1] <= 1.0):
                raise c.fail("exclude_w_range", "expected [lo, hi] with 0 <= lo < hi <= 1 (template w), "
                                                f"got {c.data['exclude_w_range']!r}")
            if not regions:
                raise c.fail("exclude_w_range", "needs exclude_regions (it narrows the excluded regions)")
        w_range = (0.0, 1.0) if w_range is None else tuple(w_range)
        smooth = c.get("smooth_master", bool, False)
        hs = c.get("smoothing_radius_m", float, None)
        if hs is not None and not hs > 0:
            raise c.fail("smoothing_radius_m", f"expected a positive length in m, got {hs}")
        if kind == "rigid" and (smooth or hs is not None):
            key = "smooth_master" if smooth else "smoothing_radius_m"
            raise c.fail(key, "applies to muscle-muscle contact only (bones are always seen as a "
                              "smooth blend of their vertex surfaces)")
        if hs is not None and not smooth:
            raise c.fail("smoothing_radius_m", "needs smooth_master = true")
        cut = c.get("boundary_cut_m", float, None)
        if cut is not None and not cut > 0:
            raise c.fail("boundary_cut_m", f"expected a positive length in m, got {cut}")
        if cut is not None and not smooth:
            raise c.fail("boundary_cut_m", "needs smooth_master = true")
        hmax = c.get("smoothing_radius_max_m", float, None)
        if hmax is not None and not hmax > 0:
            raise c.fail("smoothing_radius_max_m", f"expected a positive length in m, got {hmax}")
        if hmax is not None and not smooth:
            raise c.fail("smoothing_radius_max_m", "needs smooth_master = true")
        if hmax is not None and hs is not None and hmax < hs:
            raise c.fail("smoothing_radius_max_m", f"expected a length >= smoothing_radius_m = {hs:g} m, got {hmax:g}")
        refreshes = c.get("frame_refreshes", int, 3)
        if refreshes < 0:
            raise c.fail("frame_refreshes", f"expected an integer >= 0, got {refreshes}")
        if "frame_refreshes" in c.data and not smooth:
            raise c.fail("frame_refreshes", "needs smooth_master = true")
        border = c.get("keep_border_facets", bool, False)
        if border and (kind == "rigid" or not two or not regions):
            raise c.fail("keep_border_facets", "applies to a two-pass muscle-muscle pair with exclude_regions "
                                               "(it is about the slave muscle's surface as the second pass's master)")
        c.finish()
        contacts.append(ContactSpec(slave, master, kind, ps, alt, sr, two, excl, tuple(regions),
                                    w_range, smooth, hs, border, cut, refreshes, hmax))

    solver = _read_solver(top)
    out_r = top.table("output", None) or _Reader(path, {}, "output")
    output = {"bones": out_r.get("bones", bool, True), "fibres": out_r.get("fibres", bool, True),
              "centreline_vertices": out_r.get("centreline_vertices", int, 60)}
    if output["centreline_vertices"] < 2:
        raise out_r.fail("centreline_vertices", "expected an integer >= 2")
    out_r.finish()
    top.finish()
    return KneeCase(path=path, knee=knee, activation=activation, ramp_increments=ramp_n, muscles=muscles,
                    bones=tuple(bones), attachments=tuple(attachments), contact=tuple(contacts), solver=solver,
                    formulation=formulation, volumetric_stabilisation=beta, threads=threads, output=output,
                    notes=notes, raw=data, matrix_continuation=cont, ramp_stabilisation=ramp_stab,
                    volume_tolerance=vol_tol, volume_max_updates=vol_n, volume_anderson_depth=vol_depth)
