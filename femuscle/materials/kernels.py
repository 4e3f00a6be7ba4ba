"""Pointwise constitutive kernels (numba): energy, first Piola-Kirchhoff stress, tangent.

Conventions
-----------
``F`` is the deformation gradient (3x3), ``a0`` the unit reference fibre direction, ``act`` the
activation in [0, 1] (used by the muscle law only), ``p`` the parameter vector of the law in the
order of its ``KIND_*`` constant below (``params.py`` builds it). Stresses and tangents are in Pa,
energies in J/m^3. The tangent is ``A[3*i+J, 3*k+L] = d P_iJ / d F_kL``.

Uncoupled laws (``is_uncoupled``) split W = W~(C~) + U(J): :func:`iso_stress_tangent` returns the
isochoric part only, evaluated with the full F (C~ = J^(-2/3) C), and :func:`volumetric` gives
U = K/2 (ln J)^2 with its J-derivatives. The coupled neo-Hookean returns its whole energy from
:func:`iso_stress_tangent` and zeros from :func:`volumetric`.

Method
------
Every energy here is a function phi(y1, y4, y5) of the modified invariants
y1 = J^m1 I1, y4 = J^m4 I4, y5 = J^m5 I5 (I1 = tr C, I4 = a0.C a0, I5 = a0.C^2 a0;
m1 = m4 = -2/3, m5 = -4/3 for the uncoupled laws, m1 = 0 for the coupled neo-Hookean) plus, for
the coupled law, h(J). By the chain rule

    P = sum_a phi_a dy_a + h' dJ
    A = sum_ab phi_ab dy_a (x) dy_b + sum_a phi_a d2y_a + h'' dJ (x) dJ + h' d2J

with dy = J^m dI + m J^(m-1) I dJ and
d2y = J^m d2I + m J^(m-1) (dI (x) dJ + dJ (x) dI) + m (m-1) J^(m-2) I dJ (x) dJ + m J^(m-1) I d2J.
Base derivatives (f = F a0, c = C a0, b = F F^T):
dI1 = 2 F, dI4 = 2 f (x) a0, dI5 = 2 f (x) c + 2 (F c) (x) a0, dJ = J F^-T and
d2I1 = 2 d_ik d_JL, d2I4 = 2 d_ik a_J a_L,
d2I5 = 2 [d_JL f_i f_k + f_i F_kJ a_L + f_k F_iL a_J + b_ik a_J a_L + d_ik (c_J a_L + c_L a_J)],
d2J = J (Finv_Ji Finv_Lk - Finv_Li Finv_Jk).
The tangent is symmetric (it is a Hessian); only the upper triangle is computed and mirrored.

Blemker law (seed 002 eqs. 1-4): phi = W1 + W2 + W3 with
W1 = G1 (y5/y4^2 - 1) (= G1 B1^2; not clamped: Cauchy-Schwarz gives y5 >= y4^2, round-off only),
W2 = G2 arccosh(x)^2, x = (y1 y4 - y5) / (2 sqrt(y4)) (series near x = 1, see curves.acosh2),
W3 = W3(sqrt(y4)) from curves.muscle_w3 / curves.tendon_w3.

No heap allocation: scalar locals and small stack scratch arrays (``_stack.py``); outputs go to
``P`` and ``A``.
If J <= 0 every output is NaN (the caller checks J).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from femuscle.materials._stack import stack_3, stack_3x3, stack_6x9
from femuscle.materials.curves import acosh2, muscle_w3, tendon_w3

#: Uncoupled neo-Hookean: W~ = mu/2 (I1~ - 3), U = K/2 (ln J)^2; p = [mu, K].
KIND_NEO_HOOKEAN = 0
#: FEBio's neo-Hookean: W = mu/2 (I1 - 3) - mu ln J + lam/2 (ln J)^2; p = [mu, lam].
KIND_NEO_HOOKEAN_COUPLED = 1
#: Blemker muscle; p = [G1, G2, sigma_max, lambda_ofl, P1, P2, lambda_star, K, total_fibre_stretch].
KIND_BLEMKER_MUSCLE = 2
#: Blemker tendon/aponeurosis; p = [G1, G2, L1, L2, lambda_star, K, total_fibre_stretch].
KIND_BLEMKER_TENDON = 3

N_KINDS = 4


@njit(cache=True)
def is_uncoupled(kind: int) -> bool:
    """True for laws split into isochoric W~(C~) and volumetric U(J)."""
    return kind != KIND_NEO_HOOKEAN_COUPLED


@njit(cache=True)
def bulk_modulus(kind: int, p: np.ndarray) -> float:
    """K (Pa) of an uncoupled law, lam + 2 mu / 3 (small-strain) for the coupled neo-Hookean."""
    if kind == KIND_NEO_HOOKEAN:
        return p[1]
    if kind == KIND_BLEMKER_MUSCLE:
        return p[7]
    if kind == KIND_BLEMKER_TENDON:
        return p[5]
    return p[1] + 2.0 * p[0] / 3.0


@njit(cache=True)
def volumetric(kind: int, J: float, p: np.ndarray) -> tuple[float, float, float]:
    """(U, dU/dJ, d2U/dJ2) with U = K/2 (ln J)^2 (J/m^3, Pa, Pa); zeros for the coupled law."""
    if kind == KIND_NEO_HOOKEAN_COUPLED:
        return 0.0, 0.0, 0.0
    if J <= 0.0:
        return np.nan, np.nan, np.nan
    K = bulk_modulus(kind, p)
    lj = np.log(J)
    if kind == KIND_NEO_HOOKEAN and p.shape[0] > 2 and p[2] == 1.0:
        # U = K/4 (J^2 - 1 - 2 ln J)
        return 0.25 * K * (J * J - 1.0 - 2.0 * lj), 0.5 * K * (J - 1.0 / J), 0.5 * K * (1.0 + 1.0 / (J * J))
    return 0.5 * K * lj * lj, K * lj / J, K * (1.0 - lj) / (J * J)


@njit(cache=True)
def total_fibre_stretch(kind: int, p: np.ndarray) -> bool:
    """True when the Blemker fibre term W3 is evaluated at the total stretch |F a0| instead of the
    isochoric J^(-1/3) |F a0| (the option ``total_fibre_stretch = 1``; see BlemkerMuscle)."""
    if kind == KIND_BLEMKER_MUSCLE:
        return p.shape[0] > 8 and p[8] == 1.0
    if kind == KIND_BLEMKER_TENDON:
        return p.shape[0] > 6 and p[6] == 1.0
    return False


@njit(cache=True)
def fibre_term(kind: int, lam: float, act: float, p: np.ndarray) -> tuple[float, float, float]:
    """(W3, dW3/dl, d2W3/dl2) of the fibre term at isochoric fibre stretch ``lam``.

    The fibre stress of PHYSICS.md §2 is S = lam * dW3/dl (Pa). Zeros for the neo-Hookean laws.
    """
    if kind == KIND_BLEMKER_MUSCLE:
        return muscle_w3(lam, act, p[2], p[3], p[4], p[5], p[6])
    if kind == KIND_BLEMKER_TENDON:
        return tendon_w3(lam, p[2], p[3], p[4])
    return 0.0, 0.0, 0.0


@njit(cache=True)
def _phi(kind: int, y1: float, y4: float, y5: float, J: float, act: float, p: np.ndarray):
    """Energy phi(y1, y4, y5) + h(J) and its derivatives.

    Returns (W, p1, p4, p5, p11, p14, p15, p44, p45, p55, hJ, hJJ).
    """
    if kind == KIND_NEO_HOOKEAN:
        mu = p[0]
        return (0.5 * mu * (y1 - 3.0), 0.5 * mu, 0.0, 0.0,
                0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    if kind == KIND_NEO_HOOKEAN_COUPLED:
        mu = p[0]
        lam = p[1]
        lj = np.log(J)
        W = 0.5 * mu * (y1 - 3.0) - mu * lj + 0.5 * lam * lj * lj
        hJ = (lam * lj - mu) / J
        hJJ = (lam + mu - lam * lj) / (J * J)
        return (W, 0.5 * mu, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, hJ, hJJ)

    # Blemker muscle / tendon: G1, G2 are p[0], p[1] for both.
    G1 = p[0]
    G2 = p[1]
    r = 1.0 / y4
    r2 = r * r
    # W1 = G1 (y5 / y4^2 - 1)
    W = G1 * (y5 * r2 - 1.0)
    p1 = 0.0
    p4 = -2.0 * G1 * y5 * r2 * r
    p5 = G1 * r2
    p11 = 0.0
    p14 = 0.0
    p15 = 0.0
    p44 = 6.0 * G1 * y5 * r2 * r2
    p45 = -2.0 * G1 * r2 * r
    p55 = 0.0
    # W2 = G2 h(x), x = (y1 y4 - y5) / (2 sqrt(y4)) = y1 sqrt(y4)/2 - y5 / (2 sqrt(y4))
    sq = np.sqrt(y4)
    isq = 1.0 / sq
    x = 0.5 * (y1 * y4 - y5) * isq
    h, dh, d2h = acosh2(x - 1.0)
    x1 = 0.5 * sq
    x4 = 0.25 * (y1 * isq + y5 * isq * r)
    x5 = -0.5 * isq
    x14 = 0.25 * isq
    x44 = -0.125 * y1 * isq * r - 0.375 * y5 * isq * r2
    x45 = 0.25 * isq * r
    W += G2 * h
    g1 = G2 * dh
    g2 = G2 * d2h
    p1 += g1 * x1
    p4 += g1 * x4
    p5 += g1 * x5
    p11 += g2 * x1 * x1
    p14 += g2 * x1 * x4 + g1 * x14
    p15 += g2 * x1 * x5
    p44 += g2 * x4 * x4 + g1 * x44
    p45 += g2 * x4 * x5 + g1 * x45
    p55 += g2 * x5 * x5
    # W3(lambda~), lambda~ = sqrt(y4): d/dy4 = (1 / (2 lambda~)) d/dlambda~
    # (with total_fibre_stretch the caller adds W3(sqrt(I4)) itself)
    if not total_fibre_stretch(kind, p):
        w3, dw3, d2w3 = fibre_term(kind, sq, act, p)
        W += w3
        p4 += 0.5 * dw3 * isq
        p44 += 0.25 * (d2w3 - dw3 * isq) * r
    return (W, p1, p4, p5, p11, p14, p15, p44, p45, p55, 0.0, 0.0)


@njit(cache=True)
def iso_stress_tangent(kind: int, F: np.ndarray, a0: np.ndarray, act: float, p: np.ndarray,
                       P: np.ndarray, A: np.ndarray) -> float:
    """Pointwise part of the law: writes P = dW/dF (Pa, 3x3) and A = dP/dF (Pa, 9x9), returns W.

    Uncoupled laws: the isochoric energy W~(C~) only (W1 + W2 + W3 for Blemker, mu/2 (I1~ - 3)
    for the neo-Hookean). Coupled neo-Hookean: the whole energy. ``a0`` must be a unit vector;
    ``act`` is ignored by laws without activation. J <= 0 gives NaN everywhere.
    """
    return iso_stress(kind, F, a0, act, p, P, A, True)


@njit(cache=True)
def iso_stress(kind: int, F: np.ndarray, a0: np.ndarray, act: float, p: np.ndarray,
               P: np.ndarray, A: np.ndarray, tangent: bool) -> float:
    """:func:`iso_stress_tangent` with A = dP/dF written only when ``tangent`` is true (a
    residual-only evaluation, e.g. a line-search trial, skips the 9x9 tangent: about half the
    element kernel's work); W and P are the same numbers either way."""
    return iso_stress_pressure(kind, F, a0, act, p, P, A, tangent, 0.0)


@njit(cache=True)
def iso_stress_pressure(kind: int, F: np.ndarray, a0: np.ndarray, act: float, p: np.ndarray,
                        P: np.ndarray, A: np.ndarray, tangent: bool, pressure: float) -> float:
    """:func:`iso_stress` whose tangent also holds the initial-stress part of a pressure.

    ``pressure`` (Pa) is the p of a stress term p dJ/dF = p J F^-T that the caller adds to the
    stress itself; here it adds that term's derivative p d2J/dF dF =
    p J (F^-T_iJ F^-T_kL - F^-T_iL F^-T_kJ) to A only, and P and W are :func:`iso_stress`'s. The
    element kernel folds its Q1P0 element pressure in this way: 81 terms per Gauss point instead
    of a term in every entry of the 24 x 24 element block. A pressure of 0 gives
    :func:`iso_stress`'s numbers.
    """
    F00 = F[0, 0]
    F01 = F[0, 1]
    F02 = F[0, 2]
    F10 = F[1, 0]
    F11 = F[1, 1]
    F12 = F[1, 2]
    F20 = F[2, 0]
    F21 = F[2, 1]
    F22 = F[2, 2]
    # cofactors: Finv[J, i] = cof[i, J] / det
    c00 = F11 * F22 - F12 * F21
    c01 = F12 * F20 - F10 * F22
    c02 = F10 * F21 - F11 * F20
    c10 = F02 * F21 - F01 * F22
    c11 = F00 * F22 - F02 * F20
    c12 = F01 * F20 - F00 * F21
    c20 = F01 * F12 - F02 * F11
    c21 = F02 * F10 - F00 * F12
    c22 = F00 * F11 - F01 * F10
    J = F00 * c00 + F01 * c01 + F02 * c02
    if not (J > 0.0):
        for r in range(9):
            P[r // 3, r % 3] = np.nan
            for s in range(9):
                A[r, s] = np.nan
        return np.nan
    iJ = 1.0 / J
    # scratch on the stack (see _stack.py): G = F^-T, f = F a0, c = C a0 = F^T f, fc = F c,
    # b = F F^T, and per-component first derivatives d[., 3i+J]
    G = stack_3x3()
    G[0, 0] = c00 * iJ
    G[0, 1] = c01 * iJ
    G[0, 2] = c02 * iJ
    G[1, 0] = c10 * iJ
    G[1, 1] = c11 * iJ
    G[1, 2] = c12 * iJ
    G[2, 0] = c20 * iJ
    G[2, 1] = c21 * iJ
    G[2, 2] = c22 * iJ
    f = stack_3()
    c = stack_3()
    fc = stack_3()
    b = stack_3x3()
    for i in range(3):
        f[i] = F[i, 0] * a0[0] + F[i, 1] * a0[1] + F[i, 2] * a0[2]
    for i in range(3):
        c[i] = F[0, i] * f[0] + F[1, i] * f[1] + F[2, i] * f[2]
    for i in range(3):
        fc[i] = F[i, 0] * c[0] + F[i, 1] * c[1] + F[i, 2] * c[2]
        for k in range(3):
            b[i, k] = F[i, 0] * F[k, 0] + F[i, 1] * F[k, 1] + F[i, 2] * F[k, 2]
    I1 = b[0, 0] + b[1, 1] + b[2, 2]
    I4 = f[0] * f[0] + f[1] * f[1] + f[2] * f[2]
    I5 = c[0] * c[0] + c[1] * c[1] + c[2] * c[2]

    if kind == KIND_NEO_HOOKEAN_COUPLED:
        m1 = 0.0
    else:
        m1 = -2.0 / 3.0
    m4 = -2.0 / 3.0
    m5 = -4.0 / 3.0
    # y_a = J^m_a I_a:  dy = al dI + be dJ,  d2y = al d2I + ga (dI dJ + dJ dI) + de dJ dJ + be d2J
    al4 = J ** m4
    # y1's factor: J^(-2/3) once more (one power per point, not two), or J^0 = 1 (coupled law)
    al1 = al4 if m1 == m4 else 1.0
    al5 = al4 * al4
    ga1 = m1 * al1 * iJ
    ga4 = m4 * al4 * iJ
    ga5 = m5 * al5 * iJ
    be1 = ga1 * I1
    be4 = ga4 * I4
    be5 = ga5 * I5
    de1 = (m1 - 1.0) * iJ * be1
    de4 = (m4 - 1.0) * iJ * be4
    de5 = (m5 - 1.0) * iJ * be5
    y1 = al1 * I1
    y4 = al4 * I4
    y5 = al5 * I5

    W, p1, p4, p5, p11, p14, p15, p44, p45, p55, hJ, hJJ = _phi(kind, y1, y4, y5, J, act, p)

    cJ = p1 * be1 + p4 * be4 + p5 * be5 + hJ  # coefficient of dJ in P and of d2J in A
    cJJ = p1 * de1 + p4 * de4 + p5 * de5 + hJJ  # extra dJ (x) dJ coefficient
    q1 = p1 * al1
    q4 = p4 * al4
    q5 = p5 * al5
    # fibre term at the total stretch lam = sqrt(I4) (option total_fibre_stretch): W3(sqrt(I4)) adds
    # q4t dI4 to P and c44t dI4 (x) dI4 + q4t d2I4 to A
    c44t = 0.0
    if total_fibre_stretch(kind, p):
        lam = np.sqrt(I4)
        w3, dw3, d2w3 = fibre_term(kind, lam, act, p)
        W += w3
        q4 += 0.5 * dw3 / lam
        c44t = 0.25 * (d2w3 - dw3 / lam) / I4
    r1 = p1 * ga1
    r4 = p4 * ga4
    r5 = p5 * ga5

    # first derivatives per component r = 3i+J: rows dI4, dI5, dJ, dy1, dy4, dy5
    # (dI1 = 2 F is read from F itself)
    d = stack_6x9()
    for i in range(3):
        for jj in range(3):
            r = 3 * i + jj
            dI4 = 2.0 * f[i] * a0[jj]
            dI5 = 2.0 * (f[i] * c[jj] + fc[i] * a0[jj])
            dJ = J * G[i, jj]
            d[0, r] = dI4
            d[1, r] = dI5
            d[2, r] = dJ
            d[3, r] = 2.0 * al1 * F[i, jj] + be1 * dJ
            d[4, r] = al4 * dI4 + be4 * dJ
            d[5, r] = al5 * dI5 + be5 * dJ
            P[i, jj] = 2.0 * q1 * F[i, jj] + q4 * dI4 + q5 * dI5 + cJ * dJ
    if not tangent:
        return W

    cJp = cJ + pressure  # the d2J coefficient, with the caller's pressure
    for r in range(9):
        i = r // 3
        jj = r - 3 * i
        dI1r = 2.0 * F[i, jj]
        dI4r = d[0, r]
        dI5r = d[1, r]
        dJr = d[2, r]
        dy1r = d[3, r]
        dy4r = d[4, r]
        dy5r = d[5, r]
        # phi_ab dy_a(r), contracted later with dy_b(s)
        e1 = p11 * dy1r + p14 * dy4r + p15 * dy5r
        e4 = p14 * dy1r + p44 * dy4r + p45 * dy5r
        e5 = p15 * dy1r + p45 * dy4r + p55 * dy5r
        # dI (x) dJ + dJ (x) dI terms and dJ (x) dJ: row-r factors
        t1 = r1 * dI1r + r4 * dI4r + r5 * dI5r + cJJ * dJr
        c4r = c44t * dI4r
        for s in range(r, 9):
            k = s // 3
            ll = s - 3 * k
            dJs = d[2, s]
            v = e1 * d[3, s] + e4 * d[4, s] + e5 * d[5, s] + c4r * d[0, s]
            v += t1 * dJs + dJr * (r1 * 2.0 * F[k, ll] + r4 * d[0, s] + r5 * d[1, s])
            # second derivatives of the invariants
            aa = a0[jj] * a0[ll]
            d2I5 = f[i] * F[k, jj] * a0[ll] + f[k] * F[i, ll] * a0[jj] + b[i, k] * aa
            if jj == ll:
                d2I5 += f[i] * f[k]
            if i == k:
                d2I5 += c[jj] * a0[ll] + c[ll] * a0[jj]
                v += 2.0 * q4 * aa
                if jj == ll:
                    v += 2.0 * q1
            v += 2.0 * q5 * d2I5
            v += cJp * J * (G[i, jj] * G[k, ll] - G[i, ll] * G[k, jj])
            A[r, s] = v
            A[s, r] = v
    return W
