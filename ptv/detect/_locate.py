"""Tracer localization: candidates by a matched filter, refinement of all of them at once.

The public functions of one frame and of a sequence; the work is split by job into
``_frame_noise`` (the noise model), ``_candidates`` (filter, significance, peaks),
``_static`` (the video's static scene), ``_fits`` (refinement, sigma, splitting),
``_rings`` (ring features), ``_locate_frame`` (one frame's core) and ``_locate_block``
(``locate_block`` and its batches).
"""

import itertools

import numpy as np

from ..errors import InputError
from ._candidates import _filtered, _filtered_int, _peaks  # noqa: F401  (import paths kept)
from ._frame_noise import _trimmed_factor  # noqa: F401  (import path kept)
from ._locate_block import locate_block
from ._locate_frame import COLUMNS, _empty_arrays, _locate_arrays, _to_frame

__all__ = ["locate_tracers", "locate_many", "locate_block"]

_DECIDE_WITHIN = 10  # frames locate_many may hold while looking for a frame with spots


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
    to 3 px, 2 sigma) are split by ``split`` (``"mle"``; photon counts, or dark spots
    under the Gaussian model).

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
        needs a matched-filter SNR of ~8 to be found reliably at 6. ``"auto"``: under
        the Poisson model the level at which pure noise gives 0.1 false detections per
        frame over the mask (the Euler count of that field, 4.2-4.7 for 4k-32k px at
        diameter 5; ``ptv.detect._candidates.false_alarm_threshold``), 6 under the
        Gaussian model; it finds fainter spots, and more defocused ones.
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
        With ``"mle"``: look for a second spot hidden in each poorly fitted window
        (the score test of one more spot on the fit's residual, above ``threshold``)
        and refit jointly; a split whose refit fails keeps the spot it had. Under the
        Poisson model for both polarities; under the Gaussian model for dark spots
        only (their pixels' shot noise is at most the background's, which the
        constant variance describes; a bright spot's own shot noise would fail the
        fit test). Skipped on frames where the model does not describe a typical spot
        (median chi-square per degree of freedom of the windows above 2), where it
        would cut single beads. Measured (``tests/test_locate_split_gaussian.py``,
        dark sigma 0.8 px tracers on an 8-bit camera): of pairs 2 and 2.5 px apart
        (one candidate) 0.91 and 0.85 of the tracers found within 1 px under the
        Gaussian model (0.48 and 0.44 without the split); 3 px and more 1.00. A
        split must explain its window (halve the parent's chi-square or bring it
        within the gate), else it is undone: structure (a cell's halo) is not split.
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
