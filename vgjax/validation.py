"""Validation helpers used at the public entry points (not inside the numerics)."""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from vgjax.errors import InputError


def is_traced(x) -> bool:
    """True when ``x`` is a JAX tracer (inside ``jit``/``grad``): its values are unknown."""
    return isinstance(x, jax.core.Tracer)


def array(name: str, x, *, ndim: int | None = None, min_ndim: int | None = None,
          last: int | None = None, finite: bool = True, allow_nan: bool = False):
    """Check that ``x`` is a real numeric array of the expected rank; return it as float64.

    NumPy input becomes a float64 NumPy array; JAX arrays and tracers stay JAX arrays.
    ``finite`` forbids Inf (and NaN unless ``allow_nan``); value checks are skipped on tracers.
    """
    if isinstance(x, jax.Array):
        arr = x.astype("float64") if x.dtype != np.float64 else x
        dtype = x.dtype
    else:
        try:
            arr = np.asarray(x)
        except Exception as exc:  # ragged lists and the like
            raise InputError(f"{name} must be a numeric array, got {type(x).__name__} ({exc})") from None
        dtype = arr.dtype
        if not (np.issubdtype(dtype, np.number) or dtype == bool):
            raise InputError(f"{name} must be a numeric array, got dtype {dtype}")
    if np.issubdtype(dtype, np.complexfloating):
        raise InputError(f"{name} must be real, got dtype {dtype}")
    if not isinstance(arr, jax.Array):
        arr = arr.astype(np.float64, copy=False)
    shape = tuple(arr.shape)
    if ndim is not None and len(shape) != ndim:
        raise InputError(f"{name} must have {ndim} dimensions, got shape {shape}")
    if min_ndim is not None and len(shape) < min_ndim:
        raise InputError(f"{name} must have at least {min_ndim} dimensions, got shape {shape}")
    if last is not None and (len(shape) == 0 or shape[-1] != last):
        raise InputError(f"{name} must have last axis of length {last}, got shape {shape}")
    if finite and not is_traced(arr):
        xp = jnp if isinstance(arr, jax.Array) else np  # check where the data live: no copies
        with jax.ensure_compile_time_eval():  # a concrete array inside a jit trace: check it now, not staged
            bad = xp.isinf(arr) if allow_nan else ~xp.isfinite(arr)
            found = bool(bad.any())
        if found:
            what = "Inf" if allow_nan else "NaN or Inf"
            raise InputError(f"{name} contains {what} at {int(bad.sum())} of {arr.size} entries; "
                             + ("use NaN to mark missing values" if allow_nan else "all values must be finite"))
    return arr


def with_missing(name: str, x, **shape_checks):
    """Validate an observation array where NaN marks missing values and Inf is an error.

    Returns ``(arr, complete)``; ``complete`` is True when nothing is missing (False for
    tracers, whose values are unknown). One pass over the data in the common, complete case.
    """
    arr = array(name, x, finite=False, **shape_checks)
    if is_traced(arr):
        return arr, False
    xp = jnp if isinstance(arr, jax.Array) else np
    # a finite sum means no NaN/Inf (one pass, no mask array); a non-finite one may also be
    # an overflow of huge finite values, so look closer before concluding
    with np.errstate(over="ignore", invalid="ignore"):
        total = xp.sum(arr)
    if bool(xp.isfinite(total)) or bool(xp.isfinite(arr).all()):
        return arr, True
    array(name, arr, allow_nan=True)  # raises on Inf
    return arr, False


def positive(name: str, value, *, integer: bool = False):
    """Check a positive scalar (``fs``, a duration, an order...) and return it as float or int."""
    if is_traced(value):
        return value
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a positive number, got {value!r}") from None
    if not np.isfinite(v) or v <= 0:
        raise InputError(f"{name} must be a positive number, got {value!r}")
    if integer:
        if v != int(v):
            raise InputError(f"{name} must be a positive integer, got {value!r}")
        return int(v)
    return v


def nonnegative(name: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a non-negative number, got {value!r}") from None
    if not np.isfinite(v) or v < 0:
        raise InputError(f"{name} must be a non-negative number, got {value!r}")
    return v


def cameras(name: str, cams, *, min_count: int = 1) -> list:
    """Check a sequence of :class:`vgjax.Camera` and return it as a list."""
    from vgjax.camera import Camera

    if isinstance(cams, Camera):
        cams = [cams]
    if not isinstance(cams, Sequence) or isinstance(cams, (str, bytes)):
        raise InputError(f"{name} must be a list of vgjax.Camera, got {type(cams).__name__}")
    cams = list(cams)
    for i, c in enumerate(cams):
        if not isinstance(c, Camera):
            raise InputError(f"{name}[{i}] must be a vgjax.Camera, got {type(c).__name__}")
    if len(cams) < min_count:
        raise InputError(f"{name} must hold at least {min_count} cameras, got {len(cams)}")
    return cams
