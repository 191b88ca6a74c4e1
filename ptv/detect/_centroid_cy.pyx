# cython: language_level=3
"""The weighted centroid and the shape moments of stacked spot windows
(:mod:`ptv.detect._centroid`), compiled at install time (issue 14: the first run must not
compile them).  The former numba kernels, line for line (the same double operations in
the same order, Python's ``min``/``max``, libm's exp and sqrt); the loops without the GIL.
"""

from libc.math cimport exp, fabs, isfinite, sqrt, NAN
from libc.stdlib cimport malloc, free

from ptv.detect._spot_model cimport erf_parts

import numpy as np

cdef double _EPS = 1e-6


cdef inline double _max(double a, double b) noexcept nogil:
    return b if b > a else a  # Python's max(a, b)


cdef inline double _min(double a, double b) noexcept nogil:
    return b if b < a else a  # Python's min(a, b)


cdef void _centroid_k(const double[:, :, ::1] win, const double[:, :, ::1] wt, double[::1] x, double[::1] y,
                      const double[::1] s, double sign, double gain, double offset, double read_var, Py_ssize_t n_iter,
                      double[::1] out_A, double[::1] out_b, double[:, ::1] sd, unsigned char[::1] ok,
                      double* work) noexcept nogil:
    cdef Py_ssize_t n = win.shape[0], w = win.shape[1]
    cdef Py_ssize_t r = (w - 1) // 2
    cdef double* u = work
    cdef double* gx = u + w
    cdef double* gy = gx + w
    cdef double* ex = gy + w
    cdef double* ey = ex + w
    cdef double* d1 = ey + w
    cdef double* d2 = d1 + w
    cdef double* I = d2 + w
    cdef Py_ssize_t i, a, c, k, it, axis
    cdef double acc, nring, b, inv2s2, S, mx, my, v, num, den, e, A, dlt, gb, tot, d, g, mu, m, var, q
    cdef bint good, edge
    for k in range(w):
        u[k] = <double>(k - r)
    for i in range(n):
        # background: mean of the valid pixels on the outer ring
        acc = 0.0
        nring = 0.0
        for a in range(w):
            for c in range(w):
                if (a == 0 or a == w - 1 or c == 0 or c == w - 1) and wt[i, a, c] > 0:
                    acc += win[i, a, c]
                    nring += 1.0
        nring = _max(nring, 1.0)
        b = acc / nring
        for a in range(w):
            for c in range(w):
                I[a * w + c] = (win[i, a, c] - b) * wt[i, a, c]
        inv2s2 = 0.5 / (s[i] * s[i])
        S = 0.0
        for it in range(n_iter + 1):
            for k in range(w):
                q = u[k] - x[i]
                gx[k] = exp(-(q * q) * inv2s2)  # numba's x ** 2: x * x
                q = u[k] - y[i]
                gy[k] = exp(-(q * q) * inv2s2)
            S = 0.0
            mx = 0.0
            my = 0.0
            for a in range(w):
                for c in range(w):
                    v = gy[a] * gx[c] * I[a * w + c]
                    S += v
                    mx += v * (u[c] - x[i])
                    my += v * (u[a] - y[i])
            if S == 0.0 or not isfinite(S):
                break
            if it == n_iter:
                break
            # Newton step of the fixed point: twice the weighted offset (s_w = s)
            x[i] += _min(_max(2.0 * mx / S, -1.0), 1.0)
            y[i] += _min(_max(2.0 * my / S, -1.0), 1.0)
        # amplitude: least squares of the pixel-integrated model at the estimate
        erf_parts(u, w, x[i], s[i], ex, d1, d2)
        erf_parts(u, w, y[i], s[i], ey, d1, d2)
        num = 0.0
        den = 0.0
        for a in range(w):
            for c in range(w):
                e = ey[a] * ex[c]
                num += e * I[a * w + c]
                den += e * e * wt[i, a, c]
        A = num / _max(den, _EPS)
        out_A[i] = A
        out_b[i] = b
        # delta method (see _centroid.py)
        good = S != 0.0 and isfinite(S)
        for axis in range(2):
            if not good:
                sd[i, axis] = NAN
                continue
            dlt = 0.0
            for a in range(w):
                for c in range(w):
                    d = (u[c] - x[i]) if axis == 0 else (u[a] - y[i])
                    dlt += gy[a] * gx[c] * I[a * w + c] * d
            dlt /= S
            gb = 0.0
            for a in range(w):
                for c in range(w):
                    d = (u[c] - x[i]) if axis == 0 else (u[a] - y[i])
                    gb -= gy[a] * gx[c] * wt[i, a, c] * (d - dlt)
            gb /= S * nring
            tot = 0.0
            for a in range(w):
                for c in range(w):
                    if wt[i, a, c] == 0.0:
                        continue
                    d = (u[c] - x[i]) if axis == 0 else (u[a] - y[i])
                    g = gy[a] * gx[c] * (d - dlt) / S
                    edge = a == 0 or a == w - 1 or c == 0 or c == w - 1
                    if edge:
                        g += gb
                    mu = b + A * ey[a] * ex[c]
                    m = _max(mu - offset, _EPS)
                    var = gain * m + read_var
                    tot += g * g * var
            sd[i, axis] = 2.0 * sqrt(tot)
        ok[i] = (good and isfinite(x[i]) and isfinite(y[i]) and sign * A > 0
                 and fabs(x[i]) <= r and fabs(y[i]) <= r
                 and isfinite(sd[i, 0]) and isfinite(sd[i, 1]))


def _centroid_kernel(const double[:, :, ::1] win, const double[:, :, ::1] wt, double[::1] x, double[::1] y,
                     const double[::1] s, double sign, double gain, double offset, double read_var,
                     Py_ssize_t n_iter, double[::1] out_A, double[::1] out_b, double[:, ::1] sd, ok):
    """The Gaussian-weighted centroid of each window (see
    :func:`ptv.detect._centroid.fit_centroid`), in place: ``x, y, out_A, out_b, sd, ok``."""
    cdef Py_ssize_t w = win.shape[1]
    cdef unsigned char[::1] okv = ok.view(np.uint8)
    cdef double* work = <double*>malloc((7 * w + w * w + 1) * sizeof(double))
    if work == NULL:
        raise MemoryError()
    try:
        with nogil:
            _centroid_k(win, wt, x, y, s, sign, gain, offset, read_var, n_iter, out_A, out_b, sd, okv, work)
    finally:
        free(work)


cdef void _moments_k(const double[:, :, ::1] win, const double[:, :, ::1] wt, const double[::1] x,
                     const double[::1] y, const double[::1] b, double sign, double radius, double[::1] size,
                     double[::1] ecc) noexcept nogil:
    cdef Py_ssize_t n = win.shape[0], w = win.shape[1]
    cdef Py_ssize_t r = (w - 1) // 2
    cdef double rr = radius * radius
    cdef Py_ssize_t i, a, c
    cdef double m, m2, mc, ms, dy, dx, d2, v
    for i in range(n):
        m = 0.0
        m2 = 0.0
        mc = 0.0
        ms = 0.0
        for a in range(w):
            dy = <double>(a - r) - y[i]
            for c in range(w):
                if wt[i, a, c] == 0.0:
                    continue
                dx = <double>(c - r) - x[i]
                d2 = dx * dx + dy * dy
                if d2 > rr:
                    continue
                v = sign * (win[i, a, c] - b[i])
                if v <= 0.0:
                    continue
                m += v
                m2 += v * d2
                if d2 > 0.0:
                    mc += v * (dx * dx - dy * dy) / d2
                    ms += v * 2.0 * dx * dy / d2
        if m > 0.0:
            size[i] = sqrt(m2 / m)
            ecc[i] = sqrt(mc * mc + ms * ms) / m
        else:
            size[i] = NAN
            ecc[i] = NAN


def _moments_kernel(const double[:, :, ::1] win, const double[:, :, ::1] wt, const double[::1] x,
                    const double[::1] y, const double[::1] b, double sign, double radius, double[::1] size,
                    double[::1] ecc):
    """trackpy-style ``size`` and ``ecc`` of each window (see
    :func:`ptv.detect._centroid.shape_moments`), into ``size, ecc``."""
    with nogil:
        _moments_k(win, wt, x, y, b, sign, radius, size, ecc)
