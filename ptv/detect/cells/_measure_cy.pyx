# cython: language_level=3
"""The small per-cell kernels of :mod:`ptv.detect.cells.measure` and
:mod:`ptv.detect.cells.dimple`, compiled at install time (issue 14: the first run must
not compile them): a cell's moments, its mirror asymmetry, a bilinear read of two
images and the dimple's blurred cusp model.  The former numba kernels, line for line
(IEEE double precision: no fast-math, no contraction into FMA).  Python's min and max
are spelled out: ``max(a, b)`` is ``b if b > a else a`` (the first argument on ties
and when either is NaN), as numba's and Python's are.
"""

from libc.math cimport floor, fabs, sqrt, isnan
from libc.stdint cimport int64_t

import numpy as np


cdef inline double _pymax(double a, double b) noexcept nogil:
    return b if b > a else a


cdef inline double _pymin(double a, double b) noexcept nogil:
    return b if b < a else a


cdef inline Py_ssize_t _imin(Py_ssize_t a, Py_ssize_t b) noexcept nogil:
    return b if b < a else a


def _moments(const int64_t[:] yy, const int64_t[:] xx, const float[:, :] signed_):
    """Centroid, box, central second moments and mean contrast of a cell's pixels.

    ``(xc, yc, x0, x1, y0, y1, mu20, mu02, mu11, mean_c)``: one pass for the means and
    one for the moments (instead of ten numpy reductions of a few hundred pixels).
    ``yy``, ``xx``: the pixels' rows and columns (int64, at least one pixel).
    """
    cdef Py_ssize_t n = yy.shape[0], k
    if n == 0 or xx.shape[0] != n:
        raise ValueError("_moments needs at least one pixel, as many rows as columns")
    cdef int64_t sx = 0, sy = 0, x, y, x0, x1, y0, y1
    cdef double sc = 0.0, xc, yc, m20 = 0.0, m02 = 0.0, m11 = 0.0, dx, dy
    with nogil:
        x0, x1, y0, y1 = xx[0], xx[0], yy[0], yy[0]
        for k in range(n):
            x, y = xx[k], yy[k]
            sx += x
            sy += y
            sc += signed_[y, x]
            x0 = x if x < x0 else x0
            x1 = x if x > x1 else x1
            y0 = y if y < y0 else y0
            y1 = y if y > y1 else y1
        xc, yc = (<double>sx) / n, (<double>sy) / n
        for k in range(n):
            dx, dy = xx[k] - xc, yy[k] - yc
            m20 += dx * dx
            m02 += dy * dy
            m11 += dx * dy
    return xc, yc, x0, x1, y0, y1, m20 / n, m02 / n, m11 / n, sc / n


def _mirror_asymmetry(const float[:, :] signed_, own, const int64_t[:] yy, const int64_t[:] xx,
                      const double[:] mrows):
    """``sum|c - c'| / sum(c + c')`` over a cell's pixels, c' its contrast at the mirror row.

    ``c = max(signed, 0)`` on the cell's pixels (rows ``yy``, columns ``xx`` of the box),
    ``c'`` that of the cell (0 off its mask) at rows ``mrows``, same columns, read
    bilinearly (0 beyond the box's rows); pixels whose mirror (nearest pixel) is off the
    mask add their whole ``c``.  The values of ``map_coordinates`` (order 1 and 0,
    mode "constant") in one loop, summed in double precision.
    """
    cdef const unsigned char[:, :] ov = np.asarray(own, dtype=np.bool_).view(np.uint8)
    cdef Py_ssize_t rows = signed_.shape[0], k, c, r0, r1
    cdef double num = 0.0, den = 0.0, cv, r, cm, f, v0, v1
    cdef bint inside
    with nogil:
        for k in range(yy.shape[0]):
            c = xx[k]
            cv = _pymax(<double>signed_[yy[k], c], 0.0)
            r = mrows[k]
            cm = 0.0
            inside = False
            if 0.0 <= r <= rows - 1.0:
                r0 = _imin(<Py_ssize_t>r, rows - 1)
                r1 = _imin(r0 + 1, rows - 1)
                f = r - r0
                v0 = _pymax(<double>signed_[r0, c], 0.0) if ov[r0, c] else 0.0
                v1 = _pymax(<double>signed_[r1, c], 0.0) if ov[r1, c] else 0.0
                cm = (1.0 - f) * v0 + f * v1
                inside = ov[<Py_ssize_t>floor(r + 0.5), c] != 0
            den += cv + cm
            num += fabs(cv - cm) if inside else cv
    return _pymin(num / den, 1.0) if den > 0 else 0.0


def _bilinear2(const double[:, :] a, const double[:, :] b, double py, double px):
    """``a`` and ``b`` (same shape) at (py, px) by bilinear interpolation, clamped to
    the array (mode "nearest"); (py, px) finite."""
    cdef Py_ssize_t h = a.shape[0], w = a.shape[1], i, j, i1, j1
    cdef double fy, fx, va, vb
    py, px = _pymin(_pymax(py, 0.0), h - 1.0), _pymin(_pymax(px, 0.0), w - 1.0)
    i = _imin(<Py_ssize_t>py, h - 2) if h > 1 else 0
    j = _imin(<Py_ssize_t>px, w - 2) if w > 1 else 0
    fy, fx = py - i, px - j
    i1, j1 = _imin(i + 1, h - 1), _imin(j + 1, w - 1)
    va = (1 - fy) * ((1 - fx) * a[i, j] + fx * a[i, j1]) + fy * ((1 - fx) * a[i1, j] + fx * a[i1, j1])
    vb = (1 - fy) * ((1 - fx) * b[i, j] + fx * b[i, j1]) + fy * ((1 - fx) * b[i1, j] + fx * b[i1, j1])
    return va, vb


def _cusp_model(const double[:] u, const double[:] fine, double c0, double a, double b, double k,
                const double[:] w):
    """``np.interp(u, fine, gaussian_filter1d(f, sigma, mode="nearest"))`` of the cusp
    ``f = c0 - a sqrt(max(k - fine, 0)) - b max(fine - k, 0)``, with the filter's
    weights ``w``: scipy's correlation for a symmetric kernel (the centre times its
    weight, then each pair of samples summed and times its weight, outermost last)
    and numpy's interpolation, operation for operation.  The model is evaluated some
    fifty times per fit, and numpy's and scipy's per-call costs were most of it.
    ``fine``: increasing, not empty."""
    cdef Py_ssize_t n = fine.shape[0], r = (w.shape[0] - 1) // 2, i, d, q, lo, hi, m
    if n == 0:
        raise ValueError("_cusp_model needs a fine grid")
    g_a = np.empty(n + 2 * r)  # the cusp, extended by its edge values (mode "nearest")
    sm_a = np.empty(n)
    out_a = np.empty(u.shape[0])
    cdef double[::1] g = g_a, sm = sm_a, out = out_a
    cdef double wd, v, slope, res
    with nogil:
        for i in range(n):
            g[r + i] = c0 - a * sqrt(_pymax(k - fine[i], 0.0)) - b * _pymax(fine[i] - k, 0.0)
        for i in range(r):
            g[i] = g[r]
            g[n + r + i] = g[n + r - 1]
        for i in range(n):
            sm[i] = g[i + r] * w[r]
        for d in range(r, 0, -1):
            wd = w[r + d]
            for i in range(n):
                sm[i] += (g[i + r - d] + g[i + r + d]) * wd
        for q in range(u.shape[0]):
            v = u[q]
            if v < fine[0]:
                out[q] = sm[0]
                continue
            if v >= fine[n - 1]:
                out[q] = sm[n - 1]
                continue
            lo, hi = 0, n - 1
            while hi - lo > 1:
                m = (lo + hi) // 2
                if fine[m] <= v:
                    lo = m
                else:
                    hi = m
            if fine[lo] == v:
                out[q] = sm[lo]
                continue
            slope = (sm[lo + 1] - sm[lo]) / (fine[lo + 1] - fine[lo])
            res = slope * (v - fine[lo]) + sm[lo]
            if isnan(res):
                res = slope * (v - fine[lo + 1]) + sm[lo + 1]
                if isnan(res) and sm[lo] == sm[lo + 1]:
                    res = sm[lo]
            out[q] = res
    return out_a
