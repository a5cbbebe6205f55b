"""The modal-superposition motion model shared by the simulator and the joint fit.

Each target ``p`` moves as ``X_p(t) = X0_p + sum_r Re(psi_pr exp(lambda_r t))`` with the
continuous poles ``lambda_r = -zeta_r omega_r + i omega_r sqrt(1 - zeta_r^2)`` (Hz → rad/s
via ``omega = 2 pi f``) and complex amplitude vectors ``psi_pr`` (mm).
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Complex, Float

__all__ = ["poles", "modal_response", "motion"]


def poles(frequency: Float[Array, "n"], damping: Float[Array, "n"]) -> Complex[Array, "n"]:
    """Continuous poles (1/s) of modes with natural frequency (Hz) and damping ratio."""
    omega = 2.0 * jnp.pi * jnp.asarray(frequency)
    damping = jnp.asarray(damping)
    return -damping * omega + 1j * omega * jnp.sqrt(1.0 - damping**2)


def modal_response(frequency, damping, shapes: Complex[Array, "n ..."], t: Float[Array, "T"]):
    """``sum_r Re(shapes_r exp(lambda_r t))``: ``(T, ...)`` for times ``t`` (s)."""
    lam = poles(frequency, damping)
    decay = jnp.exp(jnp.real(lam)[None, :] * t[:, None])
    phase = jnp.imag(lam)[None, :] * t[:, None]
    shapes = jnp.asarray(shapes, dtype=jnp.complex128)
    flat = shapes.reshape(shapes.shape[0], -1)
    out = (decay * jnp.cos(phase)) @ jnp.real(flat) - (decay * jnp.sin(phase)) @ jnp.imag(flat)
    return out.reshape(t.shape[0], *shapes.shape[1:])


def motion(X0: Float[Array, "P 3"], frequency, damping, shapes: Complex[Array, "n P 3"], t: Float[Array, "T"]):
    """Target positions ``(T, P, 3)`` in mm at times ``t`` (s): ``X0`` plus the modal response."""
    return jnp.asarray(X0)[None] + modal_response(frequency, damping, shapes, jnp.asarray(t))
