"""Cell tracks, the pairs: the interior gap d_RBC between consecutive cells per frame, and
per pair (moved from ptv/track/_cells.py)."""

import numpy as np
import pandas as pd


# -- pairs -----------------------------------------------------------------------------------
def cell_gaps(cells, *, um_per_px=None, fps=None, flow_direction="+x", max_change=0.10):
    """Interior gap between consecutive cells, per frame, and its summary per pair.

    The gap is taken on the axis: from the nose of the trailing cell to the rear
    surface of the leading cell (``rear_x``), in the downstream direction.

    Parameters
    ----------
    cells : DataFrame
        Linked table with ``frame, cell, nose_x, rear_x, partial, merged``.
    um_per_px : float, optional
    fps : float, optional
    flow_direction : {"+x", "-x"}
    max_change : float
        A pair is flagged (``changed``) when its gap varies by more than this
        fraction of its mean: the change of a straight-line fit over the frames seen,
        or the spread (2.5-97.5 percentiles) of the per-frame gaps.

    Returns
    -------
    gaps : DataFrame
        ``frame, trail, lead, d_px, d_um, t_s``: one row per frame and pair where
        both cells are complete and separate.
    pairs : DataFrame
        ``trail, lead, n_frames, d_mean_um, d_std_um, d_min_um, d_max_um,
        d_change, changed, merged_frames``: ``d_change`` is the relative change over
        the observation (fitted), ``merged_frames`` the frames in which the two cells
        formed one component (counted from the rows flagged ``merged``).
    """
    sgn = 1.0 if flow_direction == "+x" else -1.0
    gcols = ["frame", "trail", "lead", "d_px", "d_um", "t_s"]
    pcols = ["trail", "lead", "n_frames", "d_mean_um", "d_std_um", "d_min_um", "d_max_um", "d_change", "changed",
             "merged_frames"]
    # All frames at once: the cells with an edge, ordered by frame and then downstream;
    # each cell and the next one of its frame are a (trail, lead) pair.
    nose = cells["nose_x"].to_numpy(float)
    rear = cells["rear_x"].to_numpy(float)
    sel = np.flatnonzero(np.isfinite(nose) | np.isfinite(rear))
    frame = cells["frame"].to_numpy()[sel]
    order = sel[np.lexsort((sgn * cells["x"].to_numpy(float)[sel], frame))]
    fr = cells["frame"].to_numpy()[order]
    bad = cells["partial"].to_numpy(bool)[order] | (cells["merged"].to_numpy(bool)[order] if "merged" in cells
                                                    else False)
    i = np.flatnonzero((fr[1:] == fr[:-1]) & ~bad[1:] & ~bad[:-1])
    d = sgn * (rear[order][i + 1] - nose[order][i])
    ok = np.isfinite(d)
    i, d = i[ok], d[ok]
    ids = cells["cell"].to_numpy()[order]
    f = fr[i].astype(np.int64)
    gaps = pd.DataFrame({"frame": f, "trail": ids[i].astype(np.int64), "lead": ids[i + 1].astype(np.int64),
                         "d_px": d, "d_um": d * um_per_px if um_per_px else np.full(d.size, np.nan),
                         "t_s": f / fps if fps else np.full(d.size, np.nan)}, columns=gcols)
    prow = []
    merged_counts = cells[cells["merged"]].groupby("cell")["frame"].nunique() if "merged" in cells else None
    for (tr, ld), g in gaps.groupby(["trail", "lead"], sort=True):
        d = g["d_um"].to_numpy() if um_per_px else g["d_px"].to_numpy()
        mean = float(np.mean(d))
        if len(g) >= 3 and np.ptp(g["frame"]) > 0:
            slope = np.polyfit(g["frame"].to_numpy(float), d, 1)[0]
            change = abs(slope) * float(np.ptp(g["frame"])) / abs(mean) if mean else float("inf")
            spread = float(np.subtract(*np.percentile(d, [97.5, 2.5]))) / abs(mean) if mean else float("inf")
        else:
            change, spread = float("nan"), float("nan")
        merged = 0
        if merged_counts is not None:
            merged = int(merged_counts.get(tr, 0))
        prow.append({"trail": int(tr), "lead": int(ld), "n_frames": int(len(g)), "d_mean_um": mean,
                     "d_std_um": float(np.std(d, ddof=1)) if len(d) > 1 else float("nan"),
                     "d_min_um": float(np.min(d)), "d_max_um": float(np.max(d)), "d_change": change,
                     "changed": bool((change > max_change) or (spread > max_change)), "merged_frames": merged})
    if not um_per_px:
        for c in ("d_mean_um", "d_std_um", "d_min_um", "d_max_um"):
            for r in prow:
                r[c] = float("nan")
    return gaps, pd.DataFrame(prow, columns=pcols)
