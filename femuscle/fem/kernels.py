"""Numba kernels: residual and tangent of all hex8 elements in one call.

Formulations (total Lagrangian):

* ``Q1P0`` (mean dilatation, Simo, Taylor & Pister 1985): for an uncoupled law
  W = W~(C~) + U(J), the three-field functional with element-constant dilatation theta and
  pressure p reduces, after condensing theta = v_e/V_e and p = U'(theta), to
  Pi_e = int W~ dV + V_e U(v_e/V_e). Its gradient is the pointwise isochoric stress plus the
  element pressure p*g (g_a = int grad N_a dv), and its exact Hessian is the isochoric material
  and geometric tangent, plus p * int J (n_a (x) n_b - n_b (x) n_a) dV, plus U''/V_e g (x) g.
  The pressure's part is added to the law's 9x9 tangent at each Gauss point (as p d2J/dF dF,
  :func:`femuscle.materials.kernels.iso_stress_pressure`) before it is contracted with the shape
  gradients: 81 terms per point instead of a term in each of the 24x24 entries, about a seventh
  of the tangent evaluation (benchmarks/bench_kernel.py).
* ``FULL``: the volumetric term evaluated at every Gauss point (locks when K >> G).

Dofs per element: 24, local dof = 3*a + i (node a of the element, component i).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from femuscle.materials._stack import stack_3x3, stack_8x3, stack_8x3x9, stack_9x9, stack_24, stack_24x24
from femuscle.materials.kernels import iso_stress, iso_stress_pressure, volumetric

#: ``beta`` values of the two plain formulations (see element_forces)
Q1P0 = 0.0
FULL = 1.0


@nb.njit(cache=True, inline="always")
def _det_inv(F, Finv):
    a, b, c = F[0, 0], F[0, 1], F[0, 2]
    d, e, f = F[1, 0], F[1, 1], F[1, 2]
    g, h, k = F[2, 0], F[2, 1], F[2, 2]
    A = e * k - f * h
    B = -(d * k - f * g)
    C = d * h - e * g
    det = a * A + b * B + c * C
    if det == 0.0:
        return 0.0
    inv = 1.0 / det
    Finv[0, 0] = A * inv
    Finv[1, 0] = B * inv
    Finv[2, 0] = C * inv
    Finv[0, 1] = -(b * k - c * h) * inv
    Finv[1, 1] = (a * k - c * g) * inv
    Finv[2, 1] = -(a * h - b * g) * inv
    Finv[0, 2] = (b * f - c * e) * inv
    Finv[1, 2] = -(a * f - c * d) * inv
    Finv[2, 2] = (a * e - b * d) * inv
    return det


@nb.njit(cache=True, inline="always")
def _grad(xe, dN, e, q, F):
    """F = sum_a x_a (x) grad0 N_a at Gauss point q of element e (xe: the element's 8 positions)."""
    for i in range(3):
        for jj in range(3):
            s = 0.0
            for a in range(8):
                s += xe[a, i] * dN[e, q, a, jj]
            F[i, jj] = s


@nb.njit(cache=True, parallel=True)
def element_forces(
    x, cells, dN, wdet, vol0, kinds, params, mat_of_elem, fibres, act, beta, lam_vol, want_tangent,
    fe, ke, energy, min_j,
):
    """Residual (internal force) and tangent of every element.

    Parameters (all float64 unless stated; shapes with E elements, G Gauss points):
    x (N, 3) current nodal positions (m); cells (E, 8) int64; dN (E, G, 8, 3) reference shape
    gradients (1/m); wdet (E, G) Gauss weight * reference Jacobian (m^3); vol0 (E,) reference
    volume (m^3); kinds (M,) int64 law code per material; params (M, P) law parameters;
    mat_of_elem (E,) int64; fibres (E, G, 3) unit reference fibre directions; act (E,) activation;
    beta: weight of the pointwise volumetric term, the element term getting 1 - beta (0: Q1P0,
    1: FULL, in between: Q1P0 stabilised against intra-element volume modes); lam_vol (E,)
    augmented-Lagrangian volume multipliers (Pa; a Kirchhoff pressure): the element term gains
    V_e lam ln(theta) (femuscle.solve.volume; zeros: none); want_tangent bool.

    Outputs written: fe (E, 24) internal force (N); ke (E, 24, 24) tangent (N/m) when
    want_tangent; energy (E,) stored energy (J); min_j (E,) smallest Gauss-point J.
    """
    n_el = cells.shape[0]
    n_gp = dN.shape[1]
    for e in nb.prange(n_el):
        m = mat_of_elem[e]
        kind = kinds[m]
        p = params[m]
        a_e = act[e]
        # per-element scratch on the stack, not the heap (see femuscle.materials._stack)
        xe = stack_8x3()
        for a in range(8):
            for i in range(3):
                xe[a, i] = x[cells[e, a], i]
        F = stack_3x3()
        Finv = stack_3x3()
        P = stack_3x3()
        A = stack_9x9()
        nsp = stack_8x3()
        T = stack_8x3x9()
        g = stack_8x3()
        g[:] = 0.0
        f_loc = stack_24()
        f_loc[:] = 0.0
        k_loc = stack_24x24()
        if want_tangent:
            k_loc[:] = 0.0
        w_e = 0.0
        jmin = 1e300
        # pass 1 (Q1P0): current volume and g_a = int grad N_a dv
        v_cur = 0.0
        w_el = 1.0 - beta  # weight of the element (mean-dilatation) volumetric term
        if w_el > 0.0:
            for q in range(n_gp):
                _grad(xe, dN, e, q, F)
                J = _det_inv(F, Finv)
                v_cur += J * wdet[e, q]
                for a in range(8):
                    for i in range(3):
                        s = 0.0
                        for jj in range(3):
                            s += dN[e, q, a, jj] * Finv[jj, i]
                        g[a, i] += s * J * wdet[e, q]
            theta = v_cur / vol0[e]
            if theta > 0.0:
                U, dU, d2U = volumetric(kind, theta, p)
                U *= w_el
                dU *= w_el
                d2U *= w_el
                lv = lam_vol[e]
                if lv != 0.0:
                    # the multiplier's term lam ln(theta): pressure lam / theta
                    U += lv * np.log(theta)
                    dU += lv / theta
                    d2U -= lv / (theta * theta)
            else:
                U, dU, d2U = 0.0, 0.0, 0.0
            w_e += vol0[e] * U
            for a in range(8):
                for i in range(3):
                    f_loc[3 * a + i] += dU * g[a, i]
            if want_tangent:
                c = d2U / vol0[e]
                for r in range(24):
                    for s_ in range(24):
                        k_loc[r, s_] += c * g[r // 3, r % 3] * g[s_ // 3, s_ % 3]
        else:
            dU = 0.0
        pbar = dU
        for q in range(n_gp):
            wq = wdet[e, q]
            _grad(xe, dN, e, q, F)
            J = _det_inv(F, Finv)
            if J < jmin:
                jmin = J
            if J <= 0.0:
                continue
            # pressure at this point: (1 - beta) element pressure + beta pointwise U'(J); its
            # initial-stress tangent p J (F^-T (x) F^-T - ...) is folded into A by the law
            pq = pbar
            U_q = 0.0
            dU_q = 0.0
            d2U_q = 0.0
            if beta > 0.0:
                U_q, dU_q, d2U_q = volumetric(kind, J, p)
                dU_q *= beta
                pq += dU_q
            W = iso_stress_pressure(kind, F, fibres[e, q], a_e, p, P, A, want_tangent, pq)
            w_e += W * wq
            if beta > 0.0:
                w_e += beta * U_q * wq
                # spatial gradients n_a = F^-T grad0 N_a, for the pointwise pressure's force
                for a in range(8):
                    for i in range(3):
                        s = 0.0
                        for jj in range(3):
                            s += dN[e, q, a, jj] * Finv[jj, i]
                        nsp[a, i] = s
            for a in range(8):
                for i in range(3):
                    s = 0.0
                    for jj in range(3):
                        s += P[i, jj] * dN[e, q, a, jj]
                    if beta > 0.0:
                        f_loc[3 * a + i] += s * wq + dU_q * J * nsp[a, i] * wq
                    else:
                        f_loc[3 * a + i] += s * wq
            if want_tangent:
                if beta > 0.0:
                    # the pointwise term's beta U''(J) J^2 (F^-T (x) F^-T)
                    cq = beta * d2U_q * J * J
                    for r in range(9):
                        for s_ in range(9):
                            A[r, s_] += cq * Finv[r % 3, r // 3] * Finv[s_ % 3, s_ // 3]
                for a in range(8):
                    for i in range(3):
                        for kl in range(9):
                            s = 0.0
                            for jj in range(3):
                                s += dN[e, q, a, jj] * A[3 * i + jj, kl]
                            T[a, i, kl] = s
                # the element tangent is symmetric (a Hessian): blocks b >= a only, mirrored below
                for a in range(8):
                    for i in range(3):
                        r = 3 * a + i
                        for b in range(a, 8):
                            for k in range(3):
                                s = 0.0
                                for L in range(3):
                                    s += T[a, i, 3 * k + L] * dN[e, q, b, L]
                                k_loc[r, 3 * b + k] += s * wq
        for r in range(24):
            fe[e, r] = f_loc[r]
        if want_tangent:
            # lower blocks = transposed upper blocks (the symmetric g (x) g part, added to all
            # blocks above, is overwritten by its own transpose)
            for a in range(8):
                for b in range(a + 1, 8):
                    for i in range(3):
                        for k in range(3):
                            k_loc[3 * b + k, 3 * a + i] = k_loc[3 * a + i, 3 * b + k]
            for r in range(24):
                for s_ in range(24):
                    ke[e, r, s_] = k_loc[r, s_]
        energy[e] = w_e
        min_j[e] = jmin


@nb.njit(cache=True, parallel=True)
def gauss_point_output(x, cells, dN, wdet, vol0, kinds, params, mat_of_elem, fibres, act, beta, lam_vol,
                       cauchy, jac, fibre_stretch, fibre_current, theta_out):
    """Per-Gauss-point Cauchy stress (Pa), J, fibre stretch |F a0| and current unit fibre direction,
    and the element dilatation theta = v/V (Q1P0) or the mean J (FULL); the element pressure
    includes the volume multipliers lam_vol (E,) (Pa), as in element_forces."""
    n_el = cells.shape[0]
    n_gp = dN.shape[1]
    for e in nb.prange(n_el):
        m = mat_of_elem[e]
        kind = kinds[m]
        p = params[m]
        F = stack_3x3()
        Finv = stack_3x3()
        P = stack_3x3()
        A = stack_9x9()
        Js = np.empty(n_gp)
        xe = stack_8x3()
        for a in range(8):
            for i in range(3):
                xe[a, i] = x[cells[e, a], i]
        v_cur = 0.0
        for q in range(n_gp):
            _grad(xe, dN, e, q, F)
            Js[q] = _det_inv(F, Finv)
            v_cur += Js[q] * wdet[e, q]
        theta = v_cur / vol0[e]
        theta_out[e] = theta
        pbar = 0.0
        if beta < 1.0 and theta > 0.0:
            U, pbar, d2U = volumetric(kind, theta, p)
            pbar = pbar * (1.0 - beta) + lam_vol[e] / theta
        for q in range(n_gp):
            _grad(xe, dN, e, q, F)
            J = _det_inv(F, Finv)
            jac[e, q] = J
            a0 = fibres[e, q]
            lam2 = 0.0
            for i in range(3):
                s = F[i, 0] * a0[0] + F[i, 1] * a0[1] + F[i, 2] * a0[2]
                fibre_current[e, q, i] = s
                lam2 += s * s
            lam = np.sqrt(lam2)
            fibre_stretch[e, q] = lam
            for i in range(3):
                fibre_current[e, q, i] /= lam if lam > 0.0 else 1.0
            if J <= 0.0:
                for i in range(3):
                    for jj in range(3):
                        cauchy[e, q, i, jj] = np.nan
                continue
            iso_stress(kind, F, a0, act[e], p, P, A, False)
            pq = pbar
            if beta > 0.0:
                U, dUq, d2U = volumetric(kind, J, p)
                pq += beta * dUq
            for i in range(3):
                for jj in range(3):
                    s = 0.0
                    for k in range(3):
                        s += P[i, k] * F[jj, k]
                    cauchy[e, q, i, jj] = s / J + (pq if i == jj else 0.0)
