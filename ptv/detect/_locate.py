"""Tracer localization: candidates by a matched filter, refinement of all of them at once."""

import functools
import itertools
import math
import threading

import cv2
import numba
import numpy as np
import pandas as pd
from scipy.spatial import cKDTree
from scipy.special import ndtri

from ..errors import InputError
from ._refine import (
    close_pairs,
    fit_centroid,
    fit_mle,
    radial_symmetry_centre,
    segment_close_pairs,
    shape_moments,
    split_scan,
    windows_and_start,
)

__all__ = ["locate_tracers", "locate_many", "locate_block"]

COLUMNS = ["x", "y", "mass", "size", "ecc", "signal", "ep", "ep_x", "ep_y",
           "background", "sigma", "significance"]

_MAX_SIGMA_SAMPLES = 40
_COLUMN_INDEX = pd.Index(COLUMNS)
_MAX_SPLIT_DISPERSION = 2.0  # median chi2/dof above which windows are not split
_DECIDE_WITHIN = 10  # frames locate_many may hold while looking for a frame with spots
_BRUTE_FORCE = 256  # up to this many points, neighbour pairs by brute force (compiled)
_BLOCK_SAMPLES = 4  # frames of a block whose noise estimates locate_block pools
_BATCH_BYTES = 32 * 2**20  # significance maps locate_block holds at once


def _robust_std_of(values):
    """1.4826 x the median absolute deviation (the standard deviation for a normal).

    Of values already subsampled: ~4096 give a relative precision of about 2 %, plenty
    for a threshold, and the median stays cheap.
    """
    if values.size == 0:
        return 0.0
    med = _median_of(values)
    return 1.4826 * float(_median_of(np.abs(values - med)))


def _median_of(a):
    """``np.median`` of a vector without NaN, by one partition (np.median's own call
    chain, with its two-element partition, took four times as long on ~4096 values):
    the middle value, or the mean of the middle two in ``a``'s dtype."""
    n = a.size
    h = n // 2
    part = np.partition(a, h)
    if n % 2:
        return part[h]
    return (part[:h].max() + part[h]) / part.dtype.type(2)


def _subsample(a, mask, step):
    a = a[::step, ::step]
    if mask is not None:
        return a[mask[::step, ::step]]
    return a.ravel()


class _MaskPlan:
    """Flat indices of the pixels the noise estimates read, for one mask and shape.

    ``_pixel_noise`` and the robust standard deviation in ``_prepare`` read strided
    subsamples of the masked pixels; a video's frames share one mask, so the indices
    of exactly those pixels (in the same order) are computed once and the estimates
    gather a few thousand values instead of masking whole frames.
    """

    def __init__(self, mask):
        self.mask = mask.copy()
        h, w = mask.shape
        flat = np.arange(h * w).reshape(h, w)
        # as in _pixel_noise: pairs of horizontal neighbours, every other row and pair
        step = 2 if mask.size > 40000 else 1
        ncol = (w - 1) // step
        hi = flat[::step][:, 1::step][:, :ncol]
        lo = flat[::step][:, :-1:step][:, :ncol]
        ms = mask[::step]
        m = (ms[:, 1::step] & ms[:, :-1:step])[:, :ncol]
        hi, lo = hi[m], lo[m]
        stride = max(1, hi.size // 8192)
        self.pair_hi, self.pair_lo = hi[::stride], lo[::stride]
        self.n_pairs = hi.size
        lev = flat[::step, ::step][mask[::step, ::step]]
        self.level = lev[:: max(1, lev.size // 4096)]
        # as in _prepare: the filtered image on the same grid, then _noise_sample's stride
        self.sd = lev[:: max(1, lev.size // 4096)]
        self.n_sd = lev.size


_PLANS = {}
_PLANS_LOCK = threading.Lock()  # ptv.analyze_video locates blocks in several threads


def _plan(mask):
    """The cached :class:`_MaskPlan` of ``mask`` (checked against a copy: never stale)."""
    key = (id(mask), mask.shape)
    plan = _PLANS.get(key)
    if plan is not None and np.array_equal(plan.mask, mask):
        return plan
    plan = _MaskPlan(mask)
    with _PLANS_LOCK:
        if len(_PLANS) >= 8:
            _PLANS.pop(next(iter(_PLANS)))
        _PLANS[key] = plan
    return plan


def _pixel_noise(img, mask):
    """Per-pixel noise variance and median level, robust to spots.

    The variance comes from horizontal neighbour differences ``d`` (every other row and
    pair, for speed): the mean of ``d^2`` over the 75 % smallest ``|d|``, divided by
    the value that trimmed mean has for a normal (0.40 of the full variance) and by 2.
    Spots and edges may then cover up to a quarter of the pairs without biasing it.
    """
    if mask is not None:
        # the same pixels as below, gathered by the mask's cached indices
        plan = _plan(mask)
        if plan.n_pairs == 0:
            return 0.0, 0.0
        flat = img.reshape(-1)
        a = np.abs(flat[plan.pair_hi].astype(np.float32) - flat[plan.pair_lo])
        level_px = flat[plan.level]
        return _noise_from(a, level_px)
    step = 2 if img.size > 40000 else 1
    sub = img[::step]
    d = (sub[:, 1::step].astype(np.float32) - sub[:, :-1:step])[:, : (img.shape[1] - 1) // step]
    if mask is not None:
        ms = mask[::step]
        m = (ms[:, 1::step] & ms[:, :-1:step])[:, : d.shape[1]]
        d = d[m]
        level_px = img[::step, ::step][mask[::step, ::step]]
    else:
        d = d.ravel()
        level_px = img[::step, ::step].ravel()
    if d.size == 0:
        return 0.0, 0.0
    a = np.abs(d[:: max(1, d.size // 8192)])  # ~8000 pairs: 1.6 % precision
    level_px = level_px[:: max(1, level_px.size // 4096)]
    return _noise_from(a, level_px)


def _noise_from(a, level_px):
    """Variance from the subsampled |differences| ``a``, median level of ``level_px``."""
    k = int(0.75 * (a.size - 1))
    cut = np.partition(a, k)[k]
    kept = a[a <= cut]
    frac = kept.size / a.size  # ties of integer data can keep more than 75 %
    var = 0.5 * float(np.mean(kept.astype(np.float64) ** 2)) / _trimmed_factor(frac) if kept.size else 0.0
    # (np.median's value by one partition; integers: the middle two averaged in double)
    level = float(_median_of(level_px if level_px.dtype.kind == "f" else level_px.astype(np.float64)))
    if level < 2.0:  # dim counts: the median of 0s and 1s says little; the mean is fine
        level = float(np.mean(level_px))
    return var, level


def _trimmed_factor(frac):
    """E[z^2 | |z| < c] for a standard normal, where P(|z| < c) = frac."""
    if frac >= 1.0:
        return 1.0
    c = float(ndtri(0.5 * (1.0 + frac)))
    return 1.0 - 2.0 * c * math.exp(-0.5 * c * c) / math.sqrt(2 * math.pi) / frac


def _noise_model(img, mask, noise, gain, offset, read_noise):
    """(gain, offset, read_var, name) of ``var = gain * (mu - offset) + read_var``."""
    return _noise_model_of([img], [mask], noise, gain, offset, read_noise)


def _noise_model_of(imgs, masks, noise, gain, offset, read_noise):
    """:func:`_noise_model` from one or several frames of one camera.

    With several frames (a block of a video) the variance and level are the medians
    of the frames' estimates, and the frames are photon counts if all are.
    """
    if noise == "poisson":
        return (1.0 if gain is None else float(gain), 0.0 if offset is None else float(offset),
                0.0 if read_noise is None else float(read_noise) ** 2, "poisson")
    if noise == "gaussian" and read_noise is not None:
        return 0.0, 0.0, max(float(read_noise) ** 2, 1e-12), "gaussian"
    est = [_pixel_noise(img, m) for img, m in zip(imgs, masks)]
    var = float(_median_of(np.array([e[0] for e in est], float)))  # np.median's values
    level = float(_median_of(np.array([e[1] for e in est], float)))
    if noise == "gaussian":
        return 0.0, 0.0, max(var, 1e-12), "gaussian"
    # auto: counts if the image is integer-valued photon counts (variance = mean)
    integral = all(np.issubdtype(img.dtype, np.integer) or bool(np.all(np.mod(img[::4, ::4], 1) == 0))
                   for img in imgs)
    counts = integral and level > 0 and min(img.min() for img in imgs) >= 0
    if counts and 0.75 < var / level < 1.33:
        return 1.0, 0.0, 0.0, "poisson"
    if counts and var / level >= 1.33:
        # dense spots (~200 per 64k px) cover more than the quarter of the neighbour
        # pairs the trimmed estimate ignores, and inflate it (var/level 1.5-2 on pure
        # Poisson frames): the same test on the pixels away from anything that stands
        # out of the Poisson noise the hypothesis predicts (4 sqrt(level)), with a
        # margin of 3 px. For a camera whose variance is g * level (g >= 1.5) that
        # exclusion clips its noise at 3.3 / sqrt(g - 1) sd or less, which lowers var
        # by under 10 %: still not counts
        est = [_pixel_noise_away(img, m, level) for img, m in zip(imgs, masks)]
        est = [e for e in est if e is not None]
        if est and 0.75 < float(_median_of(np.array(est, float))) / level < 1.33:
            return 1.0, 0.0, 0.0, "poisson"
    return 0.0, 0.0, max(var, 1e-12), "gaussian"


_AWAY_KERNEL = np.ones((3, 7), np.uint8)  # 3 px on a grid of every other row


def _pixel_noise_away(img, mask, level):
    """:func:`_pixel_noise`'s variance on the pixels farther than 3 px from any pixel
    beyond ``4 sqrt(level)`` of ``level`` (None if under 2000 pairs are left).

    On every other row (as _pixel_noise's pairs; the 3 px margin becomes 1 row and 3
    columns there), without its mask plans: this mask is new in every frame.
    """
    half = 4.0 * math.sqrt(level)
    sub = img[::2]
    out = ((sub > level + half) | (sub < level - half)).view(np.uint8)
    out = cv2.dilate(out, _AWAY_KERNEL)
    keep = out == 0
    if mask is not None:
        keep &= mask[::2]
    both = keep[:, 1:] & keep[:, :-1]
    n = int(np.count_nonzero(both))
    if n < 2000:
        return None
    d = np.abs(sub[:, 1:].astype(np.float32) - sub[:, :-1])[both]
    return _noise_from(d[:: max(1, n // 8192)], np.array([level]))[0]


def _check(image, diameter, polarity, mask, refine, noise):
    img = np.asarray(image)
    if img.ndim != 2:
        raise InputError(f"locate_tracers needs a 2-D image, got an array of shape {img.shape}.")
    if not (np.issubdtype(img.dtype, np.integer) or np.issubdtype(img.dtype, np.floating)):
        raise InputError(f"locate_tracers needs an integer or float image, got dtype {img.dtype}.")
    if img.size == 0:
        raise InputError("locate_tracers got an empty image.")
    if np.issubdtype(img.dtype, np.floating) and not np.isfinite(img).all():
        raise InputError("the image contains NaN or infinite values.")
    try:
        ok_d = float(diameter) >= 3 and math.isfinite(float(diameter))
    except (TypeError, ValueError):
        ok_d = False
    if not ok_d:
        raise InputError(f"diameter must be a number of pixels >= 3, got {diameter!r}.")
    if polarity not in ("auto", "bright", "dark"):
        raise InputError(f"polarity must be 'auto', 'bright' or 'dark', not {polarity!r}.")
    if refine not in ("mle", "fast"):
        raise InputError(f"refine must be 'mle' or 'fast', not {refine!r}.")
    if noise not in ("auto", "poisson", "gaussian"):
        raise InputError(f"noise must be 'auto', 'poisson' or 'gaussian', not {noise!r}.")
    if mask is not None:
        mask = np.asarray(mask)
        if mask.shape != img.shape or mask.dtype != bool:
            raise InputError(f"mask must be a boolean array of the image's shape {img.shape}.")
    return img, mask


def _check_sigma(sigma):
    """``sigma`` is None or a positive number of pixels (0 divided by zero in the fits)."""
    if sigma is None:
        return
    try:
        ok = math.isfinite(float(sigma)) and float(sigma) > 0
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise InputError(f"sigma must be a positive number of pixels, got {sigma!r}.")


def _gauss_ksize(sigma_k):
    return int(round(8.0 * sigma_k + 1.0)) | 1


def _filtered(img32, sigma_k, box, out=None):
    """Matched filter minus local mean: Gaussian(sigma_k) - box mean (box x box).

    ``out``: where to write it (an (M, N) float32 array), else a new array.
    """
    k = _gauss_ksize(sigma_k)
    g = cv2.GaussianBlur(img32, (k, k), sigma_k, borderType=cv2.BORDER_REFLECT)
    bg = cv2.blur(img32, (box, box), borderType=cv2.BORDER_REFLECT)
    return np.subtract(g, bg, out=out), bg


_FILTER_AS_IS = (np.dtype(np.uint8), np.dtype(np.uint16))


def _filtered_int(img, sigma_k, box, out=None):
    """:func:`_filtered` of ``img.astype(np.float32)`` for an 8- or 16-bit frame, the same
    bits: the box mean of integers is their exact sum (int32) times 1 / box^2 in double,
    rounded to float32, which is how ``cv2.blur`` computes it on floats (its double
    running sums of integer values are exact), in a third less time.  (The Gaussian
    stays on the float32 copy: OpenCV's integer-input filter rounds differently.)
    """
    k = _gauss_ksize(sigma_k)
    g = cv2.GaussianBlur(img.astype(np.float32), (k, k), sigma_k, borderType=cv2.BORDER_REFLECT)
    total = cv2.boxFilter(img, cv2.CV_32S, (box, box), normalize=False, borderType=cv2.BORDER_REFLECT)
    if out is None:
        out = np.empty(img.shape, np.float32)
    _minus_mean(g, total, 1.0 / (box * box), out)
    return out, None


@numba.njit(cache=True, nogil=True)
def _minus_mean(g, total, scale, out):
    """``out = g - float32(total * scale)`` (the scaling in double, as OpenCV's box mean)."""
    h, w = g.shape
    for i in range(h):
        for j in range(w):
            out[i, j] = g[i, j] - np.float32(total[i, j] * scale)


@functools.lru_cache(maxsize=16)
def _noise_gain(shape, sigma_k, box):
    """Standard deviation of the filtered image per unit white pixel noise, per pixel.

    The filter ``G - B`` is a difference of separable kernels, so for unit white noise
    ``var[i, j] = sum_q (G - B)[p, q]^2 = gy2[i] gx2[j] + by2[i] bx2[j] - 2 gby[i] gbx[j]``
    with the 1-D sums taken over the border-reflected kernels (computed here by
    filtering an identity matrix with the same OpenCV calls). Away from the edges it is
    the kernel's L2 norm; at the edges the reflected pixels enter twice and the noise is
    up to 1.5 times larger, which a single number would turn into false detections.
    """
    k = _gauss_ksize(sigma_k)

    def one_axis(n):
        eye = np.eye(n, dtype=np.float32)
        g = cv2.GaussianBlur(eye, (k, 1), sigma_k, sigmaY=0.1, borderType=cv2.BORDER_REFLECT)
        bx = cv2.blur(eye, (box, 1), borderType=cv2.BORDER_REFLECT)
        g, bx = g.astype(np.float64), bx.astype(np.float64)
        return (g * g).sum(axis=0), (bx * bx).sum(axis=0), (g * bx).sum(axis=0)

    gy2, by2, gby = one_axis(shape[0])
    gx2, bx2, gbx = one_axis(shape[1])
    var = np.outer(gy2, gx2) + np.outer(by2, bx2) - 2.0 * np.outer(gby, gbx)
    return np.sqrt(np.clip(var, 1e-30, None)).astype(np.float32)


@functools.lru_cache(maxsize=16)
def _inv_noise_gain(shape, sigma_k, box):
    return (1.0 / _noise_gain(shape, sigma_k, box)).astype(np.float32)


_NO_MASK = np.ones((0, 0), dtype=bool)


@numba.njit(cache=True, nogil=True)
def _excess(z, mask, level):
    """``sum(max(z - level, 0))`` and ``sum(max(-z - level, 0))`` over ``mask`` (empty: all).

    One compiled pass (two OpenCV thresholds, a masking and two sums cost 5-10 % of a
    frame's detection).
    """
    h, w = z.shape
    use_mask = mask.shape[0] > 0
    pos = 0.0
    neg = 0.0
    for i in range(h):
        for j in range(w):
            if use_mask and not mask[i, j]:
                continue
            v = z[i, j]
            if v > level:
                pos += v - level
            elif v < -level:
                neg += -v - level
    return pos, neg


def _peaks(f, sign, level, separation, mask):
    """Local extrema of ``sign * f`` above ``level`` (strict: a plateau gives several).

    A pixel is a candidate when no pixel of the disc of radius ``separation``
    (:func:`_disc_offsets`, clipped at the image edges) is higher (for ``sign < 0``:
    lower); the pixels in raster order.  That is what a
    dilation (or erosion) of the whole frame and a comparison give, but only the few
    pixels above the level are tested (the dilation cost 10 % of a frame).
    """
    hit = (f > level) if sign > 0 else (f < -level)
    if mask is not None:
        hit &= mask
    pts = cv2.findNonZero(hit.view(np.uint8))  # raster order; much faster than np.nonzero
    if pts is None:
        return np.zeros(0, np.intp), np.zeros(0, np.intp)
    pts = pts.reshape(-1, 2)
    dy, dx = _disc_offsets(int(separation))
    keep = _is_extremum(f, float(sign), pts, dy, dx)
    pts = pts[keep].astype(np.intp)
    return pts[:, 1], pts[:, 0]


@functools.lru_cache(maxsize=8)
def _disc_offsets(separation):
    """(dy, dx) offsets of the disc of radius ``separation`` (dx^2 + dy^2 <= separation^2).

    The disc, as trackpy's, not OpenCV's elliptical element: for a radius of 2 that
    also holds (1, 2) and (2, 1), 2.24 px away, and hid the second of two tracers
    2-2.3 px apart (in-focus recall 0.94 -> 0.96 on bench_robustness's baseline pair,
    whose trapped tracers often pass that close).
    """
    r = np.arange(-separation, separation + 1)
    dy, dx = np.meshgrid(r, r, indexing="ij")
    disc = dy**2 + dx**2 <= separation**2
    return dy[disc].astype(np.int64), dx[disc].astype(np.int64)


@numba.njit(cache=True, nogil=True)
def _is_extremum(f, sign, pts, dy, dx):
    """For each (x, y) of ``pts``: no pixel at the offsets (within the image) has a
    larger ``sign * f``."""
    h, w = f.shape
    out = np.empty(pts.shape[0], np.bool_)
    neg = sign < 0
    for n in range(pts.shape[0]):
        j, i = pts[n, 0], pts[n, 1]
        v = -f[i, j] if neg else f[i, j]
        peak = True
        for o in range(dy.shape[0]):
            ii = i + dy[o]
            jj = j + dx[o]
            if ii < 0 or ii >= h or jj < 0 or jj >= w:
                continue
            q = -f[ii, jj] if neg else f[ii, jj]
            if q > v:
                peak = False
                break
        out[n] = peak
    return out


def _drop_close(cy, cx, score, dist):
    """Keep the higher score of any two points closer than ``dist``."""
    if len(cy) < 2:
        return np.ones(len(cy), dtype=bool)
    if len(cy) <= _BRUTE_FORCE:
        pairs = close_pairs(cx, cy, dist)
    else:
        pairs = cKDTree(np.c_[cx, cy].astype(float)).query_pairs(dist, output_type="ndarray")
    keep = np.ones(len(cy), dtype=bool)
    if len(pairs) == 0:
        return keep
    order = np.argsort(-score, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    # greedy in order of score: a point is dropped if a kept, better point is close
    nbrs = [[] for _ in range(len(cy))]
    for i, j in pairs:
        nbrs[i].append(j)
        nbrs[j].append(i)
    for i in order:
        if keep[i]:
            for j in nbrs[i]:
                if rank[j] > rank[i]:
                    keep[j] = False
    return keep


class _Prepared:
    """Everything about one frame that does not depend on the candidates' refinement."""


def _filtered_frame(img, diameter, sigma, noise_model, out=None, exclude=None):
    """The matched-filtered frame ``f`` (before normalization), its box mean, image32.

    (The box mean and image32, the float32 image filtered, are None for 8- and 16-bit
    unsigned frames without the Anscombe transform: they are filtered as they are,
    while the box sums fit in int32.)  ``exclude``: pixels (an (M, N) bool array, e.g.
    the cells) left out of the box mean (:func:`_filtered_excluding`).
    """
    sigma_k = float(sigma) if sigma is not None else float(diameter) / 5.0
    box = 2 * int(round(diameter)) + 1
    gain, offset, read_var, name = noise_model
    if exclude is not None and not exclude.any():
        exclude = None
    if (exclude is None and name != "poisson" and img.dtype in _FILTER_AS_IS
            and box * box * np.iinfo(img.dtype).max < 2**31):
        f, bg = _filtered_int(img, sigma_k, box, out)
        return f, bg, None, sigma_k, box
    img32 = img.astype(np.float32)  # a copy: the caller's array is never touched
    if name == "poisson":
        # Anscombe transform: Poisson counts -> sqrt(k + 3/8), noise of standard
        # deviation 1/2 and nearly symmetric, so that the threshold's false-alarm rate
        # is the Gaussian one (plain counts at 5-10 per pixel have a heavy upper tail
        # that raises it tenfold)
        if offset != 0.0:
            img32 -= np.float32(offset)
        if gain != 1.0:
            img32 *= np.float32(1.0 / gain)
        if offset != 0.0 or not np.issubdtype(img.dtype, np.unsignedinteger):
            np.maximum(img32, np.float32(0.0), out=img32)
        # (generalized Anscombe with read noise: sqrt(k + 3/8 + read^2), read in electrons)
        img32 += np.float32(0.375 + (read_var / gain**2 if gain > 0 else 0.0))
        cv2.sqrt(img32, dst=img32)
    if exclude is not None:
        f, bg = _filtered_excluding(img32, sigma_k, box, exclude, out)
    else:
        f, bg = _filtered(img32, sigma_k, box, out)
    return f, bg, img32, sigma_k, box


# a pixel's local mean leaves out the excluded pixels when at least this fraction of its
# box is left (elsewhere, deep inside an excluded region, the plain box mean)
_MIN_KEPT = 0.25


def _filtered_excluding(img32, sigma_k, box, exclude, out=None):
    """:func:`_filtered` with the box mean taken over the pixels not in ``exclude`` only.

    A dark cell's edge within the box (11 px for 1 um tracers at 0.23 um/px) lowers
    the plain box mean by up to half the cell's contrast, and a dark tracer 1-1.5 um
    from the outline then loses most of its significance (in-focus recall 0.34 there,
    ``benchmarks/bench_robustness.py``): the mean of the box's plasma pixels is the
    level the tracer is seen against.  Where fewer than ``_MIN_KEPT`` of the box's
    pixels are left, the plain box mean.
    """
    k = _gauss_ksize(sigma_k)
    g = cv2.GaussianBlur(img32, (k, k), sigma_k, borderType=cv2.BORDER_REFLECT)
    keep = (~exclude).astype(np.float32)
    plain = cv2.blur(img32, (box, box), borderType=cv2.BORDER_REFLECT)
    frac = cv2.blur(keep, (box, box), borderType=cv2.BORDER_REFLECT)
    kept = cv2.blur(img32 * keep, (box, box), borderType=cv2.BORDER_REFLECT)
    use = frac >= _MIN_KEPT
    bg = np.where(use, kept / np.maximum(frac, _MIN_KEPT), plain).astype(np.float32)
    return np.subtract(g, bg, out=out), bg


def _noise_sample(f, inv_gain, mask, plan=None):
    """The ~4096 values of the normalized filtered frame its robust standard deviation reads."""
    step = 2 if f.size > 40000 else 1
    if mask is not None and step == (2 if mask.size > 40000 else 1):
        plan = plan or _plan(mask)  # the same values, gathered (see _MaskPlan)
        return f.reshape(-1)[plan.sd] * inv_gain.reshape(-1)[plan.sd]
    vals = _subsample(f, mask, step) * _subsample(inv_gain, mask, step)
    return vals[:: max(1, vals.size // 4096)]


class _Static:
    """A video's static scene for the detector: the background image, subtracted from each
    frame (scaled by the frame's gain) before the matched filter, and where its pixels
    are noisier than their level predicts (wall edges that shimmer, texture, compression
    artefacts), the factor by which the significance there is divided.

    Built from a :class:`ptv.detect.Background` (``image``, ``sigma``: the noise as a
    function of the level, ``pixel_sigma``: each pixel's own) or a bare image (no
    per-pixel noise). The filtered background and the excess map are cached per
    filter and noise model: a video's frames share them.
    """

    def __init__(self, background):
        image = getattr(background, "image", background)
        self.image = np.ascontiguousarray(np.asarray(image, np.float32))
        ps = getattr(background, "pixel_sigma", None)
        sg = getattr(background, "sigma", None)
        self.ratio2 = None
        if ps is not None and sg is not None:
            self.ratio2 = (np.asarray(ps, np.float32) / np.maximum(np.asarray(sg, np.float32), 1e-6)) ** 2
        step = 3
        b = self.image[::step, ::step]
        use = b > 1.0
        self.gain_idx = np.flatnonzero(use.ravel())
        self.gain_bg = b[use]
        self.step = step
        self._cache = {}

    def gain(self, img):
        """The frame's illumination gain: the median ratio to the background."""
        if not self.gain_bg.size:
            return 1.0
        x = img[::self.step, ::self.step].reshape(-1)[self.gain_idx].astype(np.float32)
        g = float(_median_of(x / self.gain_bg))
        return g if math.isfinite(g) and g > 0 else 1.0

    def filtered(self, diameter, sigma, noise_model):
        key = ("f", float(diameter), sigma, tuple(noise_model[:3]), noise_model[3])
        if key not in self._cache:
            bgimg = self.image
            if noise_model[3] == "poisson":
                f, _, _, _, _ = _filtered_frame(bgimg, diameter, sigma, noise_model)
            else:
                sigma_k = float(sigma) if sigma is not None else float(diameter) / 5.0
                f, _ = _filtered(bgimg.copy(), sigma_k, 2 * int(round(diameter)) + 1)
            self._cache[key] = f
        return self._cache[key]

    def excess(self, sigma_k):
        """Per pixel, the noise of the filtered frame over what the level predicts (>= 1)."""
        if self.ratio2 is None:
            return None
        key = ("e", sigma_k)
        if key not in self._cache:
            # the squared ratio averaged over the matched filter's energy footprint (a
            # Gaussian of sigma_k / sqrt 2); below 1.1 it is taken as 1 (the per-pixel
            # estimate from ~200 frames scatters by ~10 % in variance)
            k = _gauss_ksize(sigma_k / math.sqrt(2.0))
            r2 = cv2.GaussianBlur(self.ratio2, (k, k), sigma_k / math.sqrt(2.0), borderType=cv2.BORDER_REFLECT)
            ex = np.where(r2 > 1.1, np.sqrt(np.maximum(r2, 1.0)), 1.0).astype(np.float32)
            self._cache[key] = None if np.all(ex == 1.0) else (1.0 / ex).astype(np.float32)
        return self._cache[key]


_STATICS = {}


def _static_of(background):
    """The cached :class:`_Static` of ``background`` (None: none)."""
    if background is None:
        return None
    key = id(background)
    hit = _STATICS.get(key)
    if hit is not None and hit[0] is background:
        return hit[1]
    st = _Static(background)
    with _PLANS_LOCK:
        if len(_STATICS) >= 4:
            _STATICS.pop(next(iter(_STATICS)))
        _STATICS[key] = (background, st)
    return st


def _prepare(img, diameter, polarity, mask, threshold, sigma, separation, noise_model, out=None, plan=None,
             static=None, exclude=None):
    """Candidates of one frame: the significance map ``p.f`` (in ``out`` if given), the
    polarity ``p.sign``, the candidates ``p.cy, p.cx`` and their ``p.signif``.

    ``plan``: ``_plan(mask)`` if the caller has it (a block's frames share a mask).
    ``exclude``: pixels left out of the local mean (:func:`_filtered_excluding`).
    """
    f, bg, img32, sigma_k, box = _filtered_frame(img, diameter, sigma, noise_model, out, exclude=exclude)
    inv_gain = _inv_noise_gain(img.shape, sigma_k, box)
    name = noise_model[3]
    if static is not None and static.image.shape == img.shape:
        # the static scene out (walls, texture, halos): the filtered background times
        # the frame's gain (flicker, drift); for counts the Anscombe of a scaled image
        # is sqrt(gain) times that of the image, less a constant the filter removes
        g = static.gain(img)
        fb = static.filtered(diameter, sigma, noise_model)
        cv2.scaleAdd(fb, -(math.sqrt(g) if name == "poisson" else g), f, dst=f)
    if name == "poisson":
        sd_px = 0.5  # known exactly: no estimate
    else:
        # robust standard deviation of the filtered image, in units of pixel noise
        sd_px = _robust_std_of(_noise_sample(f, inv_gain, mask, plan))
        if np.issubdtype(img.dtype, np.integer):
            # integer data always carry at least the rounding noise, 1/sqrt(12)
            sd_px = max(sd_px, 0.2887)
        else:
            lo, hi, _, _ = cv2.minMaxLoc(img32)
            top = max(abs(lo), abs(hi))
            if sd_px <= 1e-6 * top:
                # a noise-free float frame (synthetic): the floor makes a flat frame
                # give nothing (float32 rounding is ~1e-7 of the image) and keeps
                # spots down to ~10 % of the brightest while ignoring the filter's own
                # ripples (kernel tails, box edges: ~1e-3 of the peak)
                flo, fhi, _, _ = cv2.minMaxLoc(f)
                sd_px = max(1e-5 * top + 1e-30,
                            0.015 * max(abs(flo), abs(fhi)) * float(inv_gain.max()))
    cv2.multiply(f, inv_gain, dst=f, scale=1.0 / sd_px)  # the significance map
    if static is not None and static.image.shape == img.shape:
        inv_excess = static.excess(sigma_k)
        if inv_excess is not None:  # pixels noisier than their level: less significant
            cv2.multiply(f, inv_excess, dst=f)
    sd_f = 1.0
    level = threshold
    sep = int(separation) if separation is not None else max(2, int(round(diameter)) // 2)
    if polarity == "auto":
        # the sign whose pixels carry more significance above the threshold
        bright, dark = _excess(f, _NO_MASK if mask is None else mask, float(level))
        sign = 1.0 if bright >= dark else -1.0
    else:
        sign = 1.0 if polarity == "bright" else -1.0
    cy, cx = _peaks(f, sign, level, sep, mask)
    p = _Prepared()
    p.f, p.bg, p.sd_f, p.sign, p.sigma_k, p.box, p.sep = f, bg, sd_f, sign, sigma_k, box, sep
    vals = f[cy, cx]
    signif = np.abs(vals) / sd_f
    srt = np.sort(vals)
    if np.any(srt[1:] == srt[:-1]):  # ties (plateaus): keep one per neighbourhood
        keep = _drop_close(cy, cx, signif, sep - 1e-9)
        cy, cx, signif = cy[keep], cx[keep], signif[keep]
    p.cy, p.cx, p.signif = cy, cx, signif
    return p


def _refine_all(img, p, sigma, *, refine, noise_model, saturation, fit_sigma, max_iter, r,
                start=None, pairs=False):
    cy, cx = p.cy, p.cx
    # windows, the parabola vertex of the filtered image as the start of the centre, and
    # for "mle" background = mean of the window's outer ring, amplitude = the rest
    win, wt, x0, y0, A0, b0 = windows_and_start(img, p.f, cy, cx, r, saturation, p.sign)
    if refine == "fast":
        params, sd, ok = fit_centroid(win, wt, x0, y0, sigma, sign=p.sign, noise=noise_model)
        return win, wt, params, sd[:, 0], sd[:, 1], ok
    if start is not None:  # converged values of an earlier fit (sigma estimation)
        have = np.isfinite(start[:, 0])
        x0, y0, A0, b0 = (np.where(have, start[:, k], v) for k, v in enumerate((x0, y0, A0, b0)))
    if pairs is False:  # not given (None: given, and there are none)
        pairs = _pairs(cy, cx, r)
    params, cov, ok = fit_mle(win, wt, x0, y0, A0, b0, sigma, sign=p.sign, noise=noise_model,
                              fit_sigma=fit_sigma, n_iter=max_iter, pairs=pairs, cy=cy, cx=cx,
                              saturation=saturation)
    with np.errstate(invalid="ignore"):
        ep_x, ep_y = np.sqrt(cov[:, 0, 0]), np.sqrt(cov[:, 1, 1])
    return win, wt, params, ep_x, ep_y, ok


def _estimate_sigma(img, p, sigma_guess, *, noise_model, saturation, r):
    """Median sigma of a 5-parameter fit on the most significant candidates.

    Returns ``(sigma or None, start)`` with ``start`` (n, 4) the fitted ``x, y, A, b``
    of those candidates (NaN elsewhere), a close start for the final fit.
    """
    start = np.full((len(p.cy), 4), np.nan)
    if len(p.cy) == 0:
        return None, start
    top = np.argsort(-p.signif, kind="stable")[:_MAX_SIGMA_SAMPLES]
    q = _Prepared()
    q.__dict__.update(p.__dict__)
    q.cy, q.cx, q.signif = p.cy[top], p.cx[top], p.signif[top]
    _, _, params, _, _, ok = _refine_all(img, q, sigma_guess, refine="mle", noise_model=noise_model,
                                         saturation=saturation, fit_sigma=True, max_iter=20, r=r)
    start[top[ok]] = params[ok, :4]
    s = params[ok, 4]
    s = s[(s > 0.31) & (s < 2.9 * r)]
    if len(s) < 3:
        return None, start
    return float(np.median(s)), start


def _pairs(cy, cx, r):
    """Both orders ``(i, j)`` of the candidates closer than ``2 r`` (their windows overlap)."""
    n = len(cy)
    if n < 2:
        return None
    if n <= _BRUTE_FORCE:  # brute force beats building a k-d tree for a frame's worth of spots
        pairs = close_pairs(cx, cy, 2 * r, both=True)
        return pairs if len(pairs) else None
    pairs = cKDTree(np.c_[cx, cy].astype(float)).query_pairs(2 * r, output_type="ndarray")
    return np.concatenate([pairs, pairs[:, ::-1]]) if len(pairs) else None


def _split(img, p, win, wt, params, ok, sig, *, r, threshold, mask, noise_model, saturation,
           fit_sigma, max_iter, ep, pairs=False, gate=3.0):
    """One round of "is there a second spot in this window?" and a joint refit.

    Two spots closer than the matched filter resolves (about 4 sigma) give one
    candidate and a fit that does not explain its window. For the windows whose
    chi-square is too large (``gate`` = 3 standard deviations above its degrees of
    freedom, after dividing by the frame's typical over-dispersion), the score statistic
    of one more spot (``split_scan``) is scanned over the residual; where it exceeds
    ``threshold`` a candidate is added there and refitted jointly with the candidates
    whose windows it touches, the old ones from their estimates. Frames whose typical
    window has a chi-square per degree of freedom above 2 are not split at all.

    ``pairs``: :func:`_pairs` of ``p``'s candidates if already known.
    """
    if pairs is False:
        pairs = _pairs(p.cy, p.cx, r)
    check = ok.copy()
    if saturation is not None:  # a clipped spot is the model's weakest case: not split
        check &= ~np.any(win >= saturation, axis=(1, 2))
    kw = dict(sign=p.sign, noise=noise_model, min_distance=max(2.0, 1.5 * sig))
    # first the chi-square of every window (an infinite gate skips the scan): their
    # median is the frame's over-dispersion (PSF not Gaussian, noise model off; 1 for
    # the synthetic spots, ~24 on the H.264 bulk-water video); with fewer than 5
    # windows there is no "typical" window and none is assumed
    _, _, _, chi = split_scan(win, wt, params, pairs, p.cy, p.cx, gate=np.inf, check=check, **kw)
    good = chi[np.isfinite(chi)]
    disp = max(1.0, float(_median_of(good))) if len(good) >= 5 else 1.0
    _split.last_dispersion = disp
    if disp > _MAX_SPLIT_DISPERSION:
        # the Gaussian model does not describe a typical spot of this frame (real
        # beads with rings, compressed video): a poor fit then says nothing about a
        # hidden second spot, and splitting would cut single beads in two
        return p, win, wt, params, ep[0], ep[1], ok, 0
    # the scan only where the gate may open: the kernel's own test (chi2 / disp - dof
    # >= gate sqrt(2 dof)) on the chi-square just computed, with a margin for the
    # summation order of dof; the kernel decides exactly, and a window left out gives
    # T = 0 as a gated one does (the same T, px, py as scanning every window)
    with np.errstate(invalid="ignore"):
        dof = np.maximum(wt.sum(axis=(1, 2)) - 4.0, 1.0)
        scan = check & ~(chi * dof / disp - dof < gate * np.sqrt(2.0 * dof) - 1e-6 * (1.0 + dof))
    T, px, py, _ = split_scan(win, wt, params, pairs, p.cy, p.cx, dispersion=disp, gate=gate, check=scan,
                              **kw)
    new = ok & (T > threshold)
    ncy, ncx = p.cy[new] + py[new], p.cx[new] + px[new]
    h, w = img.shape
    inside = (ncy >= 0) & (ncy < h) & (ncx >= 0) & (ncx < w)
    if mask is not None:
        inside[inside] &= mask[ncy[inside], ncx[inside]]
    parents = np.flatnonzero(new)[inside]
    if len(parents) == 0:
        return p, win, wt, params, ep[0], ep[1], ok, 0
    ncy, ncx = ncy[inside], ncx[inside]
    n_old, n_new = len(p.cy), len(parents)
    q = _Prepared()
    q.__dict__.update(p.__dict__)
    q.cy = np.concatenate([p.cy, ncy])
    q.cx = np.concatenate([p.cx, ncx])
    q.signif = np.concatenate([p.signif, T[parents]])
    start = np.where(ok[:, None], params[:, :4], np.nan)
    start[parents, 2] *= 0.5  # the parent's light is shared with the new spot
    born = np.c_[np.zeros((n_new, 2)), params[parents, 2:4]]
    born[:, 2] *= 0.5
    start = np.concatenate([start, born])
    s0 = np.concatenate([np.where(ok, params[:, 4], sig), params[parents, 4]]) if fit_sigma else sig
    # the refit: the new spots, their parents, the candidates whose windows overlap
    # theirs (they carry the new light) and the failed fits (a second chance, as before)
    # are refitted; with them, as context, the candidates overlapping those, whose refit
    # is discarded (their own outer neighbours are not in the fit). The candidates
    # farther away keep their converged estimates: a full refit restarted them there and
    # moved them by under its tolerance (dense frames: 217 spots refitted for 1-2 splits)
    qpairs = _pairs(q.cy, q.cx, r)
    n_all = n_old + n_new
    ring1 = np.zeros(n_all, dtype=bool)
    ring1[parents] = True
    ring1[n_old:] = True
    ring1[:n_old] |= ~ok
    if qpairs is not None:
        ring1[qpairs[ring1[qpairs[:, 0]], 1]] = True
        ring2 = ring1.copy()
        ring2[qpairs[ring1[qpairs[:, 0]], 1]] = True
    else:
        ring2 = ring1
    sub = np.flatnonzero(ring2)
    spairs = None
    if qpairs is not None:
        inner = ring2[qpairs[:, 0]] & ring2[qpairs[:, 1]]
        remap = np.full(n_all, -1, dtype=np.int64)
        remap[sub] = np.arange(len(sub))
        spairs = remap[qpairs[inner]]
        spairs = spairs if len(spairs) else None
    qs = _Prepared()
    qs.__dict__.update(q.__dict__)
    qs.cy, qs.cx, qs.signif = q.cy[sub], q.cx[sub], q.signif[sub]
    s_sub = s0[sub] if fit_sigma else sig
    win_s, wt_s, params_s, ex_s, ey_s, ok_s = _refine_all(
        img, qs, s_sub, refine="mle", noise_model=noise_model, saturation=saturation,
        fit_sigma=fit_sigma, max_iter=max_iter, r=r, start=start[sub], pairs=spairs)
    take = ring1[sub]
    dst = sub[take]
    pad = np.zeros((n_new,) + win.shape[1:])
    win_q, wt_q = np.concatenate([win, pad]), np.concatenate([wt, pad])
    params_q = np.concatenate([params, np.zeros((n_new, params.shape[1]))])
    ex_q, ey_q = np.concatenate([ep[0], np.zeros(n_new)]), np.concatenate([ep[1], np.zeros(n_new)])
    ok_q = np.concatenate([ok, np.zeros(n_new, dtype=bool)])
    win_q[dst], wt_q[dst], params_q[dst] = win_s[take], wt_s[take], params_s[take]
    ex_q[dst], ey_q[dst], ok_q[dst] = ex_s[take], ey_s[take], ok_s[take]
    return q, win_q, wt_q, params_q, ex_q, ey_q, ok_q, n_new


def _empty_arrays():
    return {c: np.zeros(0) for c in COLUMNS}


def _to_frame(cols, frame):
    # one float block and a prebuilt column index: much cheaper than a dict in pandas
    block = np.column_stack([np.asarray(cols[c], dtype=np.float64) for c in COLUMNS])
    df = pd.DataFrame(block.reshape(-1, len(COLUMNS)), columns=_COLUMN_INDEX)
    if frame is not None:
        df["frame"] = np.full(len(df), frame, dtype=np.int64)
    return df


_RING_MIN_DIAMETER = 9.0  # px: smaller features are not resolved as rings
_RING_CONTRAST = 5.0  # sd of a radial bin's mean, for each sign of a ring's profile


def _ring_features(img, p, diameter, noise_model, mask, level):
    """Rings (defocused beads in bright field, Airy patterns) among the candidates.

    A bead in bright field images as a ring: a dark ring around a brighter centre or a
    bright one around a darker centre. The matched filter of a Gaussian spot finds its
    centre (one sign) or several points of its ring (the other sign), and a Gaussian
    fit of either does not describe it (on tests/data/brightfield-rings the fits of
    the ring points all failed: "dark" found none, "bright" the centres of 3 of 5).
    Here every candidate of either sign, most significant first, is tested: the
    radial-symmetry centre (:func:`ptv.detect._refine.radial_symmetry_centre`) of a
    window of half-width ``diameter / 2 + 3`` around it, recentred twice; the radial
    profile about that centre, less the window border's median, is a **ring** when it
    holds both signs beyond 5 sd of a bin's mean noise (the noise model's sd at the
    border level over the bin's pixel count) within ``diameter / 2 + 1``. A Gaussian
    spot's profile has one sign. A ring is one feature at its symmetry centre; the
    candidates within 0.75 ``diameter`` of it are its parts and are not fitted, nor
    those within 2 diameters with under a tenth of its significance (its fringes).

    Returns ``(rows, absorbed)``: the ring features' column dict (or None) and a bool
    array over ``p``'s candidates.
    """
    absorbed = np.zeros(len(p.cy), bool)
    if float(diameter) < _RING_MIN_DIAMETER:
        return None, absorbed
    oy, ox = _peaks(p.f, -p.sign, level, p.sep, mask)
    cy = np.concatenate([p.cy, oy])
    cx = np.concatenate([p.cx, ox])
    sig = np.abs(p.f[cy, cx])
    h, w = img.shape
    R = int(math.ceil(float(diameter) / 2.0)) + 3
    rmax = float(diameter) / 2.0 + 1.0
    gain, offset, read_var, _ = noise_model
    yy, xx = np.mgrid[-R:R + 1, -R:R + 1]
    rings = []
    for i in np.argsort(-sig, kind="stable"):
        if rings and min(math.hypot(cx[i] - r[0], cy[i] - r[1]) for r in rings) < 0.75 * float(diameter):
            continue
        x0, y0 = int(cx[i]), int(cy[i])
        ok = True
        for _ in range(3):
            if y0 - R < 0 or x0 - R < 0 or y0 + R >= h or x0 + R >= w:
                ok = False
                break
            win = img[y0 - R:y0 + R + 1, x0 - R:x0 + R + 1].astype(np.float64)
            (ux, uy), (ex, ey) = radial_symmetry_centre(win)
            if not (math.isfinite(ux) and math.isfinite(uy)):
                ok = False
                break
            nx, ny = x0 - R + ux, y0 - R + uy
            if abs(nx - x0) < 0.5 and abs(ny - y0) < 0.5:
                break
            x0, y0 = int(round(nx)), int(round(ny))
        if not ok or math.hypot(nx - cx[i], ny - cy[i]) > 0.75 * float(diameter):
            continue
        border = np.concatenate([win[0], win[-1], win[1:-1, 0], win[1:-1, -1]])
        bg = float(np.median(border))
        var_px = gain * max(bg - offset, 1e-6) + read_var if gain > 0 else read_var
        rr = np.hypot(xx - (ux - R), yy - (uy - R))
        b = np.floor(rr).astype(int)
        inside = rr <= rmax
        nb = np.bincount(b[inside])
        prof = np.bincount(b[inside], weights=(win - bg)[inside]) / np.maximum(nb, 1)
        sd = math.sqrt(max(var_px, 1e-12)) / np.sqrt(np.maximum(nb, 1))
        z = prof / sd
        if not (z.max() > _RING_CONTRAST and z.min() < -_RING_CONTRAST):
            continue
        mass = float(np.sum((win - bg)[inside]))
        k = int(np.argmax(np.abs(prof)))
        rings.append((nx, ny, ex, ey, abs(mass), k + 0.5, float(np.abs(prof).max()), bg, float(np.abs(z).max()),
                      float(sig[i])))
    if not rings:
        return None, absorbed
    r = np.array(rings)
    if len(p.cy):
        d = np.hypot(p.cx[:, None] - r[None, :, 0], p.cy[:, None] - r[None, :, 1])
        absorbed = (d < 0.75 * float(diameter)).any(axis=1)
        # a ring's outer fringes (the next Airy rings, ~1.5 diameters out on the real
        # beads) give weak candidates: within 2 diameters and under a tenth of the
        # significance of the candidate that found the ring, they are its fringes
        absorbed |= ((d < 2.0 * float(diameter)) & (p.signif[:, None] < 0.1 * r[None, :, 9])).any(axis=1)
    keep = np.ones(len(r), bool)
    if mask is not None:
        keep = mask[np.clip(np.round(r[:, 1]).astype(int), 0, h - 1), np.clip(np.round(r[:, 0]).astype(int), 0, w - 1)]
    r = r[keep]
    if not len(r):
        return None, absorbed
    cols = {"x": r[:, 0], "y": r[:, 1], "mass": r[:, 4], "size": r[:, 5], "ecc": np.zeros(len(r)),
            "signal": r[:, 6], "ep": np.sqrt(0.5 * (r[:, 2] ** 2 + r[:, 3] ** 2)), "ep_x": r[:, 2],
            "ep_y": r[:, 3], "background": r[:, 7], "sigma": np.full(len(r), np.nan), "significance": r[:, 8]}
    return cols, absorbed


def _locate_arrays(image, diameter, *, polarity, mask, threshold, refine, sigma, fit_sigma,
                   noise, gain, offset, read_noise, saturation, separation, max_iter, split,
                   noise_model=None, background=None, exclude=None):
    """Core of :func:`locate_tracers`: a dict of column arrays and the attrs dict.

    ``noise_model`` may be given, estimated once for a block of frames
    (:func:`locate_block`); ``exclude``: pixels left out of the detection filter's
    local mean (:func:`_filtered_excluding`).
    """
    img, mask = _check(image, diameter, polarity, mask, refine, noise)
    if fit_sigma and refine != "mle":
        raise InputError("fit_sigma needs refine='mle'.")
    _check_sigma(sigma)
    if saturation == "auto":
        saturation = float(np.iinfo(img.dtype).max) if np.issubdtype(img.dtype, np.integer) else None
    if noise_model is None:
        noise_model = _noise_model(img, mask, noise, gain, offset, read_noise)
    p = _prepare(img, diameter, polarity, mask, float(threshold), sigma, separation, noise_model,
                 static=_static_of(background), exclude=exclude)
    sigma_guess = float(sigma) if sigma is not None else float(diameter) / 5.0
    r = max(2, int(math.ceil(3.0 * sigma_guess)))
    attrs = {"polarity": "bright" if p.sign > 0 else "dark", "noise": noise_model[3],
             "n_candidates": int(len(p.cy))}
    rings, absorbed = _ring_features(img, p, diameter, noise_model, mask, float(threshold))
    attrs["n_rings"] = 0 if rings is None else len(rings["x"])
    if absorbed.any():
        keep = ~absorbed
        p.cy, p.cx, p.signif = p.cy[keep], p.cx[keep], p.signif[keep]
    if len(p.cy) == 0:
        attrs["sigma"] = sigma_guess
        attrs["n_rejected"] = 0
        return (_empty_arrays() if rings is None else rings), attrs
    pairs = _pairs(p.cy, p.cx, r) if refine == "mle" else False  # the fits' and the split's
    if sigma is None and not fit_sigma and refine == "mle":
        # one pass with sigma free per spot (the position bound does not change: x and
        # sigma are orthogonal in the Fisher information of a symmetric spot), then the
        # spots whose sigma fit failed or strayed are refitted with the frame's median
        win, wt, params, ep_x, ep_y, ok = _refine_all(
            img, p, sigma_guess, refine="mle", noise_model=noise_model[:3], saturation=saturation,
            fit_sigma=True, max_iter=max_iter, r=r, pairs=pairs)
        s_fit = params[:, 4]
        good = ok & (s_fit > 0.31) & (s_fit < 2.9 * r)
        sig = float(_median_of(s_fit[good])) if good.sum() >= 3 else sigma_guess
        redo = ~(good & (s_fit > sig / 1.5) & (s_fit < sig * 1.5))
        if good.sum() < 3:
            redo[:] = True
        if redo.any():
            start = np.where(ok[:, None], params[:, :4], np.nan)[redo]
            q = _Prepared()
            q.__dict__.update(p.__dict__)
            q.cy, q.cx, q.signif = p.cy[redo], p.cx[redo], p.signif[redo]
            _, _, params_r, ex_r, ey_r, ok_r = _refine_all(
                img, q, sig, refine="mle", noise_model=noise_model[:3], saturation=saturation,
                fit_sigma=False, max_iter=max_iter, r=r, start=start)
            params[redo], ep_x[redo], ep_y[redo], ok[redo] = params_r, ex_r, ey_r, ok_r
    else:
        if sigma is None and not fit_sigma:  # refine="fast": sigma from an MLE subset
            est, _ = _estimate_sigma(img, p, sigma_guess, noise_model=noise_model[:3],
                                     saturation=saturation, r=r)
            sig = est if est is not None else sigma_guess
        else:
            sig = sigma_guess
        win, wt, params, ep_x, ep_y, ok = _refine_all(
            img, p, sig, refine=refine, noise_model=noise_model[:3], saturation=saturation,
            fit_sigma=fit_sigma, max_iter=max_iter, r=r, pairs=pairs)
    attrs["sigma"] = sig
    attrs["n_split"] = 0
    # the chi-square of a window means something only if the noise model describes
    # the spots: photon counts. Under the constant-variance model a bright spot's own
    # shot noise alone fails the test (and would be cut in two)
    if refine == "mle" and split and noise_model[3] == "poisson" and ok.any():
        p, win, wt, params, ep_x, ep_y, ok, n_new = _split(
            img, p, win, wt, params, ok, sig, r=r, threshold=float(threshold), mask=mask,
            noise_model=noise_model[:3], saturation=saturation, fit_sigma=fit_sigma,
            max_iter=max_iter, ep=(ep_x, ep_y), pairs=pairs)
        attrs["n_split"] = n_new
    x = p.cx + params[:, 0]
    y = p.cy + params[:, 1]
    h, w = img.shape
    ok &= (x > -0.5) & (x < w - 0.5) & (y > -0.5) & (y < h - 0.5)
    if mask is not None:
        ok[ok] &= mask[np.round(y[ok]).astype(int), np.round(x[ok]).astype(int)]
    idx = np.flatnonzero(ok)
    if len(idx) > 1:  # two candidates that converged onto one spot (a ragged blob)
        idx = idx[_drop_close(y[idx], x[idx], p.signif[idx], 0.5 * sig)]
    attrs["n_rejected"] = int(len(p.cy) - len(idx))
    size, ecc = shape_moments(win[idx], wt[idx], params[idx, 0], params[idx, 1], params[idx, 3],
                              p.sign, float(diameter) / 2.0)
    cols = _spot_columns(idx, x, y, params, ep_x, ep_y, p.signif, size, ecc)
    if rings is not None:
        cols = {c: np.concatenate([cols[c], rings[c]]) for c in COLUMNS}
    return cols, attrs


def _spot_columns(idx, x, y, params, ep_x, ep_y, signif, size, ecc):
    """The output columns of the refined spots ``idx`` (fits ``params``: x, y, amplitude,
    background, sigma), with their shape moments ``size`` and ``ecc``."""
    s_used = params[idx, 4]
    A = np.abs(params[idx, 2])
    return {
        "x": x[idx], "y": y[idx], "mass": A, "size": size, "ecc": ecc,
        "signal": A / (2 * np.pi * s_used**2),
        "ep": np.sqrt(0.5 * (ep_x[idx] ** 2 + ep_y[idx] ** 2)), "ep_x": ep_x[idx], "ep_y": ep_y[idx],
        "background": params[idx, 3], "sigma": s_used, "significance": signif[idx],
    }


def locate_tracers(image, diameter, *, polarity="auto", mask=None, threshold=6.0, refine="mle",
                   sigma=None, fit_sigma=False, noise="auto", gain=None, offset=None,
                   read_noise=None, saturation="auto", separation=None, max_iter=20,
                   split=True, frame=None, background=None):
    """Find bright or dark tracers in one frame and localize them to a fraction of a pixel.

    Two stages. **Candidates**: the image (for photon counts first Anscombe-transformed,
    ``sqrt(k + 3/8)``, so that its noise is nearly Gaussian with a known standard
    deviation 1/2) is filtered with a Gaussian of the spot's sigma minus a local box
    mean (``2 * diameter + 1`` wide) and divided, pixel by pixel, by the standard
    deviation that filter gives to the noise (exact, including the image borders;
    for non-Poisson data the noise level is the robust standard deviation, 1.4826
    MAD, of the filtered image over the mask). Local extrema of this significance map
    (OpenCV dilation, radius ``separation``) above ``threshold`` that lie where
    ``mask`` is True become candidates.
    **Refinement** of all candidates at once (compiled loop, see
    ``ptv.detect._refine``): ``refine="mle"`` fits a pixel-integrated Gaussian (x, y,
    amplitude, background; and sigma, see ``sigma``) by maximum likelihood under the
    noise model, Fisher scoring, in a window of half-width ``ceil(3 sigma)``, jointly
    with the fitted light of neighbouring candidates (touching spots);
    ``refine="fast"`` is a Newton-accelerated Gaussian-weighted centroid. The window
    uses every pixel, masked or not; pixels outside the image or saturated are left
    out of the fit.

    Measured (``benchmarks/bench_detect.py``, 80 x 1024 frames, 30 spots of sigma 1.4
    px, 300-4000 counts on 5-10 counts/px, or dark 1000-4000 on 400): RMSE 1.01-1.03
    times the Cramer-Rao bound (``ptv.synth.spot_crb``), recall 100 %, ep within 3 % of
    the measured error; ``"fast"`` 1.02-1.12 times the bound. Two equal spots give
    two candidates from about 5-6 px apart (3.5-4 sigma); closer pairs (tested down
    to 3 px, 2 sigma) are split by ``split`` (``"mle"``, photon counts only).

    Parameters
    ----------
    image : (M, N) ndarray
        uint8, uint16 (or other integer) or float frame. Not modified.
    diameter : float
        Feature size in px (trackpy's ``diameter``, e.g. 7 for sigma 1.4 spots, 11 for
        1 um beads at 0.35 um/px). Sets the default sigma ``diameter / 5``, the
        background box and the default ``separation``.
    polarity : {"auto", "bright", "dark"}
        Bright spots on a dark background or dark on bright. ``"auto"`` keeps the
        sign whose pixels of the significance map carry more significance above the
        threshold (``sum(max(+-z - threshold, 0))`` over the mask): a decision from the
        extremes of the matched-filtered, variance-stabilized image, which (unlike
        the plain skew of the residual) is not fooled by the positive skew of Poisson
        noise. A frame with no significant pixel of either sign is called bright.
    mask : (M, N) bool ndarray, optional
        True where tracers may be reported (candidates and refined positions); the
        fits still use the full neighbourhood.
    threshold : float
        Detection significance in standard deviations of the filtered noise. False
        detections per megapixel of pure noise, measured at diameter 7: at the
        default 6, none in 157 Mpx of Poisson noise (5-10 and 400 counts/px; bright,
        dark and auto) and none in 52 Mpx of Gaussian noise (float frames);
        at 5, about 0.3 (bright) and 0.6-1.5 (dark) per Mpx; at 5.5, 0.03 and 0.1-0.4.
        The rate falls as ``t exp(-t^2 / 2)`` (Gaussian random field); each spot
        needs a matched-filter SNR of ~8 to be found reliably at 6.
    refine : {"mle", "fast"}
        Accurate maximum likelihood, or fast weighted centroid.
    sigma : float, optional
        Spot sigma in px, fixed for every spot (four parameters per fit). Default
        (None): with ``refine="mle"`` sigma is fitted per spot, starting from
        ``diameter / 5`` (position and sigma are orthogonal in the Fisher information
        of a symmetric spot, so the position bound is the same); spots whose sigma fit
        fails or strays beyond 1.5x the frame's median are refitted with the median
        fixed. With ``"fast"`` the median of an MLE sigma fit on the 40 most
        significant candidates. ``attrs["sigma"]`` is the frame's median.
    fit_sigma : bool
        Fit sigma per spot, without the fallback (``refine="mle"`` only).
    noise : {"auto", "poisson", "gaussian"}
        Noise model of the fit and of ``ep``: ``"poisson"`` for photon counts
        (variance ``gain * (mu - offset) + read_noise**2``, defaults 1, 0, 0);
        ``"gaussian"`` for a constant variance (``read_noise**2`` or estimated from
        neighbour differences); ``"auto"`` takes Poisson if the image is
        integer-valued with a noise variance (from the 75 % smallest neighbour
        differences, so spots and edges do not count) within 25-33 % of its median
        level (if the variance is higher, the test is made again on the pixels
        farther than 3 px from any pixel beyond 4 sqrt(level) of the level: dense
        spots, ~200 per 64k px, cover more than the quarter of the pairs the trimmed
        estimate ignores), Gaussian otherwise. A video's camera model comes from
        its background frames instead (``ptv.detect.estimate_background(...).camera``,
        ``.locate_options()``: what ``ptv.analyze_video`` uses). For a camera with an offset and gain (16-bit
        sCMOS, 8-bit video) the Gaussian model ignores the spots' own shot noise;
        ``ep`` is then low by the ratio of the noise at the spot to the background
        noise (about 10 % on tests/data/stuck.tif).
    gain, offset, read_noise : float, optional
        Camera model for ``noise="poisson"`` (ADU per photon, ADU at zero light, ADU).
    saturation : float, None or "auto"
        Pixels at or above this value are not used by the fit. ``"auto"``: the dtype
        maximum for integer images, none for float.
    separation : int, optional
        Minimum distance between candidates, px; default ``max(2, diameter // 2)``.
    max_iter : int
        Maximum number of Fisher-scoring iterations. A fit stops earlier when its
        Newton step is below 0.05 of the Cramer-Rao standard error of every parameter
        (Newton decrement ``step . score < 0.05**2``) or its centre moves by less than
        1e-3 px; a fit still creeping after 5 steps (not halving its step every two
        steps, as on a cell's rim) stops there. Fits whose last step is still 10 times
        that tolerance are rejected.
    split : bool
        With ``"mle"`` and the Poisson noise model: look for a second spot hidden in
        each poorly fitted window (the score test of one more spot on the fit's
        residual, above ``threshold``) and refit jointly. Skipped under the Gaussian
        noise model (a bright spot's own shot noise would fail the fit test) and on
        frames where the model does not describe a typical spot (median chi-square
        per degree of freedom of the windows above 2), where it would cut single
        beads.
        ``attrs["n_split"]`` counts the spots added.
    frame : int, optional
        Adds a ``frame`` column with this value.
    background : ptv.detect.Background or (M, N) array, optional
        The video's static scene (``ptv.detect.estimate_background``): subtracted,
        scaled by the frame's gain (its median ratio to it: flicker, drift), before
        the matched filter, so that walls, steps, halos and texture give no
        candidates; and where a pixel's own temporal noise (``pixel_sigma``) exceeds
        what its level predicts (``sigma``) by over 5 % (10 % in variance, averaged
        over the filter's footprint), the significance there is divided by that
        ratio (shimmering wall edges, compression artefacts). The fits still use the
        frame as it is. Something static is then not reported as a tracer.

    Returns
    -------
    pandas.DataFrame
        One row per tracer: ``x, y`` (px, x = column, pixel centres at integers),
        ``mass`` (total integrated amplitude of the fitted spot, image units: for
        photon counts the number of photons; for dark spots the missing light),
        ``size`` (radius of gyration within ``diameter / 2``, px, as trackpy), ``ecc``
        (eccentricity, 0 = round), ``signal`` (peak amplitude of the fitted spot per
        pixel), ``ep`` (standard error per axis, px, ``sqrt((ep_x^2 + ep_y^2) / 2)``,
        from the inverse Fisher information at the estimate for ``"mle"``, by error
        propagation for ``"fast"``), ``ep_x, ep_y``, ``background`` (local background
        per pixel), ``sigma`` (px), ``significance``; and ``frame`` if given.
        ``df.attrs`` holds ``polarity``, ``sigma``, ``noise``, ``n_candidates`` and
        ``n_rejected`` (candidates whose fit failed or did not converge, e.g. on a
        structured background, and were dropped).

    Notes
    -----
    Dark tracers (bright field): the model is the background minus the spot, the same
    Poisson (or Gaussian) noise; ``mass`` and ``signal`` are the missing light, so
    positive for both polarities.

    Rings (``diameter >= 9``: beads in bright field, defocused Airy patterns): a
    candidate of either sign whose radial profile about its radial-symmetry centre
    holds both signs is one feature at that centre, whatever ``polarity``
    (``attrs["n_rings"]``); its ``ep`` is the centre's sandwich standard error,
    ``sigma`` NaN, ``size`` the radius of its strongest ring, ``mass`` the summed
    contrast within ``diameter / 2 + 1``. See ``_ring_features``.

    Examples
    --------
    >>> import numpy as np
    >>> from ptv.synth._spots import render_spots
    >>> img = render_spots((64, 64), [(20.3, 30.6), (40.0, 12.2)], sigma_px=1.4,
    ...                    counts=2000, background=8, rng=np.random.default_rng(1),
    ...                    dtype=np.uint16)
    >>> df = locate_tracers(img, 7)
    >>> len(df), df.attrs["polarity"]
    (2, 'bright')
    """
    cols, attrs = _locate_arrays(
        image, diameter, polarity=polarity, mask=mask, threshold=threshold, refine=refine,
        sigma=sigma, fit_sigma=fit_sigma, noise=noise, gain=gain, offset=offset,
        read_noise=read_noise, saturation=saturation, separation=separation, max_iter=max_iter,
        split=split, background=background)
    df = _to_frame(cols, frame)
    df.attrs.update(attrs)
    return df


def locate_many(frames, diameter, *, polarity="auto", mask=None, sigma=None, **options):
    """:func:`locate_tracers` on a sequence of frames, with a ``frame`` column.

    The polarity (if ``"auto"``) and sigma (if not given) are decided once, on the
    first frame with candidates among the first 10 (else per frame), and kept for the
    whole sequence, so that every frame is measured with the same model (a fixed
    sigma: four parameters per spot). A Poisson noise model found there is kept too.
    Frames are read one at a time (at most 10 are held while deciding).

    Parameters
    ----------
    frames : iterable of (M, N) ndarray
        Frames in order; numbered from 0.
    diameter, polarity, mask, sigma, **options
        As in :func:`locate_tracers`; ``mask`` may also be a callable ``mask(i)``.

    Returns
    -------
    pandas.DataFrame
        The rows of all frames, columns as :func:`locate_tracers` plus ``frame``.
    """
    out, counts = [], []
    noise = options.pop("noise", "auto")
    if "frame" in options:
        raise InputError("locate_many numbers the frames itself; do not pass frame=.")
    opts = dict(threshold=6.0, refine="mle", fit_sigma=False, gain=None, offset=None,
                read_noise=None, saturation="auto", separation=None, max_iter=20, split=True, background=None)
    unknown = set(options) - set(opts)
    if unknown:
        raise InputError(f"unknown option(s) for locate_many: {', '.join(sorted(unknown))}.")
    opts.update(options)
    it = iter(frames)
    seen = []  # frames read while deciding polarity and sigma, processed again below
    if sigma is None and not opts["fit_sigma"] or polarity == "auto":
        for i, fr in enumerate(itertools.islice(it, _DECIDE_WITHIN)):
            seen.append(fr)
            m = mask(i) if callable(mask) else mask
            cols, attrs = _locate_arrays(fr, diameter, polarity=polarity, mask=m, sigma=sigma,
                                         noise=noise, **opts)
            if attrs["n_candidates"] > 0:
                polarity = attrs["polarity"]
                if sigma is None and not opts["fit_sigma"]:
                    sigma = attrs["sigma"]
                if noise == "auto" and attrs["noise"] == "poisson":
                    noise = "poisson"  # the frames come from one camera
                break
    for i, fr in enumerate(itertools.chain(seen, it)):
        m = mask(i) if callable(mask) else mask
        cols, attrs = _locate_arrays(fr, diameter, polarity=polarity, mask=m, sigma=sigma,
                                     noise=noise, **opts)
        out.append(cols)
        counts.append(len(cols["x"]))
    if not out:
        return _to_frame(_empty_arrays(), 0)
    merged = {c: np.concatenate([o[c] for o in out]) for c in COLUMNS}
    df = _to_frame(merged, None)
    df["frame"] = np.repeat(np.arange(len(out), dtype=np.int64), counts)
    df.attrs = {"polarity": polarity, "sigma": sigma}
    return df


def _segment_pairs(cy, cx, seg, r):
    """:func:`_pairs` of each frame's candidates (``seg``: frame boundaries), global indices.

    The same pairs in the same order per frame as :func:`_pairs` (whose order fixes
    the order in which a window adds its neighbours' light, hence the last bits of the
    fits): brute force up to ``_BRUTE_FORCE`` candidates, the k-d tree beyond.
    """
    sizes = np.diff(seg)
    big = sizes > _BRUTE_FORCE
    pairs = segment_close_pairs(cx, cy, seg, 2 * r, both=True, skip=big)
    if big.any():
        extra = [pairs]
        for g in np.flatnonzero(big):
            a, b = seg[g], seg[g + 1]
            pg = _pairs(cy[a:b], cx[a:b], r)
            if pg is not None:
                extra.append(pg + a)
        pairs = np.concatenate(extra)
    return pairs if len(pairs) else None


def _locate_batch(block, ks, diameter, *, polarity, masks, sigma, noise_model, opts, excludes=None):
    """:func:`_locate_arrays` on the frames ``ks`` of ``block`` with a given ``sigma``.

    The same numbers as frame by frame, with the windows, the fits and the shape
    moments of all the frames' candidates in one compiled call each (a frame's
    refinement no longer pays a dozen calls of overhead): candidates of different
    frames never interact (the fits' neighbour lists stay within a frame), and
    frames of another polarity or noise model are fitted in a call of their own.

    Returns the merged column arrays and the number of rows per frame.
    """
    refine, fit_sigma, noise = opts["refine"], opts["fit_sigma"], opts["noise"]
    threshold, max_iter = float(opts["threshold"]), opts["max_iter"]
    if fit_sigma and refine != "mle":
        raise InputError("fit_sigma needs refine='mle'.")
    _check_sigma(sigma)
    n_fr = len(ks)
    h, w = block.shape[1:]
    F = np.empty((n_fr, h, w), np.float32)  # the significance maps of the frames
    preps, models, imgs, fmasks = [], [], [], []
    saturation = opts["saturation"]
    plans = {}  # the mask plans, checked once per block rather than once per frame
    for t, k in enumerate(ks):
        img, mask = _check(block[k], diameter, polarity, masks[k], refine, noise)
        plan = None
        if mask is not None and mask.size > 40000:  # (_noise_sample's plans: large frames)
            if id(masks[k]) not in plans:
                plans[id(masks[k])] = _plan(mask)
            plan = plans[id(masks[k])]
        if saturation == "auto":
            saturation = float(np.iinfo(img.dtype).max) if np.issubdtype(img.dtype, np.integer) else None
        nm = noise_model if noise_model is not None else _noise_model(
            img, mask, noise, opts["gain"], opts["offset"], opts["read_noise"])
        preps.append(_prepare(img, diameter, polarity, mask, threshold, sigma, opts["separation"], nm, out=F[t],
                              plan=plan, static=_static_of(opts.get("background")),
                              exclude=None if excludes is None else excludes[k]))
        models.append(nm)
        imgs.append(img)
        fmasks.append(mask)
    sig = float(sigma)
    r = max(2, int(math.ceil(3.0 * sig)))
    counts = np.array([len(p.cy) for p in preps], dtype=np.int64)
    seg = np.concatenate([[0], np.cumsum(counts)])
    n = int(seg[-1])
    if n == 0:
        return _empty_arrays(), np.zeros(n_fr, np.int64)
    cy = np.concatenate([p.cy for p in preps]).astype(np.int64)
    cx = np.concatenate([p.cx for p in preps]).astype(np.int64)
    signif = np.concatenate([p.signif for p in preps])
    fi = np.repeat(np.arange(n_fr, dtype=np.int64), counts)
    wdt = 2 * r + 1
    win, wt = np.empty((n, wdt, wdt)), np.empty((n, wdt, wdt))
    params, ep_x, ep_y = np.empty((n, 5)), np.empty(n), np.empty(n)
    ok = np.zeros(n, bool)
    images = block[np.asarray(ks)] if not (ks[0] == 0 and len(ks) == len(block)) else block
    # frames fitted together: one polarity and one noise model (usually all of them)
    groups = {}
    for t, p in enumerate(preps):
        if counts[t]:
            groups.setdefault((p.sign, tuple(models[t][:3])), []).append(t)
    for (sign, nm3), ts in groups.items():
        if len(ts) == n_fr:
            sel = slice(None)
            gseg = seg
        else:
            sel = np.concatenate([np.arange(seg[t], seg[t + 1]) for t in ts])
            gseg = np.concatenate([[0], np.cumsum(counts[ts])])
        gcy, gcx = cy[sel], cx[sel]
        gwin, gwt, x0, y0, A0, b0 = windows_and_start(images, F, gcy, gcx, r, saturation, sign, frame=fi[sel])
        if refine == "fast":
            gpar, sd, gok = fit_centroid(gwin, gwt, x0, y0, sig, sign=sign, noise=nm3)
            gex, gey = sd[:, 0], sd[:, 1]
        else:
            pairs = _segment_pairs(gcy, gcx, gseg, r)
            gpar, cov, gok = fit_mle(gwin, gwt, x0, y0, A0, b0, sig, sign=sign, noise=nm3,
                                     fit_sigma=fit_sigma, n_iter=max_iter, pairs=pairs, cy=gcy, cx=gcx,
                                     saturation=saturation)
            with np.errstate(invalid="ignore"):
                gex, gey = np.sqrt(cov[:, 0, 0]), np.sqrt(cov[:, 1, 1])
        win[sel], wt[sel], params[sel], ep_x[sel], ep_y[sel], ok[sel] = gwin, gwt, gpar, gex, gey, gok
    if refine == "mle" and opts["split"]:
        # as _locate_arrays: one round of splitting per frame (photon counts only), and
        # the frames that gained spots are put back together with their new candidates
        parts, changed = [], False
        for t, p in enumerate(preps):
            a, b = seg[t], seg[t + 1]
            part = (p, win[a:b], wt[a:b], params[a:b], ep_x[a:b], ep_y[a:b], ok[a:b])
            if models[t][3] == "poisson" and ok[a:b].any():
                q, *rest, n_new = _split(imgs[t], p, win[a:b], wt[a:b], params[a:b], ok[a:b], sig, r=r,
                                         threshold=threshold, mask=fmasks[t], noise_model=models[t][:3],
                                         saturation=saturation, fit_sigma=fit_sigma, max_iter=max_iter,
                                         ep=(ep_x[a:b], ep_y[a:b]))
                if n_new:
                    part, changed = (q, *rest), True
            parts.append(part)
        if changed:
            preps = [part[0] for part in parts]
            counts = np.array([len(p.cy) for p in preps], dtype=np.int64)
            seg = np.concatenate([[0], np.cumsum(counts)])
            cy = np.concatenate([p.cy for p in preps]).astype(np.int64)
            cx = np.concatenate([p.cx for p in preps]).astype(np.int64)
            signif = np.concatenate([p.signif for p in preps])
            fi = np.repeat(np.arange(n_fr, dtype=np.int64), counts)
            win, wt, params, ep_x, ep_y, ok = (np.concatenate([part[j] for part in parts]) for j in range(1, 7))
    x = cx + params[:, 0]
    y = cy + params[:, 1]
    ok &= (x > -0.5) & (x < w - 0.5) & (y > -0.5) & (y < h - 0.5)
    by_mask = {}
    for t, m in enumerate(fmasks):
        if m is not None and counts[t]:
            by_mask.setdefault(id(m), (m, []))[1].append(t)
    for m, ts in by_mask.values():
        sel = np.flatnonzero(ok & np.isin(fi, ts)) if len(ts) < n_fr else np.flatnonzero(ok)
        ok[sel] = m[np.round(y[sel]).astype(int), np.round(x[sel]).astype(int)]
    idx = np.flatnonzero(ok)
    # two candidates of a frame that converged onto one spot (a ragged blob): as
    # _drop_close frame by frame, called only for the frames where a pair is that close
    kept_counts = np.bincount(fi[idx], minlength=n_fr)
    kseg = np.concatenate([[0], np.cumsum(kept_counts)])
    close = segment_close_pairs(y[idx], x[idx], kseg, 0.5 * sig, skip=kept_counts > _BRUTE_FORCE)
    redo = np.union1d(fi[idx[close[:, 0]]], np.flatnonzero(kept_counts > _BRUTE_FORCE))
    if len(redo):
        keep = np.ones(len(idx), bool)
        for t in redo:
            a, b = kseg[t], kseg[t + 1]
            if b - a > 1:
                j = idx[a:b]
                keep[a:b] = _drop_close(y[j], x[j], signif[j], 0.5 * sig)
        idx = idx[keep]
    size, ecc = np.empty(len(idx)), np.empty(len(idx))
    signs = np.array([p.sign for p in preps])[fi[idx]]
    for sign in np.unique(signs):
        sel = signs == sign
        j = idx[sel]
        size[sel], ecc[sel] = shape_moments(win[j], wt[j], params[j, 0], params[j, 1], params[j, 3],
                                            float(sign), float(diameter) / 2.0)
    cols = _spot_columns(idx, x, y, params, ep_x, ep_y, signif, size, ecc)
    return cols, np.bincount(fi[idx], minlength=n_fr)


def locate_block(frames, diameter, *, polarity="auto", mask=None, start=0, sigma=None, near=None,
                 exclude=None, **options):
    """:func:`locate_tracers` on a block of frames, as ``ptv.analyze_video`` calls it.

    Frame by frame the spots of :func:`locate_tracers` (``frame = start + k``), in one
    table rather than a DataFrame per frame.  The polarity and sigma are those given
    until a frame has candidates; from the first such frame on, that frame's polarity
    and sigma are used (when ``sigma`` was None), as in the pipeline's loop; the
    returned ones carry the decision to the next block.  For integer frames (a
    camera's) the pixel noise model is estimated once per block, from up to 4 frames
    spread over it (the medians of their variance and level estimates), not per
    frame: the same camera, a better precision, a fraction of the cost.  (The noise
    level of the filtered frame, which sets the threshold, stays a per-frame
    estimate: it follows what is in view, and a block's value lost 1.4 % of the true
    tracer positions on bench_pipeline's video.)  Once sigma is known (given, or from
    the first frame with candidates) the candidates of the remaining frames are
    refined together, one compiled call for all their windows, fits and shape
    moments (the frames' candidates never interact): the same numbers as frame by
    frame, at 1.7-1.9 times the speed (``benchmarks/bench_detect.py --versus``).

    Parameters
    ----------
    frames : (T, M, N) array_like
    diameter : float
        As for :func:`locate_tracers`.
    polarity : {"auto", "bright", "dark"}
    mask : (M, N) bool ndarray, or a sequence of T of them (or None), optional
    start : int
        Index of the first frame.
    sigma : float, optional
    near : (T, M, N) int ndarray, optional
        A label image per frame (e.g. from ``ptv.detect.cells.detect_cells_block``):
        adds the column ``near_label``, its value at each spot's nearest pixel.
    exclude : (T, M, N) bool ndarray, or a sequence of T (M, N) masks (or None), optional
        Pixels left out of the local mean the detection filter subtracts (the box
        mean over the rest of the box; ``ptv.analyze_video`` gives the cells and the
        outside of the channel), so that a tracer next to a dark cell or a wall is
        seen against the plasma around it, not against the cell's edge or the PDMS
        beyond the wall.
    **options
        Other options of :func:`locate_tracers` (not ``frame``).

    Returns
    -------
    spots : DataFrame
        The columns of :func:`locate_tracers`, then ``frame`` (and ``near_label``).
    polarity : str
    sigma : float or None
    """
    opts = dict(threshold=6.0, refine="mle", fit_sigma=False, noise="auto", gain=None, offset=None,
                read_noise=None, saturation="auto", separation=None, max_iter=20, split=True, background=None)
    unknown = set(options) - set(opts)
    if unknown:
        raise InputError(f"unknown option(s) for locate_block: {', '.join(sorted(unknown))}.")
    opts.update(options)
    block = np.asarray(frames)
    if block.ndim != 3:
        raise InputError(f"a block of frames must be 3-D (T, M, N), not of shape {block.shape}.")
    per_frame = isinstance(mask, (list, tuple))
    n_frames = block.shape[0]
    masks = [mask[k] if per_frame else mask for k in range(n_frames)]
    noise_model = None
    pooled = n_frames > 1 and np.issubdtype(block.dtype, np.integer)
    if pooled:
        picks = np.unique(np.linspace(0, n_frames - 1, min(n_frames, _BLOCK_SAMPLES)).round().astype(int))
        sample = [_check(block[k], diameter, polarity, masks[k], opts["refine"], opts["noise"]) for k in picks]
        imgs, sample_masks = [im for im, _ in sample], [m for _, m in sample]
        noise_model = _noise_model_of(imgs, sample_masks, opts["noise"], opts["gain"], opts["offset"],
                                      opts["read_noise"])
    excludes = None
    if exclude is not None:
        excludes = [None if e is None else np.asarray(e, dtype=bool) for e in exclude]
        if len(excludes) != n_frames or any(e is not None and e.shape != block.shape[1:] for e in excludes):
            raise InputError(f"exclude must hold one (M, N) mask per frame of the block ({n_frames} of "
                             f"{block.shape[1:]}).")
    out, counts = [], []
    k = 0
    while k < n_frames and sigma is None:
        # until a frame with candidates decides the polarity and sigma: frame by frame
        cols, attrs = _locate_arrays(block[k], diameter, polarity=polarity, mask=masks[k], sigma=sigma,
                                     noise_model=noise_model, exclude=None if excludes is None else excludes[k],
                                     **opts)
        out.append(cols)
        counts.append(len(cols["x"]))
        if attrs.get("n_candidates", 0) > 0:
            polarity, sigma = attrs["polarity"], attrs["sigma"]
        k += 1
    # the rest in batches whose significance maps (float32, held until the fits) stay
    # within _BATCH_BYTES: the whole block for frames of up to ~0.5 Mpx
    step = max(1, _BATCH_BYTES // max(1, 4 * block.shape[1] * block.shape[2]))
    for a in range(k, n_frames, step):
        cols, n_per = _locate_batch(block, range(a, min(a + step, n_frames)), diameter, polarity=polarity,
                                    masks=masks, sigma=sigma, noise_model=noise_model, opts=opts,
                                    excludes=excludes)
        out.append(cols)
        counts.extend(int(c) for c in n_per)
    merged = {c: np.concatenate([o[c] for o in out]) if out else np.zeros(0) for c in COLUMNS}
    df = _to_frame(merged, None)
    frame = np.repeat(np.arange(int(start), int(start) + n_frames, dtype=np.int64), counts)
    df["frame"] = frame
    if near is not None:
        h, w = block.shape[1:]
        iy = np.clip(np.rint(merged["y"]).astype(int), 0, h - 1)
        ix = np.clip(np.rint(merged["x"]).astype(int), 0, w - 1)
        near = near if isinstance(near, np.ndarray) else np.asarray(near)
        df["near_label"] = near[frame - int(start), iy, ix]
    return df, polarity, sigma
