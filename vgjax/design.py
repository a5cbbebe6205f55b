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
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from vgjax import _checks
from vgjax.camera import Camera, rodrigues, rotation_to_rvec
from vgjax.errors import InputError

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


@dataclasses.dataclass
class Design:
    """Result of :func:`optimize_cameras`.

    Attributes:
        cameras: the planned cameras (poses optimised, intrinsics as given).
        cameras_start: the layout it started from.
        criterion: the scalarised bound's name; value_before, value_after: its value.
        bound_before, bound_after: :func:`vgjax.crlb` of the start and the plan
            (``frequency`` Hz and ``damping`` standard deviations per mode).
        history: the criterion at each evaluation of the best start (line-search trials included).
        starts: the final objective (log criterion + weighted penalties) of every start
            (the first starts from ``cameras0`` itself).
        active: each constraint's penalty at the plan (0: satisfied with room; > 0: at or
            past its limit), by name.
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

    @property
    def gain(self) -> np.ndarray:
        """Predicted ratio of damping bounds, start over plan, per mode (> 1: the plan is better)."""
        return np.asarray(self.bound_before["damping"]) / np.asarray(self.bound_after["damping"])


def bound(cameras, X0, modes, fs: float, duration: float, noise_px: float) -> dict:
    """The joint fit's Cramér–Rao bound for one layout (as :func:`vgjax.crlb`, default prior)
    and ``poles_logdet``: log det of the covariance of the poles (decay rate, damped
    frequency), the D-optimality criterion. Differentiable in the cameras.

    Returns:
        dict: ``frequency`` (Hz) and ``damping`` ``(n,)`` standard-deviation bounds, ``poles_logdet``.
    """
    from vgjax.eigensystem import Modes
    from vgjax.joint import api
    from vgjax.joint.stats import covariance, linear_poles, modal_std
    from vgjax.simulate import _modes_arrays

    f, z, s = _modes_arrays(modes, np.shape(X0)[0])
    C, T, P = len(cameras), int(round(duration * fs)), np.shape(X0)[0]
    init = Modes(frequency=jnp.asarray(f), damping=jnp.asarray(z), shapes=jnp.asarray(s), emac=jnp.ones(f.size),
                 mpc=jnp.ones(f.size))
    _, _, _, layout, model = api._prepare(cameras, np.ones((C, T, P, 2)), fs, init, None, False, 0, noise_px=noise_px)
    params = api._pack(f, z, s, jnp.asarray(X0), 0, model.extra0())
    cov_g = covariance(model, params)[0]
    block = cov_g[: 2 * f.size, : 2 * f.size]
    f_std, z_std = modal_std(linear_poles(params.poles), block)
    return {"frequency": f_std, "damping": z_std, "poles_logdet": jnp.linalg.slogdet(block)[1]}


def _poses(cameras):
    """``(C, 6)`` centre (m) and rotation vector (rad) of each camera."""
    return jnp.stack([jnp.concatenate([c.center / 1000.0, c.rvec]) for c in cameras])


def _cameras_at(pose, template):
    out = []
    for k, c in enumerate(template):
        centre, rvec = pose[k, :3] * 1000.0, pose[k, 3:]
        out.append(Camera(K=c.K, dist=c.dist, rvec=rvec, tvec=-rodrigues(rvec) @ centre, image_size=c.image_size))
    return out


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
        n, off = jnp.asarray(c.floor[0], float), float(c.floor[1])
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


def optimize_cameras(X0, modes, cameras0: Sequence[Camera], fs: float, duration: float, noise_px: float, *,
                     criterion: str = "damping", fixed=(), constraints: Constraints | None = None, steps: int = 60,
                     starts: int = 4, jitter: float = 0.15, penalty_weight: float = 10.0, seed: int = 0) -> Design:
    """Camera poses that minimise the joint fit's bound on damping (or frequency).

    Args:
        X0: ``(P, 3)`` target positions, mm (from the finite-element model or a survey).
        modes: the predicted modes (:class:`vgjax.Modes` or a mapping of ``frequency`` Hz,
            ``damping`` ratio, ``shapes`` ``(n, P, 3)`` complex amplitudes in mm: the free
            decay's expected size).
        cameras0: the starting layout (intrinsics, image sizes and the starting poses).
        fs: frame rate, Hz. duration: record length, s. noise_px: tracking noise, px.
        criterion: ``"damping"`` (the worst mode's CRLB(ζ)/ζ, as a smooth 8-norm),
            ``"damping-mean"``, ``"frequency"`` (worst CRLB(f)/f) or ``"d-optimal"``
            (the determinant of the poles' covariance, D-optimality).
        fixed: indices of cameras that stay where they are (the others move).
        constraints: :class:`Constraints` (default: ``Constraints()``).
        steps: BFGS steps per start. starts: the start layout plus ``starts - 1`` jittered
            copies (centres moved by ``jitter`` × their distance, then turned to look at
            the targets' centroid). penalty_weight: weight of the squared violations
            against the log of the criterion. seed: of the jitter.

    Returns:
        :class:`Design`.

    Reference: Cramér–Rao bound of the joint model (:func:`vgjax.crlb`); optimal
    experiment design (Pukelsheim, *Optimal Design of Experiments*, 1993, Ch. 6).
    """
    from vgjax.simulate import _modes_arrays

    if criterion not in CRITERIA:
        raise InputError(f"criterion must be one of {CRITERIA}, got {criterion!r}")
    cameras0 = _checks.cameras("cameras0", cameras0, min_count=2)
    if any(c.image_size == (0, 0) for c in cameras0):
        raise InputError("cameras0: every camera needs its image_size (width, height) for the image constraint")
    X0 = np.asarray(_checks.array("X0", X0, ndim=2, last=3))
    f, z, s = _modes_arrays(modes, X0.shape[0])
    if np.any(z <= 0):
        raise InputError("modes: damping guesses must be > 0 (the criterion is relative to them)")
    fs, duration = _checks.positive("fs", fs), _checks.positive("duration", duration)
    noise_px = _checks.positive("noise_px", noise_px)
    fixed = sorted({int(i) for i in fixed})
    if any(not 0 <= i < len(cameras0) for i in fixed) or len(fixed) == len(cameras0):
        raise InputError(f"fixed must name some (not all) of the {len(cameras0)} cameras by index, got {fixed}")
    constraints = constraints or Constraints()
    steps = _checks.positive("steps", steps, integer=True)
    starts = _checks.positive("starts", starts, integer=True)
    moving = np.array([i not in fixed for i in range(len(cameras0))])
    pose0 = _poses(cameras0)
    modes_t = {"frequency": f, "damping": z, "shapes": s}

    def value(pose, with_penalty=True):
        cams = _cameras_at(pose, cameras0)
        b = bound(cams, X0, modes_t, fs, duration, noise_px)
        crit = _criterion(b, jnp.asarray(f), jnp.asarray(z), criterion)
        if not with_penalty:
            return crit
        return jnp.log(crit) + penalty_weight * sum(penalties(cams, X0, constraints).values())

    history = []

    def objective(x, _):
        pose = pose0.at[moving].set(x.reshape(-1, 6))
        v = value(pose)
        jax.debug.callback(lambda a: history.append(float(a)), v)
        return v

    solver = optx.BFGS(rtol=1e-6, atol=1e-6)
    rng = np.random.default_rng(seed)
    centroid = X0.mean(axis=0)
    results = []
    for k in range(starts):
        if k == 0:
            x0 = pose0[moving]
        else:
            from vgjax.simulate import look_at

            jittered = []
            for i in np.nonzero(moving)[0]:
                cam = cameras0[i]
                centre = np.asarray(cam.center)
                d = np.linalg.norm(centre - centroid)
                centre = centre + jitter * d * rng.standard_normal(3)
                c2 = look_at(np.asarray(cam.K), centre, centroid, up=np.asarray(cam.R)[1] * -1,
                             image_size=cam.image_size, dist=np.asarray(cam.dist))
                jittered.append(np.r_[centre / 1000.0, np.asarray(c2.rvec)])
            x0 = jnp.asarray(np.array(jittered))
        history.clear()
        sol = optx.minimise(objective, solver, jnp.asarray(x0).reshape(-1), max_steps=steps, throw=False)
        pose = pose0.at[moving].set(sol.value.reshape(-1, 6))
        results.append((float(value(pose)), pose, list(history)))
    best = min(range(starts), key=lambda k: results[k][0])
    _, pose, hist = results[best]
    cams = _cameras_at(pose, cameras0)
    cams = [Camera(K=c.K, dist=c.dist, rvec=np.asarray(c.rvec), tvec=np.asarray(c.tvec), image_size=c.image_size)
            for c in cams]
    before = {k: np.asarray(v) for k, v in bound(cameras0, X0, modes_t, fs, duration, noise_px).items()}
    after = {k: np.asarray(v) for k, v in bound(cams, X0, modes_t, fs, duration, noise_px).items()}
    pen = {k: float(v) for k, v in penalties(cams, X0, constraints).items()}
    return Design(cameras=cams, cameras_start=list(cameras0), criterion=criterion,
                  value_before=float(value(pose0, False)), value_after=float(value(pose, False)),
                  bound_before=before, bound_after=after, history=np.asarray(hist),
                  starts=[r[0] for r in results], active=pen)


def choose_rate_and_duration(X0, modes, cameras, noise_px: float, *, rates=(50.0, 100.0, 150.0, 300.0),
                             durations=(10.0, 30.0, 60.0, 120.0)) -> dict:
    """The damping and frequency bounds of every mode over a grid of frame rates and record lengths.

    Args:
        X0, modes, cameras, noise_px: as :func:`optimize_cameras` (the layout as planned).
        rates: frame rates, Hz. durations: record lengths, s.

    Returns:
        dict with ``rates`` ``(R,)``, ``durations`` ``(D,)``, ``damping`` and ``frequency``
        ``(R, D, n)`` bounds (ratio, Hz), and ``relative_damping`` ``(R, D, n)`` = bound / ζ.
        For slow, lightly damped modes the record length matters most: the bound falls
        steeply until the record spans a few decay times ``1 / (ζ ω)``.
    """
    from vgjax.simulate import _modes_arrays

    cameras = _checks.cameras("cameras", cameras, min_count=2)
    X0 = np.asarray(_checks.array("X0", X0, ndim=2, last=3))
    f, z, s = _modes_arrays(modes, X0.shape[0])
    rates = np.asarray([_checks.positive("rates", r) for r in np.atleast_1d(rates)])
    durations = np.asarray([_checks.positive("durations", d) for d in np.atleast_1d(durations)])
    damping = np.zeros((rates.size, durations.size, f.size))
    frequency = np.zeros_like(damping)
    for i, fs in enumerate(rates):
        for j, T in enumerate(durations):
            b = bound(cameras, X0, {"frequency": f, "damping": z, "shapes": s}, fs, T, noise_px)
            damping[i, j], frequency[i, j] = b["damping"], b["frequency"]
    return {"rates": rates, "durations": durations, "damping": damping, "frequency": frequency,
            "relative_damping": damping / z}
