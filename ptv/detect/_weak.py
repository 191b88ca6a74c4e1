"""Weak spots: local extrema of a frame's significance map between a lower level and the
detection threshold, fitted as the detections are, for the pipeline's hysteresis.

A tracer at the limit of detection (few photons, a dim fluorescent bead, a tracer at
the edge of the depth of field) crosses the threshold in some frames and not in the
ones between: its track has gaps of one to three frames (bench_foreign's few-photons,
150 e/px: 766 of the 985 in-focus positions its tracks miss lie in such gaps, and 572
of them have an extremum of significance 4-6 within 1 px, median 5.8).  The frame-wide
threshold (6 sd) is set by the false alarms of a whole frame; at one predicted position
a spot of 4 sd is a 1-in-30,000 chance of noise.  So the weak spots are not
detections: :func:`ptv.track._fill.fill_gaps` takes one only where a track of
detections passes through a gap (hysteresis, as in Canny's edges).
"""

import numpy as np

from ._candidates import _peaks
from ._refine import fit_mle, shape_moments, windows_and_start

WEAK_LEVEL = 4.0  # sd of the significance map: the weak spots' floor (see the docstring)


def weak_spots(images, F, preps, levels, masks, models, weak_level, sigma, r, *, diameter, saturation,
               max_iter):
    """The weak spots of the frames of a batch (``images`` (T, M, N), their significance
    maps ``F``, their candidates ``preps``, thresholds ``levels``, masks and noise
    models): extrema of each frame's sign above ``weak_level`` and below its
    threshold, fitted with the batch's ``sigma`` (no split, no neighbours' light).

    Returns ``(cy, cx, signif, fi, params, ep_x, ep_y, size, ecc)`` of the converged
    fits inside the frame and its mask (``fi``: the frame within the batch).
    """
    h, w = F.shape[1:]
    found = []
    for t, p in enumerate(preps):
        if weak_level >= levels[t]:
            continue
        cy, cx = _peaks(F[t], p.sign, weak_level, p.sep, masks[t])
        s = np.abs(F[t][cy, cx])
        low = s < levels[t]  # (the others are the detection's own candidates)
        if low.any():
            found.append((t, cy[low], cx[low], s[low]))
    empty = np.zeros(0)
    out = [np.zeros(0, np.int64), np.zeros(0, np.int64), empty, np.zeros(0, np.int64), np.zeros((0, 5)), empty,
           empty, empty, empty]
    if not found:
        return tuple(out)
    groups = {}
    for t, cy, cx, s in found:
        groups.setdefault((preps[t].sign, tuple(models[t][:3])), []).append((t, cy, cx, s))
    parts = []
    for (sign, nm3), items in groups.items():
        fi = np.concatenate([np.full(len(cy), t, np.int64) for t, cy, _, _ in items])
        cy = np.concatenate([c for _, c, _, _ in items]).astype(np.int64)
        cx = np.concatenate([c for _, _, c, _ in items]).astype(np.int64)
        s = np.concatenate([v for _, _, _, v in items])
        win, wt, x0, y0, A0, b0 = windows_and_start(images, F, cy, cx, r, saturation, sign, frame=fi)
        par, cov, ok = fit_mle(win, wt, x0, y0, A0, b0, sigma, sign=sign, noise=nm3, n_iter=max_iter,
                               saturation=saturation)
        with np.errstate(invalid="ignore"):
            ex, ey = np.sqrt(cov[:, 0, 0]), np.sqrt(cov[:, 1, 1])
        x, y = cx + par[:, 0], cy + par[:, 1]
        ok &= (x > -0.5) & (x < w - 0.5) & (y > -0.5) & (y < h - 0.5) & np.isfinite(ex) & np.isfinite(ey)
        j = np.flatnonzero(ok)
        for t in np.unique(fi[j]):
            m = masks[t]
            if m is not None:
                jt = j[fi[j] == t]
                drop = ~m[np.round(y[jt]).astype(int), np.round(x[jt]).astype(int)]
                ok[jt[drop]] = False
        j = np.flatnonzero(ok)
        size, ecc = shape_moments(win[j], wt[j], par[j, 0], par[j, 1], par[j, 3], float(sign), float(diameter) / 2.0)
        parts.append((cy[j], cx[j], s[j], fi[j], par[j], ex[j], ey[j], size, ecc))
    res = [np.concatenate([p[k] for p in parts]) for k in range(9)]
    order = np.argsort(res[3], kind="stable")  # by frame
    return tuple(v[order] for v in res)
