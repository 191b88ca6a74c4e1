"""Segmentation of red blood cells in one frame, and their nose and rear on the axis.

Pure numerics: a frame and a :class:`~ptv.detect._background.Background` in, a
table (one row per cell) and a label image out.

Method, per frame:

1. Flat-field: the frame is divided by its median ratio to the background inside
   the channel (this removes illumination flicker), and turned into the contrast
   ``c = (B - I) / B`` (positive where the frame is darker than the background) and
   the noise-normalized residual ``z = (B - I) / sigma``.
2. Threshold: the residual, smoothed by a Gaussian of ``smooth_px``, is compared
   with ``threshold`` times its own noise (the smoothed white noise of unit variance
   has the standard deviation ``1 / (2 sqrt(pi) smooth_px)``).  ``polarity`` picks
   dark cells, bright cells, or both (``|z|``: a dark rim with a bright halo).
3. Morphology: an opening (3 x 3) removes single-pixel noise, holes are filled,
   components smaller than ``min_area_px`` (tracers, noise) are dropped, and only
   the channel (between the walls, 2 px beyond them) is searched.
4. Per cell: the centroid of the mask, its area, the rows it spans (``extent_y``),
   its mirror asymmetry about the channel axis, the offset of the centroid from the
   axis and the skew of its second moments; and along the channel axis (the row
   midway between the walls, which DESIGN's nose, rear and d_RBC are defined on;
   without walls, the line through the centroid parallel to the image rows) the
   contrast profile, averaged over ``2 band_px + 1`` rows, which gives the edges
   (NaN, and ``n_rims`` 0, for a cell that does not cross the axis):

   * ``nose_x``: the outer edge of the cell downstream, ``tail_x`` upstream: the
     centre of the dark rim line at the outline (Gaussian vertex of the outermost
     profile maximum, corrected for the pull of the body contrast that starts there,
     see ``_rim_shift``, which also corrects for a line that crosses the outline
     obliquely, as the axis crosses an off-axis slipper), or, where the edge has no
     rim line, the crossing of half the contrast of the adjoining plateau;
   * ``rear_x``: the rear surface on the axis, here the rear outline
     (``tail_x``).  A cup-shaped cell (croissant) seen from above has its rear
     surface on the axis at the bottom of the dimple, inside the outline, where the
     body contrast stops rising steeply: too faint to see in one frame, it is found
     by :func:`dimple_position` on the mean of the profiles of a track (kept in the
     ``profile`` column: the contrast along the axis over 7 rows, one sample per
     column from ``profile_x0``), and :mod:`ptv.track` replaces ``rear_x``.

Edges cut by the image border are NaN and the cell is ``partial``.

Touching cells (a pair with a small gap) form one component.  Its axis line then
crosses more than two strong rim lines; the component is cut across the axis between
them (at the weakest contrast between the rims of neighbouring cells, or on the rim
they share when their outlines touch), each part is measured as a cell, and the rows
say ``split``.  A component that could not be split keeps ``n_rims`` > 2, which the
track stage flags as merged.
"""

import functools
import math

import cv2
import numba
import numpy as np
import pandas as pd
from scipy import ndimage, optimize

from ptv.errors import InputError

__all__ = ["detect_cells", "detect_cells_block", "iter_detect_cells", "cell_mask", "cell_bodies", "near_labels", "BODY_PX", "dimple_position", "CELL_COLUMNS"]

CELL_COLUMNS = ("frame", "x", "y", "nose_x", "rear_x", "tail_x", "area", "extent_y", "asymmetry",
                "offset_y", "skew_deg", "contrast", "partial", "n_rims", "split", "label", "profile_x0",
                "profile", "profile_noise")

_POLARITIES = ("dark", "bright", "both")

BODY_PX = 4.0
"""Radius (px) of the disc that opens a cell's mask before the tracers' margin is grown
(:func:`detect_cells_block`): wider than the bump a touching tracer grows on the
outline, narrower than the cell's thin parts and corners.  On the sample videos
(benchmarks/bench_near_cells.py, margin 1 px) the tracers 1-2 um from a cell are found
0.51 of the time with the masks as segmented and 0.85 from 4 px on, and the cells'
rims give no detection up to 6 px and over a hundred from 7 px (rounded corners)."""


def _empty_table():
    cols = {c: pd.Series(dtype=float) for c in CELL_COLUMNS}
    for c in ("frame", "area", "extent_y", "n_rims", "label"):
        cols[c] = pd.Series(dtype=np.int64)
    cols["partial"] = pd.Series(dtype=bool)
    cols["split"] = pd.Series(dtype=bool)
    cols["profile"] = pd.Series(dtype=object)
    return pd.DataFrame(cols)


def _gauss_vertex(p, i):
    """Sub-pixel vertex of a peak at index i: Gaussian (log-parabola) when possible."""
    if i <= 0 or i >= len(p) - 1:
        return float(i)
    a, b, c = p[i - 1], p[i], p[i + 1]
    if a > 0 and b > 0 and c > 0:
        a, b, c = math.log(a), math.log(b), math.log(c)
    den = a - 2 * b + c
    if den >= 0:
        return float(i)
    return float(i + min(max(0.5 * (a - c) / den, -0.5), 0.5))


@numba.njit(cache=True, nogil=True)
def _moments(yy, xx, signed):
    """Centroid, box, central second moments and mean contrast of a cell's pixels.

    ``(xc, yc, x0, x1, y0, y1, mu20, mu02, mu11, mean_c)``: one pass for the means and
    one for the moments (instead of ten numpy reductions of a few hundred pixels).
    """
    n = yy.size
    sx = 0
    sy = 0
    sc = 0.0
    x0, x1, y0, y1 = xx[0], xx[0], yy[0], yy[0]
    for k in range(n):
        x, y = xx[k], yy[k]
        sx += x
        sy += y
        sc += signed[y, x]
        x0, x1 = min(x0, x), max(x1, x)
        y0, y1 = min(y0, y), max(y1, y)
    xc, yc = sx / n, sy / n
    m20 = m02 = m11 = 0.0
    for k in range(n):
        dx, dy = xx[k] - xc, yy[k] - yc
        m20 += dx * dx
        m02 += dy * dy
        m11 += dx * dy
    return xc, yc, x0, x1, y0, y1, m20 / n, m02 / n, m11 / n, sc / n


def _outer_edge(prof, lo, hi, direction, noise):
    """Position (index into prof) of the outer edge of a cell on its axis line.

    Parameters
    ----------
    prof : (K,) ndarray
        Contrast along the line (positive inside the cell).
    lo, hi : int
        First and last index of the mask on the line.
    direction : +1 or -1
        +1: the edge at ``hi`` (outer side is towards larger index), -1: at ``lo``.
    noise : float
        Noise of one profile sample (contrast units).

    Returns
    -------
    edge : float
        Index (sub-pixel); NaN when the profile has no edge there.
    shift : float
        For a rim line: the correction to add for the pull of the body
        (:func:`_rim_shift`, signed, for an outline crossed at right angles); 0 for a
        step edge.
    """
    k = len(prof)
    edge_i = hi if direction > 0 else lo
    # A rim: the outermost local maximum from 10 px inside the mask edge to 2 px
    # outside it that reaches 60 % of the window's highest and stands above the
    # plateau 4 px inside it.  (Where the line crosses the outline obliquely, the
    # thresholded mask's blurred edge reaches up to ~8 px beyond the rim along it.)
    if direction > 0:
        a, b = max(edge_i - 10, lo), min(edge_i + 2, k - 1)
    else:
        a, b = max(edge_i - 2, 0), min(edge_i + 10, hi)
    seg = prof[a:b + 1]
    if seg.size == 0:
        return float("nan"), 0.0
    top = float(seg.max())
    order = range(b, a - 1, -1) if direction > 0 else range(a, b + 1)
    for i in order:
        if not (0 < i < k - 1 and prof[i] > prof[i - 1] and prof[i] >= prof[i + 1] and prof[i] >= 0.6 * top):
            continue
        if not (lo < i < hi or a < i < b):
            continue
        inner = prof[i - 4 * direction] if 0 <= i - 4 * direction < k else prof[i]
        if prof[i] - inner > 2.0 * noise:
            return _gauss_vertex(prof, i), direction * _rim_shift(prof, i, direction)
        break  # only the outermost maximum can be the rim (the next ones: noise on a plateau)
    # No rim line: the maximum within 5 px of the mask edge is the plateau.
    if direction > 0:
        a = max(edge_i - 5, lo)
    else:
        b = min(edge_i + 5, hi)
    i = int(np.argmax(prof[a:b + 1])) + a
    # A step edge: half of the plateau contrast, crossed on the outer flank.
    level = 0.5 * prof[i]
    j = i
    while 0 <= j + direction < k and prof[j + direction] > level:
        j += direction
    n = j + direction
    if not 0 <= n < k:
        return float("nan"), 0.0
    y0, y1 = prof[j], prof[n]
    frac = (y0 - level) / (y0 - y1) if y0 != y1 else 0.5
    return float(j + direction * frac), 0.0


def _rim_shift(prof, i, direction):
    """How far the body pulls the maximum of a rim line inwards (px, >= 0).

    The outline carries a rim line (Gaussian, width w) and the body contrast B starts
    there as a step, smoothed over about a pixel.  The slope of that step moves the
    maximum of rim + body inwards by about ``B w^2 / R`` (R the rim's height), as
    long as that stays within the step's half-width (0.5 px).  B is the body 3-5 px
    inside, R the peak minus B / 2, and w from the outer flank: the half-height
    crossing of the rim lies 1.18 w outside its centre.
    """
    k = len(prof)
    inner = sorted(float(prof[j]) for j in (i - 3 * direction, i - 4 * direction, i - 5 * direction) if 0 <= j < k)
    if not inner:
        return 0.0
    m = len(inner) // 2  # the median of 1-3 values (np.median's call costs more than the rest)
    body = max(inner[m] if len(inner) % 2 else 0.5 * (inner[m - 1] + inner[m]), 0.0)
    rim = prof[i] - 0.5 * body
    if rim <= 0:
        return 0.0
    level = 0.5 * prof[i]
    j = i
    while 0 <= j + direction < k and prof[j + direction] > level:
        j += direction
    n = j + direction
    if not 0 <= n < k or prof[j] == prof[n]:
        return 0.0
    half = abs(j - i) + (prof[j] - level) / (prof[j] - prof[n])
    w = half / 1.1774
    return float(body * w * w / rim)


def dimple_position(u, prof, u_tail, u_nose, noise):
    """Rear surface of a cup-shaped cell on its axis line: the kink of the body contrast.

    Seen from above, the axis row of a croissant crosses the hole of its cup behind
    the bottom of the dimple; the hole closes at the bottom, so the projected
    thickness (and the body contrast) rises steeply towards it and then falls slowly
    to the nose.  A continuous two-segment line ``a + b1 (u - k)`` (u < k),
    ``a + b2 (u - k)`` (u >= k) is fitted by least squares for kinks k on a 0.05 px
    grid between the rims, and the best k counts when the slope drops there by more
    than 3 standard errors and the rear segment rises by more than 3; k is then
    refined by fitting a blurred cusp (see ``_cusp_fit``).

    Parameters
    ----------
    u : (K,) ndarray
        Downstream coordinate of the samples (px), increasing.
    prof : (K,) ndarray
        Contrast along the axis line (a mean over frames: the feature is faint).
    u_tail, u_nose : float
        The cell's outer edges (px).
    noise : float
        Standard deviation of one sample of ``prof``, treated as independent per px.

    Returns
    -------
    k : float
        Position of the rear surface (px, in ``u``), or NaN when no kink stands out
        (a convex body, or too much noise).
    """
    if not (np.isfinite(u_tail) and np.isfinite(u_nose)) or u_nose - u_tail < 10:
        return float("nan")
    # Stay clear of the rim lines: between the lowest body contrast 2-6 px inside
    # each rim.
    near = (u >= u_tail + 2.0) & (u <= u_tail + 6.0)
    front = (u >= u_nose - 6.0) & (u <= u_nose - 2.0)
    if not near.any() or not front.any():
        return float("nan")
    u_a = u[near][int(np.argmin(prof[near]))]
    u_b = u[front][int(np.argmin(prof[front]))]
    sel = (u >= u_a) & (u <= u_b)
    if sel.sum() < 5 or u_b - u_a < 4.0:
        return float("nan")
    uu, y = u[sel], prof[sel]
    step = float(np.median(np.diff(uu)))
    ks = np.arange(uu[0] + 1.0, uu[-1] - 0.75 + 1e-9, 0.05)
    if ks.size == 0:
        return float("nan")
    d = uu[None, :] - ks[:, None]
    X = np.stack([np.ones_like(d), np.minimum(d, 0.0), np.maximum(d, 0.0)], -1)  # (K, n, 3)
    XtX = np.einsum("kni,knj->kij", X, X)
    Xty = np.einsum("kni,n->ki", X, y)
    coef = np.linalg.solve(XtX + 1e-12 * np.eye(3), Xty[..., None])[..., 0]
    sse = np.sum((np.einsum("kni,ki->kn", X, coef) - y[None, :]) ** 2, axis=1)
    j = int(np.argmin(sse))
    # Samples closer than 1 px are not independent: the noise per sample grows.
    cov = np.linalg.inv(XtX[j]) * noise**2 / min(step, 1.0)
    b1, b2 = coef[j, 1], coef[j, 2]
    se_drop = math.sqrt(max(cov[1, 1] + cov[2, 2] - 2 * cov[1, 2], 1e-30))
    if not (b1 - b2 > 3.0 * se_drop and b1 > 3.0 * math.sqrt(cov[1, 1])):
        return float("nan")
    return _cusp_fit(uu, y, float(ks[j]))


def _cusp_fit(u, y, k0):
    """Refine a dimple kink with a blurred cusp model; falls back to ``k0``.

    Near the bottom of a smooth cup its depth grows as the square of the distance
    from the axis, so the hole the axis row crosses behind the bottom is as wide as
    the square root of the distance behind it: the projected thickness, and to first
    order the contrast, is ``c0 - a sqrt(k - u)`` behind the bottom k and
    ``c0 - b (u - k)`` in front of it.  That profile, blurred by a Gaussian (sigma
    free in 0.2-3 px: optics, motion, pixel and the averaging of frames), is fitted by
    least squares.  The kink of a two-segment line alone lies forward of k by about
    one blur width, because the steep side of the cusp is behind it.
    """
    fine = np.arange(u[0] - 4.0, u[-1] + 4.0, 0.05)
    u = np.ascontiguousarray(u, dtype=np.float64)

    def model(p):
        c0, a, b, k, s = (float(v) for v in p)
        return _cusp_model(u, fine, c0, a, b, k, _gauss_weights(s / 0.05))

    p0 = [float(y.max()), max(float(np.ptp(y)) / 2.0, 1e-4), 0.0, k0, 0.7]
    lo = [-1.0, 0.0, -1.0, u[0], 0.2]
    hi = [2.0, 2.0, 1.0, u[-1], 3.0]
    try:
        r = optimize.least_squares(lambda p: model(p) - y, p0, bounds=(lo, hi))
    except (ValueError, np.linalg.LinAlgError):  # pragma: no cover - degenerate input
        return k0
    k = float(r.x[3])
    if not r.success or not (u[0] + 0.5 < k < u[-1] - 0.5) or abs(k - k0) > 2.0:
        return k0
    return k


def _cusp_model_numpy(u, fine, p):
    """The blurred cusp of :func:`_cusp_fit` at ``u``, as numpy and scipy compute it
    (what :func:`_cusp_model` computes, compiled, in the same operations and order)."""
    c0, a, b, k, s = p
    f = c0 - a * np.sqrt(np.clip(k - fine, 0.0, None)) - b * np.clip(fine - k, 0.0, None)
    return np.interp(u, fine, ndimage.gaussian_filter1d(f, s / 0.05, mode="nearest"))


@functools.lru_cache(maxsize=64)
def _gauss_weights(sigma):
    """``gaussian_filter1d``'s weights for ``sigma`` (radius 4 sigma), as scipy makes them."""
    lw = int(4.0 * float(sigma) + 0.5)
    x = np.arange(-lw, lw + 1)
    phi = np.exp(-0.5 / (sigma * sigma) * x**2)
    w = np.ascontiguousarray((phi / phi.sum())[::-1])
    w.flags.writeable = False
    return w


@numba.njit(cache=True, nogil=True)
def _cusp_model(u, fine, c0, a, b, k, w):
    """``np.interp(u, fine, gaussian_filter1d(f, sigma, mode="nearest"))`` of the cusp
    ``f = c0 - a sqrt(max(k - fine, 0)) - b max(fine - k, 0)``, with the filter's
    weights ``w``: scipy's correlation for a symmetric kernel (the centre times its
    weight, then each pair of samples summed and times its weight, outermost last)
    and numpy's interpolation, operation for operation.  The model is evaluated some
    fifty times per fit, and numpy's and scipy's per-call costs were most of it."""
    n = fine.size
    r = (w.size - 1) // 2
    g = np.empty(n + 2 * r)  # the cusp, extended by its edge values (mode "nearest")
    for i in range(n):
        g[r + i] = c0 - a * math.sqrt(max(k - fine[i], 0.0)) - b * max(fine[i] - k, 0.0)
    for i in range(r):
        g[i] = g[r]
        g[n + r + i] = g[n + r - 1]
    sm = np.empty(n)
    for i in range(n):
        sm[i] = g[i + r] * w[r]
    for d in range(r, 0, -1):
        wd = w[r + d]
        for i in range(n):
            sm[i] += (g[i + r - d] + g[i + r + d]) * wd
    out = np.empty(u.size)
    for q in range(u.size):
        v = u[q]
        if v < fine[0]:
            out[q] = sm[0]
            continue
        if v >= fine[n - 1]:
            out[q] = sm[n - 1]
            continue
        lo, hi = 0, n - 1
        while hi - lo > 1:
            m = (lo + hi) // 2
            if fine[m] <= v:
                lo = m
            else:
                hi = m
        if fine[lo] == v:
            out[q] = sm[lo]
            continue
        slope = (sm[lo + 1] - sm[lo]) / (fine[lo + 1] - fine[lo])
        res = slope * (v - fine[lo]) + sm[lo]
        if np.isnan(res):
            res = slope * (v - fine[lo + 1]) + sm[lo + 1]
            if np.isnan(res) and sm[lo] == sm[lo + 1]:
                res = sm[lo]
        out[q] = res
    return out


def _parabola(p, i):
    a, b, c = p[i - 1], p[i], p[i + 1]
    den = a - 2 * b + c
    return 0.0 if den >= 0 else 0.5 * (a - c) / den


def _rim_peaks(prof, lo, hi, noise):
    """Positions (sub-pixel index into prof) of the strong rim lines on the line.

    Local maxima above 60 % of the largest that stand out of their surroundings by
    a prominence of at least a quarter of the largest and 4 noise sigmas (the body of
    a thick cell is flat with noise bumps, not rims).
    """
    seg = prof[max(lo - 1, 0):hi + 2]
    off = max(lo - 1, 0)
    if seg.size < 3 or seg.max() <= 3 * noise:
        return np.array([], float)
    top = float(seg.max())
    peaks = _find_peaks(np.ascontiguousarray(seg, dtype=np.float64), 0.6 * top, max(0.25 * top, 4 * noise), 3)
    return np.array([_gauss_vertex(prof, off + i) for i in peaks], float)


@numba.njit(cache=True, nogil=True)
def _find_peaks(x, hmin, pmin, distance):
    """``scipy.signal.find_peaks(x, height=hmin, prominence=pmin, distance=distance)[0]``.

    The same steps as scipy (local maxima, flat tops at their middle; then the height,
    the distance by priority of height, and the prominence over the whole signal),
    compiled: scipy's call costs ~0.4 ms, a third of a cell's measurement time.  (Only
    two peaks of exactly equal height closer than ``distance`` may be resolved the
    other way: scipy's sort of more than 16 peaks is not stable.)
    """
    n = x.size
    cand = np.empty(n, np.int64)
    m = 0
    i = 1
    while i < n - 1:
        if x[i - 1] < x[i]:
            ahead = i + 1
            while ahead < n - 1 and x[ahead] == x[i]:
                ahead += 1
            if x[ahead] < x[i]:
                cand[m] = (i + ahead - 1) // 2
                m += 1
                i = ahead
        i += 1
    peaks = np.empty(m, np.int64)
    k = 0
    for j in range(m):
        if x[cand[j]] >= hmin:
            peaks[k] = cand[j]
            k += 1
    peaks = peaks[:k]
    keep = np.ones(k, np.bool_)
    order = np.argsort(x[peaks], kind="mergesort")  # stable, as numpy's sort of < 16 items
    for q in range(k - 1, -1, -1):
        j = order[q]
        if not keep[j]:
            continue
        a = j - 1
        while a >= 0 and peaks[j] - peaks[a] < distance:
            keep[a] = False
            a -= 1
        a = j + 1
        while a < k and peaks[a] - peaks[j] < distance:
            keep[a] = False
            a += 1
    out = np.empty(k, np.int64)
    c = 0
    for j in range(k):
        if not keep[j]:
            continue
        p = peaks[j]
        left = x[p]
        i = p
        while i >= 0 and x[i] <= x[p]:
            if x[i] < left:
                left = x[i]
            i -= 1
        right = x[p]
        i = p
        while i < n and x[i] <= x[p]:
            if x[i] < right:
                right = x[i]
            i += 1
        if x[p] - max(left, right) >= pmin:
            out[c] = p
            c += 1
    return out[:c]


@numba.njit(cache=True, nogil=True)
def _mirror_asymmetry(signed, own, yy, xx, mrows):
    """``sum|c - c'| / sum(c + c')`` over a cell's pixels, c' its contrast at the mirror row.

    ``c = max(signed, 0)`` on the cell's pixels (rows ``yy``, columns ``xx`` of the box),
    ``c'`` that of the cell (0 off its mask) at rows ``mrows``, same columns, read
    bilinearly (0 beyond the box's rows); pixels whose mirror (nearest pixel) is off the
    mask add their whole ``c``.  The values of ``map_coordinates`` (order 1 and 0,
    mode "constant") in one loop, summed in double precision.
    """
    rows = signed.shape[0]
    num = 0.0
    den = 0.0
    for k in range(yy.size):
        c = xx[k]
        cv = max(float(signed[yy[k], c]), 0.0)
        r = mrows[k]
        cm = 0.0
        inside = False
        if 0.0 <= r <= rows - 1.0:
            r0 = min(int(r), rows - 1)
            r1 = min(r0 + 1, rows - 1)
            f = r - r0
            v0 = max(float(signed[r0, c]), 0.0) if own[r0, c] else 0.0
            v1 = max(float(signed[r1, c]), 0.0) if own[r1, c] else 0.0
            cm = (1.0 - f) * v0 + f * v1
            inside = own[int(math.floor(r + 0.5)), c]
        den += cv + cm
        num += abs(cv - cm) if inside else cv
    return min(num / den, 1.0) if den > 0 else 0.0


@numba.njit(cache=True, nogil=True)
def _band_profile(image, line, xs, half):
    """Mean over the rows ``line + o`` (o = -half..half) of ``image`` along ``xs``.

    Bilinear, clamped at the image's edges: the mean of
    ``map_coordinates(image, [line + o, xs], order=1, mode="nearest")`` over o, each
    value rounded to the image's dtype as map_coordinates returns it.
    """
    rows, cols = image.shape
    out = np.zeros(xs.size)
    cast = np.empty(1, image.dtype)
    for j in range(xs.size):
        c = min(max(xs[j], 0.0), cols - 1.0)
        c0 = min(int(c), cols - 1)
        c1 = min(c0 + 1, cols - 1)
        fc = c - c0
        acc = 0.0
        for o in range(-half, half + 1):
            r = min(max(line[j] + o, 0.0), rows - 1.0)
            r0 = min(int(r), rows - 1)
            r1 = min(r0 + 1, rows - 1)
            fr = r - r0
            v = ((1.0 - fr) * ((1.0 - fc) * image[r0, c0] + fc * image[r0, c1])
                 + fr * ((1.0 - fc) * image[r1, c0] + fc * image[r1, c1]))
            cast[0] = v
            acc += cast[0]
        out[j] = acc / (2 * half + 1)
    return out


def _measure(yy, xx, *, signed, sig_c, axis_y, tilt, band_px, down, cols, on_axis=True, clip=(-np.inf, np.inf),
             noise_finite=False):
    """Measurements of one cell given its pixels (rows yy, columns xx).

    ``clip``: columns beyond which the axial profile is zeroed (the neighbours of a
    cell cut out of a train).  ``noise_finite``: ``sig_c`` has no NaN.
    """
    rows = signed.shape[0]
    area = int(yy.size)
    xc, yc, x0, x1, y0, y1, mu20, mu02, mu11, mean_c = _moments(yy, xx, signed)
    x0, x1, y0, y1 = int(x0), int(x1), int(y0), int(y1)
    partial_lo = x0 <= 0
    partial_hi = x1 >= cols - 1
    # The cell's own box, with room for the mirror image and the profile.
    c0, c1 = max(x0 - 10, 0), min(x1 + 11, cols)
    own = np.zeros((rows, c1 - c0), bool)
    own[yy, xx - c0] = True
    # Mirror asymmetry about the channel axis and the centroid's offset from it.
    ay = float(axis_y(xc))
    mirror_rows = 2.0 * axis_y(xx.astype(float)) - yy
    asym = _mirror_asymmetry(signed[:, c0:c1], own, yy, xx - c0, np.asarray(mirror_rows, float))
    skew = 0.5 * math.degrees(math.atan2(2 * mu11, abs(mu20 - mu02) + 1e-12))
    if mu20 < mu02:
        skew = -skew  # principal axis nearest y: its rotation has the opposite sign
    skew -= math.degrees(math.atan(tilt)) if mu20 >= mu02 else -math.degrees(math.atan(tilt))
    # Axial profile along the channel axis (no walls: the centroid's row), averaged
    # over the band rows.
    xs = np.arange(max(x0 - 8, 0), min(x1 + 9, cols), dtype=float)
    line = np.ascontiguousarray(axis_y(xs) if on_axis else yc + tilt * (xs - xc), dtype=np.float64)
    prof = _band_profile(signed, line, xs, int(band_px))
    noise = _median(sig_c[y0:y1 + 1, x0:x1 + 1], noise_finite) / math.sqrt(2 * band_px + 1)
    args = (prof, signed, own, c0, line, xs, int(band_px), noise, mean_c, float(clip[0]), float(clip[1]))
    _, wide, lo, _, e_hi, s_hi, e_lo, s_lo, rims = (_axis_edges if np.isfinite(prof).all() else _axis_python)(*args)
    nose = tail = float("nan")
    if lo >= 0:
        # Where the line crosses the outline obliquely, the rim looks wider along it
        # by 1 / cos(angle): the formula's shift from the width along the line is
        # 1 / cos^2 too large across the outline, where it is capped at the step's
        # half-width (0.5 px), and the shift across the outline is 1 / cos larger along
        # the line (see _rim_shift).
        # (only where it changes the edge: not for a step edge, shift 0, nor for an
        # edge cut by the border, which is NaN)
        nan = float("nan")
        cos_hi, cos_lo = _crossing_cos(signed, [e_hi if s_hi != 0 and not partial_hi else nan,
                                                e_lo if s_lo != 0 and not partial_lo else nan], xs, line)
        e_hi += math.copysign(min(abs(s_hi) * cos_hi**2, 0.5), s_hi) / cos_hi
        e_lo += math.copysign(min(abs(s_lo) * cos_lo**2, 0.5), s_lo) / cos_lo
        if partial_hi:
            e_hi = float("nan")
        if partial_lo:
            e_lo = float("nan")
        nose_i, tail_i = (e_hi, e_lo) if down > 0 else (e_lo, e_hi)
        nose = float(xs[0] + nose_i) if np.isfinite(nose_i) else float("nan")
        tail = float(xs[0] + tail_i) if np.isfinite(tail_i) else float("nan")
    return {
        "x": xc, "y": yc, "nose_x": nose, "rear_x": tail, "tail_x": tail,
        "area": area, "extent_y": int(y1 - y0 + 1), "asymmetry": asym, "offset_y": yc - ay,
        "skew_deg": float(skew), "contrast": mean_c,
        "partial": bool(partial_lo or partial_hi), "n_rims": int(rims.size), "rims": rims,
        "profile_x0": float(xs[0]), "profile": wide.astype(np.float32),
        "profile_noise": noise * math.sqrt((2 * band_px + 1) / (6 * band_px + 1)),
    }


def _axis_python(prof, signed, own, c0, line, xs, half, noise, mean_c, clip0, clip1):
    """:func:`_axis_edges` in Python and numpy, for a profile that is not finite
    everywhere (NaN pixels in the frame), whose comparisons and maxima the compiled
    version does not reproduce."""
    # the mask's extent on the line itself (the outer band rows reach further where
    # the line crosses the outline obliquely)
    inm = ndimage.map_coordinates(own.astype(float), [line, xs - c0], order=0, mode="constant")
    on = np.flatnonzero(inm > 0)
    if on.size and prof[on].max() < max(5.0 * noise, 0.5 * mean_c):
        # Only the blurred halo of the outline reaches the axis: the cell does not
        # cross it (nose and tail NaN, as in the truth of ptv.synth).
        on = on[:0]
    if not on.size:
        return prof, np.zeros_like(prof), -1, -1, float("nan"), 0.0, float("nan"), 0.0, np.array([], float)
    lo, hi = int(on[0]), int(on[-1])
    # Keep the profile to this cell: zero beyond 3 px outside its own mask.
    keep = np.zeros_like(prof, bool)
    keep[max(lo - 3, 0):hi + 4] = True
    keep &= (xs >= clip0) & (xs <= clip1)
    prof = np.where(keep, prof, 0.0)
    e_hi, s_hi = _outer_edge(prof, lo, hi, +1, noise)
    e_lo, s_lo = _outer_edge(prof, lo, hi, -1, noise)
    rims = _rim_peaks(prof, lo, hi, noise) + xs[0]
    # The dimple is a faint feature: a wider band (it moves little across rows),
    # kept for the track, which averages it over frames (dimple_position).
    wide = np.where(keep, _band_profile(signed, line, xs, 3 * half), 0.0)
    return prof, wide, lo, hi, e_hi, s_hi, e_lo, s_lo, rims


def _crossing_cos(image, idx, xs, line):
    """|cos| of the angle between the line and the outline's normal at profile indices.

    The gradient of the image smoothed by a Gaussian (sigma 1 px) on a small patch
    around each point (OpenCV's blur and Sobel, as ``scipy.ndimage.gaussian_filter``
    and ``sobel`` with mode "reflect", a fraction of their call overhead), read
    bilinearly at the point.
    """
    out = []
    for i in idx:
        if not np.isfinite(i):
            out.append(1.0)
            continue
        j = min(max(int(math.floor(i)), 0), xs.size - 2) if xs.size > 1 else 0
        f = min(max(i - j, 0.0), 1.0) if xs.size > 1 else 0.0  # np.interp at i (clamped)
        x = float(xs[j] + f * (xs[min(j + 1, xs.size - 1)] - xs[j]))
        y = float(line[j] + f * (line[min(j + 1, xs.size - 1)] - line[j]))
        r0, c0 = int(max(y - 4, 0)), int(max(x - 4, 0))
        patch = np.ascontiguousarray(image[r0:int(y) + 6, c0:int(x) + 6], dtype=np.float64)
        if min(patch.shape) < 3:
            out.append(1.0)
            continue
        sm = cv2.GaussianBlur(patch, (9, 9), 1.0, borderType=cv2.BORDER_REFLECT)
        gx = cv2.Sobel(sm, cv2.CV_64F, 1, 0, ksize=3, borderType=cv2.BORDER_REFLECT)
        gy = cv2.Sobel(sm, cv2.CV_64F, 0, 1, ksize=3, borderType=cv2.BORDER_REFLECT)
        vx, vy = _bilinear2(gx, gy, y - r0, x - c0)
        norm = math.hypot(vx, vy)
        out.append(abs(vx) / norm if norm > 0 else 1.0)
    return out


@numba.njit(cache=True, nogil=True)
def _bilinear2(a, b, py, px):
    """``a`` and ``b`` (same shape) at (py, px) by bilinear interpolation, clamped to
    the array (mode "nearest")."""
    h, w = a.shape
    py, px = _pymin(_pymax(py, 0.0), h - 1.0), _pymin(_pymax(px, 0.0), w - 1.0)
    i = min(int(py), h - 2) if h > 1 else 0
    j = min(int(px), w - 2) if w > 1 else 0
    fy, fx = py - i, px - j
    i1, j1 = min(i + 1, h - 1), min(j + 1, w - 1)
    va = (1 - fy) * ((1 - fx) * a[i, j] + fx * a[i, j1]) + fy * ((1 - fx) * a[i1, j] + fx * a[i1, j1])
    vb = (1 - fy) * ((1 - fx) * b[i, j] + fx * b[i, j1]) + fy * ((1 - fx) * b[i1, j] + fx * b[i1, j1])
    return float(va), float(vb)


# -- the axial measurement, compiled --------------------------------------------------------
# The same steps as _outer_edge, _rim_shift, _gauss_vertex and _rim_peaks (which
# _measure runs instead on a profile that is not finite everywhere), one for one in
# double precision: those are loops over a few dozen samples, whose Python and numpy
# scalar overhead was most of a cell's measurement time.  Python's min and max are
# spelled out (they keep the first argument on ties, -0.0 included).


@numba.njit(cache=True, nogil=True)
def _pymax(a, b):
    return b if b > a else a


@numba.njit(cache=True, nogil=True)
def _pymin(a, b):
    return b if b < a else a


@numba.njit(cache=True, nogil=True)
def _nb_gauss_vertex(p, i):
    """:func:`_gauss_vertex`, compiled."""
    if i <= 0 or i >= p.size - 1:
        return float(i)
    a, b, c = p[i - 1], p[i], p[i + 1]
    if a > 0 and b > 0 and c > 0:
        a, b, c = math.log(a), math.log(b), math.log(c)
    den = a - 2 * b + c
    if den >= 0:
        return float(i)
    return float(i + _pymin(_pymax(0.5 * (a - c) / den, -0.5), 0.5))


@numba.njit(cache=True, nogil=True)
def _nb_rim_shift(prof, i, direction):
    """:func:`_rim_shift`, compiled (for a finite profile)."""
    k = prof.size
    inner = np.empty(3)
    m = 0
    for s in (3, 4, 5):
        j = i - s * direction
        if 0 <= j < k:
            inner[m] = prof[j]
            m += 1
    if m == 0:
        return 0.0
    for _ in range(m - 1):  # sorted(): a stable bubble sort of at most 3 values (np.sort compiles slowly)
        for q in range(m - 1):
            if inner[q] > inner[q + 1]:
                inner[q], inner[q + 1] = inner[q + 1], inner[q]
    h = m // 2
    med = inner[h] if m % 2 else 0.5 * (inner[h - 1] + inner[h])
    body = _pymax(med, 0.0)
    rim = prof[i] - 0.5 * body
    if rim <= 0:
        return 0.0
    level = 0.5 * prof[i]
    j = i
    while 0 <= j + direction < k and prof[j + direction] > level:
        j += direction
    n = j + direction
    if not 0 <= n < k or prof[j] == prof[n]:
        return 0.0
    half = abs(j - i) + (prof[j] - level) / (prof[j] - prof[n])
    w = half / 1.1774
    return float(body * w * w / rim)


@numba.njit(cache=True, nogil=True)
def _nb_outer_edge(prof, lo, hi, direction, noise):
    """:func:`_outer_edge`, compiled (for a finite profile)."""
    k = prof.size
    edge_i = hi if direction > 0 else lo
    if direction > 0:
        a, b = _pymax(edge_i - 10, lo), _pymin(edge_i + 2, k - 1)
    else:
        a, b = _pymax(edge_i - 2, 0), _pymin(edge_i + 10, hi)
    if b < a:
        return np.nan, 0.0
    top = prof[a]
    for i in range(a + 1, b + 1):
        top = _pymax(top, prof[i])
    n_i = b - a + 1
    for q in range(n_i):
        i = b - q if direction > 0 else a + q
        if not (0 < i < k - 1 and prof[i] > prof[i - 1] and prof[i] >= prof[i + 1] and prof[i] >= 0.6 * top):
            continue
        if not (lo < i < hi or a < i < b):
            continue
        inner = prof[i - 4 * direction] if 0 <= i - 4 * direction < k else prof[i]
        if prof[i] - inner > 2.0 * noise:
            return _nb_gauss_vertex(prof, i), direction * _nb_rim_shift(prof, i, direction)
        break
    if direction > 0:
        a = _pymax(edge_i - 5, lo)
    else:
        b = _pymin(edge_i + 5, hi)
    i = a
    for j in range(a + 1, b + 1):  # np.argmax: the first of equal maxima
        if prof[j] > prof[i]:
            i = j
    level = 0.5 * prof[i]
    j = i
    while 0 <= j + direction < k and prof[j + direction] > level:
        j += direction
    n = j + direction
    if not 0 <= n < k:
        return np.nan, 0.0
    y0, y1 = prof[j], prof[n]
    frac = (y0 - level) / (y0 - y1) if y0 != y1 else 0.5
    return float(j + direction * frac), 0.0


@numba.njit(cache=True, nogil=True)
def _nb_rim_peaks(prof, lo, hi, noise):
    """:func:`_rim_peaks`, compiled (for a finite profile)."""
    off = _pymax(lo - 1, 0)
    seg = prof[off:hi + 2].copy()
    if seg.size < 3:
        return np.empty(0)
    top = seg[0]
    for v in seg[1:]:
        top = _pymax(top, v)
    if top <= 3 * noise:
        return np.empty(0)
    peaks = _find_peaks(seg, 0.6 * top, _pymax(0.25 * top, 4 * noise), 3)
    out = np.empty(peaks.size)
    for q in range(peaks.size):
        out[q] = _nb_gauss_vertex(prof, off + peaks[q])
    return out


@numba.njit(cache=True, nogil=True)
def _axis_edges(prof, signed, own, c0, line, xs, half, noise, mean_c, clip0, clip1):
    """The axial profile of a cell and its edges (:func:`_measure`'s middle part).

    ``own``: the cell's mask over all rows and the columns from ``c0``; ``line``: the
    axis row at the columns ``xs``.  Returns ``(prof, wide, lo, hi, e_hi, s_hi, e_lo,
    s_lo, rims)``: the profiles over ``2 half + 1`` and ``6 half + 1`` rows (zeroed
    beyond 3 px outside the mask on the line and outside ``clip0..clip1``), the first
    and last index of the mask on the line (-1, -1 when the cell does not cross it:
    then the rest is NaN, zero and empty), the outer edges with their rim shifts
    (indices into the profile; :func:`_outer_edge`) and the strong rim lines (columns).
    ``prof``: ``_band_profile(signed, line, xs, half)``, finite (zeroed here in place).
    """
    k = xs.size
    rows, w = own.shape
    # the mask's extent on the line itself: own at the nearest pixel (map_coordinates,
    # order 0, mode "constant": 0 outside [0, n - 1])
    lo = -1
    hi = -1
    pmax = -np.inf
    for j in range(k):
        r = line[j]
        c = xs[j] - c0
        if 0.0 <= r <= rows - 1.0 and 0.0 <= c <= w - 1.0:
            if own[int(math.floor(r + 0.5)), int(math.floor(c + 0.5))]:
                if lo < 0:
                    lo = j
                    pmax = prof[j]
                else:
                    pmax = _pymax(pmax, prof[j])
                hi = j
    if lo >= 0 and pmax < _pymax(5.0 * noise, 0.5 * mean_c):
        # only the blurred halo of the outline reaches the axis: the cell does not cross it
        lo = -1
        hi = -1
    if lo < 0:
        return prof, np.zeros(k), -1, -1, np.nan, 0.0, np.nan, 0.0, np.empty(0)
    for j in range(k):
        if not (_pymax(lo - 3, 0) <= j < hi + 4 and xs[j] >= clip0 and xs[j] <= clip1):
            prof[j] = 0.0
    e_hi, s_hi = _nb_outer_edge(prof, lo, hi, 1, noise)
    e_lo, s_lo = _nb_outer_edge(prof, lo, hi, -1, noise)
    rims = _nb_rim_peaks(prof, lo, hi, noise) + xs[0]
    wide = _band_profile(signed, line, xs, 3 * half)
    for j in range(k):
        if not (_pymax(lo - 3, 0) <= j < hi + 4 and xs[j] >= clip0 and xs[j] <= clip1):
            wide[j] = 0.0
    return prof, wide, lo, hi, e_hi, s_hi, e_lo, s_lo, rims


def _split_columns(m):
    """Columns at which to cut a component that holds a train of touching cells, and
    whether the cut is on a shared rim.

    Its axis line crosses 2 rim lines per cell: with 2n rims (cells apart, or their
    silhouettes overlapping) the cut lies at the weakest contrast between rims 2k
    and 2k + 1; with an odd count, touching cells share a rim, and the cut is at the
    shared one (the strongest of the interior rims, where two rim lines add up).
    """
    rims = m["rims"]
    if rims.size < 3:
        return [], False
    prof = m["profile"]
    x0 = m["profile_x0"]
    if rims.size % 2 == 0:
        cuts = []
        for k in range(1, rims.size - 1, 2):
            a, b = int(round(rims[k] - x0)), int(round(rims[k + 1] - x0))
            seg = prof[a:b + 1]
            cuts.append(x0 + a + int(np.argmin(seg)) if seg.size else 0.5 * (rims[k] + rims[k + 1]))
        return [float(c) for c in cuts], False
    inner = rims[1:-1]
    heights = prof[np.clip(np.round(inner - x0).astype(int), 0, prof.size - 1)]
    return [float(inner[int(np.argmax(heights))])], True


def detect_cells(frame, background, walls=None, *, frame_index=0, polarity="both", threshold=5.0,
                 smooth_px=1.0, min_area_px=None, um_per_px=None, band_px=1, flow_direction="+x",
                 saturation=None):
    """Segment the cells of one frame and measure them.

    Parameters
    ----------
    frame : (M, N) array_like
        One greyscale frame (any dtype).
    background : Background
        From :func:`estimate_background` for the same video.
    walls : ChannelWalls, optional
        From :func:`find_walls`; without it (or when it is falsy) the whole image is
        the channel and its axis is the middle row.
    frame_index : int
        Written to the ``frame`` column.
    polarity : {"both", "dark", "bright"}
        Cells darker, brighter, or either (``|residual|``) than the background.
    threshold : float
        Detection threshold in units of the smoothed residual's noise.
    smooth_px : float
        Gaussian smoothing of the residual before thresholding (px).
    min_area_px : float, optional
        Smallest cell (px).  Default: 6 um^2 with ``um_per_px``, else 100 px (a
        250 nm tracer's spot covers 20-70 px above the threshold; a cell 600-900 px).
    um_per_px : float, optional
        Pixel size, for the default ``min_area_px``.
    band_px : int
        The axial profile averages ``2 band_px + 1`` rows about the channel axis.
    flow_direction : {"+x", "-x"}
        Downstream direction: the nose is the downstream edge.
    saturation : float, optional
        Value of a clipped pixel (default: the dtype's maximum for integer frames).
        A frame with more than half of its channel pixels clipped yields no cells.

    Returns
    -------
    cells : DataFrame
        One row per cell (``CELL_COLUMNS``); positions in px (x = column, y = row):

        ``x, y``: mask centroid; ``nose_x, tail_x``: downstream and upstream outer
        edges on the channel axis (with ``walls``; without them on the row through
        the centroid; NaN where the axis misses the cell); ``rear_x``: rear surface
        on the axis (the outline here, see the module notes); ``area`` (px, the thresholded mask,
        which includes the rim's outer flank), ``extent_y`` (rows spanned, px);
        ``asymmetry``: ``sum|c(y) - c(y')| / sum(c(y) + c(y'))`` over the cell with
        ``y'`` the mirror row about the channel axis (0 for a mirror-symmetric cell,
        1 for one entirely on one side); ``offset_y``: centroid minus axis row (px);
        ``skew_deg``: rotation of the mask's principal axes from x and y (degrees,
        0 for a mirror-symmetric cell); ``contrast``: mean ``(B - I) / B`` in the
        mask; ``partial``: the cell touches the left or right image border (its
        cut edge is NaN); ``n_rims``: strong rim lines on the axis line (2 for one
        cell, 3-4 when two cells overlap or touch); ``split``: cut out of a
        component of touching cells; ``label``: its value in ``labels``;
        ``profile_x0, profile, profile_noise``: the axial contrast profile (7
        rows), its first column and the noise of one sample.
    labels : (M, N) int32 ndarray
        0 for the background, ``label`` inside each cell.

    Notes
    -----
    Frames with more than half of the channel clipped give an empty table.
    """
    rows, _, labels = _detect(frame, background, walls, frame_index=frame_index, polarity=polarity,
                           threshold=threshold, smooth_px=smooth_px, min_area_px=min_area_px,
                           um_per_px=um_per_px, band_px=band_px, flow_direction=flow_direction,
                           saturation=saturation)
    return _table(rows), labels


def detect_cells_block(frames, background, walls=None, *, start=0, margin_px=None, body_px=BODY_PX, **options):
    """:func:`detect_cells` on a block of frames: one table, a stack of label images.

    The same cells and labels as :func:`detect_cells` frame by frame (``frame`` =
    ``start + k``), without a DataFrame per frame; with ``margin_px`` also the
    near-label images of :func:`near_labels`.

    Parameters
    ----------
    frames : (T, M, N) array_like
        Consecutive frames.
    background, walls
        As for :func:`detect_cells`.
    start : int
        Index of the first frame (the ``frame`` column).
    margin_px : float, optional
        Also return ``near_labels(labels[k], margin_px, body_px=body_px)`` for every
        frame.
    body_px : float
        For the near-label images only: the radius (px) of the disc that opens each
        cell's mask first, so that the margin follows the cell's body and not the
        bumps grown by tracers touching it (:func:`cell_bodies`).  The labels and the
        cells' measurements are not changed.
    **options
        Passed to :func:`detect_cells` (not ``frame_index``).

    Returns
    -------
    cells : DataFrame
        ``CELL_COLUMNS``, the rows of all the frames in order.
    labels : (T, M, N) int32 ndarray
    near : (T, M, N) int32 ndarray or None
        None without ``margin_px``.
    """
    if "frame_index" in options:
        raise InputError("detect_cells_block numbers the frames from start: frame_index is not an option")
    block = np.asarray(frames)
    if block.ndim != 3:
        raise InputError(f"a block of frames must be 3-D (T, M, N), not of shape {block.shape}")
    # the label images are written in place, cell pixels only (a frame's worth of zeros
    # copied per frame was a tenth of the stage)
    labels = np.zeros(block.shape, np.int32)
    near = np.zeros(block.shape, np.int32) if margin_px is not None else None
    rows = []
    work = _Buffers()  # the per-frame scratch images, allocated once per block
    for k in range(block.shape[0]):
        r, parts, _ = _detect(block[k], background, walls, frame_index=int(start) + k, out=labels[k], work=work,
                              **options)
        rows.extend(r)
        if near is not None and r:
            _near_from_parts(parts, margin_px, body_px, near[k])
    return _table(rows), labels, near


def _detect(frame, background, walls=None, *, frame_index=0, polarity="both", threshold=5.0,
            smooth_px=1.0, min_area_px=None, um_per_px=None, band_px=1, flow_direction="+x",
            saturation=None, out=None, work=None):
    """Body of :func:`detect_cells`: the rows (dicts), the cells' pixels and the label image.

    ``parts``: ``(label, rows, columns)`` of each cell's pixels.  The label image is
    written into ``out`` (zeros, the frame's shape) when given, else into a new one.
    ``work``: the :class:`_Buffers` of the scratch images (reused across the frames of
    a block; nothing in the results refers to them).
    """
    work = _Buffers() if work is None else work
    if polarity not in _POLARITIES:
        raise InputError(f"polarity must be one of {_POLARITIES}, not {polarity!r}")
    if flow_direction not in ("+x", "-x"):
        raise InputError(f"flow_direction must be '+x' or '-x', not {flow_direction!r}")
    raw = np.asarray(frame)
    if raw.ndim != 2:
        raise InputError(f"a frame must be a 2-D image, not of shape {raw.shape}")
    if raw.shape != background.shape:
        raise InputError(f"frame shape {raw.shape} differs from the background's {background.shape}")
    rows, cols = raw.shape
    down = 1 if flow_direction == "+x" else -1
    integer = np.issubdtype(raw.dtype, np.integer)
    if saturation is None and integer:
        saturation = np.iinfo(raw.dtype).max
    bg, sig_c, sig_z, (bg_finite, sig_c_finite) = _background_arrays(background)
    if walls is not None and walls:
        inside, band = _channel(walls, raw.shape)
        tilt = walls.tilt
        axis_y = walls.axis_y
    else:
        inside, band = None, (0, rows)
        tilt = 0.0

        def axis_y(x):
            return np.full(np.shape(x), (rows - 1) / 2.0)
    labels = np.zeros(raw.shape, np.int32) if out is None else out
    if band[1] <= band[0]:
        return [], [], labels
    # Only the rows of the channel (2 px beyond the walls) can hold a cell: the
    # per-pixel work is done on them, plus enough rows for the smoothing to see the
    # same neighbourhood as on the whole frame (below, ``pad``).
    b0, b1 = band
    gain = _gain(raw[b0:b1], bg[b0:b1], inside[b0:b1] if inside is not None else None, saturation, integer,
                 bg_finite)
    if not gain > 0:  # also NaN: more than half of the channel clipped, or no usable pixel
        return [], [], labels
    pad = int(math.ceil(4.0 * smooth_px)) + 2 if smooth_px > 0 else 1
    p0, p1 = max(b0 - pad, 0), min(b1 + pad, rows)
    # The flat-fielded contrast (B - I) / B and the residual (B - I) / sigma of the
    # rows p0:p1 (its sign by the polarity) in one compiled pass, with numpy's dtypes
    # and roundings (float32 frame / float32 gain; the arrays' own promotions).
    contrast = work.get("contrast", raw.shape, np.float32)
    z = work.get("z", (p1 - p0, cols), np.result_type(np.float32, sig_z.dtype))
    _flatfield(raw, bg, sig_z, np.float32(gain), p0, p1, _POLARITIES.index(polarity), contrast, z)
    # OpenCV's separable filters, morphology, flood fill and labelling are several
    # times faster than scipy.ndimage's here.
    if smooth_px > 0:
        zs = cv2.GaussianBlur(z if z.dtype == np.float32 else z.astype(np.float32), (0, 0), smooth_px,
                              dst=work.get("zs", z.shape, np.float32), borderType=cv2.BORDER_REFLECT)
    else:
        zs = z
    zs_noise = 1.0 / (2.0 * math.sqrt(math.pi) * smooth_px) if smooth_px > 0 else 1.0
    thr = threshold * zs_noise
    # the comparison in numpy's type for ``zs > thr`` (a Python float takes zs's dtype)
    thr = np.result_type(zs, thr).type(thr)
    mask = work.get("mask", zs.shape, np.uint8)
    _threshold(zs, thr, inside[p0:p1] if inside is not None else _all_true(zs.shape), mask)
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, _SQUARE3, dst=work.get("opened", mask.shape, np.uint8))
    if min_area_px is None:
        min_area_px = 6.0 / um_per_px**2 if um_per_px else 100.0
    # the components big enough to be cells once their holes are filled, in raster
    # order of their first pixel (as ndimage.label numbers them), each one's pixels in
    # raster order
    words = mask.view(np.uint64) if mask.shape[1] % 8 == 0 and mask.flags.c_contiguous else _NO_WORDS
    yy_all, xx_all, offs = _big_components(mask, words, float(min_area_px), True)
    if offs.size == 1:
        return [], [], labels
    comps = [(yy_all[offs[q]:offs[q + 1]], xx_all[offs[q]:offs[q + 1]]) for q in range(offs.size - 1)]
    # Profiles of the cells' contrast use the polarity's sign (bright cells: -c).
    signed = contrast if polarity != "bright" else np.negative(contrast, out=contrast)
    geom = dict(signed=signed, sig_c=sig_c, axis_y=axis_y, tilt=tilt, band_px=band_px, down=down, cols=cols,
                on_axis=inside is not None, noise_finite=sig_c_finite)
    res = []
    parts_out = []
    next_label = 1
    for yy, xx in comps:
        yy = yy + p0
        parts = [(yy, xx)]
        whole = _measure(yy, xx, **geom)
        cuts, shared = _split_columns(whole) if whole["n_rims"] >= 3 else ([], False)
        clips = [(-np.inf, np.inf)]
        if cuts:
            edges = [-np.inf, *cuts, np.inf]
            # A shared rim belongs to both cells: their profiles keep 3 px beyond the cut.
            slack = 3.0 if shared else 0.0
            parts, clips = [], []
            for lo, hi in zip(edges[:-1], edges[1:]):
                sel = (xx >= lo) & (xx < hi)
                if sel.sum() >= 0.25 * min_area_px:
                    parts.append((yy[sel], xx[sel]))
                    clips.append((lo - slack, hi + slack))
        for (pyy, pxx), clip in zip(parts, clips):
            r = whole if len(parts) == 1 else _measure(pyy, pxx, clip=clip, **geom)
            labels[pyy, pxx] = next_label
            r.update(frame=int(frame_index), label=next_label, split=len(parts) > 1)
            parts_out.append((next_label, pyy, pxx))
            next_label += 1
            res.append(r)
    return res, parts_out, labels


def _evict(cache):
    """Drop the oldest entry of a small cache dict (none if another thread just did:
    the caches are shared by the threads that segment blocks at once)."""
    try:
        cache.pop(next(iter(cache)), None)
    except (StopIteration, RuntimeError):
        pass


_SQUARE3 = np.ones((3, 3), np.uint8)
_NO_WORDS = np.empty((0, 0), np.uint64)
_TRUE_CACHE = {}


def _all_true(shape):
    """A read-only all-True mask of ``shape`` (cached): the channel when there are no walls."""
    hit = _TRUE_CACHE.get(shape)
    if hit is None:
        if len(_TRUE_CACHE) >= 8:
            _evict(_TRUE_CACHE)
        hit = _TRUE_CACHE[shape] = np.ones(shape, bool)
        hit.flags.writeable = False
    return hit


def _median(a, finite=False):
    """``float(np.median(a))`` of a non-empty array, by one partition.

    np.median partitions at the two middle positions and at the end (for its NaN
    check), which costs several times one partition; the lower middle of an even
    count is the largest value below the upper one.  The mean of the two is taken in
    the array's dtype, as np.median does.  ``finite``: the caller knows there is no
    NaN (the check is skipped).
    """
    n = a.size
    k = n // 2
    p = np.partition(a, k, axis=None)
    if not finite and np.isnan(p[k:]).any():  # NaNs sort last: np.median gives NaN
        return float("nan")
    hi = p[k]
    if n % 2:
        return float(hi)
    lo = p[:k].max()
    return float((lo + hi) / 2)


def _gain(raw_b, bg_b, ins_b, saturation, integer, bg_finite):
    """The frame's median ratio to the background over the usable channel pixels.

    Pixels at ``saturation`` (and, for integer frames, at 0 or below) are clipped, not
    usable; every 5th usable pixel (raster order) counts: the median of 1/5 is as good.
    NaN when more than half of the channel's pixels are clipped or none is usable.
    """
    if integer:
        ins = ins_b if ins_b is not None else _all_true(raw_b.shape)
        # for an integer pixel v, v >= s exactly when v >= ceil(s)
        sat = float(saturation)
        sat = int(math.ceil(sat)) if math.isfinite(sat) and abs(sat) < 2.0**62 else (-2**62 if sat < 0 else 2**62)
        n_clip = _clip_count(raw_b, ins, sat)
        n_in, idx, bg_at = _usable(ins, bg_b)
        if n_clip == 0:
            # nothing clipped (the rule): the usable pixels are the channel's, whose
            # indices and background are the same in every frame
            ratio = _ratio_at(raw_b.reshape(-1), idx, bg_at)
        else:
            # one compiled pass for the gathered ratios (the same values as the numpy
            # expression below: float32 pixel / B in B's promotion)
            n_clip, ratio = _clipped_ratio(raw_b, bg_b, ins, float(saturation))
    else:
        clipped = (raw_b >= saturation) if saturation is not None else np.zeros(raw_b.shape, bool)
        n_in = int(np.count_nonzero(ins_b)) if ins_b is not None else clipped.size
        n_clip = int(np.count_nonzero(clipped & ins_b if ins_b is not None else clipped))
        usable = ~clipped if ins_b is None else ins_b & ~clipped
        idx = np.flatnonzero(usable)[::5]
        ratio = raw_b.ravel()[idx].astype(np.float32) / bg_b.ravel()[idx]
    if n_clip > 0.5 * n_in:
        return float("nan")
    if not ratio.size:
        return 1.0
    if integer and bg_finite:
        # integer pixels over a finite background: no NaN, np.median's check is moot
        n = ratio.size
        k = n // 2
        p = np.partition(ratio, k)
        return float(p[k]) if n % 2 else float((p[:k].max() + p[k]) / 2)
    return _median(ratio)


_USABLE_CACHE = {}


def _usable(ins, bg_b):
    """The channel's pixel count, every 5th of its pixels (raster order, flat indices)
    and the background there.

    Cached per pair of (read-only, cached) arrays, keyed by their memory and layout;
    the cache holds the arrays that own the memory, so that it cannot be reused.
    """
    owners = tuple(a if a.base is None else a.base for a in (ins, bg_b))
    key = tuple((a.__array_interface__["data"][0], a.shape, a.strides, a.dtype.str) for a in (ins, bg_b))
    hit = _USABLE_CACHE.get(key)
    if hit is None or hit[0][0] is not owners[0] or hit[0][1] is not owners[1]:
        idx = np.flatnonzero(ins)[::5]
        bg_at = np.ascontiguousarray(bg_b.reshape(-1)[idx])
        if len(_USABLE_CACHE) >= 8:
            _evict(_USABLE_CACHE)
        hit = _USABLE_CACHE[key] = (owners, int(np.count_nonzero(ins)), idx, bg_at)
    return hit[1:]


@numba.njit(cache=True, nogil=True)
def _clip_count(raw, ins, sat):
    """Channel pixels (``ins``) of an integer frame at ``sat`` or above, or at 0 or below."""
    n = 0
    for i in range(raw.shape[0]):
        for j in range(raw.shape[1]):
            v = raw[i, j]
            n += ins[i, j] & ((v >= sat) | (v <= 0))
    return n


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _ratio_at(raw, idx, bg_at):
    """``raw[idx].astype(float32) / bg_at`` (flat ``raw``)."""
    out = np.empty(idx.size, bg_at.dtype)
    for q in range(idx.size):
        out[q] = np.float32(raw[idx[q]]) / bg_at[q]
    return out


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _clipped_ratio(raw, bg, ins, sat):
    """Clipped channel pixels (``>= sat`` or ``<= 0``) of an integer frame, and
    ``float32(I) / B`` at every 5th usable one (channel, not clipped; raster order)."""
    h, w = raw.shape
    ratio = np.empty((h * w + 4) // 5, bg.dtype)
    n_clip = 0
    m = 0
    u = 0
    for i in range(h):
        for j in range(w):
            if not ins[i, j]:
                continue
            v = raw[i, j]
            if v >= sat or v <= 0:
                n_clip += 1
                continue
            if u % 5 == 0:
                ratio[m] = np.float32(v) / bg[i, j]
                m += 1
            u += 1
    return n_clip, ratio[:m]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _flatfield(raw, bg, sig_z, gain, p0, p1, mode, contrast, z):
    """``contrast = (B - I / g) / B`` over the frame, ``z = (B - I / g) / sigma`` over
    rows p0:p1 (negated for mode 1, "bright"; absolute for mode 2, "both").

    numpy's steps fused: ``f = I.astype(float32); f /= g; d = B - f`` (stored as
    float32), then ``d / B`` (stored as float32) and ``d / sigma`` (in the promotion
    of float32 and sigma's dtype, as ``z``).  Branch-free inner loops (vectorized).
    """
    rows, cols = raw.shape
    d = np.empty(cols, np.float32)
    for i in range(rows):
        for j in range(cols):
            d[j] = bg[i, j] - np.float32(raw[i, j]) / gain
        for j in range(cols):
            contrast[i, j] = d[j] / bg[i, j]
        if p0 <= i < p1:
            q = i - p0
            if mode == 0:
                for j in range(cols):
                    z[q, j] = d[j] / sig_z[i, j]
            elif mode == 1:
                for j in range(cols):
                    z[q, j] = -(d[j] / sig_z[i, j])
            else:
                for j in range(cols):
                    z[q, j] = abs(d[j] / sig_z[i, j])


@numba.njit(cache=True, nogil=True)
def _threshold(zs, thr, inside, out):
    """``out = (zs > thr) & inside`` as 0/1 (the comparison in the promotion of the two)."""
    for i in range(zs.shape[0]):
        for j in range(zs.shape[1]):
            out[i, j] = 1 if (zs[i, j] > thr and inside[i, j]) else 0


_INT_COLUMNS = frozenset(("frame", "area", "extent_y", "n_rims", "label"))
_BOOL_COLUMNS = frozenset(("partial", "split"))


def _table(rows):
    """The cells' DataFrame from their dicts (typed column arrays: cheaper than records)."""
    if not rows:
        return _empty_table()
    cols = {}
    for c in CELL_COLUMNS:
        v = [r[c] for r in rows]
        if c == "profile":
            a = np.empty(len(v), object)
            for i, x in enumerate(v):  # (a[:] = v would broadcast equal-length arrays)
                a[i] = x
        else:
            a = np.array(v, np.int64 if c in _INT_COLUMNS else bool if c in _BOOL_COLUMNS else np.float64)
        cols[c] = a
    return pd.DataFrame(cols, copy=False)


_BG_CACHE = {}
_CHANNEL_CACHE = {}


def _background_arrays(background):
    """``max(B, 1e-3)``, the contrast noise ``sigma / B``, ``max(sigma, 1e-3)`` and whether
    the first two are finite everywhere, cached.

    A video's frames share one background: these are computed once per background
    (the cache holds the last few, keyed by the identity of its arrays, which it keeps
    alive so that the key cannot be reused).
    """
    key = (id(background.image), id(background.sigma))
    hit = _BG_CACHE.get(key)
    if hit is not None and hit[0] is background.image and hit[1] is background.sigma:
        return hit[2:]
    bg = np.maximum(background.image, 1e-3)
    sig_c = background.sigma / bg
    sig_z = np.maximum(background.sigma, 1e-3)
    for a in (bg, sig_c, sig_z):
        a.flags.writeable = False
    if len(_BG_CACHE) >= 4:
        _evict(_BG_CACHE)
    finite = (bool(np.isfinite(bg).all()), bool(np.isfinite(sig_c).all()))
    _BG_CACHE[key] = (background.image, background.sigma, bg, sig_c, sig_z, finite)
    return bg, sig_c, sig_z, finite


def _channel(walls, shape):
    """The channel's mask (2 px beyond the walls) and the band of rows it spans, cached."""
    key = (tuple(np.asarray(walls.top, float)), tuple(np.asarray(walls.bottom, float)), tuple(shape))
    hit = _CHANNEL_CACHE.get(key)
    if hit is None:
        inside = walls.inside(shape, margin_px=-2.0)
        inside.flags.writeable = False
        rows = np.flatnonzero(inside.any(axis=1))
        band = (int(rows[0]), int(rows[-1]) + 1) if rows.size else (0, 0)
        if len(_CHANNEL_CACHE) >= 8:
            _evict(_CHANNEL_CACHE)
        hit = _CHANNEL_CACHE[key] = (inside, band)
    return hit


@numba.njit(cache=True, nogil=True)
def _find(parent, a):
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


@numba.njit(cache=True, nogil=True)
def _runs(mask, words):
    """The horizontal runs of nonzero pixels of an image, in raster order: their rows,
    first and last columns.  ``words``: the image's rows as uint64 words (8 pixels), to
    skip empty stretches quickly; an empty (0, 0) array when the width is not a
    multiple of 8."""
    h, w = mask.shape
    nw = words.shape[1] if words.shape[0] == h else 0
    n_runs = 0  # pass 1: count the runs
    for i in range(h):
        prev = 0
        if nw:
            for q in range(nw):
                if words[i, q] == 0:
                    prev = 0
                    continue
                for j in range(8 * q, 8 * q + 8):
                    v = mask[i, j]
                    if v and not prev:
                        n_runs += 1
                    prev = v
        else:
            for j in range(w):
                v = mask[i, j]
                if v and not prev:
                    n_runs += 1
                prev = v
    row = np.empty(n_runs, np.int64)
    c0 = np.empty(n_runs, np.int64)
    c1 = np.empty(n_runs, np.int64)
    r = 0  # pass 2: the runs
    for i in range(h):
        prev = 0
        if nw:
            for q in range(nw):
                if words[i, q] == 0:
                    if prev:
                        c1[r - 1] = 8 * q - 1
                    prev = 0
                    continue
                for j in range(8 * q, 8 * q + 8):
                    v = mask[i, j]
                    if v and not prev:
                        row[r] = i
                        c0[r] = j
                        r += 1
                    elif prev and not v:
                        c1[r - 1] = j - 1
                    prev = v
        else:
            for j in range(w):
                v = mask[i, j]
                if v and not prev:
                    row[r] = i
                    c0[r] = j
                    r += 1
                elif prev and not v:
                    c1[r - 1] = j - 1
                prev = v
        if prev:
            c1[r - 1] = w - 1
    return row, c0, c1


@numba.njit(cache=True, nogil=True)
def _join_runs(row, c0, c1):
    """Union-find of runs (raster order) into 4-connected components: a run joins each
    run of the row above that shares a column.  Returns each run's root, the first run
    of its component in raster order."""
    n_runs = row.size
    parent = np.arange(n_runs)
    a = 0  # first run of the row above
    b = 0  # first run of this row
    while b < n_runs:
        i = row[b]
        e = b
        while e < n_runs and row[e] == i:
            e += 1
        while a < b and row[a] < i - 1:
            a += 1
        p = a
        for k in range(b, e):
            while p < b and c1[p] < c0[k]:
                p += 1
            t = p
            while t < b and c0[t] <= c1[k]:
                ra, rb = _find(parent, t), _find(parent, k)
                if ra != rb:  # the smaller index is the root: roots are first runs
                    if ra < rb:
                        parent[rb] = ra
                    else:
                        parent[ra] = rb
                t += 1
            if t > p:
                p = t - 1  # the last overlapping run may overlap the next run too
        a = b
        b = e
    for k in range(n_runs):
        parent[k] = _find(parent, k)
    return parent


@numba.njit(cache=True, nogil=True)
def _big_components(mask, words, min_area, fill):
    """The 4-connected components of a 0/1 image with at least ``min_area`` pixels,
    after filling its holes when ``fill``.

    Returns ``(yy, xx, offsets)``: the pixels of component q are ``yy[offsets[q]:
    offsets[q + 1]]`` (rows) and ``xx[...]`` (columns), in raster order, and the
    components are in raster order of their first pixel: the order and the pixels of
    ``np.nonzero(labels == k)`` over cv2.connectedComponents' labels (connectivity 4)
    sorted by first pixel, which this replaces with no label image.  By runs: the
    horizontal runs of each row, joined (union-find) to the runs of the row above that
    share a column.  The holes (``ndimage.binary_fill_holes``: the background not
    4-connected to the image's border) are the gaps between runs whose background
    component, joined the same way, touches no border; each fills the gap between
    two runs of its row, which then make one run.  ``words``: see :func:`_runs`.
    """
    h, w = mask.shape
    row, c0, c1 = _runs(mask, words)
    n = row.size
    if fill and n:
        # the background runs: the gaps of each row (before, between, after its runs)
        starts = np.zeros(h + 1, np.int64)  # runs of row i: starts[i]..starts[i + 1]
        for k in range(n):
            starts[row[k] + 1] += 1
        for i in range(h):
            starts[i + 1] += starts[i]
        m = 0
        for i in range(h):
            k0, k1 = starts[i], starts[i + 1]
            m += 1 if k1 == k0 else (k1 - k0 - 1) + (c0[k0] > 0) + (c1[k1 - 1] < w - 1)
        brow = np.empty(m, np.int64)
        b0 = np.empty(m, np.int64)
        b1 = np.empty(m, np.int64)
        after = np.full(n, -1, np.int64)  # the background run right of each run (-1: none)
        q = 0
        for i in range(h):
            k0, k1 = starts[i], starts[i + 1]
            if k1 == k0:
                brow[q], b0[q], b1[q] = i, 0, w - 1
                q += 1
                continue
            if c0[k0] > 0:
                brow[q], b0[q], b1[q] = i, 0, c0[k0] - 1
                q += 1
            for k in range(k0, k1):
                if k + 1 < k1 or c1[k] < w - 1:
                    brow[q], b0[q], b1[q] = i, c1[k] + 1, (c0[k + 1] - 1 if k + 1 < k1 else w - 1)
                    after[k] = q
                    q += 1
        broot = _join_runs(brow, b0, b1)
        border = np.zeros(m, np.bool_)
        for q in range(m):
            if brow[q] == 0 or brow[q] == h - 1 or b0[q] == 0 or b1[q] == w - 1:
                border[broot[q]] = True
        # the filled runs: a run and the next ones of its row across hole gaps
        frow = np.empty(n, np.int64)
        f0 = np.empty(n, np.int64)
        f1 = np.empty(n, np.int64)
        nf = 0
        k = 0
        while k < n:
            start = c0[k]
            while after[k] >= 0 and not border[broot[after[k]]]:
                k += 1  # a hole lies between run k - 1 and run k (the same row)
            frow[nf], f0[nf], f1[nf] = row[k], start, c1[k]
            nf += 1
            k += 1
        row, c0, c1 = frow[:nf], f0[:nf], f1[:nf]
        n = nf
    parent = _join_runs(row, c0, c1)
    area = np.zeros(n, np.int64)
    for k in range(n):
        area[parent[k]] += c1[k] - c0[k] + 1
    slot = np.full(n, -1, np.int64)
    n_big = 0
    total = 0
    for k in range(n):
        if parent[k] == k and area[k] >= min_area:
            slot[k] = n_big
            n_big += 1
            total += area[k]
    offsets = np.zeros(n_big + 1, np.int64)
    for k in range(n):
        if slot[k] >= 0:
            offsets[slot[k] + 1] = area[k]
    for q in range(n_big):
        offsets[q + 1] += offsets[q]
    fill_at = offsets[:-1].copy()
    yy = np.empty(total, np.int64)
    xx = np.empty(total, np.int64)
    for k in range(n):
        s = slot[parent[k]]
        if s < 0:
            continue
        f = fill_at[s]
        for j in range(c0[k], c1[k] + 1):
            yy[f] = row[k]
            xx[f] = j
            f += 1
        fill_at[s] = f
    return yy, xx, offsets


class _Buffers:
    """Scratch arrays by name, reused while their shape and dtype stay the same (the
    frames of a block): fresh memory for each image of each frame costs page faults."""

    def __init__(self):
        self._arrays = {}

    def get(self, name, shape, dtype):
        a = self._arrays.get(name)
        if a is None or a.shape != tuple(shape) or a.dtype != dtype:
            a = self._arrays[name] = np.empty(shape, dtype)
        return a


@functools.lru_cache(maxsize=8)
def _disc(r):
    """The disc of radius r (px) that opens a cell's mask (OpenCV's ellipse element)."""
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


def _crop(y0, y1, x0, x1, g, shape):
    """The box rows y0..y1, columns x0..x1 (inclusive) grown by g within the image:
    ``(r0, r1, c0, c1)``, half-open."""
    return max(y0 - g, 0), min(y1 + 1 + g, shape[0]), max(x0 - g, 0), min(x1 + 1 + g, shape[1])


def _opened(sub, r, disc):
    """A cell's mask (0/1 uint8, on its box grown by at least r + 1 px within the image)
    opened by ``disc`` (radius r), its edge replicated beyond the image border: a cell
    cut by the border continues outside it, so that its pixels on the border are kept
    (elsewhere the box's edge is background and so is the padding).  Bool, the body."""
    pad = cv2.copyMakeBorder(sub, r + 1, r + 1, r + 1, r + 1, cv2.BORDER_REPLICATE)
    opened = cv2.morphologyEx(pad, cv2.MORPH_OPEN, disc)[r + 1:-r - 1, r + 1:-r - 1]
    return (sub & opened).view(bool)


def _image_parts(lab):
    """``(label, y0, y1, x0, x1)``: the tight box of each label > 0 of a label image
    (``ndimage.find_objects`` on the box around the labelled pixels only)."""
    x0, y0, w, h = cv2.boundingRect((lab != 0).view(np.uint8))
    if w == 0 or h == 0:
        return []
    out = []
    for obj, sl in enumerate(ndimage.find_objects(lab[y0:y0 + h, x0:x0 + w]), start=1):
        if sl is not None:
            out.append((obj, sl[0].start + y0, sl[0].stop - 1 + y0, sl[1].start + x0, sl[1].stop - 1 + x0))
    return out


@functools.lru_cache(maxsize=8)
def _margin_disc(margin_px):
    """The offsets within ``margin_px`` (Euclidean, as distance_transform_edt's
    ``sqrt(dy^2 + dx^2)`` in double precision) as a 0/1 structuring element."""
    R = int(math.floor(margin_px))
    dy, dx = np.mgrid[-R:R + 1, -R:R + 1]
    disc = (np.sqrt((dy * dy + dx * dx).astype(float)) <= margin_px).astype(np.uint8)
    disc.flags.writeable = False
    return disc


def _near_write(bodies, margin_px, out):
    """Write the near-label image of cells' bodies into ``out`` (zeros).

    ``bodies``: ``(label, (y0, y1, x0, x1), (r0, c0), body)`` with the tight box of the
    cell's mask (which holds its body) and its body (bool) on a crop at (r0, c0) that
    reaches at least ``floor(margin_px) + 1`` px beyond the box (or the image border).
    A pixel within ``margin_px`` of one cell's body only gets its label: the body
    dilated by the disc of that radius (the distance to the nearest body pixel is at
    most the margin exactly when some body pixel lies within it).  Where the cells'
    boxes grown by the margin meet, a pixel may be within reach of two, and the label
    of the nearest is the one of ``distance_transform_edt`` (its indices) on the box
    around all the bodies, as :func:`near_labels` always did.
    """
    if not margin_px >= 0:  # no pixel lies within a negative (or NaN) distance
        return
    R = int(math.floor(margin_px))
    boxes = [b[1] for b in bodies]
    apart = all(a[1] + R < b[0] - R or b[1] + R < a[0] - R or a[3] + R < b[2] - R or b[3] + R < a[2] - R
                for i, a in enumerate(boxes) for b in boxes[i + 1:])
    if not apart:
        lab = np.zeros(out.shape, out.dtype)
        for obj, _, (r0, c0), body in bodies:
            lab[r0:r0 + body.shape[0], c0:c0 + body.shape[1]][body] = obj
        _near_edt(lab, margin_px, out)
        return
    disc = _margin_disc(margin_px)
    for obj, _, (r0, c0), body in bodies:
        grown = cv2.dilate(body.view(np.uint8), disc) if R > 0 else body.view(np.uint8)
        out[r0:r0 + body.shape[0], c0:c0 + body.shape[1]][grown.view(bool)] = obj


def _near_edt(lab, margin_px, out):
    """``np.where(d <= margin_px, lab[iy, ix], 0)`` (``d, (iy, ix)`` the Euclidean
    distance transform of ``lab == 0`` and its indices), into ``out`` (zeros), the
    transform run on the box around the labelled pixels grown by the margin only
    (outside it every pixel is farther than ``margin_px``)."""
    on = lab != 0
    x0, y0, w, h = cv2.boundingRect(on.view(np.uint8))
    if w == 0 or h == 0:
        return
    g = int(math.ceil(max(float(margin_px), 0.0))) + 1
    r0, r1 = max(y0 - g, 0), min(y0 + h + g, lab.shape[0])
    c0, c1 = max(x0 - g, 0), min(x0 + w + g, lab.shape[1])
    sub = lab[r0:r1, c0:c1]
    d, (iy, ix) = ndimage.distance_transform_edt(~on[r0:r1, c0:c1], return_indices=True)
    out[r0:r1, c0:c1] = np.where(d <= margin_px, sub[iy, ix], 0)


def _near_from_parts(parts, margin_px, body_px, out):
    """:func:`near_labels` of the cells ``parts`` (``(label, rows, columns)`` of their
    pixels, from :func:`_detect`) into ``out`` (zeros), without a pass over the frame."""
    if not margin_px >= 0:
        return
    r = round(float(body_px))
    g = max(r + 1, int(math.floor(margin_px)) + 1)
    disc = _disc(r) if r > 0 else None
    bodies = []
    for obj, yy, xx in parts:
        y0, y1, x0, x1 = int(yy.min()), int(yy.max()), int(xx.min()), int(xx.max())
        r0, r1, c0, c1 = _crop(y0, y1, x0, x1, g, out.shape)
        sub = np.zeros((r1 - r0, c1 - c0), np.uint8)
        sub[yy - r0, xx - c0] = 1
        bodies.append((obj, (y0, y1, x0, x1), (r0, c0), _opened(sub, r, disc) if r > 0 else sub.view(bool)))
    _near_write(bodies, margin_px, out)


def cell_bodies(labels, body_px):
    """The cells' label image without what sticks out of their bodies: touching tracers.

    A dark tracer that touches a cell (or lies within a couple of pixels of its rim)
    merges with it in the thresholded residual and grows a bump on its outline; masked
    with a margin, the bump hides the tracers that carry the flow next to the surface.
    Each cell's mask is opened (eroded, then dilated) with a disc of radius
    ``body_px``: anything narrower than the disc (a bump over a spot of 0.5-1 px
    sigma) goes, the body and its smooth outline stay; corners sharper than the disc
    are rounded.  Each label is opened on its own, so two touching cells keep their
    common edge, and a cell cut by the image border is taken to continue beyond it
    (its edge replicated), so that it keeps its pixels on the border.

    Parameters
    ----------
    labels : (M, N) int ndarray
        Label image from :func:`detect_cells` (0 = background).
    body_px : float
        Radius of the disc (px); 0 or less: ``labels`` unchanged (a copy).

    Returns
    -------
    bodies : (M, N) ndarray of the dtype of ``labels``
        Every pixel is 0 or its label in ``labels`` (a subset of each cell's pixels).
    """
    lab = np.asarray(labels)
    if lab.ndim != 2:
        raise InputError(f"labels must be a 2-D image, not of shape {lab.shape}")
    out = lab.copy()
    r = round(float(body_px))
    if r <= 0:
        return out
    disc = _disc(r)
    for obj, y0, y1, x0, x1 in _image_parts(lab):
        r0, r1, c0, c1 = _crop(y0, y1, x0, x1, r + 1, lab.shape)
        sub = (lab[r0:r1, c0:c1] == obj).view(np.uint8)
        out[r0:r1, c0:c1][sub.view(bool) & ~_opened(sub, r, disc)] = 0
    return out


def cell_mask(labels, margin_px=0.0, *, body_px=0.0):
    """Boolean mask of the cells, grown by ``margin_px`` (for the tracer detector).

    Parameters
    ----------
    labels : (M, N) int ndarray
        Label image from :func:`detect_cells` (0 = background).
    margin_px : float
        Pixels within this distance of a cell are masked too (Euclidean, px); 0: the
        cells' own pixels.
    body_px : float
        First remove from each cell what is narrower than a disc of this radius (px):
        the bumps of touching tracers (see :func:`cell_bodies`); 0: the whole mask.

    Returns
    -------
    mask : (M, N) bool ndarray
    """
    lab = np.asarray(labels)
    if lab.ndim != 2:
        raise InputError(f"labels must be a 2-D image, not of shape {lab.shape}")
    m = (cell_bodies(lab, body_px) if body_px > 0 else lab) > 0
    if margin_px <= 0 or not m.any():
        return m
    d = ndimage.distance_transform_edt(~m)
    return d <= margin_px


def near_labels(labels, margin_px, *, body_px=0.0):
    """Per pixel, the label of the nearest cell pixel if it lies within ``margin_px``.

    The same image as ``np.where(d <= margin_px, labels[iy, ix], 0)`` with
    ``d, (iy, ix) = scipy.ndimage.distance_transform_edt(labels == 0,
    return_indices=True)``.  Each cell's pixels are dilated by the disc of radius
    ``margin_px`` on its own box; only where two cells come within reach of one pixel
    does the distance transform run (on the box around the cells grown by the margin;
    there, where two cells are equally near a pixel, either label may be given, as by
    the full transform).

    Parameters
    ----------
    labels : (M, N) int ndarray
        Label image from :func:`detect_cells` (0 = background).
    margin_px : float
        Distance (px, Euclidean).
    body_px : float
        Measure the distance from the cells' bodies: first remove from each cell what
        is narrower than a disc of this radius (px), the bumps that touching tracers
        grow on it (:func:`cell_bodies`); 0: from every labelled pixel.

    Returns
    -------
    near : (M, N) ndarray of the dtype of ``labels``
        0 where no cell is within ``margin_px``.
    """
    lab = np.asarray(labels)
    if lab.ndim != 2:
        raise InputError(f"labels must be a 2-D image, not of shape {lab.shape}")
    near = np.zeros(lab.shape, lab.dtype)
    if not margin_px >= 0:  # no pixel lies within a negative (or NaN) distance
        return near
    if lab.size and lab.min() < 0:  # negative labels: cell pixels, but no cell of their own
        _near_edt(cell_bodies(lab, body_px) if body_px > 0 else lab, margin_px, near)
        return near
    r = round(float(body_px))
    g = max(r + 1, int(math.floor(margin_px)) + 1)
    disc = _disc(r) if r > 0 else None
    bodies = []
    for obj, y0, y1, x0, x1 in _image_parts(lab):
        r0, r1, c0, c1 = _crop(y0, y1, x0, x1, g, lab.shape)
        sub = (lab[r0:r1, c0:c1] == obj).view(np.uint8)
        bodies.append((obj, (y0, y1, x0, x1), (r0, c0), _opened(sub, r, disc) if r > 0 else sub.view(bool)))
    _near_write(bodies, margin_px, near)
    return near


def iter_detect_cells(video, background, walls=None, *, chunk_size=64, start=0, stop=None, **options):
    """Detect the cells of a video frame by frame, streaming.

    Parameters
    ----------
    video : Video
        A lazy :class:`ptv.io.Video` (read with ``iter_chunks``).
    background, walls
        As for :func:`detect_cells`.
    chunk_size : int
        Frames read at a time.
    start, stop : int
        Frame range.
    **options
        Passed to :func:`detect_cells`.

    Yields
    ------
    index : int
        Frame index.
    frame : (M, N) ndarray
        The frame as read (so that the caller can locate tracers in it).
    cells : DataFrame
        As from :func:`detect_cells`.
    labels : (M, N) int32 ndarray
        The cells' label image (:func:`cell_mask` turns it into a mask with a margin).
    """
    for first, block in video.iter_chunks(chunk_size, start=start, stop=stop):
        for k, frame in enumerate(block):
            cells, labels = detect_cells(frame, background, walls, frame_index=first + k, **options)
            yield first + k, frame, cells, labels
