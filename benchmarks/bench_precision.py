"""Link precision on footage ptv was not made for (issue 15): each case with the precision
fixes off and on, side by side in one run, and what the wrong links are.

Run:  python benchmarks/bench_precision.py --bench robustness --cases tracers-rings,cells-halo [--frames N]
      python benchmarks/bench_precision.py --bench foreign --cases base,d6-T25 [--frames N]

Each video is rendered and written once (``bench_robustness``'s pair scene with the case's
look, or ``bench_foreign``'s independent renderer), then analysed twice with
``ptv.analyze_video(processes=1)``: "off", with the two fixes of this file's day
disabled (``ptv.detect._rings._ring_fragments``: the points of a small defocus ring;
``ptv.track._wall_movers``: tracks along a wall at their cell's speed), and "on", the
code as it is.  Per run: the bench's own in-focus recall, link recall and precision
(its ``score``), then the found links that are wrong, by kind: with a false position
(no truth tracer within 1 px), an id switch (two true positions of different
tracers), a skip (the same tracer, but a position of it between the two lies in
another track); and the false positions, by distance to the nearest truth tracer
(1-2 px: a tracer fitted 1-2 px off, or one detection between two; 2-7 px: a ring
point or another object's part; beyond) and that tracer's |z|.
"""

import argparse
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import ptv  # noqa: E402
from ptv.track._accuracy import _links  # noqa: E402


def _fixes(on):
    """Switch the precision fixes on or off (module attributes the pipeline looks up)."""
    import ptv.detect._locate_block as lb
    import ptv.detect._locate_frame as lf
    import ptv.track._wall_movers as wm

    if not hasattr(_fixes, "orig"):
        _fixes.orig = (lf._ring_fragments, lb._drop_ring_fragments, wm.wall_mover_rows)
    rf, drop, movers = _fixes.orig
    lf._ring_fragments = rf if on else (lambda p, d, img=None: np.zeros(len(p.cy), bool))
    lb._drop_ring_fragments = drop if on else (lambda p, d, img=None: None)
    wm.wall_mover_rows = movers if on else (lambda tracks, walls, **kw: (np.zeros(len(tracks), bool), 0))


def _kinds(tracks, truth, memory=3):
    """Wrong links by kind and the false positions by distance and |z| of the nearest tracer."""
    tr = tracks.reset_index(drop=True)
    tid = -1 - np.arange(len(tr))
    dist = np.full(len(tr), np.inf)
    zn = np.full(len(tr), np.nan)
    by = {int(f): g for f, g in truth.groupby("frame")}
    for f, g in tr.groupby("frame"):
        t = by.get(int(f))
        if t is None or not len(t):
            continue
        d, j = cKDTree(t[["x", "y"]].to_numpy()).query(g[["x", "y"]].to_numpy())
        pos = tr.index.get_indexer(g.index)
        dist[pos], zn[pos] = d, t["z_um"].to_numpy()[j]
        ok = d <= 1.0
        tid[pos[ok]] = t["particle"].to_numpy()[j[ok]]
    fr = tr["frame"].to_numpy()
    a, b = _links(fr, tr["particle"].to_numpy(), memory)
    at, bt = _links(fr, tid, memory)
    true = set(zip(at.tolist(), bt.tolist()))
    hit = np.array([(x, y) in true for x, y in zip(a.tolist(), b.tolist())], bool)
    false_pos = (tid[a] < 0) | (tid[b] < 0)
    switch = ~false_pos & (tid[a] != tid[b])
    fp = tid < 0
    return {"wrong": int((~hit).sum()), "w_false": int(false_pos.sum()), "w_switch": int(switch.sum()),
            "w_skip": int((~hit & ~false_pos & ~switch).sum()), "n_false": int(fp.sum()),
            "f_1_2": int((fp & (dist <= 2)).sum()), "f_2_7": int((fp & (dist > 2) & (dist <= 7)).sum()),
            "f_far": int((fp & (dist > 7)).sum()), "f_defocus": int((fp & (np.abs(zn) >= 1)).sum())}


def _robustness_cases(names, n_frames, workdir):
    import bench_robustness as B

    _, tt, sil, videos = B.pair_looks(names, n_frames, workdir)
    for (name, look, container, _), path in videos:

        def run(path=path, look=look, compressed=container in ("mjpeg", "h264")):
            video = ptv.open_video(path, fps=look.fps, um_per_px=look.um_per_px,
                                   channel_width_um=look.channel_width_um, channel_depth_um=look.channel_depth_um)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                res = ptv.analyze_video(video, processes=1)
            r = B.score(res, video, look, tt, sil, compressed)
            return r, res.tracks, tt
        yield name, run


def _foreign_cases(names, n_frames, workdir):
    import bench_foreign as B

    for name in names:
        scene, truth, path, compressed = B.written_case(name, n_frames, workdir)

        def run(path=path, scene=scene, truth=truth, compressed=compressed):
            video = ptv.open_video(path, fps=scene.fps, um_per_px=scene.um_per_px)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                res = ptv.analyze_video(video, processes=1)
            r = B.score(res, scene, truth, compressed, False)
            return r, res.tracks, truth["tracers"]
        yield name, run


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bench", choices=("robustness", "foreign"), required=True)
    ap.add_argument("--cases", required=True, help="comma-separated case names of that bench")
    ap.add_argument("--frames", type=int, default=None, help="frames per video (default the bench's 540)")
    args = ap.parse_args(argv)
    names = args.cases.split(",")
    print(f"bench_precision: {args.bench} cases, fixes off / on, {args.frames or 540} frames")
    print(f"{'case':20s} {'fixes':>5s} {'recall':>6s} {'lrec':>6s} {'lprec':>6s} | {'wrong':>5s} {'w_fpos':>6s} "
          f"{'w_swap':>6s} {'w_skip':>6s} | {'false':>5s} {'1-2px':>5s} {'2-7px':>5s} {'>7px':>5s} {'|z|>1':>5s} "
          f"{'t_s':>5s}")
    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="bench_precision.") as tmp:
        gen = (_robustness_cases(names, args.frames or 540, Path(tmp)) if args.bench == "robustness"
               else _foreign_cases(names, args.frames, Path(tmp)))
        for name, run in gen:
            for on in (False, True):
                _fixes(on)
                t0 = time.perf_counter()
                r, tracks, truth = run()
                dt = time.perf_counter() - t0
                k = _kinds(tracks, truth)
                print(f"{name:20s} {'on' if on else 'off':>5s} {r['recall']:6.3f} {r['link_recall']:6.3f} "
                      f"{r['precision']:6.3f} | {k['wrong']:5d} {k['w_false']:6d} {k['w_switch']:6d} "
                      f"{k['w_skip']:6d} | {k['n_false']:5d} {k['f_1_2']:5d} {k['f_2_7']:5d} {k['f_far']:5d} "
                      f"{k['f_defocus']:5d} {dt:5.0f}", flush=True)
    _fixes(True)
    print(f"total {time.perf_counter() - t_start:.0f} s")


if __name__ == "__main__":
    main()
