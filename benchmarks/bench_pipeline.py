"""End to end: ptv.analyze_video against trackpy.batch + trackpy.link, and the decode rate.

A synthetic croissant scene (80 x 1024 px, about 30 tracers in view, ptv.synth, 8-bit)
is written once as an uncompressed AVI and, through OpenCV/FFmpeg, as lossless FFV1
(MKV) and as MJPEG (AVI); then, each in a fresh subprocess, OpenCV limited to one
thread in every child (so that wall-clock and CPU time count the same work; FFmpeg's
own decoder threads are not limited), methods taking turns, best of ``--repeats``:

- decode: iterating the frames in chunks of 64, nothing else (the upper bound);
- ptv: ``ptv.analyze_video`` (background, cells, tracers, linking, co-moving frame,
  analyses; figures and files not written), after one call on the first 100 frames
  (imports, numba caches: a fixed cost of about 1 s, as trackpy's warm-up call), with
  ``processes=1`` and ``processes=2`` (the chunks after the first in two worker
  processes, the parent decoding; results identical);
- trackpy: ``trackpy.batch`` (diameter 5, dark features, numba engine, one process
  or ``processes=2``, ``minmass=25``) then ``trackpy.link`` (search range 6, memory 3): tracers only, no
  cells.  Without ``minmass`` trackpy keeps ~800 maxima per frame (noise, the walls,
  the cells' rims), runs 3 times slower and its linker gives up (subnetwork too
  large); 25 keeps 99 % of the features it matches to true tracers (the 1st
  percentile of their mass is 26).  If the linker still gives up, the run is repeated
  with ``adaptive_stop=0.5`` (trackpy's remedy) and marked so.

Printed: frames/s (wall clock, and CPU time of the child and its workers), the ratios ptv / trackpy
and ptv / decode on the same file, and peak resident memory; with ``--long`` also
ptv's peak memory on 2,000 and 20,000 frames (the rendered frames repeated, one
process), which must not grow with the number of frames beyond the result tables
themselves (+10 %); ``--long-only`` runs only those.

What is met and what is not (the 2-core machine shared with other jobs, December
2026; ratios from one run; the wall-clock and CPU columns agree when it is quiet):

- 5x trackpy (December 2026, 500 frames, best of 2, a quiet machine, two runs after
  the compiled linker): met with one process each, 5.12x and 5.14x (ptv 441.8-455.4
  frames/s against trackpy's 86.0-88.9; CPU the same); with two processes each
  4.93x and 5.44x wall (CPU 5.66x, 6.35x; trackpy's two processes vary the most);
  each tool's default here (ptv two workers, trackpy one process) 5.90x and 6.28x.
  Two runs before the linker: 4.91x and 4.93x with one process each.  At the start
  of this session's work: 2.0-2.6x.  ptv's ~2.2 ms per frame
  (one process) is now spread thin: tracer detection ~0.75 ms (MLE kernel, the
  Gaussian filters), cell segmentation ~0.65 ms, linking 0.3 ms (0.05 ms since it is
  compiled, benchmarks/bench_link.py --against), the background model
  0.2 ms and the cells' tracks 0.2 ms (both amortized over 500 frames), co-moving frame
  and analyses 0.2 ms (sigmoid fits 0.1 ms, were 1.6 ms).  Two workers gain 1.2x on
  500 frames (7 chunks split 4/3, the first chunk and everything after the pass serial)
  and 1.4x on 2,000 frames (446 -> 627 frames/s).
- 20 % of the decode rate: met on the lossless FFV1 file (22-29 % wall with one
  process, 25-35 % with two, four runs; decode ~700-850 frames/s), not on MJPEG (10-15 %
  with one, 12-16 % with two, of 2,350-3,250 frames/s) and not on the uncompressed
  AVI, whose decode is a memory copy (~25,000 frames/s: 2 %; 20 % would need 5,000 frames/s end to end, 0.2 ms per frame
  for everything).  The background model reads 200 frames spread over the video;
  on a 500-frame compressed file that decodes every frame once more (short skips
  forward decode through rather than seek, ptv.io), about 0.5 s on FFV1.
- Peak memory of long videos (one process): met.  393 MB at 2,000 frames and 460 MB
  at 20,000 (December 2026), +67 MB against 79 MB of result tables (tracks and
  cells as returned; 400,000 tracer positions); before, in the same session, 392
  and 701 MB (+308 MB).  What grows now: the chunks' feature tables, held until the
  cells are known (~60 MB at 20,000 frames, a third of them on cells and dropped
  then), and the tracks (gathered once from them, once linked) with their co-moving
  columns.  What grew before were whole-table copies: the concatenated features and
  link's copy, the co-moving frame's sort, copy and sort back, the analyses'
  ``dropna``, the flow map's histograms.  With two processes at 20,000 frames: 474 MB
  in the parent, 242 MB in the largest worker (its pages shared with the parent
  counted), 799 against 484 frames/s.  Again after the compiled linker: 405 and 461 MB
  (+57 MB) with one process; with two at 20,000 frames 489 MB in the parent, 243 MB in
  the largest worker, 908 against 536 frames/s.

Why 5.12x became 3.1-3.2x (23 December, "perf" helper; the machine loaded 10-13 on its 2
cores, so CPU time, each version in its own process on the same 500-frame file, taking
turns with trackpy.batch + link in the same run): not the machine and not trackpy, but
ptv itself, which takes 1.8-1.9x the CPU time of December 13's ac4e54a (the 5.12x
commit):

    version                        CPU s   trackpy / ptv      (second run, later)
    ac4e54a (13 Dec, 5.12x quiet)   1.62      6.24x            1.68   6.63x
    af56ec9 (end of 18 Dec)         2.75      (same load, trackpy not rerun)
    0cbc7e1 (23 Dec, main)          2.90      3.49x            3.03   3.67x
    h/perf (this session)           3.16      3.21x            2.90   3.83x
    trackpy.batch + link           10.13                      11.12

(CPU time of ``ptv.analyze_video`` / ``trackpy.batch + link`` on the same file, each in
its own process, best of 2 rounds x 2 runs; h/perf and main within the noise of this
machine: locate_block alone 1.04x, ``bench_detect.py --versus``).  Such a comparison:
``--versus DIR`` (repeatable) adds DIR's ptv, one process, to the table; three runs of it
against main at load 8-12 gave this tree 0.79x, 0.77x and 0.99x main's CPU frames/s (150,
300, 200 frames, one or two repeats), the last with this tree also as its own
``--versus`` row at 0.95x of itself: on this machine the spread of one comparison is
about 20 %, and h/perf against main is not told apart by it.
(on this loaded machine trackpy loses more than ptv: 6.24x here for the code that gave
5.12x on a quiet one).  Where the time went, cProfile with CPU time over one run of the
500 frames (s; the profiler adds ~1 s to both):

    stage                                        ac4e54a  0cbc7e1  what grew
    tracer detection (locate_block)                0.74     1.28   local mean without cells/walls
                                                                   (_filtered_excluding 0.46 against
                                                                   _filtered_int 0.17: float Anscombe
                                                                   path, 3 box means) and the fit
                                                                   kernel 0.18 -> 0.36 (Poisson model
                                                                   from the photon-transfer fit)
    cell detection (detect_cells_block)            1.07     1.49   _faint_cells 0.49 (18 Dec)
    stage set-up (background, walls, PTC)          0.17     0.41   frame_gains 0.12 (18 Dec)
    exclusion masks for the tracers                 -       0.22   (23 Dec)
    co-moving view (Fig. 1a data)                   -       0.14   (18 Dec)
    cell tracks, analyses                          0.23     0.28
    total                                          3.00     4.64

So most of it came with the issue-14/15 features of 18 December (faint cells, the
photon-transfer noise model and the Poisson path it selects, the view), the rest with the
exclusions of 23 December; no single regression.  Winning 5x back needs ptv ~1.6x faster
again; what this session did: the fit kernel's final pass (the covariance and
chi-square now from each fit's last step), the split's first chi-square pass, the
exclusion masks by a look-up table (np.isin: 2x).  Left (other helpers' files today):
_faint_cells' coarse look (a 2.5 px Gaussian over the whole frame per frame), the
excluded local mean (the plain box mean is needed only where under a quarter of the box
is left), the Anscombe path's float copies.

    python benchmarks/bench_pipeline.py [--frames 500] [--repeats 2] [--long | --long-only [--heap]]
                                        [--versus DIR ...]
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

CHILD = r"""
import json, resource, sys, time, warnings
import cv2
cv2.setNumThreads(1)
import numpy as np
import ptv
mode, path, n_par = sys.argv[1], sys.argv[2], int(sys.argv[3])
video = ptv.open_video(path)
if mode == "ptvmem":  # the Python heap's peak too (numpy reports its buffers to tracemalloc)
    import tracemalloc
    tracemalloc.start()
    mode = "ptv"
    warm = False
else:
    warm = True
if mode == "ptv" and warm:  # imports, numba caches, OpenCV's first calls: as trackpy's warm-up below
    ptv.analyze_video(video[:100])
if mode == "trackpy":
    import trackpy as tp
    tp.quiet()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        tp.locate(video[0], 5, invert=True, minmass=25, engine="numba")  # numba compilation
def cpu(who):
    r = resource.getrusage(who)
    return r.ru_utime + r.ru_stime
t, c = time.perf_counter(), cpu(resource.RUSAGE_SELF) + cpu(resource.RUSAGE_CHILDREN)
extra = {}
if mode == "decode":
    for _, block in video.iter_chunks(64):
        pass
elif mode == "ptv":
    result = ptv.analyze_video(video, processes=n_par)
    extra = {"tracks": result.summary["n_tracks"], "features": result.summary["n_features"]}
    if not warm:
        extra["heap_mb"] = tracemalloc.get_traced_memory()[1] / 2**20
else:
    from trackpy.linking.utils import SubnetOversizeException
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        f = tp.batch(video, 5, invert=True, minmass=25, engine="numba", processes=n_par)
        try:
            tr = tp.link(f, 6, memory=3)
        except SubnetOversizeException:
            tr = tp.link(f, 6, memory=3, adaptive_stop=0.5)
            extra["adaptive"] = True
    extra.update(tracks=int(tr.particle.nunique()), features=len(f))
# CPU time of this process and of its worker processes (reaped by then: trackpy's pool
# and ptv's are shut down before they return)
dt, dc = time.perf_counter() - t, cpu(resource.RUSAGE_SELF) + cpu(resource.RUSAGE_CHILDREN) - c
if mode == "ptv":  # the result tables as returned (what a long video's memory may grow by)
    extra["tables_mb"] = sum(float(df.memory_usage(deep=True).sum()) for df in (result.tracks, result.cells)) / 2**20
print(json.dumps({"fps": len(video) / dt, "cpu_fps": len(video) / dc,
                  "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "child_rss_mb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024, **extra}))
"""


def measure(mode, path, n_par=1, root=None):
    """One child run of this tree's ``ptv``, or with ``root`` of the ``ptv`` package in that
    directory (first on the path; the child runs in a directory without a package, since
    ``python -c`` imports from its current directory first)."""
    tree = Path(__file__).resolve().parents[1]
    env = dict(os.environ, PYTHONPATH=str(root if root is not None else tree))
    out = subprocess.run([sys.executable, "-c", CHILD, mode, str(path), str(n_par)], capture_output=True, text=True,
                         env=env, cwd=tempfile.gettempdir())
    if out.returncode:
        raise RuntimeError(out.stderr[-2000:])
    return json.loads(out.stdout.strip().splitlines()[-1])


def best_of(runs, repeats):
    """Run every (label, mode, path, n_par) ``repeats`` times, taking turns; keep each one's fastest."""
    best = {}
    for _ in range(repeats):
        for label, mode, path, n_par, *root in runs:
            r = measure(mode, path, n_par, *root)
            old = best.get(label)
            if old is None:
                best[label] = r
            else:  # fastest wall clock and fastest CPU time, each over the repeats
                best[label] = {**r, "fps": max(r["fps"], old["fps"]), "cpu_fps": max(r["cpu_fps"], old["cpu_fps"]),
                               "rss_mb": max(r["rss_mb"], old["rss_mb"])}
    return best


def reencode(src, dst, fourcc):
    """``src`` re-encoded by OpenCV/FFmpeg with ``fourcc``, its sidecar copied."""
    import cv2

    from ptv.io import open_video, write_sidecar

    video = open_video(src)
    h, w = video.frame_shape
    writer = cv2.VideoWriter(str(dst), cv2.CAP_FFMPEG, cv2.VideoWriter_fourcc(*fourcc), 25.0, (w, h), False)
    if not writer.isOpened():
        return None
    for _, block in video.iter_chunks(64):
        for frame in block:
            writer.write(frame)
    writer.release()
    write_sidecar(dst, video.acquisition)
    return dst


def long_runs(path, tmp, *, heap=False):
    """ptv's peak memory on 2,000 and 20,000 frames (``path``'s frames repeated), printed."""
    from ptv.io import open_video, write_avi, write_sidecar

    video = open_video(path)
    frames = [video[i] for i in range(len(video))]

    def cycle(n):
        for i in range(n):
            yield frames[i % len(frames)]

    print()
    rows = {}
    for n in (2000, 20000):
        long = tmp / f"long{n}.avi"
        write_avi(long, cycle(n), fps=video.fps)
        write_sidecar(long, video.acquisition)
        r = rows[n] = measure("ptvmem" if heap else "ptv", long)
        two = measure("ptv", long, 2) if n == 20000 and not heap else None
        long.unlink()
        traced = f", peak Python heap {r['heap_mb']:.0f} MB (tracemalloc)" if heap else ""
        print(f"ptv on {n:>6} frames: {r['fps']:,.1f} frames/s, peak RSS {r['rss_mb']:.0f} MB{traced}, "
              f"{r['features']} features, {r['tracks']} tracks, result tables {r['tables_mb']:.0f} MB")
        if two is not None:
            print(f"  with 2 processes: {two['fps']:,.1f} frames/s, peak RSS {two['rss_mb']:.0f} MB, "
                  f"the largest worker's {two['child_rss_mb']:.0f} MB (pages shared with the parent counted)")
    grown = rows[20000]["rss_mb"] - rows[2000]["rss_mb"]
    allowed = 1.1 * rows[20000]["tables_mb"]
    print(f"peak RSS grew {grown:.0f} MB from 2,000 to 20,000 frames; the result tables at 20,000 "
          f"frames are {rows[20000]['tables_mb']:.0f} MB (goal: growth <= tables + 10 % = {allowed:.0f} MB: "
          f"{'met' if grown <= allowed else 'NOT met'})")


def main():
    from ptv.synth import make_scene, write_synthetic

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=500)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--long", action="store_true", help="also the 2,000 and 20,000-frame memory runs")
    ap.add_argument("--long-only", action="store_true", help="only the --long memory runs (no speed comparison)")
    ap.add_argument("--heap", action="store_true", help="with --long: trace the Python heap (several times slower)")
    ap.add_argument("--versus", metavar="DIR", action="append", default=[],
                    help="also ptv.analyze_video (1 process, raw AVI) of the ptv package in DIR (an older copy: "
                         "git archive <commit> | tar -x -C DIR), taking turns with the others; may be repeated")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        path = tmp / "scene.avi"
        write_synthetic(path, make_scene("croissant", frame_shape=(80, 1024), tracers_in_view=30), args.frames, seed=5)
        if args.long_only:
            long_runs(path, tmp, heap=args.heap)
            return
        files = {"raw AVI": path, "FFV1 MKV": reencode(path, tmp / "scene_ffv1.mkv", "FFV1"),
                 "MJPEG AVI": reencode(path, tmp / "scene_mjpg.avi", "MJPG")}
        runs = [("trackpy", "trackpy", path, 1), ("trackpy 2", "trackpy", path, 2)]
        for name, p in files.items():
            if p is not None:
                runs += [(f"decode {name}", "decode", p, 1), (f"ptv {name}", "ptv", p, 1),
                         (f"ptv2 {name}", "ptv", p, 2)]
        for d in args.versus:
            runs.append((f"ptv {d}", "ptv", path, 1, Path(d).resolve()))
        rows = best_of(runs, args.repeats)
        print(f"{args.frames} frames of 80 x 1024, ~30 tracers in view, best of {args.repeats}\n")
        print("CPU f/s: frames per second of CPU time, the workers' included; peak RSS: the main process "
              "(the largest worker's)\n")
        print(f"{'run':<56}{'frames/s':>10}{'CPU f/s':>10}{'tracks':>8}{'peak RSS MB':>16}")
        labels = {"trackpy": "trackpy.batch + link, 1 process (raw AVI)",
                  "trackpy 2": "trackpy.batch + link, 2 processes (raw AVI)"}
        labels.update({f"ptv {d}": f"ptv.analyze_video, 1 process, raw AVI, {d}"[:55] for d in args.versus})
        for label, r in rows.items():
            name = labels.get(label, label.replace("ptv2 ", "ptv.analyze_video, 2 processes, ")
                              .replace("ptv ", "ptv.analyze_video, 1 process, ").replace("decode ", "bare decode, "))
            if r.get("adaptive"):
                name += " [adaptive]"
            rss = f"{r['rss_mb']:.0f}" + (f" ({r['child_rss_mb']:.0f})" if r["child_rss_mb"] > 50 else "")
            print(f"{name:<56}{r['fps']:>10,.1f}{r['cpu_fps']:>10,.1f}{r.get('tracks', ''):>8}{rss:>16}")
        tp1, tp2 = rows["trackpy"], rows["trackpy 2"]
        ptv1, ptv2 = rows["ptv raw AVI"], rows["ptv2 raw AVI"]
        print()
        print(f"ptv / trackpy, 1 process each:     {ptv1['fps'] / tp1['fps']:.2f}x wall, "
              f"{ptv1['cpu_fps'] / tp1['cpu_fps']:.2f}x CPU   (goal 5x)")
        print(f"ptv / trackpy, 2 processes each:   {ptv2['fps'] / tp2['fps']:.2f}x wall, "
              f"{ptv2['cpu_fps'] / tp2['cpu_fps']:.2f}x CPU")
        print(f"ptv 2 processes / trackpy 1:       {ptv2['fps'] / tp1['fps']:.2f}x wall (each tool's default here)")
        for d in args.versus:
            o = rows[f"ptv {d}"]
            print(f"{d}: ptv / trackpy, 1 process each: {o['fps'] / tp1['fps']:.2f}x wall, "
                  f"{o['cpu_fps'] / tp1['cpu_fps']:.2f}x CPU; this tree / it: {ptv1['cpu_fps'] / o['cpu_fps']:.2f}x CPU")
        for name in files:
            if f"ptv {name}" not in rows:
                print(f"{name}: OpenCV could not write it here")
                continue
            d = rows[f"decode {name}"]
            for k, label in (("ptv", "1 process"), ("ptv2", "2 processes")):
                p = rows[f"{k} {name}"]
                print(f"{name:<10} ptv ({label:<11}) / decode: {100 * p['fps'] / d['fps']:5.1f} % wall, "
                      f"{100 * p['cpu_fps'] / d['cpu_fps']:5.1f} % CPU   (goal 20 %)")
        if args.long:
            long_runs(path, tmp, heap=args.heap)


if __name__ == "__main__":
    main()
