"""The exceptions vgjax raises for problems a user can fix.

Every error that comes from bad input is an :class:`InputError`. It subclasses
:class:`ValueError`, so ``except ValueError`` keeps working, and its message names
the argument (or file) and what was expected.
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
