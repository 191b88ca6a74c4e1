"""Cell tracks, the measurements per track: speed (robust line fit), shape class, length,
the rear surface (dimple) and the faint cells' edges (moved from ptv/track/_cells.py).

Units: tables stay in px and frames; physical columns carry their unit in the name.
"""

import dataclasses
import math

import warnings

import numpy as np
import pandas as pd

from .._theil import theilslopes  # scipy.stats.theilslopes' computation (its import: 0.5-0.7 s)

_UM_PER_MM = 1000.0


# -- speed -----------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class VelocityFit:
    """Robust straight-line fit of position against time.

    Attributes
    ----------
    success : bool
    v_px_per_frame, stderr_px_per_frame : float
        Slope and its standard error (px/frame); NaN when the fit failed.
    intercept_px : float
    n : int
        Points used.
    n_inliers : int
        Points within 3 robust sigmas of the line.
    reason : str
        Why the fit failed ("" on success).
    """

    success: bool
    v_px_per_frame: float = float("nan")
    stderr_px_per_frame: float = float("nan")
    intercept_px: float = float("nan")
    n: int = 0
    n_inliers: int = 0
    reason: str = ""

    def __bool__(self):
        return bool(self.success)

    def v_mm_s(self, um_per_px, fps):
        """Speed in mm/s (NaN without the pixel size or the frame rate)."""
        if not (um_per_px and fps):
            return float("nan")
        return self.v_px_per_frame * um_per_px * fps / _UM_PER_MM

    def stderr_mm_s(self, um_per_px, fps):
        if not (um_per_px and fps):
            return float("nan")
        return self.stderr_px_per_frame * um_per_px * fps / _UM_PER_MM


def fit_velocity(frame, x, *, min_points=5):
    """Speed of a cell from its positions: Theil-Sen slope, then least squares on the inliers.

    Parameters
    ----------
    frame : (n,) array_like
        Frame numbers.
    x : (n,) array_like
        Positions along the channel (px); NaN entries are ignored.
    min_points : int
        Fewer finite points give a failed (falsy) fit.

    Returns
    -------
    VelocityFit
        The slope is the least-squares slope over the points within 3 robust sigmas
        (1.4826 MAD) of the Theil-Sen line, its standard error the usual one of that
        fit (floored at 1e-12 for exactly collinear data).
    """
    t = np.asarray(frame, float)
    y = np.asarray(x, float)
    ok = np.isfinite(t) & np.isfinite(y)
    t, y = t[ok], y[ok]
    n = int(t.size)
    if n < min_points:
        return VelocityFit(False, n=n, reason=f"{n} usable positions, fewer than {min_points}")
    if np.ptp(t) == 0:
        return VelocityFit(False, n=n, reason="all positions are from one frame")
    slope = theilslopes(y, t)[0]
    icpt = float(np.median(y - slope * t))  # not median(y) - slope median(t): an outlier shifts that
    res = y - (icpt + slope * t)
    mad = 1.4826 * np.median(np.abs(res - np.median(res)))
    inl = np.abs(res) <= max(3 * mad, 1e-9)
    if inl.sum() < max(3, min_points // 2):
        inl = np.ones_like(inl)
    ti, yi = t[inl], y[inl]
    if np.ptp(ti) == 0:
        return VelocityFit(False, n=n, reason="the inliers are all from one frame")
    A = np.stack([np.ones_like(ti), ti], 1)
    coef, *_ = np.linalg.lstsq(A, yi, rcond=None)
    r = yi - A @ coef
    dof = max(len(ti) - 2, 1)
    s2 = float(r @ r) / dof
    se = math.sqrt(max(s2 / float(np.sum((ti - ti.mean()) ** 2)), 1e-24))
    return VelocityFit(True, float(coef[1]), se, float(coef[0]), n, int(inl.sum()), "")


# -- shape -----------------------------------------------------------------------------------
_ASYM_SPLIT = 0.25  # mirror asymmetry: croissants 0.03-0.10, slippers 0.5-0.7 in ptv.synth
_OFFSET_SPLIT_UM = 0.8  # centroid off the axis: croissants < 0.1 um, slippers 1-1.5 um


def classify_shape(asymmetry, offset_y_um, skew_deg=None):
    """Croissant or slipper from the mirror symmetry about the channel axis.

    Parameters
    ----------
    asymmetry : (n,) array_like
        Per-frame mirror asymmetry (0-1) of one cell.
    offset_y_um : (n,) array_like
        Per-frame offset of the centroid from the axis (um); NaN if unknown.
    skew_deg : (n,) array_like, optional
        Per-frame skew of the principal axes (degrees); reported, not used in the
        decision (the off-axis offset and the asymmetry already carry the tilt of a
        slipper).

    Returns
    -------
    shape : {"croissant", "slipper", "unknown"}
    confidence : float
        In [0, 1]: the fraction of frames whose own score falls on the side of the
        decision, times ``min(1, |log(score)| / log 2)`` (1 when the median score is a
        factor 2 or more from the split).

    Notes
    -----
    The score of a frame is ``max(asymmetry / 0.25, |offset| / 0.8 um)``: above 1 a
    slipper (broken mirror symmetry, off-axis), below 1 a croissant.
    """
    a = np.asarray(asymmetry, float)
    o = np.abs(np.asarray(offset_y_um, float))
    if a.size == 0 or not np.isfinite(a).any():
        return "unknown", 0.0
    score = a / _ASYM_SPLIT
    score = np.where(np.isfinite(o), np.maximum(score, o / _OFFSET_SPLIT_UM), score)
    score = score[np.isfinite(score)]
    med = float(np.median(score))
    shape = "slipper" if med > 1.0 else "croissant"
    agree = float(np.mean((score > 1.0) == (med > 1.0)))
    margin = min(1.0, abs(math.log(max(med, 1e-6))) / math.log(2.0))
    return shape, agree * margin


# -- per-cell summary ------------------------------------------------------------------------
_MAX_CELL_LENGTH_UM = 12.0  # a red blood cell (8 um across) is at most ~10 um long in a capillary
_FRAGMENT_UM = 6.0  # fragments of one cell lie within this distance of each other (centroids)
_DEFAULT_UM_PER_PX = 0.23  # without a pixel size: a 60x objective on a high-speed camera


def _flag_merged(df, max_length_px=None):
    """Rows whose component holds more than one cell (not split): 3+ rim lines on the
    axis, an axial length more than 1.5 times the median of that track, or longer
    than ``max_length_px`` (12 um: no single red blood cell is that long)."""
    length = (df["nose_x"] - df["tail_x"]).abs()
    out = df["n_rims"].to_numpy() >= 3 if "n_rims" in df else np.zeros(len(df), bool)
    med = length.groupby(df["cell"]).transform("median")
    out = out | (length > 1.5 * med).to_numpy()
    if max_length_px:
        out = out | (length > max_length_px).to_numpy()
    return out


def cell_summary(cells, *, um_per_px=None, fps=None, flow_direction="+x", min_frames=5):
    """One row per track: speed, shape class and its confidence, size.

    Parameters
    ----------
    cells : DataFrame
        Linked per-frame table (``link_cells``) with ``nose_x, tail_x, rear_x,
        asymmetry, offset_y, skew_deg, partial, merged``.
    um_per_px, fps : float, optional
        For the physical columns (NaN without them).
    flow_direction : {"+x", "-x"}
    min_frames : int
        Tracks with fewer complete frames get a failed speed (NaN) and shape
        "unknown".

    Returns
    -------
    DataFrame
        ``cell, n_frames, n_complete, n_merged, first_frame, last_frame, v_px_per_frame,
        v_mm_s, v_stderr_mm_s, v_success, shape, confidence, asymmetry,
        offset_y_um, skew_deg, length_px, length_um, rear_depth_px, rear_method``:
        ``v_*`` the velocity along +x (negative for a flow towards -x), the other
        values medians over the complete (not partial, not merged) frames; ``n_merged``
        counts frames in which the component held more than one cell (a touching
        pair: its speed then comes from the component's centroid); ``length`` is
        nose to tail on the channel axis and ``rear_depth_px`` nose to rear surface
        (both positive, measured upstream from the nose)
        (``rear_method`` "dimple" when the rear surface was found inside the outline
        of a croissant in at least 5 frames; "outline (flat body)" when the body's
        contrast is uniform along the axis, so that the rear outline is the rear
        surface, see :func:`_flat_body`; else "outline").
    """
    cols = ["cell", "n_frames", "n_complete", "n_merged", "first_frame", "last_frame", "v_px_per_frame", "v_mm_s",
            "v_stderr_mm_s", "v_success", "shape", "confidence", "asymmetry", "offset_y_um", "skew_deg",
            "length_px", "length_um", "rear_depth_px", "rear_method"]
    rows = []
    with warnings.catch_warnings():  # a track with no complete frame gives NaN medians, by design
        warnings.simplefilter("ignore", RuntimeWarning)
        return _cell_summary_rows(cells, rows, cols, um_per_px=um_per_px, fps=fps, flow_direction=flow_direction,
                                  min_frames=min_frames)


def _cell_summary_rows(cells, rows, cols, *, um_per_px, fps, flow_direction, min_frames):
    for cid, g in cells.groupby("cell", sort=True):
        good = g[~g["partial"] & ~g["merged"]]
        # Speed from the sub-pixel nose (the sharpest edge: a rim line on a rounded
        # front) in every frame where it is seen, else the centroid shifted by its
        # median offset from the nose (so that entering and leaving frames count).
        mid = g["nose_x"]
        ref = mid[~g["merged"]]
        if ref.notna().sum() < min_frames:  # only merged or cut frames: the centroid it is
            ref = g["x"] * np.nan
        shift = float(np.nanmedian((mid - g["x"])[~g["partial"] & ~g["merged"]])) if len(good) else 0.0
        shift = shift if np.isfinite(shift) else 0.0
        pos = np.where(np.isfinite(ref), ref, g.loc[ref.index, "x"] + shift) if len(ref) else np.array([])
        fit = fit_velocity(g.loc[ref.index, "frame"], pos, min_points=min_frames)
        offset_um = good["offset_y"] * um_per_px if um_per_px else good["offset_y"] * np.nan
        if len(good) >= min_frames:
            shape, conf = classify_shape(good["asymmetry"], offset_um)
        else:
            shape, conf = "unknown", 0.0
        length = float(np.nanmedian(good["nose_x"] - good["tail_x"])) if len(good) else float("nan")
        sgn = 1.0 if flow_direction == "+x" else -1.0
        depth, method = length, "outline"
        if shape == "croissant" and len(good) >= min_frames and "profile" in good:
            d, how = _dimple_depth(good, sgn, sgn * length)
            if np.isfinite(d):
                depth, method = sgn * d, how
            elif how == _FLAT_METHOD:
                method = how
        rows.append({
            "cell": int(cid), "n_frames": int(len(g)), "n_complete": int(len(good)),
            "n_merged": int(g["merged"].sum()),
            "first_frame": int(g["frame"].min()), "last_frame": int(g["frame"].max()),
            "v_px_per_frame": fit.v_px_per_frame, "v_mm_s": fit.v_mm_s(um_per_px, fps),
            "v_stderr_mm_s": fit.stderr_mm_s(um_per_px, fps), "v_success": bool(fit),
            "shape": shape, "confidence": float(conf),
            "asymmetry": float(good["asymmetry"].median()) if len(good) else float("nan"),
            "offset_y_um": float(offset_um.median()) if len(good) else float("nan"),
            "skew_deg": float(good["skew_deg"].median()) if len(good) else float("nan"),
            "length_px": sgn * length, "length_um": sgn * length * um_per_px if um_per_px else float("nan"),
            "rear_depth_px": sgn * depth, "rear_method": method,
        })
    out = pd.DataFrame(rows, columns=cols)
    return _share_depths(out)


def _share_depths(summary, tol=0.15):
    """Croissants whose dimple did not stand out (a neighbour's rim on it) take the
    median dimple depth of the croissants of the video with a length within 15 %."""
    if summary.empty:
        return summary
    cro = summary["shape"] == "croissant"
    known = summary[cro & (summary["rear_method"] == "dimple")]
    if known.empty:
        return summary
    out = summary.copy()
    for i in out.index[cro & (out["rear_method"] == "outline")]:
        L = out.at[i, "length_px"]
        similar = known[np.abs(known["length_px"] - L) <= tol * abs(L)]
        if len(similar):
            out.at[i, "rear_depth_px"] = float(similar["rear_depth_px"].median())
            out.at[i, "rear_method"] = "dimple (shared)"
    return out


def _dimple_depth(good, sgn, length):
    """Nose-to-dimple distance (px, downstream-positive) from a track's mean axial profile.

    Each frame's profile is shifted to put its nose at 0 (linear interpolation onto a
    0.25 px grid) and the frames are averaged, which brings the faint kink at the
    bottom of the dimple out of the noise; :func:`ptv.detect.dimple_position` then
    finds it.  NaN when it does not stand out (a convex cell).
    """
    from ptv.detect.cells import dimple_position

    if not np.isfinite(length) or length < 10:
        return float("nan"), ""
    grid = np.arange(-(length + 5.0), 5.0 + 1e-9, 0.25)
    acc = np.zeros_like(grid)
    n = 0
    noises = []
    for prof, x0, nose, pn in zip(good["profile"].to_numpy(), good["profile_x0"].to_numpy(float),
                                  good["nose_x"].to_numpy(float), good["profile_noise"].to_numpy(float)):
        prof = np.asarray(prof, float)
        if prof.size < 3 or not np.isfinite(nose):
            continue
        u = sgn * (x0 + np.arange(prof.size) - nose)
        if sgn < 0:
            u, prof = u[::-1], prof[::-1]
        acc += np.interp(grid, u, prof, left=0.0, right=0.0)
        noises.append(pn)
        n += 1
    if n < 5:
        return float("nan"), ""
    mean = acc / n
    noise = float(np.median(noises)) / math.sqrt(n)
    if _flat_body(grid, mean, -length, 0.0, noise):
        return float("nan"), _FLAT_METHOD
    k = dimple_position(grid, mean, -length, 0.0, noise)
    if np.isfinite(k):
        return -k, "dimple"
    k = _section_rear(grid, mean, -length, noise)
    return (-k, "dimple (section)") if np.isfinite(k) else (float("nan"), "")


_FLAT_METHOD = "outline (flat body)"
_FLAT_BODY = 0.10
"""The body's contrast along the axis varies by at most this fraction of its level where
no hole lies behind the rear outline (:func:`_flat_body`)."""
_MIN_BODY = 0.015
"""The least body contrast (fraction of the light) that can show a hole: the cells'
segmentation floor (``ptv.detect.cells.detect._MIN_CONTRAST``)."""


def _flat_body(u, prof, u_tail, u_nose, noise):
    """Whether a croissant's rear outline on the axis is its rear surface: a body of
    uniform contrast between its rims.

    The contrast of a cell's body follows its projected thickness.  Where the axis
    row crosses the hole of a cup behind the bottom of its dimple (a cup open along
    the line of sight), the body there is thinner than in front of the bottom, and
    its contrast rises towards the bottom (ptv.synth's croissant: from 0.14 to 0.21,
    by 36 % of its level; :func:`ptv.detect.dimple_position` finds the kink).  A body
    whose contrast stays within ``_FLAT_BODY`` (10 %) of its level from just inside
    the rear rim to just inside the front rim has no hole on the axis: the cup opens
    in the image plane, its outline is concave at the rear and the rear outline on
    the axis is the bottom of the dimple (tests/_foreign.py's cells: within 1 %,
    also under H.264, whose block errors made a kink of 4 % that was taken for a
    dimple 2.25 um inside the outline).  The window is that of
    :func:`~ptv.detect.dimple_position` (between the lowest contrasts 2-6 px inside
    each rim), the variation that of a quadratic fitted over it (robust to the
    noise of few frames); the body must stand out: at least ``_MIN_BODY`` and 10
    noise sigmas (a cell seen by its rim only, whose body is at the background's
    level, shows nothing of a hole: False).
    """
    near = (u >= u_tail + 2.0) & (u <= u_tail + 6.0)
    front = (u >= u_nose - 6.0) & (u <= u_nose - 2.0)
    if not near.any() or not front.any():
        return False
    u_a = float(u[near][int(np.argmin(prof[near]))])
    u_b = float(u[front][int(np.argmin(prof[front]))])
    if u_b - u_a < 4.0:
        # a cell under ~16 px long (0.4 um/px): the two windows meet; the body between
        # 2.5 px inside each rim's centre, if 3 px remain (tests/_foreign.py's pair at 0.4
        # um/px: 10.7 px long)
        u_a, u_b = u_tail + 2.5, u_nose - 2.5
        if u_b - u_a < 3.0:
            return False
    sel = (u >= u_a) & (u <= u_b)
    if sel.sum() < 8:
        return False
    uu, body = u[sel], prof[sel]
    level = float(np.median(body))
    if not level >= max(_MIN_BODY, 10.0 * noise):
        return False
    fit = np.polyval(np.polyfit(uu - uu.mean(), body, 2), uu - uu.mean())
    return bool(float(fit.max() - fit.min()) <= _FLAT_BODY * level)


def _section_rear(u, prof, u_tail, noise, *, min_band_px=4.0):
    """Rear surface of a cup seen through a shallow depth of field, or NaN.

    Focused on the channel's mid-plane, the axis line is in focus: the body on it, from
    the rear surface (the bottom of the dimple) to the nose, is dark, and the cup's
    walls behind it, out of focus, are faint.  The rear surface is the edge where the
    dark part starts: the steepest rise of the mean profile (the inflection of the
    blurred step) between 3 px in front of the tail and ``min_band_px`` behind the nose
    (a rim line at the nose is 1-2 px wide), when it is a step from faint to dark: at
    most 0.25 of the profile's top 2 px behind it, rising by at least 0.35 of it to 2 px
    in front, and by more than 10 noise sigmas, its slope falling to under half its peak
    in front of it before the range ends (not the inner flank of the nose's rim line,
    which reaches into the range on a rim-only cell).  (Behind the bottom of a filled cup the
    contrast falls only slowly: no such step; there :func:`dimple_position` finds the
    kink.)  ``u`` increases downstream, the nose at 0.
    """
    sel = np.flatnonzero((u >= u_tail + 3.0) & (u <= -min_band_px))
    cell = (u >= u_tail) & (u <= 0.0)
    if sel.size < 3 or not cell.any():
        return float("nan")
    top = float(prof[cell].max())
    g = np.gradient(prof, u)
    i = int(sel[np.argmax(g[sel])])
    # a step of its own: the slope falls to under half its peak between it and the end of
    # the range (not the inner flank of the nose's rim line reaching into it)
    ahead = g[i:sel[-1] + 1]
    if not ahead.size or ahead.min() >= 0.5 * g[i]:
        return float("nan")
    x = float(u[i])
    if 0 < i < u.size - 1:  # the vertex of the slope's parabola
        den = g[i - 1] - 2.0 * g[i] + g[i + 1]
        if den < 0:
            x += float(np.clip(0.5 * (g[i - 1] - g[i + 1]) / den, -0.5, 0.5)) * float(u[i + 1] - u[i])
    front, behind = float(np.interp(x + 2.0, u, prof)), float(np.interp(x - 2.0, u, prof))
    if behind <= 0.25 * top and front - behind >= 0.35 * top and front - behind > 10.0 * noise:
        return x
    return float("nan")


def _apply_rear(cells, summary, sgn=1.0):
    """rear_x of every frame from its nose and the track's rear depth (rigid steady cells;
    the rear lies upstream of the nose: towards -x for ``sgn`` = +1, +x for -1)."""
    per = summary.set_index("cell")
    depth = sgn * cells["cell"].map(per["rear_depth_px"]).to_numpy(float)
    dimple = cells["cell"].map(per["rear_method"].astype(str).str.startswith("dimple")).to_numpy(bool)
    out = cells.copy()
    out["rear_x"] = np.where(dimple, cells["nose_x"].to_numpy(float) - depth, cells["tail_x"].to_numpy(float))
    return out


_FAINT_MIN_FRAMES = 20  # a faint cell's edges from the mean profile of at least this many frames


def _faint_edges(cells, sgn=1.0):
    """Nose and tail of the cells too faint for an edge in one frame, from their track's
    mean axial profile.

    A track whose complete frames have an edge (``nose_x``) in under a fifth of them
    (a cell of a few per cent contrast under a noise of 10-15 % per px: a dim
    fluorescence background) but a profile in at least ``_FAINT_MIN_FRAMES``: the
    profiles are put on the track's straight-line motion (the centroid's robust fit,
    :func:`fit_velocity`: a red cell in a steady flow keeps its speed and shape while
    in view) and averaged, which brings the edges out of the noise
    (``noise / sqrt(n)``); the nose and tail are found on the mean as on one frame's
    (:func:`ptv.detect.cells.measure._outer_edge`), and every frame of the track gets
    them at the fitted position plus their offset.  Those rows say ``edges`` =
    "track mean" (else "frame").
    """
    from ptv.detect.cells.measure import _outer_edge

    out = cells
    out["edges"] = "frame"  # (the linker's table: a copy of the detections already)
    frag = out["fragment"].to_numpy(bool) if "fragment" in out else np.zeros(len(out), bool)
    good_all = ~out["partial"].to_numpy(bool) & ~out["merged"].to_numpy(bool) & ~frag
    # the tracks with many complete frames and an edge in under a fifth of them (counted
    # at once: most videos have none, and the per-track work is for those only)
    ids = out["cell"].to_numpy()
    n_good = pd.Series(good_all).groupby(ids).sum()
    n_edge = pd.Series(good_all & np.isfinite(out["nose_x"].to_numpy(float))).groupby(ids).sum()
    faint = n_good.index[(n_good >= _FAINT_MIN_FRAMES) & (n_edge < 0.2 * n_good)]
    if not len(faint):
        return out
    groups = out.groupby("cell").indices
    for cid in faint:
        idx = groups[cid]
        good = idx[good_all[idx]]
        profs = out["profile"].to_numpy()[good]
        has = np.array([p is not None and np.size(p) >= 3 and np.any(np.asarray(p) != 0) for p in profs])
        if has.sum() < _FAINT_MIN_FRAMES:
            continue
        frames = out["frame"].to_numpy(float)[good]
        fit = fit_velocity(frames, out["x"].to_numpy(float)[good])
        if not fit:
            continue
        xfit = fit.intercept_px + fit.v_px_per_frame * frames
        x0s = out["profile_x0"].to_numpy(float)[good]
        half = max(float(np.max([np.size(p) for p in profs[has]])), 10.0)
        grid = np.arange(-half, half + 1e-9, 1.0)
        acc = np.zeros_like(grid)
        for prof, x0, xc in zip(profs[has], x0s[has], xfit[has]):
            prof = np.asarray(prof, float)
            acc += np.interp(grid, x0 + np.arange(prof.size) - xc, prof, left=0.0, right=0.0)
        n = int(has.sum())
        mean = acc / n
        noise = float(np.nanmedian(out["profile_noise"].to_numpy(float)[good][has])) / math.sqrt(n)
        on = np.flatnonzero(mean > max(3.0 * noise, 0.25 * float(mean.max())))
        if on.size < 5:
            continue
        lo, hi = int(on[0]), int(on[-1])
        e_hi, s_hi = _outer_edge(mean, lo, hi, +1, noise)
        e_lo, s_lo = _outer_edge(mean, lo, hi, -1, noise)
        if not (np.isfinite(e_hi) and np.isfinite(e_lo)):
            continue
        e_hi, e_lo = float(grid[0] + e_hi + s_hi), float(grid[0] + e_lo + s_lo)
        u_nose, u_tail = (e_hi, e_lo) if sgn > 0 else (e_lo, e_hi)
        rows = idx  # every frame of the track (its partial ones keep their cut edge NaN)
        xr = fit.intercept_px + fit.v_px_per_frame * out["frame"].to_numpy(float)[rows]
        part = out["partial"].to_numpy(bool)[rows]
        col_n, col_t = out.columns.get_loc("nose_x"), out.columns.get_loc("tail_x")
        col_r = out.columns.get_loc("rear_x")
        out.iloc[rows[~part], col_n] = xr[~part] + u_nose
        out.iloc[rows[~part], col_t] = xr[~part] + u_tail
        out.iloc[rows[~part], col_r] = xr[~part] + u_tail
        out.iloc[rows, out.columns.get_loc("edges")] = "track mean"
    return out
