"""Where the pipeline loses the tracers of a bim-flow synthetic video, stage by stage.

    python benchmarks/bench_track_loss.py [--case single|pair10] [--frames 200] [--video V.avi]

Renders a ``ptv synth --flow bim`` video (or reads one written by ``write_synthetic``
with its ``.tracers.parquet`` / ``.cells.parquet`` ground truth and its sidecar), runs
``ptv.pipeline.analyze_video`` on it with the stages' results captured (the tracer
detector's features before the cells' mask, the mask's keep flags, the linker's ids,
the tracks kept), and follows every ground-truth sample of an in-focus tracer through:

* ``found``: a detector feature within ``--match`` px of the true position;
* ``kept``: that feature left by the cells' mask (``_off_cell_parts``);
* ``tracked``: in a track kept (>= min_track_length);
* ``main``: in the track that holds most of that tracer's samples (splits lose the rest).

Binned by the true distance from the tracer's centre to the nearest channel wall and
to the nearest cell's true projected outline (the min over depth of the mesh's signed
distance: negative inside the projection).  Also printed: the share of samples
outside the channel mask the detector works in (the walls found, shrunk by 1 px).
The analysis runs twice in the same run: "before", the frames given to the tracer
detector as they are, and "after", with the walls' static scene taken out of the
band along them (``ptv._cell_stage._CellStage.flatten``).

Measured (2026-12-23, 23:50 UTC; a 600-frame croissant video, ``--video`` of
``write_synthetic(make_scene("croissant", flow="bim", cell_x_um=40), 600, seed=1)``;
samples within 1 um of focus, shares at each stage):

    by distance to the nearest wall (um), cells >= 3 um away
    d_wall     n   found before  kept  tracked  main   found after  kept  tracked  main
    <0.5     571          0.000 0.000    0.000 0.000         1.000 1.000    1.000 1.000
    0.5-1    558          0.000 0.000    0.000 0.000         1.000 1.000    1.000 1.000
    2-3      556          0.998 0.998    0.998 0.998         0.996 0.996    0.996 0.996
    >=3     2850          1.000 1.000    1.000 0.968         1.000 1.000    1.000 0.968
    beside the cell (walls < 2 um away), by distance to its projected outline (um)
    0.5-1      4          0.000 0.000    0.000 0.000         1.000 1.000    1.000 1.000
    1-1.5     20          0.000 0.000    0.000 0.000         1.000 1.000    1.000 1.000
    1.5-2     18          0.000 0.000    0.000 0.000         1.000 1.000    1.000 1.000
    2-3       29          0.000 0.000    0.000 0.000         1.000 1.000    1.000 1.000

links (ptv.track.link_accuracy against the video's tracers) before: precision 0.9998,
recall 0.9998 (12941 links); after: 0.9994 / 0.9997 (19112 links).  The croissant is
8.25 um wide in a 12 um channel: a tracer beside it is within 2 um of a wall, so before
the band every tracer passing the cell was lost there (the whole-pass sigmoids of
issue 12 could not be seen).  The walls' dark
line (ptv.synth's "line" walls, 2-5 px into the channel) sat in the fit window of a
tracer within 1 um of a wall: the fit, with a flat background, was pulled onto the
line (2.3-4.4 px), where the channel mask dropped it, and the line's own candidate
2 px away suppressed the tracer's.  (The detector's own ``background=`` option
subtracts the static scene for the candidates only, not for the fits: with it the
positions were still pulled 2.3 px onto the wall.)  Rerun (00:54) with the band gated
on a static scene that is static (its median temporal variance within 1.2 of what
the level predicts): the same shares, links after 0.9994 / 0.9997 (19113 links).

bench_robustness's link columns, the same code with the band off / on (00:27-00:55,
``--cases baseline,jitter-2,h264-crf23``; recall, rec_w, link recall, link precision,
dprec): baseline 0.965 0.946 0.999 0.998 1.000 -> 0.967 0.967 0.999 0.999 1.000;
jitter-2 0.979 0.959 0.999 0.999 1.000 -> 0.981 0.981 0.999 0.999 1.000; h264-crf23
0.762 0.747 0.967 0.842 0.870 -> the same (its walls shimmer: not flattened).

Near the cells (the pair at d = 10 um, 300 frames, after): samples 0.5-1 um from a
cell's projected outline (walls >= 2 um away) found 0.64, kept by the cells' mask
0.13, tracked 0.07; 1-1.5 um: 0.96, 0.76, 0.76 (in their main track 0.32); from 1.5 um
1.00.  There the cells' mask (the segmented blob reaches 0.9 um beyond the outline
across the axis: 10.05 um for an 8.25 um wide croissant) and the rim's features
drop them: ``ptv/detect/cells``, left alone.
"""

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd


def render(case, frames, out):
    from ptv.synth import make_scene, write_synthetic

    kind, opts = {"single": ("croissant", {}), "pair10": ("cluster", {"d_rbc_um": 10.0}),
                  "pair6": ("cluster", {"d_rbc_um": 6.0})}[case]
    scene = make_scene(kind, flow="bim", cell_x_um=40.0, **opts)
    write_synthetic(out, scene, frames, seed=1)
    return scene


def projected_distance(scene, cells_gt, gt):
    """Per ground-truth sample the in-plane distance (um) to the nearest cell's projected
    outline: min over the depth of the cell's signed distance (< 0 inside the projection)."""
    from ptv.synth._cells import cell_sdf

    out = np.full(len(gt), np.inf)
    if not scene.cells:
        return out
    v = scene.v_rbc_mm_s * 1e3
    zs = np.linspace(-0.5 * scene.channel_depth_um, 0.5 * scene.channel_depth_um, 65)
    shift = v * gt["t_s"].to_numpy()
    for spec in scene.cells:
        x = gt["x_um"].to_numpy() - shift  # the cell's frame at t = 0
        y = gt["y_um"].to_numpy()
        d = np.full(len(gt), np.inf)
        for z in zs:
            pts = np.column_stack([x, y, np.full(len(x), z)])
            d = np.minimum(d, cell_sdf(spec, pts))
        out = np.minimum(out, d)
    return out


def capture_analysis(path, *, wall_band=True):
    """analyze_video with the features before the cells' mask, the keep flags and the ids captured
    (``wall_band`` False: the frames given to the tracer detector as they are, as before
    ``_CellStage.flatten``)."""
    import ptv.pipeline as pl
    import ptv.track as tk
    from ptv._cell_stage import _CellStage

    got = {}
    orig_off, orig_link = pl._off_cell_parts, tk.link_arrays

    def off(features, masked, **kw):
        feats = [f.copy() for f in features if len(f)]
        parts, empty = orig_off(features, masked, **kw)
        got["features"] = pd.concat(feats, ignore_index=True) if feats else pd.DataFrame(columns=["frame", "x", "y"])
        keep = []
        for f in feats:
            k = np.ones(len(f), bool)
            for g, kk in parts:
                if g is not None and len(g) == len(f) and np.array_equal(g["frame"].to_numpy(), f["frame"].to_numpy()) \
                        and np.array_equal(g["x"].to_numpy(), f["x"].to_numpy()):
                    k = kk
                    break
            else:
                k = np.zeros(len(f), bool)  # a chunk let go: nothing kept
            keep.append(k)
        got["keep"] = np.concatenate(keep) if keep else np.zeros(0, bool)
        return parts, empty

    def link(frames, coords, *a, **k):
        ids = orig_link(frames, coords, *a, **k)
        got["linked"] = pd.DataFrame({"frame": frames, "x": coords[:, 0], "y": coords[:, 1], "id": ids})
        return ids

    flatten = _CellStage.flatten
    pl._off_cell_parts, tk.link_arrays = off, link
    if not wall_band:
        _CellStage.flatten = lambda self, frames: frames
    try:
        a = pl.analyze_video(path, processes=1)
    finally:
        pl._off_cell_parts, tk.link_arrays = orig_off, orig_link
        _CellStage.flatten = flatten
    return a, got


def nearest(gt, table, max_px):
    """Per ground-truth row, the row of ``table`` (same frame) nearest within ``max_px``, else -1."""
    out = np.full(len(gt), -1, np.int64)
    if not len(table):
        return out
    tf = table["frame"].to_numpy()
    order = np.argsort(tf, kind="stable")
    tf = tf[order]
    tx, ty = table["x"].to_numpy()[order], table["y"].to_numpy()[order]
    gf, gx, gy = gt["frame"].to_numpy(), gt["x"].to_numpy(), gt["y"].to_numpy()
    lo = np.searchsorted(tf, gf, "left")
    hi = np.searchsorted(tf, gf, "right")
    for i in range(len(gt)):
        if hi[i] == lo[i]:
            continue
        d = np.hypot(tx[lo[i]:hi[i]] - gx[i], ty[lo[i]:hi[i]] - gy[i])
        k = int(np.argmin(d))
        if d[k] <= max_px:
            out[i] = order[lo[i] + k]
    return out


def stages(gt, a, got, match_px):
    feats, keep = got["features"], got["keep"]
    i_f = nearest(gt, feats, match_px)
    found = i_f >= 0
    kept = found & keep[np.maximum(i_f, 0)]
    tr = a.tracks
    i_t = nearest(gt, tr, match_px)
    tracked = kept & (i_t >= 0)
    pid = np.where(tracked, tr["particle"].to_numpy()[np.maximum(i_t, 0)], -1)
    g = pd.DataFrame({"particle": gt["particle"].to_numpy(), "pid": pid})
    main = np.zeros(len(gt), bool)
    for _, h in g[g["pid"] >= 0].groupby("particle"):
        top = h["pid"].value_counts().index[0]
        main[h.index[h["pid"] == top]] = True
    return pd.DataFrame({"found": found, "kept": kept, "tracked": tracked, "main": main})


def link_scores(tracks, gt):
    """ptv.track.link_accuracy of the tracks against the video's tracers (bench_closed_loop's)."""
    sys.path.insert(0, str(Path(__file__).parent))
    from bench_closed_loop import _link_scores

    return _link_scores(tracks, gt)


def table(runs, sel, by, bins, labels):
    """Per bin of ``by``: the share of samples at each stage, for each run (side by side)."""
    df0 = next(iter(runs.values()))[sel]
    cut = pd.cut(df0[by], bins, labels=labels, right=False)
    rows = []
    for lab, h in df0.groupby(cut, observed=False):
        if not len(h):
            continue
        row = {by: lab, "n": len(h), "outside mask": h["outside_mask"].mean()}
        for name, st in runs.items():
            g = st.loc[h.index]
            for col in ("found", "kept", "tracked", "main"):
                row[f"{col} {name}"] = g[col].mean()
        rows.append(row)
    return pd.DataFrame(rows)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default="single", choices=["single", "pair10", "pair6"])
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--video", default=None, help="a write_synthetic video (its ground truth beside it)")
    ap.add_argument("--max-z", type=float, default=1.0, dest="max_z",
                    help="the ground-truth samples within this depth (um) of the focal plane")
    ap.add_argument("--match", type=float, default=1.5, help="match radius (px)")
    args = ap.parse_args(argv)
    from ptv.synth import make_scene

    if args.video:
        path = Path(args.video)
        kind, opts = {"single": ("croissant", {}), "pair10": ("cluster", {"d_rbc_um": 10.0}),
                      "pair6": ("cluster", {"d_rbc_um": 6.0})}[args.case]
        scene = make_scene(kind, flow="bim", cell_x_um=40.0, **opts)
    else:
        path = Path(tempfile.mkdtemp(prefix="ptv_loss_")) / f"{args.case}.avi"
        scene = render(args.case, args.frames, path)
    stem = str(path.with_suffix(""))
    gt = pd.read_parquet(f"{stem}.tracers.parquet")
    cells_gt = pd.read_parquet(f"{stem}.cells.parquet")
    gt = gt[gt["z_um"].abs() <= args.max_z].reset_index(drop=True)
    half = 0.5 * scene.channel_width_um
    d_wall = half - np.abs(gt["y_um"].to_numpy())
    d_cell = projected_distance(scene, cells_gt, gt)
    runs, links = {}, {}
    for name, band in (("before", False), ("after", True)):
        t0 = time.perf_counter()
        a, got = capture_analysis(path, wall_band=band)
        print(f"{name} (wall band {'flattened' if band else 'as it is'}): analyzed in {time.perf_counter() - t0:.0f} s, "
              f"{len(got['features'])} features, {int(got['keep'].sum())} kept, {a.tracks['particle'].nunique()} tracks")
        st = stages(gt, a, got, args.match)
        st["d_wall_um"], st["d_cell_um"], st["abs_z_um"] = d_wall, d_cell, gt["z_um"].abs().to_numpy()
        w = a.summary.get("walls_px") or {}
        st["outside_mask"] = False
        if w.get("top") is not None:
            x, y = gt["x"].to_numpy(), gt["y"].to_numpy()
            st["outside_mask"] = (y < w["top"] + w["tilt"] * x + 1.0) | (y > w["bottom"] + w["tilt"] * x - 1.0)
        runs[name] = st
        links[name] = link_scores(a.tracks, pd.read_parquet(f"{stem}.tracers.parquet"))
    w = a.summary.get("walls_px") or {}
    if w.get("top") is not None:
        print(f"walls found: top {w['top']:.2f} bottom {w['bottom']:.2f} px (tilt {w['tilt']:.2g}); "
              f"true: {scene.y_axis_px - half / scene.um_per_px:.2f} {scene.y_axis_px + half / scene.um_per_px:.2f}")
    for name, lk in links.items():
        print(f"links {name}: precision {lk['precision']:.4f} recall {lk['recall']:.4f} "
              f"({lk['n_found']} found, {lk['n_true']} true)")
    pd.set_option("display.width", 250)
    fmt = {"float_format": lambda v: f"{v:.3f}"}
    st = runs["after"]
    far, awall = st["d_cell_um"] >= 3.0, st["d_wall_um"] >= 2.0
    print(f"\nground-truth samples within {args.max_z:g} um of focus: {len(st)}")
    print("by depth |z| (um), walls >= 2 um and cells >= 3 um away:")
    print(table(runs, far & awall, "abs_z_um", [0, 0.25, 0.5, 0.75, 1.0, 99], ["<0.25", "0.25-0.5", "0.5-0.75",
                "0.75-1", ">=1"]).to_string(index=False, **fmt))
    print("by distance to the nearest wall (um), cells >= 3 um away:")
    print(table(runs, far, "d_wall_um", [0, 0.5, 1.0, 1.5, 2.0, 3.0, 99], ["<0.5", "0.5-1", "1-1.5", "1.5-2", "2-3",
                ">=3"]).to_string(index=False, **fmt))
    print("by distance to the nearest cell's projected outline (um; < 0 inside), walls >= 2 um away:")
    print(table(runs, awall, "d_cell_um", [-99, -0.5, 0, 0.5, 1.0, 1.5, 2.0, 3.0, 99],
                ["inside", "-0.5-0", "0-0.5", "0.5-1", "1-1.5", "1.5-2", "2-3", ">=3"]).to_string(index=False, **fmt))
    print("by distance to the nearest cell's projected outline (um), walls < 2 um away (beside a cell):")
    print(table(runs, ~awall, "d_cell_um", [-99, 0, 0.5, 1.0, 1.5, 2.0, 3.0, 99],
                ["inside", "0-0.5", "0.5-1", "1-1.5", "1.5-2", "2-3", ">=3"]).to_string(index=False, **fmt))
    return 0


if __name__ == "__main__":
    sys.exit(main())
