"""Large NumPy arrays handed to JAX without a slow copy.

On the CPU, ``jax.device_put`` of a NumPy array whose data are aligned to
:data:`ALIGNMENT` bytes aliases the array's memory (no copy at all); any other array, and
everything ``jnp.asarray`` converts, is copied by a path far slower than a NumPy copy
beyond a few tens of MB (a 65 MB float32 array: 55-62 ms by ``jax.device_put``, 84-93 ms
by ``jnp.asarray``, against 9-10 ms for ``ndarray.copy`` and 0.1 ms aliased;
``benchmarks/results/host_transfer.md``). NumPy aligns its allocations to 16 bytes
only. :func:`aligned_empty` allocates where the aliasing applies, and :func:`to_device`
puts a caller's array on the default device through one aligned NumPy copy on the CPU (on
an accelerator, the transfer itself). An aliased array must not be written while the JAX
array lives (JAX arrays are immutable): vgjax aliases only arrays it made and no longer
writes.
"""

from __future__ import annotations

import jax
import numpy as np

__all__ = ["ALIGNMENT", "aligned_empty", "to_device"]

#: Byte alignment at which the CPU client aliases a NumPy array's memory (XLA's host alignment).
ALIGNMENT = 64


def aligned_empty(shape, dtype=np.float64) -> np.ndarray:
    """An uninitialised C-ordered array of ``shape`` and ``dtype`` whose data start at a
    multiple of :data:`ALIGNMENT` bytes (an empty one: as ``np.empty``)."""
    dtype = np.dtype(dtype)
    nbytes = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    if nbytes <= 0:  # no data to align (and np.empty's error for a negative size)
        return np.empty(shape, dtype)
    buffer = np.empty(nbytes + ALIGNMENT, np.uint8)
    offset = -buffer.ctypes.data % ALIGNMENT
    return buffer[offset:offset + nbytes].view(dtype).reshape(shape)


def to_device(array):
    """``array`` as a JAX array on the default device, without JAX's slow host copy: on the
    CPU a NumPy array is copied once into an aligned buffer (a NumPy copy) that the JAX
    array then aliases, so later writes to ``array`` cannot reach it. Anything else goes
    to ``jax.device_put`` as it is. (An array from :func:`aligned_empty` that nothing writes
    any more can go to ``jax.device_put`` directly: no copy at all.)"""
    if isinstance(array, np.ndarray) and jax.default_backend() == "cpu":
        aligned = aligned_empty(array.shape, array.dtype.newbyteorder("="))  # (JAX takes native order only)
        np.copyto(aligned, array)
        array = aligned
    return jax.device_put(array)
