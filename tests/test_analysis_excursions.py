"""femuscle.analysis.excursions against closed forms."""

from __future__ import annotations

import numpy as np
import pytest

from femuscle.analysis.excursions import (excursion, fibre_excursion_summary, max_excursion, moment_arm,
                                          normalised_excursion, normalised_excursion_curve, part_changes)
from femuscle.errors import ParameterError


def test_excursions_closed_form():
    theta = np.linspace(0.0, 120.0, 25)
    t = np.radians(theta)
    mtu = 0.5 + 0.04 * np.sin(t)                      # peaks at 90 deg: max excursion 0.04
    fibres = np.stack([0.08 + 0.02 * t, 0.07 + 0.03 * t], axis=1)
    exc = excursion(theta, fibres, 0.0, 100.0)
    np.testing.assert_allclose(exc, [0.02 * np.radians(100.0), 0.03 * np.radians(100.0)], rtol=1e-12)
    assert max_excursion(theta, mtu, 0.0, 100.0) == pytest.approx(0.04, rel=1e-12)
    np.testing.assert_allclose(normalised_excursion(theta, fibres, mtu), exc / 0.04, rtol=1e-12)
    curve = normalised_excursion_curve(theta, mtu, mtu)
    assert curve[0] == 0.0 and curve.max() == pytest.approx(1.0)
    # interpolation between steps: an end angle between samples
    assert float(excursion(theta, fibres[:, 0], 0.0, 97.5)) == pytest.approx(0.02 * np.radians(97.5), rel=1e-12)
    s = fibre_excursion_summary(theta, fibres, mtu)
    assert s["fibre_excursion_m"]["min"] == pytest.approx(exc.min())
    assert s["fibre_excursion_normalised"]["max"] == pytest.approx(exc.max() / 0.04)


def test_moment_arm_polynomial_and_exact():
    theta = np.linspace(0.0, 100.0, 21)
    t = np.radians(theta)
    # a quartic in θ: the 4th-order fit is exact
    c = [0.5, 0.03, 0.01, -0.004, 0.0005]
    quartic = sum(ck * t**k for k, ck in enumerate(c))
    d_quartic = sum(k * ck * t ** (k - 1) for k, ck in enumerate(c) if k)
    ma = moment_arm(theta, quartic)
    np.testing.assert_allclose(ma.coefficients, c, atol=1e-10)
    np.testing.assert_allclose(ma.polynomial, d_quartic, atol=1e-10)
    # the finite-difference moment arm is second order: error drops ~4x when the step halves
    mtu = 0.5 + 0.035 * np.sin(1.3 * t)
    exact = 0.035 * 1.3 * np.cos(1.3 * t)
    err1 = np.max(np.abs(moment_arm(theta, mtu).exact - exact))
    fine = np.linspace(0.0, 100.0, 41)
    tf = np.radians(fine)
    err2 = np.max(np.abs(moment_arm(fine, 0.5 + 0.035 * np.sin(1.3 * tf)).exact - 0.035 * 1.3 * np.cos(1.3 * tf)))
    assert 3.0 < err1 / err2 < 5.0
    m = moment_arm(fine, 0.5 + 0.035 * np.sin(1.3 * tf))
    # peak at 0 deg; the one-sided end formula errs by at most h^2 max|third derivative|/3
    h = np.radians(2.5)
    bound = h**2 * 0.035 * 1.3**3 / 3.0
    assert m.peak_exact_deg == 0.0
    assert abs(m.peak_exact_m - 0.035 * 1.3) <= 1.01 * bound



def test_polynomial_peak_between_steps():
    """ma(θ) = a − b (θ − θp)² peaks at θp = 33.3°, between the 10° steps: the fitted quartic is
    exact, so its peak is found where it is, not at the nearest step."""
    theta = np.arange(0.0, 101.0, 10.0)
    t = np.radians(theta)
    tp, a, b = np.radians(33.3), 0.05, 0.02
    ell = 0.4 + a * t - b * ((t - tp) ** 3 + tp**3) / 3.0
    m = moment_arm(theta, ell)
    assert m.peak_polynomial_deg == pytest.approx(33.3, abs=1e-6)
    assert m.peak_polynomial_m == pytest.approx(a, rel=1e-9)
    assert m.peak_polynomial_m > m.polynomial.max()  # larger than at any step
    assert m.peak_exact_deg in theta

def test_part_changes_and_errors():
    theta = np.array([0.0, 50.0, 100.0])
    parts = part_changes(theta, {"tendon": np.array([0.10, 0.101, 0.103])})
    assert parts["tendon"]["length_change_m"] == pytest.approx(0.003)
    assert parts["tendon"]["strain"] == pytest.approx(0.03)
    with pytest.raises(ParameterError, match="outside"):
        excursion(theta, np.array([1.0, 2.0, 3.0]), 0.0, 110.0)
    with pytest.raises(ParameterError, match="increase"):
        excursion(theta[::-1], np.array([1.0, 2.0, 3.0]))
    with pytest.raises(ParameterError, match="does not change"):
        normalised_excursion(theta, np.ones(3), np.ones(3))


def test_sweep_plot_writes_png(tmp_path):
    import math

    from femuscle.analysis.sweep_plot import plot_sweep
    from femuscle.lumped.geometric import GeometricMuscle, model_1d, sweep
    t = np.linspace(0.0, 0.75, 61)
    belly = 0.26 - 0.006 * (1.0 - np.cos(2.0 * np.pi * t / 0.75))
    act = 0.4 * np.sin(np.pi * t / 0.75) ** 2
    m = GeometricMuscle(0.055)
    ref = model_1d(t, belly, act, 0.06, math.radians(20.0), m)
    s = sweep(t, belly, act, 0.06, math.radians(20.0), m, ref.fascicle_length, ref.pennation,
              np.array([0.0, 0.1]), np.array([0.0, 0.5]), measured_gearing=ref.gearing)
    # the 1D corner reproduces the "measured" (1D) series exactly
    assert s.rmse_fascicle_length[0, 0] < 1e-12 and s.gearing_difference[0, 0] == pytest.approx(0.0, abs=1e-12)
    out = plot_sweep(s, tmp_path / "sweep.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ParameterError, match="2 x 2"):
        sweep_one = sweep(t, belly, act, 0.06, math.radians(20.0), m, ref.fascicle_length, ref.pennation,
                          np.array([0.0]), np.array([0.0]))
        plot_sweep(sweep_one, tmp_path / "x.png")
