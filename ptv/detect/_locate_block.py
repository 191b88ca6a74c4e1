"""Localization of a block of frames, as ``ptv.analyze_video`` calls it: the noise model
pooled over the block, and the candidates of many frames refined in one compiled call."""

import math

import numpy as np

from ..errors import InputError
from ._candidates import _BRUTE_FORCE, _check, _check_sigma, _drop_close, _prepare, _threshold_of
from ._fits import _Frames, _segment_pairs, _split_allowed, _split_frames
from ._frame_noise import _noise_model, _noise_model_of, _plan
from ._locate_frame import COLUMNS, _empty_arrays, _locate_arrays, _spot_columns, _to_frame
from ._refine import fit_centroid, fit_mle, segment_close_pairs, shape_moments, windows_and_start
from ._rings import _drop_ring_fragments
from ._stale import stale_detections
from ._static import _static_of
from ._weak import weak_spots

_BLOCK_SAMPLES = 4  # frames of a block whose noise estimates locate_block pools
_BATCH_BYTES = 32 * 2**20  # significance maps locate_block holds at once
# locate_block's threshold unless given: 6, or "auto" (ptv.detect._candidates._threshold_of:
# the false-alarm threshold under the Poisson model, 4.6 on a 26k-px channel; 6 under the
# Gaussian one).  Not the default: 6 is ~1e3 times stricter than noise needs (0.1 false
# extrema per frame at 4.6), but what a lower threshold admits in the pipeline is the
# defocused tracers (|z| 1-5 um), fitted 1-2 px off.  bench_recall_loss (270 frames),
# in-focus recall / link precision, 6 -> "auto": few-photons (Poisson, its in-focus
# tracers at significance ~5.5) 0.888 / 0.973 -> 0.934 / 0.973, but 16bit (Poisson by
# its photon-transfer fit, bright tracers) 0.980 / 0.988 -> 0.980 / 0.973; the Gaussian
# looks unchanged.  A fixed 5 for every model: base 0.979 / 0.993 -> 0.981 / 0.986,
# h264-crf20 0.784 / 0.906 -> 0.774 / 0.876.  What would separate them is the in-focus
# spots' own significance (low only in few-photons), not the noise
DEFAULT_THRESHOLD = 6.0


def _locate_batch(block, ks, diameter, *, polarity, masks, sigma, noise_model, opts, excludes=None, near=None,
                  weak_out=None):
    """:func:`_locate_arrays` on the frames ``ks`` of ``block`` with a given ``sigma``.

    The same numbers as frame by frame, with the windows, the fits and the shape
    moments of all the frames' candidates in one compiled call each (a frame's
    refinement no longer pays a dozen calls of overhead): candidates of different
    frames never interact (the fits' neighbour lists stay within a frame), and
    frames of another polarity or noise model are fitted in a call of their own.

    Returns the merged column arrays and the number of rows per frame.  With
    ``weak_out`` (a list), the frames' weak spots (:mod:`ptv.detect._weak`, above
    ``opts["weak_threshold"]``) are appended to it, as the same pair.
    """
    refine, fit_sigma, noise = opts["refine"], opts["fit_sigma"], opts["noise"]
    threshold, max_iter = opts["threshold"], opts["max_iter"]
    if fit_sigma and refine != "mle":
        raise InputError("fit_sigma needs refine='mle'.")
    _check_sigma(sigma)
    n_fr = len(ks)
    h, w = block.shape[1:]
    F = np.empty((n_fr, h, w), np.float32)  # the significance maps of the frames
    preps, models, imgs, fmasks, levels = [], [], [], [], []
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
            img, mask, noise, opts["gain"], opts["offset"], opts["read_noise"], diameter)
        t_frame = _threshold_of(threshold, nm, mask, img.shape, diameter, sigma)
        if t == 0:
            threshold_split = t_frame  # (the split's, when it follows the detection's)
        levels.append(t_frame)
        preps.append(_prepare(img, diameter, polarity, mask, t_frame, sigma, opts["separation"], nm, out=F[t],
                              plan=plan, static=_static_of(opts.get("background")),
                              exclude=None if excludes is None else excludes[k]))
        _drop_ring_fragments(preps[-1], diameter, img)
        models.append(nm)
        imgs.append(img)
        fmasks.append(mask)
    sig = float(sigma)
    r = max(2, int(math.ceil(3.0 * sig)))
    images = block[np.asarray(ks)] if not (ks[0] == 0 and len(ks) == len(block)) else block
    counts = np.array([len(p.cy) for p in preps], dtype=np.int64)
    seg = np.concatenate([[0], np.cumsum(counts)])
    n = int(seg[-1])
    if n == 0:
        if weak_out is not None:
            _weak_of(weak_out, images, F, preps, levels, fmasks, models, opts, sig, r, diameter, saturation, None,
                     None if near is None else [near[k] for k in ks])
        return _empty_arrays(), np.zeros(n_fr, np.int64)
    cy = np.concatenate([p.cy for p in preps]).astype(np.int64)
    cx = np.concatenate([p.cx for p in preps]).astype(np.int64)
    signif = np.concatenate([p.signif for p in preps])
    fi = np.repeat(np.arange(n_fr, dtype=np.int64), counts)
    wdt = 2 * r + 1
    win, wt = np.empty((n, wdt, wdt)), np.empty((n, wdt, wdt))
    params, ep_x, ep_y = np.empty((n, 5)), np.empty(n), np.empty(n)
    ok = np.zeros(n, bool)
    chi = np.full(n, np.nan)  # the windows' chi-square from the fits (for the split)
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
            gpar, cov, gok, chi[sel] = fit_mle(gwin, gwt, x0, y0, A0, b0, sig, sign=sign, noise=nm3,
                                               fit_sigma=fit_sigma, n_iter=max_iter, pairs=pairs, cy=gcy,
                                               cx=gcx, saturation=saturation, return_chi=True)
            with np.errstate(invalid="ignore"):
                gex, gey = np.sqrt(cov[:, 0, 0]), np.sqrt(cov[:, 1, 1])
        win[sel], wt[sel], params[sel], ep_x[sel], ep_y[sel], ok[sel] = gwin, gwt, gpar, gex, gey, gok
    if refine == "mle" and opts["split"]:
        # as _locate_arrays: one round of splitting per frame (_split_allowed), the
        # frames of one polarity and noise model in one call; the frames that gained
        # spots have their new candidates after their old ones
        blobs = None if near is None else [near[k] for k in ks]  # (no split tried on a blob)
        fr, fits = _Frames(images, F, fmasks, cy, cx, signif, seg, blobs), (win, wt, params, ep_x, ep_y, ok)
        given = pairs if len(groups) == 1 and len(next(iter(groups.values()))) == n_fr else False
        for (sign, nm3), ts in groups.items():
            allowed = np.zeros(n_fr, bool)
            allowed[[t for t in ts if _split_allowed(models[t], sign)]] = True
            if allowed.any() and fits[5][allowed[fr.fi]].any():
                fr, fits, chi, _, _ = _split_frames(
                    fr, fits, chi, sig, sign=sign, allowed=allowed, r=r, threshold=threshold_split,
                    noise_model=nm3, saturation=saturation, fit_sigma=fit_sigma, max_iter=max_iter,
                    pairs=given)
            given = False
        cy, cx, signif, seg, fi = fr.cy, fr.cx, fr.signif, fr.seg, fr.fi
        counts = np.diff(seg)
        win, wt, params, ep_x, ep_y, ok = fits
    if weak_out is not None:
        _weak_of(weak_out, images, F, preps, levels, fmasks, models, opts, sig, r, diameter, saturation,
                 (fi[ok], cy[ok], cx[ok], params[ok]), None if near is None else [near[k] for k in ks])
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


def _weak_of(weak_out, images, F, preps, levels, fmasks, models, opts, sig, r, diameter, saturation, spots, blobs):
    """:func:`ptv.detect._weak.weak_spots` of a batch appended to ``weak_out`` as
    ``(columns, rows per frame)``."""
    wcy, wcx, ws, wfi, wpar, wex, wey, wsize, wecc = weak_spots(
        images, F, preps, levels, fmasks, models, float(opts["weak_threshold"]), sig, r, diameter=diameter,
        saturation=saturation, max_iter=opts["max_iter"], spots=spots, blobs=blobs)
    weak_out.append((_spot_columns(np.arange(len(wcy)), wcx + wpar[:, 0], wcy + wpar[:, 1], wpar, wex, wey, ws,
                                   wsize, wecc), np.bincount(wfi, minlength=len(preps))))


def locate_block(frames, diameter, *, polarity="auto", mask=None, start=0, sigma=None, near=None,
                 exclude=None, previous=None, **options):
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
        adds the column ``near_label``, its value at each spot's nearest pixel; and no
        window whose candidate lies on a blob (label > 0) is split into two spots (the
        pipeline drops the detections on cells: their splits cost most of the fits).
    exclude : (T, M, N) bool ndarray, or a sequence of T (M, N) masks (or None), optional
        Pixels left out of the local mean the detection filter subtracts (the box
        mean over the rest of the box; ``ptv.analyze_video`` gives the cells and the
        outside of the channel), so that a tracer next to a dark cell or a wall is
        seen against the plasma around it, not against the cell's edge or the PDMS
        beyond the wall.
    previous : (M, N) ndarray, optional
        The frame before the block (``start - 1``). A detection whose central 5 x 5
        pixels are 80 % or more bit-identical to the previous frame's (in the block,
        or ``previous`` for its first frame) is dropped: it is a copy of that frame,
        a compressed video's skipped block, not a new exposure (see
        ``ptv.detect._stale``; integer frames with a noise above 0.5 ADU only).
    **options
        Other options of :func:`locate_tracers` (not ``frame``); and ``weak_threshold``
        (sd, the pipeline's): the frames' weak spots too (:mod:`ptv.detect._weak`:
        3 x 3 extrema of the significance map above it that are no detection, off the
        ``near`` blobs, fitted with their neighbouring detections' light), after the
        spots, in a bool column ``weak`` (not detections: gap fillers for tracks; none
        in the first frames, which decide the polarity and sigma).

    Returns
    -------
    spots : DataFrame
        The columns of :func:`locate_tracers`, then ``frame`` (and ``near_label``);
        ``attrs["n_stale"]``: the detections dropped as copies of the previous frame.
    polarity : str
    sigma : float or None
    """
    opts = dict(threshold=DEFAULT_THRESHOLD, refine="mle", fit_sigma=False, noise="auto", gain=None, offset=None,
                read_noise=None, saturation="auto", separation=None, max_iter=20, split=True, background=None,
                weak_threshold=None)
    unknown = set(options) - set(opts)
    if unknown:
        raise InputError(f"unknown option(s) for locate_block: {', '.join(sorted(unknown))}.")
    opts.update(options)
    weak_level = opts.pop("weak_threshold")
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
                                      opts["read_noise"], diameter)
    excludes = None
    if exclude is not None:
        excludes = [None if e is None else np.asarray(e, dtype=bool) for e in exclude]
        if len(excludes) != n_frames or any(e is not None and e.shape != block.shape[1:] for e in excludes):
            raise InputError(f"exclude must hold one (M, N) mask per frame of the block ({n_frames} of "
                             f"{block.shape[1:]}).")
    out, counts = [], []
    weak = [] if weak_level is not None else None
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
                                    masks=masks, sigma=sigma, noise_model=noise_model,
                                    opts=dict(opts, weak_threshold=weak_level), excludes=excludes, near=near,
                                    weak_out=weak)
        out.append(cols)
        counts.extend(int(c) for c in n_per)
    merged = {c: np.concatenate([o[c] for o in out]) if out else np.zeros(0) for c in COLUMNS}
    frame = np.repeat(np.arange(int(start), int(start) + n_frames, dtype=np.int64), counts)
    stale = stale_detections(block, None if previous is None else np.asarray(previous), frame - int(start),
                             merged["x"], merged["y"])
    if stale.any():  # copies of the previous frame (a compressed video's skipped blocks)
        merged = {c: v[~stale] for c, v in merged.items()}
        frame = frame[~stale]
    n_stale = int(stale.sum())
    if weak is not None:
        # the weak spots after the detections, by frame (the frames before the batches,
        # which decided the polarity and sigma, have none)
        wmerged = {c: np.concatenate([o[c] for o, _ in weak]) if weak else np.zeros(0) for c in COLUMNS}
        wcounts = np.concatenate([np.zeros(k, np.int64)] + [n_per for _, n_per in weak])
        wframe = np.repeat(np.arange(int(start), int(start) + n_frames, dtype=np.int64), wcounts)
        wstale = stale_detections(block, None if previous is None else np.asarray(previous), wframe - int(start),
                                  wmerged["x"], wmerged["y"])
        merged = {c: np.concatenate([merged[c], wmerged[c][~wstale]]) for c in COLUMNS}
        is_weak = np.r_[np.zeros(len(frame), bool), np.ones(int((~wstale).sum()), bool)]
        frame = np.r_[frame, wframe[~wstale]]
    df = _to_frame(merged, None)
    df["frame"] = frame
    df.attrs["n_stale"] = n_stale
    if weak is not None:
        df["weak"] = is_weak
    if near is not None:
        h, w = block.shape[1:]
        iy = np.clip(np.rint(merged["y"]).astype(int), 0, h - 1)
        ix = np.clip(np.rint(merged["x"]).astype(int), 0, w - 1)
        near = near if isinstance(near, np.ndarray) else np.asarray(near)
        df["near_label"] = near[frame - int(start), iy, ix]
    return df, polarity, sigma
