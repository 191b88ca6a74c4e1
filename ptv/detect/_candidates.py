"""Candidates of a frame: the input checks, the matched filter minus a local mean, its
per-pixel noise gain, the significance map, the polarity decision and its local extrema."""

import functools
import math

import cv2
import numpy as np
from scipy.spatial import cKDTree

from ..errors import InputError
# the per-pixel kernels, compiled at install time (Cython, _candidates_cy.pyx; issue 14:
# numba compiled them on the first run)
from ._candidates_cy import _excess, _is_extremum, _minus_mean
from ._frame_noise import _plan, _robust_std_of, _subsample
from ._refine import close_pairs

_BRUTE_FORCE = 256  # up to this many points, neighbour pairs by brute force (compiled)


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

# The false detections per frame a threshold from the noise model (:func:`false_alarm_threshold`)
# allows in pure noise: about one frame in ten with one, the rest with none
FALSE_ALARMS_PER_FRAME = 0.1


def _threshold_of(threshold, noise_model, mask, shape, diameter, sigma):
    """The detection threshold of a frame: ``threshold`` itself, or for "auto" the
    false-alarm threshold (:func:`false_alarm_threshold`) over the mask's pixels under
    the Poisson model (the noise known, not estimated), 6 under the Gaussian one (the
    noise read from the frame's spread, which its structure widens: a margin), or under
    every model with ``_AUTO_EVERY_MODEL``."""
    if not isinstance(threshold, str):
        return float(threshold)
    if threshold != "auto":
        raise InputError(f"threshold must be a number or 'auto', not {threshold!r}.")
    if noise_model[3] != "poisson" and not _AUTO_EVERY_MODEL:
        return 6.0
    n = int(np.count_nonzero(mask)) if mask is not None else int(shape[0]) * int(shape[1])
    sigma_k = float(sigma) if sigma is not None else float(diameter) / 5.0
    return false_alarm_threshold(n, sigma_k, 2 * int(round(diameter)) + 1)


_AUTO_EVERY_MODEL = False  # (experiments: threshold "auto" under the Gaussian model too)


@functools.lru_cache(maxsize=16)
def _roughness(sigma_k, box):
    """``var(df/dx) / var(f)`` of the filter ``G(sigma_k) - box`` on white noise (one axis;
    ``1 / (2 sigma_k^2)`` for the Gaussian alone), from the kernel sampled as OpenCV
    applies it: the second spectral moment of the significance map as a random field."""
    n = 4 * box + 1
    eye = np.zeros((n, n), np.float64)
    eye[n // 2, n // 2] = 1.0
    k = _gauss_ksize(sigma_k)
    h = cv2.GaussianBlur(eye, (k, k), sigma_k) - cv2.blur(eye, (box, box))
    return float((np.diff(h, axis=1) ** 2).sum() / (h * h).sum())


def false_alarm_threshold(n_pixels, sigma_k, box, rate=None):
    """The significance above which pure noise gives ``rate`` local extrema of one sign
    per frame of ``n_pixels`` pixels (``FALSE_ALARMS_PER_FRAME``).

    The significance map is a smooth Gaussian random field of unit variance, and above a
    high level ``t`` its extrema are counted by the Euler characteristic, ``n lambda
    (2 pi)^(-3/2) t exp(-t^2 / 2)`` for ``n`` pixels and the field's second spectral
    moment ``lambda`` (:func:`_roughness`) (Adler; Worsley et al. 1996): the expected
    number, an upper bound on the lattice (white noise through the filter of diameter
    5, 32k px: 0.073 extrema above 4.5 per frame and 0.010 above 5, against 0.19 and
    0.020 by the formula).  Solved for ``t`` between 3 and 6.
    """
    rate = FALSE_ALARMS_PER_FRAME if rate is None else float(rate)
    scale = max(float(n_pixels), 1.0) * _roughness(float(sigma_k), int(box)) / (2.0 * math.pi) ** 1.5

    def excess(t):
        return scale * t * math.exp(-0.5 * t * t) - rate

    if excess(6.0) >= 0.0:
        return 6.0
    if excess(3.0) <= 0.0:
        return 3.0
    from scipy.optimize import brentq

    return float(brentq(excess, 3.0, 6.0, xtol=1e-3))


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
        # known exactly: no estimate.  (The measured spread as a floor, tried for the
        # structure of issue 15's halo walls under the object-free photon-transfer fit,
        # ptv.detect._noise.OBJECT_FREE_PTC: it cost recall where the spots are what
        # spreads it, tests/test_locate_dense.py 0.82 and bench_foreign's few-photons
        # 0.879 -> 0.764, and was removed; see bench_foreign's docstring)
        sd_px = 0.5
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
