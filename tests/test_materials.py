"""Constitutive laws: stress = d(energy)/dF and tangent = d(stress)/dF by central finite
differences, reference and pure-fibre-stretch states, symmetry, W3 = integral of eqs. 3/4,
parameter validation.

Tolerance used throughout for FD comparisons (``_assert_close``): max |analytic - FD| <=
1e-6 * max(max |FD|, floor), where the floor is the smallest modulus of the part being checked
(min(G1, G2) or mu for the isochoric part, K for the volumetric part), so a part whose values are
all near zero (the reference state) is still checked against its own stiffness scale.
"""

from __future__ import annotations

import dataclasses
import math
import zlib

import numpy as np
import pytest
from scipy.integrate import quad

from femuscle.errors import ParameterError
from femuscle.materials import (
    MATERIALS,
    BlemkerMuscle,
    BlemkerTendon,
    NeoHookean,
    NeoHookeanCoupled,
    check_activation,
    evaluate,
    fibre_term,
    iso_stress_tangent,
    make_material,
    volumetric,
)

RTOL = 1.0e-6
H = 1.0e-6  # FD step on the entries of F (F = O(1)); round-off ~ eps W / H, truncation ~ H^2


# ---------------------------------------------------------------- independent curves (PHYSICS §2)
def f_active_ref(t: float) -> float:
    if 0.4 < t <= 0.6:
        return 9.0 * (t - 0.4) ** 2
    if 0.6 < t < 1.4:
        return 1.0 - 4.0 * (1.0 - t) ** 2
    if 1.4 <= t < 1.6:
        return 9.0 * (t - 1.6) ** 2
    return 0.0


def f_passive_ref(lam: float, m: BlemkerMuscle) -> float:
    t = lam / m.lambda_ofl
    ts = m.lambda_star / m.lambda_ofl
    if lam <= m.lambda_ofl:
        return 0.0
    if lam < m.lambda_star:
        return m.P1 * (math.exp(m.P2 * (t - 1.0)) - 1.0)
    P3 = m.P1 * m.P2 * math.exp(m.P2 * (ts - 1.0))
    P4 = m.P1 * (math.exp(m.P2 * (ts - 1.0)) - 1.0) - P3 * ts
    return P3 * t + P4


def sigma_tendon_ref(lam: float, t: BlemkerTendon) -> float:
    if lam <= 1.0:
        return 0.0
    if lam < t.lambda_star:
        return t.L1 * (math.exp(t.L2 * (lam - 1.0)) - 1.0)
    L3 = t.L1 * t.L2 * math.exp(t.L2 * (t.lambda_star - 1.0))
    L4 = t.L1 * (math.exp(t.L2 * (t.lambda_star - 1.0)) - 1.0) - L3 * t.lambda_star
    return L3 * lam + L4


def dW3_ref(mat, lam: float, act: float) -> float:
    """dW3/dlambda~ from eqs. 3 / 4 of seed 002."""
    if isinstance(mat, BlemkerMuscle):
        return mat.sigma_max * (act * f_active_ref(lam / mat.lambda_ofl)
                                + f_passive_ref(lam, mat)) / mat.lambda_ofl
    return sigma_tendon_ref(lam, mat) / lam


# ---------------------------------------------------------------- helpers
def _kinks(mat) -> list[float]:
    """Isochoric fibre stretches where the law's tangent jumps (PHYSICS.md §2)."""
    if isinstance(mat, BlemkerMuscle):
        return [mat.lambda_ofl * t for t in (0.4, 0.6, 1.0, 1.4, 1.6)] + [mat.lambda_star]
    if isinstance(mat, BlemkerTendon):
        return [1.0, mat.lambda_star]
    return []


def _floor(mat) -> float:
    if isinstance(mat, (NeoHookean, NeoHookeanCoupled)):
        return mat.mu
    return min(mat.G1, mat.G2)


def _lam_tilde(F: np.ndarray, a0: np.ndarray) -> float:
    J = np.linalg.det(F)
    return J ** (-1.0 / 3.0) * np.linalg.norm(F @ a0)


def _random_cases(mat, n: int, seed: int, spread: float, margin: float = 2.0e-3):
    """n (F, a0, act) with J in [0.97, 1.03], random fibre, lambda~ >= margin from every kink."""
    rng = np.random.default_rng(seed)
    kinks = _kinks(mat)
    out = []
    while len(out) < n:
        F = np.eye(3) + spread * rng.standard_normal((3, 3))
        J = np.linalg.det(F)
        if J < 0.3:
            continue
        F *= (rng.uniform(0.97, 1.03) / J) ** (1.0 / 3.0)
        a0 = rng.standard_normal(3)
        a0 /= np.linalg.norm(a0)
        lt = _lam_tilde(F, a0)
        if any(abs(lt - k) < margin for k in kinks):
            continue
        act = float(rng.uniform(0.0, 1.0)) if isinstance(mat, BlemkerMuscle) else 0.0
        out.append((F, a0, act))
    return out


def _fd_iso(mat, F, a0, act):
    """Central FD of W_iso -> P and of P_iso -> A (column s = d/dF_s)."""
    Pf = np.empty(9)
    Af = np.empty((9, 9))
    for s in range(9):
        E = np.zeros(9)
        E[s] = H
        E = E.reshape(3, 3)
        Wp, Pp, *_ = evaluate(mat, F + E, a0, act)
        Wm, Pm, *_ = evaluate(mat, F - E, a0, act)
        Pf[s] = (Wp - Wm) / (2.0 * H)
        Af[:, s] = (Pp - Pm).ravel() / (2.0 * H)
    return Pf.reshape(3, 3), Af


def _assert_close(got, ref, floor, what):
    err = float(np.max(np.abs(np.asarray(got) - np.asarray(ref))))
    scale = max(float(np.max(np.abs(ref))), floor)
    assert err <= RTOL * scale, f"{what}: max error {err:.3e} > {RTOL:g} * {scale:.3e}"


LAWS = {
    "neo_hookean": (NeoHookean(mu=1.0e3, bulk_modulus=1.0e6), 0.3),
    "neo_hookean_coupled": (NeoHookeanCoupled(mu=1.0e3, lam=5.0e4), 0.3),
    "muscle_seed": (BlemkerMuscle(), 0.25),
    # shear-dominated, shifted curves: the W1/W2 terms are not hidden under sigma_max
    "muscle_shear": (BlemkerMuscle(G1=2.0e5, G2=1.0e5, sigma_max=1.0e3, lambda_ofl=0.9,
                                   lambda_star=1.25), 0.25),
    "tendon_toe": (BlemkerTendon(), 0.04),
    "tendon_wide": (BlemkerTendon(lambda_star=1.1), 0.08),
    # the fibre term at the total stretch |F a0| (option total_fibre_stretch = 1)
    "muscle_total_stretch": (BlemkerMuscle(total_fibre_stretch=1.0), 0.25),
    "tendon_total_stretch": (BlemkerTendon(lambda_star=1.1, total_fibre_stretch=1.0), 0.08),
}


# ---------------------------------------------------------------- FD checks at random states
@pytest.mark.parametrize("name", list(LAWS))
def test_isochoric_stress_and_tangent_match_finite_differences(name):
    mat, spread = LAWS[name]
    cases = _random_cases(mat, 50, seed=zlib.crc32(name.encode()), spread=spread)
    lts = []
    for F, a0, act in cases:
        W, P, A, *_ = evaluate(mat, F, a0, act)
        Pf, Af = _fd_iso(mat, F, a0, act)
        _assert_close(P, Pf, _floor(mat), f"{name} P at F={F.tolist()}, a0={a0}, a={act}")
        _assert_close(A, Af, _floor(mat), f"{name} A at F={F.tolist()}, a0={a0}, a={act}")
        lts.append(_lam_tilde(F, a0))
    if not isinstance(mat, (NeoHookean, NeoHookeanCoupled)):
        # the sample must cover more than one piece of the fibre curve
        k = sorted(_kinks(mat))
        pieces = {int(np.searchsorted(k, lt)) for lt in lts}
        assert len(pieces) >= 3, f"{name}: samples cover only pieces {pieces} of {k}"


@pytest.mark.parametrize("name", list(LAWS))
def test_energy_matches_invariant_definitions(name):
    """W from the definitions of PHYSICS.md §1-2 written with numpy here: B1 = sqrt(I5~/I4~^2 - 1),
    B2 = arccosh((I1~ I4~ - I5~)/(2 sqrt I4~)), W3 by quad of eq. 3/4 (the FD tests only show
    that P and A are consistent with W; this pins W itself)."""
    mat, spread = LAWS[name]
    for F, a0, act in _random_cases(mat, 20, seed=41, spread=spread):
        J = np.linalg.det(F)
        C = F.T @ F
        Ct = J ** (-2.0 / 3.0) * C
        I1, I4, I5 = np.trace(Ct), a0 @ Ct @ a0, a0 @ Ct @ Ct @ a0
        if isinstance(mat, NeoHookean):
            ref = 0.5 * mat.mu * (I1 - 3.0)
        elif isinstance(mat, NeoHookeanCoupled):
            ref = 0.5 * mat.mu * (np.trace(C) - 3.0) - mat.mu * math.log(J) \
                + 0.5 * mat.lam * math.log(J) ** 2
        else:
            B1sq = I5 / I4**2 - 1.0
            B2 = math.acosh(max((I1 * I4 - I5) / (2.0 * math.sqrt(I4)), 1.0))
            lam0 = mat.lambda_ofl if isinstance(mat, BlemkerMuscle) else 1.0
            # W3 at the isochoric stretch sqrt(I4~), or at the total sqrt(I4) with the option
            lam_f = math.sqrt(a0 @ C @ a0) if mat.total_fibre_stretch else math.sqrt(I4)
            W3, _ = quad(lambda l: dW3_ref(mat, l, act), lam0, lam_f,
                         points=_kinks(mat), epsabs=0.0, epsrel=1e-13, limit=200)
            ref = mat.G1 * B1sq + mat.G2 * B2**2 + W3
        W = evaluate(mat, F, a0, act)[0]
        assert W == pytest.approx(ref, rel=1e-10, abs=1e-10 * _floor(mat))


@pytest.mark.parametrize("name", list(LAWS))
def test_volumetric_part_matches_finite_differences(name):
    mat, _ = LAWS[name]
    p = mat.to_array()
    rng = np.random.default_rng(7)
    if not mat.uncoupled:
        assert volumetric(mat.kind, 1.05, p) == (0.0, 0.0, 0.0)
        return
    K = mat.bulk_modulus
    h = 1.0e-6
    for J in rng.uniform(0.9, 1.1, 50):
        U, dU, d2U = volumetric(mat.kind, J, p)
        assert U == pytest.approx(0.5 * K * math.log(J) ** 2, rel=1e-14)
        Up, dUp, _ = volumetric(mat.kind, J + h, p)
        Um, dUm, _ = volumetric(mat.kind, J - h, p)
        _assert_close(dU, (Up - Um) / (2 * h), K, f"{name} dU/dJ at J={J}")
        _assert_close(d2U, (dUp - dUm) / (2 * h), K, f"{name} d2U/dJ2 at J={J}")


@pytest.mark.parametrize("name", ["neo_hookean", "muscle_seed", "tendon_toe"])
def test_total_stress_of_uncoupled_law_is_gradient_of_total_energy(name):
    """P_iso + U'(J) J F^-T = d(W_iso + U)/dF: the split adds up (volumetric via det F)."""
    mat, spread = LAWS[name]
    for F, a0, act in _random_cases(mat, 10, seed=3, spread=spread):
        _, P, _, _, dU, _ = evaluate(mat, F, a0, act)
        Ptot = P + dU * np.linalg.det(F) * np.linalg.inv(F).T
        Pf = np.empty(9)
        for s in range(9):
            E = np.zeros(9)
            E[s] = H
            E = E.reshape(3, 3)
            Wp, _, _, Up, _, _ = evaluate(mat, F + E, a0, act)
            Wm, _, _, Um, _, _ = evaluate(mat, F - E, a0, act)
            Pf[s] = (Wp + Up - Wm - Um) / (2 * H)
        _assert_close(Ptot, Pf.reshape(3, 3), mat.bulk_modulus * 1e-3, f"{name} total P")


# ---------------------------------------------------------------- special states
def _kink_at_reference(mat) -> bool:
    return any(abs(k - 1.0) < 1e-12 for k in _kinks(mat))


def _one_sided_tangent_check(mat, F, a0, act, n_dir=10, seed=0):
    """A : D against a one-sided, second-order FD of P along directions D that shorten the fibre.

    Used where lambda~ sits exactly on a kink of the fibre curve (F = I with lambda_ofl = 1, and
    the tendon's lambda~ = 1): central FD would average the two one-sided slopes. The kernel's
    convention there is the branch below the kink (f_passive / sigma_tendon = 0 at lambda~ = 1),
    so its tangent must equal the derivative from the shortening side.
    """
    rng = np.random.default_rng(seed)
    _, P0, A, *_ = evaluate(mat, F, a0, act)
    h = 1.0e-5
    Finv = np.linalg.inv(F)
    checked = 0
    for _ in range(n_dir):
        D = rng.standard_normal((3, 3))
        D /= np.linalg.norm(D)
        # first-order change of lambda~ = J^-1/3 |F a0| along D (of |F a0| with the total-stretch option)
        dl = (F @ a0) @ (D @ a0) / np.linalg.norm(F @ a0) ** 2
        if not mat.total_fibre_stretch:
            dl -= np.trace(Finv @ D) / 3.0
        if abs(dl) < 0.05:
            continue
        if dl > 0:
            D = -D
        P1 = evaluate(mat, F + h * D, a0, act)[1]
        P2 = evaluate(mat, F + 2 * h * D, a0, act)[1]
        dP = (-3.0 * P0 + 4.0 * P1 - P2) / (2.0 * h)
        _assert_close((A @ D.ravel()).reshape(3, 3), dP, _floor(mat),
                      f"{type(mat).__name__} one-sided A:D at lambda~ on a kink")
        checked += 1
    assert checked >= 3, f"only {checked} directions checked"


@pytest.mark.parametrize("name", list(LAWS))
def test_reference_state_is_stress_free_without_activation(name):
    """F = I, a = 0: W = 0 and P_iso = 0 for every law (not for muscle_shear: lambda_ofl = 0.9
    makes F = I a passively stretched state), and the tangent there matches FD (one-sided where
    lambda~ = 1 is a kink of the fibre curve)."""
    mat, _ = LAWS[name]
    rng = np.random.default_rng(11)
    for trial in range(5):
        a0 = rng.standard_normal(3)
        a0 /= np.linalg.norm(a0)
        W, P, A, U, dU, _ = evaluate(mat, np.eye(3), a0, 0.0)
        assert U == 0.0 and dU == 0.0
        if not (isinstance(mat, BlemkerMuscle) and mat.lambda_ofl != 1.0):
            assert abs(W) <= 1e-12 * _floor(mat)
            assert np.max(np.abs(P)) <= 1e-12 * _floor(mat)
        if _kink_at_reference(mat):
            _one_sided_tangent_check(mat, np.eye(3), a0, 0.0, seed=trial)
        else:
            _, Af = _fd_iso(mat, np.eye(3), a0, 0.0)
            _assert_close(A, Af, _floor(mat), f"{name} A at F = I")


@pytest.mark.parametrize("lambda_ofl", [1.0, 0.9, 1.1])
@pytest.mark.parametrize("act", [0.2, 1.0])
def test_activated_reference_state_prestress(lambda_ofl, act):
    """At F = I: P_iso = S (a0 (x) a0 - I/3), S = W3'(1) (PHYSICS §2: sigma_f = dev(S a (x) a)).

    For lambda_ofl = 1 and a = 0.2 this is sigma_max a f_active(1) = 60 kPa (PHYSICS §3).
    """
    mat = BlemkerMuscle(lambda_ofl=lambda_ofl)
    a0 = np.array([0.3, -0.5, 0.8])
    a0 /= np.linalg.norm(a0)
    S = dW3_ref(mat, 1.0, act)
    if lambda_ofl == 1.0 and act == 0.2:
        assert S == pytest.approx(6.0e4, rel=1e-14)
    _, P, A, *_ = evaluate(mat, np.eye(3), a0, act)
    expect = S * (np.outer(a0, a0) - np.eye(3) / 3.0)
    np.testing.assert_allclose(P, expect, rtol=0, atol=1e-10 * S)
    if _kink_at_reference(mat):
        _one_sided_tangent_check(mat, np.eye(3), a0, act)
    else:
        _, Af = _fd_iso(mat, np.eye(3), a0, act)
        _assert_close(A, Af, mat.G1, "A at activated reference")


def _pure_fibre_stretch(a0: np.ndarray, lam: float, J: float) -> np.ndarray:
    """Isochoric stretch lam along a0 (lateral lam^-1/2) times a dilatation J."""
    M = np.outer(a0, a0)
    return J ** (1.0 / 3.0) * (lam * M + lam ** -0.5 * (np.eye(3) - M))


@pytest.mark.parametrize("name,lams", [
    ("muscle_seed", [0.5, 0.8, 1.2, 1.3, 1.5, 1.7]),
    ("muscle_shear", [0.8, 1.0, 1.2, 1.3]),
    ("tendon_toe", [0.98, 1.01, 1.02, 1.06]),
    ("tendon_wide", [1.05, 1.2]),
])
def test_pure_fibre_stretch_x_equals_one_and_tangent_matches_fd(name, lams):
    """x = (I1~ I4~ - I5~)/(2 sqrt(I4~)) = 1 exactly: W2's derivatives need their limits."""
    mat, _ = LAWS[name]
    rng = np.random.default_rng(5)
    for lam in lams:
        for act in ([0.0, 0.2, 1.0] if isinstance(mat, BlemkerMuscle) else [0.0]):
            a0 = rng.standard_normal(3)
            a0 /= np.linalg.norm(a0)
            F = _pure_fibre_stretch(a0, lam, J=1.01)
            Ct = np.linalg.det(F) ** (-2 / 3) * F.T @ F
            y1, y4, y5 = np.trace(Ct), a0 @ Ct @ a0, a0 @ Ct @ Ct @ a0
            assert (y1 * y4 - y5) / (2 * math.sqrt(y4)) == pytest.approx(1.0, abs=1e-14)
            W, P, A, *_ = evaluate(mat, F, a0, act)
            # only W3 is active: W = W3(lam), P from the fibre term alone
            assert W == pytest.approx(fibre_term(mat.kind, lam, act, mat.to_array())[0],
                                      rel=1e-12, abs=1e-9 * _floor(mat))
            Pf, Af = _fd_iso(mat, F, a0, act)
            _assert_close(P, Pf, _floor(mat), f"{name} P, pure fibre stretch {lam}, a={act}")
            _assert_close(A, Af, _floor(mat), f"{name} A, pure fibre stretch {lam}, a={act}")


def test_cross_fibre_stiffness_at_fibre_stretch_is_not_lost():
    """The B2 term must stiffen cross-fibre shear even at x = 1 (h'(1) = 2, not 0 or NaN)."""
    mat = BlemkerMuscle(G1=1.0, G2=1.0e3, sigma_max=1.0)
    F = _pure_fibre_stretch(np.array([1.0, 0.0, 0.0]), 1.2, 1.0)
    _, _, A, *_ = evaluate(mat, F, (1, 0, 0), 0.0)
    assert np.all(np.isfinite(A))
    # dP_23/dF_23 of W2 ~ 2 G2 (lateral stretch lam^-1/2 enters); must be of order G2
    assert A[5, 5] > 0.5 * mat.G2


def test_acosh2_against_mpmath_across_the_series_switch():
    """h(x) = arccosh(x)^2, h', h'' against 30-digit mpmath on both sides of s = x - 1 = 0.01,
    including the limits h'(1) = 2, h''(1) = -2/3 (the FD tests cannot see a wrong but
    self-consistent series; this can)."""
    import mpmath

    from femuscle.materials.curves import acosh2

    mpmath.mp.dps = 30
    h0, dh0, d2h0 = acosh2(0.0)
    assert h0 == 0.0 and dh0 == 2.0 and d2h0 == pytest.approx(-2.0 / 3.0, rel=1e-15)
    assert acosh2(-1e-15) == acosh2(0.0)  # round-off below x = 1 is clamped
    for sv in [1e-12, 1e-6, 1e-4, 3e-3, 0.0099999, 0.01, 0.0100001, 0.05, 0.3, 2.0, 10.0]:
        x = mpmath.mpf(1) + mpmath.mpf(sv)
        f = lambda t: mpmath.acosh(t) ** 2  # noqa: E731
        ref = (f(x), mpmath.diff(f, x), mpmath.diff(f, x, 2))
        got = acosh2(sv)
        for k in range(3):
            assert got[k] == pytest.approx(float(ref[k]), rel=2e-13), (sv, k, got[k], ref[k])


@pytest.mark.parametrize("name", ["neo_hookean", "muscle_seed", "tendon_total_stretch"])
def test_a_pressure_adds_its_initial_stress_tangent_only(name):
    """iso_stress_pressure (the element kernel folds the Q1P0 element pressure in there) gives
    iso_stress's W and P bitwise, and its tangent minus iso_stress's equals a central finite
    difference of the pressure's stress p dJ/dF = p J F^-T (p = 3e4 Pa)."""
    from femuscle.materials.kernels import iso_stress, iso_stress_pressure

    mat, spread = LAWS[name]
    p = mat.to_array()
    pressure = 3.0e4
    for F, a0, act in _random_cases(mat, 10, seed=7, spread=spread):
        P0, A0, P1, A1 = np.zeros((3, 3)), np.zeros((9, 9)), np.zeros((3, 3)), np.zeros((9, 9))
        W0 = iso_stress(mat.kind, F, a0, act, p, P0, A0, True)
        W1 = iso_stress_pressure(mat.kind, F, a0, act, p, P1, A1, True, pressure)
        assert W1 == W0 and np.array_equal(P1, P0)
        fd = np.empty((9, 9))
        for s_ in range(9):
            E = np.zeros(9)
            E[s_] = H
            E = E.reshape(3, 3)
            fd[:, s_] = pressure * (np.linalg.det(F + E) * np.linalg.inv(F + E).T
                                    - np.linalg.det(F - E) * np.linalg.inv(F - E).T).ravel() / (2.0 * H)
        _assert_close(A1 - A0, fd, pressure, f"{name} pressure tangent at F={F.tolist()}")
        assert np.max(np.abs(A1 - A1.T)) <= 1e-12 * np.max(np.abs(A1))


# ---------------------------------------------------------------- symmetry
@pytest.mark.parametrize("name", list(LAWS))
def test_tangent_major_symmetry(name):
    """A is symmetric as returned, and the FD derivative of P is symmetric too (P is a gradient)."""
    mat, spread = LAWS[name]
    for F, a0, act in _random_cases(mat, 10, seed=99, spread=spread):
        _, _, A, *_ = evaluate(mat, F, a0, act)
        assert np.max(np.abs(A - A.T)) <= 1e-12 * np.max(np.abs(A))
        _, Af = _fd_iso(mat, F, a0, act)
        _assert_close(Af, Af.T, _floor(mat), f"{name} FD tangent symmetry")


@pytest.mark.parametrize("name", list(LAWS))
def test_objectivity_fibre_sign_and_symmetric_cauchy(name):
    """W(QF) = W(F), P(QF) = Q P(F), A unchanged under a0 -> -a0, and sigma = sigma^T."""
    from femuscle.materials import cauchy_stress

    mat, spread = LAWS[name]
    rng = np.random.default_rng(23)
    for F, a0, act in _random_cases(mat, 10, seed=31, spread=spread):
        Q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
        if np.linalg.det(Q) < 0:
            Q = -Q
        W, P, A, *_ = evaluate(mat, F, a0, act)
        Wq, Pq, _, *_ = evaluate(mat, Q @ F, a0, act)
        Wn, Pn, An, *_ = evaluate(mat, F, -a0, act)
        scale = max(np.max(np.abs(P)), _floor(mat))
        assert abs(Wq - W) <= 1e-12 * scale and abs(Wn - W) <= 1e-12 * scale
        np.testing.assert_allclose(Pq, Q @ P, rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(Pn, P, rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(An, A, rtol=0, atol=1e-12 * np.max(np.abs(A)))
        s = cauchy_stress(mat, F, a0, act)
        assert np.max(np.abs(s - s.T)) <= 1e-12 * max(np.max(np.abs(s)), _floor(mat))


# ---------------------------------------------------------------- W3 = integral
@pytest.mark.parametrize("name", ["muscle_seed", "muscle_shear", "tendon_toe", "tendon_wide"])
def test_w3_is_integral_of_fibre_law(name):
    """W3(lam) = int_{lam0}^{lam} dW3/dl dl by scipy quad on the PHYSICS.md curves.

    lam0 = lambda_ofl (muscle, the documented integration constant) or 1 (tendon).
    """
    mat, _ = LAWS[name]
    p = mat.to_array()
    muscle = isinstance(mat, BlemkerMuscle)
    lam0 = mat.lambda_ofl if muscle else 1.0
    lams = np.linspace(0.3, 1.9, 33) if muscle else np.linspace(0.9, 1.25, 36)
    kinks = _kinks(mat)
    for act in ([0.0, 0.35, 1.0] if muscle else [0.0]):
        for lam in lams:
            ref, _ = quad(lambda l: dW3_ref(mat, l, act), lam0, lam, points=kinks,
                          epsabs=0.0, epsrel=1e-13, limit=200)
            w, dw, d2w = fibre_term(mat.kind, lam, act, p)
            scale = mat.sigma_max if muscle else mat.L1
            assert abs(w - ref) <= 1e-11 * max(abs(ref), scale), (name, act, lam, w, ref)
            assert dw == pytest.approx(dW3_ref(mat, lam, act), rel=1e-13, abs=1e-12 * scale)
            if min(abs(lam - k) for k in kinks) > 1e-3:
                hh = 1e-6
                fd = (dW3_ref(mat, lam + hh, act) - dW3_ref(mat, lam - hh, act)) / (2 * hh)
                assert d2w == pytest.approx(fd, rel=1e-6, abs=1e-6 * scale)
            # the same W3 is what the 3D kernel integrates along a pure fibre stretch
            W = evaluate(mat, _pure_fibre_stretch(np.array([0.0, 0.0, 1.0]), lam, 1.0),
                         (0, 0, 1), act)[0]
            assert W == pytest.approx(w, rel=1e-12, abs=1e-9 * _floor(mat))


# ---------------------------------------------------------------- validation and registry
@pytest.mark.parametrize("cls,kwargs,word", [
    (BlemkerMuscle, {"G1": -1.0}, "G1"),
    (BlemkerMuscle, {"G2": 0.0}, "G2"),
    (BlemkerMuscle, {"sigma_max": 0.0}, "sigma_max"),
    (BlemkerMuscle, {"lambda_ofl": 0.0}, "lambda_ofl"),
    (BlemkerMuscle, {"lambda_ofl": -1.0}, "lambda_ofl"),
    (BlemkerMuscle, {"lambda_star": 1.0}, "lambda_star"),
    (BlemkerMuscle, {"lambda_ofl": 1.5}, "lambda_star"),
    (BlemkerMuscle, {"P1": -0.1}, "P1"),
    (BlemkerMuscle, {"P2": 0.0}, "P2"),
    (BlemkerMuscle, {"bulk_modulus": -2e7}, "bulk_modulus"),
    (BlemkerMuscle, {"G1": float("nan")}, "G1"),
    (BlemkerMuscle, {"sigma_max": float("inf")}, "sigma_max"),
    (BlemkerMuscle, {"G1": "500"}, "G1"),
    (BlemkerMuscle, {"G1": True}, "G1"),
    (BlemkerTendon, {"L1": -2.7e6}, "L1"),
    (BlemkerTendon, {"L2": 0.0}, "L2"),
    (BlemkerTendon, {"lambda_star": 1.0}, "lambda_star"),
    (BlemkerTendon, {"lambda_star": 0.9}, "lambda_star"),
    (BlemkerTendon, {"bulk_modulus": 0.0}, "bulk_modulus"),
    (NeoHookean, {"mu": -1.0, "bulk_modulus": 1.0}, "mu"),
    (NeoHookean, {"mu": 1.0, "bulk_modulus": 0.0}, "bulk_modulus"),
    (NeoHookeanCoupled, {"mu": 0.0, "lam": 1.0}, "mu"),
    (NeoHookeanCoupled, {"mu": 3.0, "lam": -2.5}, "lam"),
])
def test_invalid_parameters_raise_parameter_error_naming_them(cls, kwargs, word):
    with pytest.raises(ParameterError, match=word):
        cls(**kwargs)


def test_from_young_and_poisson_range():
    m = NeoHookeanCoupled.from_young(3.0e3, 0.25)
    assert m.mu == pytest.approx(1.2e3, rel=1e-14)
    assert m.lam == pytest.approx(1.2e3, rel=1e-14)
    NeoHookeanCoupled.from_young(1.0, -0.5)  # negative lam but valid
    for nu in (0.5, -1.0, 0.7, float("nan")):
        with pytest.raises(ParameterError, match="nu"):
            NeoHookeanCoupled.from_young(1.0, nu)
    with pytest.raises(ParameterError, match="E"):
        NeoHookeanCoupled.from_young(-1.0, 0.3)


def test_activation_validation():
    assert check_activation(0) == 0.0 and check_activation(1) == 1.0
    for bad in (-1e-9, 1.0 + 1e-9, float("nan"), float("inf"), "0.5", None):
        with pytest.raises(ParameterError, match="activation"):
            check_activation(bad)
    with pytest.raises(ParameterError, match="activation"):
        evaluate(BlemkerMuscle(), np.eye(3), (1, 0, 0), 1.5)


def test_evaluate_rejects_bad_fibre_and_F():
    with pytest.raises(ParameterError, match="fibre"):
        evaluate(BlemkerMuscle(), np.eye(3), (0, 0, 0))
    with pytest.raises(ParameterError, match="F"):
        evaluate(BlemkerMuscle(), np.eye(2))


def test_kernel_in_parallel_loop_matches_serial_evaluation():
    """The element kernels call iso_stress_tangent inside prange: results (which use stack
    scratch arrays) must be identical to one-at-a-time calls, with per-point fibres/activation."""
    from numba import njit, prange

    @njit(parallel=True)
    def batch(kind, Fs, a0s, acts, p, Ws, Ps, As):
        for q in prange(Fs.shape[0]):
            Ws[q] = iso_stress_tangent(kind, Fs[q], a0s[q], acts[q], p, Ps[q], As[q])

    mat = BlemkerMuscle()
    cases = _random_cases(mat, 64, seed=17, spread=0.25)
    Fs = np.array([c[0] for c in cases])
    a0s = np.array([c[1] for c in cases])
    acts = np.array([c[2] for c in cases])
    Ws, Ps, As = np.empty(64), np.empty((64, 3, 3)), np.empty((64, 9, 9))
    batch(mat.kind, Fs, a0s, acts, mat.to_array(), Ws, Ps, As)
    for q, (F, a0, act) in enumerate(cases):
        W, P, A, *_ = evaluate(mat, F, a0, act)
        # not bit-identical: the parallel build may vectorise/contract differently (seen: 1e-15)
        assert Ws[q] == pytest.approx(W, rel=1e-13, abs=1e-13 * mat.sigma_max)
        np.testing.assert_allclose(Ps[q], P, rtol=0, atol=1e-13 * np.max(np.abs(P)))
        np.testing.assert_allclose(As[q], A, rtol=0, atol=1e-13 * np.max(np.abs(A)))


def test_inverted_element_gives_nan_not_garbage():
    F = np.diag([1.0, 1.0, -1.0])
    P = np.zeros((3, 3))
    A = np.zeros((9, 9))
    m = BlemkerMuscle()
    W = iso_stress_tangent(m.kind, F, np.array([1.0, 0.0, 0.0]), 0.0, m.to_array(), P, A)
    assert math.isnan(W) and np.all(np.isnan(P)) and np.all(np.isnan(A))
    assert all(math.isnan(v) for v in volumetric(m.kind, -0.5, m.to_array()))


def test_parameter_vectors_defaults_and_immutability():
    m = BlemkerMuscle()
    np.testing.assert_array_equal(m.to_array(), [500.0, 500.0, 3.0e5, 1.0, 0.05, 6.6, 1.4, 2.0e7, 0.0])  # ..., K, total_fibre_stretch
    t = BlemkerTendon()
    np.testing.assert_array_equal(t.to_array(), [5.0e4, 5.0e4, 2.7e6, 46.4, 1.03, 1.0e9, 0.0])
    assert NeoHookean(1.0, 2.0).to_array().tolist() == [1.0, 2.0, 0.0]  # mu, K, volumetric_form
    assert NeoHookean(1.0, 2.0, volumetric_form=1).to_array().tolist() == [1.0, 2.0, 1.0]
    assert NeoHookeanCoupled(1.0, 2.0).to_array().tolist() == [1.0, 2.0]
    assert [c.kind for c in (NeoHookean, NeoHookeanCoupled, BlemkerMuscle, BlemkerTendon)] == \
        [0, 1, 2, 3]
    assert not NeoHookeanCoupled.uncoupled and BlemkerMuscle.uncoupled
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.G1 = 1.0  # type: ignore[misc]


def test_registry_and_did_you_mean():
    assert set(MATERIALS) == {"blemker_muscle", "blemker_tendon", "neo_hookean",
                              "neo_hookean_coupled"}
    m = make_material("blemker_muscle", G1=700.0)
    assert isinstance(m, BlemkerMuscle) and m.G1 == 700.0 and m.G2 == 500.0
    with pytest.raises(ParameterError, match="did you mean 'blemker_muscle'"):
        make_material("blemker_musle")
    with pytest.raises(ParameterError, match="did you mean 'G1'"):
        make_material("blemker_muscle", g1=1.0)
    with pytest.raises(ParameterError, match="bulk_modulus"):
        make_material("neo_hookean", mu=1.0)
    with pytest.raises(ParameterError, match="sigma_max"):
        make_material("blemker_muscle", sigma_max=-1.0)


def test_neo_hookean_second_volumetric_form_matches_finite_differences():
    """U = K/4 (J^2 - 1 - 2 ln J) (volumetric_form = 1): U' and U'' against central differences."""
    from femuscle.materials.kernels import volumetric

    p = NeoHookean(mu=1.0, bulk_modulus=3.0e5, volumetric_form=1).to_array()
    for J in (0.8, 0.97, 1.0, 1.05, 1.3):
        U, dU, d2U = volumetric(0, J, p)
        h = 1e-6
        Up, dUp, _ = volumetric(0, J + h, p)
        Um, dUm, _ = volumetric(0, J - h, p)
        # absolute floor: round-off of the difference quotient, eps * K / h ~ 1e-4 Pa
        assert dU == pytest.approx((Up - Um) / (2 * h), rel=1e-7, abs=1e-9 * 3.0e5)
        assert d2U == pytest.approx((dUp - dUm) / (2 * h), rel=1e-7)
        assert U == pytest.approx(0.25 * 3.0e5 * (J * J - 1 - 2 * np.log(J)), rel=1e-14, abs=1e-12)
    with pytest.raises(ParameterError):
        NeoHookean(mu=1.0, bulk_modulus=1.0, volumetric_form=2)
