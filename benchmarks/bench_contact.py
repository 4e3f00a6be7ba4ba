"""Contact search + assembly time per Newton iteration: a 10 000-element muscle on a bone of
20 000 triangles, with the rest of the iteration's split (element assembly, factorisation, solve).

Run:  python benchmarks/bench_contact.py [--repeat 5]

The muscle is a 100 x 10 x 10 mm box of 100 x 10 x 10 hex8 elements (Blemker law, a = 0.2) lying
along a rigid bone (a closed tube of radius 15 mm, 200 x 50 quads = 20 000 triangles, axis along
the muscle), its underside pressed 0.1 mm into it. Every boundary node of the muscle is a slave
(the worst case: the search has to look at all 4 000+ of them). Timings are wall-clock seconds
on this machine, after a warm-up call (numba compiled).
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def bone_tube(radius: float, length: float, n_theta: int, n_axial: int):
    """Closed (periodic in theta) triangulated tube about the x axis, outward normals; returns
    vertices (V, 3), triangles (2 n_theta n_axial, 3)."""
    th = np.linspace(0.0, 2 * np.pi, n_theta, endpoint=False)
    xx = np.linspace(-0.1 * length, 1.1 * length, n_axial + 1)
    T, X = np.meshgrid(th, xx, indexing="ij")
    v = np.column_stack([X.ravel(), radius * np.cos(T.ravel()), radius * np.sin(T.ravel())])

    def vid(i, j):
        return (i % n_theta) * (n_axial + 1) + j

    i, j = np.meshgrid(np.arange(n_theta), np.arange(n_axial), indexing="ij")
    i, j = i.ravel(), j.ravel()
    a, b, c, d = vid(i, j), vid(i + 1, j), vid(i + 1, j + 1), vid(i, j + 1)
    tris = np.vstack([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    cen = v[tris].mean(axis=1)
    cr = np.cross(v[tris[:, 1]] - v[tris[:, 0]], v[tris[:, 2]] - v[tris[:, 0]])
    out = cen.copy()
    out[:, 0] = 0.0
    flip = np.einsum("ij,ij->i", cr, out) < 0
    tris[flip] = tris[flip][:, ::-1]
    return v, tris


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()

    from femuscle.contact.surfaces import QuadSurface, RigidTriSurface
    from femuscle.contact.term import RigidContact
    from femuscle.materials import BlemkerMuscle
    from femuscle.mesh.box import box_mesh
    from femuscle.model import Model
    from femuscle.solve.newton import NewtonSolver, SolverSettings
    from femuscle.solve.problem import Dirichlet, Problem

    rad, lm = 0.015, 0.1
    t0 = time.perf_counter()
    mesh = box_mesh(100, 10, 10, (lm, 0.01, 0.01), origin=(0.0, -0.005, rad - 1e-4))
    v, tris = bone_tube(rad, lm, 200, 50)
    bone = RigidTriSurface(v, tris, name="bone")
    mat = BlemkerMuscle()
    model = Model(mesh, {"m": mat}, fibres=(1.0, 0.0, 0.0))
    t_setup = time.perf_counter() - t0

    t0 = time.perf_counter()
    slave = QuadSurface.from_mesh(mesh)
    term = RigidContact(slave, bone, bulk_modulus=mat.bulk_modulus, shear_modulus=2 * mat.G1)
    t_term = time.perf_counter() - t0
    x = mesh.nodes.copy()
    term.evaluate(x, 0.0)  # warm-up (numba load/compile)

    # a fresh Verlet build (what begin_step or a large motion triggers)
    t_build = []
    for _ in range(args.repeat):
        term._search._ref = None
        t0 = time.perf_counter()
        term._search.update(np.ascontiguousarray(x[term.passes[0].slave]))
        t_build.append(time.perf_counter() - t0)

    # per Newton iteration: small motion (lists reused), gaps + derivatives + assembly to CSR
    rng = np.random.default_rng(0)
    t_eval = []
    for k in range(args.repeat):
        xk = x + 1e-6 * rng.uniform(-1, 1, x.shape)
        t0 = time.perf_counter()
        e, r, kt = term.evaluate(xk, 0.0)
        t_eval.append(time.perf_counter() - t0)
    nnz = kt.nnz if kt is not None else 0
    g, _, _, valid, _ = term._pairs(x, 0.0)[0]
    n_active = int(np.sum(valid & (g < 0)))
    n_cand = int(term._search.idx.size)

    # the rest of the iteration, as the solver does it
    left = mesh.node_sets["xmin"]
    right = mesh.node_sets["xmax"]
    pb = Problem(model, dirichlet=[Dirichlet(left, "xyz", 0.0), Dirichlet(right, "xyz", 0.0)],
                 activation=0.2, terms=[term])
    solver = NewtonSolver(pb, SolverSettings(progress=False))
    u = np.zeros(model.n_dofs)
    act = pb.activation_at(0.0)
    solver._evaluate(u, 0.0, act, True)  # warm-up
    t_elem, t_fact, t_solve, t_mat = [], [], [], []
    for _ in range(max(2, args.repeat // 2)):
        t0 = time.perf_counter()
        model.element_arrays(u, act, True)
        t_elem.append(time.perf_counter() - t0)
        R, data, kterm, _, _ = solver._evaluate(u, 0.0, act, True)
        t0 = time.perf_counter()
        a = solver._matrix(data, kterm)
        t_mat.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        solver.linear.factorize(a)
        t1 = time.perf_counter()
        solver.linear.solve(-R[solver.free])
        t2 = time.perf_counter()
        solver.linear.new_pattern()
        t_fact.append(t1 - t0)
        t_solve.append(t2 - t1)

    med = lambda a: float(np.median(a))  # noqa: E731
    print(f"muscle: {mesh.n_elements} hex8, {mesh.n_nodes} nodes, {term.passes[0].slave.size} "
          f"slave nodes; bone: {tris.shape[0]} triangles, {v.shape[0]} vertices")
    print(f"active pairs {n_active}, Verlet candidates {n_cand}, contact tangent nnz {nnz}")
    print(f"setup (mesh, bone normals, model) {t_setup:8.3f} s   contact term construction "
          f"{t_term:6.3f} s")
    print("per Newton iteration (median of %d):" % args.repeat)
    print(f"  contact search + gaps + assembly (lists reused)  {med(t_eval):8.4f} s")
    print(f"  contact Verlet-list rebuild (when triggered)     {med(t_build):8.4f} s")
    print(f"  contact total, worst case (rebuild every iter)   {med(t_eval) + med(t_build):8.4f} s")
    print(f"  element assembly (model.element_arrays)          {med(t_elem):8.4f} s")
    print(f"  global matrix incl. contact tangent (_matrix)    {med(t_mat):8.4f} s")
    print(f"  factorisation ({solver.linear.name})                 {med(t_fact):8.4f} s")
    print(f"  solve                                            {med(t_solve):8.4f} s")
    target = 0.3
    worst = med(t_eval) + med(t_build)
    print(f"target: contact search + assembly <= {target} s per iteration: "
          f"{'met' if worst <= target else 'NOT met'} ({worst:.3f} s worst case)")
    deformable_case(args.repeat)


def deformable_case(repeat: int) -> None:
    """Muscle on muscle (RF on VI style): two 5 000-element blocks, the upper one pressed 0.1 mm
    into the lower one, whole boundaries as surfaces, two-pass."""
    from femuscle.contact.surfaces import QuadSurface
    from femuscle.contact.term import DeformableContact
    from femuscle.mesh.box import box_mesh
    from femuscle.mesh.hexmesh import HexMesh

    a = box_mesh(50, 10, 10, (0.1, 0.02, 0.01))
    b = box_mesh(45, 9, 11, (0.09, 0.018, 0.01), origin=(0.005, 0.001, 0.01 - 1e-4))
    mesh = HexMesh(nodes=np.vstack([a.nodes, b.nodes]),
                   cells=np.vstack([a.cells, b.cells + a.n_nodes]))
    ea = np.arange(a.n_elements)
    eb = a.n_elements + np.arange(b.n_elements)
    sa = QuadSurface.from_mesh(mesh, elements=ea, name="A")
    sb = QuadSurface.from_mesh(mesh, elements=eb, name="B")
    for smooth in (False, True):
        term = DeformableContact(sa, sb, two_pass=True, bulk_modulus=2e7, shear_modulus=1e3,
                                 smooth_master=smooth)
        _deformable_timings(term, mesh, a, b, repeat,
                            "smoothed master (vertex blend)" if smooth else "closest facet")


def _deformable_timings(term, mesh, a, b, repeat: int, label: str) -> None:
    x = mesh.nodes.copy()
    term.begin_step(x, 0.0)
    term.evaluate(x, 0.0)  # warm-up
    rng = np.random.default_rng(1)
    t_eval, t_build, t_frames = [], [], []
    for _ in range(repeat):
        xk = x + 1e-7 * rng.uniform(-1, 1, x.shape)
        t0 = time.perf_counter()
        _, _, kt = term.evaluate(xk, 0.0)
        t_eval.append(time.perf_counter() - t0)
        for se in term._searches:
            se._xs = None
        t0 = time.perf_counter()
        for se in term._searches:
            se.update(xk)
        t_build.append(time.perf_counter() - t0)
        if term.smooth_master:
            t0 = time.perf_counter()
            term._master_frames(xk)
            t_frames.append(time.perf_counter() - t0)
    n_act = sum(int(np.sum(v & (g < 0))) for g, _, _, v, _ in term._pairs(x, 0.0))
    n_slave = sum(ps.slave.size for ps in term.passes)
    med = lambda v: float(np.median(v))  # noqa: E731
    print(f"\nmuscle on muscle, {label}: {mesh.n_elements} hex8 ({a.n_elements} + {b.n_elements}), "
          f"{n_slave} slave nodes over both passes, {n_act} active pairs, tangent nnz {kt.nnz}")
    print(f"  contact search + gaps + assembly (lists reused)  {med(t_eval):8.4f} s")
    print(f"  contact Verlet-list rebuild, both passes          {med(t_build):8.4f} s")
    if t_frames:
        print(f"  vertex normals + curvatures (once per solve)      {med(t_frames):8.4f} s")


if __name__ == "__main__":
    main()
