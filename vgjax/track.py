"""Deprecated: the old name of :mod:`vgjax.tracking` (kept for one release)."""

import warnings

from vgjax.tracking import *  # noqa: F401,F403
from vgjax.tracking import __all__  # noqa: F401

warnings.warn("vgjax.track is deprecated: use vgjax.tracking (the same names)", DeprecationWarning, stacklevel=2)
