"""Campaign throughput: ptv.batch.run_campaign on 2 worker processes against the videos one by one.

Eight clips (64 x 320 px, 120 frames each, different windows of the bundled synthetic
pair sample_videos/cluster.avi) are written once; then, in this one run:

- single: each clip analysed by ``ptv.analyze_video(processes=1)`` one after the
  other in a fresh subprocess (after one warm-up call on the whole sample pair: imports,
  numba caches and every stage's first call, which every worker pays once too: it is
  done and timed apart there as well); the sum of the times;
- campaign: ``run_campaign`` on a LocalCluster of 2 single-threaded worker processes
  (what ``ptv batch --workers 2`` starts), its wall time with and without starting the
  cluster and warming its workers up; goal: within 10 % of sum(single) / 2;
- rerun: the same campaign again (every video cached, no cluster started); goal:
  < 5 % of the first run;
- memory: peak RSS of each worker process against that of the single-video process;
  goal: about the same (one video at a time in each).

Usage: ``python benchmarks/bench_batch.py [--videos 8] [--frames 120]``.

Measured (December 2026, the 2-core machine shared with six other jobs, load average
16-19 during the run: a contended machine, not a measurement of the method):

- rerun of an unchanged campaign: met, 0.26 s against 134 s for the first run (0.2 %;
  0.2-0.5 % in three runs): the client hashes the inputs and reads the provenance,
  no cluster is started;
- memory per worker: 464-471 MB peak RSS per worker against 338 MB for the single-video
  process; the ~130 MB more is the Dask worker itself (its imports, comms, the task's
  result); the videos are analysed one at a time in each, so it does not grow with the
  campaign;
- 2 workers within 10 % of sum(single) / 2: NOT shown here.  Cluster start 5-7 s and
  warm-up 41-46 s are printed apart; the campaign itself took 127 s against an ideal of
  28 s (sum of single videos 55 s), and the tasks' own durations inside the workers sum
  to 246 s, 4.4x the same videos in one plain process.  In a direct alternating
  comparison at load ~15 (the same clip, three times after a warm-up): 1.5-1.8 s in a
  plain process, 2.2-3.1 s in a Dask worker with one thread, the difference the same
  with the nanny's thread-limiting environment removed; the worker's event loop and
  profiler threads share the GIL with the task, which a saturated machine makes
  costly.  To be measured again on a quiet machine.
"""

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "sample_videos" / "cluster.avi"

_SINGLE = r"""
import json, resource, sys, time
from ptv import analyze_video
warm, paths = sys.argv[1], sys.argv[2:]
analyze_video(warm, processes=1)  # warm-up: imports, numba caches, every stage's first call
times = []
for p in paths:
    t = time.perf_counter()
    analyze_video(p, processes=1)
    times.append(time.perf_counter() - t)
print(json.dumps({"times": times, "maxrss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def _warm(path):
    from ptv import analyze_video

    analyze_video(path, processes=1)


def make_clips(folder, n, frames):
    from ptv.io import open_video, write_avi, write_sidecar

    with open_video(SAMPLE) as video:
        acq = video.acquisition
        total = len(video)
        stack = np.stack([video[i] for i in range(total)])
    paths = []
    width = 320
    for k in range(n):
        # windows that keep the pair in view: start frame and column window move together
        start = (k * 17) % max(1, total - frames)
        step_px = 1.77  # the cells' motion per frame
        col = int(min(stack.shape[2] - width, max(0, start * step_px - 10)))
        clip = stack[start:start + frames, :, col:col + width]
        p = folder / f"clip{k}.avi"
        write_avi(p, list(clip), fps=acq.fps)
        write_sidecar(p, acq)
        paths.append(p)
    return paths


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--videos", type=int, default=8)
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    os.environ["PTV_QUIET"] = "1"
    tmp = Path(tempfile.mkdtemp(prefix="bench_batch."))
    try:
        (tmp / "videos").mkdir()
        clips = make_clips(tmp / "videos", args.videos, args.frames)
        print(f"{len(clips)} clips of {args.frames} frames, 64 x 320 px; load average {os.getloadavg()[0]:.1f}")

        res = subprocess.run([sys.executable, "-c", _SINGLE, str(SAMPLE), *map(str, clips)], capture_output=True,
                             text=True, check=True)
        single = json.loads(res.stdout.strip().splitlines()[-1])
        total_single = sum(single["times"])

        import dask
        from distributed import Client, LocalCluster

        from ptv.batch import run_campaign

        t0 = time.perf_counter()
        with dask.config.set({"distributed.scheduler.allowed-failures": 1}):
            cluster = LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True,
                                   dashboard_address=":0", silence_logs=40)
        client = Client(cluster)
        startup = time.perf_counter() - t0
        t0 = time.perf_counter()
        client.run(_warm, str(SAMPLE))  # each worker's warm-up, as the single process's
        warm_s = time.perf_counter() - t0
        out = tmp / "out"
        t1 = time.perf_counter()
        campaign = run_campaign(tmp / "videos", out, scheduler=client)
        run_s = time.perf_counter() - t1
        rss = client.run(lambda: resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
        durations = []
        for name in campaign.table["name"]:
            durations.append(json.loads((out / name / "provenance.json").read_text())["duration_s"])
        client.close()
        cluster.close()
        assert campaign.summary["n_failed"] == 0, campaign.table[["name", "reason"]]

        t2 = time.perf_counter()
        rerun = run_campaign(tmp / "videos", out)  # the default path: no cluster needed, all cached
        rerun_s = time.perf_counter() - t2
        assert rerun.table["cached"].all()

        ideal = total_single / args.workers
        print()
        print(f"{'':34s}{'seconds':>10s}")
        print(f"{'single videos, sum':34s}{total_single:10.2f}   (each {min(single['times']):.2f}-"
              f"{max(single['times']):.2f})")
        print(f"{'ideal on ' + str(args.workers) + ' workers (sum / ' + str(args.workers) + ')':34s}{ideal:10.2f}")
        print(f"{'campaign (cluster running)':34s}{run_s:10.2f}   {100 * (run_s / ideal - 1):+.1f} % vs ideal "
              f"(goal <= +10 %)")
        print(f"{'  + starting the cluster':34s}{startup:10.2f}   {100 * ((run_s + startup) / ideal - 1):+.1f} %")
        print(f"{'  + warming the workers up':34s}{warm_s:10.2f}   (imports, numba caches, first calls: "
              f"once per worker)")
        print(f"{'  tasks inside the workers, sum':34s}{sum(durations):10.2f}   "
              f"{100 * (sum(durations) / total_single - 1):+.1f} % vs the single videos")
        print(f"{'rerun (all cached)':34s}{rerun_s:10.2f}   {100 * rerun_s / (run_s + startup):.1f} % of the first "
              f"run (goal < 5 %)")
        print()
        print(f"peak RSS: single-video process {single['maxrss_mb']:.0f} MB; workers "
              + ", ".join(f"{v:.0f}" for v in rss.values()) + " MB")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
