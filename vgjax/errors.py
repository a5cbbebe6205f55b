"""The exceptions vgjax raises for problems a user can fix.

Every error that comes from bad input is an :class:`InputError`. It subclasses
:class:`ValueError`, so ``except ValueError`` keeps working, and its message names
the argument (or file) and what was expected. A broken file is a
:class:`FileFormatError` (an ``InputError``). Results that are computed but doubtful
come with a warning: :class:`ConvergenceWarning` (the solver stopped early),
:class:`IllConditionedWarning` (the data do not determine some parameters),
:class:`ModelWarning` (the residuals show something the model misses: outliers, a
missed mode) or :class:`ResolutionWarning` (the record does not resolve an estimate,
e.g. a damping ratio whose interval includes 0).
"""

from __future__ import annotations


class VgjaxError(Exception):
    """Base class of every exception raised by vgjax itself."""


class InputError(VgjaxError, ValueError):
    """An argument, file or setting is not what vgjax expects.

    The message names the argument or file and says what was expected.
    """


class FileFormatError(InputError):
    """A file is missing, truncated, corrupt, or not of the expected format."""


class VgjaxWarning(UserWarning):
    """Base class of the warnings vgjax issues about its results."""


class ConvergenceWarning(VgjaxWarning, RuntimeWarning):
    """A solver stopped before its convergence test was met (``Fit.converged`` is False)."""


class IllConditionedWarning(VgjaxWarning, RuntimeWarning):
    """The data do not determine some parameters: their standard errors are not meaningful."""


class GeometryWarning(VgjaxWarning):
    """The camera layout resolves some targets poorly (near-parallel rays)."""


class ModelWarning(VgjaxWarning, RuntimeWarning):
    """The residuals show something the fitted model misses: outliers, or a mode the fit
    does not contain (the message names the frequency)."""


class ResolutionWarning(VgjaxWarning, RuntimeWarning):
    """The data do not resolve an estimate: its interval includes 0 (e.g. the damping of
    a mode with too few cycles or too little decay in the record)."""
