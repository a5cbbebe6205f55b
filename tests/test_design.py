"""Experiment design: gradients of the joint fit's bound with respect to the camera poses."""

import numpy as np
import pytest

import vgjax
from vgjax import design, simulate


def small():
    ex = simulate.antenna(noise_px=0.1, duration=3.0, n_targets=6)
    modes = {"frequency": ex.truth.frequency, "damping": ex.truth.damping, "shapes": ex.truth.shapes}
    return ex, modes


@pytest.mark.slow
def test_planned_layout_lowers_the_bound_within_the_constraints(tmp_path, capsys):
    """`vgjax design project.toml` as a test engineer runs it: predicted modes in, planned
    cameras, the bound per mode and the rate/record-length table out."""
    from vgjax.cli import main
    from vgjax.project import plan_test

    ex, modes = small()
    np.savez(tmp_path / "fe.npz", X0=ex.truth.X0, **modes)
    vgjax.save_cameras(tmp_path / "start.json", ex.cameras)
    (tmp_path / "plan.toml").write_text(
        'output = "plan"\n[calibration]\ncameras = "start.json"\n[design]\nprediction = "fe.npz"\n'
        f"fs = {ex.fs}\nduration = 3.0\nnoise_px = 0.1\nfixed = [0]\nsteps = 8\nstarts = 2\n"
        "rates = [50.0, 100.0]\ndurations = [2.0, 4.0]\n")
    done = plan_test(tmp_path / "plan.toml", echo=lambda *a: None)
    d, table = done["design"], done["table"]
    assert d.value_after < d.value_before
    assert np.all(d.gain > 1.0)  # every mode's damping bound falls
    np.testing.assert_allclose(np.asarray(d.cameras[0].tvec), np.asarray(ex.cameras[0].tvec), atol=1e-9)  # fixed
    assert max(d.active.values()) < 1e-2  # constraints met (at most grazing a limit)
    want = vgjax.crlb(d.cameras, ex.truth.X0, ex.truth.modes, ex.fs, 3.0, 0.1)
    np.testing.assert_allclose(d.bound_after["damping"], want["damping"], rtol=1e-10)
    assert len(d.starts) == 2 and d.history.size > 0
    for c in d.cameras:  # every target still in view
        uv = np.asarray(c.project(ex.truth.X0))
        assert np.all((uv > 0) & (uv < np.asarray(c.image_size)))
    planned = vgjax.load_cameras(tmp_path / "plan" / "cameras_planned.json")
    np.testing.assert_allclose(np.asarray(planned[1].tvec), np.asarray(d.cameras[1].tvec), rtol=1e-9)
    assert (tmp_path / "plan" / "design.png").stat().st_size > 10_000
    assert (tmp_path / "plan" / "rate_duration.png").is_file()
    # rate and record length: a longer record and a higher rate lower every bound
    assert table["damping"].shape == (2, 2, 5)
    assert np.all(table["damping"][:, 1] < table["damping"][:, 0])
    assert np.all(table["damping"][1] < table["damping"][0])
    np.testing.assert_allclose(table["relative_damping"], table["damping"] / ex.truth.damping)
    (tmp_path / "bad.toml").write_text('[calibration]\ncameras = "start.json"\n[design]\nfs = 100.0\n')
    assert main(["design", str(tmp_path / "bad.toml")]) == 2
    assert "[design] prediction must name" in capsys.readouterr().err


def test_penalties_flag_each_broken_constraint():
    ex, _ = small()
    X0 = ex.truth.X0
    cams = ex.cameras
    assert all(v == 0 for v in design.penalties(cams, X0, design.Constraints()).values())
    near = simulate.look_at(np.asarray(cams[1].K), np.asarray(cams[0].center) + [50.0, 0, 0], image_size=(640, 480))
    p = design.penalties([cams[0], near], X0, design.Constraints())
    assert p["separation"] > 0 and p["angle"] > 0
    p = design.penalties(cams, X0, design.Constraints(distance_mm=(2000.0, 3000.0), margin_px=300.0,
                                                      floor=((0.0, 1.0, 0.0), 100.0),
                                                      keep_out=((-500.0, -100.0, 1000.0), (0.0, 100.0, 2000.0))))
    assert p["distance"] > 0 and p["image"] > 0 and p["floor"] > 0 and p["keep_out"] > 0
    behind = simulate.look_at(np.asarray(cams[1].K), [400.0, 0.0, 1500.0], target=(400.0, 0.0, 3000.0),
                              image_size=(640, 480))
    assert design.penalties([cams[0], behind], X0, design.Constraints())["depth"] > 0


def test_design_rejects_bad_input():
    ex, modes = small()
    with pytest.raises(vgjax.InputError, match="criterion must be one of"):
        design.optimize_cameras(ex.cameras, ex.truth.X0, modes, ex.fs, 3.0, 0.1, criterion="best")
    with pytest.raises(vgjax.InputError, match="fixed must name some"):
        design.optimize_cameras(ex.cameras, ex.truth.X0, modes, ex.fs, 3.0, 0.1, fixed=(0, 1))
    with pytest.raises(vgjax.InputError, match="image_size"):
        bare = [vgjax.Camera(K=c.K, rvec=c.rvec, tvec=c.tvec) for c in ex.cameras]
        design.optimize_cameras(bare, ex.truth.X0, modes, ex.fs, 3.0, 0.1)
    with pytest.raises(vgjax.InputError, match="at least one frame"):
        design.choose_rate_and_duration(ex.cameras, ex.truth.X0, modes, 0.1, rates=(50.0,), durations=(0.005, 2.0))


def test_a_lens_is_chosen_from_a_set():
    """lenses=: each focal length gets its own layout; the plan takes the best, the fixed
    camera keeps its lens, the bound before is the start's own."""
    ex, modes = small()
    f0 = float(ex.cameras[1].K[0, 0])
    plan = design.optimize_cameras(ex.cameras, ex.truth.X0, modes, ex.fs, 3.0, 0.1, fixed=[0], steps=2, starts=1,
                                   lenses=(0.8 * f0, 1.25 * f0))
    assert plan.lens_px in (0.8 * f0, 1.25 * f0) and set(plan.by_lens) == {0.8 * f0, 1.25 * f0}
    assert float(plan.cameras[1].K[0, 0]) == plan.lens_px
    assert np.allclose(np.asarray(plan.cameras[0].K), np.asarray(ex.cameras[0].K))
    start = design.bound(ex.cameras, ex.truth.X0, modes, ex.fs, 3.0, 0.1)
    assert np.allclose(plan.bound_before["damping"], np.asarray(start["damping"]))
    with pytest.raises(vgjax.InputError, match="lenses"):
        design.optimize_cameras(ex.cameras, ex.truth.X0, modes, ex.fs, 3.0, 0.1, fixed=[0], lenses=(-1.0,))


def test_constraints_from_lists_and_one_compiled_bound_for_every_noise_level():
    """Constraints as a TOML file or a user writes them (lists) work; the noise level and
    the constraint values are traced, not compiled in: another value is no recompile. (The
    problem is the first test's: its compiled functions serve here.)"""
    ex, modes = small()
    c = design.Constraints(distance_mm=[300, 2000], floor=([0, -1, 0], -5000), keep_out=(np.zeros(3), [1, 1, 1]))
    assert c == design.Constraints(distance_mm=(300.0, 2000.0), floor=((0.0, -1.0, 0.0), -5000.0),
                                   keep_out=((0.0, 0.0, 0.0), (1.0, 1.0, 1.0)))
    with pytest.raises(vgjax.InputError, match=r"distance_mm must be \(near, far\)"):
        design.Constraints(distance_mm=[2000, 300])
    kw = dict(fixed=[0], steps=1, starts=1)
    design.optimize_cameras(ex.cameras, ex.truth.X0, modes, ex.fs, 3.0, 0.1,
                            constraints=design.Constraints(distance_mm=[300, 2000]), **kw)
    compiled = design._value_and_grad._cache_size()
    design.optimize_cameras(ex.cameras, ex.truth.X0, modes, ex.fs, 3.0, 0.3,
                            constraints=design.Constraints(distance_mm=(500.0, 3000.0)), **kw)
    assert design._value_and_grad._cache_size() == compiled
    design.bound(ex.cameras, ex.truth.X0, modes, ex.fs, 3.0, 0.1)  # = vgjax.crlb: the first test
    compiled = design._bound._cache_size()
    low, high = (design.bound(ex.cameras, ex.truth.X0, modes, ex.fs, 3.0, noise)["damping"] for noise in (0.05, 0.4))
    assert design._bound._cache_size() == compiled
    assert np.all(high > 7 * low)  # nearly 8x: the bound scales with the noise, less the camera prior's share


def test_optimize_cameras_reports_each_start():
    ex, modes = small()
    lines = []
    design.optimize_cameras(ex.cameras, ex.truth.X0, modes, ex.fs, 3.0, 0.1, fixed=[0], steps=1, starts=2,
                            progress=lines.append)
    assert len(lines) == 2 and lines[0].startswith("start 1/2:") and lines[1].startswith("start 2/2:")


def test_every_experiment_function_takes_cameras_first_and_the_old_order_still_works():
    """(cameras, X0, modes, fs, duration, noise_px) as in vgjax.crlb; the old (X0, modes,
    cameras, ...) of the planning functions is deprecated, not broken."""
    ex, modes = small()
    grid = dict(rates=(50.0, 150.0), durations=(2.0, 7.5))  # 100 frames to 1125: one chunk of frames to two
    compiled = design._information_chunk._cache_size(), design._bound_of_information._cache_size()
    new = design.choose_rate_and_duration(ex.cameras, ex.truth.X0, modes, 0.1, **grid)
    assert design._information_chunk._cache_size() - compiled[0] <= 1  # one program for every rate and length
    assert design._bound_of_information._cache_size() - compiled[1] <= 1
    with pytest.warns(DeprecationWarning, match=r"the order is now \(cameras, X0, modes"):
        old = design.choose_rate_and_duration(ex.truth.X0, modes, ex.cameras, 0.1, **grid)
    np.testing.assert_array_equal(old["damping"], new["damping"])
    for i, j in ((0, 0), (1, 1)):  # the grid's sums over chunks of frames against the bound of the whole record
        bound = vgjax.crlb(ex.cameras, ex.truth.X0, modes, grid["rates"][i], grid["durations"][j], noise_px=0.1)
        np.testing.assert_allclose(new["damping"][i, j], np.asarray(bound["damping"]), rtol=1e-6)
        np.testing.assert_allclose(new["frequency"][i, j], np.asarray(bound["frequency"]), rtol=1e-6)
    with pytest.warns(DeprecationWarning):
        plan = design.optimize_cameras(ex.truth.X0, modes, ex.cameras, ex.fs, 3.0, 0.1, fixed=[0], steps=1, starts=1)
    assert len(plan.cameras) == 2
