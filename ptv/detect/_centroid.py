"""Light-weight refinements of stacked spot windows: weighted centroids, shape moments and the
radial-symmetry centre (the pixel-integrated Gaussian and the noise model are those of
:mod:`ptv.detect._mle`; the windows come from :func:`ptv.detect._refine.windows_and_start`).
"""

import math

import numpy as np
from scipy import ndimage

# the kernels, compiled at install time (Cython, _centroid_cy.pyx; issue 14: numba
# compiled them on the first run)
from ._centroid_cy import _centroid_kernel, _moments_kernel

__all__ = ["fit_centroid", "shape_moments", "radial_symmetry_centre"]


def fit_centroid(win, wt, x0, y0, sigma, *, sign, noise=(1.0, 0.0, 0.0), n_iter=3):
    """Gaussian-weighted centroid, Newton-accelerated, with a propagated standard error.

    The background ``b`` is the mean of the valid pixels on the window's outer ring.
    With weights ``w = exp(-|p - c|^2 / (2 s^2))`` on ``I = k - b`` the weighted centroid
    of a Gaussian spot of the same ``s`` lands halfway between ``c`` and the spot centre;
    each iteration therefore moves ``c`` by twice the weighted offset (a Newton step of
    the fixed-point equation), which converges in two or three iterations.

    The error is the delta method on that estimator: the derivative of the fixed point
    with respect to every pixel (including through ``b``), times the model variance of
    the pixel, summed. Compiled for the same reason as :func:`fit_mle`.

    Returns
    -------
    params : (n, 5) ndarray
        ``x, y`` (relative to the window centre), ``A`` (least-squares amplitude of the
        Gaussian model at the estimate), ``b``, ``sigma``.
    sd : (n, 2) ndarray
        Standard errors of ``x`` and ``y``, px.
    ok : (n,) bool ndarray
    """
    n = win.shape[0]
    x = np.array(x0, dtype=np.float64)
    y = np.array(y0, dtype=np.float64)
    s = np.array(np.broadcast_to(np.asarray(sigma, dtype=np.float64), (n,)))
    A = np.zeros(n)
    b = np.zeros(n)
    sd = np.full((n, 2), np.nan)
    ok = np.zeros(n, dtype=np.bool_)
    if n:
        gain, offset, read_var = (float(v) for v in noise)
        _centroid_kernel(np.ascontiguousarray(win, np.float64), np.ascontiguousarray(wt, np.float64),
                         x, y, s, float(sign), gain, offset, read_var, int(n_iter), A, b, sd, ok)
    return np.stack([x, y, A, b, s], axis=1), sd, ok


def shape_moments(win, wt, x, y, b, sign, radius):
    """trackpy-style ``size`` (radius of gyration, px) and ``ecc`` of each spot.

    Moments of the background-subtracted, polarity-signed intensity (negative parts
    set to 0) within ``radius`` of the estimated centre: ``size = sqrt(sum I r^2 /
    sum I)`` and ``ecc = |sum I exp(2 i theta)| / sum I`` (0 for a round spot), as
    ``trackpy.locate`` computes them on its own filtered image.
    """
    n = win.shape[0]
    size = np.full(n, np.nan)
    ecc = np.full(n, np.nan)
    if n:
        _moments_kernel(np.ascontiguousarray(win, np.float64), np.ascontiguousarray(wt, np.float64),
                        np.ascontiguousarray(x, np.float64), np.ascontiguousarray(y, np.float64),
                        np.ascontiguousarray(b, np.float64), float(sign), float(radius), size, ecc)
    return size, ecc


def radial_symmetry_centre(win, *, n_iter=3):
    """Centre of a radially symmetric pattern in a window (Parthasarathy, Nat. Methods 9,
    724 (2012)): the point closest, in weighted least squares, to the lines through the
    window's intensity gradients. A ring, a spot, either polarity: any pattern whose
    gradients point to (or from) one centre.

    Gradients on the grid of pixel corners (Roberts cross, 3 x 3 smoothed); weights
    ``|g|^2 / distance`` to the current centre (first: the centroid of ``|g|^2``), three
    passes. Written by hand: neither scikit-image nor OpenCV has it, and trackpy's ring
    locator fits circles to edge points instead.

    Parameters
    ----------
    win : (w, w) float array

    Returns
    -------
    (x, y) : centre in window pixel coordinates (pixel centres at integers)
    (sx, sy) : its standard errors (sandwich estimate from the lines' scatter; the
        smoothed gradients of neighbouring corners are correlated, so these are a lower
        bound: see tests/test_locate_brightfield.py for their calibration)
    """
    a = np.asarray(win, np.float64)
    # corners between pixels (i, j), (i, j+1), (i+1, j), (i+1, j+1): the 45-degree differences
    du = a[:-1, 1:] - a[1:, :-1]
    dv = a[:-1, :-1] - a[1:, 1:]
    du = ndimage.uniform_filter(du, 3, mode="nearest")
    dv = ndimage.uniform_filter(dv, 3, mode="nearest")
    # du = g . (1, -1), dv = g . (-1, -1) in (x, y): the gradient's components
    gx = 0.5 * (du - dv)
    gy = -0.5 * (du + dv)
    n = gx.shape[0]
    yy, xx = np.mgrid[0:n, 0:n] + 0.5  # corner positions in pixel coordinates
    g2 = gx * gx + gy * gy
    tot = g2.sum()
    if not tot > 0:
        c = (a.shape[1] - 1) / 2.0
        return (c, c), (np.inf, np.inf)
    cx, cy = (g2 * xx).sum() / tot, (g2 * yy).sum() / tot
    norm = np.sqrt(g2) + 1e-300
    nx, ny = -gy / norm, gx / norm  # unit normals of the gradient lines
    px_, py_ = xx, yy
    for _ in range(n_iter):
        dist = np.sqrt((xx - cx) ** 2 + (yy - cy) ** 2) + 0.5
        w = g2 / dist
        A = np.array([[(w * nx * nx).sum(), (w * nx * ny).sum()], [(w * nx * ny).sum(), (w * ny * ny).sum()]])
        bvec = np.array([(w * nx * (nx * px_ + ny * py_)).sum(), (w * ny * (nx * px_ + ny * py_)).sum()])
        try:
            cx, cy = np.linalg.solve(A, bvec)
        except np.linalg.LinAlgError:
            return (np.nan, np.nan), (np.inf, np.inf)
    d = nx * (cx - px_) + ny * (cy - py_)
    B = np.array([[(w * w * d * d * nx * nx).sum(), (w * w * d * d * nx * ny).sum()],
                  [(w * w * d * d * nx * ny).sum(), (w * w * d * d * ny * ny).sum()]])
    Ai = np.linalg.inv(A)
    cov = Ai @ B @ Ai
    return (float(cx), float(cy)), (math.sqrt(max(cov[0, 0], 0.0)), math.sqrt(max(cov[1, 1], 0.0)))
