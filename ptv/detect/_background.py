"""Static background of a video and the channel walls found in it.

Pure numerics on frames (arrays or a lazy :class:`ptv.io.Video`); nothing here
loads a whole video: the background is the per-pixel temporal median of at most
``n_frames`` frames spread evenly over the video (cells pass through, so at any
pixel they are present in a minority of the frames and the median ignores them).

The walls of the channel are the two long straight features along x of the
background (dark lines in bright field, or bright/dark steps); their rows in a few
column blocks, fitted by straight lines, give the channel axis (centre line), its
tilt, and the width in pixels, which cross-checks the pixel size against the known
channel width.
"""

import dataclasses
import math
import warnings

import cv2
import numpy as np
from scipy import ndimage

from ptv.errors import InputError

from . import _noise

# the per-pixel kernels, compiled at install time (Cython, _background_cy.pyx; issue 14:
# numba compiled them on the first run)
from ._background_cy import _count_beyond, _sorted_mad, _window_median

# ChannelWalls and find_walls live in ptv.detect._walls (reached here through __getattr__)
__all__ = ["Background", "BackgroundWarning", "ChannelScaleWarning", "estimate_background"]

_MAX_STACK_BYTES = 256 * 2**20  # the frame sample held at once for the median
_MAD_TO_SIGMA = 1.4826


class ChannelScaleWarning(UserWarning):
    """The channel width seen in the image disagrees with um_per_px and the nominal width."""


class BackgroundWarning(UserWarning):
    """The background median holds something that is absent in many frames (a slow cell)."""


@dataclasses.dataclass(frozen=True)
class Background:
    """Background model of one video.

    Attributes
    ----------
    image : (M, N) float32 ndarray
        Temporal median of the sampled frames (counts).
    sigma : (M, N) float32 ndarray
        Noise of one frame about the background (counts), a function of the
        background level (shot noise): the per-pixel temporal median absolute
        deviation (times 1.4826), summarized by level (see ``_noise_model``); at
        least the quantization noise (1/sqrt(12) counts).
    frames_used : (k,) int ndarray
        Indices of the sampled frames.
    pixel_sigma : (M, N) float32 ndarray or None
        Each pixel's own temporal noise (counts; frames divided by their gain, objects
        clipped, see ``ptv.detect._noise.temporal_moments``): larger than ``sigma`` where
        the static scene moves or is compressed (wall edges, texture), which ``sigma``,
        a function of the level, does not see. None from a single frame.
    camera : ptv.detect._noise.CameraNoise or None
        The camera's noise model from the photon-transfer curve of the sample.
    frame_gains : (k,) float ndarray or None
        Each sampled frame's illumination gain relative to the background.
    n_unexposed : int
        Sampled frames left out as no exposure of the scene (:func:`exposed`).
    """

    image: np.ndarray
    sigma: np.ndarray
    frames_used: np.ndarray
    pixel_sigma: np.ndarray = None
    camera: object = None
    frame_gains: np.ndarray = None
    n_unexposed: int = 0

    @property
    def shape(self):
        return self.image.shape

    @property
    def noise(self):
        """Median of ``sigma`` over the image (counts): one number for the noise."""
        return float(np.median(self.sigma))


# a frame whose median level is off the video's by more than this factor (either way), or
# all one value, is no exposure of the scene: a camera's blank frames before the trigger,
# a dark frame with the shutter closed, a flash's white-out (30 blank frames at the start
# of a 360-frame pair video: 150 false tracer positions on them, 98 % of what was found
# there, and the photon-transfer curve no longer fitting)
_EXPOSURE_RATIO = 2.0


def exposed(frames, level=None):
    """Which of ``frames`` (T, M, N) are exposures of the scene: not all one value, and
    with a median level (over every 4th pixel of every 4th row) within a factor
    ``_EXPOSURE_RATIO`` of ``level`` (default: the median of the frames' levels; no level
    test when it is not positive)."""
    arr = np.asarray(frames)
    sub = arr[:, ::4, ::4].reshape(len(arr), -1)
    ok = sub.max(axis=1) > sub.min(axis=1)
    lv = np.median(sub, axis=1).astype(np.float64)
    ref = float(np.median(lv)) if level is None else float(level)
    if ref > 0:
        ok &= (lv <= _EXPOSURE_RATIO * ref) & (lv >= ref / _EXPOSURE_RATIO)
    return ok


def _sample_indices(n, n_frames):
    k = min(n, int(n_frames))
    return np.unique(np.round(np.linspace(0, n - 1, k)).astype(int))


def estimate_background(frames, *, n_frames=200, chunk_size=64, dark_objects=True, warn=True):
    """Per-pixel temporal median (and robust noise) over a subsample of frames.

    Parameters
    ----------
    frames : Video or (T, M, N) array_like
        A lazy :class:`ptv.io.Video` (read in chunks) or a stack of frames.
    n_frames : int
        At most this many frames, spread evenly over the video, enter the median;
        fewer when that sample would exceed 256 MiB (never fewer than 15).
    chunk_size : int
        Frames read at a time from a Video.
    dark_objects : bool
        The objects passing through are darker than the background (bright field):
        the background is the median of the samples within 4 sigma of each pixel's
        90th percentile, right while the background shows in 15 % of the frames or
        more; False: the plain median (right while it shows in over half).
    warn : bool
        Issue a :class:`BackgroundWarning` when a patch of at least 50 px is darker
        than over 5 % of the sampled frames by more than 5 sigma (or, without
        ``dark_objects``, differs from over 30 % of them by that much either way).

    Returns
    -------
    Background

    Notes
    -----
    A cell that stays on a pixel for more than half of the sampled frames (a cell at
    rest, or a video shorter than the passage of one cell) becomes part of the
    background; the cells' segmentation then misses it.
    """
    n = len(frames)
    if n == 0:
        raise InputError("cannot estimate a background from a video with no frames")
    shape = tuple(frames.frame_shape) if hasattr(frames, "frame_shape") else tuple(np.shape(frames)[1:])
    if len(shape) != 2:
        raise InputError(f"frames must be 2-D greyscale images, not of shape {shape}")
    itemsize = np.dtype(getattr(frames, "dtype", np.asarray(frames[0]).dtype)).itemsize
    cap = max(15, _MAX_STACK_BYTES // max(1, shape[0] * shape[1] * max(itemsize, 4)))
    idx = _sample_indices(n, min(int(n_frames), cap))
    if hasattr(frames, "iter_chunks"):
        sample = np.concatenate([block for _, block in frames[idx].iter_chunks(chunk_size)], axis=0)
    else:
        sample = np.asarray(frames)[idx]
    good = exposed(sample)
    n_unexposed = int((~good).sum())
    if n_unexposed and good.sum() >= max(2, len(good) // 4):  # (most of them: the camera's look)
        sample, idx = sample[good], idx[good]
    else:
        n_unexposed = 0
    k = sample.shape[0]
    srt = _sorted_samples(sample)
    lo_px, hi_px = srt[:, (k - 1) // 2], srt[:, k // 2]
    med = _half_sum(lo_px, hi_px).reshape(shape)
    if k < 2:  # one frame: no temporal spread; a spatial estimate stands in
        sigma = np.full(shape, max(_spatial_noise(med), 1.0 / math.sqrt(12.0)), np.float32)
        return Background(image=med.astype(np.float32), sigma=sigma, frames_used=idx)
    mad_sigma = _MAD_TO_SIGMA * _sorted_mad(srt, med.reshape(-1)).reshape(shape)
    sigma = _noise_model(med, mad_sigma)
    if dark_objects:
        # Cells are darker than the background.  The background is the cluster of the
        # brightest samples: its median is the median of the samples within 4 sigma of
        # the 90th percentile (which lies in that cluster while the background shows
        # in at least ~15 % of the frames).  This recovers the background under a cell
        # that covers a pixel in most frames (the plain median fails beyond half), and
        # clips only 0.4 % of the noise's lower tail elsewhere (a bias of 0.01 sigma).
        # The samples are sorted once: the window is two binary searches and two lookups.
        med = _window_median(srt, sigma.reshape(-1), int(0.9 * (k - 1))).reshape(shape)
    if warn and k >= 10:
        _check_coverage(sample, med, sigma, dark_objects=dark_objects)
    # the camera's noise model (photon-transfer curve) and each pixel's own noise
    gains = _noise.frame_gains(sample, med)
    t_mean, t_var, t_n = _noise.temporal_moments(sample, med, sigma, gains, counts=True)
    integer = np.issubdtype(sample.dtype, np.integer)
    # the curve from the pixels where the background is smooth: on an edge (a wall's
    # line or step) a shimmer of the scene by a tenth of a pixel adds variance that is
    # not the camera's
    gy, gx = np.gradient(med.astype(np.float64))
    smooth = np.hypot(gx, gy) <= sigma
    camera = _noise.fit_photon_transfer(np.where(smooth, t_mean, np.nan), t_var, n_samples=t_n, integer=integer,
                                        saturation=float(np.iinfo(sample.dtype).max) if integer else None)
    pixel_sigma = np.sqrt(np.where(np.isfinite(t_var), np.maximum(t_var, 0.0), sigma.astype(np.float64) ** 2))
    return Background(image=med.astype(np.float32), sigma=sigma, frames_used=idx,
                      pixel_sigma=np.maximum(pixel_sigma, 1.0 / math.sqrt(12.0)).astype(np.float32),
                      camera=camera, frame_gains=gains, n_unexposed=n_unexposed)


# dtypes whose samples are sorted as they are (exact in float32, no conversion); the
# others are converted to float32 first
_SORT_AS_IS = (np.dtype(np.uint8), np.dtype(np.int8), np.dtype(np.uint16), np.dtype(np.int16),
               np.dtype(np.float32))


def _sorted_samples(sample):
    """(M * N, k) array: each pixel's k samples, contiguous and sorted in increasing order.

    One row per pixel: sorting along the last axis is several times faster than along
    the first.  8- and 16-bit samples stay in their dtype (exact in float32, so every
    statistic below is the same as on a float32 copy; 8-bit rows are radix-sorted),
    others are converted to float32 as before.
    """
    k = sample.shape[0]
    flat = np.ascontiguousarray(sample.reshape(k, -1))
    if flat.dtype in _SORT_AS_IS:
        # OpenCV's blocked transpose: about 10x numpy's strided copy on these shapes
        srt = cv2.transpose(flat) if k > 1 else flat.T.copy()
        srt.sort(axis=1, kind="stable" if srt.dtype.itemsize == 1 else None)
        return srt
    srt = np.ascontiguousarray(flat.T).astype(np.float32, copy=False)
    srt.sort(axis=1)
    return srt


def _half_sum(a, b):
    """``0.5 * (a + b)`` in float32 (as numpy on float32 samples)."""
    return np.float32(0.5) * (a.astype(np.float32) + b.astype(np.float32))


def _noise_model(level, mad_sigma):
    """Noise of a pixel as a function of its background level (shot noise grows with it).

    The per-pixel temporal MAD (times 1.4826, averaged over 5 x 5 px: the MAD of
    integer counts is itself quantized) is summarized by its median in 16 bins of
    the level, and interpolated between them.  Pixels that cells cross often have an
    inflated MAD; they are a minority of their bin, so the median ignores them.
    """
    lv = level.ravel()
    sm = ndimage.uniform_filter(mad_sigma, 5, mode="nearest").ravel()
    qs = np.unique(np.quantile(lv, np.linspace(0, 1, 17)))
    xs, ys = [], []
    for lo, hi in zip(qs[:-1], qs[1:]):
        sel = (lv >= lo) & (lv <= hi)
        if sel.sum() >= 20:
            xs.append(float(np.median(lv[sel])))
            ys.append(float(np.median(sm[sel])))
    if len(xs) >= 2:
        xs, order = np.unique(xs, return_index=True)
        sig = np.interp(level, xs, np.asarray(ys)[order])
    else:
        sig = np.full(level.shape, float(np.median(sm)))
    return np.maximum(sig, 1.0 / math.sqrt(12.0)).astype(np.float32)


def _check_coverage(sample, med, sigma, *, dark_objects, k=5.0, min_px=50):
    """Warn when a patch of the background is far darker than a good share of the
    frames (with ``dark_objects``: a dark object baked into it), or, for the plain
    median, far from it either way: an object covered those pixels too often.

    Each frame is first scaled by its median ratio to the background (flicker).
    """
    ratio = np.median(sample[:, ::4, ::4] / np.maximum(med[::4, ::4], 1e-3), axis=(1, 2))
    scale = np.maximum(ratio, 1e-3)
    # A right background is brighter than every frame but for noise and rare bright
    # halos; with the plain median, half of the frames may legitimately differ.
    fraction = 0.05 if dark_objects else 0.3
    # The deviations, a few frames at a time (the same numbers as for the whole stack
    # at once, without its float32 copies): counts of the frames beyond k sigma.
    n_hi = np.zeros(med.shape, np.int64)
    n_lo = None if dark_objects else np.zeros(med.shape, np.int64)
    if np.result_type(sample.dtype, scale.dtype, med.dtype, sigma.dtype) == np.float32:
        # one compiled pass, float32 as numpy's below (no deviation array)
        kk = sample.shape[0]
        _count_beyond(np.ascontiguousarray(sample.reshape(kk, -1)), scale.astype(np.float32),
                      med.astype(np.float32).reshape(-1), sigma.astype(np.float32).reshape(-1),
                      np.float32(k), n_hi.reshape(-1), n_hi.reshape(-1) if n_lo is None else n_lo.reshape(-1),
                      n_lo is not None)
    else:
        for a in range(0, sample.shape[0], 16):
            dev = (sample[a:a + 16] / scale[a:a + 16, None, None] - med) / sigma
            n_hi += np.count_nonzero(dev > k, axis=0)
            if n_lo is not None:
                n_lo += np.count_nonzero(dev < -k, axis=0)
    brighter = n_hi / sample.shape[0]
    odd = (brighter if dark_objects else np.maximum(brighter, n_lo / sample.shape[0])) > fraction
    n = int(odd.sum())
    if n >= max(min_px, 1e-3 * odd.size):
        warnings.warn(f"{n} px of the background differ from it by more than {k:g} sigma in over "
                      f"{fraction:.0%} of the sampled frames: something (a slow or resting cell) covers them "
                      "in most of the video, and the median holds it; cells there will be missed",
                      BackgroundWarning, stacklevel=3)


def _spatial_noise(image):
    """Noise of one image from its Laplacian-like residual (counts, robust)."""
    im = np.asarray(image, float)
    r = im[1:-1, 1:-1] - 0.25 * (im[:-2, 1:-1] + im[2:, 1:-1] + im[1:-1, :-2] + im[1:-1, 2:])
    return float(_MAD_TO_SIGMA * np.median(np.abs(r - np.median(r))) / math.sqrt(1.25)) if r.size else 1.0


def __getattr__(name):
    """The walls moved to :mod:`ptv.detect._walls`; the old import paths keep working."""
    if name in ("ChannelWalls", "find_walls"):
        from ptv.detect import _walls

        return getattr(_walls, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
