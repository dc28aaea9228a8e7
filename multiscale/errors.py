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
    """A LIGGGHTS run that failed: carries the deck path and the tail of its log."""


class ContactModelError(DEMError):
    """A DEM cell folder prepared with another contact model string than its parameters run now (found
    before any LIGGGHTS run; a restart cannot change the contact-history model)."""
