"""Smoothing derivative of irregularly sampled tracks: local polynomial regression.

On a regular grid without gaps this is exactly the Savitzky-Golay derivative
(scipy.signal.savgol_filter with deriv=1, mode="interp"); it is written out here
because savgol_filter needs uniform sampling and tracks have missed frames.
"""

import numpy as np
from math import factorial

from ptv.errors import InputError

__all__ = ["velocity", "derivative_noise_gain", "derivative_bias"]

_UM_PER_S_IN_MM_S = 1e-3


def velocity(t_s, x_um, *, window=7, order=2):
    """Velocity by a local least-squares polynomial of degree ``order``.

    For each sample ``i`` a polynomial in ``t - t_i`` is fitted to the samples
    within ``h = (window - 1) / 2`` median sampling intervals of ``t_i`` and its
    slope at ``t_i`` is returned. Near the ends of the track the window keeps its
    length and slides inwards (as Savitzky-Golay's ``mode="interp"``), so every
    sample of a long enough track gets a value; the two sides of a gap wider than
    the window are treated as track ends.

    Parameters
    ----------
    t_s : (n,) array_like
        Sample times (s), strictly increasing (one track), gaps allowed.
    x_um : (n,) array_like
        Positions (um). NaN samples are ignored as neighbours and get NaN.
    window : int, optional
        Odd number of samples in the nominal window (>= order + 2); the window
        is a fixed time span of ``window - 1`` median intervals, so a gap leaves
        fewer samples in it rather than stretching it.
    order : int, optional
        Degree of the local polynomial (1 .. window - 1).

    Returns
    -------
    v_mm_s : (n,) ndarray
        Velocity (mm/s; 1 um/s = 1e-3 mm/s). NaN where the window holds fewer
        than ``order + 2`` finite samples (a wide gap, or a short track).

    Notes
    -----
    For uniform spacing ``dt``, white position noise of std ``sigma`` and a
    smooth trajectory the error of the estimate is

    - noise: std ``sigma / dt * G`` with ``G = derivative_noise_gain(window, order)``,
      ``G = sqrt(3 / (m (m + 1) (2m + 1)))`` for order 1 or 2, m = (window-1)/2;
    - bias: ``beta * x^(k)(t) * dt^(k-1)`` with ``(k, beta) = derivative_bias(window,
      order)``: k = 3, ``beta = (3m^2 + 3m - 1) / 30`` for order 1 or 2.

    A wider window lowers the noise as m^-3/2 and raises the bias as m^2; the
    best window for a given signal balances the two. Irregular sampling changes
    the numbers (a gap removes samples, so raises the noise) but not the trade;
    so does the slid window at the ends of a track (off-centre evaluation: more
    noise and an even-order bias term).
    """
    t = np.asarray(t_s, dtype=float).ravel()
    x = np.asarray(x_um, dtype=float).ravel()
    if t.shape != x.shape:
        raise InputError(f"t_s and x_um must have the same length, got {t.size} and {x.size}.")
    window, order = int(window), int(order)
    if window < 3 or window % 2 == 0:
        raise InputError(f"window must be an odd integer >= 3, got {window}.")
    if not 1 <= order <= window - 2:
        raise InputError(f"order must be between 1 and window - 2 = {window - 2}, got {order}.")
    n = t.size
    out = np.full(n, np.nan)
    if n == 0:
        return out
    if np.any(~np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise InputError("t_s must be finite and strictly increasing (one track, sorted by time).")
    good = np.isfinite(x)
    tg, xg = t[good], x[good]
    if tg.size < order + 2:
        return out
    dt = float(np.median(np.diff(t))) if n > 1 else 1.0
    h = 0.5 * (window - 1) * dt
    # window [t_i - h, t_i + h], slid inwards at the ends of the track and at the
    # edges of gaps wider than the window (each side of such a gap is treated as
    # a track end, so nothing is interpolated across it)
    seg = np.r_[0, np.cumsum(np.diff(tg) > 2 * h)]
    first = np.r_[0, np.flatnonzero(np.diff(seg)) + 1]
    last = np.r_[first[1:] - 1, tg.size - 1]
    k = np.clip(np.searchsorted(tg, t, side="right") - 1, 0, tg.size - 1)  # good sample at/before t_i
    # a sample whose x is NaN belongs to the segment of its nearest good sample
    nxt = np.minimum(k + 1, tg.size - 1)
    k = np.where(np.abs(tg[nxt] - t) < np.abs(tg[k] - t), nxt, k)
    seg_lo, seg_hi = tg[first[seg[k]]], tg[last[seg[k]]]
    lo_t = np.clip(t - h, seg_lo, np.maximum(seg_lo, seg_hi - 2 * h))
    hi_t = lo_t + 2 * h
    tol = 1e-9 * dt
    start = np.searchsorted(tg, lo_t - tol, side="left")
    stop = np.searchsorted(tg, hi_t + tol, side="right")
    count = stop - start
    width = int(count.max())
    idx = start[:, None] + np.arange(width)[None, :]
    valid = idx < stop[:, None]
    idx = np.minimum(idx, tg.size - 1)
    u = np.where(valid, (tg[idx] - t[:, None]) / h, 0.0)  # scaled local time, |u| <= 2
    p = order + 1
    # design (n, width, p): 1, u, u^2, ... with the samples outside a window zeroed
    cols = [valid.astype(float)]
    for _ in range(order):
        cols.append(cols[-1] * u)
    design = np.stack(cols, axis=-1)
    dt_design = design.transpose(0, 2, 1)
    a = dt_design @ design
    b = (dt_design @ np.where(valid, xg[idx], 0.0)[..., None])[..., 0]
    enough = (count >= order + 2) & good
    res = np.full((n, p), np.nan)
    if np.any(enough):
        res[enough] = np.linalg.solve(a[enough], b[enough][..., None])[..., 0]
    out = res[:, 1] / h * _UM_PER_S_IN_MM_S
    out[~enough] = np.nan
    return out


def _savgol_deriv1(window, order):
    """``scipy.signal.savgol_coeffs(window, order, deriv=1, delta=1.0, use="dot")``, the
    same computation (the Vandermonde system solved by scipy.linalg.lstsq with the same
    cutoff: the same doubles, tests/test_analysis_derivative.py): importing scipy.signal cost the
    main job 0.4-1.8 s of every run (its whole package, for these few lines)."""
    from scipy.linalg import lstsq

    if order >= window:
        raise ValueError("polyorder must be less than window_length.")
    if order < 1:
        return np.zeros(window)
    half, rem = divmod(window, 2)
    pos = half if rem else half - 0.5
    x = np.arange(-pos, window - pos, dtype=np.float64)
    A = x ** np.arange(order + 1, dtype=np.float64).reshape(-1, 1)
    y = np.zeros(order + 1)
    y[1] = 1.0  # 1! / delta
    return lstsq(A, y, cond=np.finfo(np.float64).eps * max(A.shape))[0]


def derivative_noise_gain(window, order):
    """Noise gain of the smoothing derivative on a uniform grid.

    Returns ``G`` such that white position noise of std ``sigma`` gives a
    velocity error of std ``sigma / dt * G`` at the window's centre: the L2 norm
    of the Savitzky-Golay first-derivative coefficients for unit spacing
    (:func:`scipy.signal.savgol_coeffs`).
    """
    c = _savgol_deriv1(int(window), int(order))
    return float(np.sqrt(np.sum(c**2)))


def derivative_bias(window, order):
    """Leading bias term of the smoothing derivative on a uniform grid.

    Returns ``(k, beta)``: at the window's centre the estimate's bias is
    ``beta * x^(k)(t) * dt**(k - 1)`` to leading order, where ``x^(k)`` is the
    k-th time derivative of the true trajectory. From the Taylor expansion,
    ``beta = sum_j c_j j**k / k!`` over the unit-spacing derivative coefficients
    ``c_j``, with k the first order above ``order`` whose moment does not vanish
    (k = 3 for orders 1 and 2, k = 5 for 3 and 4).
    """
    c = _savgol_deriv1(int(window), int(order))
    m = (int(window) - 1) // 2
    j = np.arange(-m, m + 1, dtype=float)
    for k in range(int(order) + 1, int(window) + 1):
        beta = float(np.sum(c * j**k) / factorial(k))
        if abs(beta) > 1e-12:
            return k, beta
    return int(window), 0.0  # pragma: no cover - exact for every polynomial of degree < window
