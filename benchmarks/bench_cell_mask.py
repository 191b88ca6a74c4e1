"""Where the cells' row mask drops true tracers and keeps false ones, on bench_foreign's looks.

Run:  python benchmarks/bench_cell_mask.py [--cases base,fluorescence,...] [--frames N]

Each case of ``benchmarks/bench_foreign.py`` (``tests/_foreign.py``'s renderer, the
truth known: the cells' outline is its rounded rectangle ``r(u, v) = 1`` with the rear
dimple, ``_cell_darkening``) is analysed as there (``ptv.analyze_video(video,
processes=1)``) with the pipeline's cell mask recorded: the tracer detections before
the row mask (their ``near_label``), the keep flags of ``_off_cell_parts``, the labels
of the accepted cells (``_accepted_labels``) and the rest of what is masked (the blobs
set aside as defocused tracers or joined blobs, ``_CellStage.defocused``).

Every detection is matched to the nearest visible truth tracer within 1 px (a true
detection; else false).  Printed per case, binned by the distance (um) of the truth
tracer (of a false detection: of the detection) from the nearest true outline, for
the in-focus (|z| < 1 um) true detections: their number and the share dropped by an
accepted cell's label and by another masked blob's; for the false detections: the
number kept (a false tracer near or on a cell; the dprec of the cells) and dropped.
Then how far the accepted cells' near-label images reach beyond the true outline:
the median and 95th percentile over the (frame, cell) of the farthest labelled pixel,
per side of the cell (front: ahead of the nose's box edge, rear, sides).
``--before``: each case also with ``_IMAGE_FRACTION = 0`` (the threshold's label).  The
code of main runs it too (``PYTHONPATH`` to a copy of it: one set of masked labels).

Measured (2026-12-24, 06:36-06:39 UTC, ``--cases base,rim-cells,faint-cells,fluorescence,
h264-crf20 --frames 120``; before: main 95758b5, after: the cell's image as its body
(``ptv.detect.cells.detect._IMAGE_FRACTION`` 0.5), a bright blob's image its bright
part, the blobs set aside masked whole but, under bright tracers, not those of their
sign (``_CellStage.masked_whole``)).  The share of the in-focus true detections dropped
by an accepted cell's label (drop_c) or another masked blob's (drop_o), by distance to
the true outline (no visible in-focus tracer lies within 1 um: ``_foreign`` hides
those inside the cell's box, and the trapped orbits keep 1 um off); the labels' reach
beyond the true outline (um, median / 95th percentile over frames and cells):

    case          1-1.5 um drop_c   1.5-2 um drop_c   >1.5 um drop_o     reach side        reach front/rear
                  before  after     before  after     before  after      before   after    before -> after
    base          0.159   0.079     0       0         0       0          1.03/1.23 0.87/0.99  0.79/1.29 -> 0.77/-
    rim-cells     0.359   0.327     0       0         0       0          1.24/1.45 1.12/1.29  1.02/1.12 -> 0.99/1.06
    faint-cells   0.022   0.022     0       0         0       0          0.76/0.96 0.76/0.89  0.49/- -> 0.49/-
    fluorescence  0.436   0         0       0         0.084-0.087  0-0.005   1.23/1.69 0.81/0.99  0.66/4.91 -> 0.66/-
    h264-crf20    0.912   0.053     0.399   0         0.006-0.038  0.006-0.051  1.70/2.14 0.93/1.00  1.49/1.54 -> 0.87/0.96

False detections kept within 0.5-3 um of the outlines: the same before and after on
every case (fluorescence: 24 / 63 / 16 / 12 in the bins 0.5-1 ... 2-3 um before, 24 / 64
/ 16 / 13 after; h264 1 / 2 / 33 -> 5 / 2 / 34 at 1-1.5 / 1.5-2 / 2-3 um); inside the
outlines every false detection is dropped, before and after.  fluorescence's other
masked blob is the trapped tracers' bright spots crowded in the gap (290-490 px, set
aside as no cell), 8.7 % of the tracers 1.5 um and more from the cells dropped in it;
h264's (57-434 px) are dark: the trapped tracers' cluster too, or compression blocks,
now masked with their fringe (0.038 -> 0.051 beyond 3 um; left, see the report of
24 December: a cluster of in-focus spots and a defocused tracer's rings are not told
apart).  rim-cells: the rim's tail is wide at the sides (0.5 um); the image at half the
rim's peak still reaches 1.1-1.3 um there, so a third of the tracers at 1-1.5 um stay
dropped.

``--matrix robustness|foreign V1,V2,... [bench args]``: ``bench_robustness`` or
``bench_foreign`` with each case's video analysed once per setting of ``VARIANTS`` (the cells'
mask constants and the split's, ``OWNERS``), one after the other, the rows side by side and
the count of cases meeting every goal per setting at the end.  Measured on 24 December 2026
(h/robust): robustness main 28/33, both 27/33, maskr2 26/33, top 26/33; foreign main 27/37,
both 28/37 (the rows and the other settings on subsets: the docstrings of those benchmarks).
The thick-faint mask (thick2's) loses cells-section's and section+vignetting's link precision
(0.998 -> 0.876-0.962: not diagnosed yet) and wins h264-crf18, d6-T25 and 40x-0.35um.
"""

import argparse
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
import ptv._cell_stage as cs  # noqa: E402
import ptv.pipeline as pipeline  # noqa: E402
from _foreign import _noses  # noqa: E402
from bench_foreign import CASES, written_case  # noqa: E402

BINS = [("in", -np.inf, 0.0), ("0-0.5", 0.0, 0.5), ("0.5-1", 0.5, 1.0), ("1-1.5", 1.0, 1.5),
        ("1.5-2", 1.5, 2.0), ("2-3", 2.0, 3.0), (">3", 3.0, np.inf)]


def _outline_um(s, step=0.01):
    """Points (um, relative to the nose on the axis) of a croissant's true outline, and
    a function telling whether relative points lie inside (``r < 1``)."""
    L, W, dimple = s.cell_length_um, s.cell_width_um, s.dimple_um

    def inside(xr, yr):
        u = (xr + L / 2) / (L / 2)
        v = yr / (W / 2)
        shift = dimple * np.clip(1 - v ** 2, 0, None) / (L / 2)
        u = np.where(u < 0, u / (1 - shift), u)
        return (np.abs(u) ** 3.0 + np.abs(v) ** 3.0) < 1.0

    xs = np.arange(-L - 1.0, 1.0, step)
    ys = np.arange(-W / 2 - 1.0, W / 2 + 1.0, step)
    X, Y = np.meshgrid(xs, ys)
    m = inside(X, Y)
    edge = m & ~(np.roll(m, 1, 0) & np.roll(m, -1, 0) & np.roll(m, 1, 1) & np.roll(m, -1, 1))
    return np.column_stack([X[edge], Y[edge]]), inside


class TrueOutline:
    """Signed distance (um; negative inside) from the nearest true cell outline in a frame."""

    def __init__(self, s):
        if s.cell_shape != "croissant" or s.tilt_deg:
            raise SystemExit("bench_cell_mask: croissant cells, untilted scenes only")
        self.s = s
        pts, self.inside = _outline_um(s)
        self.tree = cKDTree(pts)

    def __call__(self, frame, x_px, y_px):
        s = self.s
        x = np.asarray(x_px, float) * s.um_per_px
        y = (np.asarray(y_px, float) - s.axis_row) * s.um_per_px
        best = np.full(len(x), np.inf)
        side = np.full(len(x), "", object)
        for nose in _noses(s, frame / s.fps):
            xr = x - nose
            d, _ = self.tree.query(np.column_stack([xr, y]))
            d = np.where(self.inside(xr, y), -d, d)
            closer = np.abs(d) < np.abs(best)
            best = np.where(closer, d, best)
            where = np.where(xr > 0, "front", np.where(xr < -s.cell_length_um, "rear", "side"))
            side = np.where(closer, where, side)
        return best, side


class Recorder:
    """The pipeline's detections before the row mask, its keep flags, the masked labels and
    the near-label images of every frame."""

    def __init__(self):
        self.tables, self.accepted, self.masked, self.whole, self.near = [], set(), set(), set(), {}

    def install(self):
        self._orig = (pipeline._off_cell_parts, pipeline._accepted_labels, cs._CellStage.segment)
        orig_off, orig_acc, orig_seg = self._orig
        rec = self

        def off(features, accepted, whole=None):
            rec.masked = set(accepted) | set(whole or ())
            # (the code before 24 December 2026 passed the accepted cells and the blobs
            # set aside in one set)
            rec.whole = set(whole) if whole is not None else rec.masked - rec.accepted
            parts, empty = orig_off(features, accepted) if whole is None else orig_off(features, accepted, whole=whole)
            for f, keep in parts:
                rec.tables.append(f[["frame", "x", "y", "near_label"]].assign(keep=keep) if "near_label" in f
                                  else f[["frame", "x", "y"]].assign(near_label=0, keep=keep))
            return parts, empty

        def acc(table):
            out = orig_acc(table)
            rec.accepted = set(out)
            return out

        def seg(stage, start, block):
            cells, masks, near = orig_seg(stage, start, block)
            if near is not None:
                for k in range(len(near)):
                    if near[k].any():
                        rec.near[int(start) + k] = near[k].astype(np.int16)
            return cells, masks, near

        pipeline._off_cell_parts, pipeline._accepted_labels = off, acc
        cs._CellStage.segment = seg

    def uninstall(self):
        pipeline._off_cell_parts, pipeline._accepted_labels, cs._CellStage.segment = self._orig


def run_case(name, frames_n, workdir):
    scene, truth, path, _ = written_case(name, frames_n, workdir)
    video = ptv.open_video(path, fps=scene.fps, um_per_px=scene.um_per_px)
    rec = Recorder()
    rec.install()
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ptv.analyze_video(video, processes=1)
    finally:
        rec.uninstall()
    t_s = time.perf_counter() - t0
    return scene, truth, rec, t_s


def evaluate(scene, truth, rec):
    outline = TrueOutline(scene)
    det = pd.concat(rec.tables, ignore_index=True) if rec.tables else pd.DataFrame(
        columns=["frame", "x", "y", "near_label", "keep"])
    tr = truth["tracers"]
    tr = tr[tr["visible"]]
    by_frame = {int(f): g for f, g in tr.groupby("frame")}
    rows = []
    for f, g in det.groupby("frame"):
        t = by_frame.get(int(f))
        xy = g[["x", "y"]].to_numpy(float)
        if t is None or not len(t):
            d = np.full(len(g), np.inf)
            j = np.zeros(len(g), int)
        else:
            d, j = cKDTree(t[["x", "y"]].to_numpy(float)).query(xy, distance_upper_bound=1.0)
        true = np.isfinite(d)
        jj = np.where(true, j, 0)
        px = np.where(true[:, None], t[["x_scene", "y_scene"]].to_numpy(float)[jj] if t is not None else xy, xy)
        z = np.where(true, t["z_um"].to_numpy(float)[jj] if t is not None else np.nan, np.nan)
        dist, side = outline(int(f), px[:, 0], px[:, 1])
        lab = g["near_label"].fillna(0).to_numpy(np.int64)
        acc = np.array([(int(f), int(v)) in rec.accepted for v in lab]) & (lab > 0)
        other = np.array([(int(f), abs(int(v))) in rec.whole for v in lab]) & (lab != 0) & ~acc
        rows.append(pd.DataFrame({"frame": int(f), "true": true, "z": z, "dist": dist, "side": side,
                                  "keep": g["keep"].to_numpy(bool), "acc": acc, "other": other}))
    det = pd.concat(rows, ignore_index=True)
    return det


def reach(scene, rec):
    """Per (frame, accepted label): the farthest labelled pixel beyond the true outline (um), by side."""
    outline = TrueOutline(scene)
    out = []
    for f, near in rec.near.items():
        labs = {lab for (ff, lab) in rec.accepted if ff == f}
        for lab in labs:
            yy, xx = np.nonzero(near == lab)
            if not len(yy):
                continue
            d, side = outline(f, xx, yy)
            for sd in ("front", "rear", "side"):
                m = side == sd
                if m.any():
                    out.append((sd, float(d[m].max())))
    return pd.DataFrame(out, columns=["side", "reach"])


def report(name, det, rch, t_s):
    focus = det["true"] & (np.abs(det["z"]) < 1.0)
    false = ~det["true"]
    print(f"{name}  ({t_s:.0f} s)")
    print(f"  {'bin':7s} {'n_true':>6s} {'drop_c':>6s} {'drop_o':>6s}  {'n_false':>7s} {'kept':>5s} {'dropped':>7s}"
          f"   dropped true by side (front/rear/side)")
    for label, lo, hi in BINS:
        b = (det["dist"] > lo) & (det["dist"] <= hi) if np.isfinite(lo) else det["dist"] <= hi
        t = focus & b
        n = int(t.sum())
        dc = int((t & ~det["keep"] & det["acc"]).sum())
        do = int((t & ~det["keep"] & ~det["acc"]).sum())
        fb = false & b
        sides = "/".join(str(int((t & ~det["keep"] & (det["side"] == sd)).sum())) for sd in ("front", "rear", "side"))
        print(f"  {label:7s} {n:6d} {dc / max(n, 1):6.3f} {do / max(n, 1):6.3f}  {int(fb.sum()):7d} "
              f"{int((fb & det['keep']).sum()):5d} {int((fb & ~det['keep']).sum()):7d}   {sides}")
    if len(rch):
        parts = []
        for sd in ("front", "rear", "side"):
            r = rch.loc[rch["side"] == sd, "reach"].to_numpy()
            if len(r):
                parts.append(f"{sd} {np.median(r):.2f} / {np.percentile(r, 95):.2f}")
        print("  accepted labels' reach beyond the true outline (um, median / 95th pct of the farthest pixel): "
              + ", ".join(parts))


def others(rec):
    """The masked blobs that are not accepted cells: how many (frame, label), their size and place."""
    extra = rec.masked - rec.accepted
    if not extra:
        return
    areas, xs, ys = [], [], []
    for f, lab in extra:
        near = rec.near.get(f)
        if near is None:
            continue
        yy, xx = np.nonzero(np.abs(near) == lab)
        if len(yy):
            areas.append(len(yy))
            xs.append(xx.mean())
            ys.append(yy.mean())
    if areas:
        print(f"  other masked blobs: {len(extra)} (frame, label), area px median {np.median(areas):.0f} "
              f"(range {min(areas)}-{max(areas)}), centre x {np.min(xs):.0f}-{np.max(xs):.0f}, "
              f"y {np.min(ys):.0f}-{np.max(ys):.0f}")


# the settings compared by --matrix: constants of ptv.detect.cells.detect (the cells' mask)
# and of ptv.detect._fits (the close pairs' split); a variant sets every constant of
# OWNERS, those it does not name to the value the code has at import
VARIANTS = {
    "quarter": {"_IMAGE_FRACTION": 0.25, "_FAINT_OPEN_PX": 0},  # the code of 24 December 2026 (main 56b9958)
    "half": {"_IMAGE_FRACTION": 0.5, "_FAINT_OPEN_PX": 0},
    "thick2": {"_IMAGE_FRACTION": 0.25, "_FAINT_OPEN_PX": 2},
    "thick3": {"_IMAGE_FRACTION": 0.25, "_FAINT_OPEN_PX": 3},
    # main's mask and split (main 56b9958: one round, the median sigma), and h/split's with each mask
    "main": {"_IMAGE_FRACTION": 0.25, "_FAINT_OPEN_PX": 0, "_SPLIT_ROUNDS": 1, "_SIGMA_TOP": None, "_SIGMA_QUANTILE": 0.5},
    "split": {"_IMAGE_FRACTION": 0.25, "_FAINT_OPEN_PX": 0, "_SPLIT_ROUNDS": 2, "_SIGMA_TOP": None, "_SIGMA_QUANTILE": 0.25},
    "mask": {"_IMAGE_FRACTION": 0.25, "_FAINT_OPEN_PX": 2, "_SPLIT_ROUNDS": 1, "_SIGMA_TOP": None, "_SIGMA_QUANTILE": 0.5},
    "both": {"_IMAGE_FRACTION": 0.25, "_FAINT_OPEN_PX": 2, "_SPLIT_ROUNDS": 2, "_SIGMA_TOP": None, "_SIGMA_QUANTILE": 0.25},
    # h/split's two changes apart, on main's mask
    "rounds2": {"_IMAGE_FRACTION": 0.25, "_FAINT_OPEN_PX": 0, "_SPLIT_ROUNDS": 2, "_SIGMA_TOP": None, "_SIGMA_QUANTILE": 0.5},
    "q25": {"_IMAGE_FRACTION": 0.25, "_FAINT_OPEN_PX": 0, "_SPLIT_ROUNDS": 1, "_SIGMA_TOP": None, "_SIGMA_QUANTILE": 0.25},
    # h/robust: the mask, two rounds, the video's sigma the most significant half's median width
    "maskr2": {"_IMAGE_FRACTION": 0.25, "_FAINT_OPEN_PX": 2, "_SPLIT_ROUNDS": 2, "_SIGMA_TOP": None,
               "_SIGMA_QUANTILE": 0.5},
    "top": {"_IMAGE_FRACTION": 0.25, "_FAINT_OPEN_PX": 2, "_SPLIT_ROUNDS": 2, "_SIGMA_TOP": 0.5},
    "split-top": {"_IMAGE_FRACTION": 0.25, "_FAINT_OPEN_PX": 0, "_SPLIT_ROUNDS": 2, "_SIGMA_TOP": 0.5},
}
OWNERS = {"_IMAGE_FRACTION": "ptv.detect.cells.detect", "_FAINT_OPEN_PX": "ptv.detect.cells.detect",
          "_SPLIT_ROUNDS": "ptv.detect._fits", "_SIGMA_QUANTILE": "ptv.detect._fits", "_SIGMA_TOP": "ptv.detect._fits"}
_AT_IMPORT = {}


def _set_variant(name):
    import importlib

    for k, mod in OWNERS.items():
        m = importlib.import_module(mod)
        _AT_IMPORT.setdefault(k, getattr(m, k))
        setattr(m, k, VARIANTS[name].get(k, _AT_IMPORT[k]))


def matrix(bench, variants, rest):
    """Run ``bench_robustness`` or ``bench_foreign`` (their own arguments ``rest``) with each
    case analysed once per mask of ``variants`` on the same video, the rows side by side."""
    import bench_foreign
    import bench_robustness

    counts = {v: [0, 0] for v in variants}
    if bench == "robustness":
        orig = bench_robustness.analyse

        def analyse(path, scene, *a):
            for v in variants:
                _set_variant(v)
                r = orig(path, scene, *a)
                ok = all(r[f"{k}_ok"] for k in ("walls", "polarity", "cells", "d", "recall", "link_recall",
                                                "precision", "period"))
                counts[v][0] += ok
                counts[v][1] += 1
                if v != variants[-1]:
                    print(bench_robustness.fmt_row(f"  [{v}]", r), flush=True)
            print(f"  [{variants[-1]}]", flush=True)
            return r

        bench_robustness.analyse = analyse
        bench_robustness.main(rest)
    else:
        real = bench_foreign.ptv.analyze_video
        results = []

        class _Ptv:  # bench_foreign's ptv, its analyze_video run once per mask
            def __getattr__(self, k):
                return getattr(ptv, k)

            @staticmethod
            def analyze_video(video, **kw):
                results.clear()
                for v in variants:
                    _set_variant(v)
                    t0 = time.perf_counter()
                    results.append((v, real(video, **kw), time.perf_counter() - t0))
                return results[-1][1]

        orig_score = bench_foreign.score

        def score(result, *a):
            for v, res, t_s in results:
                r = orig_score(res, *a)
                r["time_s"] = t_s
                counts[v][0] += all(val for k, val in r.items() if k.endswith("_ok"))
                counts[v][1] += 1
                print(bench_foreign.fmt_row(f"  [{v}]", r), flush=True)
            return orig_score(result, *a)

        bench_foreign.ptv, bench_foreign.score = _Ptv(), score
        bench_foreign.main(rest)
    print("every goal met: " + ", ".join(f"{v} {n}/{m}" for v, (n, m) in counts.items()))


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["--matrix"]:
        # python benchmarks/bench_cell_mask.py --matrix robustness|foreign quarter,thick2 [bench args]
        names = argv[2].split(",")
        unknown = sorted(set(names) - set(VARIANTS))
        if unknown:
            raise SystemExit(f"unknown mask {unknown[0]!r}; masks: {', '.join(VARIANTS)}")
        return matrix(argv[1], names, argv[3:])
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default="base,fluorescence,h264-crf20")
    ap.add_argument("--frames", type=int, default=None)
    ap.add_argument("--before", action="store_true",
                    help="also run each case with ptv.detect.cells.detect._IMAGE_FRACTION = 0 (the code before)")
    ap.add_argument("--dump", type=Path, default=None, help="pickle each case's record into this folder")
    args = ap.parse_args(argv)
    names = args.cases.split(",")
    unknown = sorted(set(names) - set(CASES))
    if unknown:
        ap.error(f"unknown case {unknown[0]!r}; cases: {', '.join(CASES)}")
    import ptv.detect.cells.detect as cells_detect

    workdir = Path(tempfile.mkdtemp(prefix="bench_cell_mask."))
    now = getattr(cells_detect, "_IMAGE_FRACTION", 0.0)  # (the code before has none)
    runs = [(name, frac) for name in names for frac in ((0.0, now) if args.before and now > 0 else (now,))]
    for name, frac in runs:
        if hasattr(cells_detect, "_IMAGE_FRACTION"):
            cells_detect._IMAGE_FRACTION = frac
        label = f"{name} [{'before: the threshold' if frac == 0 else 'the image'}: _IMAGE_FRACTION {frac:g}]"
        scene, truth, rec, t_s = run_case(name, args.frames, workdir)
        if args.dump:
            import pickle

            args.dump.mkdir(parents=True, exist_ok=True)
            with open(args.dump / f"{name}-{frac:g}.pkl", "wb") as fh:
                pickle.dump((scene, truth, rec.tables, rec.accepted, rec.masked, rec.near), fh)
        det = evaluate(scene, truth, rec)
        report(label, det, reach(scene, rec), t_s)
        others(rec)


if __name__ == "__main__":
    main()
