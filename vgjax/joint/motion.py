"""The modal-superposition motion model shared by the simulator and the joint fit.

Each block ``p`` (a target's 3D position, a point's image position, or a group of signal
channels) moves as

    ``x_p(t) = x0_p + sum_r Re(psi_pr exp(lambda_r t)) + sum_j a_pj (t / T)^j``

with the continuous poles ``lambda_r = -zeta_r omega_r + i omega_r sqrt(1 - zeta_r^2)``
(``omega = 2 pi f``, f in Hz), complex amplitudes ``psi_pr`` and an optional polynomial
drift of degree ``d`` over the record length ``T``. In the fit the model is linear in the
block coefficients ``(x0, Re psi, Im psi, a)`` given the poles: ``x_p(t) = B(t) c_p`` with
the time basis :func:`time_basis` ``B (T, 1 + 2n + d)`` and ``c_p (1 + 2n + d, k)``.
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Complex, Float

__all__ = ["poles", "modal_response", "motion", "log_poles", "time_basis", "time_basis_uniform", "coefficients",
           "split_coefficients", "Params"]


def poles(frequency: Float[Array, "n"], damping: Float[Array, "n"]) -> Complex[Array, "n"]:
    """Continuous poles (1/s) of modes with natural frequency (Hz) and damping ratio."""
    omega = 2.0 * jnp.pi * jnp.asarray(frequency)
    damping = jnp.asarray(damping)
    return -damping * omega + 1j * omega * jnp.sqrt(1.0 - damping**2)


@jax.jit  # one program per shape (eagerly, each of its operations would compile alone)
def modal_response(frequency, damping, shapes: Complex[Array, "n ..."], t: Float[Array, "T"]):
    """``sum_r Re(shapes_r exp(lambda_r t))``: ``(T, ...)`` for times ``t`` (s)."""
    lam = poles(frequency, damping)
    decay = jnp.exp(jnp.real(lam)[None, :] * t[:, None])
    phase = jnp.imag(lam)[None, :] * t[:, None]
    shapes = jnp.asarray(shapes, dtype=jnp.complex128)
    flat = shapes.reshape(shapes.shape[0], -1)
    out = (decay * jnp.cos(phase)) @ jnp.real(flat) - (decay * jnp.sin(phase)) @ jnp.imag(flat)
    return out.reshape(t.shape[0], *shapes.shape[1:])


@jax.jit  # one program per shape, as modal_response
def motion(X0: Float[Array, "P 3"], frequency, damping, shapes: Complex[Array, "n P 3"], t: Float[Array, "T"]):
    """Target positions ``(T, P, 3)`` in mm at times ``t`` (s): ``X0`` plus the modal response."""
    return jnp.asarray(X0)[None] + modal_response(frequency, damping, shapes, jnp.asarray(t))


@jax.jit  # one program per shape, as modal_response
def log_poles(frequency, damping) -> Float[Array, "n 2"]:
    """The fit's pole parameters ``(n, 2)``: log decay rate ``log(zeta omega)`` (1/s) and
    damped circular frequency ``omega sqrt(1 - zeta^2)`` (rad/s)."""
    wn = 2 * jnp.pi * jnp.asarray(frequency)
    z = jnp.asarray(damping)
    return jnp.stack([jnp.log(z * wn), wn * jnp.sqrt(1 - z**2)], axis=1)


@functools.partial(jax.jit, static_argnames=("drift_degree",))  # one program per shape and degree
def time_basis(log_pole: Float[Array, "n 2"], t, drift_degree: int, duration: float):
    """The model's time basis at times ``t (...,)`` s: ``(..., 1 + 2n + d)`` columns
    ``1``, ``e^{-sigma t} cos(omega_d t)`` (n), ``-e^{-sigma t} sin(omega_d t)`` (n) and
    ``(t / duration)^j``, j = 1..d. ``log_pole`` as :func:`log_poles` gives it."""
    sigma = jnp.exp(log_pole[:, 0])
    wd = log_pole[:, 1]
    env = jnp.exp(-sigma * t[..., None])
    cols = [jnp.ones(t.shape + (1,)), env * jnp.cos(wd * t[..., None]), -env * jnp.sin(wd * t[..., None])]
    if drift_degree:
        s = (t / duration)[..., None]
        cols.append(s ** jnp.arange(1, drift_degree + 1))
    return jnp.concatenate(cols, axis=-1)


def time_basis_uniform(log_pole: Float[Array, "n 2"], start, dt: float, count: int, drift_degree: int,
                       duration: float, block: int | None = None):
    """:func:`time_basis` at the uniform times ``t_k = start + k dt`` (s), ``k < count``:
    ``(count, 1 + 2n + d)``, with few cosines and sines. In blocks of ``block`` samples
    (default: one block of ``count``), ``e^{lambda t_k} = e^{lambda (start + j block dt)}
    e^{lambda i dt}`` for ``k = j block + i`` (the angle-addition formulas): one table of
    ``e^{lambda i dt}`` and a product per block. XLA's float64 cosine and sine are slow on
    a CPU, so the direct basis was a large part of a joint-fit step; in a
    loop over chunks of equal length the table does not depend on the chunk, so XLA may
    hoist it out of the loop. ``start`` may be traced (a camera's time offset). Equals
    :func:`time_basis` to rounding (tested)."""
    L = count if block is None else block
    J = -(-count // L)
    sigma, wd = jnp.exp(log_pole[:, 0]), log_pole[:, 1]
    i_dt = jnp.arange(L) * dt
    env = jnp.exp(-sigma[:, None] * i_dt)
    table = jnp.stack([env * jnp.cos(wd[:, None] * i_dt), env * jnp.sin(wd[:, None] * i_dt)])  # (2, n, L)
    t0 = start + jnp.arange(J)[:, None] * (L * dt)  # (J, 1) each block's first time
    env0 = jnp.exp(-sigma * t0)
    c0, s0 = env0 * jnp.cos(wd * t0), env0 * jnp.sin(wd * t0)  # (J, n)
    rotation = jnp.stack([jnp.stack([c0, -s0], -1), jnp.stack([s0, c0], -1)], 2)  # (J, n, 2, 2)
    # a product, not elementwise: fused into an elementwise loop, XLA would evaluate the block's cosine per element
    cos, sin = jnp.einsum("jnab,bni->anji", rotation, table).reshape(2, -1, J * L)[:, :, :count]
    cols = [jnp.ones((1, count)), cos, -sin]
    if drift_degree:
        t = start + jnp.arange(count) * dt
        cols.append((t / duration)[None] ** jnp.arange(1, drift_degree + 1)[:, None])
    return jnp.concatenate(cols).T


def pole_derivatives(log_pole: Float[Array, "n 2"], t: Float[Array, "*S"], basis: Float[Array, "q *S"],
                     coeffs: Float[Array, "q k *S"]) -> Float[Array, "2n k *S"]:
    """Derivatives of the motion ``sum_i coeffs_i basis_i`` ``(k, *S)`` with respect to the
    poles ``(n, 2)`` (flat, row-major: per mode log decay rate, then damped frequency), in
    closed form: mode ``r``'s columns ``c_r = e^{-sigma t} cos(omega_d t)`` and
    ``s_r = -e^{-sigma t} sin(omega_d t)`` of :func:`time_basis` (given as ``basis`` at the
    samples ``*S``, e.g. ``(T,)``) have ``d/d log sigma = -sigma t (c_r, s_r)`` and
    ``d/d omega_d = t (s_r, -c_r)``. The coefficients broadcast against the samples: a
    target's ``(q, k, 1)``, or per sample ``(q, k, *S)``. With ``t = 1`` and the identity as
    the basis it gives each basis function's recombination: the ``G`` with which the
    observation models form the poles' blocks without per-sample pole columns."""
    n = log_pole.shape[0]
    c, s = basis[1:1 + n, None], basis[1 + n:1 + 2 * n, None]  # (n, 1, *S)
    a, b = coeffs[1:1 + n], coeffs[1 + n:1 + 2 * n]  # (n, k, *S)
    sigma = jnp.exp(log_pole[:, 0]).reshape((n,) + (1,) * (coeffs.ndim - 1))
    d_log_sigma = -(sigma * t) * (a * c + b * s)
    d_omega = t * (a * s - b * c)
    out = jnp.stack([d_log_sigma, d_omega], axis=1)  # (n, 2, k, *S)
    return out.reshape((2 * n,) + out.shape[2:])


@jax.jit  # one program per shape, as modal_response
def coefficients(offset: Float[Array, "P k"], shapes: Complex[Array, "n P k"], drift: Float[Array, "P d k"]):
    """Block coefficients ``(P, 1 + 2n + d, k)`` of :func:`time_basis`: rows ``x0``,
    ``Re psi_r`` (n), ``Im psi_r`` (n), drift (d)."""
    shapes = jnp.asarray(shapes)
    return jnp.concatenate([jnp.asarray(offset)[:, None], jnp.moveaxis(shapes.real, 0, 1),
                            jnp.moveaxis(shapes.imag, 0, 1), jnp.asarray(drift)], axis=1)


def split_coefficients(coeffs: Float[Array, "... q k"], n_modes: int):
    """Inverse of :func:`coefficients`: ``(offset (..., k), shapes (n, ..., k) complex,
    drift (..., d, k))``; a leading batch axis is kept in front of ``n``."""
    n = n_modes
    shapes = coeffs[..., 1:1 + n, :] + 1j * coeffs[..., 1 + n:1 + 2 * n, :]
    return coeffs[..., 0, :], jnp.moveaxis(shapes, -2, -3), coeffs[..., 1 + 2 * n:, :]


class Params(eqx.Module):
    """Parameters of the joint model (a pytree).

    Attributes:
        poles: ``(n, 2)`` per mode the log decay rate ``log(zeta omega)`` (1/s: a free
            decay decays) and the damped circular frequency (rad/s).
        local: ``(P, 1 + 2n + d, k)`` per block the coefficients of :func:`time_basis`.
        extra: the global parameters the observation model owns, by name (camera poses,
            time offsets, intrinsics; empty for plain signals).
    """

    poles: Float[Array, "n 2"]
    local: Float[Array, "P q k"]
    extra: dict
