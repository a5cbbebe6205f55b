"""The joint fit on plain signals and on one camera's image plane; the motion model;
the observation-model design (a new model is one module)."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest
from helpers import decay_signal

import vgjax
from vgjax import simulate
from vgjax.joint import motion, schur
from vgjax.joint.observe import Signals

FS = 50.0
NOISE = np.array([0.01, 0.02, 0.05, 0.01, 0.03, 0.1])  # per channel, the data's units


@functools.lru_cache(maxsize=None)
def noisy(seed: int = 0):
    """3 modes on 6 channels, 30 s at 50 Hz, white noise of a different level per channel."""
    y, truth = decay_signal(n_samples=1500, fs=FS, n_channels=6, seed=0)
    return y + np.random.default_rng(100 + seed).standard_normal(y.shape) * NOISE, truth


def truth_modes(truth):
    n = len(truth["frequency"])
    return vgjax.Modes(frequency=truth["frequency"], damping=truth["damping"], shapes=truth["shapes"],
                       emac=np.ones(n), mpc=np.ones(n))


def test_motion_model_matches_an_independent_path():
    """time_basis @ coefficients is x0 + sum_r A e^{-zeta w t} cos(w_d t + phi) + drift,
    written out from the modal parameters without the basis."""
    rng = np.random.default_rng(1)
    f, z = np.array([0.7, 2.3]), np.array([0.02, 0.005])
    psi = rng.normal(size=(2, 4, 3)) + 1j * rng.normal(size=(2, 4, 3))
    x0, drift = rng.normal(size=(4, 3)), rng.normal(size=(4, 2, 3))
    t, duration = np.linspace(0.0, 5.0, 301), 5.0
    B = motion.time_basis(motion.log_poles(f, z), jnp.asarray(t), 2, duration)
    got = np.einsum("tq,pqk->tpk", np.asarray(B), np.asarray(motion.coefficients(x0, psi, drift)))
    wn = 2 * np.pi * f
    wd = wn * np.sqrt(1 - z**2)
    amp, phase = np.abs(psi), np.angle(psi)
    want = x0[None] + sum(amp[r][None] * np.exp(-z[r] * wn[r] * t)[:, None, None]
                          * np.cos(wd[r] * t[:, None, None] + phase[r][None]) for r in range(2))
    want = want + sum(drift[:, j][None] * (t / duration)[:, None, None] ** (j + 1) for j in range(2))
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.asarray(motion.motion(x0, f, z, psi, jnp.asarray(t))),
                               want - sum(drift[:, j][None] * (t / duration)[:, None, None] ** (j + 1) for j in range(2)),
                               rtol=1e-12, atol=1e-12)
    back = motion.split_coefficients(motion.coefficients(x0, psi, drift), 2)
    for a, b in zip(back, (x0, psi, drift)):
        np.testing.assert_allclose(np.asarray(a), b)


def test_uniform_time_basis_equals_the_direct_one():
    """time_basis_uniform (a table of e^{lambda i dt} times each block's start) equals
    time_basis at t_k = start + k dt, in one block, blocks that divide the record and a
    last block cut short; with a drift and a start that is no multiple of dt (a camera's
    time offset) over a long record of a lightly damped, high mode."""
    f, z = np.array([0.05, 3.1, 47.0]), np.array([1e-4, 0.01, 0.002])
    poles = motion.log_poles(f, z)
    fs, T, start = 150.0, 9000, 60.0 + 1.3e-3
    t = jnp.asarray(start + np.arange(T) / fs)
    want = np.asarray(motion.time_basis(poles, t, 2, T / fs))
    for block in (None, 100, 95, 7):
        got = motion.time_basis_uniform(poles, start, 1 / fs, T, 2, T / fs, block=block)
        np.testing.assert_allclose(np.asarray(got), want, rtol=0, atol=1e-12)


@pytest.mark.slow
def test_refine_signals_recovers_modes_noise_levels_and_bound():
    y, truth = noisy(0)
    init = vgjax.identify(y, FS)
    fit = vgjax.refine_signals(y, FS, init)
    assert fit.converged and fit.layout.observation == "signals" and fit.cameras == []
    idx = vgjax.pair_modes(fit.modes, truth_modes(truth))
    assert (idx >= 0).all()
    m = fit.modes.take(idx)
    bound = vgjax.crlb_signals(truth_modes(truth), FS, 30.0, NOISE)
    for key in ("frequency", "damping"):
        err = np.asarray(getattr(m, key)) - truth[key]
        std = np.asarray(getattr(m, f"{key}_std"))
        assert np.all(np.abs(err) < 4.5 * std), (key, err, std)
        np.testing.assert_allclose(std, bound[key], rtol=0.25)  # the reported error is the bound's
    np.testing.assert_allclose(np.asarray(fit.noise), NOISE, rtol=0.1)  # estimated per channel
    np.testing.assert_allclose(np.asarray(fit.rms), np.asarray(fit.noise), rtol=1e-3)
    assert fit.X0.shape == (6,) and fit.modes.shapes.shape == (fit.modes.n_modes, 6)
    assert np.all(np.abs(vgjax.mac(np.asarray(m.shapes), truth["shapes"]).diagonal()) > 0.999)
    res = vgjax.residuals(fit, y, FS)
    assert res.shape == y.shape
    np.testing.assert_allclose(np.std(res, axis=0), NOISE, rtol=0.1)
    # a second fit from the first one's result is at the optimum already
    again = vgjax.refine_signals(y, FS, fit)
    np.testing.assert_allclose(np.asarray(again.modes.damping), np.asarray(fit.modes.damping), rtol=1e-6)


def test_refine_signals_efficiency_over_seeds():
    """From the truth, over 16 noise seeds: RMSE of f and zeta against crlb_signals (the ML
    estimator's RMSE is the bound; benchmarks/signals_efficiency.py runs 100 seeds)."""
    start = truth_modes(noisy(0)[1])
    est = []
    for seed in range(16):
        y, truth = noisy(seed)
        fit = vgjax.refine_signals(y, FS, start)
        est.append([np.asarray(fit.modes.frequency), np.asarray(fit.modes.damping)])
    est = np.asarray(est)  # (seeds, 2, n)
    bound = vgjax.crlb_signals(start, FS, 30.0, NOISE)
    for k, key in enumerate(("frequency", "damping")):
        ratio = np.sqrt(np.mean((est[:, k] - truth[key]) ** 2, axis=0)) / bound[key]
        assert np.all((ratio > 0.5) & (ratio < 1.6)), (key, ratio)


def test_crlb_signals_is_the_closed_form_single_mode_bound():
    """GUIDE §3: one damped sinusoid in white noise, per-sample CRB(omega) = CRB(alpha) =
    (2 sigma^2 / A^2) S0 / (S0 S2 - S1^2); channels sharing the pole add A^2/sigma^2."""
    fs, T, f, z, A, sigma = 100.0, 2000, 2.0, 0.01, 1.0, 0.1
    wn = 2 * np.pi * f
    alpha, n = z * wn / fs, np.arange(T)
    S = [np.sum(n**k * np.exp(-2 * alpha * n)) for k in range(3)]
    crb = 2 * sigma**2 / A**2 * S[0] / (S[0] * S[2] - S[1] ** 2)  # per-sample (rad/sample)^2
    want_f = np.sqrt(crb) * fs / (2 * np.pi)  # Hz
    want_z = np.sqrt(crb) * fs / wn  # d(zeta) = d(sigma) / omega_n for light damping
    modes = vgjax.Modes(frequency=np.array([f]), damping=np.array([z]), shapes=np.array([[A * np.exp(0.3j)]]),
                        emac=np.ones(1), mpc=np.ones(1))
    got = vgjax.crlb_signals(modes, fs, T / fs, sigma)
    np.testing.assert_allclose(got["frequency"], want_f, rtol=0.02)
    np.testing.assert_allclose(got["damping"], want_z, rtol=0.02)
    two = vgjax.Modes(frequency=np.array([f]), damping=np.array([z]), shapes=np.array([[A, 2 * A]]) + 0j,
                      emac=np.ones(1), mpc=np.ones(1))
    got2 = vgjax.crlb_signals(two, fs, T / fs, np.array([sigma, 4 * sigma]))
    info = 1 + (2 / 4) ** 2  # sum A_p^2 / sigma_p^2 relative to one channel
    np.testing.assert_allclose(got2["damping"], want_z / np.sqrt(info), rtol=0.02)


def test_missing_samples_and_given_noise():
    y, truth = noisy(1)
    y = y.copy()
    y[200:260, 1] = np.nan
    y[::7, 4] = np.nan
    fit = vgjax.refine_signals(y, FS, truth_modes(truth), noise=NOISE)
    assert fit.converged
    np.testing.assert_array_equal(np.asarray(fit.noise), NOISE)  # as given: not re-estimated
    res = vgjax.residuals(fit, y, FS)
    assert np.isnan(res[200:260, 1]).all() and np.isfinite(res[:200, 1]).all()
    np.testing.assert_allclose(np.asarray(fit.modes.frequency), truth["frequency"], rtol=1e-3)
    with pytest.warns(vgjax.ModelWarning, match="rms residual"):  # noise far below what the data show
        vgjax.refine_signals(y, FS, fit, noise=NOISE / 3)


@pytest.mark.parametrize("shape, drift", [((2,), 0), ((2, 3), 1)])
def test_signals_normal_blocks_and_scores_match_autodiff(shape, drift, monkeypatch):
    """The signals model's blocks and per-sample scores by products over time equal the
    per-block autodiff ones: channel groups of 1 and of 3, drift, missing samples, time in
    chunks of 7 samples with an overlapping last one."""
    import equinox as eqx

    from vgjax.joint import observe, signals
    rng = np.random.default_rng(3)
    T = 75
    y = rng.standard_normal((T, *shape))
    y[rng.random(y.shape) < 0.1] = np.nan
    model, _ = signals.signals_model(y, FS, drift, rng.uniform(0.5, 2.0, shape), False)
    params = signals._linear_start(model, np.array([3.0, 7.5]), np.array([0.02, 0.05]))
    params = eqx.tree_at(lambda p: p.local, params, params.local + 0.01 * rng.standard_normal(params.local.shape))
    P = params.local.shape[0]
    monkeypatch.setattr(observe, "CHUNK_SAMPLES", 7 * P)
    assert T % 7, "the last chunk should overlap"
    blocks = model.normal_blocks(params)
    for a, b in zip(blocks, schur.normal_blocks_autodiff(model, params)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-9, atol=1e-9)
    UiW, d = jnp.asarray(rng.normal(size=blocks[1].shape)), jnp.asarray(rng.uniform(0.5, 2.0, blocks[2].shape[0]))
    np.testing.assert_allclose(np.asarray(model.time_scores(params, UiW, d)),
                               np.asarray(schur.time_scores_autodiff(model, params, UiW, d)), rtol=1e-9, atol=1e-9)


def test_refine_signals_rejects_bad_input():
    y, truth = noisy(0)
    start = truth_modes(truth)
    one = vgjax.refine_signals(y[:, 5], FS, start, noise=NOISE[5])  # (T,): one channel
    assert one.modes.shapes.shape == (3, 1) and one.layout.channel_shape == (1,)
    with pytest.raises(vgjax.InputError, match="at least 8 samples"):
        vgjax.refine_signals(y[:5], FS, start)
    with pytest.raises(vgjax.InputError, match="noise must be a scalar or broadcast"):
        vgjax.refine_signals(y, FS, start, noise=np.ones(5))
    with pytest.raises(vgjax.InputError, match="noise must be > 0"):
        vgjax.refine_signals(y, FS, start, noise=0.0)
    with pytest.raises(vgjax.InputError, match="init must be a vgjax.Modes"):
        vgjax.refine_signals(y, FS, {"frequency": 1.0})
    with pytest.raises(vgjax.InputError, match="robust must be"):
        vgjax.refine_signals(y, FS, start, robust="l1")
    bad = y.copy()
    bad[:, 2] = np.nan
    with pytest.raises(vgjax.InputError, match=r"channels \[\[2\]\] have no sample"):
        vgjax.refine_signals(bad, FS, start)
    with pytest.raises(vgjax.InputError, match="fs must be"):
        vgjax.refine_signals(y, -1.0, start)


@pytest.mark.slow
def test_one_camera_fit_is_made_in_the_image_plane(tmp_path):
    """One view: frequencies and damping as from stereo, image-plane shapes (px) that match
    the true 3D shapes projected by the camera's Jacobian, no depth component anywhere."""
    ex = simulate.antenna(noise_px=0.1, duration=20.0, n_targets=6)  # modes 4-5 move < 0.6 px in this view
    uv1 = ex.uv[:1]
    cam = ex.cameras[0]
    init = vgjax.identify(uv1[0] - np.nanmean(uv1[0], axis=0), ex.fs)
    fit = vgjax.refine([cam], uv1, ex.fs, init)
    n, P = fit.modes.n_modes, uv1.shape[2]
    assert fit.layout.observation == "image" and fit.layout.units == "px"
    assert fit.modes.shapes.shape == (n, P, 2) and fit.X0.shape == (P, 2)
    idx = vgjax.pair_modes(fit.modes, np.asarray(ex.truth.frequency))
    m = fit.modes.take(idx)
    ok = idx >= 0
    assert ok.all()
    err = np.abs(np.asarray(m.frequency) - np.asarray(ex.truth.frequency))[ok]
    assert np.all(err < 5 * np.asarray(m.frequency_std)[ok])
    # the true 3D shapes through the projection's Jacobian at the rest positions
    J = jax.vmap(jax.jacfwd(lambda X: cam.project(X[None])[0]))(jnp.asarray(ex.truth.X0))  # (P, 2, 3)
    projected = np.einsum("pij,npj->npi", np.asarray(J), np.asarray(ex.truth.shapes))
    macs = np.abs(vgjax.mac(np.asarray(m.shapes)[ok].reshape(ok.sum(), -1), projected[ok].reshape(ok.sum(), -1)))
    assert np.all(macs.diagonal() > 0.99), macs.diagonal()
    assert vgjax.residuals(fit, uv1, ex.fs).shape == uv1.shape
    with pytest.raises(vgjax.InputError, match="time_offsets=True needs at least 2 cameras"):
        vgjax.refine([cam], uv1, ex.fs, init, time_offsets=True)
    with pytest.raises(vgjax.InputError, match="intrinsics=True needs at least 2 cameras"):
        vgjax.refine([cam], uv1, ex.fs, init, intrinsics=True)
    res = vgjax.Results.from_fit(fit, uv1, ex.fs)
    res.save(tmp_path / "one.json")
    back = vgjax.Results.load(tmp_path / "one.json")
    assert back.observation == "image" and back.units == "px" and back.X0.shape == (P, 2)
    np.testing.assert_array_equal(np.asarray(back.modes.shapes), np.asarray(fit.modes.shapes))
    with pytest.raises(vgjax.InputError, match="UFF export needs 3D"):
        back.save_uff(tmp_path / "one.uff")


class Velocities(Signals):
    """A fourth observation model in a few lines: sensors of the motion's time derivative."""

    def block_residual(self, coeffs, poles, extra, data_p):
        y_p, w_p = data_p
        basis = lambda t: motion.time_basis(poles, t, self.drift_degree, self.duration)  # noqa: E731
        dB = jax.jvp(basis, (self.t,), (jnp.ones_like(self.t),))[1]
        return (y_p - dB @ coeffs) * jnp.sqrt(w_p)


def test_a_new_observation_model_is_one_module():
    """Only block_residual changes; the Schur solve gets its normal equations from autodiff."""
    fs, T = 50.0, 1500
    f, z = np.array([1.3, 2.9]), np.array([0.01, 0.02])
    psi = np.array([[1.0, 0.5j, -0.3], [0.2, 1.0, 0.7j]])
    t = jnp.arange(T) / fs
    velocity = np.asarray(jax.jvp(lambda tt: motion.modal_response(f, z, psi, tt), (t,), (jnp.ones_like(t),))[1])
    y = velocity + 0.01 * np.random.default_rng(0).standard_normal(velocity.shape)
    model = Velocities(t=t, drift_degree=0, duration=T / fs, y=jnp.asarray(y)[:, :, None],
                       weight=jnp.full((T, 3, 1), 1e4), noise=jnp.full((3, 1), 0.01), floor=jnp.full((3, 1), 1e-12),
                       shared_noise=False)
    start = motion.Params(poles=motion.log_poles(f * 1.003, z * 1.2),
                          local=motion.coefficients(np.zeros((3, 1)), psi[..., None] * 0.9, np.zeros((3, 0, 1))),
                          extra={})
    params, result, _ = schur.solve(start, model, 50, 1e-10, 1e-10)
    assert result == optx.RESULTS.successful
    from vgjax.joint.stats import linear_poles, poles_to_modal
    f_hat, z_hat = poles_to_modal(linear_poles(params.poles))
    np.testing.assert_allclose(np.asarray(f_hat), f, rtol=1e-4)
    np.testing.assert_allclose(np.asarray(z_hat), z, rtol=0.05)


def test_identify_signals_from_a_csv_file(tmp_path, capsys):
    from vgjax.cli import main

    y, truth = noisy(0)
    path = tmp_path / "acc.csv"
    header = "time," + ",".join(f"a{j}" for j in range(6))
    rows = [f"{k / FS:.6f}," + ",".join(f"{v:.8g}" for v in row) for k, row in enumerate(y)]
    path.write_text(header + "\n" + "\n".join(rows) + "\n")
    assert main(["identify", "--signals", str(path), "--out", str(tmp_path / "out")]) == 0
    joint = vgjax.Results.load(tmp_path / "out" / "joint.json")
    era = vgjax.Results.load(tmp_path / "out" / "era.json")
    assert joint.observation == "signals" and era.method == "era" and joint.settings["channels"][0] == "a0"
    assert joint.modes.frequency_std is not None and joint.diagnostics["converged"]
    found = np.asarray(joint.modes.frequency)
    assert all(np.min(np.abs(found - f)) < 1e-3 for f in truth["frequency"])
    for name in ("era.csv", "joint.csv", "stabilization.png", "auto_mac.png", "mac_era_vs_joint.png"):
        assert (tmp_path / "out" / name).exists(), name
    assert not (tmp_path / "out" / "modes.uff").exists()  # no 3D shapes
    plain = tmp_path / "plain.csv"
    plain.write_text("\n".join(",".join(f"{v:.8g}" for v in row) for row in y) + "\n")
    capsys.readouterr()
    assert main(["identify", "--signals", str(plain)]) == 2
    assert "give the sampling rate (--fs HZ)" in capsys.readouterr().err
    assert main(["identify", "--signals", str(plain), "--fs", "50", "--cameras", "c.json"]) == 2


def test_identify_reports_its_steps(tmp_path, capsys):
    from vgjax.project import identify_signals

    y, _ = noisy(0)
    lines = []
    identify_signals(y[:600], FS, joint=False, echo=lines.append)
    assert lines[0].endswith(" on 6 channels of 600 samples ...") and lines[1].startswith("  ")
    assert "by ERA, free excitation" in lines[1]
