"""Experiment design by gradient: where to put the cameras (and which frame rate and record
length to use) so that the joint fit's Cramér–Rao bound on damping is smallest.

The whole chain from camera poses to :func:`vgjax.crlb` is JAX, so ``jax.grad`` of a
scalarised bound with respect to the poses is exact. :func:`optimize_cameras` minimises
it from several starts with optimistix's BFGS, under smooth penalties for what a tripod
and a lens impose: every target inside every image with a margin and in front of the
camera, a minimum triangulation angle, a camera distance range, a minimum camera
separation, optionally a floor plane and a keep-out box. :func:`choose_rate_and_duration`
tabulates the bound over frame rates and record lengths.

What the bound assumes (and so what a design from it assumes): white Gaussian pixel noise
of the stated level at every target, the predicted modes (a finite-element model's
frequencies, damping guesses and shapes), free decays of the stated amplitudes, and the
cameras' intrinsics as given. It says how well a layout can do, not how well a
calibration or a tracker will do on the day.
"""

from __future__ import annotations

import dataclasses
import functools
import warnings
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from vgjax import validation
from vgjax.camera import Camera, rodrigues
from vgjax.errors import InputError
from vgjax.joint import Prior
from vgjax.linalg import few_blas_threads

__all__ = ["Constraints", "Design", "optimize_cameras", "choose_rate_and_duration", "bound", "CRITERIA"]

CRITERIA = ("damping", "damping-mean", "frequency", "d-optimal")


@dataclasses.dataclass(frozen=True)
class Constraints:
    """What a real set-up allows (lengths mm, angles degrees).

    Attributes:
        margin_px: every target at least this far inside every image.
        min_depth_mm: every target at least this far in front of every camera.
        min_angle_deg: every target seen by some pair of cameras under at least this
            triangulation angle.
        distance_mm: ``(near, far)`` range of each camera's distance from the targets' centroid.
        min_separation_mm: smallest distance between two cameras.
        floor: ``(normal (3,), offset)``: cameras stay where ``normal · centre >= offset``
            (e.g. ``((0, -1, 0), 0)`` with y down: above the floor plane y = 0), or None.
        keep_out: ``(low (3,), high (3,))`` corners of a box no camera may enter, or None.
    """

    margin_px: float = 20.0
    min_depth_mm: float = 100.0
    min_angle_deg: float = 10.0
    distance_mm: tuple = (300.0, 10000.0)
    min_separation_mm: float = 200.0
    floor: tuple | None = None
    keep_out: tuple | None = None

    def __post_init__(self):  # checked, and held as floats and tuples of floats (lists and arrays welcome)
        def vector(name, value):
            v = np.asarray(value, dtype=float) if np.ndim(value) == 1 else np.full(0, np.nan)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise InputError(f"Constraints: {name} must be 3 finite numbers, got {value!r}")
            return tuple(float(x) for x in v)

        for name in ("margin_px", "min_depth_mm", "min_angle_deg", "min_separation_mm"):
            object.__setattr__(self, name, validation.nonnegative(f"Constraints: {name}", getattr(self, name)))
        d = np.asarray(self.distance_mm, dtype=float) if np.ndim(self.distance_mm) == 1 else np.full(0, np.nan)
        if d.shape != (2,) or not (0 <= d[0] < d[1] < np.inf):
            raise InputError(f"Constraints: distance_mm must be (near, far) with 0 <= near < far, mm, got "
                             f"{self.distance_mm!r}")
        object.__setattr__(self, "distance_mm", (float(d[0]), float(d[1])))
        if self.floor is not None:
            normal, offset = self.floor
            if not np.any(vector("floor normal", normal)):
                raise InputError(f"Constraints: the floor normal must not be zero, got {normal!r}")
            object.__setattr__(self, "floor", (vector("floor normal", normal), float(offset)))
        if self.keep_out is not None:
            low, high = (vector("keep_out corner", c) for c in self.keep_out)
            if not all(a < b for a, b in zip(low, high)):
                raise InputError(f"Constraints: keep_out must be (low, high) corners with low < high, got "
                                 f"{self.keep_out!r}")
            object.__setattr__(self, "keep_out", (low, high))


def _constraints_flatten(c: Constraints):
    return (c.margin_px, c.min_depth_mm, c.min_angle_deg, c.distance_mm, c.min_separation_mm, c.floor,
            c.keep_out), None


def _constraints_unflatten(_, children) -> Constraints:
    c = object.__new__(Constraints)  # traced values: no __post_init__ checks
    for field, value in zip(("margin_px", "min_depth_mm", "min_angle_deg", "distance_mm", "min_separation_mm",
                             "floor", "keep_out"), children):
        object.__setattr__(c, field, value)
    return c


#: Constraints are a pytree of their values: compiled once per layout, not once per value.
jax.tree_util.register_pytree_node(Constraints, _constraints_flatten, _constraints_unflatten)


@dataclasses.dataclass(frozen=True)
class _NoiseScaledPrior(Prior):
    """The default camera prior with its square-root information times ``noise_px`` (a
    tracer): with unit pixel weights it gives ``noise_px² ×`` the Fisher matrix at
    ``noise_px``, so the bound is traced in the noise (one compile for every level)."""

    noise_px: object = 1.0

    def sqrt_info(self):
        pose, intr = super().sqrt_info()
        return jnp.asarray(pose) * self.noise_px, jnp.asarray(intr) * self.noise_px


@dataclasses.dataclass
class Design:
    """Result of :func:`optimize_cameras`.

    Attributes:
        cameras: the planned cameras (poses optimised, intrinsics as given).
        cameras_start: the layout it started from.
        criterion: the scalarised bound's name; value_before, value_after: its value.
        bound_before, bound_after: :func:`vgjax.crlb` of the start and the plan
            (``frequency`` Hz and ``damping`` standard deviations per mode).
        history: the objective (log criterion + weighted penalties) after each accepted
            BFGS step of the best start.
        starts: the final objective (log criterion + weighted penalties) of every start
            (the first starts from ``cameras0`` itself).
        active: each constraint's penalty at the plan (0: satisfied with room; > 0: at or
            past its limit), by name.
        lens_px: the focal length chosen from ``lenses`` (px; ``None`` when none was given).
        by_lens: each lens's criterion after its own optimisation, by focal length (px).
    """

    cameras: list
    cameras_start: list
    criterion: str
    value_before: float
    value_after: float
    bound_before: dict
    bound_after: dict
    history: np.ndarray
    starts: list
    active: dict
    lens_px: float | None = None
    by_lens: dict | None = None

    @property
    def gain(self) -> np.ndarray:
        """Predicted ratio of damping bounds, start over plan, per mode (> 1: the plan is better)."""
        return np.asarray(self.bound_before["damping"]) / np.asarray(self.bound_after["damping"])


@functools.partial(jax.jit, static_argnames=("fs", "duration"))
def _bound(cameras, X0, f, z, s, fs: float, duration: float, noise_px) -> dict:
    """:func:`bound` on validated arrays (traceable in the cameras, ``X0``, the modes and
    the noise level; the record's length in samples, ``fs`` and ``duration``, is compiled in)."""
    from vgjax.joint.api import fisher_inverse

    # Fisher(noise) = J'J / noise² + Q'Q (Q: the camera prior) = (J'J + noise² Q'Q) / noise²:
    # unit pixel weights, the prior scaled by the noise, the covariance times noise²
    params, _, cov_g, _ = fisher_inverse(cameras, X0, f, z, s, fs, int(round(duration * fs)), 1.0,
                                          prior=_NoiseScaledPrior(noise_px=noise_px))
    return _modal_bounds(params, cov_g, noise_px)


def _modal_bounds(params, cov_g, noise_px) -> dict:
    """:func:`bound`'s dict from the global covariance ``cov_g`` at unit pixel weights (the
    prior times ``noise_px``): its poles' block times ``noise_px²`` px²."""
    from vgjax.joint.stats import linear_poles, modal_std

    n = params.poles.shape[0]
    block = noise_px**2 * cov_g[: 2 * n, : 2 * n]  # the poles lead the global unknowns
    f_std, z_std = modal_std(linear_poles(params.poles), block)
    return {"frequency": f_std, "damping": z_std, "poles_logdet": jnp.linalg.slogdet(block)[1]}


#: Frames per compiled program of :func:`choose_rate_and_duration`: each cell of its grid sums
#: the information of chunks of this many frames, one program for every rate and length.
GRID_CHUNK_FRAMES = 1024


def _model_over_frames(cameras, X0, f, z, s, t, prior_scale):
    """The joint model at the truth over the frames at times ``t (Tc,)`` s (NaN: no frame),
    with unit pixel weights and the camera prior's square-root information times
    ``prior_scale``: ``(params, model)``. ``X0 (P, 3)`` mm; ``f (n,)`` Hz, ``z (n,)``,
    ``s (n, P, 3)`` mm.

    The model is built at a rate of 1 Hz (its record length ``Tc`` s) and its times then
    set to ``t``: the rate enters the model only through its times; the record length
    (static) only through the drift (none here) and the solver's step limits (no solve)."""
    from vgjax.joint.api import model_at_truth

    seen = jnp.isfinite(t)
    uv = np.ones((len(cameras), t.shape[0], X0.shape[0], 2))  # values unused: the Jacobian at the truth
    params, _, model = model_at_truth(cameras, uv, 1.0, X0, f, z, s, 1.0, prior=_NoiseScaledPrior(noise_px=prior_scale))
    model = eqx.tree_at(lambda m: m.weight, model, model.weight * seen[None, :, None]).with_times(
        jnp.where(seen, t, 0.0))
    return params, model


@jax.jit
def _information_chunk(cameras, X0, f, z, s, t, prior_scale):
    """The normal equations' blocks of the frames at ``t (Tc,)`` s (:func:`_model_over_frames`):
    ``U (P, 3q, 3q)``, ``W (P, 3q, dg)``, ``V (dg, dg)``, ``bp (P, 3q)``, ``bg (dg,)`` (``q``
    time-basis columns a target, ``dg`` globals), additive over disjoint sets of frames."""
    params, model = _model_over_frames(cameras, X0, f, z, s, t, prior_scale)
    return model.normal_blocks(params)


@jax.jit
def _bound_of_information(cameras, X0, f, z, s, blocks, noise_px) -> dict:
    """:func:`bound`'s dict from the normal blocks of a whole record (:func:`_information_chunk`'s,
    summed; unit pixel weights and the prior times ``noise_px`` px, as in :func:`_bound`): the
    covariance times ``noise_px²``."""
    from vgjax.joint.stats import covariance

    params, model = _model_over_frames(cameras, X0, f, z, s, jnp.zeros(1), 1.0)  # the parameters; its frame unused
    return _modal_bounds(params, covariance(model, params, blocks=blocks)[0], noise_px)


def _bound_by_chunks(cameras, X0, f, z, s, fs: float, duration: float, noise_px: float) -> dict:
    """:func:`_bound` (``fs`` Hz, ``duration`` s, ``noise_px`` px) by sums over chunks of
    :data:`GRID_CHUNK_FRAMES` frames: two compiled programs for every rate and record length
    (the Fisher information is a sum over frames; the prior's counted once, in the first chunk)."""
    T = int(round(duration * fs))  # at least 1: choose_rate_and_duration checks
    frames = np.arange(GRID_CHUNK_FRAMES)
    total = None
    for start in range(0, T, GRID_CHUNK_FRAMES):
        k = start + frames
        t = jnp.asarray(np.where(k < T, k / fs, np.nan))
        blocks = _information_chunk(cameras, X0, f, z, s, t, noise_px if start == 0 else 0.0)
        total = blocks if total is None else jax.tree_util.tree_map(jnp.add, total, blocks)
    return _bound_of_information(cameras, X0, f, z, s, total, noise_px)


@few_blas_threads
def bound(cameras, X0, modes, fs: float, duration: float, noise_px: float) -> dict:
    """The joint fit's Cramér–Rao bound for one layout (as :func:`vgjax.crlb`, default prior)
    and ``poles_logdet``: log det of the covariance of the poles (decay rate, damped
    frequency), the D-optimality criterion. Differentiable in the cameras.

    Returns:
        dict: ``frequency`` (Hz) and ``damping`` ``(n,)`` standard-deviation bounds, ``poles_logdet``.
    """
    from vgjax.eigensystem import modal_arrays

    cameras = validation.cameras("cameras", cameras, min_count=2)
    X0 = validation.array("X0", X0, ndim=2, last=3)
    f, z, s = modal_arrays(modes, np.shape(X0)[0])
    return _bound(cameras, jnp.asarray(X0), jnp.asarray(f), jnp.asarray(z), jnp.asarray(s),
                  validation.positive("fs", fs), validation.positive("duration", duration),
                  validation.positive("noise_px", noise_px))


def _poses(cameras):
    """``(C, 6)`` centre (m) and rotation vector (rad) of each camera."""
    return jnp.stack([jnp.concatenate([c.center / 1000.0, c.rvec]) for c in cameras])


def _cameras_at(pose, template):
    out = []
    for k, c in enumerate(template):
        centre, rvec = pose[k, :3] * 1000.0, pose[k, 3:]
        out.append(Camera(K=c.K, dist=c.dist, rvec=rvec, tvec=-rodrigues(rvec) @ centre, image_size=c.image_size))
    return out


def _with_focal(camera, focal_px: float):
    """``camera`` with its focal length set to ``focal_px`` (``fy`` scaled with ``fx``)."""
    K = np.asarray(camera.K, dtype=float).copy()
    K[1, 1] *= focal_px / K[0, 0]
    K[0, 0] = focal_px
    return Camera(K=K, dist=camera.dist, rvec=camera.rvec, tvec=camera.tvec, image_size=camera.image_size)


def _hinge(x):
    """Smooth one-sided penalty: 0 for x <= 0, x^2 above."""
    return jnp.square(jnp.maximum(x, 0.0))


def penalties(cameras, X0, constraints: Constraints) -> dict:
    """Each constraint's squared violation in its natural unit scaled to about 1 per unit
    of slack (px / 10, mm / 100, degrees), summed over cameras and targets (0: satisfied)."""
    c = constraints
    X0 = jnp.asarray(X0)
    out = {"image": 0.0, "depth": 0.0, "distance": 0.0}
    centroid = jnp.mean(X0, axis=0)
    for cam in cameras:
        w, h = cam.image_size
        Xc = X0 @ cam.R.T + cam.tvec
        out["depth"] = out["depth"] + jnp.sum(_hinge((c.min_depth_mm - Xc[:, 2]) / 100.0))
        uv = cam.project(X0)
        m = c.margin_px
        out["image"] = out["image"] + jnp.sum(_hinge((m - uv[:, 0]) / 10.0) + _hinge((uv[:, 0] - (w - 1 - m)) / 10.0)
                                              + _hinge((m - uv[:, 1]) / 10.0) + _hinge((uv[:, 1] - (h - 1 - m)) / 10.0))
        d = jnp.linalg.norm(cam.center - centroid)
        out["distance"] = out["distance"] + _hinge((c.distance_mm[0] - d) / 100.0) + _hinge((d - c.distance_mm[1]) / 100.0)
    centres = jnp.stack([cam.center for cam in cameras])
    sep, angle = 0.0, []
    for i in range(len(cameras)):
        for j in range(i + 1, len(cameras)):
            sep = sep + _hinge((c.min_separation_mm - jnp.linalg.norm(centres[i] - centres[j])) / 100.0)
            a, b = centres[i] - X0, centres[j] - X0
            cos = jnp.sum(a * b, -1) / (jnp.linalg.norm(a, axis=-1) * jnp.linalg.norm(b, axis=-1))
            angle.append(jnp.degrees(jnp.arccos(jnp.clip(cos, -1.0, 1.0))))
    out["separation"] = sep
    out["angle"] = jnp.sum(_hinge(c.min_angle_deg - jnp.max(jnp.stack(angle), axis=0))) if angle else 0.0
    if c.floor is not None:
        n, off = jnp.asarray(c.floor[0], float), c.floor[1]
        out["floor"] = jnp.sum(_hinge((off - centres @ n / jnp.linalg.norm(n)) / 100.0))
    if c.keep_out is not None:
        lo, hi = jnp.asarray(c.keep_out[0], float), jnp.asarray(c.keep_out[1], float)
        inside = jnp.min(jnp.minimum(centres - lo, hi - centres), axis=1)  # > 0 inside the box, mm
        out["keep_out"] = jnp.sum(_hinge(inside / 100.0))
    return out


def _criterion(b, modes_f, modes_z, name):
    if name == "damping":  # a smooth worst case over modes: the 8-norm of the relative bounds
        r = b["damping"] / modes_z
        return jnp.sum(r**8) ** (1 / 8)
    if name == "damping-mean":
        return jnp.mean(b["damping"] / modes_z)
    if name == "frequency":
        r = b["frequency"] / modes_f
        return jnp.sum(r**8) ** (1 / 8)
    # d-optimal: det of the poles' covariance, as a geometric-mean standard deviation
    return jnp.exp(b["poles_logdet"] / (4 * modes_f.size))


def _objective(x, pose0, cameras0, X0, f, z, s, *, moving, fs, duration, noise_px, criterion, constraints, weight):
    """``log criterion + weight × penalties`` of the layout whose moving cameras have poses
    ``x (6 m,)`` (centre m, rotation vector rad), and the criterion itself (aux)."""
    pose = pose0.at[np.asarray(moving)].set(x.reshape(-1, 6))
    cams = _cameras_at(pose, cameras0)
    crit = _criterion(_bound(cams, X0, f, z, s, fs, duration, noise_px), f, z, criterion)
    return jnp.log(crit) + weight * sum(penalties(cams, X0, constraints).values()), crit


_STATIC = ("moving", "fs", "duration", "criterion")
#: One compiled value-and-gradient per problem size, shared by every start and every call.
_value_and_grad = jax.jit(jax.value_and_grad(_objective, has_aux=True), static_argnames=_STATIC)


def _bfgs(fun, x0, steps: int, max_step: float = 0.1, ftol: float = 1e-6):
    """Minimise ``fun(x) -> (value, grad)`` by BFGS with an Armijo backtracking line search
    (Nocedal & Wright 2006, Alg. 6.1 and 3.1); every trial step is at most ``max_step`` long
    in every coordinate (m or rad: the first by the scale of the starting inverse Hessian,
    later ones by shortening the direction, as Press et al. 2007, *Numerical Recipes*,
    Sec. 9.7, ``lnsrch``'s ``stpmax``; an uncapped quasi-Newton step across the penalties'
    hinges is tens of metres, and halving it back costs ten evaluations a step); stops when
    a step lowers the value by less than ``ftol (1 + |value|)``. Returns ``(x, value,
    history of accepted values)``."""
    x = np.asarray(x0, float)
    f, g = fun(x)
    H = np.eye(x.size) * min(1.0, max_step / max(np.max(np.abs(g)), 1e-300))
    history = [f]
    for _ in range(steps):
        p = -H @ g
        if not g @ p < 0:  # not a descent direction: restart from the scaled gradient
            H = np.eye(x.size) * min(1.0, max_step / max(np.max(np.abs(g)), 1e-300))
            p = -H @ g
        p = p * min(1.0, max_step / max(np.max(np.abs(p)), 1e-300))
        t = 1.0
        while True:
            f_new, g_new = fun(x + t * p)
            if np.isfinite(f_new) and f_new <= f + 1e-4 * t * (g @ p):
                break
            t *= 0.5
            if t < 1e-6:
                return x, f, history
        step, dg = t * p, g_new - g
        if dg @ step > 1e-12:
            rho = 1.0 / (dg @ step)
            V = np.eye(x.size) - rho * np.outer(step, dg)
            H = V @ H @ V.T + rho * np.outer(step, step)
        decrease = f - f_new
        x, f, g = x + step, f_new, g_new
        history.append(f)
        if decrease < ftol * (1.0 + abs(f)) or np.max(np.abs(g)) < 1e-7:
            break
    return x, f, history


def _is_cameras(value) -> bool:
    return isinstance(value, Camera) or (isinstance(value, Sequence) and not isinstance(value, (str, bytes))
                                         and len(value) > 0 and all(isinstance(c, Camera) for c in value))


def _experiment_order(what: str, first, second, third):
    """``(cameras, X0, modes)`` from arguments in the package's order, or in the old
    ``(X0, modes, cameras)`` one (kept for one release, with a ``DeprecationWarning``)."""
    if not _is_cameras(first) and _is_cameras(third):
        warnings.warn(f"{what}(X0, modes, cameras, ...) is deprecated: the order is now (cameras, X0, modes, ...), "
                      "as in vgjax.crlb and design.bound", DeprecationWarning, stacklevel=3)
        return third, first, second
    return first, second, third


@few_blas_threads
def optimize_cameras(cameras0: Sequence[Camera], X0, modes, fs: float, duration: float, noise_px: float, *,
                     criterion: str = "damping", fixed=(), constraints: Constraints | None = None, steps: int = 60,
                     starts: int = 4, jitter: float = 0.15, penalty_weight: float = 10.0, seed: int = 0,
                     lenses=None, progress=None) -> Design:
    """Camera poses that minimise the joint fit's bound on damping (or frequency).

    The arguments come in the package's order for an experiment, ``(cameras, X0, modes,
    fs, duration, noise_px)`` (the old ``(X0, modes, cameras0, ...)`` works for one release,
    with a ``DeprecationWarning``).

    Args:
        cameras0: the starting layout (intrinsics, image sizes and the starting poses).
        X0: ``(P, 3)`` target positions, mm (from the finite-element model or a survey).
        modes: the predicted modes (:class:`vgjax.Modes` or a mapping of ``frequency`` Hz,
            ``damping`` ratio, ``shapes`` ``(n, P, 3)`` complex amplitudes in mm: the free
            decay's expected size).
        fs: frame rate, Hz. duration: record length, s. noise_px: tracking noise, px.
        criterion: ``"damping"`` (the worst mode's CRLB(ζ)/ζ, as a smooth 8-norm),
            ``"damping-mean"``, ``"frequency"`` (worst CRLB(f)/f) or ``"d-optimal"``
            (the determinant of the poles' covariance, D-optimality).
        fixed: indices of cameras that stay where they are (the others move).
        constraints: :class:`Constraints` (default: ``Constraints()``).
        steps: BFGS iterations per start (each one compiled value-and-gradient
            evaluation, more in a line search). starts: the start layout plus ``starts - 1`` jittered
            copies (centres moved by ``jitter`` × their distance, then turned to look at
            the targets' centroid). penalty_weight: weight of the squared violations
            against the log of the criterion. seed: of the jitter.
        lenses: optional focal lengths (px, on the cameras' sensors) to choose from: the
            moving cameras get each in turn (``fy`` scaled with ``fx``), each lens its own
            optimised layout, and the plan is the one with the lowest objective
            (``Design.lens_px``, ``Design.by_lens``); the bound before is the start's, with
            its own lens.
        progress: called with a line after each start (its objective and steps; with
            ``lenses``, the lens first); None: quiet.

    Returns:
        :class:`Design`.

    Reference: Cramér–Rao bound of the joint model (:func:`vgjax.crlb`); optimal
    experiment design (Pukelsheim, *Optimal Design of Experiments*, 1993, Ch. 6).
    """
    from vgjax.eigensystem import modal_arrays

    cameras0, X0, modes = _experiment_order("optimize_cameras", cameras0, X0, modes)
    if criterion not in CRITERIA:
        raise InputError(f"criterion must be one of {CRITERIA}, got {criterion!r}")
    cameras0 = validation.cameras("cameras0", cameras0, min_count=2)
    if lenses is not None:
        focals = [validation.positive("lenses", f) for f in np.atleast_1d(np.asarray(lenses, dtype=float))]
        if not focals:
            raise InputError("lenses must list at least one focal length, px")
        kw = dict(criterion=criterion, fixed=fixed, constraints=constraints, steps=steps, starts=starts,
                  jitter=jitter, penalty_weight=penalty_weight, seed=seed)
        stay = {int(j) for j in fixed}
        plans = {}
        for focal in focals:
            with_lens = [c if i in stay else _with_focal(c, focal) for i, c in enumerate(cameras0)]
            said = None if progress is None else lambda line, f=focal: progress(f"lens {f:g} px: {line}")
            plans[focal] = optimize_cameras(with_lens, X0, modes, fs, duration, noise_px, progress=said, **kw)
        chosen = min(plans, key=lambda f: min(plans[f].starts))
        plan = plans[chosen]
        f_, z_, _ = modal_arrays(modes, np.shape(X0)[0])
        before = {k: np.asarray(v) for k, v in bound(cameras0, X0, modes, fs, duration, noise_px).items()}
        return dataclasses.replace(plan, cameras_start=list(cameras0), bound_before=before,
                                   value_before=float(_criterion(before, f_, z_, criterion)), lens_px=chosen,
                                   by_lens={f: p.value_after for f, p in plans.items()})
    if any(c.image_size == (0, 0) for c in cameras0):
        raise InputError("cameras0: every camera needs its image_size (width, height) for the image constraint")
    X0 = np.asarray(validation.array("X0", X0, ndim=2, last=3))
    f, z, s = modal_arrays(modes, X0.shape[0])
    if np.any(z <= 0):
        raise InputError("modes: damping guesses must be > 0 (the criterion is relative to them)")
    fs, duration = validation.positive("fs", fs), validation.positive("duration", duration)
    noise_px = validation.positive("noise_px", noise_px)
    fixed = sorted({int(i) for i in fixed})
    if any(not 0 <= i < len(cameras0) for i in fixed) or len(fixed) == len(cameras0):
        raise InputError(f"fixed must name some (not all) of the {len(cameras0)} cameras by index, got {fixed}")
    constraints = Constraints() if constraints is None else constraints
    if not isinstance(constraints, Constraints):
        raise InputError(f"constraints must be a vgjax.design.Constraints, got {type(constraints).__name__}")
    steps = validation.positive("steps", steps, integer=True)
    starts = validation.positive("starts", starts, integer=True)
    moving = np.array([i not in fixed for i in range(len(cameras0))])
    pose0 = _poses(cameras0)
    modes_t = {"frequency": f, "damping": z, "shapes": s}
    data = (pose0, list(cameras0), jnp.asarray(X0), jnp.asarray(f), jnp.asarray(z), jnp.asarray(s))
    options = dict(moving=tuple(bool(m) for m in moving), fs=float(fs), duration=float(duration),
                   noise_px=float(noise_px), criterion=criterion, constraints=constraints, weight=float(penalty_weight))

    def fun(x):
        (v, _), g = _value_and_grad(jnp.asarray(x), *data, **options)
        return float(v), np.asarray(g)

    rng = np.random.default_rng(seed)
    centroid = X0.mean(axis=0)
    results = []
    for k in range(starts):
        if k == 0:
            x0 = np.asarray(pose0)[moving]
        else:
            from vgjax.camera import look_at

            jittered = []
            for i in np.nonzero(moving)[0]:
                cam = cameras0[i]
                centre = np.asarray(cam.center)
                centre = centre + jitter * np.linalg.norm(centre - centroid) * rng.standard_normal(3)
                turned = look_at(np.asarray(cam.K), centre, centroid, up=-np.asarray(cam.R)[1],
                                 image_size=cam.image_size, dist=np.asarray(cam.dist))
                jittered.append(np.r_[centre / 1000.0, np.asarray(turned.rvec)])
            x0 = np.array(jittered)
        x, value, history = _bfgs(fun, x0.reshape(-1), steps)
        if progress is not None:
            progress(f"start {k + 1}/{starts}: objective {value:.4g} after {len(history) - 1} BFGS steps")
        pose = np.asarray(pose0).copy()
        pose[moving] = x.reshape(-1, 6)
        results.append((value, pose, history))
    best = min(range(starts), key=lambda k: results[k][0])
    _, pose, hist = results[best]
    cams = _cameras_at(jnp.asarray(pose), cameras0)
    before = {k: np.asarray(v) for k, v in bound(cameras0, X0, modes_t, fs, duration, noise_px).items()}
    after = {k: np.asarray(v) for k, v in bound(cams, X0, modes_t, fs, duration, noise_px).items()}
    pen = {k: float(v) for k, v in penalties(cams, X0, constraints).items()}
    return Design(cameras=cams, cameras_start=list(cameras0), criterion=criterion,  # the criterion from the bounds:
                  value_before=float(_criterion(before, f, z, criterion)),  # no objective compiled for it alone
                  value_after=float(_criterion(after, f, z, criterion)),
                  bound_before=before, bound_after=after, history=np.asarray(hist),
                  starts=[r[0] for r in results], active=pen)


def choose_rate_and_duration(cameras, X0, modes, noise_px: float, *, rates=(50.0, 100.0, 150.0, 300.0),
                             durations=(10.0, 30.0, 60.0, 120.0), progress=None) -> dict:
    """The damping and frequency bounds of every mode over a grid of frame rates and record lengths.

    Arguments in the package's order, ``(cameras, X0, modes, noise_px)`` (the old ``(X0,
    modes, cameras, noise_px)`` works for one release, with a ``DeprecationWarning``).

    Args:
        cameras, X0, modes, noise_px: as :func:`optimize_cameras` (the layout as planned).
        rates: frame rates, Hz. durations: record lengths, s.
        progress: called with a line after each rate's row of bounds; None: quiet.

    Returns:
        dict with ``rates`` ``(R,)``, ``durations`` ``(D,)``, ``damping`` and ``frequency``
        ``(R, D, n)`` bounds (ratio, Hz), and ``relative_damping`` ``(R, D, n)`` = bound / ζ.
        For slow, lightly damped modes the record length matters most: the bound falls
        steeply until the record spans a few decay times ``1 / (ζ ω)``.

    Each cell is :func:`bound` (the same values, to rounding), computed as a sum of the Fisher
    information of chunks of :data:`GRID_CHUNK_FRAMES` frames: two compiled programs serve every
    rate and record length of the grid (and of the next grid of the same layout size), where
    one per cell would be compiled otherwise.
    """
    from vgjax.eigensystem import modal_arrays

    cameras, X0, modes = _experiment_order("choose_rate_and_duration", cameras, X0, modes)
    cameras = validation.cameras("cameras", cameras, min_count=2)
    X0 = np.asarray(validation.array("X0", X0, ndim=2, last=3))
    f, z, s = modal_arrays(modes, X0.shape[0])
    rates = np.asarray([validation.positive("rates", r) for r in np.atleast_1d(rates)])
    durations = np.asarray([validation.positive("durations", d) for d in np.atleast_1d(durations)])
    if np.round(rates.min() * durations.min()) < 1:
        raise InputError(f"rates x durations: every cell needs at least one frame; {rates.min():g} fps for "
                         f"{durations.min():g} s has none")
    noise = validation.positive("noise_px", noise_px)
    X0f, f, z, s = (jnp.asarray(a) for a in (X0, f, z, s))
    damping = np.zeros((rates.size, durations.size, f.size))
    frequency = np.zeros_like(damping)
    for i, fs in enumerate(rates):
        for j, T in enumerate(durations):
            b = _bound_by_chunks(cameras, X0f, f, z, s, float(fs), float(T), noise)
            damping[i, j], frequency[i, j] = b["damping"], b["frequency"]
        if progress is not None:
            progress(f"{i + 1}/{rates.size} rates: {fs:g} fps done")
    return {"rates": rates, "durations": durations, "damping": damping, "frequency": frequency,
            "relative_damping": damping / z}
