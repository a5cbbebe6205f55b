"""Deprecated: the old name of :mod:`vgjax.tracking.subsets` (kept for one release)."""

import warnings

from vgjax.tracking.subsets import *  # noqa: F401,F403
from vgjax.tracking.matching import match_subsets  # noqa: F401
from vgjax.tracking.subsets import __all__ as _names

__all__ = [*_names, "match_subsets"]
warnings.warn("vgjax.subsets is deprecated: use vgjax.tracking (select_points, match_subsets, ...) or "
              "vgjax.tracking.subsets", DeprecationWarning, stacklevel=2)
