"""Numba kernels of the Q2P1 macro element: triquadratic displacement, discontinuous linear
dilatation and pressure (Hu-Washizu three-field form, condensed per element).

For an uncoupled law W = W~(C~) + U(J) the three-field functional with theta_h, p_h in P1 (the
linear functions of the reference coordinates, 4 coefficients per element) is made stationary
in p_h by theta_h = the L2 projection of J onto P1 (theta_h = phi . c, c = M^-1 int phi J dV,
M = int phi phi^T dV), and in theta_h by p_h = the projection of U'(theta_h). What is left is a
function of the displacement only:

    Pi_e(u) = int W~ dV + int U(theta_h) dV,

with gradient  f_a = int P~ grad0 N_a dV + int p_h J n_a dV  (p_h = phi . M^-1 int U'(theta_h) phi dV,
n_a = F^-T grad0 N_a) and exact Hessian = the isochoric material and geometric tangent
+ int p_h J (n_a (x) n_b - n_b (x) n_a) dV (added to the law's 9x9 tangent at each point)
+ G^T M^-1 H M^-1 G, with G = int phi (J n)^T dV (4 x 81) and H = int U''(theta_h) phi phi^T dV.
With phi = [1] this is the Q1P0 element of ``femuscle.fem.kernels`` (theta = v/V, p = U'(theta)).
Q2P1 is inf-sup stable (Boffi, Brezzi & Fortin 2013, Mixed Finite Element Methods, sec. 8.6), so a
large bulk modulus does not lock.

Element dofs: 81, local dof = 3 m + i (macro node m, component i). Material, fibre and activation
of Gauss point (s, q) are those of hex8 cell ``sub[e, s]`` at its Gauss point q.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from femuscle.fem.kernels import _det_inv
from femuscle.materials.kernels import iso_stress, iso_stress_pressure, volumetric

NPG = 64  # composite Gauss points per macro element
NND = 27
NDF = 81


@nb.njit(cache=True, inline="always")
def _kinematics(x, cells27, dN, e, g, F, Finv, nsp):
    """F, F^-1 and the spatial gradients nsp (27, 3) at Gauss point g of macro element e;
    returns J (0 for a singular F, nsp then unset)."""
    for i in range(3):
        for jj in range(3):
            s = 0.0
            for a in range(NND):
                s += x[cells27[e, a], i] * dN[e, g, a, jj]
            F[i, jj] = s
    det = _det_inv(F, Finv)
    if det == 0.0:
        return 0.0
    for a in range(NND):
        for i in range(3):
            s = 0.0
            for jj in range(3):
                s += dN[e, g, a, jj] * Finv[jj, i]
            nsp[a, i] = s
    return det


@nb.njit(cache=True, inline="always")
def _p1(phi, e, g, coef):
    """Value of the P1 field with coefficients coef (4,) at Gauss point g of element e."""
    return phi[e, g, 0] * coef[0] + phi[e, g, 1] * coef[1] + phi[e, g, 2] * coef[2] + phi[e, g, 3] * coef[3]


@nb.njit(cache=True, inline="always")
def _sym4_solve(minv, e, v, out):
    for r in range(4):
        s = 0.0
        for c in range(4):
            s += minv[e, r, c] * v[c]
        out[r] = s


@nb.njit(cache=True, parallel=True)
def element_forces_q2p1(
    x, cells27, sub, dN, wdet, phi, minv, kinds, params, mat_of_cell, fibres, act, want_tangent,
    fe, ke, energy, min_j,
):
    """Residual (internal force) and tangent of every Q2P1 macro element.

    x (N, 3) current nodal positions (m); cells27 (E, 27) and sub (E, 8) int64 (femuscle.fem.hex27);
    dN (E, 64, 27, 3) reference gradients (1/m); wdet (E, 64) weights (m^3); phi (E, 64, 4) pressure
    basis; minv (E, 4, 4) (1/m^3); kinds, params: material tables; mat_of_cell (C,) int64, fibres
    (C, 8, 3), act (C,) per hex8 cell. Outputs: fe (E, 81) (N); ke (E, 81, 81) (N/m) when
    want_tangent; energy (E,) (J); min_j (E,) the smallest of the pointwise J and the projected
    dilatation theta_h over the element's Gauss points (<= 0: the state is not admissible)."""
    n_el = cells27.shape[0]
    for e in nb.prange(n_el):
        F = np.empty((3, 3))
        Finv = np.empty((3, 3))
        P = np.empty((3, 3))
        A = np.empty((9, 9))
        nsp = np.empty((NND, 3))
        T = np.empty((NND, 3, 9))
        G = np.zeros((4, NDF))
        b = np.zeros(4)
        c = np.empty(4)
        q = np.zeros(4)
        pbar = np.empty(4)
        H = np.zeros((4, 4))
        f_loc = fe[e]
        f_loc[:] = 0.0
        k_loc = ke[e]
        if want_tangent:
            k_loc[:, :] = 0.0
        w_e = 0.0
        jmin = 1e300
        # pass 1: the projected dilatation theta_h = phi . M^-1 int phi J dV and G
        for g in range(NPG):
            J = _kinematics(x, cells27, dN, e, g, F, Finv, nsp)
            if J < jmin:
                jmin = J
            wj = J * wdet[e, g]
            for r in range(4):
                b[r] += phi[e, g, r] * wj
                for a in range(NND):
                    for i in range(3):
                        G[r, 3 * a + i] += phi[e, g, r] * wj * nsp[a, i]
        _sym4_solve(minv, e, b, c)
        for g in range(NPG):
            th = _p1(phi, e, g, c)
            if th < jmin:
                jmin = th
            if th <= 0.0:
                continue
            kind = kinds[mat_of_cell[sub[e, g // 8]]]
            U, dU, d2U = volumetric(kind, th, params[mat_of_cell[sub[e, g // 8]]])
            w = wdet[e, g]
            w_e += U * w
            for r in range(4):
                q[r] += dU * phi[e, g, r] * w
                for s_ in range(4):
                    H[r, s_] += d2U * phi[e, g, r] * phi[e, g, s_] * w
        _sym4_solve(minv, e, q, pbar)
        # pass 2: isochoric stress and tangent, the pressure p_h at each point
        for g in range(NPG):
            cell = sub[e, g // 8]
            m = mat_of_cell[cell]
            kind = kinds[m]
            p = params[m]
            wq = wdet[e, g]
            J = _kinematics(x, cells27, dN, e, g, F, Finv, nsp)
            if J <= 0.0:
                continue
            ph = _p1(phi, e, g, pbar)
            # the pressure's initial-stress tangent p_h J (n_a (x) n_b - n_b (x) n_a) is folded
            # into A as p_h d2J/dF dF by the law (81 terms per point, not one per 81 x 81 entry)
            W = iso_stress_pressure(kind, F, fibres[cell, g % 8], act[cell], p, P, A, want_tangent, ph)
            w_e += W * wq
            for a in range(NND):
                for i in range(3):
                    s = 0.0
                    for jj in range(3):
                        s += P[i, jj] * dN[e, g, a, jj]
                    f_loc[3 * a + i] += (s + ph * J * nsp[a, i]) * wq
            if want_tangent:
                for a in range(NND):
                    for i in range(3):
                        for kl in range(9):
                            s = 0.0
                            for jj in range(3):
                                s += dN[e, g, a, jj] * A[3 * i + jj, kl]
                            T[a, i, kl] = s
                for a in range(NND):
                    for i in range(3):
                        r = 3 * a + i
                        for bb in range(a, NND):
                            for k in range(3):
                                s = 0.0
                                for L in range(3):
                                    s += T[a, i, 3 * k + L] * dN[e, g, bb, L]
                                k_loc[r, 3 * bb + k] += s * wq
        if want_tangent:
            # mirror the upper node blocks, then add the symmetric volumetric part G^T M^-1 H M^-1 G
            for a in range(NND):
                for bb in range(a + 1, NND):
                    for i in range(3):
                        for k in range(3):
                            k_loc[3 * bb + k, 3 * a + i] = k_loc[3 * a + i, 3 * bb + k]
            MH = np.empty((4, 4))
            for r in range(4):
                for s_ in range(4):
                    t = 0.0
                    for k in range(4):
                        t += minv[e, r, k] * H[k, s_]
                    MH[r, s_] = t
            C = np.empty((4, 4))  # M^-1 H M^-1 (symmetric)
            for r in range(4):
                for s_ in range(4):
                    t = 0.0
                    for k in range(4):
                        t += MH[r, k] * minv[e, k, s_]
                    C[r, s_] = t
            CG = np.empty((4, NDF))
            for r in range(4):
                for col in range(NDF):
                    t = 0.0
                    for k in range(4):
                        t += C[r, k] * G[k, col]
                    CG[r, col] = t
            for r in range(NDF):
                for col in range(NDF):
                    t = 0.0
                    for k in range(4):
                        t += G[k, r] * CG[k, col]
                    k_loc[r, col] += t
        energy[e] = w_e
        min_j[e] = jmin


@nb.njit(cache=True, parallel=True)
def gauss_point_output_q2p1(x, cells27, sub, dN, wdet, phi, minv, kinds, params, mat_of_cell, fibres, act,
                            cauchy, jac, fibre_stretch, fibre_current, theta_out, theta_h_out):
    """Per hex8 cell and its Gauss point q: Cauchy stress (Pa), the pointwise J of the quadratic
    field, fibre stretch |F a0|, current unit fibre direction; per cell the volume ratio
    theta = v/V of the sub-cell under the quadratic field, and per Gauss point the projected
    dilatation theta_h. Arrays are indexed by hex8 cell (C, 8, ...)."""
    n_el = cells27.shape[0]
    for e in nb.prange(n_el):
        F = np.empty((3, 3))
        Finv = np.empty((3, 3))
        P = np.empty((3, 3))
        A = np.empty((9, 9))
        nsp = np.empty((NND, 3))
        b = np.zeros(4)
        c = np.empty(4)
        q = np.zeros(4)
        pbar = np.empty(4)
        vcur = np.zeros(8)
        vref = np.zeros(8)
        for g in range(NPG):
            J = _kinematics(x, cells27, dN, e, g, F, Finv, nsp)
            for r in range(4):
                b[r] += phi[e, g, r] * J * wdet[e, g]
            vcur[g // 8] += J * wdet[e, g]
            vref[g // 8] += wdet[e, g]
        _sym4_solve(minv, e, b, c)
        for g in range(NPG):
            th = _p1(phi, e, g, c)
            theta_h_out[sub[e, g // 8], g % 8] = th
            m = mat_of_cell[sub[e, g // 8]]
            if th > 0.0:
                U, dU, d2U = volumetric(kinds[m], th, params[m])
            else:
                dU = np.nan
            for r in range(4):
                q[r] += dU * phi[e, g, r] * wdet[e, g]
        _sym4_solve(minv, e, q, pbar)
        for s in range(8):
            theta_out[sub[e, s]] = vcur[s] / vref[s]
        for g in range(NPG):
            cell = sub[e, g // 8]
            qq = g % 8
            m = mat_of_cell[cell]
            J = _kinematics(x, cells27, dN, e, g, F, Finv, nsp)
            jac[cell, qq] = J
            a0 = fibres[cell, qq]
            lam2 = 0.0
            for i in range(3):
                s_ = F[i, 0] * a0[0] + F[i, 1] * a0[1] + F[i, 2] * a0[2]
                fibre_current[cell, qq, i] = s_
                lam2 += s_ * s_
            lam = np.sqrt(lam2)
            fibre_stretch[cell, qq] = lam
            for i in range(3):
                fibre_current[cell, qq, i] /= lam if lam > 0.0 else 1.0
            if J <= 0.0:
                for i in range(3):
                    for jj in range(3):
                        cauchy[cell, qq, i, jj] = np.nan
                continue
            iso_stress(kinds[m], F, a0, act[cell], params[m], P, A, False)
            ph = _p1(phi, e, g, pbar)
            for i in range(3):
                for jj in range(3):
                    s_ = 0.0
                    for k in range(3):
                        s_ += P[i, k] * F[jj, k]
                    cauchy[cell, qq, i, jj] = s_ / J + (ph if i == jj else 0.0)
