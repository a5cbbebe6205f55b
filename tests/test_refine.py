import warnings

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

import vgjax
from vgjax import simulate

SMALL = dict(duration=8.0, n_targets=6)


def _perturbed(truth, rel=1e-3):
    return vgjax.Modes(frequency=jnp.asarray(truth.frequency * (1 + rel)), damping=jnp.asarray(truth.damping * 1.3),
                       shapes=jnp.asarray(truth.shapes * 1.02), emac=jnp.ones(5), mpc=jnp.ones(5))


@pytest.mark.slow
def test_noise_free_returns_truth():
    ex = simulate.antenna(noise_px=0.0, **SMALL)
    fit = vgjax.refine(ex.cameras, ex.uv, ex.fs, _perturbed(ex.truth))
    assert fit.converged
    np.testing.assert_allclose(np.asarray(fit.modes.frequency), ex.truth.frequency, rtol=1e-8)
    np.testing.assert_allclose(np.asarray(fit.modes.damping), ex.truth.damping, rtol=1e-8)
    np.testing.assert_allclose(np.asarray(fit.modes.shapes), ex.truth.shapes, atol=1e-8)
    np.testing.assert_allclose(np.asarray(fit.X0), ex.truth.X0, atol=1e-8)
    assert float(fit.cost) < 1e-12 and float(fit.rms_px) < 1e-7


@pytest.mark.slow
def test_noise_rms_and_standard_errors_match_monte_carlo():
    seeds = range(16)
    exs = [simulate.antenna(noise_px=0.1, seed=s, **SMALL) for s in seeds]
    init = [_perturbed(ex.truth, rel=2e-4) for ex in exs]
    fit = vgjax.refine_batch(exs[0].cameras, np.stack([ex.uv for ex in exs]), exs[0].fs, init)
    assert fit.modes.frequency.shape == (16, 5)
    assert np.all(np.asarray(fit.result) == 0)
    np.testing.assert_allclose(np.asarray(fit.rms_px), 0.1, rtol=0.05)
    truth = exs[0].truth
    for what in ("frequency", "damping"):
        est = np.asarray(getattr(fit.modes, what))
        spread = np.sqrt(np.mean((est - getattr(truth, what)) ** 2, axis=0))  # (5,)
        reported = np.median(np.asarray(getattr(fit.modes, f"{what}_std")), axis=0)
        ratio = spread / reported  # per mode: 16 seeds give each ratio a ~18 % sampling spread
        assert np.all((0.6 < ratio) & (ratio < 1.5)), (what, ratio)


@pytest.mark.slow
def test_batch_matches_single_refine():
    exs = [simulate.antenna(noise_px=0.1, seed=s, **SMALL) for s in (0, 1)]
    init = [_perturbed(ex.truth, rel=2e-4) for ex in exs]
    batch = vgjax.refine_batch(exs[0].cameras, np.stack([ex.uv for ex in exs]), exs[0].fs, init)
    single = vgjax.refine(exs[1].cameras, exs[1].uv, exs[1].fs, init[1])
    np.testing.assert_allclose(np.asarray(batch.modes.damping[1]), np.asarray(single.modes.damping), rtol=1e-6)


def test_crlb_matches_reported_standard_errors():
    ex = simulate.antenna(noise_px=0.1, **SMALL)
    fit = vgjax.refine(ex.cameras, ex.uv, ex.fs, _perturbed(ex.truth, rel=2e-4))
    bound = vgjax.crlb(ex.cameras, ex.truth.X0, ex.truth.modes, ex.fs, SMALL["duration"], 0.1)
    np.testing.assert_allclose(np.asarray(fit.modes.damping_std), bound["damping"], rtol=0.1)
    np.testing.assert_allclose(np.asarray(fit.modes.frequency_std), bound["frequency"], rtol=0.1)


@pytest.mark.slow
def test_time_offset_recovered_and_missing_masked():
    offset = 0.3 / 150.0
    ex = simulate.antenna(noise_px=0.05, time_offsets=[0.0, offset], missing=0.1, **SMALL)
    fit = vgjax.refine(ex.cameras, ex.uv, ex.fs, _perturbed(ex.truth, rel=2e-4), time_offsets=True)
    assert fit.converged
    assert abs(float(fit.time_offsets[1]) - offset) * 150.0 < 0.02
    assert float(fit.time_offsets_std[1]) > 0
    np.testing.assert_allclose(np.asarray(fit.rms_px), 0.05, rtol=0.05)


def test_fixed_cameras_gauge():
    ex = simulate.antenna(noise_px=0.0, **SMALL)
    fit = vgjax.refine(ex.cameras, ex.uv, ex.fs, _perturbed(ex.truth), prior="fixed")
    np.testing.assert_allclose(np.asarray(fit.modes.damping), ex.truth.damping, rtol=1e-8)
    np.testing.assert_array_equal(np.asarray(fit.cameras[1].tvec), np.asarray(ex.cameras[1].tvec))


def test_cameras_model_needs_uniform_sample_times():
    """The cameras model evaluates its time basis on the grid t_0 + k dt where dt is set,
    so it refuses other sample times instead of fitting a wrong motion (also a long
    record's rounding passes); with_times takes any times (the direct basis), and on the
    grid both bases give the same normal blocks."""
    import dataclasses

    ex = simulate.antenna(noise_px=0.1, duration=0.5, n_targets=3)
    model, params, _ = vgjax.joint.joint_problem(ex.cameras, ex.uv, ex.fs, ex.truth.modes)
    t = np.asarray(model.t)
    dataclasses.replace(model, t=jnp.asarray(t + 0.25))  # shifted: still uniform
    dataclasses.replace(model, t=jnp.arange(10**7) / ex.fs)  # a long record's rounding
    warped = jnp.asarray(t * (1 + 0.01 * t))
    with pytest.raises(vgjax.InputError, match="uniform sample times"):
        dataclasses.replace(model, t=warped)
    assert model.with_times(warped).dt is None
    for a, b in zip(model.normal_blocks(params), model.with_times(model.t).normal_blocks(params)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-9, atol=1e-9)


def test_bad_input():
    ex = simulate.antenna(noise_px=0.1, duration=2.0, n_targets=4)
    init = ex.truth.modes
    with pytest.raises(vgjax.InputError, match="C = 2 cameras"):
        vgjax.refine(ex.cameras, ex.uv[:1], ex.fs, init)
    with pytest.raises(vgjax.InputError, match="init has no modes"):
        vgjax.refine(ex.cameras, ex.uv, ex.fs, init.select(np.zeros(5, bool)))
    with pytest.raises(vgjax.InputError, match="init.shapes"):
        vgjax.refine(ex.cameras, ex.uv[:, :, :3], ex.fs, init)
    uv = ex.uv.copy()
    uv[:, :, 2] = np.nan
    with pytest.raises(vgjax.InputError, match=r"targets \[2\] have no observation"):
        vgjax.refine(ex.cameras, uv, ex.fs, init)
    with pytest.raises(vgjax.InputError, match="robust"):
        vgjax.refine(ex.cameras, ex.uv, ex.fs, init, robust="l1")
    with pytest.raises(vgjax.InputError, match="prior"):
        vgjax.refine(ex.cameras, ex.uv, ex.fs, init, prior=0.1)


@pytest.mark.parametrize("time_offsets, prior, drift, intrinsics, one_d",
                         [pytest.param(True, None, 1, True, False, marks=pytest.mark.slow),
                          (True, None, 1, True, True),
                          (False, "fixed", 0, False, False), (False, None, 0, False, True)])
def test_structured_normal_equations_match_dense_jacobian(time_offsets, prior, drift, intrinsics, one_d,
                                                         monkeypatch):
    """The cameras model's analytic Schur blocks equal J^T J and J^T r of the dense autodiff
    Jacobian of its residuals, and the generic per-block autodiff blocks any model gets
    (also with per-observation uncertainties, 1-D directions and a held coordinate); its
    per-frame scores equal the per-block autodiff ones. Time runs in chunks of 7 frames,
    the last overlapping the one before."""
    import jax

    from vgjax.joint import api, observe, schur
    ex = simulate.antenna(noise_px=0.1, duration=0.5, n_targets=3, time_offsets=[0.0, 1e-3], missing=0.1)
    init = _perturbed(ex.truth)
    kw = {}
    if one_d:
        rng = np.random.default_rng(0)
        angle = rng.uniform(0, np.pi, ex.uv.shape[0:1] + ex.uv.shape[2:3])
        directions = np.stack([np.cos(angle), np.sin(angle)], -1) * (rng.random(angle.shape) < 0.5)[..., None]
        std = rng.uniform(0.05, 0.2, ex.uv.shape)
        std[..., 1] = np.where(np.any(directions != 0, -1)[:, None], np.inf, std[..., 1])
        kw = dict(uv_std=std, directions=directions)
    cams, uv, fs, layout, model = api._prepare(ex.cameras, ex.uv, ex.fs, init, prior, time_offsets, drift,
                                               intrinsics=intrinsics, **kw)
    params = api._initial_params(cams, uv, fs, init, layout, model)
    params = eqx.tree_at(lambda p: p.local, params, params.local + 0.01)
    if intrinsics:
        params = eqx.tree_at(lambda p: p.extra["intr"], params, params.extra["intr"] * 1.001)
    if one_d:  # target 0's depth held at its rest position, as refine holds an undetermined coordinate
        hold = np.full(params.local[:, 0].shape, np.nan)
        hold[0, 2] = params.local[0, 0, 2]
        model = eqx.tree_at(lambda m: m.hold, model, jnp.asarray(hold), is_leaf=lambda x: x is None)
    T, P = ex.uv.shape[1:3]
    monkeypatch.setattr(observe, "CHUNK_SAMPLES", 7 * P)
    assert T % 7, "the last chunk should overlap"
    np.testing.assert_allclose(np.asarray(model.stacked_residuals(params)),  # all targets at once, and per target
                               np.asarray(observe.Observation.stacked_residuals(model, params)), rtol=1e-12, atol=1e-12)
    U, W, V, bp, bg = model.normal_blocks(params)
    for a, b in zip((U, W, V, bp, bg), schur.normal_blocks_autodiff(model, params)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-9, atol=1e-6)
    rng = np.random.default_rng(1)  # any U^-1 W and scale: the scores are linear in them
    UiW, d = jnp.asarray(rng.normal(size=W.shape)), jnp.asarray(rng.uniform(0.5, 2.0, V.shape[0]))
    np.testing.assert_allclose(np.asarray(model.time_scores(params, UiW, d)),
                               np.asarray(schur.time_scores_autodiff(model, params, UiW, d)), rtol=1e-9, atol=1e-9)
    # dense: the globals as schur.global_vector orders them, then the local blocks
    g0, P, (q, k) = schur.global_vector(params), params.local.shape[0], params.local.shape[1:]
    unravel = lambda x: eqx.tree_at(lambda p: p.local, schur.with_globals(params, x[:g0.size]),  # noqa: E731
                                    x[g0.size:].reshape(P, q, k))
    res = lambda x: jax.flatten_util.ravel_pytree(model.residuals(unravel(x)))[0]  # noqa: E731
    x0 = jnp.concatenate([g0, params.local.reshape(-1)])
    J, r = jax.jacfwd(res)(x0), res(x0)
    N, b = J.T @ J, J.T @ r
    g_idx = np.arange(g0.size)
    for p in range(P):
        t_idx = g0.size + p * q * k + np.arange(q * k)
        np.testing.assert_allclose(np.asarray(U[p]), np.asarray(N[np.ix_(t_idx, t_idx)]), rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(np.asarray(W[p]), np.asarray(N[np.ix_(t_idx, g_idx)]), rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(np.asarray(bp[p]), np.asarray(b[t_idx]), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(np.asarray(V), np.asarray(N[np.ix_(g_idx, g_idx)]), rtol=1e-9, atol=1e-6)
    np.testing.assert_allclose(np.asarray(bg), np.asarray(b[g_idx]), rtol=1e-9, atol=1e-9)


def _stripes_along_x(noise_px=0.01):
    """Targets on a plate with stripes along world x, filmed by two cameras one above the
    other (no roll) and tracked in the 1-D mode: each camera measures v only, u stays at its
    start. Mode 0 sways along x (and a little in z), mode 1 bends in y and z."""
    K = np.array([[800.0, 0.0, 320.0], [0.0, 800.0, 240.0], [0.0, 0.0, 1.0]])
    cams = [simulate.look_at(K, (0.0, dy, 1500.0)) for dy in (-400.0, 400.0)]
    X0 = np.array([[-200.0, -60.0, 0.0], [-70.0, 50.0, 0.0], [60.0, -40.0, 0.0], [190.0, 70.0, 0.0]])
    shapes = np.zeros((2, 4, 3), complex)
    shapes[0, :, 0], shapes[0, :, 2] = 2.0, 0.3 * np.linspace(-1, 1, 4)
    shapes[1, :, 1], shapes[1, :, 2] = 0.5 * np.linspace(0.5, 1, 4), 1.5 * np.linspace(0.2, 1, 4) * (1 + 0.3j)
    modes = vgjax.Modes(frequency=jnp.array([3.1, 7.3]), damping=jnp.array([0.02, 0.03]), shapes=jnp.asarray(shapes),
                        emac=jnp.ones(2), mpc=jnp.ones(2))
    ex = simulate.experiment(cams, X0, modes, 100.0, 3.0, noise_px)
    uv = ex.uv.copy()
    uv[..., 0] = uv[:, :1, :, 0]  # frozen: not measured
    std = np.stack([np.full(uv.shape[:-1], noise_px), np.full(uv.shape[:-1], np.inf)], -1)
    return ex, uv, std, np.broadcast_to([0.0, 1.0], (2, 4, 2))


@pytest.mark.slow
def test_one_d_tracks_are_one_equation_per_camera():
    """1-D tracks in a stereo fit: the frozen component across the stripes is not a
    measurement of zero motion. Unweighted, the fit reads mode 0's x-sway as nearly none;
    with uv_std and directions the motion along x is undetermined (NaN, with a warning) and
    the measured components are right."""
    ex, uv, std, directions = _stripes_along_x()
    init = ex.truth.modes
    frozen = std.copy()
    frozen[..., 1] = 0.01  # the frozen component as a measurement (of no motion), as the unweighted fit reads it
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", vgjax.ModelWarning)  # it misfits, as it should
        old = vgjax.refine(ex.cameras, uv, ex.fs, init, uv_std=frozen, directions=directions)
    assert np.max(np.abs(np.asarray(old.modes.shapes)[0, :, 0] - 2.0)) > 1.0  # a confident wrong answer
    with pytest.warns(vgjax.IllConditionedWarning, match="along x"):
        fit = vgjax.refine(ex.cameras, uv, ex.fs, init, uv_std=std, directions=directions)
    shapes = np.asarray(fit.modes.shapes)
    assert np.isnan(shapes[..., 0]).all() and np.isinf(np.asarray(fit.X0_std)[:, 0]).all()
    np.testing.assert_allclose(shapes[..., 1:], ex.truth.shapes[..., 1:], atol=0.05)
    np.testing.assert_allclose(np.asarray(fit.modes.frequency), ex.truth.frequency, rtol=3e-3)
    assert fit.converged and 0.8 < float(fit.rms_px) / 0.01 < 1.2  # the noise level of the measured component
    with pytest.raises(vgjax.InputError, match="not both"):
        vgjax.refine(ex.cameras, uv, ex.fs, init, uv_std=std, noise_px=0.01)


@pytest.mark.slow
def test_gradient_through_the_solve_matches_finite_differences():
    """d(refined damping, frequency)/d(pixels, focal length) by the implicit adjoint vs central differences."""
    import jax

    ex = simulate.antenna(noise_px=0.1, **SMALL)  # the shape of the other tests: their compiled start is reused
    start = vgjax.refine(ex.cameras, ex.uv, ex.fs, ex.truth.modes)
    assert start.converged

    def loss(uv, cams):
        fit = vgjax.refine(cams, uv, ex.fs, start)
        return 1e4 * fit.modes.damping[0] + fit.modes.frequency[3]

    def with_focal(delta):
        c = ex.cameras[1]
        return [ex.cameras[0], vgjax.Camera(K=c.K.at[0, 0].add(delta), dist=c.dist, rvec=c.rvec, tvec=c.tvec,
                                            image_size=c.image_size)]

    uv = jnp.asarray(ex.uv)
    g_uv, g_cams = jax.grad(loss, argnums=(0, 1))(uv, ex.cameras)
    direction = np.random.default_rng(0).standard_normal(uv.shape)
    eps = 1e-3
    fd_uv = (loss(uv + eps * direction, ex.cameras) - loss(uv - eps * direction, ex.cameras)) / (2 * eps)
    np.testing.assert_allclose(float(jnp.sum(g_uv * direction)), float(fd_uv), rtol=1e-5)
    fd_focal = (loss(uv, with_focal(1e-2)) - loss(uv, with_focal(-1e-2))) / 2e-2
    np.testing.assert_allclose(float(g_cams[1].K[0, 0]), float(fd_focal), rtol=1e-3)


def test_restart_from_fit_keeps_the_optimum():
    ex = simulate.antenna(noise_px=0.1, **SMALL)
    fit = vgjax.refine(ex.cameras, ex.uv, ex.fs, _perturbed(ex.truth, rel=2e-4), time_offsets=True)
    again = vgjax.refine(ex.cameras, ex.uv, ex.fs, fit, time_offsets=True)
    assert again.converged
    np.testing.assert_allclose(float(again.cost), float(fit.cost), rtol=1e-10)
    np.testing.assert_allclose(np.asarray(again.modes.damping), np.asarray(fit.modes.damping), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(again.time_offsets), np.asarray(fit.time_offsets), atol=1e-9)
    with pytest.raises(vgjax.InputError, match="drift degree"):
        vgjax.refine(ex.cameras, ex.uv, ex.fs, fit, time_offsets=True, drift=1)


@pytest.mark.slow
def test_free_intrinsics_noise_free_truth_and_standard_errors_match_crlb():
    ex = simulate.antenna(noise_px=0.0, **SMALL)
    fit = vgjax.refine(ex.cameras, ex.uv, ex.fs, _perturbed(ex.truth), intrinsics=True)
    assert fit.converged and float(fit.rms_px) < 1e-7
    for c_fit, c_true in zip(fit.cameras, ex.cameras):
        np.testing.assert_allclose(np.asarray(c_fit.K), np.asarray(c_true.K), atol=1e-6)
        np.testing.assert_allclose(np.asarray(c_fit.dist), np.asarray(c_true.dist), atol=1e-9)
    np.testing.assert_allclose(np.asarray(fit.modes.damping), ex.truth.damping, rtol=1e-7)
    noisy = simulate.antenna(noise_px=0.05, **SMALL)
    fit = vgjax.refine(noisy.cameras, noisy.uv, noisy.fs, _perturbed(ex.truth, rel=2e-4), intrinsics=True)
    bound = vgjax.crlb(ex.cameras, ex.truth.X0, ex.truth.modes, ex.fs, SMALL["duration"], 0.05, intrinsics=True)
    np.testing.assert_allclose(np.asarray(fit.intrinsics_std), bound["intrinsics"], rtol=0.1)
    assert np.all(bound["intrinsics"] > 0)


def test_robust_loss_resists_mistracked_observations():
    ex = simulate.antenna(noise_px=0.1, **SMALL)
    uv = ex.uv.copy()
    rng = np.random.default_rng(1)
    bad = rng.random(uv.shape[:3]) < 0.01  # 1 % of the observations off by 15 px
    uv[bad] += 15.0
    init = _perturbed(ex.truth, rel=2e-4)
    clean = vgjax.refine(ex.cameras, ex.uv, ex.fs, init)
    with pytest.warns(vgjax.ModelWarning, match="rms residual"):
        plain = vgjax.refine(ex.cameras, uv, ex.fs, init, despike_tracks=False)
    robust = vgjax.refine(ex.cameras, uv, ex.fs, init, robust="cauchy", despike_tracks=False)
    with pytest.warns(vgjax.VgjaxWarning, match="143 observations .* dropped as spikes"):
        default = vgjax.refine(ex.cameras, uv, ex.fs, init)

    def err(fit):  # largest deviation from the clean-data fit, in its standard errors
        return max(np.max(np.abs(np.asarray(getattr(fit.modes, q)) - np.asarray(getattr(clean.modes, q)))
                          / np.asarray(getattr(clean.modes, f"{q}_std"))) for q in ("frequency", "damping"))

    assert err(robust) < 0.5 and err(plain) > 4.0
    assert err(default) < 0.5  # the default Hampel pass drops every mis-track (the first and last frames too)
    np.testing.assert_allclose(float(robust.rms_px), 0.1, rtol=0.1)


@pytest.mark.slow
def test_vmapped_groups_match_sequential_batch():
    exs = [simulate.antenna(noise_px=0.1, seed=s, **SMALL) for s in range(2)]
    init = [_perturbed(ex.truth, rel=2e-4) for ex in exs]
    uv = np.stack([ex.uv for ex in exs])
    vmapped = vgjax.refine_batch(exs[0].cameras, uv, exs[0].fs, init, batch_size=2)
    one_by_one = vgjax.refine_batch(exs[0].cameras, uv, exs[0].fs, init)
    for what in ("frequency", "damping"):
        diff = np.abs(np.asarray(getattr(vmapped.modes, what)) - np.asarray(getattr(one_by_one.modes, what)))
        assert np.all(diff < 1e-3 * np.asarray(getattr(one_by_one.modes, f"{what}_std")))


def test_outlier_report_points_at_mistracked_observations():
    ex = simulate.antenna(noise_px=0.1, **SMALL)
    uv = ex.uv.copy()
    rng = np.random.default_rng(3)
    bad = [(0, 100, 2), (1, 500, 4), (0, 900, 5)]
    for c, t, p in bad:
        uv[c, t, p] += rng.choice([-1, 1], 2) * 20.0
    fit = vgjax.refine(ex.cameras, uv, ex.fs, _perturbed(ex.truth))
    report = vgjax.outlier_report(fit, uv, ex.fs, top=3)
    assert {(e["camera"], e["frame"], e["target"]) for e in report["largest"]} == set(bad)
    assert report["robust_sigma_px"] == pytest.approx(0.1, rel=0.2)
    assert np.asarray(report["max_px"]).shape == (2, SMALL["n_targets"])
    r = vgjax.residuals(fit, uv, ex.fs)
    assert r.shape == uv.shape and np.nanmax(np.abs(r)) > 20


@pytest.mark.slow
def test_condition_number_reported_and_warned():
    from vgjax.joint import ILL_CONDITIONED

    ex = simulate.antenna(noise_px=0.1, duration=2.0, n_targets=6)  # the shape of the short-record test
    init = _perturbed(ex.truth)
    fit = vgjax.refine(ex.cameras, ex.uv, ex.fs, init, noise_px=0.1)
    assert 1 < float(fit.condition_number) < ILL_CONDITIONED
    loose = vgjax.Prior(rotation_rad=1e6, translation_mm=1e9)  # no gauge: the similarity is not determined
    with pytest.warns(vgjax.IllConditionedWarning, match="condition number"):
        vgjax.refine(ex.cameras, ex.uv, ex.fs, init, prior=loose, noise_px=0.1)
    with pytest.warns(vgjax.ConvergenceWarning, match="did not converge"):
        vgjax.refine(ex.cameras, ex.uv, ex.fs, init, noise_px=0.1, max_steps=1)


def test_dropouts_and_occlusion_keep_frequency_error_within_twice_complete():
    """Issue bar: 20 % random dropouts plus a 1 s occlusion keep the frequency RMSE within
    2x of the complete-data RMSE (same seeds, paired noise; start from a perturbed truth)."""
    seeds = range(6)
    err = {"complete": [], "degraded": []}
    for s in seeds:
        for case, kw in (("complete", {}), ("degraded", {"missing": 0.2, "occlusions": [(1, [0, 3], 3.0, 4.0)]})):
            ex = simulate.antenna(noise_px=0.1, seed=s, **SMALL, **kw)
            fit = vgjax.refine(ex.cameras, ex.uv, ex.fs, _perturbed(ex.truth), noise_px=0.1)
            err[case].append(np.asarray(fit.modes.frequency) - ex.truth.frequency)
    rmse = {k: np.sqrt(np.mean(np.square(v), axis=0)) for k, v in err.items()}
    ratio = rmse["degraded"] / rmse["complete"]
    assert np.all(ratio < 2.0), ratio


@pytest.mark.slow
def test_refine_batch_from_two_stage_results():
    """As users run it: ERA estimates of each recording refined in one call (this hung,
    vmapped or not, in jaxlib's batched LAPACK kernels on 2 cores); vmapped groups stop
    at the Gauss-Newton floor like single solves."""
    exs = [simulate.antenna(noise_px=0.1, seed=500 + s, **SMALL) for s in range(2)]
    init = [vgjax.two_stage(ex.cameras, ex.uv, ex.fs)[0] for ex in exs]
    assert [m.n_modes for m in init] == [5, 5]
    uv = np.stack([ex.uv for ex in exs])
    vmapped = vgjax.refine_batch(exs[0].cameras, uv, exs[0].fs, init, batch_size=2)
    single = vgjax.refine(exs[1].cameras, exs[1].uv, exs[1].fs, init[1])
    assert np.all(np.asarray(vmapped.result) == 0) and single.converged
    assert int(vmapped.n_steps[1]) == int(single.n_steps)
    for what in ("frequency", "damping"):
        np.testing.assert_allclose(np.asarray(getattr(vmapped.modes, what))[1], np.asarray(getattr(single.modes, what)),
                                   rtol=1e-7)
        err = np.abs(np.asarray(getattr(vmapped.modes, what)) - getattr(exs[0].truth, what))
        assert np.all(err < 5 * np.asarray(getattr(vmapped.modes, f"{what}_std")))
    with pytest.warns(vgjax.ConvergenceWarning, match="refine_batch: recording 0 did not converge"):
        vgjax.refine_batch(exs[0].cameras, uv, exs[0].fs, init, batch_size=2, max_steps=1)


@pytest.mark.slow
def test_short_record_damping_error_stays_honest():
    """A 2 s record cannot resolve the 0.21 Hz mode's 0.03 % damping: the estimate keeps
    an error bar at the bound (not one that shrinks with the estimate) and the fit says so."""
    ex = simulate.antenna(noise_px=0.1, duration=2.0, n_targets=6, seed=1)
    bound = vgjax.crlb(ex.cameras, ex.truth.X0, ex.truth.modes, ex.fs, 2.0, 0.1)
    with pytest.warns(vgjax.ResolutionWarning, match=r"mode 1 \(0\.2\d* Hz\): the record does not resolve"):
        fit = vgjax.refine(ex.cameras, ex.uv, ex.fs, ex.truth.modes)
    z_std = np.asarray(fit.modes.damping_std)
    np.testing.assert_allclose(z_std, bound["damping"], rtol=0.3)  # every mode near its bound (log sigma: 1e-6 of it)
    assert abs(float(fit.modes.damping[0]) - ex.truth.damping[0]) < 3 * z_std[0]


@pytest.mark.slow
def test_missed_mode_is_named():
    """A start without the 2.21 Hz mode: the fit warns with the residual peak's frequency."""
    ex = simulate.antenna(noise_px=0.1, **SMALL)
    start = _perturbed(ex.truth, rel=2e-4).select(np.array([0, 1, 2, 4]))
    with pytest.warns(vgjax.ModelWarning, match=r"peak at 2\.2\d\d Hz that no fitted mode explains"):
        vgjax.refine(ex.cameras, ex.uv, ex.fs, start)
    complete = vgjax.refine(ex.cameras, ex.uv, ex.fs, _perturbed(ex.truth, rel=2e-4))
    res = np.moveaxis(vgjax.residuals(complete, ex.uv, ex.fs), 1, 0)  # (T, C, P, 2)
    assert vgjax.joint.unexplained_peaks(res, ex.fs, ex.truth.frequency, ex.truth.damping).size == 0


def test_crlb_matches_an_independent_fisher_matrix():
    """The bound from a Fisher matrix written here from scratch: a plain pinhole projection
    (cv2.Rodrigues for the rotations), the motion in (f, zeta, X0, Re psi, Im psi) directly
    (no decay-rate parametrisation, no delta method), jax.jacfwd at the truth."""
    import cv2
    import jax

    ex = simulate.antenna(noise_px=0.1, duration=4.0, n_targets=3)
    tr, fs, noise = ex.truth, ex.fs, 0.1
    T = int(round(4.0 * fs))
    t = np.arange(T) / fs
    Rs = [cv2.Rodrigues(np.asarray(c.rvec))[0] for c in ex.cameras]

    def predictions(theta):
        n, P = tr.frequency.size, tr.X0.shape[0]
        f, z = theta[:n], theta[n:2 * n]
        X0 = theta[2 * n:2 * n + 3 * P].reshape(P, 3)
        psi = theta[2 * n + 3 * P:].reshape(2, n, P, 3)
        wn = 2 * np.pi * f
        lam = -z * wn + 1j * wn * jnp.sqrt(1 - z**2)
        X = X0 + jnp.einsum("tn,npa->tpa", jnp.exp(lam[None] * t[:, None]), psi[0] + 1j * psi[1]).real
        out = []
        for cam, R in zip(ex.cameras, Rs):
            K = np.asarray(cam.K)
            Xc = X @ R.T + np.asarray(cam.tvec)
            x, y = Xc[..., 0] / Xc[..., 2], Xc[..., 1] / Xc[..., 2]
            out.append(jnp.stack([K[0, 0] * x + K[0, 1] * y + K[0, 2], K[1, 1] * y + K[1, 2]], -1))
        return jnp.stack(out).ravel()

    theta = np.concatenate([tr.frequency, tr.damping, tr.X0.ravel(), tr.shapes.real.ravel(), tr.shapes.imag.ravel()])
    J = np.asarray(jax.jacfwd(predictions)(jnp.asarray(theta)))
    cov = np.linalg.inv(J.T @ J / noise**2)
    n = tr.frequency.size
    std = np.sqrt(np.diag(cov))
    bound = vgjax.crlb(ex.cameras, tr.X0, tr.modes, fs, 4.0, noise, prior="fixed")
    np.testing.assert_allclose(bound["frequency"], std[:n], rtol=1e-6)
    np.testing.assert_allclose(bound["damping"], std[n:2 * n], rtol=1e-6)
    np.testing.assert_allclose(bound["X0"], std[2 * n:2 * n + 9].reshape(3, 3), rtol=1e-6)


def test_numerics_details():
    """robust_scale_px must be positive; a jax.Array uv reuses the compiled solve (no weakly
    typed weights); residuals() reads what was fitted from Fit.layout, not from values."""
    import warnings

    from vgjax.joint import solve as joint

    ex = simulate.antenna(noise_px=0.1, duration=2.0, n_targets=4)
    init = _perturbed(ex.truth)
    with pytest.raises(vgjax.InputError, match="robust_scale_px must be a positive number"):
        vgjax.refine(ex.cameras, ex.uv, ex.fs, init, robust="huber", robust_scale_px=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fit = vgjax.refine(ex.cameras, ex.uv, ex.fs, init, noise_px=0.1)
        compiled = joint.core_jit._cache_size()
        again = vgjax.refine(ex.cameras, jnp.asarray(ex.uv), ex.fs, init, noise_px=0.1)
    assert joint.core_jit._cache_size() == compiled
    np.testing.assert_array_equal(np.asarray(again.modes.damping), np.asarray(fit.modes.damping))
    assert fit.layout.time_offsets is False and fit.layout.n_cameras == 2
    r = vgjax.residuals(fit, ex.uv, ex.fs)
    assert r.shape == ex.uv.shape and np.sqrt(np.nanmean(r**2)) == pytest.approx(float(fit.rms_px), rel=1e-6)
    # joint_problem is the problem refine solves: its residuals at the fit are the fit's (whitened by noise_px)
    from vgjax.joint.solve import params_from_fit

    model, start, layout = vgjax.joint.joint_problem(ex.cameras, ex.uv, ex.fs, init, noise_px=0.1)
    at_fit = np.asarray(model.residuals(params_from_fit(fit, layout, model))["obs"]) * 0.1
    assert at_fit.shape == (4, 2, ex.uv.shape[1], 2)
    assert np.sqrt(np.mean(at_fit**2)) == pytest.approx(float(fit.rms_px), rel=1e-6)
    assert np.sqrt(np.mean(np.asarray(model.residuals(start)["obs"]) ** 2)) * 0.1 > 1.05 * float(fit.rms_px)
    model, start, _ = vgjax.joint.joint_problem(ex.cameras, ex.uv, ex.fs, fit, noise_px=0.1)  # a Fit: all of it
    assert np.sqrt(np.mean(np.asarray(model.residuals(start)["obs"]) ** 2)) * 0.1 == pytest.approx(float(fit.rms_px),
                                                                                                  rel=1e-6)
    with pytest.raises(vgjax.InputError, match="at least 2 cameras"):
        vgjax.joint.joint_problem(ex.cameras[:1], ex.uv[:1], ex.fs, init)
    # the robust scale is 3 sigma from the Rayleigh median of the 2-D residual lengths
    length = np.linalg.norm(np.random.default_rng(0).normal(0.0, 0.1, (200000, 2)), axis=1)
    assert np.median(length) / joint.RAYLEIGH_MEDIAN == pytest.approx(0.1, rel=0.01)


@pytest.mark.slow
def test_identify_tracks_weighs_by_the_tracks_uncertainty():
    """The pipeline from Tracks (project.identify_tracks: two-stage, then refine) passes
    Tracks.std and Tracks.directions on: 1-D stereo tracks give NaN along the stripes in
    both results (with warnings), never the frozen component's "no motion"."""
    from vgjax.project import identify_tracks
    from vgjax.tracking import Tracks

    ex, uv, std, directions = _stripes_along_x()
    tracks = Tracks(uv=uv, quality=np.ones(uv.shape[:3]), times=np.arange(uv.shape[1]) / ex.fs, fs=ex.fs, std=std,
                    directions=np.array(directions))
    with pytest.warns(vgjax.IllConditionedWarning, match="along x"):
        two, joint, _ = identify_tracks(tracks, ex.cameras)
    for result in (two, joint):
        shapes = np.asarray(result.modes.shapes)
        assert shapes.shape == (2, 4, 3) and np.isnan(shapes[..., 0]).all() and np.isfinite(shapes[..., 1:]).all()
    np.testing.assert_allclose(np.sort(np.asarray(joint.modes.frequency)), ex.truth.frequency, rtol=3e-3)
