"""Full-field modes (vgjax.fullfield) on rendered videos with known modes: a speckled plate
seen in perspective (render_surface: PSF, photon and read noise; not the phase model), two
decaying in-plane modes."""

import subprocess
import sys

import cv2
import numpy as np
import pytest

import vgjax
from vgjax import fullfield, simulate
from vgjax.errors import InputError
from vgjax.joint.motion import poles

FS, N_FRAMES = 100.0, 200
F, ZETA = np.array([3.0, 7.0]), np.array([0.02, 0.03])
K = np.array([[1000.0, 0.0, 80.0], [0.0, 1000.0, 32.0], [0.0, 0.0, 1.0]])


def _modes_motion(s, t):
    """Mode 1: bending across the plate (v), mode 2: a half sine along it (u), mm (~px)."""
    x = s[:, 0] / 200.0
    q = np.exp(np.asarray(poles(F, ZETA)) * t)
    return np.stack([0.25 * np.sin(np.pi * x) * q[1].real, 0.4 * x**2 * q[0].real, 0 * x], axis=1)


@pytest.fixture(scope="module")
def rendered():
    camera = simulate.look_at(K, center=(100.0, 25.0, 1000.0), target=(100.0, 25.0, 0.0), up=(0.0, -1.0, 0.0),
                              image_size=(160, 64))
    return simulate.render_surface(camera, _modes_motion, N_FRAMES, FS, size_mm=(200, 50), feature_mm=2.0, seed=3)


@pytest.fixture(scope="module")
def video(rendered):
    """The rendered frames in memory (rendering on access is the slow part)."""
    return vgjax.io.ArrayVideo(rendered[:], FS)


@pytest.fixture(scope="module")
def result(video):
    with pytest.warns(vgjax.VgjaxWarning):  # the channel reduction is said
        return fullfield.modes(video)


def _truth_along(video, setup, pixels):
    """(T, P) true displacement of the material points seen at ``pixels (P, 2)`` (row, col),
    along the pixels' directions, px."""
    x, y = setup.roi[:2]
    uv0 = np.stack([pixels[:, 1] + x, pixels[:, 0] + y], axis=1).astype(float)
    d = video.true_positions(uv0) - uv0[None]
    return np.sum(d * setup.directions[pixels[:, 0], pixels[:, 1]][None], axis=-1)


@pytest.mark.slow
def test_displacement_follows_the_true_motion_within_its_noise(rendered, video):
    field = fullfield.displacement(video)
    setup = field.setup
    assert field.displacement.shape == (N_FRAMES, 64, 160) and 0.5 < setup.valid.mean() < 0.9
    assert np.all(np.isnan(field.displacement[:, ~setup.valid]))
    rows, cols = np.nonzero(setup.valid)
    pick = np.random.default_rng(0).choice(len(rows), 200, replace=False)
    pixels = np.stack([rows[pick], cols[pick]], axis=1)
    truth = _truth_along(rendered, setup, pixels)
    est = field.displacement[:, pixels[:, 0], pixels[:, 1]]
    slope = np.sum(est * truth, axis=0) / np.sum(truth**2, axis=0)
    assert abs(np.median(slope) - 1) < 0.03  # no shrinkage (averaging projections on other directions gave 0.69)
    err = est - truth
    scatter = np.sqrt(np.mean((err - err.mean(axis=0)) ** 2, axis=0)) / setup.std_px[pixels[:, 0], pixels[:, 1]]
    assert 0.4 < np.median(scatter) <= 1.1  # the reported std is the unsmoothed one: an upper bound, not far above


def test_modes_and_maps_against_the_truth(rendered, video, result):
    m = result.modes
    assert result.excitation == "free" and m.n_modes == 2
    for k in range(2):
        assert abs(float(m.frequency[k]) - F[k]) < 3 * float(m.frequency_std[k])
        assert abs(float(m.damping[k]) - ZETA[k]) < 3 * float(m.damping_std[k])
    setup = fullfield.field_setup(video[0], frames_for_noise=video[0:16])
    valid = np.isfinite(result.maps[0])
    np.testing.assert_array_equal(valid, setup.valid)
    rows, cols = np.nonzero(valid)
    pick = np.random.default_rng(1).choice(len(rows), 400, replace=False)
    pixels = np.stack([rows[pick], cols[pick]], axis=1)
    truth = _truth_along(rendered, setup, pixels)
    coords = np.exp(np.asarray(poles(F, ZETA))[None] * (np.arange(N_FRAMES) / FS)[:, None])
    basis = np.concatenate([np.ones((N_FRAMES, 1)), coords.real, -coords.imag], axis=1)
    c = np.linalg.lstsq(basis, truth, rcond=None)[0]
    true_maps = c[1:3] + 1j * c[3:5]  # (2, P)
    est = result.maps[:, pixels[:, 0], pixels[:, 1]]
    for k in range(2):
        mac = np.abs(np.vdot(true_maps[k], est[k])) ** 2 / (np.vdot(true_maps[k], true_maps[k]).real
                                                            * np.vdot(est[k], est[k]).real)
        assert mac > 0.99
        z = np.abs(est[k] - true_maps[k]) / result.maps_std[k, pixels[:, 0], pixels[:, 1]]
        assert np.median(z) < 2.5  # per-pixel errors on the scale of their standard errors


def test_results_save_load_and_csv(result, tmp_path):
    json_path, npz_path = result.save(tmp_path / "modes.json")
    back = fullfield.FieldModes.load(json_path)
    np.testing.assert_array_equal(back.maps, result.maps)
    np.testing.assert_allclose(np.asarray(back.modes.frequency), np.asarray(result.modes.frequency))
    assert back.roi == result.roi and back.excitation == "free" and str(back) == str(result)
    assert result.save_csv(tmp_path / "modes.csv").read_text().splitlines()[0].startswith("mode,frequency_hz")
    npz_path.write_bytes(npz_path.read_bytes()[:-10])
    with pytest.raises(vgjax.FileFormatError, match="SHA-256"):
        fullfield.FieldModes.load(json_path)


def test_magnified_video_and_shape_image(video, result, tmp_path):
    path = fullfield.magnify(video, result, 1, 20.0, tmp_path / "m1.mp4")
    capture = cv2.VideoCapture(str(path))
    assert int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) == N_FRAMES
    capture.release()
    gif = fullfield.magnify(video, result, 2, 20.0, tmp_path / "m2.gif", frames=range(0, 40, 2))
    from PIL import Image

    assert Image.open(gif).n_frames == 20
    # the magnified motion: the mode alone, times the factor
    moved = result.mode_displacement(1, frames=[0])
    assert np.nanmax(np.abs(moved)) > 0.1
    png = fullfield.mode_shape_image(result, 1, tmp_path / "m1.png")
    assert png.stat().st_size > 10_000
    with pytest.raises(InputError, match="mode must be an integer from 1 to 2"):
        fullfield.magnify(video, result, 3, 20.0, tmp_path / "m3.mp4")
    with pytest.raises(InputError, match=r"\.mp4 or \.gif"):
        fullfield.magnify(video, result, 1, 20.0, tmp_path / "m1.avi")
    with pytest.raises(InputError, match="factor must be > 1"):
        fullfield.magnify(video, result, 1, 0.5, tmp_path / "m1.mp4")
    with pytest.raises(InputError, match="not the recording"):
        fullfield.magnify(vgjax.io.ArrayVideo(video[:][:, :, ::-1], FS), result, 1, 20.0, tmp_path / "m1.mp4")
    with pytest.raises(InputError, match="mode must be an integer"):
        fullfield.magnify(video, result, True, 20.0, tmp_path / "m1.mp4")
    assert not list(tmp_path.glob(".m*"))  # no temporary file left


def test_bad_input_is_named(video):
    with pytest.raises(InputError, match="roi"):
        fullfield.displacement(video, roi=(100, 0, 100, 64))
    with pytest.raises(InputError, match="wavelength_px"):
        fullfield.displacement(video, wavelength_px=2.0)
    with pytest.raises(InputError, match="fs"):
        fullfield.displacement(np.zeros((5, 32, 32)))
    with pytest.raises(InputError, match="no pixel"):
        fullfield.modes(np.full((30, 32, 32), 100.0), fs=50.0, noise_grey=1.0)
    with pytest.raises(InputError, match="reference_frame must be an integer"):
        fullfield.displacement(video, reference_frame=2.5)
    with pytest.raises(InputError, match="frames_for_noise"):
        fullfield.field_setup(video[0], frames_for_noise=video[0])
    # frames scaled to [0, 1]: the noise is not floored at a grey level's quantisation
    scaled = fullfield.field_setup(video[0] / 4095.0, frames_for_noise=video[0:16] / 4095.0)
    assert scaled.valid.mean() > 0.5


@pytest.fixture(scope="module")
def image_folder(video, tmp_path_factory):
    folder = tmp_path_factory.mktemp("frames")
    for i in range(N_FRAMES):
        cv2.imwrite(str(folder / f"f{i:04d}.png"), video[i])
    return folder


@pytest.mark.slow
def test_project_fullfield_section(image_folder, tmp_path):
    project = tmp_path / "project.toml"
    project.write_text(f'output = "out"\n[tracking]\nvideos = ["{image_folder.as_posix()}"]\nfs = {FS}\n'
                       '[fullfield]\nroi = [4, 4, 152, 56]\nfactor = 5.0\n')
    lines = []
    done = vgjax.project.run_project(project, echo=lines.append)
    names = {p.name for p in done["files"]}
    assert {"modes.json", "modes.npz", "modes.csv", "mode_1_shape.png", "mode_2_magnified.mp4"} <= names
    back = fullfield.FieldModes.load(tmp_path / "out" / "fullfield" / "modes.json")
    assert back.roi == (4, 4, 152, 56) and back.n_modes == 2 and any("full-field modes" in line for line in lines)
    project.write_text(project.read_text().replace("factor = 5.0", "factr = 5.0"))
    with pytest.raises(InputError, match=r"project.toml: unknown key 'factr' in \[fullfield\]"):
        vgjax.project.run_project(project)


@pytest.mark.slow
def test_cli_fullfield(image_folder, tmp_path):
    folder = image_folder
    out = tmp_path / "out"
    run = subprocess.run([sys.executable, "-m", "vgjax.cli", "fullfield", str(folder), "--fs", str(FS), "--out",
                          str(out), "--factor", "10"], check=False, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    names = {p.name for p in out.iterdir()}
    assert {"modes.json", "modes.npz", "modes.csv", "mode_1_shape.png", "mode_2_magnified.mp4"} <= names
    assert "dense displacement of" in run.stdout and "mode 1:" in run.stdout
    bad = subprocess.run([sys.executable, "-m", "vgjax.cli", "fullfield", str(folder), "--fs", str(FS), "--roi",
                          "0,0,500,10", "--out", str(tmp_path / "bad")], check=False, capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "roi" in bad.stderr


def test_local_vectors_recover_a_2d_motion_and_only_the_across_component_on_stripes():
    rng = np.random.default_rng(2)
    angles = rng.uniform(0, np.pi, (40, 40))
    n = np.stack([np.cos(angles), np.sin(angles)], axis=-1)
    u = np.array([0.3, -0.2])
    fit = fullfield.phase.local_vectors(np.ones((40, 40)), n, 3.0)
    np.testing.assert_allclose(fit((n @ u)[None])[0, 10:30, 10:30], np.broadcast_to(u, (20, 20, 2)), atol=1e-9)
    stripes = np.broadcast_to([0.0, 1.0], (40, 40, 2))  # every pixel measures v only
    got = fullfield.phase.local_vectors(np.ones((40, 40)), stripes, 3.0)((stripes @ u)[None])[0]
    np.testing.assert_allclose(got[10:30, 10:30], np.broadcast_to([0.0, -0.2], (20, 20, 2)), atol=1e-9)


def test_chunks_and_the_reference_frame_do_not_change_the_field(video):
    frames = video[0:40]
    a = fullfield.displacement(frames, fs=FS, chunk_frames=64).displacement
    b = fullfield.displacement(frames, fs=FS, chunk_frames=7).displacement
    np.testing.assert_allclose(a, b, atol=1e-5, equal_nan=True)
    c = fullfield.displacement(frames, fs=FS, reference_frame=10, chunk_frames=16)
    assert np.max(np.abs(c.displacement[10][c.setup.valid])) < 1e-4
    # from another reference the field differs by the reference's displacement (and the filters' pixels),
    # frame by frame, before the reference too (those frames run backwards from it)
    both = c.setup.valid & np.isfinite(a[10])
    shift = a[:, both] - a[10, both][None] - c.displacement[:, both]
    assert np.all(np.median(np.abs(shift), axis=1) < 0.02)


@pytest.mark.parametrize("pattern", ["stripes", "speckle"])
def test_rendered_plates_move_as_far_as_they_are_displaced(pattern):
    """Sub-pixel shifts of a still plate, noise-free frames: the measured shift over the true one.
    Sampling a sharp pattern at 1/4 px made stripes move 1.59x too far below 0.02 px (speckle
    0.96x); the renderer now band-limits the pattern to its rays first."""
    shifts = np.array([0.0, 0.005, 0.02, 0.08, 0.3])
    camera = simulate.look_at(K, center=(100.0, 25.0, 1000.0), target=(100.0, 25.0, 0.0), up=(0.0, -1.0, 0.0),
                              image_size=(160, 64))
    video = simulate.render_surface(camera, lambda s, t: np.c_[0 * s[:, 0], 0 * s[:, 0] + shifts[round(t * FS)],
                                                               0 * s[:, 0]],
                                    len(shifts), FS, pattern=pattern, size_mm=(200, 50), feature_mm=2.5, seed=4)
    frames = np.stack([video.ideal(i) for i in range(len(shifts))])
    field = fullfield.displacement(frames, fs=FS, noise_grey=1.0, smoothing_px=0)
    valid = field.setup.valid
    gain = field.displacement[1:, valid] / (shifts[1:, None] * field.setup.directions[valid][None, :, 1])
    np.testing.assert_allclose(np.median(gain, axis=1), 1.0, atol=0.015)
