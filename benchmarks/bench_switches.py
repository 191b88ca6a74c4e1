"""Id switches of the tracer linker on footage with a crowded vortex (issue 15), by cause.

Run:  python benchmarks/bench_switches.py --cases base,fluorescence,enter [--frames N] [--cache DIR] [--margin M]
      python benchmarks/bench_switches.py --bench robustness --cases tracers-rings,baseline

Each case (``bench_foreign``'s independent renderer, or ``bench_robustness``'s pair scene)
is rendered and analysed once with ``ptv.analyze_video(processes=1)``, recording what the
pipeline hands to ``ptv.track.link_arrays`` (the detections off the cells, the search
range, the cells' motion for the first-step prior).  That input is then linked twice, side
by side: as the pipeline links it ("off") and with the ambiguity rule
``ptv.track._link.AMBIGUITY = M`` (off by default; ``--margin``, px^2), and each is scored
against the truth the way the benches score it (every position given the id of the truth
tracer within 1 px; tracks of 10 or more positions; the static tracks and the wall movers
the pipeline dropped dropped again; the "bench" row is the bench's own score of the
recorded run, which "off" reproduces).

Per case and linker: in-focus recall (bench_foreign's; NaN for bench_robustness), link
recall and precision, and the wrong links by kind: to a false position (no tracer within
1 px), an id switch (two positions of different tracers), a skip (the same tracer, a
position of it between the two in another track).  The switches are then classified:
frame-to-frame (one frame apart) or across missed frames (memory); whether the track's own
tracer was detected in that frame at all ("absent"); the two tracers' true separation and
relative speed then; and whether the track's prediction (its last step) lay nearer its
tracer's true position than the detection it took ("p_near").

Measured on 24 December 2026 (h/linker on main 95758b5, 540 frames, the recorded input of
one run per case, ``--cache``; 149 s with the six cases cached):

    case                 linker recall   lrec  lprec  links | wrong  fpos  swap  skip |   f2f   mem absent p_near   sep  <2px    dv
    base                    off  0.982  0.993  0.991  17349 |   162    29   107    26 |    91    16   0.22   0.29  1.68  0.80  0.06
    base                    M=1  0.971  0.997  0.995  17191 |    82    14    62     6 |    50    12   0.15   0.26  1.43  0.89  0.11
    fluorescence            off  0.964  0.986  0.953  21929 |  1040   853   176    11 |   166    10   0.26   0.29  1.70  0.89  0.05
    fluorescence            M=1  0.948  0.990  0.961  21644 |   838   710   128     0 |   124     4   0.30   0.17  1.64  0.90  0.04
    bright16+faint+vign     off  0.982  0.983  0.969  18483 |   580   428   117    35 |   100    17   0.26   0.38  1.63  0.91  0.08
    bright16+faint+vign     M=1  0.964  0.987  0.974  18217 |   481   403    77     1 |    62    15   0.22   0.23  1.42  0.94  0.11
    enter                   off  0.953  0.986  0.972  15736 |   444   252   191     1 |   176    15   0.25   0.18  1.73  0.85  0.06
    enter                   M=1  0.948  0.989  0.977  15642 |   352   168   184     0 |   175     9   0.25   0.16  1.73  0.89  0.06
    train-3                 off  0.974  0.985  0.974  20947 |   536   268   253    15 |   238    15   0.16   0.10  1.69  0.83  0.04
    train-3                 M=1  0.965  0.990  0.982  20759 |   382   171   210     1 |   202     8   0.10   0.05  1.65  0.93  0.03
    100x-0.15um             off  0.974  0.992  0.980  18578 |   372   333    30     9 |    22     8   0.10   0.53  1.74  0.73  0.17
    100x-0.15um             M=1  0.968  0.994  0.984  18448 |   303   276    25     2 |    20     5   0.12   0.44  1.74  0.76  0.16

What the wrong links are.  Switches are frame-to-frame links (73-94 %), not the gap
closing of ``memory``: two trapped tracers running side by side, 1.6-1.7 px apart (73-91 %
under 2 px), at 0.04-0.17 px/frame relative to each other, where the detector gives one
spot between the two (on base 104 of the 107 switches have a position within 1.5 px of a
second tracer; 444 links have such a position, 30 % of them wrong): which tracer's truth
that spot is nearest decides the score, and the track's prediction is no better a guide
(nearer its own tracer in 10-53 % of the switches).  In fluorescence, bright16+faint+vign,
enter and 100x most wrong links are false positions instead: fluorescence's 853 mostly
tracks 1.7-2.5 px inside the walls moving with the cells (``ptv.track._wall_movers``'s band
now 0.6 um: bench_foreign 0.953 -> 0.966), the others' positions 1-1.5 px off a tracer in
otherwise accurate tracks (100x: tracks within 0.05 px of their tracer but for 1-5 % such
spots; bright16+faint+vign: defocused tracers fitted 0.5 px off on average).  The
ambiguity rule leaves the spots in doubt out and goes on by memory: link precision up
0.004-0.008 (train-3 and 100x then meet 0.98), in-focus recall down 0.005-0.018 (enter and
fluorescence then miss 0.95): the spots left out are within 1 px of both tracers, found
positions of each.  A linker cannot tell which tracer a spot between two is; the detector
can (a split of close pairs), so the rule stays off.  Dropping single positions that jump
off their track and back (a residual from the chord of their neighbours above 6 x the
track's median and 0.5 px, tried on the same input) trades the same way: base 0.982 /
0.991 -> 0.976 / 0.993, train-3 0.974 / 0.974 -> 0.967 / 0.978.
"""

import argparse
import dataclasses
import pickle
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "benchmarks"))

import ptv  # noqa: E402
import ptv.track  # noqa: E402
from ptv.track import _link  # noqa: E402
from ptv.track._accuracy import _links  # noqa: E402
from ptv.track._stuck import stuck_rows  # noqa: E402

MIN_TRACK_LENGTH = 10  # the pipeline's default
MEMORY = 3


def _capture_run(video_path, fps, um_per_px, **open_kw):
    """analyze_video with link_arrays' input and the dropped rows recorded."""
    import ptv.pipeline as pl

    rec = {}
    real_link, real_prior = ptv.track.link_arrays, pl._cell_prior

    def link_arrays(frames, coords, search_range, **kw):
        rec.update(frames=frames.copy(), coords=coords.copy(), search_range=float(search_range),
                   memory=int(kw.get("memory", 3)))
        return real_link(frames, coords, search_range, **kw)

    def cell_prior(motion):
        rec["motion"] = motion.copy()
        return real_prior(motion)

    ptv.track.link_arrays, pl._cell_prior = link_arrays, cell_prior
    try:
        video = ptv.open_video(video_path, fps=fps, um_per_px=um_per_px, **open_kw)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = ptv.analyze_video(video, processes=1)
    finally:
        ptv.track.link_arrays, pl._cell_prior = real_link, real_prior
    rec["final_keys"] = _keys(res.tracks["frame"].to_numpy(), res.tracks[["x", "y"]].to_numpy(float))
    rec["final_ids"] = res.tracks["particle"].to_numpy()
    return rec, res


def _keys(frames, coords):
    return set(zip(np.asarray(frames).astype(int).tolist(), np.round(coords[:, 0], 6).tolist(),
                   np.round(coords[:, 1], 6).tolist()))


def capture_foreign(name, n_frames, workdir):
    import bench_foreign as B

    scene, truth, path, compressed = B.written_case(name, n_frames, workdir)
    rec, res = _capture_run(path, scene.fps, scene.um_per_px)
    r = B.score(res, scene, truth, compressed, False)
    rec.update(truth=truth["tracers"][["frame", "particle", "x", "y"]].copy(), bench=r,
               want=foreign_want(scene, truth["tracers"]))
    return rec


def foreign_want(scene, t):
    """bench_foreign's in-focus recall denominator: a bool per truth row (unmirrored cases)."""
    import bench_foreign as B

    top, bot = dataclasses.replace(scene, tilt_deg=0.0).walls_px
    want = np.zeros(len(t), bool)
    for f, idx in t.groupby("frame").indices.items():
        tt = t.iloc[idx]
        x, y = tt["x"].to_numpy(), tt["y"].to_numpy()
        xs, ys = tt["x_scene"].to_numpy(), tt["y_scene"].to_numpy()
        w = tt["visible"].to_numpy() & (np.abs(tt["z_um"].to_numpy()) < 1.0)
        w &= (x >= 3) & (x <= scene.cols - 4) & (y >= 3) & (y <= scene.rows - 4)
        w &= np.minimum(ys - top, bot - ys) >= 1.0 / scene.um_per_px
        w &= B._away_from_cells(scene, int(f), xs, False, 1.0 / scene.um_per_px)
        want[idx] = w
    return want


def capture_robustness(names, n_frames, workdir):
    import bench_robustness as B

    _, tt, sil, videos = B.pair_looks(names, n_frames, workdir)
    for (name, look, container, _), path in videos:
        rec, res = _capture_run(path, look.fps, look.um_per_px, channel_width_um=look.channel_width_um,
                                channel_depth_um=look.channel_depth_um)
        video = ptv.open_video(path, fps=look.fps, um_per_px=look.um_per_px)
        r = B.score(res, video, look, tt, sil, container in ("mjpeg", "h264"))
        rec.update(truth=tt[["frame", "particle", "x", "y"]].copy(), bench=r)
        yield name, rec


def relink(rec, *, ambiguity="default"):
    """Link the recorded input again: the ids, with the linker's module options set."""
    prior = ptv.pipeline._cell_prior(rec["motion"]) if "motion" in rec else None
    old = _link.AMBIGUITY
    if ambiguity != "default":
        _link.AMBIGUITY = ambiguity
    try:
        t0 = time.perf_counter()
        ids = _link.link_arrays(rec["frames"], rec["coords"], rec["search_range"], memory=rec["memory"],
                                prior=prior)
        dt = time.perf_counter() - t0
    finally:
        _link.AMBIGUITY = old
    return ids, dt


def tracks_of(rec, ids):
    """The pipeline's tracks from link ids: long enough, static and wall-mover rows dropped."""
    fr, xy = rec["frames"], rec["coords"]
    long = np.bincount(ids)[ids] >= MIN_TRACK_LENGTH
    t = pd.DataFrame({"frame": fr[long], "x": xy[long, 0], "y": xy[long, 1], "particle": ids[long]})
    gone, _ = stuck_rows(t)
    t = t[~gone].reset_index(drop=True)
    # rows the real run dropped after linking (wall movers) and that are not in its output
    keys = list(zip(t["frame"].astype(int).tolist(), np.round(t["x"], 6).tolist(), np.round(t["y"], 6).tolist()))
    return t, keys


def true_ids(tracks, truth):
    """Id of the truth tracer within 1 px of each position (-1 - row where none)."""
    tid = -1 - np.arange(len(tracks))
    by = {int(f): g for f, g in truth.groupby("frame")}
    for f, g in tracks.groupby("frame"):
        t = by.get(int(f))
        if t is None or not len(t):
            continue
        d, j = cKDTree(t[["x", "y"]].to_numpy()).query(g[["x", "y"]].to_numpy(), distance_upper_bound=1.0)
        ok = np.isfinite(d)
        pos = tracks.index.get_indexer(g.index)
        tid[pos[ok]] = t["particle"].to_numpy()[j[ok]]
    return tid


def infocus_recall(rec, t):
    """Share of the wanted truth positions (bench_foreign's in-focus tracers) with a track
    position within 1 px in the same frame; NaN without the truth's mask."""
    want = rec.get("want")
    if want is None:
        return float("nan")
    tw = rec["truth"][want]
    pts = {int(f): g[["x", "y"]].to_numpy() for f, g in t.groupby("frame")}
    hit = 0
    for f, g in tw.groupby("frame"):
        p = pts.get(int(f))
        if p is not None and len(p):
            d, _ = cKDTree(p).query(g[["x", "y"]].to_numpy(), distance_upper_bound=1.0)
            hit += int(np.isfinite(d).sum())
    return hit / max(len(tw), 1)


def classify(rec, ids, wall_keys):
    """Link recall and precision, the wrong links by kind and the switches by cause."""
    t, keys = tracks_of(rec, ids)
    if wall_keys:
        keep = np.array([k not in wall_keys for k in keys], bool)
        t = t[keep].reset_index(drop=True)
    truth = rec["truth"]
    tid = true_ids(t, truth)
    fr = t["frame"].to_numpy()
    a, b = _links(fr, t["particle"].to_numpy(), MEMORY)
    at, bt = _links(fr, tid, MEMORY)
    true = set(zip(at.tolist(), bt.tolist()))
    hit = np.array([(x, y) in true for x, y in zip(a.tolist(), b.tolist())], bool)
    fpos = (tid[a] < 0) | (tid[b] < 0)
    sw = ~fpos & (tid[a] != tid[b])
    out = {"recall": infocus_recall(rec, t), "lrec": hit.sum() / max(len(at), 1), "lprec": hit.sum() / max(len(a), 1), "n_links": len(a),
           "wrong": int((~hit).sum()), "w_fpos": int(fpos.sum()), "w_switch": int(sw.sum()),
           "w_skip": int((~hit & ~fpos & ~sw).sum())}
    # the switches: where and why
    tpos = {(int(f), int(p)): (x, y) for f, p, x, y in truth[["frame", "particle", "x", "y"]].itertuples(index=False)}
    det = {int(f): g for f, g in pd.DataFrame({"frame": rec["frames"], "x": rec["coords"][:, 0],
                                               "y": rec["coords"][:, 1]}).groupby("frame")}
    xy = t[["x", "y"]].to_numpy()
    pid = t["particle"].to_numpy()
    order = np.lexsort((fr, pid))
    prev_of = {}
    for k in range(1, len(order)):
        if pid[order[k]] == pid[order[k - 1]]:
            prev_of[order[k]] = order[k - 1]
    rows = []
    for i, j in zip(a[sw], b[sw]):
        A, Bt, fa, fb = int(tid[i]), int(tid[j]), int(fr[i]), int(fr[j])
        gap = fb - fa
        pa, pb = tpos.get((fb, A)), tpos.get((fb, Bt))
        if pa is None or pb is None:
            continue
        sep = float(np.hypot(pa[0] - pb[0], pa[1] - pb[1]))
        va = np.subtract(tpos.get((fb, A)), tpos.get((fb - 1, A), pa))
        vb = np.subtract(tpos.get((fb, Bt)), tpos.get((fb - 1, Bt), pb))
        dv = float(np.hypot(*(va - vb)))
        # was A detected in frame fb (a detection within 1 px of its true position)?
        d = det.get(fb)
        present = d is not None and bool(np.any(np.hypot(d["x"] - pa[0], d["y"] - pa[1]) <= 1.0))
        # the prediction: the track's velocity from its last two positions before i
        k = prev_of.get(i)
        v = (xy[i] - xy[k]) / max(fr[i] - fr[k], 1) if k is not None else np.zeros(2)
        pred = xy[i] + gap * v
        nearer = float(np.hypot(*(pred - pa))) < float(np.hypot(*(pred - xy[j])))
        rows.append({"gap": gap, "sep": sep, "dv": dv, "present": present, "nearer": nearer,
                     "miss_true": float(np.hypot(*(pred - pa))), "miss_taken": float(np.hypot(*(pred - xy[j])))})
    sw = pd.DataFrame(rows, columns=["gap", "sep", "dv", "present", "nearer", "miss_true", "miss_taken"])
    out["sw"] = sw
    return out


def fmt(name, linker, r, dt):
    s = r["sw"]
    n = max(len(s), 1)
    f2f = (s["gap"] == 1).sum()
    return (f"{name:20s} {linker:>6s} {r['recall']:6.3f} {r['lrec']:6.3f} {r['lprec']:6.3f} {r['n_links']:6d} | {r['wrong']:5d} "
            f"{r['w_fpos']:5d} {r['w_switch']:5d} {r['w_skip']:5d} | {f2f:5d} {len(s) - f2f:5d} "
            f"{(~s['present']).sum() / n:6.2f} {(s['present'] & s['nearer']).sum() / n:6.2f} "
            f"{s['sep'].median() if len(s) else np.nan:5.2f} {(s['sep'] < 2).sum() / n:5.2f} "
            f"{s['dv'].median() if len(s) else np.nan:5.2f} {dt * 1e3:7.0f}")


HEADER = (f"{'case':20s} {'linker':>6s} {'recall':>6s} {'lrec':>6s} {'lprec':>6s} {'links':>6s} | {'wrong':>5s} {'fpos':>5s} "
          f"{'swap':>5s} {'skip':>5s} | {'f2f':>5s} {'mem':>5s} {'absent':>6s} {'p_near':>6s} {'sep':>5s} "
          f"{'<2px':>5s} {'dv':>5s} {'ms':>7s}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bench", choices=("foreign", "robustness"), default="foreign")
    ap.add_argument("--cases", required=True)
    ap.add_argument("--frames", type=int, default=None)
    ap.add_argument("--cache", type=Path, default=None, help="keep (or reuse) the recorded linker input here")
    ap.add_argument("--margin", type=float, default=1.0, help="ptv.track._link.AMBIGUITY for the second row (px^2)")
    args = ap.parse_args(argv)
    names = args.cases.split(",")
    print(f"bench_switches: {args.bench} cases, {args.frames or 540} frames; the linker as the pipeline runs it "
          f"(off) and with ptv.track._link.AMBIGUITY = {args.margin:g} px^2, on the same recorded input")
    print("swap: id switches; f2f / mem: of them one frame apart / across missed frames; absent: share whose "
          "own tracer had no detection within 1 px in that frame; p_near: share whose tracer was detected and "
          "nearer the prediction than the detection taken; sep, dv: median true separation (px) and relative "
          "speed (px/frame) of the two tracers; <2px: share closer than 2 px; ms: link_arrays' time")
    print(HEADER)
    t_start = time.perf_counter()
    recs = {}
    with tempfile.TemporaryDirectory(prefix="bench_switches.") as tmp:
        todo = []
        for name in names:
            f = args.cache / f"{args.bench}-{name}-{args.frames or 540}.pkl" if args.cache else None
            if f is not None and f.exists():
                recs[name] = pickle.loads(f.read_bytes())
            else:
                todo.append(name)
        if todo:
            if args.bench == "foreign":
                gen = ((n, capture_foreign(n, args.frames, Path(tmp))) for n in todo)
            else:
                gen = capture_robustness(todo, args.frames or 540, Path(tmp))
            for name, rec in gen:
                recs[name] = rec
                if args.cache:
                    args.cache.mkdir(parents=True, exist_ok=True)
                    (args.cache / f"{args.bench}-{name}-{args.frames or 540}.pkl").write_bytes(pickle.dumps(rec))
    for name in names:
        rec = recs[name]
        # the rows the pipeline dropped after linking besides the static tracks: the wall movers
        ids0, _ = relink(rec, ambiguity=None)
        _, keys0 = tracks_of(rec, ids0)
        wall = set(keys0) - rec["final_keys"]
        for label, amb in (("off", None), (f"M={args.margin:g}", args.margin)):
            ids, dt = relink(rec, ambiguity=amb)
            r = classify(rec, ids, wall)
            print(fmt(name, label, r, dt), flush=True)
        b = rec.get("bench")
        if b:
            print(f"{'':20s} {'bench':>6s} {b['link_recall']:6.3f} {b['precision']:6.3f}  (the bench's own score "
                  "of the recorded run)")
    print(f"total {time.perf_counter() - t_start:.0f} s")


if __name__ == "__main__":
    main()
