"""Tracking: pixel positions of points through the frames of synchronised videos.

One package per stage of the data flow (video → **tracks** → 3D → modes); its modules:

- :mod:`vgjax.tracking.tracks`: :class:`Tracks`, what every tracker returns.
- :mod:`vgjax.tracking.detect`: target detection and subpixel localisation (Harris maxima,
  the X-junction corner fit, dot centroids), in JAX; :mod:`vgjax.tracking.detect_kornia` the
  same Harris detector on PyTorch tensors (kornia extra).
- :mod:`vgjax.tracking.targets`: :func:`track`, the entry point (targets here; the
  target-less methods dispatched to :mod:`~vgjax.tracking.subsets`), and
  :func:`detect_targets`.
- :mod:`vgjax.tracking.subsets`: target-less tracking of subsets (Lucas–Kanade, simplified
  optical flow) and :func:`select_points`.
- :mod:`vgjax.tracking.precision`: the noise-limited precision of a subset, one formula for
  the point selection and the trackers.
- :mod:`vgjax.tracking.matching`: the same points in several calibrated views
  (:func:`match_targets`, :func:`match_subsets`), epipolar geometry and the one ambiguity test.

``vgjax.track``, ``vgjax.tracking.subsets`` and ``vgjax.tracking.detect`` are the old names of these modules:
they keep working for one release, with a ``DeprecationWarning``.
"""

from vgjax.tracking import detect, matching, precision, subsets, targets, tracks
from vgjax.tracking.matching import (ambiguous_match, epipolar_distance, fundamental_matrix, match_subsets,
                                     match_targets)
from vgjax.tracking.precision import gradient_noise_floor, image_noise_std, noise_limited_std
from vgjax.tracking.subsets import select_points
from vgjax.tracking.targets import detect_targets, track
from vgjax.tracking.tracks import Tracks

__all__ = ["Tracks", "track", "detect_targets", "select_points", "image_noise_std", "noise_limited_std",
           "gradient_noise_floor", "match_targets", "match_subsets", "fundamental_matrix", "epipolar_distance",
           "ambiguous_match", "detect", "precision", "subsets", "matching", "targets", "tracks"]
