"""The camera's noise model from a video: the photon-transfer curve of the background frames.

A camera pixel reads ``x = offset + gain * (photo-electrons) + read noise``, so over
frames of a static scene its temporal variance is a straight line of its mean,
``var = gain * (mean - offset) + read^2`` (the photon-transfer curve, EMVA 1288). The
background frames of a video give one (mean, variance) point per pixel; the pixels
of a video span a range of levels (vignetting, walls, the channel's texture), so the
line is fitted over the pixels binned by their mean: the median variance per bin
(pixels that objects cross are a minority of their bin), Theil-Sen over the bins.
With ``OBJECT_FREE_PTC`` (off by default, see its comment) each pixel's samples with
an object near them are left out and the slope is Theil-Sen over distinct levels, so
that a background of two levels (PDMS and plasma) fits too.

Only ``var(mean)`` can be identified on such a curve: ``offset`` and ``read`` enter it
through one intercept ``c = read^2 - gain * offset``. The noise model of the
localization needs only ``var(mean)`` (``gain``, and ``c`` as an effective offset or
read noise); :class:`CameraNoise` reports the split that assumes the other term is
zero and says so. Pure numerics: arrays in, a small result out.
"""

import dataclasses
import math

import numpy as np

from .._theil import theilslopes  # scipy.stats.theilslopes' computation (its import: 0.5-0.7 s)

# the clipped moments' pass, compiled at install time (Cython, ptv/detect/_background_cy.pyx; issue 14)
from ._background_cy import _clipped_pass

__all__ = ["CameraNoise", "camera_noise", "fit_photon_transfer", "frame_gains", "temporal_moments"]

_N_BINS = 24
_MIN_PIXELS_PER_BIN = 30
# The photon-transfer curve without the objects crossing the pixels (:func:`object_free`)
# and fitted over distinct levels (:func:`fit_photon_transfer`): it fits the two-level
# backgrounds of issue 15 (PDMS and plasma; tests/_foreign.py's base look: gain 0.0844
# ADU/e for a true 0.085, before a negative slope and the Gaussian fallback) and gives
# ep calibrated there (spread 0.90 under the Poisson model it chooses, 0.76 under the
# Gaussian one). OFF by default: with the Poisson model the pipeline then uses,
# bench_foreign's link precision fell (base 0.984 -> 0.979, step-bright 0.978 -> 0.968,
# halo 0.981 -> 0.901; fluorescence recall 0.931 -> 0.877): the accurate, smaller
# noise of a dark spot's pixels admits defocused tracers (|z| 1-5 um) next to the walls,
# whose fit the wall's structure in the window pulls 1-1.5 px off (the halo look: 1200
# of its 1259 false positions, rows 3-8 px inside the walls). Off, the fit and the
# per-pixel noise are those of before (scipy's Theil-Sen over clustered bins).  Kept off,
# not deleted (24 December, "recall"): the estimate is right (tests/test_noise_model.py);
# what fails is detection under the Poisson model next to the halo walls, false
# positions of defocused tracers that the wall fragments' filter ("precision") is
# after; the measured-spread floor tried against it (_candidates) cost recall on dense
# and dim frames and was removed.
OBJECT_FREE_PTC = False


@dataclasses.dataclass(frozen=True)
class CameraNoise:
    """The variance model ``var = gain * (mean - offset) + read_noise_adu^2`` (ADU).

    Attributes
    ----------
    model : {"poisson", "gaussian"}
        ``"poisson"`` when the photon-transfer curve fits (see :func:`fit_photon_transfer`):
        the localization then uses the signal-dependent variance; ``"gaussian"``
        otherwise (a constant variance, ``read_noise_adu^2``, the median over pixels).
    gain_adu_per_e : float or None
        Slope of the curve: ADU per photo-electron (None for "gaussian").
    offset_adu : float or None
        Level of zero signal. Not separable from the read noise on the curve: when
        the intercept ``c`` is negative it is ``-c / gain`` and the read noise is taken
        as 0; otherwise 0 (the read noise carries ``c``).
    read_noise_adu, read_noise_e : float
        Noise at zero signal (ADU and electrons; electrons None for "gaussian").
    intercept_adu2 : float
        ``c``, the fitted variance at 0 ADU.
    level_range_adu : (float, float)
        The range of background levels the fit saw.
    reason : str
        Why the model is what it is (the fit's numbers, or why it was rejected).
    """

    model: str
    gain_adu_per_e: float | None
    offset_adu: float | None
    read_noise_adu: float
    read_noise_e: float | None
    intercept_adu2: float
    level_range_adu: tuple
    reason: str

    def as_dict(self):
        """summary.json's ``noise``: model, gain_adu_per_e, offset_adu, read_noise_e (and more)."""
        d = dataclasses.asdict(self)
        d["level_range_adu"] = [float(v) for v in self.level_range_adu]
        return d

    def locate_options(self):
        """The options of :func:`ptv.locate_tracers` for this model."""
        if self.model == "poisson":
            return dict(noise="poisson", gain=self.gain_adu_per_e, offset=self.offset_adu,
                        read_noise=self.read_noise_adu)
        return dict(noise="gaussian", read_noise=self.read_noise_adu)


def frame_gains(sample, background, *, mask=None, step=3):
    """Per-frame illumination gain: each frame's median ratio to the background.

    Lamp flicker and slow drift scale the whole frame; the median over the pixels
    (objects are a minority) measures that scale (the idea of the cell stage's
    ``_gain``). Pixels whose background is below 1 ADU, and those outside ``mask``, do
    not count; every ``step``-th row and column is read.

    Parameters
    ----------
    sample : (T, M, N) array
    background : (M, N) array
    mask : (M, N) bool array, optional

    Returns
    -------
    (T,) float64 array (1 where nothing usable).
    """
    bg = np.asarray(background, np.float32)[::step, ::step]
    use = bg > 1.0
    if mask is not None:
        use &= np.asarray(mask, bool)[::step, ::step]
    if not use.any():
        return np.ones(len(sample))
    b = bg[use]
    out = np.empty(len(sample))
    for t in range(len(sample)):
        x = np.asarray(sample[t])[::step, ::step][use].astype(np.float32)
        g0 = float(np.median(x / b))
        # then the ratio of sums over the pixels near that scale (objects clipped): the
        # median of ratios of integer counts is quantized (a few % at 10 counts/px)
        d = x - g0 * b
        near = np.abs(d) <= 4.0 * 1.4826 * max(float(np.median(np.abs(d))), 0.5)
        out[t] = float(x[near].sum() / b[near].sum()) if near.any() else g0
    return np.where(np.isfinite(out) & (out > 0), out, 1.0)


_OBJECT_BOX = 5     # px: the box over which a frame's residual is averaged to find objects
_OBJECT_Z = 3.5     # in sd of that average: a sample nearer an object is not the camera's noise
_OBJECT_GROW = 2    # px: flagged pixels grown by this much (an object's faint fringe)


def object_free(sample, background, sigma, gains):
    """(T, M, N) uint8: 1 where no object lies near the pixel in that frame.

    Objects that cross a pixel (cells, defocused tracers: faint, wide, moving slowly)
    add their own variance to its temporal variance, up to +30 % in a channel with two
    cells and 50 tracers over 540 frames, which no clip at a few sigma removes (a
    defocused tracer darkens by ~1 sigma over ~10 px). Averaged over a 5 x 5 box the
    noise drops 5-fold while such an object does not: a box mean beyond 3.5 of its sd
    (either sign) flags the box's centre, grown by 2 px. The pixel's own noise weighs
    1/25 in its box, so the selection barely depends on it (0.05 % of the noise's
    samples are flagged by it). On the background's edges (a gradient above ``sigma``
    per px: a wall's line or step) nothing is flagged: a shimmer of the scene is
    noise of those pixels that the detector must see (``Background.pixel_sigma``), and
    the box mean would take it for an object.
    """
    import cv2

    bg = np.asarray(background, np.float32)
    gy, gx = np.gradient(bg)
    edge = (np.hypot(gx, gy) > np.asarray(sigma, np.float32)).astype(np.uint8)
    sd = cv2.blur(np.maximum(np.asarray(sigma, np.float32), 0.3), (_OBJECT_BOX, _OBJECT_BOX),
                  borderType=cv2.BORDER_REFLECT) / _OBJECT_BOX
    thr = _OBJECT_Z * sd
    grow = cv2.getStructuringElement(cv2.MORPH_RECT, (2 * _OBJECT_GROW + 1, 2 * _OBJECT_GROW + 1))
    out = np.empty(np.shape(sample), np.uint8)
    for t in range(len(sample)):
        r = np.asarray(sample[t], np.float32) * np.float32(1.0 / gains[t]) - bg
        box = cv2.blur(r, (_OBJECT_BOX, _OBJECT_BOX), borderType=cv2.BORDER_REFLECT)
        flag = (np.abs(box) > thr).astype(np.uint8)
        out[t] = (1 - cv2.dilate(flag, grow)) | edge
    return out


def temporal_moments(sample, background, sigma, gains=None, *, clip=2.0, objects=None, counts=False):
    """Per-pixel temporal mean and variance of the frames, robust to objects passing.

    Each frame is divided by its gain (:func:`frame_gains`: flicker would add
    ``(level * flicker)^2`` to every pixel's variance). With ``objects`` (None: the
    module's ``OBJECT_FREE_PTC``) the samples of
    a pixel with an object near it in that frame are left out (:func:`object_free`:
    cells and defocused tracers, wide and faint, inflated the in-channel variance by up
    to 30 % and the photon-transfer slope of a two-level background with it). Of the
    rest, the variance is that of the samples within ``clip`` times ``sigma`` (the
    robust per-pixel noise) of the pixel's mean (two passes: about the background, then
    about the kept samples' mean), divided by what that clipped variance is for a
    normal distribution with the fraction actually kept (so an approximate ``sigma``
    costs no bias): spots crossing a pixel in a few % of the frames, their faint tails
    included, barely move it (a clip at 4.5 sigma let them add +20 % to the slope of a
    test with 20 spots per 16k px frame; at 2 sigma +10 %, and +2-5 % with 5 spots).

    Returns
    -------
    mean, var : (M, N) float64 arrays
    n : (M, N) int64 array, with ``counts``: the samples not near an object per pixel
    """
    from ._frame_noise import _trimmed_factor

    sample = np.asarray(sample)
    k = sample.shape[0]
    shape = sample.shape[1:]
    if gains is None:
        gains = frame_gains(sample, background)
    flat = np.ascontiguousarray(sample.reshape(k, -1))
    if flat.dtype not in (np.uint8, np.uint16, np.int16, np.float32, np.float64):
        flat = flat.astype(np.float64)
    npx = flat.shape[1]
    mean, msq, frac = np.empty(npx), np.empty(npx), np.empty(npx)
    g = np.asarray(gains, np.float64)
    if (OBJECT_FREE_PTC if objects is None else objects) and k >= 2:
        keep = object_free(sample, background, sigma, g).reshape(k, -1)
    else:
        keep = np.ones((k, npx), np.uint8)
    half = clip * np.maximum(np.asarray(sigma, np.float64).reshape(-1), 0.5)
    _clipped_pass(flat, keep, g, np.asarray(background, np.float64).reshape(-1), half, mean, msq, frac)
    _clipped_pass(flat, keep, g, mean.copy(), half, mean, msq, frac)
    # the normal's clipped factor per kept fraction (a table: ties make a few values)
    fr, inv = np.unique(np.round(frac, 3), return_inverse=True)
    factor = np.array([_trimmed_factor(float(f)) if f > 0 else np.nan for f in fr])[inv]
    var = msq / factor
    if counts:
        return mean.reshape(shape), var.reshape(shape), keep.sum(axis=0, dtype=np.int64).reshape(shape)
    return mean.reshape(shape), var.reshape(shape)


def _level_groups(xs, span):
    """Group index of each of the sorted bin levels ``xs``: a new group where the next
    level lies more than 5 % of ``span`` above the group's first (a flat background's
    bins all fall in one group; a two-level one's in two)."""
    out = np.empty(len(xs), np.int64)
    g, first = 0, xs[0]
    for i, x in enumerate(xs):
        if x - first > 0.05 * span:
            g, first = g + 1, x
        out[i] = g
    return out


def _distinct_slopes(xs, ys, groups):
    """Slopes of the pairs of bins in different level groups (Theil-Sen over distinct
    levels: pairs of bins at one level give slopes of pure noise)."""
    i, j = np.triu_indices(len(xs), 1)
    use = groups[i] != groups[j]
    return (ys[j[use]] - ys[i[use]]) / (xs[j[use]] - xs[i[use]])


def _poisson_line(slope, icpt, rng, why):
    """The Poisson CameraNoise of a photon-transfer line var = icpt + slope * level."""
    if icpt < 0:
        offset, read_var = -icpt / slope, 0.0
    else:
        offset, read_var = 0.0, icpt
    read = math.sqrt(read_var)
    return CameraNoise(model="poisson", gain_adu_per_e=float(slope), offset_adu=float(offset),
                       read_noise_adu=read, read_noise_e=read / slope, intercept_adu2=float(icpt),
                       level_range_adu=rng, reason=why)


def _without_line(xs, ys, lo, rng, why, integer, fallback):
    """No line fits: photon counts when variance equals level (integer frames), else Gaussian."""
    ratio = ys / np.maximum(xs, 1e-12)
    if integer and len(xs) >= 1 and lo >= 0 and np.all(np.abs(ratio - 1.0) < 0.1):
        return CameraNoise(model="poisson", gain_adu_per_e=1.0, offset_adu=0.0, read_noise_adu=0.0,
                           read_noise_e=0.0, intercept_adu2=0.0, level_range_adu=rng,
                           reason=f"one background level ({rng[0]:.4g}-{rng[1]:.4g}): variance/mean "
                                  f"{np.median(ratio):.3f}, photon counts")
    return CameraNoise(**fallback, level_range_adu=rng,
                       reason=why + f"; variance/mean {np.median(ratio):.3g}: Gaussian model")


def _ptc_bins(mean, var, n_samples, saturation):
    """The pixels a photon-transfer fit uses (finite, >= 5 samples, clear of saturation)
    in quantile bins of their level: ``(m, fallback, xs, ys, se)`` (the pixels' levels,
    the Gaussian model's values, and per bin the median level, the median variance
    unbiased for chi-square and its standard error), or the Gaussian CameraNoise when
    too few pixels remain."""
    m = np.asarray(mean, np.float64).ravel()
    v = np.asarray(var, np.float64).ravel()
    n = np.broadcast_to(np.asarray(n_samples, np.float64), np.shape(mean)).ravel()
    ok = np.isfinite(v) & np.isfinite(m) & (n >= 5)
    if saturation is not None:
        ok &= m + 4.0 * np.sqrt(np.maximum(v, 0.0)) < float(saturation)
    m, v, n = m[ok], v[ok], n[ok]
    med_var = float(np.median(v)) if v.size else 0.0
    fallback = dict(model="gaussian", gain_adu_per_e=None, offset_adu=None,
                    read_noise_adu=math.sqrt(max(med_var, 1e-12)), read_noise_e=None,
                    intercept_adu2=med_var)
    if m.size < 6 * _MIN_PIXELS_PER_BIN:
        return CameraNoise(**fallback, level_range_adu=(float("nan"), float("nan")),
                           reason=f"too few usable pixels ({m.size}) for a photon-transfer curve")
    n_bins = int(min(_N_BINS, m.size // _MIN_PIXELS_PER_BIN))
    edges = np.unique(np.quantile(m, np.linspace(0.0, 1.0, n_bins + 1)))
    which = np.clip(np.searchsorted(edges, m, side="right") - 1, 0, len(edges) - 2)
    xs, ys, se = [], [], []
    for b in range(len(edges) - 1):
        sel = which == b
        if sel.sum() < _MIN_PIXELS_PER_BIN:
            continue
        dof = float(np.median(n[sel])) - 1.0
        bias = (1.0 - 2.0 / (9.0 * dof)) ** 3
        vb = v[sel]
        med = float(np.median(vb))
        xs.append(float(np.median(m[sel])))
        ys.append(med / bias)
        # the standard error of a median: 1.2533 sd / sqrt(n), the sd from the MAD
        se.append(1.2533 * 1.4826 * float(np.median(np.abs(vb - med))) / math.sqrt(vb.size) / bias)
    return m, fallback, np.asarray(xs), np.asarray(ys), np.maximum(np.asarray(se), 1e-12)


def fit_photon_transfer(mean, var, *, n_samples, saturation=None, integer=True, levels=None):
    """Fit ``var = gain * mean + c`` over pixels binned by their mean; decide if it fits.

    Bins: 24 quantile bins of the pixels' means (at least 30 pixels each); per bin the
    median mean and the median variance, the latter divided by the median of
    ``chi2(n - 1) / (n - 1)`` (``(1 - 2 / (9 (n - 1)))^3``, Wilson-Hilferty) so that
    it estimates the variance. Pixels within 4 of their sd of ``saturation`` are
    left out (clipped noise). The bins' levels are grouped (:func:`_level_groups`:
    a background of two levels, PDMS and plasma, gives two groups of many bins each)
    and the slope is the median of the slopes of the pairs of bins in different groups
    (Theil-Sen over distinct levels), the intercept the median of ``y - slope x``.

    It **fits** (model "poisson") when: at least 6 bins in at least 2 level groups; the
    slope is positive and known to 10 % (the 95 % half-width of the weighted
    least-squares slope over the bins, from each bin's standard error inflated by the
    scatter about the line when that exceeds it, over the slope: below 0.2); the bins
    scatter about the line by under 10 % of the variance (median absolute relative
    residual: a camera with a non-linear response, compression or a spatially varying
    gain fails); the predicted variance stays positive over the levels seen; and, with
    only two level groups (a line always passes through two points: no residual tests
    it), the level of zero signal the line implies, ``-c / gain``, is below half the
    lower level (a camera's offset is a small part of its signal; a variance growing as
    the square of the level, through two levels ``m1 < m2``, implies ``m1 m2 / (m1 +
    m2) > m1 / 2``: rejected). A flat background (a single level) cannot give a slope: it fits as counts
    (gain 1, no offset) only if the data are integer and the variance is within 10 %
    of the mean in every bin. Otherwise "gaussian", with the median variance, and the
    reason says which test failed.

    Parameters
    ----------
    mean, var : arrays of the same shape (NaN var: not used)
    n_samples : int or array
        Frames that entered each pixel's variance.
    saturation : float, optional
    integer : bool
        The frames are integer-valued (counts possible).
    levels : bool, optional
        The fit over distinct levels described here (None: the module's
        ``OBJECT_FREE_PTC``, off by default); False: the fit of before
        (:func:`_fit_binned`).

    Returns
    -------
    CameraNoise
    """
    if not (OBJECT_FREE_PTC if levels is None else levels):
        return _fit_binned(mean, var, n_samples=n_samples, saturation=saturation, integer=integer)
    prep = _ptc_bins(mean, var, n_samples, saturation)
    if isinstance(prep, CameraNoise):
        return prep
    m, fallback, xs, ys, se = prep
    lo = float(m.min())
    rng = (float(np.quantile(m, 0.01)), float(np.quantile(m, 0.99)))
    groups = _level_groups(xs, rng[1] - rng[0]) if len(xs) else np.zeros(0, np.int64)
    n_groups = int(groups.max()) + 1 if len(xs) else 0
    why = f"only {len(xs)} level bins" if len(xs) < 6 else "a single background level"
    if len(xs) >= 6 and n_groups >= 2:
        slope = float(np.median(_distinct_slopes(xs, ys, groups)))
        icpt = float(np.median(ys - slope * xs))
        pred = icpt + slope * xs
        rel = float(np.median(np.abs(ys - pred) / np.maximum(pred, 1e-12))) if (pred > 0).all() else np.inf
        # the slope's standard error by weighted least squares over the bins, each bin's
        # error inflated by the scatter about the line when that is larger (objects or
        # structure left in some bins)
        w = 1.0 / se**2
        xw = float(np.sum(w * xs) / np.sum(w))
        sxx = float(np.sum(w * (xs - xw) ** 2))
        chi2 = float(np.sum(w * (ys - pred) ** 2)) / max(len(xs) - 2, 1)
        slope_se = math.sqrt(max(chi2, 1.0) / sxx) if sxx > 0 else np.inf
        half = 1.96 * slope_se / slope if slope > 0 else np.inf
        why = (f"photon-transfer curve over {len(xs)} bins at {n_groups} distinct levels, levels "
               f"{rng[0]:.4g}-{rng[1]:.4g} ADU: gain {slope:.4g} ADU/e (+-{100 * half:.0f} % at 95 %), "
               f"intercept {icpt:.4g} ADU^2, scatter {100 * rel:.1f} %")
        fails = []
        if not slope > 0:
            fails.append("the slope is not positive")
        elif half >= 0.2:
            fails.append("the slope is not known to 10 %")
        if rel >= 0.1:
            fails.append("the bins scatter about the line by 10 % or more")
        if not icpt + slope * lo > 0:
            fails.append("the line's variance is negative at the lowest level")
        low_level = float(np.median(xs[groups == 0]))
        if n_groups == 2 and slope > 0 and -icpt / slope > 0.5 * low_level:
            fails.append(f"two levels only, and the line's zero-signal level {-icpt / slope:.4g} ADU is above "
                         f"half the lower level {low_level:.4g} ADU (a variance growing faster than the level)")
        if not fails:
            return _poisson_line(slope, icpt, rng, why)
        why += ": does not fit (" + "; ".join(fails) + ")"
    return _without_line(xs, ys, lo, rng, why, integer, fallback)


def _fit_binned(mean, var, *, n_samples, saturation=None, integer=True):
    """The fit before issue 15's two-level backgrounds (``OBJECT_FREE_PTC`` off): Theil-Sen over
    24 quantile bins of the level, with scipy's 95 % interval (bins clustered at one or two
    levels give slopes of noise); otherwise the tests of :func:`fit_photon_transfer`."""
    prep = _ptc_bins(mean, var, n_samples, saturation)
    if isinstance(prep, CameraNoise):
        return prep
    m, fallback, xs, ys, _ = prep
    lo = float(m.min())
    rng = (float(np.quantile(m, 0.01)), float(np.quantile(m, 0.99)))
    why = f"only {len(xs)} level bins"
    if len(xs) >= 6:
        slope, icpt, s_lo, s_hi = theilslopes(ys, xs, alpha=0.95)
        pred = icpt + slope * xs
        rel = float(np.median(np.abs(ys - pred) / np.maximum(pred, 1e-12))) if (pred > 0).all() else np.inf
        half = 0.5 * (s_hi - s_lo) / slope if slope > 0 else np.inf
        why = (f"photon-transfer curve over {len(xs)} bins, levels {rng[0]:.4g}-{rng[1]:.4g} ADU: "
               f"gain {slope:.4g} ADU/e (+-{100 * half:.0f} % at 95 %), intercept {icpt:.4g} ADU^2, "
               f"scatter {100 * rel:.1f} %")
        if slope > 0 and half < 0.2 and rel < 0.1 and icpt + slope * lo > 0:
            return _poisson_line(slope, icpt, rng, why)
        why += ": does not fit"
    return _without_line(xs, ys, lo, rng, why, integer, fallback)


def camera_noise(sample, background, sigma, *, saturation="auto"):
    """:class:`CameraNoise` of the frames ``sample`` (T, M, N) about their ``background``.

    ``sigma``: the robust per-pixel noise (``Background.sigma``); ``saturation``
    "auto": the dtype's maximum for integer frames.
    """
    sample = np.asarray(sample)
    integer = np.issubdtype(sample.dtype, np.integer)
    if saturation == "auto":
        saturation = float(np.iinfo(sample.dtype).max) if integer else None
    gains = frame_gains(sample, background)
    mean, var = temporal_moments(sample, background, sigma, gains)
    return fit_photon_transfer(mean, var, n_samples=sample.shape[0], saturation=saturation, integer=integer)
