# cython: language_level=3
"""The windows and starts of the fits and the neighbour pairs' sweep
(:mod:`ptv.detect._refine`), compiled at install time (issue 14: the first run must not
compile them).  The former numba kernels, line for line (the same double operations in
the same order, Python's ``min``/``max``); the loops without the GIL.

Images: 8- and 16-bit integers, int16, float32 and float64 (another dtype is converted to
float64 first: ``float(v)`` of any of them is that double); the filtered frame float32 or
float64.
"""

from libc.math cimport fabs, INFINITY
from libc.stdint cimport int64_t

import numpy as np

ctypedef fused img_t:
    unsigned char
    unsigned short
    short
    float
    double

ctypedef fused flt_t:
    float
    double

_IMAGES = (np.dtype(np.uint8), np.dtype(np.uint16), np.dtype(np.int16), np.dtype(np.float32), np.dtype(np.float64))


cdef inline double _vertex(flt_t fm, flt_t f0, flt_t fp) noexcept nogil:
    # the values in the filtered frame's precision, as numba's ``float()`` of a float32
    # left them: ``fm - fp`` a float32 difference there, the rest in double
    cdef double den = fm - 2.0 * f0 + fp
    cdef double off = 0.5 * (fm - fp) / den if den != 0.0 else 0.0
    off = -0.5 if -0.5 > off else off  # Python's max(off, -0.5)
    return 0.5 if 0.5 < off else off  # min(., 0.5)


cdef inline Py_ssize_t _clip(Py_ssize_t v, Py_ssize_t lo, Py_ssize_t hi) noexcept nogil:
    v = lo if lo > v else v
    return hi if hi < v else v


cdef void _start_k(const img_t[:, :, :] image, const flt_t[:, :, :] f, const int64_t[::1] fi,
                   const int64_t[::1] cy, const int64_t[::1] cx, Py_ssize_t r, double saturation, double sign,
                   double[:, :, ::1] win, double[:, :, ::1] wt, double[::1] x0, double[::1] y0, double[::1] A0,
                   double[::1] b0) noexcept nogil:
    cdef Py_ssize_t h = image.shape[1], w_img = image.shape[2], w = 2 * r + 1
    cdef Py_ssize_t i, a, c, row, col, rc, yc, xc, t
    cdef double ring_sum, ring_n, v, b, amp
    cdef flt_t f0
    cdef bint inside
    for i in range(cy.shape[0]):
        yc = cy[i]
        xc = cx[i]
        t = fi[i]
        ring_sum = 0.0
        ring_n = 0.0
        for a in range(w):
            row = yc - r + a
            rc = _clip(row, 0, h - 1)
            for c in range(w):
                col = xc - r + c
                v = <double>image[t, rc, _clip(col, 0, w_img - 1)]
                win[i, a, c] = v
                inside = 0 <= row < h and 0 <= col < w_img and v < saturation
                wt[i, a, c] = 1.0 if inside else 0.0
                if inside and (a == 0 or a == w - 1 or c == 0 or c == w - 1):
                    ring_sum += v
                    ring_n += 1.0
        b = ring_sum / (1.0 if 1.0 > ring_n else ring_n)
        amp = 0.0
        for a in range(w):
            for c in range(w):
                amp += (win[i, a, c] - b) * wt[i, a, c]
        b0[i] = b
        A0[i] = amp if sign * amp > 0 else sign * 1e-3 * (fabs(b) + 1.0)
        # parabola through the filtered image at the peak and its two neighbours
        f0 = f[t, yc, xc]
        x0[i] = _vertex(f[t, yc, _clip(xc - 1, 0, xc)], f0, f[t, yc, _clip(xc + 1, xc + 1, w_img - 1)])
        y0[i] = _vertex(f[t, _clip(yc - 1, 0, yc), xc], f0, f[t, _clip(yc + 1, yc + 1, h - 1), xc])


def _start_fused(const img_t[:, :, :] image, const flt_t[:, :, :] f, const int64_t[::1] fi, const int64_t[::1] cy,
                 const int64_t[::1] cx, Py_ssize_t r, double saturation, double sign, double[:, :, ::1] win,
                 double[:, :, ::1] wt, double[::1] x0, double[::1] y0, double[::1] A0, double[::1] b0):
    with nogil:
        _start_k(image, f, fi, cy, cx, r, saturation, sign, win, wt, x0, y0, A0, b0)


def _start_kernel(image, f, fi, cy, cx, Py_ssize_t r, double saturation, double sign, win, wt, x0, y0, A0, b0):
    """``image, f`` (T, M, N): candidate ``i`` lies in frame ``fi[i]``; its window of
    half-width ``r`` into ``win, wt`` and the fit's start into ``x0, y0, A0, b0`` (see
    :func:`ptv.detect._refine.windows_and_start`)."""
    image = np.asarray(image)
    if image.dtype not in _IMAGES:
        image = image.astype(np.float64)  # float(v) of an int32, int64, ...: the same double
    f = np.asarray(f)
    if f.dtype != np.float32:
        f = f.astype(np.float64)
    _start_fused(image, f, fi, cy, cx, r, saturation, sign, win, wt, x0, y0, A0, b0)


cdef Py_ssize_t _segment_close_k(const double[::1] x, const double[::1] y, const int64_t[::1] seg,
                                 const unsigned char[::1] skip, const int64_t[::1] order, double dmax, bint both,
                                 int64_t[:, ::1] out) noexcept nogil:
    cdef double d2max = dmax * dmax, dx, dy
    cdef Py_ssize_t m = 0, g, pi, pj
    cdef int64_t i, j, lo, hi
    for g in range(seg.shape[0] - 1):
        if skip[g]:
            continue
        for pi in range(seg[g], seg[g + 1]):
            i = order[pi]
            for pj in range(pi + 1, seg[g + 1]):
                j = order[pj]
                dx = x[j] - x[i]
                if dx > dmax:
                    break
                dy = y[i] - y[j]
                if dx * dx + dy * dy <= d2max:
                    lo = i if i < j else j
                    hi = j if i < j else i
                    out[m, 0] = lo
                    out[m, 1] = hi
                    m += 1
                    if both:
                        out[m, 0] = hi
                        out[m, 1] = lo
                        m += 1
    return m


def _segment_close_kernel(const double[::1] x, const double[::1] y, const int64_t[::1] seg, skip,
                          const int64_t[::1] order, double dmax, bint both, int64_t[:, ::1] out):
    """Pairs within ``dmax`` by a sweep along ``x``: ``order`` lists each segment's points
    by increasing ``x``, and a point is compared only with those after it until their
    ``x`` is ``dmax`` beyond its own.  Rows ``(min, max)`` (and ``(max, min)`` with
    ``both``) into ``out``, unsorted; returns their number."""
    cdef const unsigned char[::1] sk = np.ascontiguousarray(skip).view(np.uint8)
    cdef Py_ssize_t m
    with nogil:
        m = _segment_close_k(x, y, seg, sk, order, dmax, both, out)
    return m
