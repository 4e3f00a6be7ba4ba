"""FEBio export: a femuscle model and problem written as a febio_spec 4.0 file.

:func:`write_febio` writes the mesh (nodes id = index + 1; one ``<Elements type="hex8">`` part
per material, element ids in part order), materials, per-element fibre directions
(``<ElementData type="mat_axis">``: FEBio 4's muscle fibre is Q * fiber with ``fiber`` = (1, 0, 0),
i.e. the local x axis ``a``; its tendon material takes the local x axis directly), node, element and
face sets, Dirichlet conditions (``zero displacement`` / ``prescribed displacement`` with load
curves sampled at the given times), activation (``lc=``-scaled, muscle materials only: the passive
laws ignore activation), and a ``<Control>`` whose ``dtmax`` load curve makes every femuscle step
end a must point and gives each step's largest increment. The file reads back with
:func:`femuscle.io.febio.read_febio`.

Rigid bodies (:class:`RigidBodyExport`, e.g. the bones of a knee case): each is a ``rigid body``
material on a part of ``tri3`` shell elements (its triangulated surface; a body without a surface
gets a small marker triangle, since an FEBio rigid body is made of elements), with its centre of
mass, and its motion written in FEBio's convention ``x = r(t) + R(t) (X - c)`` with
``R = exp[Ru, Rv, Rw]`` (FEBio User Manual 4, §3.12 "Rigid Section"): ``rigid_displacement`` of the
centre of mass and ``rigid_rotation`` of the rotation-vector components, as load curves through
the sample times (:func:`febio_rigid_motion`). Mesh nodes that follow a body (attachments) are
connected to it with ``<bc type="rigid">``. Contact terms (:class:`ContactExport`, built from
femuscle's RigidContact / DeformableContact terms by :func:`contact_export`) become
``sliding-elastic`` (or ``sliding-node-on-facet``) pairs with an explicit traction penalty.

Limits (refused with CaseError naming what): nodal forces, per-node prescribed values that are
not a rigid body's motion, per-element activation within one material, the uncoupled neo-Hookean
with ``volumetric_form = 1`` (FEBio's Mooney-Rivlin uses K/2 (ln J)^2), contact against analytical
rigid surfaces (planes, cylinders). Fibre directions that vary between the Gauss points of an
element are written as their element mean. Load curves are piecewise linear through the sample
times: exact for the piecewise-linear ramps of case files when their break points are among the
times; a rigid body's motion is exact at the sample times and interpolated linearly (in centre
displacement and rotation vector) between them. See docs/febio.md.
"""

from __future__ import annotations

import math
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence
from xml.sax.saxutils import quoteattr

import numpy as np

from femuscle.errors import CaseError

Motion = Callable[[float], tuple[np.ndarray, np.ndarray]]

#: Default thickness (m) of the rigid bodies' shell elements: a rigid shell has no mechanics, but
#: FEBio needs a thickness for every shell element (FEBio User Manual 4, §3.7 "ShellDomain").
SHELL_THICKNESS_M = 1e-3


def _v(x) -> str:
    return ",".join(repr(float(c)) for c in np.ravel(x))


@dataclass
class RigidBodyExport:
    """A rigid body to export: ``name``; its surface ``vertices`` (V, 3) and ``triangles`` (T, 3)
    in the reference configuration (None: no surface; a marker triangle is written); ``motion(t)``
    -> (R, t_vec) in femuscle's convention (a point at X goes to R X + t_vec); ``center`` (3,) its
    centre of mass (default: the vertex centroid, or the attached nodes' centroid); ``node_sets``
    {name: mesh node ids} of the mesh nodes that follow the body (attachments)."""

    name: str
    vertices: np.ndarray | None
    triangles: np.ndarray | None
    motion: Motion
    center: np.ndarray | None = None
    node_sets: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass
class ContactExport:
    """A contact pair to export: ``primary`` (a QuadSurface of the mesh: femuscle's slave side),
    ``secondary`` (a QuadSurface, or the name of a :class:`RigidBodyExport`), the traction
    ``penalty`` (Pa/m) and the range of femuscle's per-facet penalties it stands for, AL tolerance
    (m, None: penalty only), AL iterations, two_pass, search radius (m), and the term it came from."""

    name: str
    primary: object
    secondary: object
    penalty: float
    penalty_range: tuple[float, float]
    al_tolerance: float | None = None
    al_max_iter: int = 20
    two_pass: bool = False
    search_radius: float | None = None
    term: object | None = None
    dropped_nodes: int = 0


def contact_export(term, bodies: Sequence[RigidBodyExport] = (), name: str | None = None) -> ContactExport:
    """The :class:`ContactExport` of a femuscle contact term. The penalty is the area-weighted
    mean of the term's facet traction penalties (sum of the nodal penalties / sum of the nodal
    areas, over all passes): femuscle's rule varies it per facet with K_n A_f / V_f, a FEBio
    contact pair has one value. A RigidContact's triangulated surface must be the surface of one
    of ``bodies`` (same vertices and triangles); nodes left out of its slave set drop the facets
    that touch them."""
    from femuscle.contact import DeformableContact, RigidContact, RigidTriSurface

    label = name or term.name
    eps = np.concatenate([p.eps for p in term.passes])
    area = np.concatenate([p.area for p in term.passes])
    if not np.all(area > 0):
        raise CaseError(f"export to FEBio: contact {label!r}: a slave node has no area")
    ratio = eps / area
    penalty = float(eps.sum() / area.sum())
    rng = (float(ratio.min()), float(ratio.max()))
    if isinstance(term, RigidContact):
        surf = term.surface
        if not isinstance(surf, RigidTriSurface):
            raise CaseError(f"export to FEBio: contact {label!r}: the rigid {type(surf).__name__} is analytical; "
                            "only triangulated rigid surfaces (bones) are exported")
        body = next((b for b in bodies if b.vertices is not None and b.vertices.shape == surf.vertices.shape
                     and np.array_equal(b.vertices, surf.vertices) and np.array_equal(b.triangles, surf.triangles)),
                    None)
        if body is None:
            raise CaseError(f"export to FEBio: contact {label!r}: its rigid surface {surf.name!r} is not the "
                            "surface of an exported rigid body")
        s = term.slave_surface
        slave = term.passes[0].slave
        keep = np.isin(s.faces, slave).all(axis=1)
        primary = s.subset(keep)
        dropped = int(s.nodes.size - np.unique(primary.faces).size)
        return ContactExport(label, primary, body.name, penalty, rng, term.al_tolerance, term.al_max_iter, False,
                             float(term.search_radius), term, dropped)
    if isinstance(term, DeformableContact):
        slave, master = term.sides[0]
        if term.two_pass and not np.array_equal(term.sides[1][1].faces, slave.faces):
            # FEBio's two-pass sliding contact swaps the same two surfaces
            raise CaseError(f"export to FEBio: contact {label!r}: its second pass has its own master surface "
                            "(keep_border_facets), which FEBio's two-pass contact cannot express; export the case "
                            "without keep_border_facets")
        return ContactExport(label, slave, master, penalty, rng, term.al_tolerance, term.al_max_iter,
                             bool(term.two_pass), float(term.search_radius), term)
    raise CaseError(f"export to FEBio: force term {type(term).__name__} ({label!r}) has no FEBio counterpart in the "
                    "exported subset")


def _rotvec(r: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(r).as_rotvec()


def febio_rigid_motion(motion: Motion, center: np.ndarray, times: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """FEBio's rigid-body degrees of freedom at ``times`` for a femuscle motion (R, t): with
    x = R X + t = c + d + R (X - c) (FEBio User Manual 4, §3.12), the centre-of-mass displacement
    is d = R c + t - c and the rotation vector xi = log R (|xi| = angle about xi / |xi|).
    Returns d (T, 3) (m) and xi (T, 3) (rad); xi is kept continuous through the samples (angles
    past pi are unwrapped onto the branch nearest the previous sample)."""
    c = np.asarray(center, dtype=np.float64)
    d = np.zeros((len(times), 3))
    xi = np.zeros((len(times), 3))
    for k, t in enumerate(times):
        r, tv = motion(float(t))
        r = np.asarray(r, dtype=np.float64).reshape(3, 3)
        d[k] = r @ c + np.asarray(tv, dtype=np.float64).reshape(3) - c
        x = _rotvec(r)
        if k:
            ang = np.linalg.norm(x)
            if ang > 1e-12:  # the same rotation as x + 2 pi n x/|x|: take the one nearest the last
                axis = x / ang
                cand = [x + 2 * math.pi * n * axis for n in (-1, 0, 1)]
                x = min(cand, key=lambda y: float(np.linalg.norm(y - xi[k - 1])))
        xi[k] = x
    return d, xi


def _material_xml(mid: int, name: str, mat, act_lc: int | None) -> list[str]:
    from femuscle.materials import BlemkerMuscle, BlemkerTendon, NeoHookean, NeoHookeanCoupled

    head = f'  <material id="{mid}" name={quoteattr(name)} type='
    if isinstance(mat, (BlemkerMuscle, BlemkerTendon)) and mat.total_fibre_stretch:
        raise CaseError(f"material {name!r}: total_fibre_stretch = 1 has no FEBio equivalent (FEBio's muscle and "
                        "tendon materials use the isochoric fibre stretch)")
    if isinstance(mat, BlemkerMuscle):
        act = f'<activation lc="{act_lc}">1</activation>' if act_lc else "<activation>0</activation>"
        return [head + '"muscle material">',
                f"    <g1>{mat.G1!r}</g1><g2>{mat.G2!r}</g2><g3>0</g3><p1>{mat.P1!r}</p1><p2>{mat.P2!r}</p2>",
                f"    <Lofl>{mat.lambda_ofl!r}</Lofl><smax>{mat.sigma_max!r}</smax>"
                f"<lam_max>{mat.lambda_star!r}</lam_max><k>{mat.bulk_modulus!r}</k>",
                # FEBio 4's muscle fibre is Q * fiber (Q: local axes of the element's mat_axis data)
                f'    {act}<fiber type="vector">1,0,0</fiber>', "  </material>"]
    if isinstance(mat, BlemkerTendon):
        return [head + '"tendon material">',
                f"    <g1>{mat.G1!r}</g1><g2>{mat.G2!r}</g2><l1>{mat.L1!r}</l1><l2>{mat.L2!r}</l2>"
                f"<lam_max>{mat.lambda_star!r}</lam_max><k>{mat.bulk_modulus!r}</k>", "  </material>"]
    if isinstance(mat, NeoHookeanCoupled):
        E = mat.mu * (3 * mat.lam + 2 * mat.mu) / (mat.lam + mat.mu)
        nu = mat.lam / (2 * (mat.lam + mat.mu))
        return [head + '"neo-Hookean">', f"    <density>1</density><E>{E!r}</E><v>{nu!r}</v>", "  </material>"]
    if isinstance(mat, NeoHookean):
        if mat.volumetric_form != 0.0:
            raise CaseError(f"material {name!r}: NeoHookean volumetric_form=1 has no FEBio equivalent in the "
                            "exported subset (Mooney-Rivlin uses K/2 (ln J)^2)")
        return [head + '"Mooney-Rivlin">',
                f"    <density>1</density><c1>{mat.mu / 2.0!r}</c1><c2>0</c2><k>{mat.bulk_modulus!r}</k>",
                "  </material>"]
    raise CaseError(f"material {name!r}: {type(mat).__name__} has no FEBio counterpart in the exported subset")


def _curve(times: np.ndarray, values: np.ndarray) -> list[tuple[float, float]]:
    """Points of a piecewise-linear curve, dropping interior points on a straight line."""
    pts = [(float(times[0]), float(values[0]))]
    scale = max(float(np.abs(values).max()), 1e-300)
    for i in range(1, len(times) - 1):
        t0, v0 = pts[-1]
        t1, v1, t2, v2 = times[i], values[i], times[i + 1], values[i + 1]
        interp = v0 + (v2 - v0) * (t1 - t0) / (t2 - t0)
        if abs(interp - v1) > 1e-14 * scale:
            pts.append((float(t1), float(v1)))
    pts.append((float(times[-1]), float(values[-1])))
    return pts


def default_times(steps) -> np.ndarray:
    """Sample times for load curves: 0, every step end, and 64 points per step."""
    t = [0.0]
    t0 = 0.0
    for s in steps:
        t += list(np.linspace(t0, s.end_time, 65)[1:])
        t0 = s.end_time
    return np.unique(np.array(t))


def _quad_xml(faces: np.ndarray) -> list[str]:
    return [f'      <quad4 id="{k + 1}">{",".join(str(int(n) + 1) for n in q)}</quad4>' for k, q in enumerate(faces)]


def write_febio(path: str | os.PathLike, model, problem, steps: Sequence, times: Sequence[float] | None = None,
                title: str = "femuscle export", rigid_bodies: Sequence[RigidBodyExport] = (),
                contacts: Sequence[ContactExport] = (), contact_type: str = "sliding-elastic",
                shell_thickness: float = SHELL_THICKNESS_M) -> Path:
    """Write ``model``/``problem``/``steps`` as febio_spec 4.0 (see the module docstring); returns the path.

    ``rigid_bodies``: bodies written as rigid tri3 shells; a Dirichlet condition of the problem
    whose label is one of a body's ``node_sets`` is written as ``<bc type="rigid">`` (its values
    must be the body's motion at every sample time). ``contacts``: one :class:`ContactExport` per
    force term of the problem (``contact_type`` "sliding-elastic" or "sliding-node-on-facet").
    ``shell_thickness`` (m) of the rigid shells."""
    from femuscle.io.atomic import write_text_atomic
    from femuscle.materials import BlemkerMuscle

    if contact_type not in ("sliding-elastic", "sliding-node-on-facet"):
        raise CaseError(f"export to FEBio: contact_type {contact_type!r} (sliding-elastic, sliding-node-on-facet)")
    if not (np.isfinite(shell_thickness) and shell_thickness > 0):
        raise CaseError(f"export to FEBio: shell_thickness must be > 0 m, got {shell_thickness}")
    covered = [c.term for c in contacts]
    missing = [t for t in problem.terms if not any(t is c for c in covered)]
    if missing:
        names = ", ".join(f"{type(t).__name__} {getattr(t, 'name', '')!r}" for t in missing)
        raise CaseError(f"export to FEBio: force terms ({names}) are not exported; pass their ContactExport "
                        "(femuscle.io.febio_export.contact_export) and the rigid bodies they touch")
    if problem.forces:
        raise CaseError("export to FEBio: nodal forces are not exported")
    if not steps:
        raise CaseError("export to FEBio: no steps")
    mesh = model.mesh
    times = np.unique(np.concatenate([[0.0], np.asarray(times if times is not None else default_times(steps), float),
                                      [s.end_time for s in steps]]))
    end = float(steps[-1].end_time)
    times = times[(times >= 0) & (times <= end)]
    curves: list[list[tuple[float, float]]] = []

    def add_curve(values: np.ndarray) -> int:
        curves.append(_curve(times, values))
        return len(curves)

    # activation per muscle material (uniform within each; the passive laws ignore activation)
    acts = np.array([problem.activation_at(float(t)) for t in times])  # (T, E)
    act_lc: dict[int, int] = {}
    for i, (name, mat) in enumerate(zip(model.material_names, model.materials)):
        sel = model.mat_of_elem == i
        if not sel.any() or not isinstance(mat, BlemkerMuscle):
            continue
        a = acts[:, sel]
        if np.ptp(a, axis=1).max() > 0:
            raise CaseError(f"export to FEBio: activation varies between elements of material {name!r}")
        if np.abs(a[:, 0]).max() > 0:
            act_lc[i] = add_curve(a[:, 0])

    # -- rigid bodies: ids after the deformable materials, nodes after the mesh nodes ------------
    mat_names = set(model.material_names)
    bodies = []
    next_node = mesh.n_nodes
    attached: dict[str, str] = {}  # node set name -> rigid material name
    for b in rigid_bodies:
        mname = b.name if b.name not in mat_names else f"rigid_{b.name}"
        if b.vertices is not None:
            verts = np.asarray(b.vertices, dtype=np.float64)
            tris = np.asarray(b.triangles, dtype=np.int64)
        else:
            verts = tris = None
        if b.center is not None:
            c = np.asarray(b.center, dtype=np.float64)
        elif verts is not None:
            c = verts.mean(axis=0)
        elif b.node_sets:
            c = mesh.nodes[np.unique(np.concatenate(list(b.node_sets.values())))].mean(axis=0)
        else:
            raise CaseError(f"export to FEBio: rigid body {b.name!r} has neither a surface nor attached nodes")
        if verts is None:
            # FEBio rigid bodies are made of elements: a marker triangle (1 mm) at the centre
            verts = c + 1e-3 * np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
            tris = np.array([[0, 1, 2]])
        d, xi = febio_rigid_motion(b.motion, c, times)
        for ns, nodes in b.node_sets.items():
            attached[ns] = mname
        bodies.append(dict(name=mname, src=b, verts=verts, tris=tris, first=next_node, center=c, d=d, xi=xi))
        next_node += verts.shape[0]

    out = ['<?xml version="1.0" encoding="ISO-8859-1"?>', f"<!-- {title} (femuscle) -->",
           '<febio_spec version="4.0">', '  <Module type="solid"/>']
    starts = [0.0] + [float(s.end_time) for s in steps[:-1]]
    dt = min(float(s.dt) if s.dt else float(s.end_time - t0) for s, t0 in zip(steps, starts))
    n_steps = int(math.ceil(end / dt - 1e-9))
    # must points (FEBio 4 FETimeStepController): a dtmax load curve's point times are must points
    # and its value is the largest step at that time (the dtmax value itself is then ignored)
    must_lc = len(curves) + 1
    dtmax = [float(s.dt_max) if getattr(s, "dt_max", None) else float(s.dt or s.end_time - t0)
             for s, t0 in zip(steps, starts)]
    curves.append([(t, v) for t, v in zip(starts, dtmax)] + [(end, dtmax[-1])])
    out += ["  <Control>", "    <analysis>STATIC</analysis>", f"    <time_steps>{n_steps}</time_steps>",
            f"    <step_size>{end / n_steps!r}</step_size>",
            '    <solver type="solid">', "      <lstol>0.9</lstol>", "    </solver>",
            '    <time_stepper type="default">', "      <max_retries>8</max_retries>", "      <opt_iter>6</opt_iter>",
            f"      <dtmin>{end / n_steps / 256!r}</dtmin>", f'      <dtmax lc="{must_lc}">0</dtmax>',
            "    </time_stepper>", "  </Control>"]
    # materials: ids 1.. in model order, then the rigid bodies; parts: one per material with elements
    out.append("  <Material>")
    for i, (name, mat) in enumerate(zip(model.material_names, model.materials)):
        out += _material_xml(i + 1, name, mat, act_lc.get(i))
    for k, b in enumerate(bodies):
        out += [f'  <material id="{len(model.materials) + k + 1}" name={quoteattr(b["name"])} type="rigid body">',
                f"    <density>1</density><center_of_mass>{_v(b['center'])}</center_of_mass>", "  </material>"]
    out.append("  </Material>")
    order = np.concatenate([np.flatnonzero(model.mat_of_elem == i) for i in range(len(model.materials))])
    eid = np.empty(mesh.n_elements, dtype=np.int64)
    eid[order] = np.arange(1, mesh.n_elements + 1)
    out += ["  <Mesh>", '    <Nodes name="nodes">']
    out += [f'      <node id="{i + 1}">{_v(x)}</node>' for i, x in enumerate(mesh.nodes)]
    for b in bodies:
        out += [f'      <node id="{b["first"] + i + 1}">{_v(x)}</node>' for i, x in enumerate(b["verts"])]
    out.append("    </Nodes>")
    parts = []
    for i, name in enumerate(model.material_names):
        idx = np.flatnonzero(model.mat_of_elem == i)
        if idx.size == 0:
            continue
        pname = f"part_{name}"
        parts.append((pname, name, idx))
        out.append(f'    <Elements type="hex8" name={quoteattr(pname)}>')
        out += [f'      <elem id="{eid[e]}">{",".join(str(int(n) + 1) for n in mesh.cells[e])}</elem>' for e in idx]
        out.append("    </Elements>")
    next_elem = mesh.n_elements
    for b in bodies:
        # FEBio User Manual 4, §3.6 "Elements": tri3 is a 3-node triangular shell element
        b["part"] = f"part_{b['name']}"
        out.append(f'    <Elements type="tri3" name={quoteattr(b["part"])}>')
        out += [f'      <elem id="{next_elem + k + 1}">{",".join(str(int(n) + b["first"] + 1) for n in t)}</elem>'
                for k, t in enumerate(b["tris"])]
        out.append("    </Elements>")
        next_elem += b["tris"].shape[0]
    bc_sets: list[tuple[str, np.ndarray]] = []
    for k, (nodes, comps, fn, label) in enumerate(problem._bc):
        same = label in mesh.node_sets and np.array_equal(np.unique(mesh.node_sets[label]), np.unique(nodes))
        # a condition on a whole mesh node set keeps its name (so reactions.csv labels survive a round trip)
        bc_sets.append((label if same else f"bc{k + 1}_{label}", nodes))
    extra_sets = [(ns, nodes) for b in bodies for ns, nodes in b["src"].node_sets.items()]
    written_sets = set()
    for name, nodes in list(mesh.node_sets.items()) + bc_sets + extra_sets:
        if name in written_sets:
            continue
        written_sets.add(name)
        out.append(f"    <NodeSet name={quoteattr(name)}>{','.join(str(int(n) + 1) for n in nodes)}</NodeSet>")
    for name, els in mesh.element_sets.items():
        out.append(f"    <ElementSet name={quoteattr(name)}>{','.join(str(int(eid[e])) for e in els)}</ElementSet>")
    from femuscle.fem.hex8 import FACES

    for name, ef in mesh.face_sets.items():
        out.append(f"    <Surface name={quoteattr(name)}>")
        out += _quad_xml(mesh.cells[ef[:, 0][:, None], FACES[ef[:, 1]]])
        out.append("    </Surface>")
    # contact surfaces and pairs (FEBio User Manual 4, §3.6 "Surface", "SurfacePair")
    body_by_src = {b["src"].name: b for b in bodies}
    surf_names: set[str] = set(mesh.face_sets)
    rigid_surface_written: set[str] = set()
    pair_xml = []
    for k, c in enumerate(contacts):
        pname = f"contact{k + 1}_primary"
        out.append(f"    <Surface name={quoteattr(pname)}>")
        out += _quad_xml(c.primary.faces)
        out.append("    </Surface>")
        if isinstance(c.secondary, str):
            if c.secondary not in body_by_src:
                raise CaseError(f"export to FEBio: contact {c.name!r}: no rigid body {c.secondary!r}")
            b = body_by_src[c.secondary]
            sname = f"surface_{b['name']}"
            if sname not in rigid_surface_written:
                rigid_surface_written.add(sname)
                out.append(f"    <Surface name={quoteattr(sname)}>")
                out += [f'      <tri3 id="{j + 1}">{",".join(str(int(n) + b["first"] + 1) for n in t)}</tri3>'
                        for j, t in enumerate(b["tris"])]
                out.append("    </Surface>")
        else:
            sname = f"contact{k + 1}_secondary"
            out.append(f"    <Surface name={quoteattr(sname)}>")
            out += _quad_xml(c.secondary.faces)
            out.append("    </Surface>")
        surf_names |= {pname, sname}
        pair_xml.append(f'    <SurfacePair name="contact{k + 1}"><primary>{pname}</primary>'
                        f"<secondary>{sname}</secondary></SurfacePair>")
    out += pair_xml
    out += ["  </Mesh>", "  <MeshDomains>"]
    out += [f"    <SolidDomain name={quoteattr(p)} mat={quoteattr(m)}/>" for p, m, _ in parts]
    # FEBio User Manual 4, §3.7 "ShellDomain": the default shell thickness as a domain parameter
    out += [f'    <ShellDomain name={quoteattr(b["part"])} mat={quoteattr(b["name"])}>'
            f"<shell_thickness>{float(shell_thickness)!r}</shell_thickness></ShellDomain>" for b in bodies]
    out += ["  </MeshDomains>", "  <MeshData>"]
    fib = model.fibres.mean(axis=1)
    fib /= np.linalg.norm(fib, axis=1, keepdims=True)
    for pname, _, idx in parts:
        # FEBio User Manual 4, §3.8 "MeshData": per-element local axes a, d (type="mat_axis")
        out.append(f'    <ElementData type="mat_axis" elem_set={quoteattr(pname)}>')
        for k, e in enumerate(idx):
            a = fib[e]
            d = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
            out.append(f'      <elem lid="{k + 1}"><a>{_v(a)}</a><d>{_v(d / np.linalg.norm(d))}</d></elem>')
        out.append("    </ElementData>")
    out += ["  </MeshData>", "  <Boundary>"]
    for k, (nodes, comps, fn, label) in enumerate(problem._bc):
        vals = np.array([np.broadcast_to(np.asarray(fn(float(t)), float), (nodes.size, comps.size)) for t in times])
        set_name = bc_sets[k][0]
        if label in attached:
            b = next(b for b in bodies if b["name"] == attached[label])
            _check_follows(label, b, mesh.nodes[nodes], comps, vals, times)
            # FEBio 4 feature manual, boundary condition "rigid": the node set moves with the body
            out.append(f'    <bc name={quoteattr("attach_" + label)} node_set={quoteattr(label)} type="rigid">'
                       f"<rb>{b['name']}</rb></bc>")
            continue
        if np.ptp(vals, axis=1).max() > 1e-300:
            raise CaseError(f"export to FEBio: prescribed values of {label!r} differ between nodes; only uniform "
                            "values per node set, or the motion of an exported rigid body, are exported")
        vals = vals[:, 0, :]  # (T, n_comp)
        zero = "".join("xyz"[c] for j, c in enumerate(comps) if np.abs(vals[:, j]).max() == 0.0)
        if zero:
            flags = "".join(f"<{d}_dof>{int(d in zero)}</{d}_dof>" for d in "xyz")
            out.append(f'    <bc name="bc{k + 1}_{set_name}_zero" node_set={quoteattr(set_name)} type="zero displacement">'
                       f"{flags}</bc>")
        for j, c in enumerate(comps):
            if np.abs(vals[:, j]).max() == 0.0:
                continue
            lc = add_curve(vals[:, j])
            out.append(f'    <bc name="bc{k + 1}_{set_name}_{"xyz"[c]}" node_set={quoteattr(set_name)} '
                       f'type="prescribed displacement"><dof>{"xyz"[c]}</dof><value lc="{lc}">1</value>'
                       "<relative>0</relative></bc>")
    for ns, mname in attached.items():
        if not any(label == ns for *_, label in problem._bc):
            out.append(f'    <bc name={quoteattr("attach_" + ns)} node_set={quoteattr(ns)} type="rigid">'
                       f"<rb>{mname}</rb></bc>")
    out.append("  </Boundary>")
    if contacts:
        out.append("  <Contact>")
        for k, c in enumerate(contacts):
            lo, hi = c.penalty_range
            out.append(f"    <!-- {c.name}: femuscle's per-facet traction penalties span {lo:.6g} .. {hi:.6g} Pa/m; "
                       f"area-weighted mean written"
                       + (f"; {c.dropped_nodes} slave nodes left out of femuscle's pair drop their facets"
                          if c.dropped_nodes else "") + " -->")
            kids = [f"<penalty>{c.penalty!r}</penalty>", "<auto_penalty>0</auto_penalty>",
                    f"<two_pass>{int(c.two_pass)}</two_pass>"]
            if c.al_tolerance is not None:
                # augment until the largest gap is below gaptol (the force-change test is switched off)
                kids += ["<laugon>1</laugon>", "<tolerance>0</tolerance>",
                         f"<gaptol>{float(c.al_tolerance)!r}</gaptol>", f"<maxaug>{int(c.al_max_iter)}</maxaug>"]
            else:
                kids += ["<laugon>0</laugon>"]
            if c.search_radius is not None:
                kids.append(f"<search_radius>{float(c.search_radius)!r}</search_radius>")
            out.append(f'    <contact name={quoteattr(c.name)} type="{contact_type}" surface_pair="contact{k + 1}">'
                       + "".join(kids) + "</contact>")
        out.append("  </Contact>")
    if bodies:
        out.append("  <Rigid>")
        for b in bodies:
            fixed = []
            # translations (FEBio dof x/y/z, fixed as Rx/Ry/Rz_dof) and rotation-vector components
            for key, kind, dofs, fixed_names in (("d", "rigid_displacement", ("x", "y", "z"), ("Rx", "Ry", "Rz")),
                                                 ("xi", "rigid_rotation", ("Ru", "Rv", "Rw"), ("Ru", "Rv", "Rw"))):
                for j, dof in enumerate(dofs):
                    if np.abs(b[key][:, j]).max() == 0.0:
                        fixed.append(f"{fixed_names[j]}_dof")
                        continue
                    lc = add_curve(b[key][:, j])
                    out.append(f'    <rigid_bc name={quoteattr(b["name"] + "_" + dof)} type="{kind}">'
                               f'<rb>{b["name"]}</rb><dof>{dof}</dof><value lc="{lc}">1</value><relative>0</relative>'
                               "</rigid_bc>")
            if fixed:
                out.append(f'    <rigid_bc name={quoteattr(b["name"] + "_fixed")} type="rigid_fixed">'
                           f'<rb>{b["name"]}</rb>' + "".join(f"<{f}>1</{f}>" for f in fixed) + "</rigid_bc>")
        out.append("  </Rigid>")
    out.append("  <LoadData>")
    for i, pts in enumerate(curves):
        interp = "STEP" if i + 1 == must_lc else "LINEAR"
        out.append(f'    <load_controller id="{i + 1}" name="lc{i + 1}" type="loadcurve">'
                   f"<interpolate>{interp}</interpolate><extend>CONSTANT</extend><points>"
                   + "".join(f"<pt>{t!r},{v!r}</pt>" for t, v in pts) + "</points></load_controller>")
    out += ["  </LoadData>", "  <Output>", '    <plotfile type="febio"><var type="displacement"/>'
            '<var type="stress"/></plotfile>', "  </Output>", "</febio_spec>", ""]
    return write_text_atomic(path, "\n".join(out))


def _check_follows(label: str, b: dict, x0: np.ndarray, comps: np.ndarray, vals: np.ndarray, times) -> None:
    """The Dirichlet values of an attachment must be the rigid body's motion (FEBio moves the
    node set with the body): compare at every sample time."""
    from femuscle.io.febio import _rotation

    if comps.size != 3:
        raise CaseError(f"export to FEBio: attachment {label!r} prescribes {comps.size} components; a rigid "
                        "attachment fixes all three")
    c = b["center"]
    scale = max(float(np.abs(x0 - c).max()), 1e-300)
    for k, t in enumerate(times):
        r = _rotation(b["xi"][k])
        u = (x0 - c) @ r.T + c + b["d"][k] - x0
        if np.abs(u - vals[k]).max() > 1e-9 * scale:
            raise CaseError(f"export to FEBio: the prescribed displacement of {label!r} is not the motion of rigid "
                            f"body {b['name']!r} at t = {t:g} (off by {np.abs(u - vals[k]).max():.3g} m)")


# -- case files ----------------------------------------------------------------------------------
def knee_export_data(case) -> tuple:
    """Everything :func:`write_febio` needs for a knee case: (KneeProblem, rigid bodies, contacts,
    sample times). Times are the solver's load parameter (t in [0, 1]: activation ramp; t = 1 +
    flexion - start_deg: flexion in degrees), sampled at every ramp increment and at every degree
    of flexion (or every step_deg when finer), which includes every step end of the case."""
    from femuscle.knee.assemble import assemble_knee

    if case.volume_tolerance is not None:
        raise CaseError(f"{case.path}: volume_tolerance: the volume multipliers (femuscle.solve.volume) are not "
                        "exported to FEBio; remove the key to export the case (FEBio's uncoupled materials have "
                        "their own augmented Lagrangian, laugon / atol)")
    kp = assemble_knee(case)
    bodies = []
    for name, body in kp.bodies.items():
        sets = {label: nodes for label, (nodes, _) in body.regions.items()}
        if body.vertices is None and not sets:
            continue  # a body that carries nothing (e.g. the pelvis of a case without RF)
        bodies.append(RigidBodyExport(name, None if body.vertices is None else np.asarray(body.vertices, float),
                                      None if body.triangles is None else np.asarray(body.triangles, np.int64),
                                      body.pose, node_sets=sets))
    contacts = [contact_export(t, bodies) for t in kp.contact_terms]
    k = case.knee
    ramp = np.linspace(0.0, 1.0, case.ramp_increments + 1)
    span = k.end_deg - k.start_deg
    n = max(int(math.ceil(span / min(1.0, k.step_deg) - 1e-9)), 1)
    flex = 1.0 + np.linspace(0.0, span, n + 1)
    grid = 1.0 + np.arange(0.0, span + 1e-9, k.step_deg)
    times = np.unique(np.concatenate([ramp, flex, grid, [s.end_time for s in kp.steps]]))
    return kp, bodies, contacts, times


def export_knee(case, out: str | os.PathLike, title: str | None = None, contact_type: str = "sliding-elastic",
                shell_thickness: float = SHELL_THICKNESS_M) -> Path:
    """Write a knee case as febio_spec 4.0 (see :func:`knee_export_data` and docs/febio.md).

    A case's ``matrix_continuation`` is not exported (a warning says so): the file ramps the
    activation as femuscle does but keeps the muscles' G1, G2 at the case's values throughout.
    Neither is the solver's viscous ``stabilisation`` (warning too)."""
    if getattr(case, "matrix_continuation", 1.0) > 1.0:
        warnings.warn(f"{case.path}: matrix_continuation = {case.matrix_continuation:g} is not exported: the FEBio "
                      "file keeps G1, G2 at the case's values during the activation ramp", stacklevel=2)
    zeta = max(float(getattr(case, "solver", {}).get("stabilisation", 0.0)), float(getattr(case, "ramp_zeta", 0.0)))
    if zeta > 0.0:
        warnings.warn(f"{case.path}: viscous stabilisation (zeta = {zeta:g}) is not exported: the FEBio file is "
                      "a plain quasi-static analysis", stacklevel=2)
    kp, bodies, contacts, times = knee_export_data(case)
    return write_febio(out, kp.model, kp.problem, kp.steps, times=times, rigid_bodies=bodies, contacts=contacts,
                       contact_type=contact_type, shell_thickness=shell_thickness,
                       title=title or f"knee case {Path(case.path).name}: FEBio time = knee load parameter "
                                          "(0-1 activation ramp, then 1 + flexion in degrees)")


def export_case(case_path: str | os.PathLike, out: str | os.PathLike, contact_type: str = "sliding-elastic",
                shell_thickness: float = SHELL_THICKNESS_M) -> Path:
    """Export a case file as febio_spec 4.0: a generic case with load curves sampled at the
    steps' increments and the case's ramp break points (so its linear ramps are exact); a knee
    case with its bones as rigid bodies (:func:`export_knee`; ``contact_type`` and
    ``shell_thickness`` (m) apply to it)."""
    from femuscle.case import KneeCase, build_problem, load_case

    case = load_case(case_path)
    if isinstance(case, KneeCase):
        return export_knee(case, out, contact_type=contact_type, shell_thickness=shell_thickness)
    if type(case).__name__ != "Case":
        raise CaseError(f"{case_path}: exporting a {type(case).__name__} to FEBio is not supported")
    model, problem, steps = build_problem(case)
    times = list(default_times(steps))
    for b in case.boundary:
        if b.ramp:
            times += list(b.ramp)
    if case.activation_ramp:
        times += list(case.activation_ramp)
    return write_febio(out, model, problem, steps, times=times, title=f"exported from {Path(case_path).name}")
