# cython: language_level=3
"""The per-pixel kernels of a frame's candidates (:mod:`ptv.detect._candidates`):
the filtered frame less its box mean, the polarity's excess and the local extrema's
test, compiled at install time (issue 14: the first run must not compile them).  The
former numba kernels, line for line: float32 arithmetic where numba's was float32 (C
``float``), double where it was double; the loops without the GIL.
"""

from libc.stdint cimport int32_t, int64_t

import numpy as np

ctypedef fused flt_t:
    float
    double


cdef void _minus_mean_k(const float[:, :] g, const int32_t[:, :] total, double scale,
                        float[:, :] out) noexcept nogil:
    cdef Py_ssize_t i, j
    for i in range(g.shape[0]):
        for j in range(g.shape[1]):
            out[i, j] = g[i, j] - <float>(<double>total[i, j] * scale)


def _minus_mean(const float[:, :] g, const int32_t[:, :] total, double scale, float[:, :] out):
    """``out = g - float32(total * scale)`` (the scaling in double, as OpenCV's box mean)."""
    with nogil:
        _minus_mean_k(g, total, scale, out)


cdef void _excess_k(const flt_t[:, :] z, const unsigned char[:, :] mask, bint use_mask, double level,
                    double* pos_out, double* neg_out) noexcept nogil:
    cdef Py_ssize_t i, j
    cdef double pos = 0.0, neg = 0.0, v
    for i in range(z.shape[0]):
        for j in range(z.shape[1]):
            if use_mask and not mask[i, j]:
                continue
            v = <double>z[i, j]
            if v > level:
                pos += v - level
            elif v < -level:
                neg += -v - level
    pos_out[0] = pos
    neg_out[0] = neg


def _excess_fused(const flt_t[:, :] z, const unsigned char[:, :] mask, double level):
    cdef double pos, neg
    cdef bint use_mask = mask.shape[0] > 0
    with nogil:
        _excess_k(z, mask, use_mask, level, &pos, &neg)
    return pos, neg


def _excess(z, mask, double level):
    """``sum(max(z - level, 0))`` and ``sum(max(-z - level, 0))`` over ``mask`` (empty: all).

    One compiled pass (two OpenCV thresholds, a masking and two sums cost 5-10 % of a
    frame's detection).
    """
    z = np.asarray(z)
    if z.dtype != np.float32:
        z = z.astype(np.float64)
    return _excess_fused(z, np.asarray(mask).view(np.uint8), level)


cdef void _is_extremum_k(const flt_t[:, :] f, double sign, const int32_t[:, :] pts, const int64_t[:] dy,
                         const int64_t[:] dx, unsigned char[::1] out) noexcept nogil:
    cdef Py_ssize_t h = f.shape[0], w = f.shape[1], n, o
    cdef int64_t i, j, ii, jj
    cdef bint neg = sign < 0, peak
    cdef flt_t v, q
    for n in range(pts.shape[0]):
        j = pts[n, 0]
        i = pts[n, 1]
        v = -f[i, j] if neg else f[i, j]
        peak = True
        for o in range(dy.shape[0]):
            ii = i + dy[o]
            jj = j + dx[o]
            if ii < 0 or ii >= h or jj < 0 or jj >= w:
                continue
            q = -f[ii, jj] if neg else f[ii, jj]
            if q > v:
                peak = False
                break
        out[n] = peak


def _is_extremum_fused(const flt_t[:, :] f, double sign, const int32_t[:, :] pts, const int64_t[:] dy,
                       const int64_t[:] dx):
    out = np.empty(pts.shape[0], np.bool_)
    cdef unsigned char[::1] o = out.view(np.uint8)
    with nogil:
        _is_extremum_k(f, sign, pts, dy, dx, o)
    return out


def _is_extremum(f, double sign, pts, dy, dx):
    """For each (x, y) of ``pts``: no pixel at the offsets (within the image) has a
    larger ``sign * f``."""
    f = np.asarray(f)
    if f.dtype != np.float32:
        f = f.astype(np.float64)
    return _is_extremum_fused(f, sign, np.asarray(pts, np.int32), np.asarray(dy, np.int64), np.asarray(dx, np.int64))
