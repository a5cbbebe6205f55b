"""Order statistics along one axis with NaNs left out: the values of ``np.nanmedian`` and of
``np.nanpercentile(..., method="lower")`` by one sort (NaNs sort last), faster on many short
rows, where NumPy's own take a masked-array path; and a running median over short windows
by a sorting network of elementwise minima and maxima (:func:`running_nanmedian`).
Infinities are values, as in NumPy's. Used by the tracker's noise floor and by the
despiking of tracks."""

from __future__ import annotations

import numpy as np

__all__ = ["order_statistics", "nanmedian", "nan_upper_quartile", "running_nanmedian"]

#: :func:`running_nanmedian` sorts windows up to this long by a network of elementwise
#: minima and maxima (whole arrays at a time), longer ones by ``np.sort``.
NETWORK_MAX_WINDOW = 11
_NETWORK_BLOCK = 32768  # values per block of the network (256 kB: in the cache)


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


def running_nanmedian(x, window: int, axis: int):
    """The median of every ``window`` consecutive values of ``x`` along ``axis`` (the
    windows of ``np.lib.stride_tricks.sliding_window_view(x, window, axis)``), NaNs left
    out: ``np.nanmedian`` of each window, that axis ``window - 1`` shorter.

    Short windows (up to :data:`NETWORK_MAX_WINDOW`) are sorted by an odd-even
    transposition network (Knuth, TAOCP vol. 3, Sec. 5.3.4) of elementwise minima and
    maxima over the ``window`` shifted arrays, NaNs as ``+inf`` so that they sort last, in
    blocks of the output small enough to stay in the cache; then, as
    :func:`order_statistics`, the middle values by the count of non-NaN ones.
    """
    x = np.moveaxis(np.asarray(x, float), axis, 0)
    if window > NETWORK_MAX_WINDOW:
        windows = np.lib.stride_tricks.sliding_window_view(x, window, axis=0)
        return np.moveaxis(nanmedian(windows, -1), 0, axis)
    n_out = x.shape[0] - window + 1
    missing = np.isnan(x)
    values = np.where(missing, np.inf, x)
    count = sum(~missing[k:k + n_out] for k in range(window))
    out = np.empty((n_out, *x.shape[1:]))
    step = max(1, _NETWORK_BLOCK // max(1, int(np.prod(x.shape[1:]))))
    for a in range(0, n_out, step):
        b = min(a + step, n_out)
        rows = [values[a + k:b + k] for k in range(window)]
        for rnd in range(window):
            for k in range(rnd % 2, window - 1, 2):
                rows[k], rows[k + 1] = np.minimum(rows[k], rows[k + 1]), np.maximum(rows[k], rows[k + 1])
        ordered, n = np.stack(rows), count[a:b]
        lo = np.take_along_axis(ordered, (np.maximum(n - 1, 0) // 2)[None], axis=0)[0]
        hi = np.take_along_axis(ordered, (n // 2)[None], axis=0)[0]
        out[a:b] = np.where(n > 0, (lo + hi) / 2, np.nan)
    return np.moveaxis(out, 0, axis)
