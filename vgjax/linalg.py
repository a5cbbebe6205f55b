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
"""

from __future__ import annotations

import operator
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["cholesky", "cho_solve", "spd_inverse", "top_eigh"]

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
