"""Order statistics along one axis with NaNs left out, by one sort (NaNs sort last): the
values of ``np.nanmedian`` and of ``np.nanpercentile(..., method="lower")``, several times
faster on many short rows (where NumPy's own take a masked-array path: 9 ms against 0.9 ms
for a median over 75 frames of 2000 points' 2 coordinates). Infinities are values, as in
NumPy's. Used by the tracker's noise floor and by the despiking of tracks."""

from __future__ import annotations

import numpy as np

__all__ = ["order_statistics", "nanmedian", "nan_upper_quartile"]


def order_statistics(x, axis: int, ranks):
    """The mean of the order statistics ``ranks(n)`` (0-based, from the count ``n`` of
    non-NaN values, an array with ``axis`` kept) of ``x`` along ``axis``, that axis
    removed; NaN where every value is NaN."""
    x = np.sort(x, axis=axis)
    n = np.sum(~np.isnan(x), axis=axis, keepdims=True)
    picked = [np.take_along_axis(x, np.clip(r, 0, x.shape[axis] - 1), axis=axis) for r in ranks(n)]
    return np.where(n > 0, sum(picked) / len(picked), np.nan).squeeze(axis)


def nanmedian(x, axis: int):
    """``np.nanmedian(x, axis=axis)``: the mean of the two middle values (the middle one for
    an odd count), NaNs left out."""
    return order_statistics(x, axis, lambda n: ((n - 1) // 2, n // 2))


def nan_upper_quartile(x, axis: int):
    """The 75th percentile, the nearest lower order statistic (``np.nanpercentile(x, 75,
    axis=axis, method="lower")``), NaNs left out."""
    return order_statistics(x, axis, lambda n: ((3 * (n - 1)) // 4,))
