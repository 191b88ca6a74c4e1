"""Measurements of one cell from its pixels: centroid, moments, mirror asymmetry, and
its nose and tail on the channel axis (rim lines or step edges); the cuts of a
component that holds a train of touching cells.

The compiled axial steps are in :mod:`.axial`; the rear surface inside a cup
(the dimple), found on a track's mean profile, in :mod:`.dimple`.
"""

import math

import cv2
import numpy as np
from scipy import ndimage

# the kernels _moments, _mirror_asymmetry and _bilinear2, compiled at install time (Cython,
# _measure_cy.pyx; issue 14: numba compiled them on the first run)
from ._measure_cy import _bilinear2, _mirror_asymmetry, _moments
from .axial import _axis_edges, _band_profile, _find_peaks
from .segment import _median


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


def _outer_edge(prof, lo, hi, direction, noise, allow_rim=True):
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
    allow_rim : bool
        False: the edge is taken as a step edge (see :func:`_flat_band`).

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
        if allow_rim and prof[i] - inner > 2.0 * noise:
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
    # a bright halo outside (a phase-like look): the edge is halfway from the body to it
    outside = [prof[edge_i + direction * q] for q in range(1, 5) if 0 <= edge_i + direction * q < k]
    out_min = min([0.0, *outside])
    if out_min < -0.25 * prof[i]:
        level = 0.5 * (prof[i] + out_min)
    j = i
    while 0 <= j + direction < k and prof[j + direction] > level:
        j += direction
    n = j + direction
    if not 0 <= n < k:
        return float("nan"), 0.0
    y0, y1 = prof[j], prof[n]
    frac = (y0 - level) / (y0 - y1) if y0 != y1 else 0.5
    return float(j + direction * frac), 0.0


_ONE_LINE_PX = 3.0
"""Edges closer than this (px) on the axis line lie on one line (a rim line is 2.6 px wide at
half height at 0.23 um/px): a cell's nose and tail are 11 px apart at least."""


_SHOULDER_REACH_PX = 8


def _faint_shoulder(prof, e, lo, hi, direction, noise):
    """The outer edge of a faint part of the cell beyond the step edge at ``e`` (profile
    index), or ``e`` itself when there is none.

    Under a shallow depth of field a cup's in-focus section is dark and the rest of its
    body faint (ptv.synth's "section" look: 0.3 of the body's contrast, more blurred): on
    the axis the dark band runs from the bottom of the dimple to the nose and the faint
    cup's walls behind it to the rear outline, 2.4 um further (the tail was put at the
    band's end: the cell 2.0 um long for 3.9).  A faint part is a level from 2 px
    outside the step on (the step's own blur is over by then) of 3-35 % of the dark
    plateau (the largest contrast within 5 px inside) and 3 noise sigmas of the profile
    smoothed over 3 samples, which stays above half of itself for 3 px at least; its edge
    is where the smoothed profile crosses that half (``prof``: the profile before it was
    zeroed beyond the mask, zero beyond a train's cut).  A bright halo (a negative level), a blur tail falling at once, or a
    rim line (not a step edge) is left as it is.
    """
    k = len(prof)
    if not math.isfinite(e):
        return e
    inside = [prof[i] for i in range(int(round(e)), int(round(e)) - 6 * direction, -direction) if 0 <= i < k]
    if not inside:
        return e
    plateau = max(inside)
    sm = np.convolve(prof, np.ones(3) / 3.0, mode="same")
    i0 = (math.floor(e) - 2) if direction < 0 else (math.ceil(e) + 2)
    start = [i0 + direction * q for q in range(3)]
    if not all(0 <= i < k for i in start):
        return e
    level = float(np.median(sm[start]))
    if not (max(0.03 * plateau, 3.0 * noise / math.sqrt(3.0)) <= level <= 0.35 * plateau):
        return e
    half = 0.5 * level
    i = i0
    # (up to _SHOULDER_REACH_PX beyond the mask: the threshold leaves out the faint part's
    # last px, 0.02-0.03 of contrast where the frames' noise is 0.01)
    end = (lo - _SHOULDER_REACH_PX) if direction < 0 else (hi + _SHOULDER_REACH_PX)
    while 0 <= i + direction < k and sm[i + direction] > half and (i + direction - end) * direction <= 0:
        i += direction
    if abs(i - i0) < 3 or not 0 <= i + direction < k:
        return e
    y0, y1 = sm[i], sm[i + direction]
    frac = (y0 - half) / (y0 - y1) if y0 != y1 else 0.5
    return float(i + direction * frac)


def _flat_band(prof, e, direction, noise):
    """Whether the line at profile index ``e`` (the outermost maximum taken for a rim) is
    the flat top of a band: a rim line (~1 um wide) crossed at right angles falls from
    its peak at once, by at least a quarter of its fall over 4 px (and 2 noise sigmas)
    within 2 px; a dark band as wide as the in-focus section of a cell, or a flat body
    whose noise made a maximum near its edge, is flat there first."""
    k = len(prof)
    i = int(round(e)) if np.isfinite(e) else -1
    if not (0 <= i - 4 * direction < k and 0 <= i < k):
        return False
    fall4 = prof[i] - prof[i - 4 * direction]
    fall2 = prof[i] - prof[i - 2 * direction]
    return bool(fall4 > 2.0 * noise and fall2 < max(0.25 * fall4, 2.0 * noise))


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


def _measure(yy, xx, *, signed, sig_c, axis_y, tilt, band_px, down, cols, on_axis=True, clip=(-np.inf, np.inf),
             noise_finite=False, faint_profile=False):
    """Measurements of one cell given its pixels (rows yy, columns xx).

    ``clip``: columns beyond which the axial profile is zeroed (the neighbours of a
    cell cut out of a train).  ``noise_finite``: ``sig_c`` has no NaN.  ``faint_profile``
    (a noisy camera's frames): a cell with no edge on the axis keeps its wide profile.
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
    # Noise alone makes a cell look asymmetric: |c - c'| of two noisy pixels of a
    # mirror-symmetric cell is about sigma (the mirror value is interpolated, the
    # clipping at 0 takes some off), against c + c' = 2 C; on a faint cell (C ~ 0.05 on
    # a noisy camera) that is 0.3, a slipper's.  The expected part, 0.4 sigma / C, is
    # taken off (0.03-0.04 on the sample videos, whose croissants show 0.05 and
    # slippers 0.6).
    sig_px = _median(sig_c[y0:y1 + 1, x0:x1 + 1], noise_finite)
    if mean_c > 0 and math.isfinite(sig_px):
        asym = max(asym - 0.4 * sig_px / mean_c, 0.0)
    skew = 0.5 * math.degrees(math.atan2(2 * mu11, abs(mu20 - mu02) + 1e-12))
    if mu20 < mu02:
        skew = -skew  # principal axis nearest y: its rotation has the opposite sign
    skew -= math.degrees(math.atan(tilt)) if mu20 >= mu02 else -math.degrees(math.atan(tilt))
    # Axial profile along the channel axis (no walls: the centroid's row), averaged
    # over the band rows.
    xs = np.arange(max(x0 - 8, 0), min(x1 + 9, cols), dtype=float)
    line = np.ascontiguousarray(axis_y(xs) if on_axis else yc + tilt * (xs - xc), dtype=np.float64)
    prof = _band_profile(signed, line, xs, int(band_px))
    noise = sig_px / math.sqrt(2 * band_px + 1)
    raw = prof.copy()  # (_axis_edges zeroes the profile beyond 3 px outside the mask, in place)
    args = (prof, signed, own, c0, line, xs, int(band_px), noise, mean_c, float(clip[0]), float(clip[1]))
    prof, wide, lo, hi, e_hi, s_hi, e_lo, s_lo, rims = (_axis_edges if np.isfinite(prof).all()
                                                        else _axis_python)(*args)
    nose = tail = float("nan")
    if faint_profile and lo < 0 and y0 <= ay <= y1 and xs.size:
        # no edge in this frame (a cell too faint for one frame's profile, or one off
        # the axis): its wide profile over the mask's columns (3 px beyond) is kept all
        # the same, for the track's mean profile (ptv.track: a faint cell's edges)
        wide = np.asarray(_band_profile(signed, line, xs, 3 * int(band_px)), float)
        wide = np.where((xs >= x0 - 3) & (xs <= x1 + 3) & (xs >= clip[0]) & (xs <= clip[1]) & np.isfinite(wide),
                        wide, 0.0)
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
        # a "rim" crossed at right angles whose top is flat is the in-focus band of a
        # shallow depth of field: a step edge (an oblique crossing widens a rim line)
        if s_hi != 0 and cos_hi >= 0.8 and _flat_band(prof, e_hi, +1, noise):
            e_hi, s_hi = _outer_edge(prof, lo, hi, +1, noise, allow_rim=False)
        if s_lo != 0 and cos_lo >= 0.8 and _flat_band(prof, e_lo, -1, noise):
            e_lo, s_lo = _outer_edge(prof, lo, hi, -1, noise, allow_rim=False)
        if abs(e_hi - e_lo) < _ONE_LINE_PX:
            # both edges on one line (a rim, or a rim and a step): no cell's two rims (a red cell is 2.5 um long) but a
            # band too narrow to be flat, the in-focus section of a thin cap (ptv.bim's
            # croissant under a shallow depth of field: 0.8 um from the bottom of its dimple
            # to its nose; nose and tail were put 0.2 px apart on it): its two step edges
            e_hi, s_hi = _outer_edge(prof, lo, hi, +1, noise, allow_rim=False)
            e_lo, s_lo = _outer_edge(prof, lo, hi, -1, noise, allow_rim=False)
        # a step edge with a faint part of the cell beyond it: the outline is the faint
        # part's (a shallow depth of field)
        if s_hi == 0 or s_lo == 0:
            raw = np.where((xs >= clip[0]) & (xs <= clip[1]) & np.isfinite(raw), raw, 0.0)
            if s_hi == 0:
                e_hi = _faint_shoulder(raw, e_hi, lo, hi, +1, noise)
            if s_lo == 0:
                e_lo = _faint_shoulder(raw, e_lo, lo, hi, -1, noise)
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
    # A bright halo around the cell is in the mask (polarity "both"), not in the cell:
    # its edges are where the dark part ends.
    halo = np.flatnonzero(prof[max(hi - 8, lo):hi + 1] < -2.0 * noise)
    if halo.size and max(hi - 8, lo) + halo[0] > lo:
        hi = max(hi - 8, lo) + int(halo[0]) - 1
    halo = np.flatnonzero(prof[lo:min(lo + 8, hi) + 1] < -2.0 * noise)
    if halo.size and lo + halo[-1] < hi:
        lo = lo + int(halo[-1]) + 1
    while hi > lo and prof[hi] < -2.0 * noise:
        hi -= 1
    while lo < hi and prof[lo] < -2.0 * noise:
        lo += 1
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


def _split_columns(m, min_part_px=0.0):
    """Columns at which to cut a component that holds a train of touching cells, and
    whether the cut is on a shared rim.

    Its axis line crosses 2 rim lines per cell: with 2n rims (cells apart, or their
    silhouettes overlapping) the cut lies at the weakest contrast between rims 2k
    and 2k + 1; with an odd count, touching cells share a rim, and the cut is at the
    shared one (the strongest of the interior rims, where two rim lines add up).

    No cut leaves a part shorter than ``min_part_px`` along the axis (from its first to
    its last rim): a dark tracer touching a cell, or sitting in its cup, adds a peak to
    the axis line that is no rim of a second cell, and a part between it and a rim is
    shorter than any red cell.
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
        if any(rims[k + 1] - rims[k] < min_part_px for k in range(0, rims.size, 2)):
            return [], False
        return [float(c) for c in cuts], False
    inner = rims[1:-1]
    heights = prof[np.clip(np.round(inner - x0).astype(int), 0, prof.size - 1)]
    cut = float(inner[int(np.argmax(heights))])
    if cut - rims[0] < min_part_px or rims[-1] - cut < min_part_px:
        return [], False
    return [cut], True
