"""Eigensystem Realization Algorithm (Juang & Pappa 1985) and its quality indicators.

From free-decay (or impulse-response, or NExT correlation) samples ``y_k`` of ``m``
channels, ERA builds the block Hankel matrices ``H(0)`` and ``H(1)`` with ``r`` block rows
and ``c = T - r`` columns, truncates the SVD ``H(0) = P D Q^T`` to order ``n`` and realises::

    A = D^{-1/2} P^T H(1) Q D^{-1/2},     C = (P D^{1/2})[:m]

(Juang & Pappa 1985, J. Guidance Control Dyn. 8(5), Eqs. 20–27). Eigenvalues ``z`` of ``A``
give continuous poles ``lambda = fs ln z``, natural frequency ``|lambda| / 2 pi`` (Hz) and
damping ratio ``-Re(lambda) / |lambda|``; eigenvectors through ``C`` give the mode shapes.

Implementation: the SVD is computed from the Gram matrices ``R0 = H(0) H(0)^T`` and
``R1 = H(1) H(0)^T`` (size ``r m``, built from lagged products of the data in
``O(T m^2 r)`` without forming the Hankel matrix), so ``Q`` never appears:
``A = D^{-1/2} P^T R1 P D^{-3/2}``. One eigendecomposition of ``R0`` serves every model
order (the stabilization diagram). Everything is jit-compiled with the block rows and
orders static, and differentiable.

Indicators (Pappa, Elliott & Schenk 1992, NASA TM-107607): EMAC compares each mode's
last block row of the observability matrix with its prediction ``phi z^(r-1)`` from the
first; MPC measures the collinearity of the real and imaginary parts of the shape.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Complex, Float

from vgjax import validation, linalg
from vgjax.errors import InputError

__all__ = ["Modes", "modal_arrays", "era", "ssi_cov", "realize", "check_signal", "mac", "pair_modes", "default_block_rows", "METHODS"]


class Modes(eqx.Module):
    """Modal parameters, sorted by frequency. A JAX pytree (batch axes may lead every array).

    Attributes:
        frequency: ``(n,)`` undamped natural frequency ``|lambda| / 2 pi``, Hz.
        damping: ``(n,)`` damping ratio ``-Re(lambda) / |lambda|`` (a ratio, not percent).
        shapes: ``(n, ...)`` complex modal amplitudes in the units of the data (mm for
            displacements): the free decay is ``y(t) = sum_r Re(shapes[r] exp(lambda_r t))``
            with ``t = 0`` at the first sample. :meth:`normalized` scales them to unit peak.
        emac: ``(n,)`` extended modal amplitude coherence, 0..1 (NaN where not computed).
        mpc: ``(n,)`` modal phase collinearity, 0..1.
        frequency_std: ``(n,)`` standard error of ``frequency`` (Hz), or None.
        damping_std: ``(n,)`` standard error of ``damping``, or None.
    """

    frequency: Float[Array, "n"]
    damping: Float[Array, "n"]
    shapes: Complex[Array, "n ..."]
    emac: Float[Array, "n"]
    mpc: Float[Array, "n"]
    frequency_std: Float[Array, "n"] | None = None
    damping_std: Float[Array, "n"] | None = None

    @property
    def n_modes(self) -> int:
        return int(self.frequency.shape[-1])

    def __len__(self) -> int:
        return self.n_modes

    @property
    def cmi(self):
        """Consistent-mode indicator ``EMAC × MPC`` (Pappa et al. 1992)."""
        return self.emac * self.mpc

    @property
    def omega(self):
        """Undamped natural circular frequency, rad/s."""
        return 2.0 * jnp.pi * self.frequency

    @property
    def poles(self):
        """Continuous poles ``lambda = -zeta omega + i omega sqrt(1 - zeta^2)``, 1/s (upper half plane)."""
        w = self.omega
        return -self.damping * w + 1j * w * jnp.sqrt(jnp.clip(1.0 - self.damping**2, 0.0))

    def normalized(self):
        """Mode shapes scaled to unit peak magnitude, the peak component real and positive."""
        s = np.asarray(self.shapes)
        flat = s.reshape(s.shape[0], -1)
        peak = flat[np.arange(flat.shape[0]), np.argmax(np.abs(flat), axis=1)]
        peak = np.where(peak == 0, 1.0, peak)
        return (flat / peak[:, None]).reshape(s.shape)

    def take(self, index) -> "Modes":
        """The modes at integer ``index``, where ``-1`` gives a mode of NaN (what
        :func:`pair_modes` returns for an unpaired reference mode), as NumPy arrays: the
        estimates lined up with the reference modes, for tables and plots."""
        index = np.asarray(index, int)

        def pick(a):
            if a is None:
                return None
            a = np.asarray(a)
            out = a[np.maximum(index, 0)].astype(np.result_type(a.dtype, np.float64))
            out[index < 0] = np.nan
            return out

        return Modes(frequency=pick(self.frequency), damping=pick(self.damping), shapes=pick(self.shapes),
                     emac=pick(self.emac), mpc=pick(self.mpc), frequency_std=pick(self.frequency_std),
                     damping_std=pick(self.damping_std))

    def select(self, index) -> "Modes":
        """The modes at ``index`` (integer array, slice or boolean mask), as a new ``Modes``."""
        index = np.asarray(index) if not isinstance(index, slice) else index
        pick = lambda a: None if a is None else a[index]  # noqa: E731
        return Modes(frequency=pick(self.frequency), damping=pick(self.damping), shapes=pick(self.shapes),
                     emac=pick(self.emac), mpc=pick(self.mpc), frequency_std=pick(self.frequency_std),
                     damping_std=pick(self.damping_std))

    def to_dict(self) -> dict:
        """Modal table as plain lists (frequency Hz, damping ratio, indicators, shapes as re/im)."""
        s = np.asarray(self.shapes)
        d = {"frequency_hz": np.asarray(self.frequency).tolist(), "damping_ratio": np.asarray(self.damping).tolist(),
             "emac": np.asarray(self.emac).tolist(), "mpc": np.asarray(self.mpc).tolist(),
             "shapes_real": s.real.tolist(), "shapes_imag": s.imag.tolist()}
        if self.frequency_std is not None:
            d["frequency_std_hz"] = np.asarray(self.frequency_std).tolist()
        if self.damping_std is not None:
            d["damping_std"] = np.asarray(self.damping_std).tolist()
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "Modes":
        std = lambda k: None if k not in d else jnp.asarray(d[k])  # noqa: E731
        return cls(frequency=jnp.asarray(d["frequency_hz"]), damping=jnp.asarray(d["damping_ratio"]),
                   shapes=jnp.asarray(np.asarray(d["shapes_real"]) + 1j * np.asarray(d["shapes_imag"])),
                   emac=jnp.asarray(d["emac"]), mpc=jnp.asarray(d["mpc"]),
                   frequency_std=std("frequency_std_hz"), damping_std=std("damping_std"))

    def table(self) -> str:
        """A readable modal table (frequency Hz, damping %, EMAC, MPC)."""
        f, z = np.asarray(self.frequency), np.asarray(self.damping)
        if f.ndim != 1:
            return f"Modes with batch shape {f.shape[:-1]} and {f.shape[-1]} modes"
        fs_ = None if self.frequency_std is None else np.asarray(self.frequency_std)
        zs_ = None if self.damping_std is None else np.asarray(self.damping_std)
        head = f"{'mode':>4}  {'freq [Hz]':>10}" + (f"  {'± [Hz]':>9}" if fs_ is not None else "") + \
            f"  {'damping [%]':>11}" + (f"  {'± [%]':>8}" if zs_ is not None else "") + f"  {'EMAC':>5}  {'MPC':>5}"
        lines = [head]
        for i in range(f.size):
            row = f"{i + 1:>4}  {f[i]:>10.5f}"
            if fs_ is not None:
                row += f"  {fs_[i]:>9.2e}"
            row += f"  {100 * z[i]:>11.4f}"
            if zs_ is not None:
                row += f"  {100 * zs_[i]:>8.4f}"
            row += f"  {float(self.emac[i]):>5.3f}  {float(self.mpc[i]):>5.3f}"
            lines.append(row)
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.table()


def modal_arrays(modes, P: int):
    """``(frequency (n,) Hz, damping (n,), shapes (n, P, 3) complex mm)`` of ``modes`` (a
    :class:`Modes` or a mapping with those keys: an experiment's modes, a finite-element
    prediction), validated: frequencies > 0, damping in [0, 1), finite shapes of ``P`` targets.
    The one reader of a modal model for the simulator, the bounds and the design."""
    if isinstance(modes, Modes):
        f, z, s = modes.frequency, modes.damping, modes.shapes
    elif isinstance(modes, Mapping):
        missing = [k for k in ("frequency", "damping", "shapes") if k not in modes]
        if missing:
            raise InputError(f"modes mapping is missing {missing}; expected frequency (Hz), damping (ratio), "
                             "shapes (n, P, 3) mm")
        f, z, s = modes["frequency"], modes["damping"], modes["shapes"]
    else:
        raise InputError(f"modes must be a vgjax.Modes or a mapping, got {type(modes).__name__}")
    f = validation.array("modes.frequency", f, ndim=1)
    z = validation.array("modes.damping", z, ndim=1)
    s = np.asarray(s)
    if np.iscomplexobj(s):
        if not np.all(np.isfinite(s)):
            raise InputError("modes.shapes contains NaN or Inf")
    else:
        s = validation.array("modes.shapes", s)
    if s.shape != (f.size, P, 3) or z.size != f.size:
        raise InputError(f"modes: frequency and damping must be (n,) and shapes (n, P, 3) with P = {P}; got "
                         f"{f.shape}, {z.shape}, {s.shape}")
    if np.any(np.asarray(f) <= 0) or np.any(np.asarray(z) < 0) or np.any(np.asarray(z) >= 1):
        raise InputError("modes: frequencies must be > 0 Hz and damping ratios in [0, 1)")
    return np.asarray(f), np.asarray(z), s.astype(np.complex128)


def mac(phi_a, phi_b):
    """Modal assurance criterion between two sets of (complex) shapes.

    Args:
        phi_a: ``(na, ...)`` shapes; phi_b: ``(nb, ...)`` shapes with the same trailing shape.

    Returns:
        ``(na, nb)`` MAC matrix, ``|a^H b|^2 / ((a^H a)(b^H b))`` (Allemang & Brown 1982):
        a NumPy array for NumPy inputs, a JAX array (differentiable) otherwise.
    """
    xp = jnp if isinstance(phi_a, jax.Array) or isinstance(phi_b, jax.Array) else np
    a, b = xp.asarray(phi_a), xp.asarray(phi_b)
    a, b = (xp.reshape(v, (v.shape[0], math.prod(v.shape[1:]))) for v in (a, b))  # no -1: none may be empty
    num = xp.abs(xp.conj(a) @ b.T) ** 2
    den = xp.real(xp.sum(xp.conj(a) * a, 1))[:, None] * xp.real(xp.sum(xp.conj(b) * b, 1))[None, :]
    return num / den


def pair_modes(modes, reference, *, frequency_tol: float = 0.05, min_mac: float = 0.5) -> np.ndarray:
    """Pair estimated modes with reference modes by frequency and shape, one to one.

    A pair is admissible when the frequencies differ by less than ``frequency_tol``
    (relative) and, where both have shapes, their MAC is at least ``min_mac``. Admissible
    pairs are taken best first (smallest relative frequency difference plus ``1 - MAC``),
    each mode used once, so a fit that ran to another mode's frequency is not paired with
    the mode it started from, and a missed mode reads as unpaired, not as its neighbour.

    Args:
        modes: the estimated :class:`Modes` (``n`` modes).
        reference: the reference :class:`Modes` (``m`` modes, e.g. the truth, a finite-element
            prediction or an earlier recording), or ``(m,)`` frequencies in Hz (then
            frequency alone decides). Shapes must have the same trailing shape as ``modes``'.
        frequency_tol: largest relative frequency difference of a pair.
        min_mac: smallest MAC of a pair (:func:`mac`, NaN entries counted as zero).

    Returns:
        ``(m,)`` int array: for each reference mode the index of its estimated mode, or -1.

    Example:
        >>> import numpy as np, vgjax
        >>> est = vgjax.Modes(frequency=np.array([1.0, 2.2]), damping=np.zeros(2), shapes=np.eye(2),
        ...                   emac=np.ones(2), mpc=np.ones(2))
        >>> vgjax.pair_modes(est, np.array([0.21, 1.01, 2.21])).tolist()
        [-1, 0, 1]
    """
    f_est = np.asarray(modes.frequency, float).reshape(-1)
    ref_shapes = getattr(reference, "shapes", None)
    f_ref = np.asarray(getattr(reference, "frequency", reference), float).reshape(-1)
    if not (frequency_tol > 0 and 0 <= min_mac <= 1):
        raise InputError(f"frequency_tol must be > 0 and min_mac in [0, 1], got {frequency_tol!r} and {min_mac!r}")
    with np.errstate(divide="ignore", invalid="ignore"):
        df = np.abs(f_est[None, :] / f_ref[:, None] - 1)
    df = np.where(np.isfinite(df), df, np.inf)
    if ref_shapes is not None and f_est.size and f_ref.size:
        a, b = (np.nan_to_num(np.asarray(x)) for x in (ref_shapes, modes.shapes))
        if a.shape[1:] != b.shape[1:]:
            raise InputError(f"reference shapes {a.shape[1:]} and estimated shapes {b.shape[1:]} differ in their "
                             "trailing shape: give the reference frequencies only, or matching shapes")
        with np.errstate(divide="ignore", invalid="ignore"):
            M = np.nan_to_num(mac(a, b))
    else:
        M = np.ones_like(df)
    score = np.where((df < frequency_tol) & (M >= min_mac), df + (1 - M), np.inf)
    pairs = np.full(f_ref.size, -1)
    used = np.zeros(f_est.size, bool)
    for flat in np.argsort(score, axis=None):
        i, j = np.unravel_index(flat, score.shape)
        if not np.isfinite(score[i, j]):
            break
        if pairs[i] < 0 and not used[j]:
            pairs[i], used[j] = j, True
    return pairs


HANKEL_ROWS = 1600
#: SSI-cov's Toeplitz matrix is kept near this many rows (its SVD is of the full square matrix).
TOEPLITZ_ROWS = 400


def default_block_rows(n_channels: int, max_order: int, n_samples: int, method: str = "era") -> int:
    """Block rows ``r`` of the Hankel (ERA) or Toeplitz (SSI-cov) matrix for ``m`` channels.

    ERA: as many as keep the Gram matrix near ``HANKEL_ROWS`` (1600) rows, because a longer
    row span lowers ERA's damping bias on slow modes (antenna preset, 0.1 px: the 0.21 Hz
    mode's damping comes out 18 % with 10 block rows, 0.31 % with 29, 0.12 % with 40, true
    0.03 %; ``benchmarks/era_block_rows.py``) while the eigendecomposition stays well under
    a second. SSI-cov (the start of the ambient fit, which does not inherit its bias): near
    ``TOEPLITZ_ROWS`` (400) rows (KOMA's shear-frame example uses 50 block rows of 5
    channels). At least ``3 max_order / m`` so the order fits, at most a third of the record.
    """
    rows = TOEPLITZ_ROWS if method == "ssi-cov" else HANKEL_ROWS
    r = max(rows // n_channels, math.ceil(3 * max_order / n_channels), 2)
    return max(2, min(r, n_samples // 3))


# -- core ------------------------------------------------------------------------------
def _gram(y, r: int):
    """Gram matrices ``R0 = H0 H0^T`` and ``R1 = H1 H0^T`` of the block Hankel matrices.

    ``y (T, m)``; Hankel with ``r`` block rows and ``c = T - r`` columns. Uses lagged
    products ``S(i, L) = sum_{k<c} y_{i+k} y_{i+k+L}^T``: one product per lag plus
    rank-one updates in ``i``, instead of the ``(r m)^2 c`` cost of forming ``H H^T``.
    """
    T, m = y.shape
    c = T - r
    head = y[:c]
    base = jax.lax.map(lambda L: head.T @ jax.lax.dynamic_slice_in_dim(y, L, c), jnp.arange(r + 1))  # (r+1, m, m)
    ypad = jnp.concatenate([y, jnp.zeros((r + 1, m), y.dtype)])
    s = jnp.arange(r)
    L = jnp.arange(r + 1)
    add = jnp.einsum("sa,slb->slab", ypad[c + s], ypad[c + s[:, None] + L[None, :]])
    sub = jnp.einsum("sa,slb->slab", ypad[s], ypad[s[:, None] + L[None, :]])
    upd = jnp.cumsum(add - sub, axis=0)
    S = base[None] + jnp.concatenate([jnp.zeros((1, r + 1, m, m), y.dtype), upd], axis=0)  # (r+1 [i], r+1 [L], m, m)
    i = jnp.arange(r + 1)[:, None]
    j = jnp.arange(r + 1)[None, :]
    upper = S[i, jnp.clip(j - i, 0, r)]  # block (i, j) for j >= i
    lower = jnp.swapaxes(S[j, jnp.clip(i - j, 0, r)], -1, -2)  # block (i, j) = S(j, i-j)^T for j < i
    blocks = jnp.where((j >= i)[..., None, None], upper, lower)  # (r+1, r+1, m, m)
    G = jnp.transpose(blocks, (0, 2, 1, 3)).reshape((r + 1) * m, (r + 1) * m)
    return G[: r * m, : r * m], G[m:, : r * m]


def _order_masks(orders, N: int, dtype):
    """``(K, N)`` masks of the first ``orders[k]`` states (orders traced: one compile per ``K``, ``N``)."""
    return (jnp.arange(N)[None, :] < jnp.asarray(orders)[:, None]).astype(dtype)


#: :func:`_eig_by_order` factors the orders in this many groups of neighbouring orders, each
#: at its largest order's size: more groups, smaller problems but more of them to compile
#: (each group is an eigenvalue problem of its own in the program); ``benchmarks/era_compiles.py``
#: times ``identify`` with it.
EIG_GROUPS = 3


def _eig_by_order(A, orders: tuple[int, ...]):
    """Eigenvalues ``(K, N)`` and right eigenvectors ``(K, N, N)`` of ``A (K, N, N)``, each
    zero outside its leading ``orders[k]`` block: the same as ``eig(A)``, in less time.
    ``eig``'s cost grows as the cube of the size, zeros or not, so neighbouring orders (in
    ascending order) are factored together at their largest order's size
    (:data:`EIG_GROUPS` groups); each group's eigenvalues are padded with zeros and its
    eigenvectors with unit vectors (what ``eig`` gives the zero block).
    """
    K, N = A.shape[0], A.shape[-1]
    ascending = np.argsort(np.asarray(orders), kind="stable")
    z_all, V_all = [], []
    for group in np.array_split(ascending, min(K, EIG_GROUPS)):
        n = min(int(orders[group[-1]]), N)  # the group's largest
        z, V = jax.lax.linalg.eig(A[group, :n, :n], compute_left_eigenvectors=False, enable_eigvec_derivs=True)
        z_all.append(jnp.pad(z, ((0, 0), (0, N - n))))
        unit = jnp.broadcast_to(jnp.eye(N, dtype=V.dtype)[n:], (len(group), N - n, N))
        V_all.append(jnp.concatenate([jnp.pad(V, ((0, 0), (0, 0), (0, N - n))), unit], axis=1))
    z, V = jnp.concatenate(z_all), jnp.concatenate(V_all)
    if np.any(np.diff(ascending) != 1):  # back to the orders' own sequence
        back = np.argsort(ascending)
        z, V = z[back], V[back]
    return z, V


def _modal_realization(A, O_first, O_last, x0, masks, r: int, fs, orders: tuple[int, ...]):
    """Modes of realisations at several orders: what ERA and SSI-cov share, compiled once per
    ``(m, r)`` and orders (:data:`_MODAL`), whatever the record length and the method's
    decomposition.

    Args:
        A: ``(K, N, N)`` state matrices, each zero outside its order's leading block.
        O_first, O_last: ``(m, N)`` first and last block rows (``C`` and ``C A^(r-1)``) of the
            observability matrix ``[C; C A; ...; C A^(r-1)]`` of the top order (order ``n`` keeps
            their first ``n`` columns).
        x0: ``(K, N)`` initial states (ERA: the first Hankel column), or None (SSI-cov:
            no initial state; the shapes are then ``C v`` scaled to unit peak).
        masks: ``(K, N)`` 1 for the states of each order. r: block rows of the observability
            matrix. fs: sampling rate, Hz. orders: the ``K`` model orders (a Python tuple:
            the eigenvalue problems are sized by them, :func:`_eig_by_order`).

    Returns:
        dict of ``(K, N // 2)`` arrays sorted by frequency (``shapes (K, N // 2, m)``);
        ``valid`` marks slots that hold an oscillatory mode.
    """
    N = A.shape[-1]
    # Eigenvector derivatives are well defined here: every quantity we return is
    # invariant to the eigenvectors' scale and phase (phi q0, EMAC, MPC).
    z, V = _eig_by_order(A, orders)  # (K, N), (K, N, N)
    genuine = jnp.sum(jnp.abs(V) ** 2 * masks[:, :, None], axis=1) > 0.5  # eigvec lives in the first n states
    lam = jnp.log(z) * fs
    freq = jnp.abs(lam) / (2.0 * jnp.pi)
    damp = -jnp.real(lam) / jnp.abs(lam)
    oscillatory = genuine & (jnp.imag(z) > 0) & (jnp.abs(z) > 0)
    key = jnp.where(oscillatory, freq, jnp.inf)
    order_idx = jnp.argsort(key, axis=1)[:, : N // 2]
    take = lambda a: jnp.take_along_axis(a, order_idx, axis=1)  # noqa: E731
    take_cols = lambda a: jnp.take_along_axis(a, order_idx[:, None, :], axis=2)  # noqa: E731
    z_s = take(z)
    V_s = take_cols(V) * masks[:, :, None]  # (K, N, M): the kept slots' eigenvectors, each order's states

    def rows_times_modes(O):  # (m, N) @ V_s, (K, m, M), as one real product of its real and imaginary parts
        K, M = V_s.shape[0], V_s.shape[-1]
        both = O @ jnp.moveaxis(jnp.stack([V_s.real, V_s.imag]), 2, 0).reshape(N, 2 * K * M)
        both = jnp.moveaxis(both.reshape(-1, 2, K, M), 0, 2)  # (2, K, m, M)
        return jax.lax.complex(both[0], both[1])

    phi_s = rows_times_modes(O_first)  # C V (K, m, M)
    if x0 is None:
        peak = jnp.take_along_axis(phi_s, jnp.argmax(jnp.abs(phi_s), axis=1)[:, None, :], axis=1)
        shapes = phi_s / jnp.where(peak == 0, 1.0, peak)
    else:
        q0 = jnp.linalg.solve(V, x0.astype(V.dtype)[..., None])[..., 0]  # modal initial state
        shapes = 2.0 * phi_s * take(q0)[:, None, :]
    # EMAC from the observability matrix: identified last block row vs phi z^(r-1)
    last = rows_times_modes(O_last)
    pred = phi_s * (z_s ** (r - 1))[:, None, :]
    ratio = last / jnp.where(pred == 0, 1.0, pred)
    mag = jnp.abs(ratio)
    R = jnp.minimum(mag, 1.0 / jnp.where(mag == 0, jnp.inf, mag))
    W = jnp.clip(1.0 - jnp.abs(jnp.angle(ratio)) / (jnp.pi / 4), 0.0)
    wgt = jnp.abs(phi_s) ** 2
    emac = jnp.sum(wgt * R * W, axis=1) / jnp.sum(wgt, axis=1)
    # MPC (Pappa et al. 1992)
    re, im = jnp.real(phi_s), jnp.imag(phi_s)
    sxx, syy, sxy = jnp.sum(re * re, 1), jnp.sum(im * im, 1), jnp.sum(re * im, 1)
    tr, det = sxx + syy, sxx * syy - sxy**2
    disc = jnp.sqrt(jnp.clip(tr**2 / 4 - det, 0.0))
    l1, l2 = tr / 2 + disc, tr / 2 - disc
    mpc = ((l1 - l2) / (l1 + l2)) ** 2
    return {"frequency": take(freq), "damping": take(damp), "shapes": jnp.swapaxes(shapes, 1, 2),
            "emac": emac, "mpc": mpc, "valid": take(oscillatory)}


def _modal_inputs(A, O_full, x0, masks, m: int, r: int, singular_values, noise_variance) -> dict:
    """What :func:`_realize` and :func:`_realize_ssi` return: the arguments of
    :func:`_modal_realization` (of the observability matrix ``O_full (r m, N)`` its first and
    last block rows), the singular values and the noise variance."""
    return {"A": A, "O_first": O_full[:m], "O_last": O_full[(r - 1) * m:], "x0": x0, "masks": masks,
            "singular_values": singular_values, "noise_variance": noise_variance}


def _hankel(y, r: int, shift: int):
    """Block Hankel matrix ``(r m, T - r)`` of ``y (T, m)``: block ``(i, k)`` is ``y[i + k + shift]``."""
    T, m = y.shape
    idx = jnp.arange(r)[:, None] + jnp.arange(T - r)[None, :] + shift
    return jnp.transpose(y[idx], (0, 2, 1)).reshape(r * m, T - r)


def _realize(y, orders, r: int, N: int, direct: bool):
    """ERA at every order in ``orders (K,)`` (at most ``N``) from one decomposition.

    The left singular vectors ``P`` and values of the Hankel matrix ``H0`` come from the
    eigendecomposition of the smaller of its two Gram matrices: ``H0 H0^T``, ``(r m)²``
    (long records: :func:`_gram`), or, with ``direct`` (more rows than the ``c = T - r``
    columns: short records of many channels), ``H0^T H0``, ``c²``, with ``P = H0 V S^-1``;
    the same numbers.

    Returns the inputs of :func:`_modal_realization` (a dict: ``A``, ``O_first``, ``O_last``,
    ``x0``, ``masks``), ``singular_values (N,)`` and ``noise_variance`` (per sample and
    channel, from the Hankel matrix's eigenvalues beyond the ``N`` kept: their mean is
    ``sigma^2 max(r m, c)`` for white noise, ``c = T - r``). Only the ``N`` leading
    eigenpairs are computed (:func:`vgjax.linalg.top_eigh`).
    """
    T, m = y.shape
    rank = min(r * m, T - r)
    if direct:
        H0 = _hankel(y, r, 0)
        gram = H0.T @ H0
        top, V = linalg.top_eigh(gram, N)  # descending
        s = jnp.sqrt(jnp.clip(top, 1e-300))
        P = (H0 @ V) / s[None, :]
        G = P.T @ (_hankel(y, r, 1) @ (V * s[None, :]))  # P^T H1 H0^T P, with H0^T P = V S
    else:
        gram, R1 = _gram(y, r)
        top, P = linalg.top_eigh(gram, N)
        G = P.T @ R1 @ P
    # the eigenvalues beyond the N kept (those beyond the rank are zero): the trace less the N
    tail_sum = jnp.trace(gram) - jnp.sum(top)
    noise_variance = tail_sum / (rank - N) / max(r * m, T - r) if rank > N else jnp.asarray(jnp.nan)
    sig = jnp.sqrt(jnp.clip(top, 1e-300))  # singular values of H0, descending
    h0 = y[:r].reshape(-1)
    isq = 1.0 / jnp.sqrt(sig)
    A_full = isq[:, None] * G * (isq / sig)[None, :]  # D^{-1/2} P^T R1 P D^{-3/2}
    x0_full = isq * (P.T @ h0)  # D^{-1/2} P^T H0[:, 0]
    O_full = P * jnp.sqrt(sig)[None, :]  # observability P D^{1/2}, (r m, N)
    masks = _order_masks(orders, N, y.dtype)  # (K, N)
    A = A_full[None] * masks[:, :, None] * masks[:, None, :]
    return _modal_inputs(A, O_full, x0_full[None] * masks, masks, m, r, sig, noise_variance)


def _correlations(y, n_lags: int):
    """``R_k = sum_t y_(t+k) y_t^T / (T - k)``, ``k = 0 .. n_lags - 1``: ``(n_lags, m, m)``."""
    T, m = y.shape
    ypad = jnp.concatenate([y, jnp.zeros((n_lags, m), y.dtype)])
    R = jax.lax.map(lambda k: jax.lax.dynamic_slice_in_dim(ypad, k, T).T @ y, jnp.arange(n_lags))
    return R / (T - jnp.arange(n_lags))[:, None, None]


def _realize_ssi(y, orders, r: int, N: int):
    """Covariance-driven SSI at every order in ``orders (K,)`` from one SVD.

    The block Toeplitz matrix of output correlations ``T = [R_(r+a-b)]``, ``a, b = 0..r-1``
    (``r m`` square), is factored ``T = U S V^T`` (``U``, ``S`` from the eigendecomposition
    of ``T T^T``); order ``n`` keeps ``O = U_n S_n^(1/2)``,
    ``C = O[:m]`` and ``A = O_up^+ O_down`` (the shift structure of ``O``). Peeters & De
    Roeck 1999, Sec. 3.
    """
    T_, m = y.shape
    R = _correlations(y, 2 * r)
    a = jnp.arange(r)
    blocks = R[r + a[:, None] - a[None, :]]  # (r, r, m, m)
    Tm = jnp.transpose(blocks, (0, 2, 1, 3)).reshape(r * m, r * m)
    evals, evecs = jnp.linalg.eigh(Tm @ Tm.T)  # its left singular vectors and values (the SVD's, in less time)
    sig = jnp.sqrt(jnp.clip(evals[::-1][:N], 1e-300))
    O_full = evecs[:, ::-1][:, :N] * jnp.sqrt(sig)[None, :]
    masks = _order_masks(orders, N, y.dtype)
    both = masks[:, :, None] * masks[:, None, :]  # (K, N, N): each order's leading block
    up, down = O_full[: (r - 1) * m], O_full[m:]
    # order n: O_up^+ O_down from O_up^T O_up of its n columns, whose Cholesky factor is the leading
    # n x n block of the top order's (one factorisation for all orders; identity beyond n)
    L = linalg.cholesky(up.T @ up)[None] * both + jax.vmap(jnp.diag)(1.0 - masks)
    A = linalg.cho_solve(L, (up.T @ down)[None] * both) * both
    return _modal_inputs(A, O_full, None, masks, m, r, sig, jnp.asarray(jnp.nan))


_REALIZE = {"era": jax.jit(_realize, static_argnames=("r", "N", "direct")),
             "ssi-cov": jax.jit(_realize_ssi, static_argnames=("r", "N"))}
#: The modes of the realisations, a program of its own: a record's full-rate and decimated
#: ERA passes (and records of other lengths with the same channels) share its compilation.
_MODAL = jax.jit(_modal_realization, static_argnames=("r", "orders"))
#: Identification methods of :func:`realize`: ERA (free decays, impulse responses, NExT
#: correlations) and covariance-driven SSI (ambient responses).
METHODS = tuple(_REALIZE)


def realize(y2, fs: float, orders: tuple[int, ...], block_rows: int, method: str = "era", *,
            direct: bool | None = None) -> dict:
    """Modes of every model order from one decomposition (ERA or SSI-cov): the decomposition
    compiled once per data shape, block rows and number of orders, the modes of the
    realisations (:func:`_modal_realization`) once per channel count, block rows and orders
    (a record's decimated pass and records of other lengths reuse them).

    Args:
        y2: ``(T, m)`` samples (as :func:`check_signal` returns them). fs: Hz.
        orders: model orders. block_rows: Hankel (ERA) or Toeplitz (SSI-cov) block rows.
        method: ``"era"`` or ``"ssi-cov"``.
        direct: ERA only: factor ``H0^T H0`` (True) or ``H0 H0^T`` (False), the same numbers;
            default the smaller.

    Returns:
        dict of JAX arrays with a leading order axis and ``max(orders) // 2`` mode slots
        sorted by frequency: ``frequency`` (Hz), ``damping``, ``shapes (K, M, m)``,
        ``emac``, ``mpc``, ``valid``; ``singular_values (max(orders),)`` and
        ``noise_variance`` (ERA; NaN for SSI-cov).
    """
    if method not in _REALIZE:
        raise InputError(f"method must be one of {METHODS}, got {method!r}")
    T, m = y2.shape
    r = int(block_rows)
    if direct is not None and method != "era":
        raise InputError(f"direct applies to ERA only, not to method {method!r}")
    if direct is None:
        direct = r * m > T - r  # ERA: the smaller Gram matrix of its Hankel
    direct = {"direct": bool(direct)} if method == "era" else {}
    parts = _REALIZE[method](y2, np.asarray(orders), r=r, N=int(max(orders)), **direct)
    modes = _MODAL(*(parts.pop(k) for k in ("A", "O_first", "O_last", "x0", "masks")), r=r, fs=fs,
                   orders=tuple(int(o) for o in orders))
    return {**modes, **parts}


def check_signal(y, fs, orders, block_rows: int | None, name: str = "y", method: str = "era"):
    """Validate ``y (T, ...)``, ``fs``, the model ``orders`` and ``block_rows``.

    ``orders=None`` picks ``2, 4, ..., min(60, T // 3)`` (capped by ``block_rows`` when given).
    Returns ``(y2d (T, m), channel_shape, fs, r, orders)``.
    """
    y = validation.array(name, y, min_ndim=1)
    if y.ndim == 1:
        y = y[:, None]
    channel_shape = tuple(y.shape[1:])
    T = y.shape[0]
    y2 = jnp.reshape(jnp.asarray(y), (T, -1))
    m = y2.shape[1]
    if m == 0:
        raise InputError(f"{name} has no channels: shape {tuple(y.shape)}")
    fs = validation.positive("fs", fs)
    if 2 * m > T:
        hint = " (or time is not axis 0: pass y.T)" if m > T else ""
        raise InputError(f"{name} has shape {tuple(y.shape)}: {T} samples are too few for {m} channels (ERA needs "
                         f"at least 2 x {m} = {2 * m} samples along axis 0, time): a longer record{hint}")
    if T < 8:
        raise InputError(f"{name} must hold at least 8 samples along axis 0 (time), got {T}")
    if block_rows is not None:
        block_rows = validation.positive("block_rows", block_rows, integer=True)
        if block_rows < 2:
            raise InputError(f"block_rows must be at least 2, got {block_rows}")
    if orders is None:
        limit = min(60, T // 3)
        if block_rows is not None:
            limit = min(limit, block_rows * m, T - block_rows)
        orders = range(2, max(2, limit - limit % 2) + 1, 2)
    try:
        orders = tuple(sorted({int(o) for o in np.atleast_1d(orders)}))
    except (TypeError, ValueError):
        raise InputError(f"orders must be a sequence of integers >= 2, got {orders!r}") from None
    if not orders or orders[0] < 2:
        raise InputError(f"orders must be integers >= 2, got {orders!r}")
    order_max = orders[-1]
    r = default_block_rows(m, order_max, T, method) if block_rows is None else block_rows
    if T - r < r:
        raise InputError(f"{name} has {T} samples: too short for block_rows={r} (needs at least {2 * r})")
    if order_max > min(r * m, T - r):
        raise InputError(f"order {order_max} is larger than the Hankel matrix allows: at most "
                         f"min(block_rows x channels, columns) = min({r} x {m}, {T - r}) = {min(r * m, T - r)}; "
                         "raise block_rows or lower the order")
    return y2, channel_shape, fs, r, orders


@linalg.few_blas_threads
def era(y: Float[Array, "T ..."], fs: float, order: int, *, block_rows: int | None = None,
        keep_all: bool = False) -> Modes:
    """Identify modes from free-decay samples by ERA at one model order.

    Args:
        y: ``(T, ...)`` free-decay, impulse-response or correlation samples; the trailing
            axes are channels (e.g. ``(T, P, 3)`` target displacements in mm).
        fs: sampling rate, Hz.
        order: model order (state dimension, ``2 ×`` the number of modes), >= 2.
        block_rows: Hankel block rows ``r`` (default :func:`default_block_rows`).
        keep_all: keep every slot, including non-oscillatory (real) poles, marked by NaN;
            this is what happens under ``jax.jit``/``jax.grad``, where the count must be static.

    Returns:
        :class:`Modes` sorted by frequency, ``shapes`` of shape ``(n, ...)``.

    Differentiable: ``jax.grad`` of an identified frequency or damping with respect to
    ``y`` goes through the SVD (eigendecomposition) and eigenvalue derivatives.

    Reference: Juang & Pappa 1985; EMAC/MPC: Pappa, Elliott & Schenk 1992.

    Example:
        >>> import numpy as np, vgjax
        >>> t = np.arange(600) / 100.0
        >>> y = np.exp(-0.02 * 2 * np.pi * 2.0 * t) * np.cos(2 * np.pi * 2.0 * np.sqrt(1 - 0.02**2) * t)
        >>> m = vgjax.era(y, fs=100.0, order=2)
        >>> round(float(m.frequency[0]), 6), round(float(m.damping[0]), 6)
        (2.0, 0.02)
    """
    return _one_order(y, fs, order, block_rows, keep_all, "era")


@linalg.few_blas_threads
def ssi_cov(y: Float[Array, "T ..."], fs: float, order: int, *, block_rows: int | None = None,
            keep_all: bool = False) -> Modes:
    """Identify modes from ambient (output-only) responses by covariance-driven SSI at one order.

    The output correlations ``R_k = E[y_(t+k) y_t^T]`` of a stationary response to broadband
    excitation have the form ``C A^(k-1) G``, so the block Toeplitz matrix of
    ``R_1 .. R_(2r-1)`` factors into an observability and a controllability matrix; its
    SVD truncated to the order gives ``O``, then ``C = O[:m]`` and ``A = O_up^+ O_down``.

    Args:
        y: ``(T, ...)`` ambient responses; trailing axes are channels.
        fs: sampling rate, Hz.
        order: model order (state dimension, ``2 ×`` the number of modes), >= 2.
        block_rows: Toeplitz block rows ``r`` (correlations up to lag ``2 r - 1``; default
            :func:`default_block_rows`).
        keep_all: as :func:`era`.

    Returns:
        :class:`Modes` sorted by frequency; ``shapes (n, ...)`` scaled to unit peak (an
        ambient response fixes no amplitude); EMAC compares the observability matrix's last
        block row with its prediction as in :func:`era`.

    Reference: Peeters & De Roeck 1999, "Reference-based stochastic subspace identification
    for output-only modal analysis", MSSP 13(6), Sec. 3; EMAC/MPC: Pappa et al. 1992.

    Example:
        >>> import numpy as np, vgjax
        >>> rng = np.random.default_rng(0)
        >>> z = np.exp((-0.02 * 2 * np.pi + 2j * np.pi) / 20.0)  # 1 Hz, 2 %, at 20 Hz
        >>> x = np.zeros(20000, complex)
        >>> for k in range(1, x.size):
        ...     x[k] = z * x[k - 1] + rng.standard_normal()
        >>> m = vgjax.ssi_cov(np.stack([x.real, 0.5 * x.real], 1), fs=20.0, order=2, block_rows=20)
        >>> round(float(m.frequency[0]), 2)
        1.0
    """
    return _one_order(y, fs, order, block_rows, keep_all, "ssi-cov")


def _one_order(y, fs, order, block_rows, keep_all, method) -> Modes:
    """:func:`era` or :func:`ssi_cov`."""
    order = validation.positive("order", order, integer=True)
    if order < 2:
        raise InputError(f"order must be at least 2 (one mode), got {order}")
    y2, channel_shape, fs, r, orders = check_signal(y, fs, (order,), block_rows, method=method)
    out = realize(y2, fs, orders, r, method)
    out = {k: v[0] for k, v in out.items() if k not in ("singular_values", "noise_variance")}
    valid = out.pop("valid")
    shapes = out.pop("shapes")
    shapes = jnp.reshape(shapes, (shapes.shape[0], *channel_shape))
    traced = validation.is_traced(y2)
    if not traced and not keep_all:
        keep = np.asarray(valid)
        return Modes(frequency=out["frequency"][keep], damping=out["damping"][keep], shapes=shapes[keep],
                     emac=out["emac"][keep], mpc=out["mpc"][keep])
    nan = jnp.where(valid, 0.0, jnp.nan)
    return Modes(frequency=out["frequency"] + nan, damping=out["damping"] + nan, shapes=shapes,
                 emac=out["emac"] + nan, mpc=out["mpc"] + nan)
