"""The rear surface of a cup-shaped cell (croissant) on its axis, on the mean axial profile
of a track: the kink of the body contrast at the bottom of the dimple, or, where the bottom
lies within the nose's rim line (a thin cap), the summit of the body there."""

import functools
import math

import numpy as np
from scipy import ndimage, optimize

# the blurred cusp model, compiled at install time (Cython, _measure_cy.pyx; issue 14)
from ._measure_cy import _cusp_model


def dimple_position(u, prof, u_tail, u_nose, noise):
    """Rear surface of a cup-shaped cell on its axis line: the kink of the body contrast
    at the bottom of its dimple (:func:`_kink`), else, for a cup whose bottom lies just
    behind its nose, the summit of the body inside the nose's rim line
    (:func:`_cap_summit`).

    Parameters
    ----------
    u : (K,) ndarray
        Downstream coordinate of the samples (px), increasing.
    prof : (K,) ndarray
        Contrast along the axis line (a mean over frames: the feature is faint).
    u_tail, u_nose : float
        The cell's outer edges (px).
    noise : float
        Standard deviation of one sample of ``prof``, treated as independent per px.

    Returns
    -------
    k : float
        Position of the rear surface (px, in ``u``), or NaN when neither stands out
        (a convex or flat body, a cell seen by its rim only, or too much noise).
    """
    k = _kink(u, prof, u_tail, u_nose, noise)
    return k if np.isfinite(k) else _cap_summit(u, prof, u_tail, u_nose, noise)


def _kink(u, prof, u_tail, u_nose, noise):
    """Rear surface of a cup-shaped cell on its axis line: the kink of the body contrast.

    Seen from above, the axis row of a croissant crosses the hole of its cup behind
    the bottom of the dimple; the hole closes at the bottom, so the projected
    thickness (and the body contrast) rises steeply towards it and then falls slowly
    to the nose.  A continuous two-segment line ``a + b1 (u - k)`` (u < k),
    ``a + b2 (u - k)`` (u >= k) is fitted by least squares for kinks k on a 0.05 px
    grid between the rims, and the best k counts when the slope drops there by more
    than 3 standard errors and the rear segment rises by more than 3; k is then
    refined by fitting a blurred cusp (see ``_cusp_fit``).

    Parameters and result as :func:`dimple_position` (NaN: no kink stands out).
    """
    if not (np.isfinite(u_tail) and np.isfinite(u_nose)) or u_nose - u_tail < 10:
        return float("nan")
    # Stay clear of the rim lines: between the lowest body contrast 2-6 px inside
    # each rim.
    near = (u >= u_tail + 2.0) & (u <= u_tail + 6.0)
    front = (u >= u_nose - 6.0) & (u <= u_nose - 2.0)
    if not near.any() or not front.any():
        return float("nan")
    u_a = u[near][int(np.argmin(prof[near]))]
    u_b = _front_end(u[front], prof[front])
    sel = (u >= u_a) & (u <= u_b)
    if sel.sum() < 5 or u_b - u_a < 4.0:
        return float("nan")
    # The bottom of the dimple is a concave kink inside the body.  The best kink of the
    # window can be something else: a convex one (the foot of the rise behind the
    # bottom, where a compressed video's smoothing rounds the plateau behind it into the
    # rise), or the end of the rear edge's blurred step when the window began outside
    # the body (a cell without a rim line, whose bright halo lies inside the outline's
    # first px: the rear segment then starts from below half the kink's
    # contrast).  The search then starts again from that kink.
    for _ in range(3):
        fit = _two_segments(u, prof, u_a, u_b, noise)
        if fit is None:
            return float("nan")
        uu, y, k, a, b1, b2, se1, se_drop = fit
        start = a - b1 * (k - uu[0])
        if b2 >= b1 or start <= 0.5 * a:
            u_a = k
            continue
        # the slope drops by more than 3 standard errors, and by half at least (the
        # contrast nearly stops rising there: a slope that changes by a few per cent is
        # no summit, however small the noise of the mean of many frames; compression
        # errors are not independent from frame to frame)
        if not (b1 - b2 > 3.0 * se_drop and b1 > 3.0 * se1 and b2 < 0.5 * b1):
            return float("nan")
        if not a >= max(_MIN_BODY, 10.0 * noise):
            # a kink of a body at the background's level is no hole: a cell seen by its
            # rim only (ptv.synth's "rim" look: the body 0.002-0.005 between its rims,
            # from the tracers passing over it; a 200-frame mean made a kink of that
            # 5.7 px inside the tail, 1.2 um short of the bottom)
            return float("nan")
        return _cusp_fit(uu, y, k)
    return float("nan")


_MIN_BODY = 0.015
"""The least body contrast (fraction of the light) that can show a cup's hole: the
cells' segmentation floor (``detect._MIN_CONTRAST``; ``ptv.track._cell_summary._MIN_BODY``
for the flat-body test)."""


def _cap_summit(u, prof, u_tail, u_nose, noise):
    """Rear surface of a cup whose bottom lies just behind the nose's rim line: the summit
    of the body's contrast there, or NaN.

    Where the cap in front of the bottom is thin (ptv.bim's croissant: 0.8 um from the
    bottom of its dimple to its nose, 3.5 px at 0.228 um/px; ptv.synth's: 1.5 um), the
    projected thickness on the axis peaks at the bottom (behind it the axis crosses the
    hole of the cup, in front of it the cap thins to the nose) within the inner flank
    of the nose's rim line, where :func:`dimple_position`'s window does not reach.  A
    rim line is symmetric about the outline (a function of the distance to it, blurred
    by a symmetric kernel), so the profile mirrored about the nose, ``D(s) = p(nose - s)
    - p(nose + s)``, has the rim's part taken out and holds the body (less its own
    blurred tail outside the nose, which falls with s).  The bottom is the maximum of D
    beyond the rim's reach (1.5 times the outer flank's half-height distance), when it
    is an interior maximum that stands out of the noise and behind it the body falls
    (the hole) by more than 4 % of its height and 6 noise sigmas, stays above 0.65 of
    it (see the comment at the test) and does not rise again, before the tail's rim
    line (the search stops 5 px inside the tail).  Measured on ptv.bim's croissant in the "filled" and "low" looks
    (``tests/test_cells_cap.py``).
    """
    if not (np.isfinite(u_tail) and np.isfinite(u_nose)):
        return float("nan")
    step = 0.25
    s = np.arange(0.0, u_nose - u_tail + 1e-9, step)
    inner = np.interp(u_nose - s, u, prof)
    outer = np.interp(u_nose + s, u, prof, right=0.0)
    D = inner - outer
    top = float(inner[0])
    below = np.flatnonzero(outer <= 0.5 * top)
    if not top > 0 or not below.size:
        return float("nan")
    # from the outer flank's half-height distance (the rim line's reach) to 5 px inside
    # the tail (clear of the tail's rim line)
    sel = np.flatnonzero((s >= float(s[below[0]])) & (s <= u_nose - u_tail - 5.0))
    if sel.size < 8:
        return float("nan")
    j = int(sel[np.argmax(D[sel])])
    if j <= sel[0] + 1 or j >= sel[-1] - 1:
        return float("nan")  # at an end of the range: no summit of its own
    peak = float(D[j])
    nd = math.sqrt(2.0) * noise  # the noise of D: two samples of the profile
    behind = D[j:sel[-1] + 1]
    low = float(behind.min())
    # the body behind the bottom (the cup's walls, seen through each other) keeps most of
    # the cap's contrast: 0.92 of it on ptv.bim's croissant (0.69 on ptv.synth's, whose
    # kink _kink finds); what falls to under 0.65 of its maximum is no cap's summit: the
    # empty inside of a cell seen by its rim only (D falls to 0), the residue of a rim
    # line whose centre is off the nose, or a body that rises into the nose's rim (H.264's
    # smoothing, tests/test_cells_faint.py: 0.56)
    if not (peak >= max(_MIN_BODY, 10.0 * nd) and peak - low > max(0.04 * peak, 6.0 * nd) and low >= 0.65 * peak):
        return float("nan")
    # behind the summit the body falls into the hole and stays low: a second rise behind
    # it (ptv.synth's croissant, whose bottom lies 6.7 px behind the nose: D's first
    # maximum, at 2 px, is what is left of the rim line where the nose is 0.2 px off its
    # centre, and the bottom is a second maximum, 0.013 higher than the dip before it)
    # means the first maximum is no summit of the body
    if float(np.max(behind - np.minimum.accumulate(behind))) > 3.0 * nd:
        return float("nan")
    # the vertex of the parabola through the three samples about the maximum
    den = D[j - 1] - 2.0 * D[j] + D[j + 1]
    off = 0.5 * (D[j - 1] - D[j + 1]) / den if den < 0 else 0.0
    return float(u_nose - (s[j] + step * min(max(off, -1.0), 1.0)))


_SUMMIT_PAST_PX = 0.5
"""How far past the slowest rise of the front window its end lies, where the body rises
all the way into the nose's rim (:func:`_front_end`)."""


def _front_end(uf, pf):
    """The front end of the dimple's window, from the front window (``uf``, ``pf``: the
    profile 2-6 px inside the nose's rim).

    The lowest contrast there: the body falls slowly from the bottom of the dimple to
    the foot of the nose's rim line.  Where the body rises all the way into the rim
    instead (the lowest contrast is the window's rear end: H.264 at crf 23 smooths the
    summit of the contrast at the bottom into a shoulder that runs into the rim's
    inner flank), a window ending there stops short of the bottom (ptv.synth's pair:
    the bottom 6.6 px behind the nose, the window's end 5.9 px: no kink, and d_RBC
    ended at the outline, 2.5 um short).  The window then ends ``_SUMMIT_PAST_PX``
    past the slowest rise (the shoulder, before the rim's flank steepens).
    """
    j = int(np.argmin(pf))
    if j > 0 or pf.size < 3:
        return float(uf[j])
    g = np.gradient(pf, uf)
    k = int(np.argmin(g))
    return float(min(uf[k] + _SUMMIT_PAST_PX, uf[-1]))


def _two_segments(u, prof, u_a, u_b, noise):
    """The best continuous two-segment line on ``u_a <= u <= u_b`` (kinks on a 0.05 px
    grid): ``(uu, y, k, a, b1, b2, se(b1), se(b1 - b2))`` (``a`` the value at the kink
    ``k``, ``b1`` and ``b2`` the slopes behind and in front of it), or None (too short)."""
    sel = (u >= u_a) & (u <= u_b)
    if sel.sum() < 5 or u_b - u_a < 4.0:
        return None
    uu, y = u[sel], prof[sel]
    step = float(np.median(np.diff(uu)))
    ks = np.arange(uu[0] + 1.0, uu[-1] - 0.75 + 1e-9, 0.05)
    if ks.size == 0:
        return None
    d = uu[None, :] - ks[:, None]
    X = np.stack([np.ones_like(d), np.minimum(d, 0.0), np.maximum(d, 0.0)], -1)  # (K, n, 3)
    XtX = np.einsum("kni,knj->kij", X, X)
    Xty = np.einsum("kni,n->ki", X, y)
    coef = np.linalg.solve(XtX + 1e-12 * np.eye(3), Xty[..., None])[..., 0]
    sse = np.sum((np.einsum("kni,ki->kn", X, coef) - y[None, :]) ** 2, axis=1)
    j = int(np.argmin(sse))
    # Samples closer than 1 px are not independent: the noise per sample grows.
    cov = np.linalg.inv(XtX[j]) * noise**2 / min(step, 1.0)
    b1, b2 = float(coef[j, 1]), float(coef[j, 2])
    se_drop = math.sqrt(max(cov[1, 1] + cov[2, 2] - 2 * cov[1, 2], 1e-30))
    return uu, y, float(ks[j]), float(coef[j, 0]), b1, b2, math.sqrt(max(cov[1, 1], 0.0)), se_drop


def _cusp_fit(u, y, k0):
    """Refine a dimple kink with a blurred cusp model; falls back to ``k0``.

    Near the bottom of a smooth cup its depth grows as the square of the distance
    from the axis, so the hole the axis row crosses behind the bottom is as wide as
    the square root of the distance behind it: the projected thickness, and to first
    order the contrast, is ``c0 - a sqrt(k - u)`` behind the bottom k and
    ``c0 - b (u - k)`` in front of it.  That profile, blurred by a Gaussian (sigma
    free in 0.2-3 px: optics, motion, pixel and the averaging of frames), is fitted by
    least squares.  The kink of a two-segment line alone lies forward of k by about
    one blur width, because the steep side of the cusp is behind it.
    """
    fine = np.arange(u[0] - 4.0, u[-1] + 4.0, 0.05)
    u = np.ascontiguousarray(u, dtype=np.float64)

    def model(p):
        c0, a, b, k, s = (float(v) for v in p)
        return _cusp_model(u, fine, c0, a, b, k, _gauss_weights(s / 0.05))

    p0 = [float(y.max()), max(float(np.ptp(y)) / 2.0, 1e-4), 0.0, k0, 0.7]
    lo = [-1.0, 0.0, -1.0, u[0], 0.2]
    hi = [2.0, 2.0, 1.0, u[-1], 3.0]
    try:
        r = optimize.least_squares(lambda p: model(p) - y, p0, bounds=(lo, hi))
    except (ValueError, np.linalg.LinAlgError):  # pragma: no cover - degenerate input
        return k0
    k = float(r.x[3])
    if not r.success or not (u[0] + 0.5 < k < u[-1] - 0.5) or abs(k - k0) > 2.0:
        return k0
    return k


def _cusp_model_numpy(u, fine, p):
    """The blurred cusp of :func:`_cusp_fit` at ``u``, as numpy and scipy compute it
    (what :func:`_cusp_model` computes, compiled, in the same operations and order)."""
    c0, a, b, k, s = p
    f = c0 - a * np.sqrt(np.clip(k - fine, 0.0, None)) - b * np.clip(fine - k, 0.0, None)
    return np.interp(u, fine, ndimage.gaussian_filter1d(f, s / 0.05, mode="nearest"))


@functools.lru_cache(maxsize=64)
def _gauss_weights(sigma):
    """``gaussian_filter1d``'s weights for ``sigma`` (radius 4 sigma), as scipy makes them."""
    lw = int(4.0 * float(sigma) + 0.5)
    x = np.arange(-lw, lw + 1)
    phi = np.exp(-0.5 / (sigma * sigma) * x**2)
    w = np.ascontiguousarray((phi / phi.sum())[::-1])
    w.flags.writeable = False
    return w
