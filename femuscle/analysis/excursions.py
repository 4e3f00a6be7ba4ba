"""Excursions, normalised excursions and moment arms of a knee-flexion series (seed 002 eqs. 5–6,
PHYSICS.md §7).

Angles are knee flexion in degrees at the interface (the results tables' ``knee_flexion_deg``)
and radians inside the derivatives; lengths in m; moment arms in m (m per radian).

* excursion: Δℓ = ℓ(θ_end) − ℓ(θ_start), linearly interpolated in θ between steps;
* maximum MTU excursion: Δℓ_mt,max = max over θ ∈ [θ_start, θ_end] of |ℓ_mt(θ) − ℓ_mt(θ_start)|;
* normalised excursion (eq. 6): Δℓ / Δℓ_mt,max;
* moment arm (eq. 5): ma = ∂ℓ_mt/∂θ, both from a 4th-order polynomial fit in θ (the seed's
  method) and from the computed lengths themselves (second-order finite differences, one-sided
  at the ends): the polynomial's derivative errs by millimetres at the ends of the range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar

from femuscle.errors import ParameterError

__all__ = [
    "excursion",
    "max_excursion",
    "normalised_excursion",
    "normalised_excursion_curve",
    "MomentArm",
    "moment_arm",
    "part_changes",
    "fibre_excursion_summary",
]


def _series(knee_flexion_deg: np.ndarray, length: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    theta = np.asarray(knee_flexion_deg, dtype=np.float64)
    ell = np.asarray(length, dtype=np.float64)
    if theta.ndim != 1 or theta.size < 2 or ell.shape[0] != theta.size:
        raise ParameterError(f"excursions: need a 1-D angle series matching the lengths (got {theta.shape} "
                             f"angles and {ell.shape} lengths)")
    if np.any(np.diff(theta) <= 0.0):
        raise ParameterError("excursions: knee flexion must increase strictly from step to step")
    if not np.all(np.isfinite(ell)):
        raise ParameterError("excursions: lengths must be finite")
    return theta, ell


def _at(theta: np.ndarray, ell: np.ndarray, angle: float) -> np.ndarray:
    if angle < theta[0] - 1e-9 or angle > theta[-1] + 1e-9:
        raise ParameterError(f"excursions: knee flexion {angle:g} deg outside the run's range "
                             f"[{theta[0]:g}, {theta[-1]:g}] deg")
    if ell.ndim == 1:
        return np.asarray(np.interp(angle, theta, ell))
    return np.array([np.interp(angle, theta, ell[:, j]) for j in range(ell.shape[1])])


def excursion(knee_flexion_deg: np.ndarray, length: np.ndarray, start_deg: float = 0.0,
              end_deg: float = 100.0) -> np.ndarray:
    """Δℓ = ℓ(end) − ℓ(start) in m; ``length`` (n,) or (n, m) for m fibres."""
    theta, ell = _series(knee_flexion_deg, length)
    return _at(theta, ell, end_deg) - _at(theta, ell, start_deg)


def max_excursion(knee_flexion_deg: np.ndarray, length: np.ndarray, start_deg: float = 0.0,
                  end_deg: float = 100.0) -> float:
    """max |ℓ(θ) − ℓ(start)| over the steps in [start, end] and the end points, m."""
    theta, ell = _series(knee_flexion_deg, length)
    if ell.ndim != 1:
        raise ParameterError("max_excursion: expects one length series")
    ref = float(_at(theta, ell, start_deg))
    inside = (theta >= start_deg) & (theta <= end_deg)
    values = np.concatenate([ell[inside], [float(_at(theta, ell, end_deg))]])
    return float(np.max(np.abs(values - ref)))


def normalised_excursion(knee_flexion_deg: np.ndarray, length: np.ndarray, mtu_length: np.ndarray,
                         start_deg: float = 0.0, end_deg: float = 100.0) -> np.ndarray:
    """Seed 002 eq. 6: Δℓ / Δℓ_mt,max (dimensionless)."""
    span = max_excursion(knee_flexion_deg, mtu_length, start_deg, end_deg)
    if not span > 0.0:
        raise ParameterError("normalised_excursion: the muscle-tendon length does not change")
    return excursion(knee_flexion_deg, length, start_deg, end_deg) / span


def normalised_excursion_curve(knee_flexion_deg: np.ndarray, length: np.ndarray, mtu_length: np.ndarray,
                               start_deg: float = 0.0, end_deg: float = 100.0) -> np.ndarray:
    """(ℓ(θ) − ℓ(start)) / Δℓ_mt,max at every step (seed 002 figure 6)."""
    theta, ell = _series(knee_flexion_deg, length)
    span = max_excursion(knee_flexion_deg, mtu_length, start_deg, end_deg)
    if not span > 0.0:
        raise ParameterError("normalised_excursion_curve: the muscle-tendon length does not change")
    return (ell - _at(theta, ell, start_deg)) / span


@dataclass(frozen=True)
class MomentArm:
    """Moment arms (m) against knee flexion (deg) by the two methods of PHYSICS.md §7.

    ``coefficients``: the fitted polynomial ℓ_mt(θ) in θ in radians, lowest order first (m/rad^k).
    ``polynomial`` and ``exact``: ∂ℓ_mt/∂θ at each step. ``peak_*``: largest value and its angle;
    the polynomial's over the whole range (it may lie between steps), the exact one's at a step.
    """

    knee_flexion_deg: np.ndarray
    coefficients: np.ndarray
    polynomial: np.ndarray
    exact: np.ndarray
    peak_polynomial_m: float
    peak_polynomial_deg: float
    peak_exact_m: float
    peak_exact_deg: float


def moment_arm(knee_flexion_deg: np.ndarray, mtu_length: np.ndarray, degree: int = 4) -> MomentArm:
    """Seed 002 eq. 5 from a series of MTU lengths; polynomial of ``degree`` (4 in the seed)."""
    theta_deg, ell = _series(knee_flexion_deg, mtu_length)
    if ell.ndim != 1:
        raise ParameterError("moment_arm: expects one length series")
    if theta_deg.size < degree + 1:
        raise ParameterError(f"moment_arm: a degree-{degree} fit needs at least {degree + 1} steps, got {theta_deg.size}")
    theta = np.radians(theta_deg)
    poly = np.polynomial.Polynomial.fit(theta, ell, degree).convert()
    coef = np.asarray(poly.coef, dtype=np.float64)
    d1 = poly.deriv()
    ma_poly = d1(theta)
    ma_exact = np.gradient(ell, theta, edge_order=2) if theta.size >= 3 else np.full_like(theta, (ell[1] - ell[0]) / (theta[1] - theta[0]))
    tp, mp = _polynomial_peak(d1, float(theta[0]), float(theta[-1]))
    ie = int(np.argmax(ma_exact))
    return MomentArm(theta_deg, coef, ma_poly, ma_exact, mp, float(np.degrees(tp)),
                     float(ma_exact[ie]), float(theta_deg[ie]))


def _polynomial_peak(p: np.polynomial.Polynomial, lo: float, hi: float) -> tuple[float, float]:
    """(θ, p(θ)) at the largest value of ``p`` on [lo, hi], also between the steps.

    A dense grid finds the peak's neighbourhood and a bounded Brent search between the grid
    points beside it refines an interior one. Not the roots of p': with the near-zero leading
    coefficient a fitted cubic-like quartic has, the companion-matrix roots lose digits (0.006° of
    a peak at 33.3° on the test series)."""
    grid = np.linspace(lo, hi, 2001)
    vals = p(grid)
    k = int(np.argmax(vals))
    x, best = float(grid[k]), float(vals[k])
    if 0 < k < grid.size - 1:
        r = minimize_scalar(lambda t: -p(t), bounds=(grid[k - 1], grid[k + 1]), method="bounded",
                            options={"xatol": 1e-12})
        if -r.fun >= best:
            x, best = float(r.x), float(-r.fun)
    return x, best


def part_changes(knee_flexion_deg: np.ndarray, lengths: dict[str, np.ndarray], start_deg: float = 0.0,
                 end_deg: float = 100.0) -> dict[str, dict[str, float]]:
    """Length change (m) and strain (change / length at start) of each named part."""
    out: dict[str, dict[str, float]] = {}
    for name, series in lengths.items():
        theta, ell = _series(knee_flexion_deg, series)
        ref = float(_at(theta, ell, start_deg))
        change = float(_at(theta, ell, end_deg)) - ref
        if not ref > 0.0:
            raise ParameterError(f"part_changes: part {name!r} has no positive length at {start_deg:g} deg")
        out[name] = {"length_m": ref, "length_change_m": change, "strain": change / ref}
    return out


def fibre_excursion_summary(knee_flexion_deg: np.ndarray, fibre_lengths: np.ndarray, mtu_length: np.ndarray,
                            start_deg: float = 0.0, end_deg: float = 100.0) -> dict[str, dict[str, float]]:
    """min / median / max of the fibre excursions (m) and of their normalised values (eq. 6)."""
    exc = np.atleast_1d(excursion(knee_flexion_deg, fibre_lengths, start_deg, end_deg))
    span = max_excursion(knee_flexion_deg, mtu_length, start_deg, end_deg)
    if not span > 0.0 or not math.isfinite(span):
        raise ParameterError("fibre_excursion_summary: the muscle-tendon length does not change")
    stats = lambda x: {"min": float(np.min(x)), "median": float(np.median(x)), "max": float(np.max(x))}  # noqa: E731
    return {"fibre_excursion_m": stats(exc), "fibre_excursion_normalised": stats(exc / span),
            "mtu_excursion_m": {"max": span}}
