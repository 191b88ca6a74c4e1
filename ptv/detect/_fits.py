"""Refinement of a frame's candidates: the fits, the frame's sigma, the windows that
overlap, and the split of windows hiding a second spot."""

import numpy as np
from scipy.spatial import cKDTree

from ._candidates import _BRUTE_FORCE, _Prepared
from ._refine import close_pairs, fit_centroid, fit_mle, split_scan, windows_and_start

_MAX_SIGMA_SAMPLES = 40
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


def _subset(p, keep, pairs):
    """The candidates of ``p`` where ``keep`` (bool): their indices, a :class:`_Prepared`
    of them, and the pairs (:func:`_pairs` rows) among them renumbered (or None)."""
    idx = np.flatnonzero(keep)
    sub_pairs = None
    if pairs is not None:
        inner = keep[pairs[:, 0]] & keep[pairs[:, 1]]
        remap = np.full(len(keep), -1, dtype=np.int64)
        remap[idx] = np.arange(len(idx))
        sub_pairs = remap[pairs[inner]]
        sub_pairs = sub_pairs if len(sub_pairs) else None
    q = _Prepared()
    q.__dict__.update(p.__dict__)
    q.cy, q.cx, q.signif = p.cy[idx], p.cx[idx], p.signif[idx]
    return idx, q, sub_pairs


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
           fit_sigma, max_iter, ep, pairs=False, gate=3.0, chi=None):
    """One round of "is there a second spot in this window?" and a joint refit.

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
    :func:`_split_allowed`.

    ``pairs``: :func:`_pairs` of ``p``'s candidates if already known. ``chi``: the
    windows' chi-square per degree of freedom from the fits (``fit_mle``'s
    ``return_chi``; NaN where a window's fit or its neighbours' changed after it): the
    first pass below is then run only for the NaN ones.
    """
    if pairs is False:
        pairs = _pairs(p.cy, p.cx, r)
    check = ok.copy()
    if saturation is not None:  # a clipped spot is the model's weakest case: not split
        check &= ~np.any(win >= saturation, axis=(1, 2))
    kw = dict(sign=p.sign, noise=noise_model, min_distance=max(2.0, 1.5 * sig))
    # first the chi-square of every window (an infinite gate skips the scan): their
    # lower quartile (_DISP_QUANTILE) is the frame's over-dispersion (PSF not Gaussian,
    # noise model off; 1 for the synthetic spots, ~24 on the H.264 bulk-water video);
    # with fewer than 5 windows there is no "typical" window and none is assumed.  From
    # the fits when given (computed again only where they are not): those are evaluated
    # at the start of each fit's last step, which changed the chi-square by about the
    # squared Newton decrement (< 0.01 once converged), so the scan below is given a
    # wider margin
    margin = 1e-6  # of 1 + dof: the summation order of the kernel's own chi-square
    if chi is None:
        _, _, _, chi = split_scan(win, wt, params, pairs, p.cy, p.cx, gate=np.inf, check=check, **kw)
    else:
        chi = np.where(check, chi, np.nan)
        miss = check & np.isnan(chi)
        if miss.any():
            chi[miss] = split_scan(win, wt, params, pairs, p.cy, p.cx, gate=np.inf, check=miss, **kw)[3][miss]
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
        own = _chi_with_own_sigma(img, p, params, ok, bad, pairs, r=r, noise_model=noise_model,
                                  saturation=saturation, max_iter=max_iter, kw=kw)
        chi = np.where(bad & np.isfinite(own), own, chi)  # (where that fit fails: as it was)
    good = chi[np.isfinite(chi)]
    disp = max(1.0, float(np.quantile(good, _DISP_QUANTILE))) if len(good) >= 5 else 1.0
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
        scan = check & ~(chi * dof / disp - dof < gate * np.sqrt(2.0 * dof) - margin * (1.0 + dof))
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
    sub, qs, spairs = _subset(q, ring2, qpairs)
    s_sub = s0[sub] if fit_sigma else sig
    win_s, wt_s, params_s, ex_s, ey_s, ok_s = _refine_all(
        img, qs, s_sub, refine="mle", noise_model=noise_model, saturation=saturation,
        fit_sigma=fit_sigma, max_iter=max(max_iter, _SPLIT_ITER), r=r, start=start[sub], pairs=spairs,
        stall_after=max(max_iter, _SPLIT_ITER))
    take = ring1[sub]
    dst = sub[take]
    pad = np.zeros((n_new,) + win.shape[1:])
    win_q, wt_q = np.concatenate([win, pad]), np.concatenate([wt, pad])
    params_q = np.concatenate([params, np.zeros((n_new, params.shape[1]))])
    ex_q, ey_q = np.concatenate([ep[0], np.zeros(n_new)]), np.concatenate([ep[1], np.zeros(n_new)])
    ok_q = np.concatenate([ok, np.zeros(n_new, dtype=bool)])
    win_q[dst], wt_q[dst], params_q[dst] = win_s[take], wt_s[take], params_s[take]
    ex_q[dst], ey_q[dst], ok_q[dst] = ex_s[take], ey_s[take], ok_s[take]
    # a split whose joint refit failed (the parent or the new spot did not converge)
    # leaves the parent as it was: a split may add a spot, never lose the one it had
    child = np.arange(n_old, n_all)
    lost = ok[parents] & ~(ok_q[parents] & ok_q[child])
    if (~lost).any():
        # and a split must explain its window: a second spot halves the parent's
        # chi-square at least or brings it within the gate; a window spoiled by
        # structure (a cell's bright halo, an edge) is not explained by one more spot
        # (bench_robustness cells-halo: 1.3 % of the track positions off every tracer
        # without this test)
        look = np.zeros(n_all, dtype=bool)
        look[parents[~lost]] = True
        _, _, _, chi_q = split_scan(win_q, wt_q, params_q, qpairs, q.cy, q.cx, gate=np.inf, check=look & ok_q,
                                    **kw)
        after = chi_q[parents]
        dof_p = dof[parents]
        explained = (after * dof_p / disp - dof_p < gate * np.sqrt(2.0 * dof_p)) | (
            after <= _SPLIT_MIN_GAIN * chi_fixed[parents])
        lost |= ~lost & ~explained
    lost = lost.astype(bool)
    if lost.any():
        back = parents[lost]
        win_q[back], wt_q[back], params_q[back] = win[back], wt[back], params[back]
        ex_q[back], ey_q[back], ok_q[back] = ep[0][back], ep[1][back], True
        ok_q[child[lost]] = False
    return q, win_q, wt_q, params_q, ex_q, ey_q, ok_q, int(n_new - lost.sum())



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


def _chi_with_own_sigma(img, p, params, ok, bad, pairs, *, r, noise_model, saturation, max_iter, kw):
    """Chi-square per dof of the windows ``bad`` refitted with sigma free (NaN where that
    fit fails, and for the other windows): with their neighbours (refitted too, as
    context, from their estimates)."""
    n = len(p.cy)
    sub = bad.copy()
    if pairs is not None:
        sub[pairs[bad[pairs[:, 0]], 1]] = True
    idx, q, spairs = _subset(p, sub, pairs)
    start = np.where(ok[idx, None], params[idx, :4], np.nan)
    s0 = np.where(ok[idx], params[idx, 4], np.nanmedian(params[ok, 4]))
    win_s, wt_s, par_s, _, _, ok_s = _refine_all(
        img, q, s0, refine="mle", noise_model=noise_model, saturation=saturation, fit_sigma=True,
        max_iter=max_iter, r=r, start=start, pairs=spairs)
    want = bad[idx] & ok_s
    _, _, _, chi_s = split_scan(win_s, wt_s, par_s, spairs, q.cy, q.cx, gate=np.inf, check=want, **kw)
    out = np.full(n, np.nan)
    out[idx] = np.where(want, chi_s, np.nan)
    return out
