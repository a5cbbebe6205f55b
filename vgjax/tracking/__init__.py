"""Tracking: pixel positions of points through the frames of synchronised videos.

One package per stage of the data flow (video → **tracks** → 3D → modes); its modules:

- :mod:`vgjax.tracking.tracks`: :class:`Tracks`, what every tracker returns.
- :mod:`vgjax.tracking.detect`: target detection and subpixel localisation (Harris maxima,
  the X-junction corner fit, dot centroids), in JAX; :mod:`vgjax.tracking.detect_kornia` the
  same Harris detector on PyTorch tensors (kornia extra).
- :mod:`vgjax.tracking.api`: :func:`track`, the entry point, and the settings of each
  method (:class:`TargetOptions`, :class:`SubsetOptions`); it dispatches to the engines:
- :mod:`vgjax.tracking.targets`: targets (corner fit, dots) and :func:`detect_targets`.
- :mod:`vgjax.tracking.subsets`: target-less tracking of subsets (Lucas–Kanade, simplified
  optical flow) and :func:`select_points`.
- :mod:`vgjax.tracking.precision`: the noise-limited precision of a subset, one formula for
  the point selection and the trackers.
- :mod:`vgjax.tracking.matching`: the same points in several calibrated views
  (:func:`match_targets`, :func:`match_subsets`), epipolar geometry and the one ambiguity test.

``vgjax.track``, ``vgjax.subsets``, ``vgjax.detect`` and ``vgjax.detect_kornia`` are the old names of these modules:
they keep working for one release, with a ``DeprecationWarning``.
"""

from vgjax.tracking import api, detect, matching, precision, subsets, targets, tracks
from vgjax.tracking.api import SubsetOptions, TargetOptions, method_options, track
from vgjax.tracking.matching import (ambiguous_match, epipolar_distance, fundamental_matrix, match_subsets,
                                     match_targets)
from vgjax.tracking.precision import gradient_noise_floor, image_noise_std, noise_limited_std
from vgjax.tracking.subsets import select_points
from vgjax.tracking.targets import detect_targets
from vgjax.tracking.tracks import Tracks

__all__ = ["Tracks", "track", "TargetOptions", "SubsetOptions", "method_options", "detect_targets", "select_points",
           "image_noise_std", "noise_limited_std", "gradient_noise_floor", "match_targets", "match_subsets",
           "fundamental_matrix", "epipolar_distance", "ambiguous_match", "detect", "precision", "subsets",
           "matching", "targets", "tracks", "api"]
