"""vgjax batch: throughput with 1 and 2 Dask workers against a plain loop, cold start with
and without the shared compilation cache, memory per worker.

Recordings: ``--recordings`` tracks files of the antenna preset (2 cameras, 18 targets,
``--duration`` s at 150 fps, 0.1 px), each through the default chain (two-stage, then the
joint fit, results files). Arms:

- loop: ``vgjax.batch.process_recording`` in a Python loop in this process (one compile,
  then warm);
- Dask with 1 and 2 workers (``LocalCluster``, one thread each), each on a fresh cluster
  and a fresh output folder, first with an empty compilation cache, then again with the
  cache the first run filled (a campaign's second day, or a worker that joins later).

Wall time includes starting the cluster; per-recording times are the medians of the
tasks' own timings; memory is each worker's resident set size after the run.

    python benchmarks/batch.py [--recordings 8] [--duration 20]
"""

import argparse
import logging
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
from _common import report

import vgjax
from vgjax import batch, simulate
from vgjax.tracking import Tracks


def make_campaign(folder: Path, n: int, duration: float):
    for k in range(n):
        ex = simulate.antenna(noise_px=0.1, duration=duration, seed=100 + k)
        T = ex.uv.shape[1]
        Tracks(uv=ex.uv, quality=np.ones(ex.uv.shape[:3]), times=np.arange(T) / ex.fs, fs=ex.fs).save(
            folder / f"rec_2026-01-{k + 1:02d}_000000.npz")
    vgjax.save_cameras(folder / "cameras.json", ex.cameras)
    (folder / "project.toml").write_text(f'output = "out"\n[calibration]\ncameras = "{folder / "cameras.json"}"\n')


def dask_run(folder: Path, workers: int, cache: Path, out: Path):
    import distributed
    import psutil

    t0 = time.perf_counter()
    cluster = distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                       dashboard_address=None, silence_logs=logging.ERROR)
    client = distributed.Client(cluster)
    t_cluster = time.perf_counter() - t0
    try:
        camp = batch.run(folder, folder / "project.toml", client=client, out=out, cache_dir=cache, progress=False)
        wall = time.perf_counter() - t0
        memory = sorted(client.run(lambda: psutil.Process().memory_info().rss).values())
    finally:
        client.close()
        cluster.close()
    secs = sorted(r["seconds"] for r in camp.recordings)
    assert all(r["status"] == "ok" for r in camp.recordings), camp.failed
    return {"wall_s": wall, "cluster_start_s": t_cluster, "first_task_s": max(secs[-workers:]) if secs else 0,
            "task_median_s": float(np.median(secs)), "task_s": secs, "worker_rss_mb": [m / 2**20 for m in memory]}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--recordings", type=int, default=8)
    ap.add_argument("--duration", type=float, default=20.0)
    args = ap.parse_args()
    root = Path(tempfile.mkdtemp(prefix="vgjax-batch-bench-"))
    try:
        data = root / "data"
        data.mkdir()
        make_campaign(data, args.recordings, args.duration)
        config = vgjax.project.load_project(data / "project.toml", batch=True)
        recs = batch.find_recordings(data)
        t0 = time.perf_counter()
        loop_secs = [batch.process_recording(r, config, root / "loop")["seconds"] for r in recs]
        loop_wall = time.perf_counter() - t0
        results = {"loop": {"wall_s": loop_wall, "task_s": loop_secs, "first_task_s": loop_secs[0],
                            "task_median_s": float(np.median(loop_secs[1:]))}}
        for workers in (1, 2):
            cache = root / f"cache{workers}"
            results[f"dask{workers}_cold"] = dask_run(data, workers, cache, root / f"out{workers}a")
            results[f"dask{workers}_cached"] = dask_run(data, workers, cache, root / f"out{workers}b")
    finally:
        shutil.rmtree(root, ignore_errors=True)
    n = args.recordings
    rows = []
    labels = {"loop": "plain loop (this process)", "dask1_cold": "Dask, 1 worker, empty cache",
              "dask1_cached": "Dask, 1 worker, cache filled", "dask2_cold": "Dask, 2 workers, empty cache",
              "dask2_cached": "Dask, 2 workers, cache filled"}
    base = results["loop"]["wall_s"] / n
    for key, label in labels.items():
        r = results[key]
        per = r["wall_s"] / n
        rows.append([label, f"{r['wall_s']:.1f}", f"{per:.2f}", f"{base / per:.2f}", f"{r['first_task_s']:.1f}",
                     f"{r['task_median_s']:.2f}", f"{r.get('cluster_start_s', 0):.1f}",
                     ", ".join(f"{m:.0f}" for m in r.get("worker_rss_mb", [])) or "—"])
    notes = ("Wall = the whole campaign including the cluster's start and the table and trend plot; throughput "
             "against the loop = loop wall / wall. First task = the slowest of the first task on each worker "
             "(the one that compiles, or loads the compiled code from the cache); task median = the median of "
             "every task's own time. The joint fit on a CPU runs one recording per worker; grouping recordings "
             "of one layout through refine_batch is not faster there (two_stage_vs_joint.md: 0.94x a loop), so "
             "the tasks are per recording.")
    report("batch", "vgjax batch: Dask workers against a plain loop",
           f"{n} recordings (antenna preset, {args.duration:g} s at 150 fps, 0.1 px tracks files), default "
           f"settings. Command: `python benchmarks/batch.py --recordings {n} --duration {args.duration:g}`.",
           ["run", "wall [s]", "per recording [s]", "throughput vs loop", "first task [s]", "task median [s]",
            "cluster start [s]", "worker RSS [MB]"], rows, notes, {"results": results})


if __name__ == "__main__":
    main()
