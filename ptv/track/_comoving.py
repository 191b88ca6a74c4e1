"""The co-moving frame: tracer positions and velocities relative to the cells.

Units enter here: tracks and cells arrive in px and frames, and leave with ``x_um``,
``t_s``, ``vx_mm_s`` and the relative columns.  Each cell's reference position is a
least-squares line through its per-frame centroids (cells in a capillary move at
constant speed over the few hundred frames they are in view, so the line removes
the segmentation noise without a lag); its velocity is that line's slope.
"""

import numpy as np
import pandas as pd

from ptv.analysis import velocity
from ptv.errors import InputError

__all__ = ["cell_motion", "comoving", "pair_gaps"]

_UM_PER_S_TO_MM_S = 1e-3


def _line(t, v):
    """Least-squares line through (t, v), one pass of 3-sigma clipping; (a, b) of a + b t."""
    if len(t) < 2:
        return float(v[0]) if len(v) else np.nan, 0.0
    b, a = np.polyfit(t, v, 1)
    res = v - (a + b * t)
    s = 1.4826 * np.median(np.abs(res - np.median(res)))
    keep = np.abs(res) <= max(3 * s, 1e-12)
    if 2 <= keep.sum() < len(t):
        b, a = np.polyfit(t[keep], v[keep], 1)
    return a, b


def cell_motion(cells, *, fps, um_per_px):
    """Per cell: a straight-line motion model fitted to its centroids.

    Parameters
    ----------
    cells : DataFrame
        ``frame, cell, x, y`` (px), optionally ``nose_x, rear_x`` (px) and the flags
        ``partial, merged`` (such rows count for the frame range, not for the fit).
    fps, um_per_px : float

    Returns
    -------
    DataFrame indexed by ``cell``: ``x0, vx, y0, vy`` (px and px/frame, for frame 0),
    ``first_frame, last_frame``, ``v_mm_s`` (speed along x), and, where the cells
    table has them, ``nose_dx, rear_dx`` (median offsets of nose and rear from the
    centroid, px).
    """
    rows = []
    for cid, g in cells.groupby("cell", sort=True):
        f_all = g["frame"].to_numpy(float)
        # the line is fitted to complete cells: a cell cut by the frame's edge, or merged
        # with its neighbour, has a displaced centroid
        complete = np.ones(len(g), bool)
        for flag in ("partial", "merged"):
            if flag in g:
                complete &= ~g[flag].to_numpy(bool)
        if complete.sum() >= 2:
            g = g[complete]
        f = g["frame"].to_numpy(float)
        x0, vx = _line(f, g["x"].to_numpy(float))
        y0, vy = _line(f, g["y"].to_numpy(float))
        row = {"cell": cid, "x0": x0, "vx": vx, "y0": y0, "vy": vy,
               "first_frame": int(f_all.min()), "last_frame": int(f_all.max()),
               "v_mm_s": vx * um_per_px * fps * _UM_PER_S_TO_MM_S}
        for col, name in (("nose_x", "nose_dx"), ("rear_x", "rear_dx")):
            if col in g:
                row[name] = float(np.nanmedian(g[col].to_numpy(float) - g["x"].to_numpy(float)))
        rows.append(row)
    cols = ["cell", "x0", "vx", "y0", "vy", "first_frame", "last_frame", "v_mm_s"]
    return pd.DataFrame(rows, columns=cols if not rows else None).set_index("cell")


def pair_gaps(motion):
    """Consecutive cells along the channel that are in view together, as pairs.

    Returns a DataFrame ``leading, trailing, first_frame, last_frame`` (cell ids);
    leading is the downstream cell.
    """
    pairs = []
    ids = list(motion.index)
    for i, a in enumerate(ids):
        for b in ids[i + 1:]:
            lo = max(motion.at[a, "first_frame"], motion.at[b, "first_frame"])
            hi = min(motion.at[a, "last_frame"], motion.at[b, "last_frame"])
            if hi < lo:
                continue
            mid = 0.5 * (lo + hi)
            xa = motion.at[a, "x0"] + motion.at[a, "vx"] * mid
            xb = motion.at[b, "x0"] + motion.at[b, "vx"] * mid
            lead, trail = (a, b) if xa > xb else (b, a)
            pairs.append({"leading": lead, "trailing": trail, "first_frame": int(lo), "last_frame": int(hi)})
    pairs = pd.DataFrame(pairs, columns=["leading", "trailing", "first_frame", "last_frame"])
    if len(pairs) > 1:  # keep only neighbours: no third cell between a pair
        keep = []
        for _, p in pairs.iterrows():
            xs = {c: motion.at[c, "x0"] + motion.at[c, "vx"] * p.first_frame for c in motion.index}
            lo, hi = sorted((xs[p.leading], xs[p.trailing]))
            between = [c for c in motion.index if lo < xs[c] < hi and c not in (p.leading, p.trailing)]
            keep.append(not between)
        pairs = pairs[np.array(keep)].reset_index(drop=True)
    return pairs


def comoving(tracks, cells, *, fps, um_per_px, window=7, order=2):
    """Tracer tracks in physical units, in the frame of the nearest cell (and pair gap).

    Parameters
    ----------
    tracks : DataFrame
        ``frame, x, y, particle`` (px, frames), e.g. from :func:`ptv.track.link`.
    cells : DataFrame
        Per-frame cells ``frame, cell, x, y`` (px), optionally ``nose_x, rear_x``; may
        be empty (no cells: only the lab-frame columns are added).
    fps : float
        Acquisition frame rate (frames/s).
    um_per_px : float
        Pixel size (um/px).
    window, order : int
        Smoothing derivative of the velocities (:func:`ptv.analysis.velocity`): white
        position noise sigma gives a velocity noise sigma * fps * G(window, order);
        the bias grows as window^2 times the third derivative of the path.

    Returns
    -------
    DataFrame
        ``tracks`` plus ``t_s, x_um, y_um, vx_mm_s, vy_mm_s`` (lab frame) and, with
        cells: ``cell`` (nearest cell in view along the channel, -1 if none),
        ``x_rel_um, y_rel_um`` (relative to that cell's centroid line),
        ``vx_rel_mm_s, vy_rel_mm_s`` (relative to its velocity); with pairs:
        ``pair`` (index into :func:`pair_gaps`, -1 outside any pair's gap) and
        ``x_gap_um, y_gap_um`` (relative to the centre of the gap between the trailing
        cell's nose and the leading cell's rear).
    """
    need = ["frame", "x", "y", "particle"]
    missing = [c for c in need if c not in tracks.columns]
    if missing:
        raise InputError(f"tracks lack column {missing[0]!r}")
    # The new columns are computed on arrays and added to a shallow copy of ``tracks``
    # (copy-on-write: its columns are shared, not copied), in the order of its index;
    # only the few columns the velocities need are sorted by track: a long video's
    # tracks are held once, plus their new columns, not three times.
    if not tracks.index.is_monotonic_increasing:
        tracks = tracks.sort_index(kind="stable")
    n = len(tracks)
    new = {"t_s": tracks["frame"] / fps, "x_um": tracks["x"] * um_per_px, "y_um": tracks["y"] * um_per_px}
    vx, vy = np.full(n, np.nan), np.full(n, np.nan)
    pid = tracks["particle"].to_numpy()
    perm = np.lexsort((tracks["frame"].to_numpy(), pid))  # stable: as sort_values(["particle", "frame"])
    bounds = np.flatnonzero(np.diff(pid[perm])) + 1
    t, xu, yu = (new[c].to_numpy() for c in ("t_s", "x_um", "y_um"))
    for a, b in zip(np.r_[0, bounds], np.r_[bounds, n]) if n else ():
        if b - a >= order + 2:
            rows = perm[a:b]  # one track, in frame order
            vx[rows] = velocity(t[rows], xu[rows], window=window, order=order)
            vy[rows] = velocity(t[rows], yu[rows], window=window, order=order)
    del pid, perm, bounds
    new["vx_mm_s"], new["vy_mm_s"] = vx, vy
    if cells is None or len(cells) == 0:
        return tracks.assign(**new)

    motion = cell_motion(cells, fps=fps, um_per_px=um_per_px)
    f = tracks["frame"].to_numpy(float)
    x, y = tracks["x"].to_numpy(float), tracks["y"].to_numpy(float)
    best = np.full(n, -1, np.int64)
    best_d = np.full(n, np.inf)
    for cid, m in motion.iterrows():
        inview = (f >= m.first_frame) & (f <= m.last_frame)
        d = np.abs(x - (m.x0 + m.vx * f))
        closer = inview & (d < best_d)
        best[closer], best_d[closer] = cid, d[closer]
    del best_d
    new["cell"] = best
    has = best >= 0
    row = motion.index.get_indexer(best[has])  # every id in best[has] is a row of motion
    fx = f[has]
    scale = um_per_px * fps * _UM_PER_S_TO_MM_S
    # one column at a time, its cell's line gathered for it alone (fewer full-length
    # temporaries alive at once)
    for name, pos, v_lab, origin, slope in (("x", x, vx, "x0", "vx"), ("y", y, vy, "y0", "vy")):
        c0, cv = motion[origin].to_numpy(), motion[slope].to_numpy()
        rel = np.full(n, np.nan)
        rel[has] = (pos[has] - (c0[row] + cv[row] * fx)) * um_per_px
        new[f"{name}_rel_um"] = rel
        rel = np.full(n, np.nan)
        rel[has] = v_lab[has] - cv[row] * scale
        new[f"v{name}_rel_mm_s"] = rel
    del fx, row, rel
    new = {k: new[k] for k in ("t_s", "x_um", "y_um", "vx_mm_s", "vy_mm_s", "cell", "x_rel_um", "y_rel_um",
                               "vx_rel_mm_s", "vy_rel_mm_s")}  # the columns' order

    pairs = pair_gaps(motion)
    if len(pairs) and {"nose_dx", "rear_dx"} <= set(motion.columns):
        pair = np.full(n, -1, np.int64)
        xg = np.full(n, np.nan)
        yg = np.full(n, np.nan)
        for k, p in pairs.iterrows():
            lead, trail = motion.loc[p.leading], motion.loc[p.trailing]
            inview = (f >= p.first_frame) & (f <= p.last_frame)
            rear = lead.x0 + lead.vx * f + lead.rear_dx  # rear surface of the leading cell
            nose = trail.x0 + trail.vx * f + trail.nose_dx  # nose of the trailing cell
            inside = inview & (x > nose) & (x < rear) & (pair < 0)
            centre_x = 0.5 * (rear + nose)
            centre_y = 0.5 * (lead.y0 + lead.vy * f + trail.y0 + trail.vy * f)
            pair[inside] = k
            xg[inside] = (x[inside] - centre_x[inside]) * um_per_px
            yg[inside] = (y[inside] - centre_y[inside]) * um_per_px
        new["pair"], new["x_gap_um"], new["y_gap_um"] = pair, xg, yg
    return tracks.assign(**new)
