"""Material parameters as frozen, validated dataclasses (SI units).

Each class has ``kind`` (the ``KIND_*`` integer of :mod:`femuscle.materials.kernels`),
``uncoupled`` (isochoric/volumetric split) and ``to_array()`` giving the parameter vector the
kernels read, in the field order of the class.

Defaults
--------
G1 = G2 = 500 Pa (muscle), 5.0e4 Pa (tendon): seed 002 (Blemker & Delp 2005), text after eq. 2.
sigma_max = 3.0e5 Pa, lambda_ofl = 1.0, P1 = 0.05, P2 = 6.6, lambda_star = 1.4 (muscle) and
L1 = 2.7e6 Pa, L2 = 46.4, lambda_star = 1.03 (tendon): Blemker, Pinsky & Delp 2005 as quoted in
PHYSICS.md §2.

Bulk modulus K (PHYSICS.md "Bulk modulus": in uniaxial fibre tension ln J = S / (3K)):

* muscle, ``MUSCLE_BULK_MODULUS`` = 2.0e7 Pa. At uniaxial fibre stretch lambda = 1.3 with a = 1
  the fibre stress is S = sigma_max (f_active + f_passive) lambda~ ~= 3.71e5 Pa
  (f_active(1.3) = 0.64, f_passive(1.3) = 0.312), so ln J = S / (3K): J - 1 = 0.62 %
  (1 % alone would need K >= 1.24e7 Pa, 0.1 % would need K >= 1.24e8 Pa). Passive at 1.3:
  J - 1 = 0.20 %; a = 0.2: 0.28 %. tests/test_materials_closed_form.py solves these exactly.
* tendon, ``TENDON_BULK_MODULUS`` = 1.0e9 Pa. In uniaxial fibre stretch (solved exactly in
  tests/test_materials_closed_form.py) sigma_tendon ~= 1.7e7 Pa at 5 % stretch, J - 1 = 0.58 %;
  |J - 1| stays <= 1 % up to about 7.5 % stretch (S ~= 2.9e7 Pa; 0.1 % at 5 % stretch would
  need K >= 5.8e9 Pa).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import ClassVar

import numpy as np

from femuscle.errors import ParameterError
from femuscle.materials.kernels import (
    KIND_BLEMKER_MUSCLE,
    KIND_BLEMKER_TENDON,
    KIND_NEO_HOOKEAN,
    KIND_NEO_HOOKEAN_COUPLED,
)

#: Default bulk modulus of muscle (Pa); see the module docstring for the volume-change budget.
MUSCLE_BULK_MODULUS = 2.0e7
#: Default bulk modulus of tendon and aponeurosis (Pa).
TENDON_BULK_MODULUS = 1.0e9


def _real(cls_name: str, name: str, value: object) -> float:
    """The value as a finite float, or a ParameterError naming the parameter."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ParameterError(f"{cls_name}.{name} must be a real number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ParameterError(f"{cls_name}.{name} must be finite, got {v!r}")
    return v


def _positive(cls_name: str, name: str, value: float, unit: str = "") -> None:
    if not value > 0.0:
        raise ParameterError(f"{cls_name}.{name} must be > 0{unit}, got {value!r}")


def _check_flag(cls_name: str, name: str, value: float) -> None:
    if value not in (0.0, 1.0):
        raise ParameterError(f"{cls_name}.{name} must be 0 or 1, got {value!r}")


def check_activation(a: object) -> float:
    """The activation as a float in [0, 1]; ParameterError otherwise (NaN, inf, non-numbers)."""
    if isinstance(a, bool) or not isinstance(a, (int, float, np.integer, np.floating)):
        raise ParameterError(f"activation must be a real number in [0, 1], got {a!r}")
    v = float(a)
    if not (0.0 <= v <= 1.0):
        raise ParameterError(f"activation must be in [0, 1], got {v!r}")
    return v


class _Material:
    """Shared behaviour: float coercion/validation of every field, ``to_array``."""

    kind: ClassVar[int]
    uncoupled: ClassVar[bool]

    def __post_init__(self) -> None:
        name = type(self).__name__
        for f in fields(self):  # type: ignore[arg-type]
            object.__setattr__(self, f.name, _real(name, f.name, getattr(self, f.name)))
        self._validate()

    def _validate(self) -> None:
        """Range checks of the subclass (each subclass defines its own)."""

    def to_array(self) -> np.ndarray:
        """Parameter vector for the kernels (float64, field order)."""
        values = [getattr(self, f.name) for f in fields(self)]  # type: ignore[arg-type]
        return np.array(values, dtype=np.float64)

    @classmethod
    def parameter_names(cls) -> tuple[str, ...]:
        """The field names, in ``to_array`` order."""
        return tuple(f.name for f in fields(cls))  # type: ignore[arg-type]


@dataclass(frozen=True)
class NeoHookean(_Material):
    """Uncoupled neo-Hookean: W = mu/2 (I1~ - 3) + U(J).

    mu: shear modulus (Pa); bulk_modulus: K (Pa); volumetric_form selects U:
    0 (default) U = K/2 (ln J)^2 (as the muscle law, seed 002 eq. 1);
    1 U = K/4 (J^2 - 1 - 2 ln J) (the form of the deal.II Cook's-membrane benchmark,
    Pelteret & McBride 2016, used by the verification tests to reproduce its published numbers).
    """

    mu: float
    bulk_modulus: float
    volumetric_form: float = 0.0

    kind: ClassVar[int] = KIND_NEO_HOOKEAN
    uncoupled: ClassVar[bool] = True

    def _validate(self) -> None:
        _positive("NeoHookean", "mu", self.mu, " Pa")
        _positive("NeoHookean", "bulk_modulus", self.bulk_modulus, " Pa")
        if self.volumetric_form not in (0.0, 1.0):
            raise ParameterError(f"NeoHookean: volumetric_form must be 0 or 1, got {self.volumetric_form!r}")


@dataclass(frozen=True)
class NeoHookeanCoupled(_Material):
    """FEBio's "neo-Hookean": W = mu/2 (I1 - 3) - mu ln J + lam/2 (ln J)^2.

    mu, lam: Lame constants (Pa). lam may be negative (Poisson's ratio < 0) as long as the
    small-strain bulk modulus lam + 2 mu / 3 is positive, i.e. nu in (-1, 0.5).
    """

    mu: float
    lam: float

    kind: ClassVar[int] = KIND_NEO_HOOKEAN_COUPLED
    uncoupled: ClassVar[bool] = False

    def _validate(self) -> None:
        _positive("NeoHookeanCoupled", "mu", self.mu, " Pa")
        kappa = self.lam + 2.0 * self.mu / 3.0
        if not kappa > 0.0:
            raise ParameterError(
                f"NeoHookeanCoupled.lam = {self.lam!r} Pa gives a bulk modulus lam + 2 mu/3 = "
                f"{kappa!r} Pa <= 0 (Poisson's ratio outside (-1, 0.5))"
            )

    @classmethod
    def from_young(cls, E: float, nu: float) -> "NeoHookeanCoupled":
        """From Young's modulus E (Pa) and Poisson's ratio nu in (-1, 0.5) (small-strain match)."""
        E = _real("NeoHookeanCoupled", "E", E)
        nu = _real("NeoHookeanCoupled", "nu", nu)
        _positive("NeoHookeanCoupled", "E", E, " Pa")
        if not (-1.0 < nu < 0.5):
            raise ParameterError(f"NeoHookeanCoupled.nu must be in (-1, 0.5), got {nu!r}")
        mu = E / (2.0 * (1.0 + nu))
        lam = E * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))
        return cls(mu=mu, lam=lam)


@dataclass(frozen=True)
class BlemkerMuscle(_Material):
    """Blemker muscle (seed 002 eqs. 1-3), uncoupled.

    G1, G2: along- and cross-fibre shear moduli (Pa; the small-strain shear modulus is 2 G);
    sigma_max: maximum isometric stress (Pa); lambda_ofl: fibre stretch at optimal fibre length
    (relative to the meshed reference); P1, P2: passive exponential (dimensionless);
    lambda_star: isochoric fibre stretch where the passive curve turns linear (> lambda_ofl);
    bulk_modulus: K (Pa). Defaults and K: see the module docstring.
    total_fibre_stretch: 0 (default, seed 002) evaluates the fibre term W3 at the isochoric
    stretch J^(-1/3) |F a0|; 1 evaluates it at the total stretch |F a0| (the "modified
    anisotropic" form of Nolan et al. 2014, J Mech Behav Biomed Mater 39:48): then the fibre stress
    no longer changes the volume (uniaxial: J = 1 exactly), and in the Q1P0 element a Gauss point
    cannot shorten its fibre by dilating (see docs/knee_notebook.md). Not the seed's law: named wherever used.
    """

    G1: float = 500.0
    G2: float = 500.0
    sigma_max: float = 3.0e5
    lambda_ofl: float = 1.0
    P1: float = 0.05
    P2: float = 6.6
    lambda_star: float = 1.4
    bulk_modulus: float = MUSCLE_BULK_MODULUS
    total_fibre_stretch: float = 0.0

    kind: ClassVar[int] = KIND_BLEMKER_MUSCLE
    uncoupled: ClassVar[bool] = True

    def _validate(self) -> None:
        n = "BlemkerMuscle"
        _positive(n, "G1", self.G1, " Pa")
        _positive(n, "G2", self.G2, " Pa")
        _positive(n, "sigma_max", self.sigma_max, " Pa")
        _positive(n, "lambda_ofl", self.lambda_ofl)
        if not self.P1 >= 0.0:
            raise ParameterError(f"{n}.P1 must be >= 0, got {self.P1!r}")
        _positive(n, "P2", self.P2)
        if not self.lambda_star > self.lambda_ofl:
            raise ParameterError(
                f"{n}.lambda_star must be > lambda_ofl = {self.lambda_ofl!r}, "
                f"got {self.lambda_star!r}"
            )
        _positive(n, "bulk_modulus", self.bulk_modulus, " Pa")
        _check_flag(n, "total_fibre_stretch", self.total_fibre_stretch)


@dataclass(frozen=True)
class BlemkerTendon(_Material):
    """Blemker tendon / aponeurosis (seed 002 eqs. 1, 2, 4), uncoupled.

    G1, G2: shear moduli (Pa); L1: toe-region stress scale (Pa); L2: toe exponent
    (dimensionless); lambda_star: fibre stretch where the curve turns linear (> 1);
    bulk_modulus: K (Pa). Defaults and K: see the module docstring.
    total_fibre_stretch: 0 (seed 002) or 1, as for BlemkerMuscle.
    """

    G1: float = 5.0e4
    G2: float = 5.0e4
    L1: float = 2.7e6
    L2: float = 46.4
    lambda_star: float = 1.03
    bulk_modulus: float = TENDON_BULK_MODULUS
    total_fibre_stretch: float = 0.0

    kind: ClassVar[int] = KIND_BLEMKER_TENDON
    uncoupled: ClassVar[bool] = True

    def _validate(self) -> None:
        n = "BlemkerTendon"
        _positive(n, "G1", self.G1, " Pa")
        _positive(n, "G2", self.G2, " Pa")
        _positive(n, "L1", self.L1, " Pa")
        _positive(n, "L2", self.L2)
        if not self.lambda_star > 1.0:
            raise ParameterError(f"{n}.lambda_star must be > 1, got {self.lambda_star!r}")
        _positive(n, "bulk_modulus", self.bulk_modulus, " Pa")
        _check_flag(n, "total_fibre_stretch", self.total_fibre_stretch)


#: Every parameter class (all have ``kind``, ``uncoupled``, ``to_array``).
Material = NeoHookean | NeoHookeanCoupled | BlemkerMuscle | BlemkerTendon
