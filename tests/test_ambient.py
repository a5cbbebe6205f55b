"""Ambient (output-only) records: SSI-cov, the free-decay/ambient decision, the spectral
maximum-likelihood fit on signals and on stereo pixels, and the real Heritage Court Tower
records (issue: an ambient estimator)."""

import functools
import warnings

import numpy as np
import pytest
from helpers import DATA, cantilever_beam, decay_signal

import vgjax
from vgjax import simulate
from vgjax.excitation import classify_excitation

FRAME = simulate.shear_frame()
FRAME_MODES = FRAME.modes()


@functools.lru_cache(maxsize=None)
def frame_record(seed: int = 0, duration: float = 1200.0):
    """KOMA's shear frame under white-noise forces, exact discretisation at 12 Hz."""
    return simulate.ambient_response(FRAME, 12.0, duration, seed=seed)


@functools.lru_cache(maxsize=None)
def frame_fit(seed: int = 0):
    rec = frame_record(seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        start, diagram = vgjax.identify(rec.y, rec.fs, return_diagram=True)
        return start, diagram, vgjax.refine_signals(rec.y, rec.fs, start)


def test_simulated_structure_modes_are_the_state_matrix_eigenvalues():
    """KOMA's shipped reference (its omega_n, xi) is what Structure.modes gives for k, m, c."""
    omega = np.load(DATA / "koma_shearframe_sim" / "omega_n.npy")
    xi = np.load(DATA / "koma_shearframe_sim" / "xi_ref.npy")
    np.testing.assert_allclose(np.asarray(FRAME_MODES.frequency), np.sort(omega) / (2 * np.pi), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(FRAME_MODES.damping), xi[np.argsort(omega)], rtol=1e-5)


def test_ssi_cov_finds_the_modes_of_an_ambient_response():
    rec = frame_record()
    modes = vgjax.ssi_cov(rec.y, rec.fs, order=20, block_rows=40)
    idx = vgjax.pair_modes(modes, FRAME_MODES, min_mac=0.9)
    assert (idx >= 0).all()
    np.testing.assert_allclose(np.asarray(modes.take(idx).frequency), np.asarray(FRAME_MODES.frequency), rtol=0.01)
    assert np.all(np.asarray(modes.take(idx).mpc) > 0.9)


def test_the_excitation_is_told_from_the_data():
    """Free decays (white or coloured noise, light or heavy damping) are free; ambient
    responses of the shear frame (300 s: 15 correlation times ``1 / (zeta omega)`` of its
    modes) and the real Heritage Court Tower records are ambient."""
    y, truth = decay_signal(noise=0.3)
    assert classify_excitation(y, 50.0, truth["frequency"]).kind == "free"
    rng = np.random.default_rng(0)
    e = np.zeros_like(y)
    for k in range(1, len(y)):
        e[k] = 0.85 * e[k - 1] + 0.05 * rng.standard_normal(y.shape[1])
    assert classify_excitation(y + e, 50.0, truth["frequency"]).kind == "free"
    decay = simulate.free_response(FRAME, 12.0, 120.0, np.array([1.0, 2.0, 3.0, 4.0, 5.0]) * 0.01, noise_std=1e-3)
    assert classify_excitation(decay.y, 12.0, FRAME_MODES.frequency).kind == "free"
    for duration in (300.0, 1200.0):
        check = classify_excitation(frame_record(1, duration).y, 12.0, FRAME_MODES.frequency)
        assert check.kind == "ambient", check.describe()
    htc = np.loadtxt(DATA / "htc_heritage_court" / "dherita1.asc")
    check = classify_excitation(htc, 40.0, [1.23, 1.29, 1.45, 3.85, 4.24])
    assert check.kind == "ambient" and check.statistic > 2 * check.threshold


def test_a_fast_free_decay_is_no_ambient_record_for_want_of_a_tapered_peak():
    """A free decay of a 1.2 m cantilever (benchmarks/design.py's planned layout, recording
    81018), triangulated with calibrated cameras: its 29 Hz mode (0.3 %) is over in a few
    seconds, where the Hann taper is 0. Its band's width was read from what the tapered
    spectrum had left (6 Hz), the band held the 23 Hz mode, and the beat read as ambient:
    refine then fitted a free decay as ambient data (damping 6 bounds off). The width now
    comes from the untapered spectrum where the peak stands far higher there."""
    X0, f, z, s = cantilever_beam()
    K = np.array([[1400.0, 0.0, 640.0], [0.0, 1400.0, 400.0], [0.0, 0.0, 1.0]])
    cams = [vgjax.Camera(K, rvec=r, tvec=t, image_size=(1280, 800)) for r, t in (
        ([1.67848842947, -0.053234785685, 0.440323019247], [195.151897662, 329.234995972, 1481.946892163]),
        ([1.701438516377, 0.2039313048, -0.190402713434], [-377.204884381, 438.565863116, 1815.186077541]))]
    ex = simulate.experiment(cams, X0, {"frequency": f, "damping": z, "shapes": s}, 100.0, 30.0, 0.1, seed=81018)
    calibrated, _ = simulate.calibrated_cameras(cams, 0.1, seed=81018)
    X = np.asarray(vgjax.triangulate(calibrated, ex.uv, refine_steps=1))
    check = classify_excitation(X - X.mean(axis=0), 100.0, f, z)
    assert check.kind == "free", check.describe()


def test_identify_and_refine_signals_take_an_ambient_record_as_ambient():
    """Defaults only: SSI-cov starts, the spectral ML fit refines; every mode within 3.5
    of its reported standard errors, the standard errors within a factor of 2.5 of the
    Monte Carlo spread (benchmarks/uncertainty.py measures their coverage)."""
    start, diagram, fit = frame_fit()
    assert diagram.excitation == "ambient" and diagram.method == "ssi-cov"
    assert fit.layout.excitation == "ambient" and len(fit.layout.bands_hz) == 5
    idx = vgjax.pair_modes(fit.modes, FRAME_MODES)
    assert (idx >= 0).all()
    m = fit.modes.take(idx)
    for key in ("frequency", "damping"):
        err = (np.asarray(getattr(m, key)) - np.asarray(getattr(FRAME_MODES, key))) / np.asarray(getattr(m, f"{key}_std"))
        assert np.all(np.abs(err) < 3.5), (key, err)
    # Monte Carlo spread of this estimator (100 records, benchmarks/results/uncertainty.json), roughly
    assert np.all((np.asarray(m.damping_std) > [0.003, 0.001, 0.0006, 0.0005, 0.0004])
                  & (np.asarray(m.damping_std) < [0.02, 0.008, 0.004, 0.0035, 0.003]))
    assert np.all(vgjax.mac(np.asarray(m.shapes), np.asarray(FRAME_MODES.shapes)).diagonal() > 0.99)
    np.testing.assert_allclose(np.asarray(fit.noise), frame_record().noise_std, rtol=0.25)  # bands see tails
    assert fit.diagnostics.n_not_white == 0


def test_the_ambient_fit_refuses_free_decay_options():
    rec = frame_record()
    start, _, _ = frame_fit()
    with pytest.raises(vgjax.InputError, match="ambient"):
        vgjax.refine_signals(rec.y, rec.fs, start, excitation="ambient", robust="huber")
    with pytest.raises(vgjax.InputError, match="excitation must be one of"):
        vgjax.refine_signals(rec.y, rec.fs, start, excitation="stationary")


@pytest.mark.slow
def test_stereo_cameras_ambient_fit():
    """An ambient recording by two cameras: the joint spectral fit with the projection as
    the measurement model recovers the modes (within 4 standard errors) and 3D shapes."""
    X0 = simulate.antenna_geometry(8)
    shapes = np.real(simulate.antenna_shapes(X0))[:2]
    f, z = np.array([0.5, 1.1]), np.array([0.02, 0.015])
    ex = simulate.ambient_experiment(simulate.antenna_cameras(), X0, {"frequency": f, "damping": z,
                                                                       "shapes": shapes}, 20.0, 400.0, 0.1,
                                     rms_mm=np.array([3.0, 2.0]), seed=5)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        modes, _, diagram = vgjax.two_stage(ex.cameras, ex.uv, ex.fs, return_diagram=True)
        fit = vgjax.refine(ex.cameras, ex.uv, ex.fs, modes)
    assert diagram.excitation == "ambient" and fit.layout.excitation == "ambient"
    idx = vgjax.pair_modes(fit.modes, ex.truth.modes)
    assert (idx >= 0).all()
    m = fit.modes.take(idx)
    for key, true in (("frequency", f), ("damping", z)):
        err = (np.asarray(getattr(m, key)) - true) / np.asarray(getattr(m, f"{key}_std"))
        assert np.all(np.abs(err) < 4), (key, err)
    assert np.all(vgjax.mac(np.asarray(m.shapes), shapes).diagonal() > 0.99)
    np.testing.assert_allclose(np.asarray(fit.X0), X0, atol=0.5)
    assert fit.cameras[0].image_size == ex.cameras[0].image_size and np.all(np.asarray(fit.pose_std) > 0)


@pytest.mark.slow
def test_heritage_court_tower_setups_agree_within_their_standard_errors():
    """Two setups of a real building, minutes apart, with different sensor layouts: each
    mode both find agrees in frequency and damping within 3 combined standard errors."""
    out = []
    for setup in (1, 2):
        y = np.loadtxt(DATA / "htc_heritage_court" / f"dherita{setup}.asc")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            start = vgjax.identify(y, 40.0, frequency_range=(0.5, 5.0))
            fit = vgjax.refine_signals(y, 40.0, start, response="acceleration")
        assert fit.layout.excitation == "ambient"
        out.append(fit.modes)
    a, b = out
    pairs = vgjax.pair_modes(vgjax.Modes(frequency=a.frequency, damping=a.damping, shapes=np.eye(a.n_modes),
                                         emac=a.emac, mpc=a.mpc), np.asarray(b.frequency), frequency_tol=0.03)
    assert np.sum(pairs >= 0) >= 4
    for j, i in enumerate(pairs):
        if i >= 0:
            for key in ("frequency", "damping"):
                d = float(getattr(a, key)[i] - getattr(b, key)[j])
                s = float(np.hypot(getattr(a, f"{key}_std")[i], getattr(b, f"{key}_std")[j]))
                assert abs(d) < 3 * s, (key, float(b.frequency[j]), d / s)


@pytest.mark.slow
def test_cli_identify_prints_its_excitation_decision(tmp_path, capsys):
    import vgjax.cli

    rec = frame_record(2, 600.0)
    path = tmp_path / "frame.csv"
    np.savetxt(path, rec.y, delimiter=",", header=",".join(f"floor{i + 1}" for i in range(5)), comments="")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        code = vgjax.cli.main(["identify", "--signals", str(path), "--fs", "12", "--out", str(tmp_path / "out")])
    out = capsys.readouterr()
    assert code == 0, out.err
    assert "excitation: ambient" in out.out and "ssi-cov identification" in out.out
    assert (tmp_path / "out" / "ssi_cov.json").exists() and (tmp_path / "out" / "joint.json").exists()


def _field_like(kind, seed, common=0.0):
    """Two modes (3 Hz / 2 %, 7 Hz / 3 %) on 200 channels, 10 s at 100 Hz: a field's pixels
    (``benchmarks/excitation.py``): ambient (AR(2) coordinates with the true poles) or free."""
    rng = np.random.default_rng(seed)
    f, z, fs, n = np.array([3.0, 7.0]), np.array([0.02, 0.03]), 100.0, 1000
    lam = np.exp(np.asarray(vgjax.joint.motion.poles(f, z)) / fs)
    if kind == "ambient":
        q = np.zeros((n + 2000, 2))
        e = rng.standard_normal(q.shape)
        for k in range(2, len(q)):
            q[k] = 2 * lam.real * q[k - 1] - np.abs(lam) ** 2 * q[k - 2] + e[k]
        q = q[2000:] / q[2000:].std(axis=0) * [0.15, 0.10]
    else:
        q = np.real(lam[None] ** np.arange(n)[:, None]) * [0.4, 0.25]
    y = q @ rng.standard_normal((2, 200)) + 0.05 * rng.standard_normal((n, 200))
    return y + common * rng.standard_normal((n, 1)), fs


def test_a_short_ambient_field_is_told_from_a_free_decay_with_camera_shake():
    """Many channels of a short ambient record (3.8 and 13 correlation times) are ambient; a
    free decay seen through common-mode noise (camera shake, in every channel) stays free."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _, ambient = vgjax.identify(*_field_like("ambient", 1), return_diagram=True)
        _, shaken = vgjax.identify(*_field_like("free", 2, common=0.3), return_diagram=True)
    assert ambient.excitation == "ambient", ambient.excitation_check.describe()
    assert shaken.excitation == "free", shaken.excitation_check.describe()
