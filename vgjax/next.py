"""Natural Excitation Technique: correlation functions of ambient responses.

Under broadband random excitation the cross-correlation of each response with a
reference response decays like a free response with the same poles (James, Carne &
Lauffer 1993, "The natural excitation technique (NExT) for modal parameter extraction
from operating wind turbines", SAND92-1666). So ERA, and :func:`vgjax.identify`, apply
to them.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from vgjax import validation
from vgjax.errors import InputError
from vgjax.linalg import few_blas_threads

__all__ = ["next_correlations"]


def _corr(y, ref, max_lag: int):
    T = y.shape[0]
    n = 1 << int(np.ceil(np.log2(2 * T)))
    Fy = jnp.fft.rfft(y, n=n, axis=0)
    Fr = jnp.fft.rfft(ref, n=n, axis=0)
    R = jnp.fft.irfft(Fy[:, :, None] * jnp.conj(Fr)[:, None, :], n=n, axis=0)[:max_lag]
    return R / T


_corr_jit = jax.jit(_corr, static_argnames=("max_lag",))


@few_blas_threads
def next_correlations(y: Float[Array, "T m"], max_lag: int, *, references=None, demean: bool = True):
    """Correlation functions ``R_ij(tau) = E[y_i(t + tau) y_j(t)]`` for NExT.

    Args:
        y: ``(T, m)`` ambient responses (any unit), uniformly sampled.
        max_lag: number of lags returned, ``tau = 0 .. max_lag - 1`` samples (< T).
        references: indices of the reference channels ``j`` (default: all channels).
        demean: remove each channel's mean first.

    Returns:
        ``(max_lag, m, n_ref)`` biased estimates (divided by ``T``), computed by FFT with
        zero padding (no circular wrap-around). Pass them to :func:`vgjax.identify`, which
        treats the trailing axes as channels; skip lag 0 when the data carry measurement
        noise, which lands on lag 0 only.

    Reference: James, Carne & Lauffer 1993.

    Example:
        >>> import numpy as np, vgjax
        >>> R = vgjax.next_correlations(np.random.default_rng(0).standard_normal((1000, 3)), 50)
        >>> R.shape
        (50, 3, 3)
    """
    y = validation.array("y", y, min_ndim=1)
    if y.ndim == 1:
        y = y[:, None]
    if y.ndim != 2:
        raise InputError(f"y must have shape (T, m), got {tuple(y.shape)}")
    T, m = y.shape
    max_lag = validation.positive("max_lag", max_lag, integer=True)
    if max_lag >= T:
        raise InputError(f"max_lag must be smaller than the record length {T}, got {max_lag}")
    if references is None:
        refs = np.arange(m)
    else:
        refs = np.atleast_1d(np.asarray(references))
        if refs.dtype.kind not in "iu" or refs.size == 0 or refs.min() < 0 or refs.max() >= m:
            raise InputError(f"references must be channel indices in [0, {m}), got {references!r}")
    y = jnp.asarray(y)
    if demean:
        y = y - jnp.mean(y, axis=0)
    return _corr_jit(y, y[:, refs], max_lag=max_lag)
