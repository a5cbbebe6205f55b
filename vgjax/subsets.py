"""Deprecated: the old name of :mod:`vgjax.tracking.subsets` (kept for one release)."""

import warnings

from vgjax.tracking import subsets as tracking_subsets
from vgjax.tracking.matching import match_subsets  # noqa: F401
from vgjax.tracking.subsets import *  # noqa: F401,F403

__all__ = [*tracking_subsets.__all__, "match_subsets"]
warnings.warn("vgjax.subsets is deprecated: use vgjax.tracking (select_points, match_subsets, ...) or "
              "vgjax.tracking.subsets", DeprecationWarning, stacklevel=2)
