"""The noise model of a frame (or a block of frames) for tracer localization: the pixel
noise variance and level from neighbour differences, robust to spots, and whether the
frame is photon counts (Poisson) or of constant variance (Gaussian)."""

import math
import threading

import cv2
import numpy as np
from scipy.special import ndtri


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
            return 0.0, 0.0, 0.0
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
        return 0.0, 0.0, 0.0
    a = np.abs(d[:: max(1, d.size // 8192)])  # ~8000 pairs: 1.6 % precision
    level_px = level_px[:: max(1, level_px.size // 4096)]
    return _noise_from(a, level_px)


def _noise_from(a, level_px):
    """Variance from the subsampled |differences| ``a``, median level of ``level_px``,
    and the fraction of the differences that are exactly 0."""
    k = int(0.75 * (a.size - 1))
    cut = np.partition(a, k)[k]
    kept = a[a <= cut]
    frac = kept.size / a.size  # ties of integer data can keep more than 75 %
    var = 0.5 * float(np.mean(kept.astype(np.float64) ** 2)) / _trimmed_factor(frac) if kept.size else 0.0
    # (np.median's value by one partition; integers: the middle two averaged in double)
    level = float(_median_of(level_px if level_px.dtype.kind == "f" else level_px.astype(np.float64)))
    if level < 2.0:  # dim counts: the median of 0s and 1s says little; the mean is fine
        level = float(np.mean(level_px))
    return var, level, float(np.count_nonzero(a == 0)) / max(a.size, 1)


def _trimmed_factor(frac):
    """E[z^2 | |z| < c] for a standard normal, where P(|z| < c) = frac."""
    if frac >= 1.0:
        return 1.0
    c = float(ndtri(0.5 * (1.0 + frac)))
    return 1.0 - 2.0 * c * math.exp(-0.5 * c * c) / math.sqrt(2 * math.pi) / frac


def _noise_model(img, mask, noise, gain, offset, read_noise, diameter=5.0):
    """(gain, offset, read_var, name) of ``var = gain * (mu - offset) + read_var``."""
    return _noise_model_of([img], [mask], noise, gain, offset, read_noise, diameter)


# Two neighbours of a camera's integer frame with a noise of sd s ADU are equal with
# probability under 0.52 for s >= 0.5 (and 0.28 at s = 1); a frame with more equal
# neighbours than this repeats its pixels: a codec has smoothed the camera's noise away
# (H.264 at crf 20 on tests/_foreign.py's base look: 82 % of the differences 0, the
# trimmed estimate 0-0.15 ADU^2 against the camera's 13, which made every fit's
# chi-square 30-1e7 times its dof, so no split, and its ep 3-1e6 times too small), or
# the frame is noise-free (a render), or the camera is quieter than 0.5 ADU
_CODEC_ZEROS = 0.5
# ... and then, if the matched filter's output fluctuates as white noise of more than
# _CODEC_RATIO times the neighbours' variance and more than _CODEC_MIN_VAR ADU^2 (12 x
# the rounding's), that is the noise the fits are given: the codec's errors are at the
# spots' scale, not the pixel's (4-11 ADU^2 there on that look).  A raw camera's filter
# sees its white noise (ratio 1) and the structure in view (2.25 in the pipeline's
# channel on the base look, 3.7 on its whole frame with walls and cells); a noise-free
# render stays at its floor
_CODEC_RATIO = 4.0
_CODEC_MIN_VAR = 1.0


def _smoothed_noise_var(imgs, masks, diameter):
    """The variance of white pixel noise that would give the fluctuation of the frames'
    matched filter (``_candidates._prepare``'s robust standard deviation, squared; the
    median over the frames), in ADU^2."""
    from ._candidates import _filtered_frame, _inv_noise_gain, _noise_sample

    out = []
    for img, m in zip(imgs, masks):
        f, _, _, sigma_k, box = _filtered_frame(img, diameter, None, (0.0, 0.0, 1.0, "gaussian"))
        sd = _robust_std_of(_noise_sample(f, _inv_noise_gain(img.shape, sigma_k, box), m))
        out.append(sd * sd)
    return float(_median_of(np.array(out, float)))


def _noise_model_of(imgs, masks, noise, gain, offset, read_noise, diameter=5.0):
    """:func:`_noise_model` from one or several frames of one camera.

    With several frames (a block of a video) the variance and level are the medians
    of the frames' estimates, and the frames are photon counts if all are.  Integer
    frames whose neighbours repeat each other (``_CODEC_ZEROS``: a compressed video)
    get the variance their matched filter (``diameter``) sees instead, when that is
    well above the neighbours' (``_CODEC_RATIO``, ``_CODEC_MIN_VAR``).
    """
    if noise == "poisson":
        return (1.0 if gain is None else float(gain), 0.0 if offset is None else float(offset),
                0.0 if read_noise is None else float(read_noise) ** 2, "poisson")
    if noise == "gaussian" and read_noise is not None:
        return 0.0, 0.0, max(float(read_noise) ** 2, 1e-12), "gaussian"
    est = [_pixel_noise(img, m) for img, m in zip(imgs, masks)]
    var = float(_median_of(np.array([e[0] for e in est], float)))  # np.median's values
    level = float(_median_of(np.array([e[1] for e in est], float)))
    zeros = float(_median_of(np.array([e[2] for e in est], float)))
    if zeros > _CODEC_ZEROS and all(np.issubdtype(img.dtype, np.integer) for img in imgs):
        smooth = _smoothed_noise_var(imgs, masks, diameter)
        if smooth > max(_CODEC_MIN_VAR, _CODEC_RATIO * var):
            return 0.0, 0.0, smooth, "gaussian"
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
