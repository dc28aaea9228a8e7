"""Exceptions that report a user-facing failure: what happened and what to change.

The CLI prints these without a traceback (exit code 2); anything else is a bug and keeps its traceback.
"""


class MultiscaleError(Exception):
    """Base of every expected failure."""


class ScenarioError(MultiscaleError, ValueError):
    """An invalid scenario file; the message names the file and the key."""


class ParameterError(MultiscaleError, ValueError):
    """A material parameter that makes no physical sense."""


class ConvergenceError(MultiscaleError, RuntimeError):
    """A Newton iteration (local or global) that did not converge, after any cut-backs."""


class DEMError(MultiscaleError, RuntimeError):
    """A LIGGGHTS run that failed: carries the deck path and the tail of its log.

    ``collective``: True when the same error is raised on every MPI rank at once (the cell farm's
    failures and the coupling's ``max_holds`` stop: :func:`raised_on_every_rank`), so that a scenario
    may still write its outputs (collectively) before it stops; False (a failure of one rank only)
    unless set."""

    collective = False


def raised_on_every_rank(err: DEMError) -> DEMError:
    """Mark ``err`` as raised on every MPI rank at once (:attr:`DEMError.collective`); returns it."""
    err.collective = True
    return err


class ServoError(DEMError):
    """A stress-controlled wall of a DEM cell that did not hold its target, with the numbers as fields.

    ``kind`` is ``"chatter"`` (a limit cycle: ``chatter_index`` > ``chatter_limit``, with the relative
    stress error ``amplitude`` RMS and the wall ``drift`` in units of vel_max) or ``"not_converged"``
    (``wall_stress`` and ``target`` [Pa, compression positive], relative ``error``); ``axis`` is
    ``"x"``, ``"y"`` or ``"z"``; ``kp`` [-] and ``vel_max`` [m/s] are the servo's gain and speed limit.
    Fields not given are None. Pickles with its fields (MPI ranks and worker processes pass errors on).
    """

    FIELDS = ("kind", "axis", "chatter_index", "chatter_limit", "amplitude", "drift", "wall_stress", "target",
              "error", "kp", "vel_max")

    def __init__(self, message: str = "", **fields):
        super().__init__(message)
        unknown = set(fields) - set(self.FIELDS)
        if unknown:
            raise TypeError(f"ServoError: unknown fields {sorted(unknown)}; known: {self.FIELDS}")
        for k in self.FIELDS:
            setattr(self, k, fields.get(k))

    def __reduce__(self):
        return (type(self), (str(self),), self.__dict__)


class CellCollapseError(DEMError):
    """A DEM cell that lost its confinement under an imposed increment: after the motion a wall carries
    less than ``limit`` [Pa] (``kind = "open_wall"``, checked when a coupling asks for it), or a
    stress-controlled axis was asked to hold a non-compressive stress (``kind = "non_compressive"``).
    ``axis`` is ``"x"``, ``"y"`` or ``"z"``; ``wall_stress`` [Pa, compression positive]. Nothing was
    committed. Pickles with its fields (as :class:`ServoError`)."""

    FIELDS = ("kind", "axis", "wall_stress", "limit")

    def __init__(self, message: str = "", **fields):
        super().__init__(message)
        unknown = set(fields) - set(self.FIELDS)
        if unknown:
            raise TypeError(f"CellCollapseError: unknown fields {sorted(unknown)}; known: {self.FIELDS}")
        for k in self.FIELDS:
            setattr(self, k, fields.get(k))

    def __reduce__(self):
        return (type(self), (str(self),), self.__dict__)


class ContactModelError(DEMError):
    """A DEM cell folder prepared with another contact model string than its parameters run now (found
    before any LIGGGHTS run; a restart cannot change the contact-history model)."""
