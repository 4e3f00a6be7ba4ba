"""The exceptions femuscle raises.

Every error a user can cause (bad case file, bad surface, bad parameter) is a
:class:`FemuscleError`; the CLI prints its message on one line and exits with code 2,
except :class:`ConvergenceError`, which exits with code 3 (finished steps are kept).
"""

from __future__ import annotations

from typing import Any


class FemuscleError(Exception):
    """Base class of all errors femuscle raises on purpose."""

    exit_code = 2


class ParameterError(FemuscleError, ValueError):
    """A non-physical or out-of-range parameter (negative modulus, activation outside [0, 1], ...)."""


class CaseError(FemuscleError):
    """An invalid case file: names the file, the key path and what was expected."""


class GeometryError(FemuscleError):
    """A surface that cannot be used (not closed, self-intersecting, several bodies, ...)."""


class MeshQualityError(FemuscleError):
    """A mesh with an inverted or degenerate element."""


class TemplateError(FemuscleError):
    """An unknown or invalid fibre template."""


class FebioImportError(FemuscleError):
    """A FEBio .feb file femuscle cannot read."""


class ContactError(FemuscleError):
    """An invalid contact definition."""


class ConvergenceError(FemuscleError):
    """Newton iterations failed and step cut-backs were exhausted.

    Attributes
    ----------
    last_converged:
        The last converged state (an object with at least ``time`` and ``u``), or None
        when not even the first step converged.
    load:
        The load parameter that was being attempted when the run stopped.
    """

    exit_code = 3

    def __init__(self, message: str, last_converged: Any = None, load: float | None = None):
        super().__init__(message)
        self.last_converged = last_converged
        self.load = load


def interrupt_cause(exc: BaseException) -> KeyboardInterrupt | None:
    """The KeyboardInterrupt (Ctrl-C, or SIGTERM in ``femuscle run``) behind ``exc``, if any:
    ``exc`` itself or one in its chain of causes/contexts. An interrupt that lands inside a
    library call (e.g. numba unpickling a cached constant) can reach us wrapped in another
    exception; it is still an interruption, not a failure of the run."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return exc
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return None


def failure_message(exc: BaseException) -> str:
    """summary.json's message for a run that ended by an exception: the interruption behind it
    when there is one (however wrapped), else the exception itself ("Type: text")."""
    cause = interrupt_cause(exc) or exc
    return f"{type(cause).__name__}: {cause}"


def run_ending(exc: BaseException) -> tuple[str, str]:
    """summary.json's (status, message) for a run that ended by ``exc``: "unconverged" for a
    ConvergenceError, "interrupted" for Ctrl-C / SIGTERM (however wrapped), else "failed"."""
    if isinstance(exc, ConvergenceError):
        return "unconverged", str(exc)
    return ("interrupted" if interrupt_cause(exc) is not None else "failed"), failure_message(exc)
