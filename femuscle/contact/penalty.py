"""Numba kernels of frictionless node-to-surface penalty contact.

Every contact pair (one slave node against one master point) is described by its gap g (m), the
gradient of g with respect to the pair's nodal positions and the Hessian of g. The energy of a
pair with penalty eps (N/m) and augmented-Lagrangian multiplier lam (N, >= 0) is

    E = 1/(2 eps) <lam - eps g>^2        (= eps/2 <-g>^2 when lam = 0),

with <.> the Macaulay bracket. Its gradient (the residual contribution) is -p grad g and its Hessian
(the tangent) eps grad g grad g^T - p hess g, where p = <lam - eps g> is the normal contact force
(N) pushing the slave node along the master normal. The tangents are exact second derivatives
(the change of the projection point and of the master normal included).

Gap definitions:

* plane: g = (X - P)·n, n the plane normal (body frame).
* cylinder: g = s (rho - r), rho = |(I - a a)(X - C)|, s = +1 outside / -1 inside.
* triangulated rigid surface with smoothed vertex normals: a C2 blend of local surfaces at the
  vertices, g = sum w_i s_i / sum w_i with compactly supported weights (see :func:`blend_gap`),
  s_i the signed distance to the vertex's tangent plane or, by default, to its osculating
  quadric (curvature from the vertex normals, see ``RigidTriSurface``). A projection onto the
  flat facets, even along interpolated normals, leaves the gradient of g (the force direction)
  jumping at the edges near the surface, which makes sliding chatter; the blend has a
  continuous gradient and Hessian. With tangent planes only, on a convex surface of curvature
  radius R the blend underestimates the gap by up to rho (1 - cos asin(h / rho)) ~ h^2 / (2R)
  (h the smoothing radius); the quadrics remove this second-order error.
* deformable bilinear quad facet: closest-point projection (xi, eta) by Newton on the facet
  parameters, n = x_,xi x x_,eta / |.|, g = (x_s - x_m(xi, eta))·n.

Default penalty rule (see :func:`auto_penalty`): a traction penalty per slave node
kappa = s * K_n * A_f / V_e (Pa/m) from the facets around the node, K_n = K + 4/3 mu the normal
(P-wave) modulus of the element under the facet, A_f the facet area, V_e the element volume, and the
nodal penalty eps = sum over adjacent slave facets of kappa_f * integral(N_node dA) (N/m), so that a
uniform pressure produces a uniform gap.
"""

from __future__ import annotations

import numba as nb
import numpy as np

_QXI = np.array([-1.0, 1.0, 1.0, -1.0])
_QETA = np.array([-1.0, -1.0, 1.0, 1.0])


# --------------------------------------------------------------------------------------------
# small linear-algebra helpers
# --------------------------------------------------------------------------------------------
@nb.njit(cache=True)
def _cross(a, b):
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


# --------------------------------------------------------------------------------------------
# analytic rigid surfaces (body frame)
# --------------------------------------------------------------------------------------------
@nb.njit(cache=True)
def plane_pairs(xb, point, normal):
    """Gaps (n,), gradients (n, 3) and Hessians (n, 3, 3) of body-frame points xb (n, 3) against
    a plane; valid (n,) bool is all True."""
    n = xb.shape[0]
    g = np.empty(n)
    grad = np.empty((n, 3))
    hess = np.zeros((n, 3, 3))
    valid = np.ones(n, dtype=np.bool_)
    for i in range(n):
        g[i] = ((xb[i, 0] - point[0]) * normal[0] + (xb[i, 1] - point[1]) * normal[1]
                + (xb[i, 2] - point[2]) * normal[2])
        for k in range(3):
            grad[i, k] = normal[k]
    return g, grad, hess, valid


@nb.njit(cache=True)
def cylinder_pairs(xb, point, axis, radius, sign):
    """Gaps, gradients and Hessians of body-frame points against a cylinder (see module doc).
    Points on the axis itself (no defined normal) are flagged invalid."""
    n = xb.shape[0]
    g = np.zeros(n)
    grad = np.zeros((n, 3))
    hess = np.zeros((n, 3, 3))
    valid = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        w = xb[i] - point
        wa = w[0] * axis[0] + w[1] * axis[1] + w[2] * axis[2]
        q = w - wa * axis
        rho = np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2])
        if rho < 1e-12 * radius:
            continue
        valid[i] = True
        nv = q / rho
        g[i] = sign * (rho - radius)
        for a in range(3):
            grad[i, a] = sign * nv[a]
            for b in range(3):
                pab = (1.0 if a == b else 0.0) - axis[a] * axis[b]
                hess[i, a, b] = sign * (pab - nv[a] * nv[b]) / rho
    return g, grad, hess, valid


# --------------------------------------------------------------------------------------------
# triangulated rigid surface: smooth blend of the vertex tangent planes
# --------------------------------------------------------------------------------------------
@nb.njit(cache=True)
def _wend(z):
    """(1 - z)^3 for z < 1, else 0, and its first two derivatives (C2 at z = 1)."""
    if z >= 1.0:
        return 0.0, 0.0, 0.0
    q = 1.0 - z
    return q * q * q, -3.0 * q * q, 6.0 * q


@nb.njit(cache=True)
def _outside_support(u0, u1, u2, n0, n1, n2, ih2):
    """True when u = x - v (components u0..u2, m) lies outside the tangential support of a
    vertex with normal (n0, n1, n2) (t^2 / h^2 >= 1, t the distance from the vertex's normal
    line): its weight in :func:`blend_gap` is 0. The same arithmetic as the first test of
    :func:`_blend_vertex`, on scalars, so that the hot loops can skip a candidate without the
    call (most candidates lie outside: 87 % of the VI-femur lists of the coarse rf_vi)."""
    un = u0 * n0 + u1 * n1 + u2 * n2
    return (u0 * u0 + u1 * u1 + u2 * u2 - un * un) * ih2 >= 1.0


@nb.njit(cache=True)
def _blend_vertex(u, nv, cv, ih2, ir2, dw, ds, d2w, gza, gzb):
    """One vertex's local surface and weight in :func:`blend_gap` as functions of u = x - v:
    returns (w, s) and fills dw = dw/du, ds = ds/du, d2w = d2w/du2 (3,), (3,), (3, 3) (d2s is
    the curvature cv); gza, gzb are (3,) work arrays. w = 0: no contribution (the arrays are
    then not filled)."""
    un = u[0] * nv[0] + u[1] * nv[1] + u[2] * nv[2]
    t2 = u[0] * u[0] + u[1] * u[1] + u[2] * u[2] - un * un
    fa, da, dda = _wend(t2 * ih2)
    if fa == 0.0:
        return 0.0, 0.0
    s = un
    for k in range(3):
        cu = cv[k, 0] * u[0] + cv[k, 1] * u[1] + cv[k, 2] * u[2]
        s += 0.5 * u[k] * cu
        ds[k] = nv[k] + cu
    fb, db, ddb = _wend(s * s * ir2)
    if fb == 0.0:
        return 0.0, s
    for k in range(3):
        gza[k] = 2.0 * ih2 * (u[k] - un * nv[k])  # grad of t^2/h^2
        gzb[k] = 2.0 * ir2 * s * ds[k]  # grad of s^2/r^2
        dw[k] = da * fb * gza[k] + fa * db * gzb[k]
    for k in range(3):
        for l in range(3):
            pkl = ((1.0 if k == l else 0.0) - nv[k] * nv[l]) * 2.0 * ih2
            bkl = 2.0 * ir2 * (ds[k] * ds[l] + s * cv[k, l])
            d2w[k, l] = (dda * fb * gza[k] * gza[l] + fa * ddb * gzb[k] * gzb[l]
                         + da * db * (gza[k] * gzb[l] + gzb[k] * gza[l])
                         + da * fb * pkl + fa * db * bkl)
    return fa * fb, s


@nb.njit(cache=True)
def blend_gap(x, cand, vertices, vnormals, vcurv, h, r):
    """Gap of point x (3,) against the blended local surfaces of the vertices ``cand``.

    g(x) = sum_i w_i s_i / sum_i w_i with s_i = u·n_i + 1/2 u·C_i u, u = x - v_i, n_i the
    smoothed vertex normal and C_i (3, 3) its tangential curvature tensor (shape operator,
    dn = C dv; zero for plain tangent planes): s_i is the signed distance to the osculating
    quadric of vertex i. Weights w_i = phi(t_i^2 / h^2) phi(s_i^2 / r^2), phi(z) = (1 - z)^3_+,
    t_i the distance from x to the vertex's normal line, are C2, so g is C2. h (m) is the
    smoothing (tangential) radius, r (m) the normal reach.
    Returns (ok, g, grad (3,), hess (3, 3)); ok is False when no vertex has weight.
    """
    # work arrays allocated once per point, not per candidate vertex (this kernel is the hot loop
    # of muscle-on-bone contact: tens of candidates per slave node)
    a_sum = 0.0
    b_sum = 0.0
    ga = np.zeros(3)
    gb = np.zeros(3)
    ha = np.zeros((3, 3))
    hb = np.zeros((3, 3))
    gs = np.empty(3)
    u = np.empty(3)
    gza = np.empty(3)
    gzb = np.empty(3)
    gw = np.empty(3)
    hw = np.empty((3, 3))
    ih2 = 1.0 / (h * h)
    ir2 = 1.0 / (r * r)
    for c in range(cand.size):
        i = cand[c]
        for k in range(3):
            u[k] = x[k] - vertices[i, k]
        if _outside_support(u[0], u[1], u[2], vnormals[i, 0], vnormals[i, 1], vnormals[i, 2], ih2):
            continue
        w, s = _blend_vertex(u, vnormals[i], vcurv[i], ih2, ir2, gw, gs, hw, gza, gzb)
        if w == 0.0:
            continue
        a_sum += w * s
        b_sum += w
        for k in range(3):
            ga[k] += gw[k] * s + w * gs[k]
            gb[k] += gw[k]
        for k in range(3):
            for l in range(3):
                ha[k, l] += hw[k, l] * s + gw[k] * gs[l] + gs[k] * gw[l] + w * vcurv[i, k, l]
                hb[k, l] += hw[k, l]
    if b_sum <= 1e-12:
        return False, 0.0, np.zeros(3), np.zeros((3, 3))
    g = a_sum / b_sum
    grad = (ga - g * gb) / b_sum
    hess = np.empty((3, 3))
    for k in range(3):
        for l in range(3):
            hess[k, l] = (ha[k, l] - g * hb[k, l] - grad[k] * gb[l] - gb[k] * grad[l]) / b_sum
    return True, g, grad, hess


@nb.njit(cache=True, parallel=True)
def blend_pairs(xb, cand_ptr, cand_idx, vertices, vnormals, vcurv, h, r):
    """:func:`blend_gap` of every body-frame point xb (n, 3) over its candidate vertices (CSR).

    Returns g (n,), grad (n, 3), hess (n, 3, 3), valid (n,). Points are independent: the loop
    runs on numba's threads (results do not depend on their number)."""
    n = xb.shape[0]
    g = np.zeros(n)
    grad = np.zeros((n, 3))
    hess = np.zeros((n, 3, 3))
    valid = np.zeros(n, dtype=np.bool_)
    for i in nb.prange(n):
        if cand_ptr[i + 1] == cand_ptr[i]:
            continue
        ok, gg, gr, hs = blend_gap(xb[i], cand_idx[cand_ptr[i]:cand_ptr[i + 1]], vertices,
                                   vnormals, vcurv, h, r)
        if ok:
            valid[i] = True
            g[i] = gg
            grad[i] = gr
            hess[i] = hs
    return g, grad, hess, valid


@nb.njit(cache=True)
def rotate_pairs(grad, hess, rot, valid):
    """Body-frame gradients/Hessians -> world frame: grad_x = R grad_X, hess_x = R H R^T, for the
    ``valid`` points (n,) only; the others stay zero (no pair: most slaves of a bone term)."""
    n = grad.shape[0]
    gw = np.zeros_like(grad)
    hw = np.zeros_like(hess)
    for i in range(n):
        if valid[i]:
            gw[i] = rot @ grad[i]
            hw[i] = rot @ hess[i] @ rot.T
    return gw, hw


# --------------------------------------------------------------------------------------------
# deformable bilinear quad master
# --------------------------------------------------------------------------------------------
@nb.njit(cache=True)
def _quad_basis(xi, eta):
    """Bilinear shape functions (4,) and their derivatives (2, 4) (row alpha = d/d xi_alpha)."""
    nn = np.empty(4)
    dn = np.empty((2, 4))
    for a in range(4):
        nn[a] = 0.25 * (1.0 + _QXI[a] * xi) * (1.0 + _QETA[a] * eta)
        dn[0, a] = 0.25 * _QXI[a] * (1.0 + _QETA[a] * eta)
        dn[1, a] = 0.25 * _QETA[a] * (1.0 + _QXI[a] * xi)
    return nn, dn


@nb.njit(cache=True)
def quad_project(xs, xf):
    """Closest point of xs (3,) on the bilinear surface through xf (4, 3): Newton on (xi, eta) for
    (xs - x(xi, eta))·x_,alpha = 0, started at the facet centre.

    Uses x(xi, eta) = c0 + xi c1 + eta c2 + xi eta c3 (scalar arithmetic: no allocations in the
    loop). Returns (ok, xi, eta, g) with g = (xs - x)·n, n = x_,xi x x_,eta / |.|.
    """
    c0 = np.empty(3)
    c1 = np.empty(3)
    c2 = np.empty(3)
    c3 = np.empty(3)
    for k in range(3):
        c0[k] = 0.25 * (xf[0, k] + xf[1, k] + xf[2, k] + xf[3, k])
        c1[k] = 0.25 * (-xf[0, k] + xf[1, k] + xf[2, k] - xf[3, k])
        c2[k] = 0.25 * (-xf[0, k] - xf[1, k] + xf[2, k] + xf[3, k])
        c3[k] = 0.25 * (xf[0, k] - xf[1, k] + xf[2, k] - xf[3, k])
    xi = 0.0
    eta = 0.0
    for it in range(40):
        r1 = 0.0
        r2 = 0.0
        m11 = 0.0
        m12 = 0.0
        m22 = 0.0
        dk = 0.0
        for k in range(3):
            t1 = c1[k] + eta * c3[k]
            t2 = c2[k] + xi * c3[k]
            d = xs[k] - (c0[k] + xi * c1[k] + eta * c2[k] + xi * eta * c3[k])
            r1 += d * t1
            r2 += d * t2
            m11 += t1 * t1
            m12 += t1 * t2
            m22 += t2 * t2
            dk += d * c3[k]
        a12 = m12 - dk
        det = m11 * m22 - a12 * a12
        if det <= 1e-12 * m11 * m22:
            # far from a curved facet the exact Hessian of the distance may be indefinite:
            # take a Gauss-Newton step (metric only) instead
            a12 = m12
            det = m11 * m22 - a12 * a12
            if det <= 0.0:
                return False, xi, eta, 0.0
        dxi = (m22 * r1 - a12 * r2) / det
        deta = (m11 * r2 - a12 * r1) / det
        xi += dxi
        eta += deta
        if abs(xi) > 10.0 or abs(eta) > 10.0:
            return False, xi, eta, 0.0
        if abs(dxi) + abs(deta) < 1e-14:
            n0 = 0.0
            n1 = 0.0
            n2 = 0.0
            t1x = c1[0] + eta * c3[0]
            t1y = c1[1] + eta * c3[1]
            t1z = c1[2] + eta * c3[2]
            t2x = c2[0] + xi * c3[0]
            t2y = c2[1] + xi * c3[1]
            t2z = c2[2] + xi * c3[2]
            n0 = t1y * t2z - t1z * t2y
            n1 = t1z * t2x - t1x * t2z
            n2 = t1x * t2y - t1y * t2x
            nn = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
            g = 0.0
            for k, nk in ((0, n0), (1, n1), (2, n2)):
                g += (xs[k] - (c0[k] + xi * c1[k] + eta * c2[k] + xi * eta * c3[k])) * nk
            return True, xi, eta, g / nn
    return False, xi, eta, 0.0


@nb.njit(cache=True)
def quad_gap_derivs(xs, xf, xi, eta):
    """Gap, gradient (15,) and Hessian (15, 15) of the closest-point gap with respect to
    (x_slave, x_f0, ..., x_f3) at a converged projection (xi, eta).

    With B dq = dx_s - sum_a N_a dx_a, T_alpha = B^T x_,alpha, N_alpha the vector of
    N_a,alpha n on the master blocks, m the facet metric, kappa_alpha beta = n·x_,alpha beta,
    A = m - g kappa and Xi = A^-1 (T + g N) (the derivative of the projection point):
        grad g = B^T n,
        hess g = -(N + kappa Xi)^T m^-1 T - Xi^T N.
    """
    nn, dn = _quad_basis(xi, eta)
    xm = nn @ xf
    t = np.empty((2, 3))
    t[0] = dn[0] @ xf
    t[1] = dn[1] @ xf
    x12 = np.zeros(3)
    for a in range(4):
        x12 += 0.25 * _QXI[a] * _QETA[a] * xf[a]
    nv = _cross(t[0], t[1])
    nv = nv / np.sqrt(nv @ nv)
    g = (xs - xm) @ nv
    m = np.empty((2, 2))
    for a in range(2):
        for b in range(2):
            m[a, b] = t[a] @ t[b]
    kap = np.zeros((2, 2))
    kap[0, 1] = nv @ x12
    kap[1, 0] = kap[0, 1]
    grad = np.zeros(15)
    tv = np.zeros((2, 15))
    nvv = np.zeros((2, 15))
    for k in range(3):
        grad[k] = nv[k]
        for al in range(2):
            tv[al, k] = t[al, k]
    for a in range(4):
        for k in range(3):
            grad[3 + 3 * a + k] = -nn[a] * nv[k]
            for al in range(2):
                tv[al, 3 + 3 * a + k] = -nn[a] * t[al, k]
                nvv[al, 3 + 3 * a + k] = dn[al, a] * nv[k]
    amat = m - g * kap
    deta = amat[0, 0] * amat[1, 1] - amat[0, 1] * amat[1, 0]
    ainv = np.empty((2, 2))
    ainv[0, 0] = amat[1, 1] / deta
    ainv[1, 1] = amat[0, 0] / deta
    ainv[0, 1] = -amat[0, 1] / deta
    ainv[1, 0] = -amat[1, 0] / deta
    detm = m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]
    minv = np.empty((2, 2))
    minv[0, 0] = m[1, 1] / detm
    minv[1, 1] = m[0, 0] / detm
    minv[0, 1] = -m[0, 1] / detm
    minv[1, 0] = -m[1, 0] / detm
    xiv = ainv @ (tv + g * nvv)  # (2, 15)
    dv = nvv + kap @ xiv
    hess = -(dv.T @ (minv @ tv)) - xiv.T @ nvv
    # symmetric in exact arithmetic (see the docstring); remove the round-off asymmetry
    hess = 0.5 * (hess + hess.T)
    return g, grad, hess


@nb.njit(cache=True)
def quad_pairs(x, slave, cand_ptr, cand_idx, faces, r_search, tol):
    """For every slave node (global ids ``slave``), the candidate facet (rows of ``faces``) whose
    closest-point projection lies inside it (parameter tolerance ``tol``), with the smallest
    |g| <= r_search; facets containing the slave node are skipped.

    Returns g (n,), grad (n, 15), hess (n, 15, 15), valid (n,), pair_nodes (n, 5), facet (n,),
    xi (n, 2).
    """
    n = slave.size
    g = np.zeros(n)
    grad = np.zeros((n, 15))
    hess = np.zeros((n, 15, 15))
    valid = np.zeros(n, dtype=np.bool_)
    pnodes = np.zeros((n, 5), dtype=np.int64)
    facet = -np.ones(n, dtype=np.int64)
    xis = np.zeros((n, 2))
    lim = 1.0 + tol
    xf = np.empty((4, 3))
    for i in range(n):
        s = slave[i]
        pnodes[i, :] = s
        best = np.inf
        xs = x[s]
        for c in range(cand_ptr[i], cand_ptr[i + 1]):
            f = cand_idx[c]
            if faces[f, 0] == s or faces[f, 1] == s or faces[f, 2] == s or faces[f, 3] == s:
                continue
            # bounding sphere of the facet (a bilinear facet lies in the convex hull of its
            # corners): skip facets that cannot come within r_search (or the best |g| so far)
            for a in range(4):
                xf[a] = x[faces[f, a]]
            cx = 0.25 * (xf[0, 0] + xf[1, 0] + xf[2, 0] + xf[3, 0])
            cy = 0.25 * (xf[0, 1] + xf[1, 1] + xf[2, 1] + xf[3, 1])
            cz = 0.25 * (xf[0, 2] + xf[1, 2] + xf[2, 2] + xf[3, 2])
            rf = 0.0
            for a in range(4):
                rf = max(rf, (xf[a, 0] - cx) ** 2 + (xf[a, 1] - cy) ** 2 + (xf[a, 2] - cz) ** 2)
            dc = np.sqrt((xs[0] - cx) ** 2 + (xs[1] - cy) ** 2 + (xs[2] - cz) ** 2) - np.sqrt(rf)
            if dc > r_search or dc >= best:
                continue
            ok, xi, eta, gg = quad_project(xs, xf)
            if not ok or abs(xi) > lim or abs(eta) > lim:
                continue
            if abs(gg) > r_search or abs(gg) >= best:
                continue
            best = abs(gg)
            facet[i] = f
            xis[i, 0] = xi
            xis[i, 1] = eta
    for i in range(n):
        f = facet[i]
        if f < 0:
            continue
        valid[i] = True
        for a in range(4):
            xf[a] = x[faces[f, a]]
            pnodes[i, 1 + a] = faces[f, a]
        gg, gr, hs = quad_gap_derivs(x[slave[i]], xf, xis[i, 0], xis[i, 1])
        g[i] = gg
        grad[i] = gr
        hess[i] = hs
    return g, grad, hess, valid, pnodes, facet, xis


# --------------------------------------------------------------------------------------------
# deformable master smoothed by the vertex blend (moving vertices, frozen normals)
# --------------------------------------------------------------------------------------------
@nb.njit(cache=True)
def facing_weight(ns, nv):
    """Weight factor (0..1) of a master vertex with normal nv for a slave node with normal ns:
    1 where the surfaces face each other within 60 deg (-ns·nv >= 1/2), 0 where they are
    perpendicular or face the same way (-ns·nv <= 0: the far face of a master thinner than the
    normal reach, or the side face below the master's edge), a C1 cubic between."""
    d = -(ns[0] * nv[0] + ns[1] * nv[1] + ns[2] * nv[2])
    if d >= 0.5:
        return 1.0
    if d <= 0.0:
        return 0.0
    z = 2.0 * d
    return z * z * (3.0 - 2.0 * z)


@nb.njit(cache=True, parallel=True)
def blend_deformable_pairs(x, slave, snormals, cand_ptr, cand_idx, vert_nodes, vnormals, vcurv,
                           vih2, r, lam, eps, bnormals, boffsets, b_cut, b_fade=0.5):
    """Gaps of slave nodes against a deformable master smoothed by the vertex blend of
    :func:`blend_gap`, with the master vertices moving and their normals n_i and curvature
    tensors C_i held fixed (``vnormals``, ``vcurv``: computed from the master's shape at the
    start of the solve, see ``DeformableContact``).

    g = sum_i w_i s_i / sum_i w_i depends on the slave x_s and on each vertex position v_i only
    through u_i = x_s - v_i, so with q_i = dg/du_i = (dA_i - g dB_i) / B (A_i = w_i s_i,
    B_i = w_i, B = sum B_i) the pair's gradient is (sum q_i, -q_1, ..., -q_m) and its Hessian
    is built from the blocks H_ij = [delta_ij (d2A_i - g d2B_i) - q_i dB_j^T - dB_i q_j^T] / B.

    Each vertex weight is also multiplied by :func:`facing_weight` of the slave's normal
    ``snormals`` (n, 3) and the vertex normal (both held fixed, so the factor is a constant of
    the solve): without it a slave over a master thinner than the normal reach r also blends in
    the planes of the master's far face (s ~ -thickness) and sees a spurious penetration.

    Where the master has an open boundary (a hole, a cut-out region), ``bnormals`` (V, 3) holds
    for each vertex near it the outward in-plane normal m_i of the boundary at its nearest
    boundary vertex and ``boffsets`` (V,) its distance d_i (m) to the boundary along m_i (0 for
    the boundary vertices; zero rows and offsets for vertices farther than h from the boundary;
    both held fixed like the vertex normals), and ``b_cut`` > 0 (m) multiplies their weights by
    psi_i = 1 - chi((u_i . m_i - d_i) / b_cut) (:func:`_boundary_cut`, C2): the quadrics then
    end b_cut past the boundary instead of reaching up to the smoothing radius h past it, where
    a slave would be pressed by a surface that is not there. b_cut = 0: no cut.

    slave (n,) global ids; cand_ptr/cand_idx (CSR) rows of ``vert_nodes`` (V,) (global ids of
    the master vertices) per slave. ``vih2`` (V,): each master vertex's 1/h^2 (1/m^2), h its
    tangential smoothing radius (one value for all: the fixed radius; or per vertex, held fixed
    in a solve like the normals: ``DeformableContact(smoothing_radius_max=...)``). Where the
    weights sum to less than ``b_fade`` the gap fades smoothly to r (:func:`_fade_out`).

    lam, eps (n,): the pairs' AL multipliers (N) and penalties (N/m); then derivatives are
    computed only for the active pairs (lam - eps g > 0: the only ones the energy and tangent
    of :func:`assemble_pairs` see; most slaves in reach are not pressed). Empty arrays: for
    every slave with a gap.

    Returns g (n,), valid (n,) of every slave, and for the selected slaves ``sel`` (S,):
    grad (S, 3(1 + M)), hess (S, 3(1 + M), 3(1 + M)), pair_nodes (S, 1 + M), M the most
    contributing vertices of any selected slave; unused columns repeat the slave node with zero
    gradient and Hessian. Without lam, eps: sel = all n slaves (rows without a gap are zero).
    """
    n = slave.size
    ir2 = 1.0 / (r * r)
    # pass 1: the contributing candidates (w > 0) per slave, to size the pair arrays (their
    # facing factors are kept for pass 2; 0: the candidate does not contribute), and each
    # slave's gap (the same sums in the same order as pass 2), to select the active pairs
    count = np.zeros(n, dtype=np.int64)
    facing = np.zeros(cand_idx.size)
    g = np.zeros(n)
    valid = np.zeros(n, dtype=np.bool_)
    for i in nb.prange(n):
        xs = x[slave[i]]
        u = np.empty(3)
        wk = np.empty((4, 3))
        wm = np.empty((3, 3))
        asum = 0.0
        bsum = 0.0
        for c in range(cand_ptr[i], cand_ptr[i + 1]):
            vi = cand_idx[c]
            if vert_nodes[vi] == slave[i]:
                continue
            cf = facing_weight(snormals[i], vnormals[vi])
            if cf == 0.0:
                continue
            for k in range(3):
                u[k] = xs[k] - x[vert_nodes[vi], k]
            if _outside_support(u[0], u[1], u[2], vnormals[vi, 0], vnormals[vi, 1], vnormals[vi, 2],
                                vih2[vi]):
                continue
            w, s = _blend_vertex(u, vnormals[vi], vcurv[vi], vih2[vi], ir2, wk[0], wk[1], wm,
                                 wk[2], wk[3])
            if w > 0.0 and b_cut > 0.0:
                w *= _boundary_cut(u, bnormals[vi], boffsets[vi], b_cut)[0]
            if w > 0.0:
                count[i] += 1
                facing[c] = cf
                w *= cf
                bsum += w
                asum += w * s
        if bsum > 1e-12:
            valid[i] = True
            g[i] = asum / bsum
            if bsum < b_fade:
                chi = _smoothstep5(bsum / b_fade)[0]
                g[i] = chi * g[i] + (1.0 - chi) * r
    if lam.size == 0:
        sel = np.arange(n)
    else:
        sel = np.nonzero(valid & (lam - eps * g > 0.0))[0]
    mmax = 0
    for i in sel:
        mmax = max(mmax, count[i])
    kn = 1 + mmax
    ns = sel.size
    grad = np.zeros((ns, 3 * kn))
    hess = np.zeros((ns, 3 * kn, 3 * kn))
    pnodes = np.empty((ns, kn), dtype=np.int64)
    for si in nb.prange(ns):
        i = sel[si]
        s_node = slave[i]
        pnodes[si, :] = s_node
        m = count[i]
        if m == 0 or not valid[i]:
            continue
        xs = x[s_node]
        u = np.empty(3)
        dw = np.empty(3)
        ds = np.empty(3)
        d2w = np.empty((3, 3))
        gza = np.empty(3)
        gzb = np.empty(3)
        s_all = np.empty(m)
        w_all = np.empty(m)
        da = np.empty((m, 3))
        db = np.empty((m, 3))
        d2a = np.empty((m, 3, 3))
        d2b = np.empty((m, 3, 3))
        j = 0
        for c in range(cand_ptr[i], cand_ptr[i + 1]):
            cf = facing[c]
            if cf == 0.0:
                continue
            vi = cand_idx[c]
            for k in range(3):
                u[k] = xs[k] - x[vert_nodes[vi], k]
            w, s = _blend_vertex(u, vnormals[vi], vcurv[vi], vih2[vi], ir2, dw, ds, d2w, gza, gzb)
            if b_cut > 0.0:
                psi, g1, g2 = _boundary_cut(u, bnormals[vi], boffsets[vi], b_cut)
                if psi < 1.0:
                    # w psi and its derivatives (psi depends on u through u . m only)
                    mv = bnormals[vi]
                    for k in range(3):
                        for l in range(3):
                            d2w[k, l] = (d2w[k, l] * psi + g1 * (dw[k] * mv[l] + mv[k] * dw[l])
                                         + w * g2 * mv[k] * mv[l])
                    for k in range(3):
                        dw[k] = dw[k] * psi + w * g1 * mv[k]
                    w *= psi
            w *= cf
            dw *= cf
            d2w *= cf
            pnodes[si, 1 + j] = vert_nodes[vi]
            s_all[j] = s
            w_all[j] = w
            for k in range(3):
                da[j, k] = dw[k] * s + w * ds[k]
                db[j, k] = dw[k]
                for l in range(3):
                    d2a[j, k, l] = (d2w[k, l] * s + dw[k] * ds[l] + ds[k] * dw[l]
                                    + w * vcurv[vi, k, l])
                    d2b[j, k, l] = d2w[k, l]
            j += 1
        bsum = 0.0
        asum = 0.0
        for a in range(m):
            bsum += w_all[a]
            asum += w_all[a] * s_all[a]
        gg = asum / bsum
        q = np.empty((m, 3))
        for a in range(m):
            for k in range(3):
                q[a, k] = (da[a, k] - gg * db[a, k]) / bsum
                grad[si, k] += q[a, k]
                grad[si, 3 + 3 * a + k] = -q[a, k]
        # H_ab blocks; the slave block is the sum of all, the slave-vertex blocks the row sums
        for a in range(m):
            for b in range(m):
                for k in range(3):
                    for l in range(3):
                        hv = -(q[a, k] * db[b, l] + db[a, k] * q[b, l])
                        if a == b:
                            hv += d2a[a, k, l] - gg * d2b[a, k, l]
                        hv /= bsum
                        hess[si, 3 + 3 * a + k, 3 + 3 * b + l] = hv
                        hess[si, k, 3 + 3 * b + l] -= hv
                        hess[si, 3 + 3 * a + k, l] -= hv
                        hess[si, k, l] += hv
        if bsum < b_fade:
            _fade_out(si, m, gg, bsum, b_fade, r, db, d2b, grad, hess)
    return g, valid, sel, grad, hess, pnodes


@nb.njit(cache=True)
def _boundary_cut(u, m, d, b_cut):
    """(psi, dpsi/dz', d2psi/dz'2) of a vertex's boundary cut-off psi = 1 - chi(z),
    z = (u.m - d) / b_cut clamped to [0, 1] (chi the C2 quintic smoothstep), z' = u.m: 1 on the
    master's side of the boundary, 0 from b_cut past it. dpsi/du = (dpsi/dz') m,
    d2psi/du2 = (d2psi/dz'2) m m^T."""
    z = (u[0] * m[0] + u[1] * m[1] + u[2] * m[2] - d) / b_cut
    if z <= 0.0:
        return 1.0, 0.0, 0.0
    if z >= 1.0:
        return 0.0, 0.0, 0.0
    chi, d1, d2 = _smoothstep5(z)
    return 1.0 - chi, -d1 / b_cut, -d2 / (b_cut * b_cut)


@nb.njit(cache=True)
def _smoothstep5(z):
    """The C2 quintic smoothstep chi(z) = z^3 (10 - 15 z + 6 z^2) on [0, 1] and its first two
    derivatives."""
    return (z * z * z * (10.0 - 15.0 * z + 6.0 * z * z), 30.0 * z * z * (1.0 - z) * (1.0 - z),
            60.0 * z * (1.0 - z) * (1.0 - 2.0 * z))


@nb.njit(cache=True)
def _fade_out(i, m, gg, bsum, b_fade, r, db, d2b, grad, hess):
    """Where the total weight B = sum w_i of a slave falls below ``b_fade`` (the slave leaves
    the master's reach: past its border, or its surface turns away), blend the gap towards the
    normal reach r: g~ = chi g + (1 - chi) r with chi(B / b_fade) the C2 quintic smoothstep.
    Without it g stays finite while B -> 0 and the pair's energy jumps to 0 when the last weight
    vanishes. Modifies grad[i], hess[i] in place (exact first and second derivatives; the
    faded gap itself is computed with the same formula in the caller's first pass)."""
    chi, d1, d2 = _smoothstep5(bsum / b_fade)
    d1 /= b_fade
    d2 /= b_fade * b_fade
    k = 3 * (1 + m)
    dbv = np.zeros(k)
    for a in range(m):
        for c in range(3):
            dbv[c] += db[a, c]
            dbv[3 + 3 * a + c] = -db[a, c]
    dg = gg - r
    for p in range(k):
        for q in range(k):
            hess[i, p, q] = (chi * hess[i, p, q] + d1 * (grad[i, p] * dbv[q] + dbv[p] * grad[i, q])
                             + dg * d2 * dbv[p] * dbv[q])
    # d2B: block-diagonal in u_a, so (s, s) = sum_a, (s, v_a) = (v_a, s) = -, (v_a, v_a) = +
    for a in range(m):
        for c in range(3):
            for e in range(3):
                v = dg * d1 * d2b[a, c, e]
                hess[i, c, e] += v
                hess[i, c, 3 + 3 * a + e] -= v
                hess[i, 3 + 3 * a + c, e] -= v
                hess[i, 3 + 3 * a + c, 3 + 3 * a + e] += v
    for p in range(k):
        grad[i, p] = chi * grad[i, p] + dg * d1 * dbv[p]


# --------------------------------------------------------------------------------------------
# energy, residual and tangent of a set of pairs
# --------------------------------------------------------------------------------------------
@nb.njit(cache=True)
def assemble_pairs(g, grad, hess, valid, pair_nodes, eps, lam, n_nodes, width):
    """Energy, residual (3N,) and COO tangent triplets of the penalty/AL pair energies
    E = <lam - eps g>^2 / (2 eps). Also returns the contact force p (n,) (N) of every pair.
    width (n,): how many leading columns of each pair's ``pair_nodes`` are in use (the rest is
    padding with zero derivatives, left out of the triplets); empty: all of them."""
    n = g.size
    kn = pair_nodes.shape[1]
    p = np.zeros(n)
    ntrip = 0
    for i in range(n):
        if valid[i]:
            v = lam[i] - eps[i] * g[i]
            if v > 0.0:
                p[i] = v
                wi = kn if width.size == 0 else width[i]
                ntrip += 9 * wi * wi
    res = np.zeros(3 * n_nodes)
    rows = np.empty(ntrip, dtype=np.int64)
    cols = np.empty(ntrip, dtype=np.int64)
    vals = np.empty(ntrip)
    dofs = np.empty(3 * kn, dtype=np.int64)
    energy = 0.0
    c = 0
    for i in range(n):
        if p[i] <= 0.0:
            continue
        energy += p[i] * p[i] / (2.0 * eps[i])
        wi = kn if width.size == 0 else width[i]
        k = 3 * wi
        for a in range(wi):
            for d in range(3):
                dofs[3 * a + d] = 3 * pair_nodes[i, a] + d
        for r in range(k):
            res[dofs[r]] -= p[i] * grad[i, r]
            for s in range(k):
                rows[c] = dofs[r]
                cols[c] = dofs[s]
                vals[c] = eps[i] * grad[i, r] * grad[i, s] - p[i] * hess[i, r, s]
                c += 1
    return energy, res, rows, cols, vals, p


def auto_penalty(
    node_ids: np.ndarray, faces: np.ndarray, facet_node_areas: np.ndarray,
    facet_areas: np.ndarray, element_volumes: np.ndarray, normal_modulus: np.ndarray,
    scale: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Nodal penalties (N/m) and tributary areas (m^2) of the slave nodes ``node_ids`` (sorted).

    Rule: facet traction penalty kappa_f = scale * K_n,f * A_f / V_f (Pa/m), K_n = K + 4/3 mu of
    the element under the facet; eps_node = sum_f kappa_f * integral_f(N_node dA).
    """
    kappa = scale * normal_modulus * facet_areas / element_volumes  # (F,)
    pos = np.searchsorted(node_ids, faces)
    eps = np.zeros(node_ids.size)
    area = np.zeros(node_ids.size)
    np.add.at(eps, pos.ravel(), (kappa[:, None] * facet_node_areas).ravel())
    np.add.at(area, pos.ravel(), facet_node_areas.ravel())
    return eps, area
