"""vgjax batch: many recordings on a Dask LocalCluster of 2 workers; resumable; mode tracking."""

import json
import os

import numpy as np
import pytest
from helpers import decay_signal, stereo_cameras

import vgjax
from vgjax import batch, simulate

distributed = pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def client():
    import logging

    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                       silence_logs=logging.ERROR)
    c = distributed.Client(cluster)
    yield c
    c.close()
    cluster.close()


def _signals(folder, k, seed=None):
    """One recording: the same free decay of 3 modes on 4 channels, a new noise draw each."""
    y, truth = decay_signal(n_samples=1000, fs=50.0, n_channels=4, seed=0)
    y = y + 0.005 * np.random.default_rng(k if seed is None else seed).standard_normal(y.shape)
    path = folder / f"acc_2026-03-0{k + 1}_120000.npz"
    np.savez(path, y=y, fs=50.0)
    return path, truth


@pytest.mark.slow
def test_campaign_of_signals_is_tracked_resumed_and_survives_a_bad_recording(tmp_path, client):
    data = tmp_path / "data"
    data.mkdir()
    for k in range(3):
        _, truth = _signals(data, k)
    (data / "acc_2026-03-05_120000.csv").write_text("not,a\nsignal\n")
    (tmp_path / "project.toml").write_text('output = "campaign"\n')
    camp = batch.run(data, tmp_path / "project.toml", client=client, progress=False)
    out = tmp_path / "campaign"
    assert [r["status"] for r in camp.recordings] == ["ok", "ok", "ok", "error"]
    assert "FileFormatError" in camp.failed[0]["error"]
    rows = [r for r in camp.table if r["status"] == "ok"]
    assert {r["mode"] for r in rows} == set(range(1, camp.reference.n_modes + 1))
    for f in truth["frequency"]:  # every true mode tracked through every recording
        tracked = [r for r in rows if abs(r["reference_frequency_hz"] - f) < 0.01]
        assert len(tracked) == 3 and all(abs(r["frequency_hz"] - f) < 1e-3 and r["mac"] > 0.99 for r in tracked)
        assert all(r["damping_std"] > 0 and r["converged"] for r in tracked)
    for name in ("campaign.csv", "campaign.json", "trends.png"):
        assert (out / name).is_file()
    assert (out / "recordings" / "acc_2026-03-01_120000" / "joint.json").is_file()
    assert not any(p.name.startswith(".") and "partial" in p.name for p in (out / "recordings").iterdir())
    assert any((out / ".jax_cache").iterdir())  # the workers' shared compilation cache
    header = (out / "campaign.csv").read_text().splitlines()[0].split(",")
    assert header[:6] == ["recording", "time", "status", "mode", "reference_frequency_hz", "frequency_hz"]
    # resumed: finished recordings are skipped, the bad one is tried again, a changed one is redone
    stamp = (out / "recordings" / "acc_2026-03-02_120000" / "summary.json").stat().st_mtime_ns
    _signals(data, 2, seed=10)  # rewritten: new samples
    again = batch.run(data, tmp_path / "project.toml", client=client, progress=False)
    assert [r["status"] for r in again.recordings] == ["skipped", "skipped", "ok", "error"]
    assert (out / "recordings" / "acc_2026-03-02_120000" / "summary.json").stat().st_mtime_ns == stamp
    doc = json.loads((out / "campaign.json").read_text())
    assert len(doc["recordings"]) == 4


@pytest.mark.slow
def test_tracks_recordings_with_a_reference(tmp_path, client):
    """A two-camera tracks file, the cameras from the project, modes tracked against a given reference."""
    from vgjax.tracking import Tracks

    data = tmp_path / "tracks"
    data.mkdir()
    ex = simulate.antenna(noise_px=0.1, duration=8.0, n_targets=6, seed=1)
    T = ex.uv.shape[1]
    Tracks(uv=ex.uv, quality=np.ones(ex.uv.shape[:3]), times=np.arange(T) / ex.fs, fs=ex.fs).save(data / "run.npz")
    vgjax.save_cameras(tmp_path / "cameras.json", ex.cameras)
    (tmp_path / "project.toml").write_text('output = "out"\n[calibration]\ncameras = "cameras.json"\n')
    reference = vgjax.Modes(frequency=ex.truth.frequency, damping=ex.truth.damping, shapes=ex.truth.shapes,
                            emac=np.ones(5), mpc=np.ones(5))
    # the suite's compilation cache (the test above checks the default, OUT/.jax_cache): the
    # workers read the solver of this shape (test_refine's SMALL) that the suite compiled
    camp = batch.run(data, tmp_path / "project.toml", client=client, reference=reference, progress=False,
                     cache_dir=os.environ["JAX_COMPILATION_CACHE_DIR"])
    assert [r["status"] for r in camp.recordings] == ["ok"]
    rows = camp.table
    assert len(rows) == 5 and [r["reference_frequency_hz"] for r in rows] == pytest.approx(ex.truth.frequency)
    found = [r for r in rows if np.isfinite(r["frequency_hz"])]
    assert len(found) >= 4 and all(r["mac"] > 0.95 and r["damping_std"] > 0 for r in found)
    res = vgjax.Results.load(tmp_path / "out" / "recordings" / "run" / "joint.json")
    assert res.method == "joint" and res.settings["batch_recording"] == "run"


def test_one_camera_tracks_need_no_cameras_file(tmp_path):
    """A one-camera tracks file in a project without [calibration]: its image-plane
    displacements are identified as signals (ERA, then the joint fit in the image plane)."""
    from vgjax.project import load_project
    from vgjax.tracking import Tracks

    ex = simulate.antenna(noise_px=0.1, duration=8.0, n_targets=6, seed=1)
    uv = ex.uv[:1]
    T = uv.shape[1]
    Tracks(uv=uv, quality=np.ones(uv.shape[:3]), times=np.arange(T) / ex.fs, fs=ex.fs).save(tmp_path / "one.npz")
    (tmp_path / "project.toml").write_text('output = "out"\n')
    config = load_project(tmp_path / "project.toml", batch=True)
    (rec,) = batch.find_recordings(tmp_path / "one.npz")
    summary = batch.process_recording(rec, config, tmp_path / "out")
    assert summary["status"] == "ok", summary
    folder = tmp_path / "out" / "recordings" / "one"
    assert (folder / "era.json").is_file() and not (folder / "two_stage.json").exists()
    assert vgjax.Results.load(folder / "joint.json").observation == "signals"


def test_find_recordings_layouts(tmp_path):
    # a folder of recording folders, each with one video per camera
    for name in ("2026-01-02_080000", "2026-01-01_080000"):
        (tmp_path / "camp" / name).mkdir(parents=True)
        for cam in ("c0.cih", "c1.cih"):
            (tmp_path / "camp" / name / cam).write_text("")
    found = batch.find_recordings(tmp_path / "camp")
    assert [r.name for r in found] == ["2026-01-01_080000", "2026-01-02_080000"]  # in time order
    assert found[0].kind == "videos" and [os.path.basename(p) for p in found[0].paths] == ["c0.cih", "c1.cih"]
    assert found[0].time == "2026-01-01T08:00:00"
    one = batch.find_recordings(tmp_path / "camp" / "2026-01-01_080000")  # a recording folder itself
    assert len(one) == 1 and one[0].kind == "videos"
    assert len(batch.find_recordings(os.fspath(tmp_path / "camp" / "2026-01-0*"))) == 2
    with pytest.raises(vgjax.InputError, match="does not exist"):
        batch.find_recordings(tmp_path / "nothing")
    with pytest.raises(vgjax.InputError, match="no file or folder matches"):
        batch.find_recordings(os.fspath(tmp_path / "x*"))
    (tmp_path / "dup").mkdir()
    (tmp_path / "dup" / "a.csv").write_text("1\n")
    (tmp_path / "dup" / "a.npz").write_text("")
    with pytest.raises(vgjax.InputError, match="names must be unique"):
        batch.find_recordings(tmp_path / "dup")


def test_batch_cli_errors(tmp_path, capsys):
    from vgjax.cli import main

    (tmp_path / "p.toml").write_text('output = "o"\n[calibration]\nimages = ["a/*.png"]\n')
    assert main(["batch", os.fspath(tmp_path), "--project", os.fspath(tmp_path / "p.toml")]) == 2
    assert "a batch uses a cameras file" in capsys.readouterr().err
    assert main(["batch", os.fspath(tmp_path), "--project", "p.toml", "--workers", "0"]) == 2
    assert main(["batch", os.fspath(tmp_path), "--project", "p.toml", "--workers", "2",
                 "--scheduler", "tcp://127.0.0.1:1"]) == 2


class _CrashPlugin(distributed.WorkerPlugin):
    """In every worker process (restarted ones too), ``batch._identify`` logs each call and
    kills its process for recordings named ``crash*`` (a segfault or the OOM killer)."""

    def __init__(self, log):
        self.log = os.fspath(log)

    def setup(self, worker):
        import time

        from vgjax import batch as worker_batch

        real, log = worker_batch._identify, self.log

        def identify(rec, config, folder):
            with open(log, "a") as fh:
                fh.write(f"{rec.name}\n")
            if rec.name.startswith("crash"):
                time.sleep(0.5)  # some work first, as a real crash would
                os._exit(1)
            return real(rec, config, folder)

        worker_batch._identify = identify


def test_a_recording_that_kills_its_worker_fails_and_the_campaign_finishes(tmp_path):
    import sys

    import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    data = tmp_path / "data"
    data.mkdir()
    (data / "a_2026-03-01_120000.csv").write_text("not,a\nsignal\n")  # fails properly, at once
    (data / "crash_2026-03-02_120000.csv").write_text("t,x\n")
    (tmp_path / "project.toml").write_text('output = "out"\n')
    cluster = batch.local_cluster(1, allowed_failures=0)  # one try: a fast test
    try:
        with distributed.Client(cluster) as client:
            client.register_plugin(_CrashPlugin(tmp_path / "calls.log"))
            camp = batch.run(data, tmp_path / "project.toml", client=client, progress=False)
    finally:
        cluster.close()
    assert [r["status"] for r in camp.recordings] == ["error", "error"]
    assert "FileFormatError" in camp.recordings[0]["error"]
    assert "worker process died" in camp.recordings[1]["error"]
    calls = (tmp_path / "calls.log").read_text().split()
    assert calls.count("a_2026-03-01_120000") == 1  # not re-queued when the worker died
    assert calls.count("crash_2026-03-02_120000") == 1
    assert not [p.name for p in (tmp_path / "out" / "recordings").iterdir() if "partial" in p.name]
    assert "crash_2026-03-02_120000" in (tmp_path / "out" / "campaign.csv").read_text()


def test_a_result_is_redone_when_what_it_depends_on_changes(tmp_path, monkeypatch):
    """The cameras file rewritten, an image-folder frame replaced in place (same size and
    modification time), another vgjax version: each makes a finished recording stale."""
    import cv2

    from vgjax.project import load_project

    calls = []
    monkeypatch.setattr(batch, "_identify", lambda rec, config, folder: calls.append(rec.name) or (None, "era"))
    rec_dir = tmp_path / "2026-03-01_120000"
    for cam in ("c0", "c1"):
        (rec_dir / cam).mkdir(parents=True)
        for i in range(3):
            cv2.imwrite(os.fspath(rec_dir / cam / f"{i:03d}.png"), np.full((8, 8), 10 * i, np.uint8))
    cameras = stereo_cameras()
    vgjax.save_cameras(tmp_path / "cameras.json", cameras)
    (tmp_path / "project.toml").write_text('output = "out"\n[calibration]\ncameras = "cameras.json"\n'
                                           '[tracking]\nfs = 100.0\n')
    config = load_project(tmp_path / "project.toml", batch=True)
    (rec,) = batch.find_recordings(rec_dir)
    status = lambda: batch.process_recording(rec, config, tmp_path / "out")["status"]  # noqa: E731
    assert [status(), status()] == ["ok", "skipped"]
    longer = [vgjax.Camera(K=np.asarray(c.K) * np.array([[1.1], [1.1], [1.0]]), dist=c.dist, rvec=c.rvec,
                           tvec=c.tvec, image_size=c.image_size) for c in cameras]
    vgjax.save_cameras(tmp_path / "cameras.json", longer)  # 10 % longer focal lengths
    assert [status(), status()] == ["ok", "skipped"]
    frame = rec_dir / "c1" / "001.png"
    st = frame.stat()
    cv2.imwrite(os.fspath(frame), np.full((8, 8), 11, np.uint8))  # same size, the old times put back
    assert frame.stat().st_size == st.st_size
    os.utime(frame, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert [status(), status()] == ["ok", "skipped"]
    monkeypatch.setattr(vgjax, "__version__", vgjax.__version__ + ".post1")
    assert [status(), status()] == ["ok", "skipped"]
    assert len(calls) == 4


@pytest.fixture
def threads():
    """An in-process cluster (one worker of two threads): its tasks see this process's monkeypatches."""
    import logging

    cluster = distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None,
                                       silence_logs=logging.ERROR)
    c = distributed.Client(cluster)
    yield c
    c.close()
    cluster.close()


def _csv_recordings(folder, *names):
    folder.mkdir()
    for name in names:
        (folder / f"{name}.csv").write_text("t,x\n")
    (folder.parent / "project.toml").write_text('output = "out"\n')
    return folder.parent / "project.toml"


def test_concurrent_tasks_in_one_process_keep_their_own_warnings(tmp_path, monkeypatch):
    """Warnings are process-global: two recordings in two threads of one worker process
    must not swap them (one recording at a time per process)."""
    import time
    import warnings
    from concurrent.futures import ThreadPoolExecutor

    def identify(rec, config, folder):
        if rec.name == "a":
            time.sleep(0.3)
            warnings.warn("from a", UserWarning)
        else:
            time.sleep(0.6)
        return None, "era"

    monkeypatch.setattr(batch, "_identify", identify)
    _csv_recordings(tmp_path / "data", "a", "b")
    recs = {r.name: r for r in batch.find_recordings(tmp_path / "data")}
    with ThreadPoolExecutor(2) as pool:
        first = pool.submit(batch.process_recording, recs["a"], {"calibration": {}, "tracking": {},
                                                                  "identification": {}}, tmp_path / "out")
        time.sleep(0.1)
        second = pool.submit(batch.process_recording, recs["b"], {"calibration": {}, "tracking": {},
                                                                   "identification": {}}, tmp_path / "out")
        summaries = first.result(), second.result()
    assert [s["warnings"] for s in summaries] == [["UserWarning: from a"], []]


def test_the_old_result_survives_a_failed_replacement(tmp_path, monkeypatch):
    """Between removing a recording's old folder and renaming the new one into place, a
    failure (a crash, a full disk) must not lose the old result."""
    real_replace = os.replace
    monkeypatch.setattr(batch, "_identify", lambda rec, config, folder: (None, "era"))
    _csv_recordings(tmp_path / "data", "a")
    (rec,) = batch.find_recordings(tmp_path / "data")
    config = {"calibration": {}, "tracking": {}, "identification": {}}
    assert batch.process_recording(rec, config, tmp_path / "out")["status"] == "ok"
    folder = tmp_path / "out" / "recordings" / "a"
    old = (folder / "summary.json").read_text()
    with open(rec.paths[0], "a") as fh:  # changed: redone
        fh.write("0,1\n")

    def failing(src, dst):
        if ".partial" in os.path.basename(src):
            raise OSError(28, "No space left on device")
        return real_replace(src, dst)

    monkeypatch.setattr(batch.os, "replace", failing)
    with pytest.raises(OSError, match="No space"):
        batch.process_recording(rec, config, tmp_path / "out")
    monkeypatch.setattr(batch.os, "replace", real_replace)
    assert (folder / "summary.json").read_text() == old


def test_ctrl_c_removes_the_temporary_folders_and_the_lock(tmp_path, monkeypatch, threads):
    import signal
    import threading
    import time

    started = threading.Event()

    def identify(rec, config, folder):
        started.set()
        time.sleep(1.5)
        return None, "era"

    monkeypatch.setattr(batch, "_identify", identify)
    project = _csv_recordings(tmp_path / "data", "a")
    # a real SIGINT (as Ctrl-C sends) to Python's own handler: a process started in the background without job
    # control (nohup, `cmd &` in a script) inherits SIGINT ignored, and Python then installs no KeyboardInterrupt
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        threading.Thread(target=lambda: started.wait(30) and os.kill(os.getpid(), signal.SIGINT), daemon=True).start()
        with pytest.raises(KeyboardInterrupt):
            batch.run(tmp_path / "data", project, client=threads, progress=False)
    finally:
        signal.signal(signal.SIGINT, previous)
    recordings = tmp_path / "out" / "recordings"
    assert not [p.name for p in recordings.iterdir() if "partial" in p.name]
    with batch.campaign_lock(tmp_path / "out"):  # released
        pass


def test_one_output_folder_is_one_campaign_at_a_time(tmp_path, threads):
    project = _csv_recordings(tmp_path / "data", "a")
    with batch.campaign_lock(tmp_path / "out"), pytest.raises(vgjax.InputError, match=r"in use by another vgjax batch"):
        batch.run(tmp_path / "data", project, client=threads, progress=False)


def test_a_reference_must_be_a_results_file(tmp_path):
    project = _csv_recordings(tmp_path / "data", "a")
    (tmp_path / "modes.csv").write_text("mode,frequency_hz\n1,2.0\n")
    with pytest.raises(vgjax.InputError, match=r"^reference '.*modes\.csv': expected a results file \(\.json"):
        batch.run(tmp_path / "data", project, reference=tmp_path / "modes.csv", progress=False)


def test_batch_cli_exit_status_and_warnings_of_failed_recordings(tmp_path, capsys, monkeypatch, threads):
    import warnings

    import dask

    from vgjax.cli import main

    def identify(rec, config, folder):
        warnings.warn(f"odd {rec.name}", UserWarning)
        raise vgjax.InputError(f"{rec.name} is bad")

    monkeypatch.setattr(batch, "_identify", identify)
    project = _csv_recordings(tmp_path / "data", "a")
    assert main(["batch", os.fspath(tmp_path / "data"), "--project", os.fspath(project), "--quiet",
                 "--scheduler", threads.scheduler.address]) == 3  # some recordings failed
    assert "failed: a: InputError: a is bad" in capsys.readouterr().out
    header, row = (tmp_path / "out" / "campaign.csv").read_text().splitlines()
    assert header.split(",")[-1] == "warnings" and row.endswith("UserWarning: odd a")
    with dask.config.set({"distributed.comm.timeouts.connect": "1s"}):
        assert main(["batch", os.fspath(tmp_path / "data"), "--project", os.fspath(project),
                     "--scheduler", "tcp://127.0.0.1:1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("vgjax: error: --scheduler tcp://127.0.0.1:1") and err.count("\n") == 1


def test_ctrl_c_is_one_line_in_the_cli(tmp_path, capsys, monkeypatch):
    from vgjax.cli import main

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(batch, "run", interrupted)
    try:
        status = main(["batch", os.fspath(tmp_path), "--project", "p.toml"])
    except KeyboardInterrupt:
        pytest.fail("KeyboardInterrupt escaped vgjax.cli.main")
    assert status == 130 and capsys.readouterr().err == "vgjax: interrupted\n"


def test_batch_reports_its_start_and_each_recording(tmp_path, monkeypatch, threads):
    monkeypatch.setattr(batch, "_identify", lambda rec, config, folder: (_ for _ in ()).throw(vgjax.InputError("x")))
    project = _csv_recordings(tmp_path / "data", "a", "b")
    lines = []
    batch.run(tmp_path / "data", project, client=threads, echo=lines.append)
    assert lines[0].startswith("batch: 2 recordings on 1 worker(s) (2 threads)")
    assert len(lines) == 3 and all(line.startswith(f"batch: {k}/2 recordings") for k, line in enumerate(lines[1:], 1))
