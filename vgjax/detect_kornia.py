"""Deprecated: the old name of :mod:`vgjax.tracking.detect_kornia` (kept for one release)."""

import warnings

from vgjax.tracking.detect_kornia import *  # noqa: F401,F403
from vgjax.tracking.detect_kornia import __all__  # noqa: F401

warnings.warn("vgjax.detect_kornia is deprecated: use vgjax.tracking.detect_kornia", DeprecationWarning, stacklevel=2)
