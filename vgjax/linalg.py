"""Small symmetric positive definite solves in plain XLA operations (no LAPACK call), and
the leading eigenpairs of a large symmetric matrix (:func:`top_eigh`).

Why not ``jax.scipy.linalg.cho_factor``: on the CPU, jaxlib's LAPACK kernels split a
batch of matrices over XLA's intra-op thread pool (``ParallelBatchMap``) and block the
calling pool thread until the pieces are done. When the thunk executor runs two such
kernels at once on a pool as large as the core count (2 on a 2-core machine), every pool
thread blocks waiting for work that only a pool thread can do: the process deadlocks with
the CPU idle. The joint solver's per-target factorisations, vmapped over targets (and over
recordings in :func:`vgjax.refine_batch`), hit exactly that (two-stage starts on 2 cores;
native stacks showed one pool thread in ``lapack_dpotrf_ffi`` and the other in
``lapack_dtrsm_ffi``, both in ``BlockingCounter::Wait``). The loops below are ordinary
XLA loops over the matrix size, vectorised over any leading batch axes, so they cannot
re-enter the pool; for the block sizes of the joint fit (tens) they are as fast.

The LAPACK kernels that remain (ERA's decompositions, the eigenvalue problems, small
inverses) run on the CPU inside XLA's programs, while XLA's own thread pool runs the rest
of the program. An OpenBLAS or MKL thread pool beside it competes for the same cores (its
threads spin while they wait for work), so :func:`few_blas_threads` keeps the BLAS libraries
at :data:`DEFAULT_BLAS_THREADS` thread while a vgjax entry point runs
(``benchmarks/blas_threads.py``).
"""

from __future__ import annotations

import operator
import os
import threading
from functools import cache, partial, wraps

import jax
import jax.numpy as jnp
import numpy as np

from vgjax.errors import InputError

__all__ = ["cholesky", "cho_solve", "spd_inverse", "top_eigh", "few_blas_threads", "DEFAULT_BLAS_THREADS"]

#: :func:`top_eigh` computes only the ``k`` eigenpairs it returns where the matrix has at
#: least this many rows and ``k`` is at most a quarter of them (on the CPU; elsewhere, and
#: below it, the full decomposition).
TOP_EIGH_MIN_SIZE = 512


def cholesky(A):
    """Lower Cholesky factor ``L`` of ``A (..., d, d)`` (``A = L L^T``), right-looking.

    Reference: Golub & Van Loan, Matrix Computations, 4th ed., Alg. 4.2.1 (outer-product form).
    """
    d = A.shape[-1]
    rows = jnp.arange(d)

    def column(j, carry):
        A, L = carry
        a_j = jnp.take(A, j, axis=-1)  # (..., d): column j of the updated matrix
        pivot = jnp.sqrt(jnp.take(a_j, j, axis=-1))[..., None]
        l_j = jnp.where(rows >= j, a_j / pivot, 0.0)
        L = jax.lax.dynamic_update_index_in_dim(L, l_j[..., None], j, axis=-1)
        return A - l_j[..., :, None] * l_j[..., None, :], L

    return jax.lax.fori_loop(0, d, column, (A, jnp.zeros_like(A)))[1]


def _solve_lower(L, B):
    """``L^-1 B`` for lower-triangular ``L (..., d, d)`` and ``B (..., d, k)`` (forward substitution)."""
    d = L.shape[-1]

    def row(i, X):
        l_i = jnp.take(L, i, axis=-2)  # (..., d): entries beyond i multiply rows of X still zero
        x_i = (jnp.take(B, i, axis=-2) - jnp.einsum("...d,...dk->...k", l_i, X)) / jnp.take(l_i, i, axis=-1)[..., None]
        return jax.lax.dynamic_update_index_in_dim(X, x_i, i, axis=-2)

    return jax.lax.fori_loop(0, d, row, jnp.zeros_like(B))


def _solve_lower_t(L, B):
    """``L^-T B`` (back substitution with the transpose of ``L``)."""
    d = L.shape[-1]

    def row(k, X):
        i = d - 1 - k
        l_i = jnp.take(L, i, axis=-1)  # (..., d): column i of L = row i of L^T
        x_i = (jnp.take(B, i, axis=-2) - jnp.einsum("...d,...dk->...k", l_i, X)) / jnp.take(l_i, i, axis=-1)[..., None]
        return jax.lax.dynamic_update_index_in_dim(X, x_i, i, axis=-2)

    return jax.lax.fori_loop(0, d, row, jnp.zeros_like(B))


def cho_solve(L, B):
    """``A^-1 B`` from the Cholesky factor ``L`` of ``A``; ``B (..., d)`` or ``(..., d, k)``."""
    vector = B.ndim == L.ndim - 1
    X = _solve_lower_t(L, _solve_lower(L, B[..., None] if vector else B))
    return X[..., 0] if vector else X


def spd_inverse(A):
    """Inverse of symmetric positive definite ``A (..., d, d)``, through its Cholesky factor."""
    return cho_solve(cholesky(A), jnp.broadcast_to(jnp.eye(A.shape[-1], dtype=A.dtype), A.shape))


def _top_eigh_host(A, k: int):
    import scipy.linalg  # on first use

    n = A.shape[-1]
    w, V = scipy.linalg.eigh(np.array(A, dtype=np.float64), subset_by_index=(n - k, n - 1), driver="evr",
                             overwrite_a=True, check_finite=False)
    return w[::-1].astype(A.dtype), V[:, ::-1].astype(A.dtype)  # descending; astype makes them contiguous


@partial(jax.custom_jvp, nondiff_argnums=(1,))
def top_eigh(A, k: int):
    """The ``k`` largest eigenvalues of a symmetric ``A (n, n)``, descending ``(k,)``, and
    their orthonormal eigenvectors ``(n, k)``; ``k`` a Python int, ``A`` one matrix
    (:func:`jax.vmap` for a stack), symmetrised as ``(A + A^T) / 2`` as
    :func:`jax.numpy.linalg.eigh` does.

    For a large ``A`` (``n >= TOP_EIGH_MIN_SIZE``, ``k <= n / 4``) on the CPU only these ``k``
    pairs are computed: tridiagonalisation, then MRRR for the chosen eigenpairs and the
    back-transformation of ``k`` vectors (LAPACK ``dsyevr`` through SciPy, a host callback;
    what it saves ERA: ``benchmarks/era_compiles.py``'s long record). Otherwise the leading
    part of :func:`jax.numpy.linalg.eigh`. Derivatives (JVP, and so ``jax.grad``) are those
    of the full decomposition.

    Reference: Dhillon, Parlett & Vömel 2006, "The design and implementation of the MRRR
    algorithm", ACM TOMS 32(4); LAPACK Users' Guide, 3rd ed., Sec. 2.4.4.
    """
    k = operator.index(k)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ValueError(f"top_eigh: A must be one square matrix (jax.vmap for a stack), got shape {A.shape}")
    n = A.shape[-1]
    if n < TOP_EIGH_MIN_SIZE or 4 * k > n or jax.default_backend() != "cpu":
        return _leading(*jnp.linalg.eigh(A), k)
    A = 0.5 * (A + A.T)  # what jnp.linalg.eigh factors; LAPACK's dsyevr reads one triangle
    shapes = (jax.ShapeDtypeStruct((k,), A.dtype), jax.ShapeDtypeStruct((n, k), A.dtype))
    return jax.pure_callback(partial(_top_eigh_host, k=k), shapes, A, vmap_method="sequential")


@top_eigh.defjvp
def _top_eigh_jvp(k, primals, tangents):
    (w, V), (dw, dV) = jax.jvp(jnp.linalg.eigh, primals, tangents)
    return _leading(w, V, k), _leading(dw, dV, k)


def _leading(w, V, k: int):
    """The ``k`` leading pairs of ``eigh``'s ascending ``(w (n,), V (n, n))``, descending."""
    return w[::-1][:k], V[:, ::-1][:, :k]


# ----------------------------------------------------------------------------- BLAS threads

#: Threads of the BLAS libraries (NumPy's and SciPy's OpenBLAS, or MKL) while a vgjax entry
#: point runs, unless ``VGJAX_BLAS_THREADS`` says otherwise (``0``: leave them as they are).
DEFAULT_BLAS_THREADS = 1
_blas_depth = 0  # entry points running in the main thread (nested calls)
_blas_limiter = None


def _blas_threads() -> int:
    text = os.environ.get("VGJAX_BLAS_THREADS", "").strip()
    if not text:
        return DEFAULT_BLAS_THREADS
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise InputError(f"VGJAX_BLAS_THREADS must be a whole number of threads >= 0 (0: leave the BLAS "
                         f"libraries as they are), got {text!r}")
    return value


@cache
def _blas_controller():
    """threadpoolctl's controller of the BLAS libraries loaded in this process (scanned once,
    after loading SciPy's LAPACK: jaxlib's CPU kernels call it)."""
    import scipy.linalg.cython_lapack  # noqa: F401
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController().select(user_api="blas")


def _ready(result):
    """``result`` once its JAX arrays are computed (XLA dispatches asynchronously: the BLAS
    limit must hold until the work is done). Tracers (inside ``jit`` or ``grad``) pass as they
    are; an object that is no pytree (a plain dataclass) is not looked into: the entry points
    that return one hold NumPy arrays in it."""
    jax.block_until_ready([x for x in jax.tree_util.tree_leaves(result)
                           if isinstance(x, jax.Array) and not isinstance(x, jax.core.Tracer)])
    return result


def few_blas_threads(fn):
    """Decorator of a vgjax entry point: while it runs in the main thread (and until its JAX
    arrays are computed), the BLAS libraries use :data:`DEFAULT_BLAS_THREADS` thread, or
    ``VGJAX_BLAS_THREADS`` (an environment variable, read at each call; ``0`` leaves them as
    they are); the outermost call gives them their settings back when it returns, also when
    it raises. Calls from other threads (a Dask worker's, say) leave the libraries as they are:
    their thread counts are the whole process's, and OpenBLAS 0.3.30 was seen to ignore a
    setting made from another thread once the main thread had made one. Under ``jax.jit`` the
    limit holds while the function is traced, not when the compiled program runs. What it
    saves: ``benchmarks/results/blas_threads.md``.

    Raises:
        InputError: ``VGJAX_BLAS_THREADS`` is not a whole number >= 0.

    Reference: threadpoolctl (joblib), ``ThreadpoolController.limit``.
    """

    @wraps(fn)
    def wrapper(*args, **kwargs):
        global _blas_depth, _blas_limiter
        threads = _blas_threads()
        if threads == 0 or threading.current_thread() is not threading.main_thread():
            return fn(*args, **kwargs)
        outermost = _blas_depth == 0
        if outermost:
            _blas_limiter = _blas_controller().limit(limits=threads)
        _blas_depth += 1
        try:
            result = fn(*args, **kwargs)
            return _ready(result) if outermost else result
        finally:
            _blas_depth -= 1
            if outermost:
                _blas_limiter.restore_original_limits()
                _blas_limiter = None

    return wrapper
