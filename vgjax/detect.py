"""Deprecated: the old name of :mod:`vgjax.tracking.detect` (kept for one release)."""

import warnings

from vgjax.tracking.detect import *  # noqa: F401,F403
from vgjax.tracking.detect import __all__  # noqa: F401

warnings.warn("vgjax.detect is deprecated: use vgjax.tracking.detect", DeprecationWarning, stacklevel=2)
