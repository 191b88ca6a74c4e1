"""The Theil-Sen line of ``scipy.stats.theilslopes`` (method "separate"), written out.

The main job fits two Theil-Sen lines (the camera's photon transfer, ptv.detect._noise,
with the slope's 95 % interval; a cell track's speed, ptv.track._cell_summary) and
nothing else of scipy.stats: importing it (0.5-0.7 s, and with scipy.signal 0.6-0.9 s)
was a sixth of a warm run's CPU.  The same computation as scipy's (1.17): the slopes of
all pairs with distinct x, sorted, their median; the intercept ``median(y) - slope *
median(x)``; the interval from Sen (1968) eq. 2.6 with the ties of x and y, z =
``ndtri(alpha / 2)`` (what ``norm.ppf`` returns).  The same doubles
(tests/test_theil.py).
"""

import numpy as np

__all__ = ["theilslopes"]


def _repeat_counts(a):
    """Sizes of the groups of equal values of ``a`` that have more than one."""
    a = np.sort(np.asarray(a, np.float64).ravel())
    if a.size == 0:
        return np.zeros(0, np.intp)
    change = np.concatenate(([True], a[1:] != a[:-1]))
    idx = np.concatenate(np.nonzero(change) + ([a.size],))
    freq = np.diff(idx)
    return freq[freq > 1]


def theilslopes(y, x, alpha=0.95):
    """``(slope, intercept, low_slope, high_slope)`` as ``scipy.stats.theilslopes(y, x,
    alpha)`` gives them (NaN for all four when ``x`` or ``y`` holds a NaN, as scipy's
    default nan_policy; at least one pair of distinct ``x``)."""
    y = np.array(y, dtype=float, copy=True).ravel()
    x = np.array(x, dtype=float, copy=True).ravel()
    if len(x) != len(y):
        raise ValueError("Array shapes are incompatible for broadcasting.")
    if len(x) < 2:
        raise ValueError("`x` and `y` must have length at least 2.")
    if np.isnan(x).any() or np.isnan(y).any():
        return (np.float64(np.nan),) * 4
    deltax = x[:, np.newaxis] - x
    deltay = y[:, np.newaxis] - y
    slopes = deltay[deltax > 0] / deltax[deltax > 0]
    slopes.sort()
    medslope = np.median(slopes)
    medinter = np.median(y) - medslope * np.median(x)
    if alpha > 0.5:
        alpha = 1.0 - alpha
    from scipy.special import ndtri

    z = ndtri(alpha / 2.0)
    nxreps = _repeat_counts(x)
    nyreps = _repeat_counts(y)
    nt = len(slopes)
    ny = len(y)
    sigsq = 1 / 18. * (ny * (ny - 1) * (2 * ny + 5)
                       - sum(k * (k - 1) * (2 * k + 5) for k in nxreps)
                       - sum(k * (k - 1) * (2 * k + 5) for k in nyreps))
    try:
        sigma = np.sqrt(sigsq)
        ru = min(int(np.round((nt - z * sigma) / 2.)), len(slopes) - 1)
        rl = max(int(np.round((nt + z * sigma) / 2.)) - 1, 0)
        delta = slopes[[rl, ru]]
    except (ValueError, IndexError):
        delta = (np.nan, np.nan)
    return medslope, medinter, delta[0], delta[1]
