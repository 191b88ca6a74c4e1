"""Weak spots: extrema of a frame's significance map above a lower level that are no
detection, fitted as the detections are, for the pipeline's hysteresis.

A tracer at the limit of detection (few photons, a dim fluorescent bead, a tracer at
the edge of the depth of field) crosses the threshold in some frames and not in the
ones between: its track has gaps of one to three frames (bench_foreign's few-photons,
150 e/px: 766 of the 985 in-focus positions its tracks miss lie in such gaps, and 572
of them have an extremum of significance 4-6 within 1 px, median 5.8).  The frame-wide
threshold (6 sd) is set by the false alarms of a whole frame; at one predicted position
a spot of 4 sd is a 1-in-30,000 chance of noise.  And a tracer 2-2.5 px from a brighter
one is often no extremum of the detection's disc (radius 2 px) but one of its 3 x 3
neighbourhood: of the 300 gaps of up to 3 frames left in few-photons' tracks once the
first kind were filled, 96 % had another tracer within 3 px (median 2.3 px: pairs of
trapped tracers a vortex keeps together for tens of frames).  With 3 x 3 extrema rather
than the disc's (540 frames): few-photons in-focus recall 0.920 -> 0.939,
fluorescence-dim 0.933 -> 0.947, link precision unchanged (0.976, 0.983).  Pairs closer
than ~2.4 sigma of the filtered image merge into one extremum; the split's chi-square
gate is what finds those.  So the weak spots are not detections:
:func:`ptv.track._fill.fill_gaps` takes one only where a track of detections passes
through a gap (hysteresis, as in Canny's edges).
"""

import numpy as np
from scipy.spatial import cKDTree

from ._candidates import _peaks
from ._refine import fit_mle, shape_moments, windows_and_start

WEAK_LEVEL = 4.0  # sd of the significance map: the weak spots' floor (see the docstring)


def weak_spots(images, F, preps, levels, masks, models, weak_level, sigma, r, *, diameter, saturation,
               max_iter, spots=None, blobs=None):
    """The weak spots of the frames of a batch (``images`` (T, M, N), their significance
    maps ``F``, their candidates ``preps``, thresholds ``levels``, masks and noise
    models), fitted with the batch's ``sigma`` (no split).

    A weak spot is an extremum of the frame's sign above ``weak_level`` over its 3 x 3
    neighbourhood (not the detection's disc of ``p.sep``: a tracer 2-2.5 px from a
    brighter one, the pairs a vortex keeps together for tens of frames, is no extremum
    of that disc and often no split of its neighbour's window) that is neither a
    detection's candidate nor within 1 px of a fitted detection.  ``spots``: the
    batch's fitted detections ``(fi, cy, cx, params)``; each weak spot is fitted with the
    light of those whose windows overlap its own (refitted with it, as the detection's
    joint fit of neighbours; their refits are not kept).  ``blobs``: a label image per
    frame (or None); no weak spot is looked for on a blob (a cell and its margin, whose
    detections the pipeline drops: two thirds of the extrema of bench_foreign's
    few-photons).

    Returns ``(cy, cx, signif, fi, params, ep_x, ep_y, size, ecc)`` of the converged
    fits inside the frame and its mask (``fi``: the frame within the batch), by frame.
    """
    w = F.shape[2]
    found = []
    for t, p in enumerate(preps):
        cy, cx = _peaks(F[t], p.sign, weak_level, 1, masks[t])
        if not len(cy):
            continue
        own = np.zeros(len(cy), bool)
        if len(p.cy):  # the detection's own candidates
            own = np.isin(cy.astype(np.int64) * w + cx, p.cy.astype(np.int64) * w + p.cx)
        if blobs is not None and blobs[t] is not None:
            own |= blobs[t][cy, cx] > 0
        # (not screened by the ring-fragment rule, ptv.detect._rings: that cost
        # bench_robustness's h264-crf18 0.018 of its in-focus recall, 0.962 -> 0.944, for
        # +0.002 of tracers-rings' link precision)
        if (~own).any():
            found.append((t, cy[~own], cx[~own], np.abs(F[t][cy[~own], cx[~own]])))
    empty = np.zeros(0)
    none = (np.zeros(0, np.int64), np.zeros(0, np.int64), empty, np.zeros(0, np.int64), np.zeros((0, 5)), empty,
            empty, empty, empty)
    if not found:
        return none
    fi = np.concatenate([np.full(len(c), t, np.int64) for t, c, _, _ in found])
    cy = np.concatenate([c for _, c, _, _ in found]).astype(np.int64)
    cx = np.concatenate([c for _, _, c, _ in found]).astype(np.int64)
    s = np.concatenate([v for _, _, _, v in found])
    nb = None
    if spots is not None and len(spots[0]):
        sfi, scy, scx, spar = spots
        sx, sy = scx + spar[:, 0], scy + spar[:, 1]
        far = 10.0 * (4 * r + 2)  # frames apart in a third coordinate
        tree = cKDTree(np.c_[sx, sy, far * sfi])
        # not a detection (within 1 px of a fitted one: its own peak, or a split's spot)
        d, _ = tree.query(np.c_[cx, cy, far * fi], distance_upper_bound=1.0)
        keep = ~np.isfinite(d)
        fi, cy, cx, s = fi[keep], cy[keep], cx[keep], s[keep]
        if not len(fi):
            return none
        # the detections whose windows overlap a weak spot's (centres within 2 r)
        near = tree.query_ball_point(np.c_[cx, cy, far * fi], 2 * r + 1e-9)
        nb = (sfi, scy, scx, spar, near)
    parts = []
    for sign, nm3 in {(preps[t].sign, tuple(models[t][:3])) for t in np.unique(fi)}:
        sel = np.flatnonzero([preps[t].sign == sign and tuple(models[t][:3]) == nm3 for t in fi])
        parts.append(_fit_weak(images, F, fi[sel], cy[sel], cx[sel], s[sel], sign, nm3, sigma, r, nb, sel,
                               diameter=diameter, saturation=saturation, max_iter=max_iter, masks=masks))
    res = [np.concatenate([p[k] for p in parts]) for k in range(9)]
    order = np.argsort(res[3], kind="stable")  # by frame
    return tuple(v[order] for v in res)


def _fit_weak(images, F, fi, cy, cx, s, sign, nm3, sigma, r, nb, sel, *, diameter, saturation, max_iter, masks):
    """The fits of one group of weak spots (one polarity and noise model), each with the
    detections near it (``nb``: their frame, centre, fit and, per weak spot of the
    whole batch, ``sel`` mapping this group's, their indices) fitted jointly."""
    h, w = F.shape[1:]
    n = len(fi)
    pairs, extra = None, np.zeros(0, np.int64)
    if nb is not None:
        sfi, scy, scx, spar, near = nb
        lists = [near[k] for k in sel]
        extra = np.unique(np.concatenate([np.asarray(v, np.int64) for v in lists] + [np.zeros(0, np.int64)]))
        if len(extra):
            at = {int(j): n + i for i, j in enumerate(extra)}
            pp = [(i, at[int(j)]) for i, v in enumerate(lists) for j in v]
            pairs = np.array(pp + [(b, a) for a, b in pp], np.int64).reshape(-1, 2)
    wcy = np.r_[cy, scy[extra]] if len(extra) else cy
    wcx = np.r_[cx, scx[extra]] if len(extra) else cx
    wfi = np.r_[fi, sfi[extra]] if len(extra) else fi
    win, wt, x0, y0, A0, b0 = windows_and_start(images, F, wcy, wcx, r, saturation, sign, frame=wfi)
    if len(extra):  # the detections start from their own fits
        x0[n:], y0[n:], A0[n:], b0[n:] = spar[extra, 0], spar[extra, 1], spar[extra, 2], spar[extra, 3]
    par, cov, ok = fit_mle(win, wt, x0, y0, A0, b0, sigma, sign=sign, noise=nm3, n_iter=max_iter, pairs=pairs,
                           cy=wcy, cx=wcx, saturation=saturation)
    par, cov, ok, win, wt = par[:n], cov[:n], ok[:n], win[:n], wt[:n]
    with np.errstate(invalid="ignore"):
        ex, ey = np.sqrt(cov[:, 0, 0]), np.sqrt(cov[:, 1, 1])
    x, y = cx + par[:, 0], cy + par[:, 1]
    ok &= (x > -0.5) & (x < w - 0.5) & (y > -0.5) & (y < h - 0.5) & np.isfinite(ex) & np.isfinite(ey)
    for t in np.unique(fi[ok]):
        m = masks[t]
        if m is not None:
            jt = np.flatnonzero(ok & (fi == t))
            ok[jt[~m[np.round(y[jt]).astype(int), np.round(x[jt]).astype(int)]]] = False
    j = np.flatnonzero(ok)
    size, ecc = shape_moments(win[j], wt[j], par[j, 0], par[j, 1], par[j, 3], float(sign), float(diameter) / 2.0)
    return cy[j], cx[j], s[j], fi[j], par[j], ex[j], ey[j], size, ecc
