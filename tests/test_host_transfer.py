"""NumPy arrays into JAX without JAX's slow host copy (vgjax.host_transfer)."""

import jax
import numpy as np

from vgjax.host_transfer import ALIGNMENT, aligned_empty, to_device


def test_aligned_arrays_are_aliased_and_a_callers_array_is_copied():
    """An array from aligned_empty is what the CPU client aliases (the tracker hands its
    coefficients over so); to_device gives the caller's values, of every layout and type,
    and a later write to the caller's array does not reach the JAX array."""
    for shape, dtype in (((3, 5, 7), np.float32), ((0, 4), np.float64), ((11,), np.int32)):
        a = aligned_empty(shape, dtype)
        assert a.shape == shape and a.dtype == dtype and a.flags.c_contiguous
        assert a.size == 0 or a.ctypes.data % ALIGNMENT == 0
    a = aligned_empty((64, 33), np.float32)
    a[...] = np.arange(a.size).reshape(a.shape)
    if jax.default_backend() == "cpu":
        assert np.shares_memory(np.asarray(jax.device_put(a)), a)
    x = np.random.default_rng(0).random((40, 60))
    for src in (x, x[:, 1:], x.T, x.astype(np.float32), np.arange(10), x[..., None] > 0.5):
        y = to_device(src)
        assert y.shape == src.shape and y.dtype == src.dtype
        np.testing.assert_array_equal(np.asarray(y), src)
    y = to_device(x)
    x[0, 0] = -1.0
    assert np.asarray(y)[0, 0] != -1.0
