"""Segmentation of a frame: gain (flicker), flat field, threshold, connected components.

Pure numerics, the per-pixel half of :func:`ptv.detect.cells.detect_cells`: the
frame's median ratio to the background (:func:`_gain`), the flat-fielded contrast and
noise-normalized residual (:func:`_flatfield`), the thresholded mask
(:func:`_threshold`) and its components with their holes filled
(:func:`_big_components`, by runs; these four compiled at install time, in
``_segment_cy.pyx``), with the caches of what a video's frames share
(the background's arrays, the channel's mask).
"""

import math

import cv2
import numpy as np

# the per-pixel kernels, compiled at install time (Cython, _segment_cy.pyx; issue 14: on a
# fresh install numba compiled them for ~3.5 s of the first run); detect.py imports them from here
from ._segment_cy import _big_components, _flatfield, _threshold  # noqa: F401 (re-exported)
from ._segment_cy import _clip_count, _clipped_ratio, _ratio_at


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


def _gain(raw_b, bg_b, ins_b, saturation, integer, bg_finite, dim=False):
    """The frame's median ratio to the background over the usable channel pixels.

    Pixels at ``saturation`` (and, for integer frames, at 0 or below) are clipped, not
    usable; every 5th usable pixel (raster order) counts: the median of 1/5 is as good.
    NaN when more than half of the channel's pixels are clipped or none is usable.
    ``dim`` (an integer video with a dim background, see :data:`LOW_LEVEL_COUNTS`): the
    median ratio is refined to the ratio of the sums over the pixels within 3 sigma of
    it (the median of counts of a few units is quantized by a tenth of itself; the
    clipped sums are not, and leave the cells and tracers out).
    """
    g = _median_gain(raw_b, bg_b, ins_b, saturation, integer, bg_finite)
    if not dim or not g > 0:
        return g
    ins = ins_b if ins_b is not None else _all_true(raw_b.shape)
    f = raw_b[ins][::5].astype(np.float64)
    b = bg_b[ins][::5].astype(np.float64)
    ok = (f > 0) & (f < float(saturation)) if saturation is not None else f > 0
    f, b = f[ok], b[ok]
    if f.size < 10:
        return g
    for _ in range(2):
        r = f - g * b
        s = 1.4826 * float(np.median(np.abs(r - np.median(r))))
        keep = np.abs(r) <= 3.0 * max(s, 1.0)  # (at least a count: the MAD of counts is quantized)
        if keep.sum() < 10:
            return g
        g = float(f[keep].sum() / b[keep].sum())
    return g


def _median_gain(raw_b, bg_b, ins_b, saturation, integer, bg_finite):
    """:func:`_gain` without the refinement of a dim video."""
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


_BG_CACHE = {}
_CHANNEL_CACHE = {}


_DIM_CACHE = {}


def _is_dim(background):
    """Whether the background's median level is under :data:`LOW_LEVEL_COUNTS` (cached)."""
    key = id(background.image)
    hit = _DIM_CACHE.get(key)
    if hit is None or hit[0] is not background.image:
        if len(_DIM_CACHE) >= 4:
            _evict(_DIM_CACHE)
        hit = _DIM_CACHE[key] = (background.image, bool(np.median(background.image) < LOW_LEVEL_COUNTS))
    return hit[1]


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


_FLOOR_CACHE = {}
_EDGE_SHIFT_PX = 0.25
"""A static edge of the scene (a wall line) may shift by this much between frames (a
block re-coded by a compressed video, a vibration): gradient x shift is no cell."""


def _noise_floor(background, sig_c, sig_z, fine, coarse):
    """``sig_z`` and ``sig_c`` raised so that no threshold falls below a contrast floor.

    ``fine = (c_min, thr)``: the fine look thresholds ``(B - I) / sig_z`` smoothed at
    ``thr``; there ``sig_z >= B max(c_min, e / B) / thr`` makes a pixel exceed it only
    where the smoothed contrast exceeds ``c_min`` and the change ``e`` an edge of the
    background shifted by ``_EDGE_SHIFT_PX`` makes (gradient x shift).  ``coarse``: the
    same for the coarse look, on ``sig_c`` (contrast units).  Cached per background;
    the arrays themselves where no pixel is below its floor (the results are then
    unchanged, bit for bit).

    A red cell removes a few per cent of the light at least; the background's temporal
    noise can be far smaller than what the frames differ from it by where nothing moves
    (a compressed video repeats the static blocks of a scene exactly, sigma ~0.2 % of
    the level, and re-codes those around a moving object and along the wall lines with
    errors of 1-5 %).
    """
    key = (id(background.image), id(background.sigma), tuple(map(float, fine)), tuple(map(float, coarse)))
    hit = _FLOOR_CACHE.get(key)
    if hit is not None and hit[0] is background.image and hit[1] is background.sigma:
        return hit[2:]
    b32 = np.ascontiguousarray(np.maximum(background.image, 1e-3), np.float32)
    sm = cv2.GaussianBlur(b32, (0, 0), 1.0, borderType=cv2.BORDER_REFLECT)
    grad = np.hypot(cv2.Sobel(sm, cv2.CV_32F, 1, 0, ksize=3, borderType=cv2.BORDER_REFLECT),
                    cv2.Sobel(sm, cv2.CV_32F, 0, 1, ksize=3, borderType=cv2.BORDER_REFLECT)) / 8.0
    # the largest over 3 x 3: the blur of the smoothing spreads the change of an edge
    edge_c = cv2.dilate(grad, np.ones((3, 3), np.uint8)) * np.float32(_EDGE_SHIFT_PX) / b32
    fz = b32 * np.maximum(np.float32(fine[0]), edge_c) / np.float32(fine[1])
    fc = np.maximum(np.float32(coarse[0]), edge_c) / np.float32(coarse[1])
    out_z = sig_z if not (sig_z < fz).any() else np.maximum(sig_z, fz.astype(sig_z.dtype))
    out_c = sig_c if not (sig_c < fc).any() else np.maximum(sig_c, fc.astype(sig_c.dtype))
    for arr in (out_z, out_c):
        arr.flags.writeable = False
    if len(_FLOOR_CACHE) >= 4:
        _evict(_FLOOR_CACHE)
    _FLOOR_CACHE[key] = (background.image, background.sigma, out_z, out_c)
    return out_z, out_c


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


LOW_LEVEL_COUNTS = 64.0
"""An integer video whose background is under this many counts (median over the image)
is quantized coarsely for the cells: the temporal median of integer samples is an
integer, off the pixel's mean level by up to half a count (0.8 % of 64 counts, 7 % of
the ~7 counts of a dim fluorescence background, as much as a faint cell darkens it), and
so is the median ratio of a frame to it (the flicker gain).  There
:func:`cell_background` and the gain by a clipped mean (:func:`_gain`) stand in."""


def cell_background(frames, background):
    """The background model the cells are segmented on: ``background`` itself, except
    for an integer video with a dim background (under :data:`LOW_LEVEL_COUNTS`).

    There the image is the interpolated median of each pixel's samples (the median of
    the counts grouped by integer value, ``m - 1/2 + (k/2 - n_below) / n_at``: continuous,
    as robust to cells passing as the median) and the noise each pixel's own temporal
    one (``pixel_sigma``: the level model's MAD of integer samples is quantized too).
    The sample is read again (the background's ``frames_used``).
    """
    import dataclasses

    img = np.asarray(background.image)
    idx = np.asarray(background.frames_used, int)
    dtype = np.dtype(getattr(frames, "dtype", None) or np.asarray(frames[0]).dtype)
    if not np.issubdtype(dtype, np.integer) or idx.size < 15 or not np.median(img) < LOW_LEVEL_COUNTS:
        return background
    if hasattr(frames, "iter_chunks"):
        sample = np.concatenate([blk for _, blk in frames[idx].iter_chunks(64)], axis=0)
    else:
        sample = np.asarray(frames)[idx]
    k = sample.shape[0]
    med = np.median(sample, axis=0)
    lo = np.floor(med)  # an even count's median may fall between two values: its lower one
    n_below = np.count_nonzero(sample < lo, axis=0)
    n_at = np.count_nonzero(sample == lo, axis=0)
    interp = np.where(n_at > 0, lo - 0.5 + (0.5 * k - n_below) / np.maximum(n_at, 1), med)
    sigma = background.pixel_sigma if background.pixel_sigma is not None else background.sigma
    return dataclasses.replace(background, image=interp.astype(np.float32),
                               sigma=np.asarray(sigma, np.float32).copy())


def moving_blobs(frames, background, inside=None, *, min_area_px, smooth_px=4.0, k=5.0, n_frames=60):
    """Sampled frames that hold a dark blob of cell size differing from the background.

    The background is the temporal median: what differs from it passes (moves).  Each
    of at most ``n_frames`` of the background's sampled frames is divided by its gain,
    turned into the residual ``(B - I) / sigma`` (each pixel clipped to 3 sigmas, so
    that a tracer's spot weighs no more than a few px of a faint cell), smoothed by a
    Gaussian of ``smooth_px`` and thresholded at ``k`` times the smoothed noise; a frame
    counts when a component of the dark side inside the channel (``inside``) covers
    ``min_area_px``.  This sees a cell the segmentation may miss (a few per cent of a
    dim, noisy fluorescence background: a fraction of a sigma per px, many sigmas over
    its area).

    Returns ``(blob_frames, n_sampled)``.
    """
    idx = np.asarray(background.frames_used, int)
    n = len(frames)
    idx = idx[idx < n]
    if idx.size > n_frames:
        idx = idx[np.unique(np.round(np.linspace(0, idx.size - 1, n_frames)).astype(int))]
    if not idx.size:
        return 0, 0
    if hasattr(frames, "iter_chunks"):
        sample = np.concatenate([blk for _, blk in frames[idx].iter_chunks(32)], axis=0)
    else:
        sample = np.asarray(frames)[idx]
    bg = np.maximum(np.asarray(background.image, np.float32), 1e-3)
    sig = np.maximum(np.asarray(background.sigma, np.float32), 1e-3)
    ins = np.ones(bg.shape, bool) if inside is None else np.asarray(inside, bool)
    integer = np.issubdtype(sample.dtype, np.integer)
    sat = float(np.iinfo(sample.dtype).max) if integer else None
    dim = integer and _is_dim(background)
    thr = k / (2.0 * math.sqrt(math.pi) * smooth_px)
    count = 0
    for f in sample:
        g = _gain(f, bg, ins, sat, integer, bool(np.isfinite(bg).all()), dim=dim)
        if not g > 0:
            continue
        z = np.clip((bg - f.astype(np.float32) / np.float32(g)) / sig, -3.0, 3.0)
        z[~ins] = 0.0
        zs = cv2.GaussianBlur(z, (0, 0), smooth_px, borderType=cv2.BORDER_REFLECT)
        m = ((zs > thr) & ins).astype(np.uint8)
        n_lab, _, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
        if n_lab > 1 and stats[1:, cv2.CC_STAT_AREA].max() >= min_area_px:
            count += 1
    return count, int(len(sample))
