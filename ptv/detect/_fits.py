"""Refinement of a frame's candidates: the fits, the frame's sigma, the windows that
overlap, and the split of windows hiding a second spot."""

import numpy as np
from scipy.spatial import cKDTree

from ._candidates import _BRUTE_FORCE, _Prepared
from ._refine import close_pairs, fit_centroid, fit_mle, segment_close_pairs, split_scan, windows_and_start

_MAX_SIGMA_SAMPLES = 40
# The video's sigma from its spots' own fits (ptv._chunks._decide_sigma, the pipeline's): in a crowded bright-field frame they are
# a cluster of in-focus spots (tests/_foreign.py: 0.65-0.8 px) and a tail of defocused
# and blurred ones and pairs fitted as one (0.9-3.8 px, a third to a half of them):
# their median (0.81-0.96 px on the first frames of bench_foreign's base, train-3,
# enter, d6-T25) is wider than an in-focus tracer, so a close pair of in-focus tracers
# fits one wide spot within the split's gate and its score stays low (bench_split:
# train-3 at sigma 1.01, 124 of 215 merged pairs; enter at 1.08).  The median of the
# lower half (0.69-0.79 px there) is the in-focus cluster's.  0.5: the median.
# But the lower quartile of all the fits is pulled down by what is not a tracer's
# width (bench_foreign's cmos-fpn-hot: 11 of 32 fits stuck at the fit's floor of
# 0.3 px, one-pixel defects, so the quartile was 0.3 px and recall 0.967 -> 0.931; the
# faint spots' widths scatter at 150 e/px, few-photons' quartile 0.63 px against 0.74
# in focus, recall 0.897 -> 0.850).  The in-focus cluster is the most significant part
# (an in-focus tracer's peak contrast ~ 1 / sigma^2, and the faint fits scatter most):
# the video's sigma is the median width of the ``_SIGMA_TOP`` most significant share
# of the fits off the floor, or the median of all when that is smaller: where the
# defocused tracers image as dark rings (ptv.synth's tracers-rings look), a ring is
# more significant than an in-focus spot and the top half's width was 0.742 px against
# the median's 0.616 (in focus 0.49 px, motion-blurred to ~0.55): in-focus recall 0.951
# -> 0.934, link precision 0.956 -> 0.947.  Each of the two is pulled up by its own
# contamination (the median by a tail of wide fits, the top half by strong wide
# objects); the in-focus width lies under both, so the smaller is the less pulled.
# The pipeline's first chunk of 120-frame videos (the top half, lower quartile, median
# of the same fits; in focus 0.74 px): cmos-fpn-hot 0.694 /
# 0.300 / 0.674, train-3 0.709 / 0.704 / 1.013, few-photons 0.765 / 0.631 / 0.759,
# enter 0.839 / 0.839 / 1.078, dust-10 0.797 / 0.699 / 0.897.  Whole matrices: see
# benchmarks/bench_foreign.py (24 December, h/robust).
# None: ``_SIGMA_QUANTILE`` of all the fits (0.25 the code of h/split, 0.5 main's)
_SIGMA_TOP = 0.5
_SIGMA_QUANTILE = 0.5
_SIGMA_FLOOR = 0.31  # (the fit's floor is 0.3 px, ``_mle``: a width there was not measured)
# the joint refit of a split: two spots 2-3 px apart (2.5-4 sigma of an in-focus
# tracer) are strongly coupled, and the fit's block-coordinate steps (each window with
# its neighbours' current light) shrink slowly there; the main fit's stall rule (stop
# after 5 steps unless the step halves every two) rejected both spots of 13 of 24 such
# windows (tests/test_locate_split_gaussian.py). The refit covers a few windows per
# frame, so it gets more steps and no stall rule
_SPLIT_ITER = 30
# the frame's over-dispersion is this quantile of its windows' chi-square per dof: the
# lower quartile, not the median, since in a crowded frame most windows may hold more
# than a spot (a neighbour, a cell's edge, the wall's step: tests/_foreign.py's d = 6 um
# pair, median 5.2 over its frames and above the gate of 2 on 88 % of them; its base
# look 1.7, above 2 on 37 %) while the lone spots
# that show what the model is worth are a minority; a frame whose spots the model does
# not describe (rings, H.264) has its lower quartile above the gate too
_DISP_QUANTILE = 0.25
_SPLIT_MIN_GAIN = 0.5  # a split must at least halve its window's chi-square (or pass the gate)
_MAX_SPLIT_DISPERSION = 2.0  # median chi2/dof above which windows are not split
_SPLIT_GATE = 3.0  # sd of chi-square above its dof from which a window is scanned for a second spot
# The score a second spot needs (None: the detection threshold), and how near the fitted
# centre it is looked for (px, or that many sigma when larger).  A single fit to two
# spots 2-3 px apart sits between them, each 1-1.5 px from its centre: a scan from 2 px
# (1.5 sigma) out saw only their far flanks, and their score there often stayed under
# the detection threshold of 6 in a window that already failed the chi-square gate
# (``T`` is standard normal per pixel without a second spot: its largest of ~100
# pixels passes 5 with a probability of ~3e-5).  bench_recall_loss (270 frames, in-focus
# recall / link precision, 6 and 2 px/1.5 sigma -> 5 and 1 px/1 sigma): base 0.970 /
# 0.986 -> 0.979 / 0.993, few-photons 0.871 / 0.972 -> 0.889 / 0.973, d6-T25 0.923 /
# 0.978 -> 0.950 / 0.986, fluorescence-dim 0.929 / 0.945 -> 0.975 / 0.945, 40x-0.35um
# 0.946 -> 0.952, v3-T20 0.941 -> 0.956; a gate of 2 instead of 3 changed nothing
# (the windows of two spots pass 3), and the spots invented next to lone tracers stay
# those of no split at all (tests/test_locate_split_close.py)
_SPLIT_T = 5.0
# rounds of the split: a window's scan adds one spot, at its largest score, which may be
# a third tracer's flank rather than the close pair the window's fit sits between
# (bench_split, base: 33 of 37 merged pairs whose split fired had it so); a second
# round scans the windows the first one refitted
_SPLIT_ROUNDS = 2
_SPLIT_MIN_DISTANCE = 1.0
_SPLIT_MIN_SIGMAS = 1.0
# The windows the gate opens for, refitted with their own sigma before the split
# (:func:`_chi_with_own_sigma`): bench_foreign's d = 6 um pair 0.910 -> 0.915 recall,
# link precision 0.975 -> 0.977, for ~a quarter of locate_block's time in the pipeline
# (7.7 -> 5.6 s on the foreign base video): off by default
_OWN_SIGMA_REFIT = False


def _refine_all(img, p, sigma, *, refine, noise_model, saturation, fit_sigma, max_iter, r,
                start=None, pairs=False, stall_after=5, with_chi=False):
    """The fits of ``p``'s candidates: ``win, wt, params, ep_x, ep_y, ok`` (and with
    ``with_chi`` the windows' chi-square per degree of freedom, "mle" only)."""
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
    params, cov, ok, chi = fit_mle(win, wt, x0, y0, A0, b0, sigma, sign=p.sign, noise=noise_model,
                                   fit_sigma=fit_sigma, n_iter=max_iter, pairs=pairs, cy=cy, cx=cx,
                                   saturation=saturation, stall_after=stall_after, return_chi=True)
    with np.errstate(invalid="ignore"):
        ep_x, ep_y = np.sqrt(cov[:, 0, 0]), np.sqrt(cov[:, 1, 1])
    return (win, wt, params, ep_x, ep_y, ok) + ((chi,) if with_chi else ())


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


def _in_focus_sigma(s, significance=None):
    """The video's sigma from its spots' fitted sigmas ``s`` and their ``significance``
    (see ``_SIGMA_TOP``): the median width of the most significant share of the fits
    off the fit's floor or the median of all, whichever is smaller; ``_SIGMA_QUANTILE``
    of all when that leaves under 5 (or without significances, or ``_SIGMA_TOP`` None)."""
    s = np.asarray(s, float)
    if _SIGMA_TOP is not None and significance is not None:
        sig = np.asarray(significance, float)
        ok = np.isfinite(s) & np.isfinite(sig) & (s > _SIGMA_FLOOR)
        if ok.sum() >= 5:
            s_ok, sig_ok = s[ok], sig[ok]
            k = max(5, int(np.ceil(_SIGMA_TOP * len(s_ok))))
            top = float(np.median(s_ok[np.argsort(-sig_ok, kind="stable")[:k]]))
            return min(top, float(np.median(s[np.isfinite(s)])))
    return float(np.quantile(s, _SIGMA_QUANTILE))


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


class _Frames:
    """Candidates of one or more frames for :func:`_split_frames`: ``images`` and
    ``fmaps`` (T, M, N) (the frames and their filtered images), ``masks`` (one per frame,
    or None), and per candidate ``cy, cx, signif`` and ``fi`` (its frame; the frames'
    candidates one after the other, ``seg`` (T + 1,) their boundaries), and ``blobs``
    (None, or per frame a label image or None): no split is tried for a candidate on a
    blob (label > 0 at its pixel; see :func:`_off_blobs`)."""

    def __init__(self, images, fmaps, masks, cy, cx, signif, seg, blobs=None):
        self.images, self.fmaps, self.masks, self.blobs = images, fmaps, masks, blobs
        self.cy, self.cx, self.signif = cy, cx, signif
        self.seg = np.asarray(seg, dtype=np.int64)
        self.fi = np.repeat(np.arange(len(self.seg) - 1, dtype=np.int64), np.diff(self.seg))


def _split(img, p, win, wt, params, ok, sig, *, r, threshold, mask, noise_model, saturation,
           fit_sigma, max_iter, ep, pairs=False, gate=None, chi=None):
    """:func:`_split_frames` on one frame ``img`` with the candidates ``p`` (a
    :class:`_Prepared`): returns ``q, win, wt, params, ep_x, ep_y, ok, n_new`` with ``q``
    the candidates with the new ones after the old."""
    if pairs is False:
        pairs = _pairs(p.cy, p.cx, r)
    fr = _Frames(img[None], p.f[None], [mask], p.cy, p.cx, p.signif, [0, len(p.cy)])
    fr2, out, _, n_new, disp = _split_frames(
        fr, (win, wt, params, ep[0], ep[1], ok), chi, sig, sign=p.sign, allowed=np.ones(1, bool), r=r,
        threshold=threshold, noise_model=noise_model, saturation=saturation, fit_sigma=fit_sigma,
        max_iter=max_iter, pairs=pairs, gate=gate)
    _split.last_dispersion = float(disp[0])
    if fr2 is fr:
        return (p,) + out + (0,)
    q = _Prepared()  # (with candidates added even if their splits were undone: ok False)
    q.__dict__.update(p.__dict__)
    q.cy, q.cx, q.signif = fr2.cy, fr2.cx, fr2.signif
    return (q,) + out + (int(n_new[0]),)


def _frame_quantile(values, fi, n_fr, q):
    """Per frame, the ``q`` quantile of its finite ``values`` (as np.quantile's linear
    interpolation) and how many there are."""
    fin = np.isfinite(values)
    v, f = values[fin], fi[fin]
    order = np.lexsort((v, f))
    v = v[order]
    cnt = np.bincount(f, minlength=n_fr)
    start = np.concatenate([[0], np.cumsum(cnt)[:-1]])
    pos = q * np.maximum(cnt - 1, 0)
    lo = np.floor(pos).astype(np.int64)
    hi = np.minimum(lo + 1, np.maximum(cnt - 1, 0))
    out = np.full(n_fr, np.nan)
    have = cnt > 0
    a, b = v[(start + lo)[have]], v[(start + hi)[have]]
    t = (pos - lo)[have]
    d = b - a  # numpy's _lerp, to its last bit
    val = a + d * t
    np.subtract(b, d * (1 - t), out=val, where=t >= 0.5)
    out[have] = val
    return out, cnt


def _split_frames(fr, fits, chi, sig, *, sign, allowed, r, threshold, noise_model, saturation, fit_sigma,
                  max_iter, pairs=False, gate=None):
    """Up to ``_SPLIT_ROUNDS`` rounds of :func:`_split_round`: the first over every
    window, the next ones over the windows the round before refitted (its new spots, their
    parents and neighbours; not those of a split it undid).  Returns as
    :func:`_split_round` (``n_new`` summed over the rounds, ``disp`` the first round's)."""
    kw = dict(sign=sign, allowed=allowed, r=r, threshold=threshold, noise_model=noise_model,
              saturation=saturation, fit_sigma=fit_sigma, max_iter=max_iter, gate=gate)
    fr, fits, chi, n_new, disp, again = _split_round(fr, fits, chi, sig, pairs=pairs, **kw)
    for _ in range(_SPLIT_ROUNDS - 1):
        if again is None or not again.any():
            break
        fr, fits, chi, n2, _, again = _split_round(fr, fits, chi, sig, only=again, **kw)
        n_new = n_new + n2
    return fr, fits, chi, n_new, disp


def _split_round(fr, fits, chi, sig, *, sign, allowed, r, threshold, noise_model, saturation, fit_sigma,
                 max_iter, pairs=False, gate=None, only=None):
    """One round of "is there a second spot in this window?" and a joint refit, for the
    candidates of the frames ``fr`` (a :class:`_Frames`) whose ``allowed`` is True (the
    others pass through).

    Two spots closer than the matched filter resolves (about 4 sigma) give one
    candidate and a fit that does not explain its window. For the windows whose
    chi-square is too large (``gate`` = 3 standard deviations above its degrees of
    freedom, after dividing by the frame's typical over-dispersion), the score statistic
    of one more spot (``split_scan``) is scanned over the residual; where it exceeds
    ``threshold`` a candidate is added there and refitted jointly with the candidates
    whose windows it touches, the old ones from their estimates (up to 30 steps, no
    stall rule: two spots 2-3 px apart are strongly coupled). A split whose refit
    fails keeps its parent as it was. Frames whose typical window has a chi-square
    per degree of freedom above 2 are not split at all (their lower quartile; the
    windows that fail the gate with the frame's sigma counted with their own, see
    :func:`_chi_with_own_sigma`). Which noise models may split:
    :func:`_split_allowed`. Candidates of different frames never interact: the work
    of all the frames is done in one compiled call per pass (``ptv.analyze_video``'s
    blocks: a frame at a time, the passes' Python cost exceeded the kernels').

    ``fits``: ``win, wt, params, ep_x, ep_y, ok`` of the candidates. ``chi``: the
    windows' chi-square per degree of freedom from the fits (``fit_mle``'s
    ``return_chi``; NaN where a window's fit or its neighbours' changed after it), or
    None: the first pass below is then run only for the NaN ones. ``pairs``: the
    frames' :func:`_segment_pairs` if known (None if there are none).

    Returns ``fr2, fits2, chi2, n_new, disp``: the candidates with each frame's new
    ones after its old ones (``fr`` itself when none was added), their fits, ``chi``
    in that order (NaN where refitted), the spots added per frame, each frame's
    dispersion, and ``again`` (None when nothing was split): the refitted candidates
    of kept splits, for the next round.
    """
    win, wt, params, ex, ey, ok = fits
    gate = _SPLIT_GATE if gate is None else gate
    n_fr = len(fr.seg) - 1
    if pairs is False:
        pairs = _segment_pairs(fr.cy, fr.cx, fr.seg, r)
    chi_in = np.full(len(fr.cy), np.nan) if chi is None else chi
    fi = fr.fi
    check = ok & allowed[fi]
    if saturation is not None:  # a clipped spot is the model's weakest case: not split
        check &= ~np.any(win >= saturation, axis=(1, 2))
    kw = dict(sign=sign, noise=noise_model, min_distance=max(_SPLIT_MIN_DISTANCE, _SPLIT_MIN_SIGMAS * sig))
    # first the chi-square of every window (an infinite gate skips the scan): their
    # lower quartile (_DISP_QUANTILE) per frame is its over-dispersion (PSF not
    # Gaussian, noise model off; 1 for the synthetic spots, ~24 on the H.264 bulk-water
    # video); with fewer than 5 windows there is no "typical" window and none is
    # assumed.  From the fits when given (computed again only where they are not):
    # those are evaluated at the start of each fit's last step, which changed the
    # chi-square by about the squared Newton decrement (< 0.01 once converged), so the
    # scan below is given a wider margin
    margin = 1e-6  # of 1 + dof: the summation order of the kernel's own chi-square
    if chi is None:
        _, _, _, chi = split_scan(win, wt, params, pairs, fr.cy, fr.cx, gate=np.inf, check=check, **kw)
    else:
        chi = np.where(check, chi, np.nan)
        miss = check & np.isnan(chi)
        if miss.any():
            chi[miss] = split_scan(win, wt, params, pairs, fr.cy, fr.cx, gate=np.inf, check=miss, **kw)[3][miss]
        margin = 0.02  # ~2.4 for 11 x 11 windows, against differences below 0.1
    with np.errstate(invalid="ignore"):
        dof = np.maximum(wt.sum(axis=(1, 2)) - 4.0, 1.0)
        bad = check & ~(chi * dof - dof < gate * np.sqrt(2.0 * dof))
    chi_fixed = chi
    if _OWN_SIGMA_REFIT and not fit_sigma and bad.any():
        # the windows that one spot of the frame's sigma does not explain, refitted with
        # their own sigma: a defocused tracer (wider than the frame's in-focus sigma) or
        # an in-focus one (narrower than a median over depths) is one spot of another
        # width, not two; only windows that no single spot explains are split, and the
        # frame's dispersion is that of the windows with their width (bench_foreign's
        # d = 6 um pair, with the lower quartile: recall 0.910 -> 0.915 and link
        # precision 0.975 -> 0.977 with this refit)
        own = _chi_with_own_sigma(fr, params, ok, bad, pairs, sign=sign, r=r, noise_model=noise_model,
                                  saturation=saturation, max_iter=max_iter, kw=kw)
        chi = np.where(bad & np.isfinite(own), own, chi)  # (where that fit fails: as it was)
    quart, n_good = _frame_quantile(chi, fi, n_fr, _DISP_QUANTILE)
    disp = np.where(n_good >= 5, np.maximum(quart, 1.0), 1.0)
    n_new = np.zeros(n_fr, dtype=np.int64)
    # a frame whose lower quartile is above _MAX_SPLIT_DISPERSION: the Gaussian model
    # does not describe a typical spot of it (real beads with rings, compressed video):
    # a poor fit then says nothing about a hidden second spot, and splitting would cut
    # single beads in two
    check &= (disp <= _MAX_SPLIT_DISPERSION)[fi]
    if not check.any():
        return fr, fits, chi_in, n_new, disp, None
    # the scan only where the gate may open: the kernel's own test (chi2 / disp - dof
    # >= gate sqrt(2 dof)) on the chi-square just computed, with a margin for the
    # summation order of dof; the kernel decides exactly, and a window left out gives
    # T = 0 as a gated one does (the same T, px, py as scanning every window)
    dw = disp[fi]
    with np.errstate(invalid="ignore"):
        scan = check & ~(chi * dof / dw - dof < gate * np.sqrt(2.0 * dof) - margin * (1.0 + dof))
    if only is not None:  # (a later round: the windows the round before refitted)
        scan &= only
    T, px, py, _ = split_scan(win, wt, params, pairs, fr.cy, fr.cx, dispersion=dw, gate=gate, check=scan, **kw)
    new = check & (T > (threshold if _SPLIT_T is None else _SPLIT_T))
    # a window on a blob (a cell and its margin, ``fr.blobs``) is not split: its spots
    # are dropped with the cell afterwards (ptv.analyze_video: 3,286 of the cluster
    # sample's 3,317 second spots, and nearly all of the refit's time); its frame still
    # counts as one that found a second spot, for the failed fits' second chance below
    # (without it: bench_foreign v3-T20's recall 0.953 -> 0.949, train-3 0.974 -> 0.972)
    off = _off_blobs(fr)
    on_blob = None
    if off is not None:
        on_blob = np.bincount(fi[new & ~off], minlength=n_fr) > 0
        new &= off
    ncy, ncx = fr.cy[new] + py[new], fr.cx[new] + px[new]
    h, w = fr.images.shape[1:]
    inside = (ncy >= 0) & (ncy < h) & (ncx >= 0) & (ncx < w)
    parents = np.flatnonzero(new)
    for t in np.unique(fi[parents[inside]]):
        if fr.masks[t] is not None:
            sel = inside & (fi[parents] == t)
            inside[sel] = fr.masks[t][ncy[sel], ncx[sel]]
    parents = parents[inside]
    if len(parents) == 0:
        if on_blob is None or not on_blob.any():
            return fr, fits, chi_in, n_new, disp, None
        # no split, but frames that found a second spot on a blob: their failed fits'
        # second chance alone
        fits_q = tuple(a.copy() for a in fits)
        chi_q = chi_in.copy()
        _second_chance(fr, pairs, fits_q, chi_q, ~ok & on_blob[fi] & off, np.ones(len(fr.cy), bool), sig,
                       sign=sign, noise_model=noise_model, saturation=saturation, fit_sigma=fit_sigma,
                       max_iter=max_iter, r=r)
        return fr, fits_q, chi_q, n_new, disp, None
    ncy, ncx = ncy[inside], ncx[inside]
    n_old, n_add = len(fr.cy), len(parents)
    # each frame's new candidates after its old ones: ``at`` the merged position of the
    # old candidates and of the new ones
    order = np.argsort(np.concatenate([fi, fi[parents]]), kind="stable")
    at = np.empty(n_old + n_add, dtype=np.int64)
    at[order] = np.arange(n_old + n_add)
    at_old, child = at[:n_old], at[n_old:]
    n_new = np.bincount(fi[parents], minlength=n_fr)
    seg = np.concatenate([[0], np.cumsum(np.diff(fr.seg) + n_new)])
    q = _Frames(fr.images, fr.fmaps, fr.masks, np.concatenate([fr.cy, ncy])[order],
                np.concatenate([fr.cx, ncx])[order], np.concatenate([fr.signif, T[parents]])[order], seg,
                fr.blobs)
    start = np.where(ok[:, None], params[:, :4], np.nan)
    start[parents, 2] *= 0.5  # the parent's light is shared with the new spot
    born = np.c_[np.zeros((n_add, 2)), params[parents, 2:4]]
    born[:, 2] *= 0.5
    start = np.concatenate([start, born])[order]
    s0 = np.concatenate([np.where(ok, params[:, 4], sig), params[parents, 4]])[order] if fit_sigma else sig
    parents_q = at_old[parents]
    # the refit: the new spots, their parents and the candidates whose windows overlap
    # theirs (they carry the new light) are refitted; with them, as context, the
    # candidates overlapping those, whose refit is discarded (their own outer neighbours
    # are not in the fit). The candidates farther away keep their estimates: a full
    # refit restarted them there and moved them by under its tolerance (dense frames:
    # 217 spots refitted for 1-2 splits); the failed fits are refitted below
    qpairs = _segment_pairs(q.cy, q.cx, q.seg, r)
    n_all = n_old + n_add
    ring1 = np.zeros(n_all, dtype=bool)
    ring1[parents_q] = True
    ring1[child] = True
    if qpairs is not None:
        ring1[qpairs[ring1[qpairs[:, 0]], 1]] = True
        ring2 = ring1.copy()
        ring2[qpairs[ring1[qpairs[:, 0]], 1]] = True
    else:
        ring2 = ring1
    sub, spairs = _subset_of(ring2, qpairs)
    s_sub = s0[sub] if fit_sigma else sig
    pair = np.zeros(n_all, dtype=bool)
    pair[parents_q] = pair[child] = True
    win_s, wt_s, params_s, ex_s, ey_s, ok_s = _refine_frames(
        q, sub, s_sub, sign=sign, noise_model=noise_model, saturation=saturation, fit_sigma=fit_sigma,
        max_iter=max(max_iter, _SPLIT_ITER), r=r, start=start[sub], pairs=spairs,
        stall_after=_stall_rule(pair[sub], max_iter))
    take = ring1[sub]
    dst = sub[take]
    win_q, wt_q = np.empty((n_all,) + win.shape[1:]), np.empty((n_all,) + win.shape[1:])
    params_q, ex_q, ey_q = np.zeros((n_all, params.shape[1])), np.zeros(n_all), np.zeros(n_all)
    ok_q = np.zeros(n_all, dtype=bool)
    win_q[at_old], wt_q[at_old], params_q[at_old] = win, wt, params
    ex_q[at_old], ey_q[at_old], ok_q[at_old] = ex, ey, ok
    win_q[child], wt_q[child] = 0.0, 0.0
    # (a neighbour whose refit stalled, under the first fit's rule, keeps its estimate)
    keep = ~pair[sub][take] & ok_q[dst] & ~ok_s[take]
    take[np.flatnonzero(take)[keep]] = False
    dst = sub[take]
    win_q[dst], wt_q[dst], params_q[dst] = win_s[take], wt_s[take], params_s[take]
    ex_q[dst], ey_q[dst], ok_q[dst] = ex_s[take], ey_s[take], ok_s[take]
    # a split whose joint refit failed (the parent or the new spot did not converge)
    # leaves the parent as it was: a split may add a spot, never lose the one it had
    lost = ok[parents] & ~(ok_q[parents_q] & ok_q[child])
    failed = lost.copy()
    if (~lost).any():
        # and a split must explain its window: a second spot halves the parent's
        # chi-square at least or brings it within the gate; a window spoiled by
        # structure (a cell's bright halo, an edge) is not explained by one more spot
        # (bench_robustness cells-halo: 1.3 % of the track positions off every tracer
        # without this test)
        look = np.zeros(n_all, dtype=bool)
        look[parents_q[~lost]] = True
        after = split_scan(win_q, wt_q, params_q, qpairs, q.cy, q.cx, gate=np.inf, check=look & ok_q,
                           **kw)[3][parents_q]
        dof_p, disp_p = dof[parents], disp[fi[parents]]
        explained = (after * dof_p / disp_p - dof_p < gate * np.sqrt(2.0 * dof_p)) | (
            after <= _SPLIT_MIN_GAIN * chi_fixed[parents])
        lost |= ~lost & ~explained
    lost = lost.astype(bool)
    # (what became of each split, for benchmarks/bench_split.py)
    _split_round.last = dict(parents=parents, child=child, failed=failed, lost=lost.copy())
    if lost.any():
        back, back_q = parents[lost], parents_q[lost]
        win_q[back_q], wt_q[back_q], params_q[back_q] = win[back], wt[back], params[back]
        ex_q[back_q], ey_q[back_q], ok_q[back_q] = ex[back], ey[back], True
        ok_q[child[lost]] = False
        n_new -= np.bincount(fi[parents[lost]], minlength=n_fr)
    chi_q = np.full(n_all, np.nan)
    chi_q[at_old] = chi_in
    chi_q[ring1] = np.nan
    # the failed fits of the frames that gained a spot (or found one on a blob, not
    # split; the failed fits on blobs are left as they are): a second chance, with the refit's
    # steps and no stall rule, with their neighbours (their light has changed), once the
    # splits are decided (those undone stay out).  As before, only in those frames (the
    # refit of the failed fits in every frame that tried a split cost as much as the
    # split itself: the cluster sample has 17 of its ~77 candidates per frame failed),
    # and as its own refit after the split's (with the split's, the pairs' 30 steps woke
    # them up for nothing in frames whose splits were then undone).  bench_foreign base
    # without this step: recall 0.974 -> 0.961 (link precision 0.984 -> 0.988); on the
    # cluster sample it adds ~960 detections, 2 of them near a tracer (its tracks: 2
    # positions more of 6423)
    revive = np.zeros(n_all, dtype=bool)
    gained = n_new > 0 if on_blob is None else (n_new > 0) | on_blob
    revive[at_old] = ~ok & gained[fi] & (True if off is None else off)
    real = np.ones(n_all, dtype=bool)
    real[child[lost]] = False
    fits_q = (win_q, wt_q, params_q, ex_q, ey_q, ok_q)
    _second_chance(q, qpairs, fits_q, chi_q, revive, real, sig, sign=sign, noise_model=noise_model,
                   saturation=saturation, fit_sigma=fit_sigma, max_iter=max_iter, r=r)
    again = ring1 & ok_q
    again[parents_q[lost]] = False
    again[child[lost]] = False
    return q, fits_q, chi_q, n_new, disp, again


def _second_chance(q, qpairs, fits_q, chi_q, revive, real, sig, *, sign, noise_model, saturation, fit_sigma,
                   max_iter, r):
    """The refit of the failed fits ``revive`` of ``q`` with their neighbours among the
    ``real`` candidates (not the undone splits' spots), in place in ``fits_q`` (``win, wt,
    params, ep_x, ep_y, ok``) and ``chi_q`` (NaN where refitted)."""
    if not revive.any():
        return
    win_q, wt_q, params_q, ex_q, ey_q, ok_q = fits_q
    ring1 = revive.copy()
    if qpairs is not None:
        ring1[qpairs[ring1[qpairs[:, 0]] & real[qpairs[:, 1]], 1]] = True
        ring2 = ring1.copy()
        ring2[qpairs[ring1[qpairs[:, 0]] & real[qpairs[:, 1]], 1]] = True
    else:
        ring2 = ring1
    sub, spairs = _subset_of(ring2, qpairs)
    start = np.where(ok_q[:, None], params_q[:, :4], np.nan)
    s_sub = np.where(ok_q, params_q[:, 4], sig)[sub] if fit_sigma else sig
    win_s, wt_s, params_s, ex_s, ey_s, ok_s = _refine_frames(
        q, sub, s_sub, sign=sign, noise_model=noise_model, saturation=saturation, fit_sigma=fit_sigma,
        max_iter=max(max_iter, _SPLIT_ITER), r=r, start=start[sub], pairs=spairs,
        stall_after=_stall_rule(revive[sub], max_iter))
    take = ring1[sub]
    keep = ~revive[sub][take] & ok_q[sub[take]] & ~ok_s[take]  # (a neighbour whose refit stalled: as it was)
    take[np.flatnonzero(take)[keep]] = False
    dst = sub[take]
    win_q[dst], wt_q[dst], params_q[dst] = win_s[take], wt_s[take], params_s[take]
    ex_q[dst], ey_q[dst], ok_q[dst] = ex_s[take], ey_s[take], ok_s[take]
    chi_q[dst] = np.nan


def _off_blobs(fr):
    """True for the candidates of ``fr`` off its frames' blobs (None without ``blobs``)."""
    if fr.blobs is None:
        return None
    off = np.ones(len(fr.cy), dtype=bool)
    for t, lab in enumerate(fr.blobs):
        if lab is not None:
            a, b = fr.seg[t], fr.seg[t + 1]
            off[a:b] = lab[fr.cy[a:b], fr.cx[a:b]] <= 0
    return off


def _stall_rule(long, max_iter):
    """The refits' stall rule per window: none (``_SPLIT_ITER`` steps) where ``long`` (the
    split's pairs, the failed fits), the first fit's (5 steps) for their neighbours."""
    return np.where(long, max(max_iter, _SPLIT_ITER), 5)


def _subset_of(keep, pairs):
    """The indices where ``keep`` (bool) and the pairs among them renumbered (or None)."""
    idx = np.flatnonzero(keep)
    if pairs is None:
        return idx, None
    inner = keep[pairs[:, 0]] & keep[pairs[:, 1]]
    remap = np.full(len(keep), -1, dtype=np.int64)
    remap[idx] = np.arange(len(idx))
    sub_pairs = remap[pairs[inner]]
    return idx, (sub_pairs if len(sub_pairs) else None)


def _refine_frames(fr, idx, sigma, *, sign, noise_model, saturation, fit_sigma, max_iter, r, start, pairs,
                   stall_after=5):
    """The MLE fits of the candidates ``idx`` of ``fr`` (a :class:`_Frames`) from ``start``
    (NaN: the windows' own start), with ``pairs`` among them: ``win, wt, params, ep_x,
    ep_y, ok`` (as :func:`_refine_all`)."""
    cy, cx = fr.cy[idx], fr.cx[idx]
    win, wt, x0, y0, A0, b0 = windows_and_start(fr.images, fr.fmaps, cy, cx, r, saturation, sign,
                                                frame=fr.fi[idx])
    have = np.isfinite(start[:, 0])
    x0, y0, A0, b0 = (np.where(have, start[:, k], v) for k, v in enumerate((x0, y0, A0, b0)))
    params, cov, ok = fit_mle(win, wt, x0, y0, A0, b0, sigma, sign=sign, noise=noise_model, fit_sigma=fit_sigma,
                              n_iter=max_iter, pairs=pairs, cy=cy, cx=cx, saturation=saturation,
                              stall_after=stall_after)
    with np.errstate(invalid="ignore"):
        ep_x, ep_y = np.sqrt(cov[:, 0, 0]), np.sqrt(cov[:, 1, 1])
    return win, wt, params, ep_x, ep_y, ok


def _split_allowed(noise_model, sign):
    """Whether a frame's poorly fitted windows may be split under ``noise_model``.

    Poisson (photon counts): the chi-square of a window uses each pixel's own variance.
    Gaussian (a constant variance, the background's): for dark spots (bright field)
    the spot's pixels receive less light than the background, so their shot noise is
    at most the background's and the constant variance over-states it: the chi-square
    is conservative and a window fails it only through a misfit (a second spot), not
    through its own noise. For bright spots under the Gaussian model the spot's shot
    noise exceeds the constant and every bright spot would fail the test: not split.
    """
    return noise_model[3] == "poisson" or sign < 0


def _chi_with_own_sigma(fr, params, ok, bad, pairs, *, sign, r, noise_model, saturation, max_iter, kw):
    """Chi-square per dof of the windows ``bad`` refitted with sigma free (NaN where that
    fit fails, and for the other windows): with their neighbours (refitted too, as
    context, from their estimates)."""
    n = len(fr.cy)
    sub = bad.copy()
    if pairs is not None:
        sub[pairs[bad[pairs[:, 0]], 1]] = True
    idx, spairs = _subset_of(sub, pairs)
    start = np.where(ok[idx, None], params[idx, :4], np.nan)
    s0 = np.where(ok[idx], params[idx, 4], np.nanmedian(params[ok, 4]))
    win_s, wt_s, par_s, _, _, ok_s = _refine_frames(
        fr, idx, s0, sign=sign, noise_model=noise_model, saturation=saturation, fit_sigma=True,
        max_iter=max_iter, r=r, start=start, pairs=spairs)
    want = bad[idx] & ok_s
    _, _, _, chi_s = split_scan(win_s, wt_s, par_s, spairs, fr.cy[idx], fr.cx[idx], gate=np.inf, check=want,
                                **kw)
    out = np.full(n, np.nan)
    out[idx] = np.where(want, chi_s, np.nan)
    return out
