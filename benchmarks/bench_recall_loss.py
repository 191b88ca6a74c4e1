"""Where the in-focus tracers that ``ptv.analyze_video`` misses are lost, on bench_foreign's looks.

Run:  python benchmarks/bench_recall_loss.py [--cases a,b,...] [--frames N] [--set MODULE.NAME=VALUE]
      [--opt NAME=VALUE]  (``--opt threshold='"auto"'``: an option of locate_tracers for the
      pipeline, ``locate_options``; the "below" class then counts against a numeric threshold given)

Each case of ``benchmarks/bench_foreign.py`` (``tests/_foreign.py``'s renderer, the
truth known) is analysed as there (``ptv.analyze_video(video, processes=1)``) with the
detector's stages recorded on the way (wrappers around ``locate_block``, the
candidates' ``_prepare``, the stale-copy filter and the cells' row mask; the numbers
are the pipeline's own).  Every wanted truth tracer (bench_foreign's in-focus recall:
|z| < 1 um, visible, >= 1 um from the walls and the cells' boxes) that no track
position finds within 1 px in its frame is put in the first class that holds, in the
order of the pipeline:

* ``mask``: outside the detection mask (the channel, less the cells) at its pixel;
* ``below``: no candidate within 1.5 px and the significance map's extremum over the
  3 x 3 pixels around it below the threshold (6): too faint for the matched filter;
* ``neigh``: no candidate within 1.5 px although the map is above the threshold there:
  a higher extremum within the candidates' separation (a neighbour's spot, or an
  elongated/blurred spot's own other end) takes it;
* ``fit``: a candidate within 1.5 px but no detection within 2 px (the fit failed, it
  was rejected, two candidates merged, or the split left it out);
* ``off``: the nearest detection 1-2 px away (fitted off the truth);
* ``stale``: a detection dropped as a copy of the previous frame (compressed video);
* ``cells``: a detection dropped by the cells' row mask (on or near an accepted cell);
* ``link``: a detection kept, but in no track long enough (or a stuck track's).

Columns: wanted, recall (as bench_foreign), then each class as a fraction of the wanted
tracers (they add up to 1 - recall), the median nearest-truth-neighbour distance (px)
of the missed and of the found tracers, and the median significance at the missed
``below`` ones, link precision (as bench_foreign); a second line: the part of each class with another truth tracer
(visible, any depth) within 3 px, i.e. overlapping spots.
"""

import argparse
import dataclasses
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "benchmarks"))

import ptv  # noqa: E402
import ptv.detect as detect  # noqa: E402
import ptv.detect._locate_block as lb  # noqa: E402
import ptv.detect._locate_frame as lf  # noqa: E402
import ptv.pipeline as pipeline  # noqa: E402
from _foreign import render  # noqa: E402
from bench_foreign import BASE, CASES, _away_from_cells, score  # noqa: E402
from bench_robustness import write_video  # noqa: E402

CLASSES = ["mask", "below", "neigh", "fit", "off", "stale", "cells", "link"]
THRESHOLD = 6.0


def apply_sets(ap, items):
    """``--set MODULE.NAME=VALUE`` items: set ``ptv.detect.MODULE.NAME`` (a number, None,
    True or False) and say so; ``ap.error`` for a name the module does not have."""
    import importlib

    for item in items:
        target, value = item.split("=", 1)
        mod, attr = target.rsplit(".", 1)
        module = importlib.import_module(f"ptv.detect.{mod}")
        if not hasattr(module, attr):
            ap.error(f"ptv.detect.{mod} has no {attr}")
        setattr(module, attr, eval(value, {}))
        print(f"set ptv.detect.{mod}.{attr} = {getattr(module, attr)!r}")


def wanted(scene, truth):
    """{frame: (xy of the wanted tracers, nearest other tracer's distance)} as bench_foreign's recall."""
    out = {}
    top, bot = dataclasses.replace(scene, tilt_deg=0.0).walls_px
    clearance = 1.0 / scene.um_per_px
    for f, tt in truth["tracers"].groupby("frame"):
        x, y = tt["x"].to_numpy(), tt["y"].to_numpy()
        ys, xs = tt["y_scene"].to_numpy(), tt["x_scene"].to_numpy()
        w = tt["visible"].to_numpy() & (np.abs(tt["z_um"].to_numpy()) < 1.0)
        w &= (x >= 3) & (x <= scene.cols - 4) & (y >= 3) & (y <= scene.rows - 4)
        w &= np.minimum(ys - top, bot - ys) >= clearance
        w &= _away_from_cells(scene, int(f), xs, False, clearance)
        if w.any():
            vis = tt["visible"].to_numpy()
            allxy = np.column_stack([x, y])[vis]
            xy = np.column_stack([x, y])[w]
            d, _ = cKDTree(allxy).query(xy, k=min(2, len(allxy)))
            nn = d[:, 1] if d.ndim == 2 and d.shape[1] > 1 else np.full(len(xy), np.inf)
            out[int(f)] = (xy, nn)
    return out


class Recorder:
    """Wrappers that record, per frame, the mask and significance at the wanted tracers,
    the candidates, the detections before and after the stale filter."""

    def __init__(self, want):
        self.want = want
        self.frame = None  # the frame _prepare is working on (inside locate_block)
        self.sig, self.inmask, self.cand = {}, {}, {}
        self.stale = []
        self.dets = []
        self.kept = []
        self._masks = None

    def install(self):
        orig_block, orig_prep = detect.locate_block, lb._prepare
        orig_stale, orig_off = lb.stale_detections, pipeline._off_cell_parts
        rec = self

        def prepare(img, diameter, polarity, mask, threshold, *a, **k):
            p = orig_prep(img, diameter, polarity, mask, threshold, *a, **k)
            f = rec.frame
            if f is None:
                return p
            rec.frame += 1
            rec.cand[f] = np.column_stack([p.cx, p.cy]).astype(float)
            if f in rec.want:
                xy = rec.want[f][0]
                h, w = img.shape
                ix = np.clip(np.rint(xy[:, 0]).astype(int), 0, w - 1)
                iy = np.clip(np.rint(xy[:, 1]).astype(int), 0, h - 1)
                best = np.full(len(xy), -np.inf)
                for dy in (-1, 0, 1):
                    for dx in (-1, 0, 1):
                        jy, jx = np.clip(iy + dy, 0, h - 1), np.clip(ix + dx, 0, w - 1)
                        best = np.maximum(best, p.sign * p.f[jy, jx])
                rec.sig[f] = best
                rec.inmask[f] = np.ones(len(xy), bool) if mask is None else mask[iy, ix]
            return p

        def block(frames, diameter, *, start=0, **k):
            rec.frame = int(start)
            try:
                df, pol, sig = orig_block(frames, diameter, start=start, **k)
            finally:
                rec.frame = None
            rec.dets.append(df[["frame", "x", "y"]].to_numpy(float))
            return df, pol, sig

        def stale(blk, previous, frame, x, y):
            s = orig_stale(blk, previous, frame, x, y)
            if s.any():
                rec.stale.append(np.column_stack([frame[s] + rec._start, x[s], y[s]]))
            return s

        def block_start(frames, diameter, *, start=0, **k):
            rec._start = int(start)
            return block(frames, diameter, start=start, **k)

        def off(features, accepted, **kw):
            parts, empty = orig_off(features, accepted, **kw)
            for f, keep in parts:
                rec.kept.append(f[["frame", "x", "y"]].to_numpy(float)[keep])
            return parts, empty

        detect.locate_block = block_start
        lb._prepare = prepare
        lf._prepare = prepare
        lb.stale_detections = stale
        pipeline._off_cell_parts = off
        self._orig = (orig_block, orig_prep, orig_stale, orig_off)

    def uninstall(self):
        orig_block, orig_prep, orig_stale, orig_off = self._orig
        detect.locate_block, lb._prepare, lf._prepare = orig_block, orig_prep, orig_prep
        lb.stale_detections, pipeline._off_cell_parts = orig_stale, orig_off


def _by_frame(rows):
    if not rows:
        return {}
    a = np.concatenate(rows)
    out = {}
    for f in np.unique(a[:, 0]).astype(int):
        out[f] = a[a[:, 0] == f, 1:]
    return out


def _near(pts, xy, r):
    """Distance from each of ``xy`` to the nearest of ``pts`` (inf beyond r or none)."""
    if pts is None or not len(pts):
        return np.full(len(xy), np.inf)
    d, _ = cKDTree(pts).query(xy, distance_upper_bound=r)
    return d


def classify(rec, tracks):
    dets = _by_frame(rec.dets)  # after the stale filter
    stale = _by_frame(rec.stale)
    kept = _by_frame(rec.kept)
    trk = {int(f): g[["x", "y"]].to_numpy(float) for f, g in tracks.groupby("frame")}
    counts = dict.fromkeys(CLASSES, 0)
    n_want = n_hit = 0
    nn_miss, nn_hit, sig_below = [], [], []
    crowd = dict.fromkeys(CLASSES, 0)  # of each class, those with another tracer within 3 px
    for f, (xy, nn) in rec.want.items():
        n_want += len(xy)
        hit = np.isfinite(_near(trk.get(f), xy, 1.0))
        n_hit += int(hit.sum())
        nn_hit.extend(nn[hit])
        nn_miss.extend(nn[~hit])
        m = ~hit
        if not m.any():
            continue
        sub = xy[m]
        cls = np.full(len(sub), "", object)
        inmask = rec.inmask.get(f, np.ones(len(xy), bool))[m]
        sig = rec.sig.get(f, np.full(len(xy), np.nan))[m]
        cand = np.isfinite(_near(rec.cand.get(f), sub, 1.5))
        pre = [p for p in (dets.get(f), stale.get(f)) if p is not None and len(p)]
        pre = np.concatenate(pre) if pre else None
        d_pre = _near(pre, sub, 2.0)
        d_post = _near(dets.get(f), sub, 1.0)
        d_kept = _near(kept.get(f), sub, 1.0)
        order = [
            ("mask", ~inmask),
            ("below", ~cand & ~(d_pre <= 1.0) & (sig < THRESHOLD)),
            ("neigh", ~cand & ~(d_pre <= 1.0)),
            ("fit", ~np.isfinite(d_pre)),
            ("off", d_pre > 1.0),
            ("stale", ~np.isfinite(d_post)),
            ("cells", ~np.isfinite(d_kept)),
            ("link", np.ones(len(sub), bool)),
        ]
        for name, sel in order:
            new = sel & (cls == "")
            cls[new] = name
            counts[name] += int(new.sum())
            crowd[name] += int((new & (nn[m] < 3.0)).sum())
            if name == "below":
                sig_below.extend(sig[new])
    return n_want, n_hit, counts, nn_miss, nn_hit, sig_below, crowd


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default="base,few-photons,fluorescence,fluorescence-dim,40x-0.35um,d6-T25,"
                                       "v3-T20,h264-crf20")
    ap.add_argument("--frames", type=int, default=None)
    ap.add_argument("--set", action="append", default=[], metavar="MODULE.NAME=VALUE",
                    help="set a module constant of ptv.detect first (e.g. _fits._SPLIT_T=5), for experiments")
    ap.add_argument("--opt", action="append", default=[], metavar="NAME=VALUE",
                    help="an option of locate_tracers for ptv.analyze_video (locate_options, e.g. threshold=5), for experiments")
    args = ap.parse_args(argv)
    apply_sets(ap, args.set)
    extra = {}
    for item in args.opt:
        key, value = item.split("=", 1)
        extra[key] = eval(value, {})  # a number, None, True, False or a string
        print(f"locate option {key} = {extra[key]!r}")
    global THRESHOLD
    if isinstance(extra.get("threshold"), (int, float)):
        THRESHOLD = float(extra["threshold"])  # the "below" class against the threshold used
    names = args.cases.split(",")
    unknown = sorted(set(names) - set(CASES))
    if unknown:
        ap.error(f"unknown case {unknown[0]!r}; cases: {', '.join(CASES)}")
    print(f"{'case':18s} {'wanted':>6s} {'recall':>6s} " + " ".join(f"{c:>6s}" for c in CLASSES)
          + f" {'nn_mis':>6s} {'nn_hit':>6s} {'sig_bl':>6s} {'lprec':>6s} {'time':>5s}")
    workdir = Path(tempfile.mkdtemp(prefix="bench_recall_loss."))
    for name in names:
        opts, container, option, mirrored = CASES[name]
        if mirrored:
            print(f"{name}: skipped (mirrored)")
            continue
        if args.frames:
            opts = {**opts, "n_frames": args.frames}
        scene = dataclasses.replace(BASE, **opts)
        frames, truth = render(scene)
        path = write_video(workdir / name, frames, container, option, scene.fps)
        del frames
        video = ptv.open_video(path, fps=scene.fps, um_per_px=scene.um_per_px)
        rec = Recorder(wanted(scene, truth))
        rec.install()
        t1 = time.perf_counter()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                result = ptv.analyze_video(video, processes=1, locate_options=extra or None)
        finally:
            rec.uninstall()
        n_want, n_hit, counts, nn_miss, nn_hit, sig_below, crowd = classify(rec, result.tracks)
        lprec = score(result, scene, truth, container in ("mjpeg", "h264"), False)["precision"]
        med = (lambda v: f"{np.median(v):6.2f}" if len(v) else f"{'-':>6s}")
        print(f"{name:18s} {n_want:6d} {n_hit / n_want:6.3f} "
              + " ".join(f"{counts[c] / n_want:6.3f}" for c in CLASSES)
              + f" {med(nn_miss)} {med(nn_hit)} {med(sig_below)} {lprec:6.3f} {time.perf_counter() - t1:5.1f}", flush=True)
        print(f"{'  of which crowded':32s} " + " ".join(f"{crowd[c] / n_want:6.3f}" for c in CLASSES))


if __name__ == "__main__":
    main()
