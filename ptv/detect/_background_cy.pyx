# cython: language_level=3
"""The per-pixel kernels of the background estimate (:mod:`ptv.detect._background`) and
of the camera's noise (:mod:`ptv.detect._noise`), compiled at install time (issue 14:
the first run must not compile them).  The former numba kernels, line for line: float32
arithmetic where numpy computed in float32 on float32 samples (C ``float``: no promotion
to double), double where it was double; IEEE (no fast-math, no contraction into FMA).

Samples: 8- and 16-bit integers (exact in float32), float32 and float64.
"""

from libc.math cimport fabs, fabsf, NAN
from libc.stdint cimport int32_t, int64_t

import numpy as np

ctypedef fused pix_t:
    unsigned char
    signed char
    unsigned short
    short
    float
    double


cdef inline Py_ssize_t _first_at_least(const pix_t[:, ::1] srt, Py_ssize_t r, float x, bint strict) noexcept nogil:
    """Number of entries of the sorted row ``srt[r]`` below ``x`` (``strict``) or at most ``x``."""
    cdef Py_ssize_t lo = 0, hi = srt.shape[1], mid
    cdef float v
    while lo < hi:
        mid = (lo + hi) // 2
        v = <float>srt[r, mid]
        if v < x or (not strict and v == x):
            lo = mid + 1
        else:
            hi = mid
    return lo


cdef inline float _fmaxf_py(float a, float b) noexcept nogil:
    return b if b > a else a


cdef inline float _kth_deviation(const pix_t[:, ::1] srt, Py_ssize_t r, float m, Py_ssize_t p,
                                 Py_ssize_t t) noexcept nogil:
    """The ``t``-th smallest (1-based) of ``|row - m|``, ``row = srt[r]`` sorted, ``row[p:] >= m > row[:p]``.

    Left list ``A[i] = |row[p - 1 - i] - m|`` and right list ``B[j] = |row[p + j] - m|``
    are both increasing; the t smallest are ``A[:i]`` and ``B[:t - i]`` for the
    smallest ``i`` with ``A[i] >= B[t - i - 1]``.
    """
    cdef Py_ssize_t na = p, nb = srt.shape[1] - p, lo, hi, i, j
    cdef float best
    lo = t - nb if t - nb > 0 else 0
    hi = t if t < na else na
    while lo < hi:
        i = (lo + hi) // 2
        if fabsf(<float>srt[r, p - 1 - i] - m) < fabsf(<float>srt[r, p + t - i - 1] - m):
            lo = i + 1
        else:
            hi = i
    i = lo
    j = t - i
    best = -1.0
    if i > 0:
        best = fabsf(<float>srt[r, p - i] - m)
    if j > 0:
        best = _fmaxf_py(best, fabsf(<float>srt[r, p + j - 1] - m))
    return best


cdef void _sorted_mad_k(const pix_t[:, ::1] srt, const float[:] med, float[::1] out) noexcept nogil:
    cdef Py_ssize_t n = srt.shape[0], k = srt.shape[1], lo_rank = (k - 1) // 2, hi_rank = k // 2, i, p
    cdef float half = 0.5, m, a
    for i in range(n):
        m = med[i]
        p = _first_at_least(srt, i, m, True)  # the first sample >= m
        a = _kth_deviation(srt, i, m, p, lo_rank + 1)
        if lo_rank != hi_rank:
            out[i] = (a + _kth_deviation(srt, i, m, p, hi_rank + 1)) * half
        else:
            out[i] = a


def _sorted_mad_fused(const pix_t[:, ::1] srt, const float[:] med, float[::1] out):
    with nogil:
        _sorted_mad_k(srt, med, out)


def _sorted_mad(srt, med):
    """``np.median(np.abs(srt - med[:, None]), axis=1)`` for rows sorted in increasing order.

    The absolute deviations of a sorted row form two sorted lists, one on each side of
    the median (read outwards), so each middle order statistic is the k-th smallest of
    two sorted lists: a binary search, O(log k) per row (no partition, no merge);
    float32 arithmetic as numpy's on float32 samples (``srt`` may hold 8- or 16-bit
    integers: exact in float32; ``med`` float32).  Returns float32.
    """
    srt = np.ascontiguousarray(srt)
    out = np.empty(srt.shape[0], np.float32)
    _sorted_mad_fused(srt, med, out)
    return out


cdef void _window_median_k(const pix_t[:, ::1] srt, const float[:] sig, Py_ssize_t top_rank,
                           float[::1] out) noexcept nogil:
    cdef Py_ssize_t n = srt.shape[0], k = srt.shape[1], i, j0, j1, cnt, ia, ib
    cdef float four = 4.0, half = 0.5, top, a, b
    for i in range(n):
        top = <float>srt[i, top_rank]
        j0 = _first_at_least(srt, i, top - four * sig[i], True)
        j1 = _first_at_least(srt, i, top + four * sig[i], False)
        cnt = j1 - j0 if j1 - j0 > 1 else 1
        ia = j0 + (cnt - 1) // 2
        ib = j0 + cnt // 2
        a = <float>srt[i, ia if ia < k - 1 else k - 1]
        b = <float>srt[i, ib if ib < k - 1 else k - 1]
        out[i] = half * (a + b)


def _window_median_fused(const pix_t[:, ::1] srt, const float[:] sig, Py_ssize_t top_rank, float[::1] out):
    with nogil:
        _window_median_k(srt, sig, top_rank, out)


def _window_median(srt, sig, Py_ssize_t top_rank):
    """Per row: the median of the samples within 4 ``sig`` of the row's ``top_rank``-th.

    ``srt`` sorted rows: the window's ends are two binary searches; float32 arithmetic
    as numpy's on float32 samples (``sig`` float32).  Returns float32.
    """
    srt = np.ascontiguousarray(srt)
    out = np.empty(srt.shape[0], np.float32)
    _window_median_fused(srt, sig, top_rank, out)
    return out


cdef void _count_beyond_k(const pix_t[:, ::1] sample, const float[:] scale, const float[:] med, const float[:] sigma,
                          float k, int64_t[:] n_hi, int64_t[:] n_lo, bint both, int32_t[::1] hi,
                          int32_t[::1] lo) noexcept nogil:
    cdef Py_ssize_t nf = sample.shape[0], npx = sample.shape[1], a, p
    cdef float sc, dev, mk = -k
    for a in range(nf):
        sc = scale[a]
        if both:
            for p in range(npx):
                dev = (<float>sample[a, p] / sc - med[p]) / sigma[p]
                hi[p] += dev > k
                lo[p] += dev < mk
        else:
            for p in range(npx):
                dev = (<float>sample[a, p] / sc - med[p]) / sigma[p]
                hi[p] += dev > k
    for p in range(npx):
        n_hi[p] += hi[p]
        if both:
            n_lo[p] += lo[p]


def _count_beyond_fused(const pix_t[:, ::1] sample, const float[:] scale, const float[:] med, const float[:] sigma,
                        float k, int64_t[:] n_hi, int64_t[:] n_lo, bint both):
    cdef Py_ssize_t npx = sample.shape[1]
    hi_a = np.zeros(npx, np.int32)
    lo_a = np.zeros(npx, np.int32)
    cdef int32_t[::1] hi = hi_a, lo = lo_a
    with nogil:
        _count_beyond_k(sample, scale, med, sigma, k, n_hi, n_lo, both, hi, lo)


def _count_beyond(sample, scale, med, sigma, float k, n_hi, n_lo, bint both):
    """Per pixel: frames whose ``(sample / scale - med) / sigma`` exceeds ``k`` (and, with
    ``both``, is below ``-k``), float32 arithmetic; ``sample`` (frames, pixels); ``scale``,
    ``med``, ``sigma`` float32; the counts added into ``n_hi``, ``n_lo`` (int64, in place;
    ``n_lo`` only read with ``both``)."""
    _count_beyond_fused(np.ascontiguousarray(sample), scale, med, sigma, k, n_hi, n_lo, both)


cdef void _clipped_pass_k(const pix_t[:, ::1] sample, const unsigned char[:, ::1] keep, const double[:] gains,
                          const double[:] centre, const double[:] half, double[:] mean, double[:] msq,
                          double[:] frac, double[::1] s1, double[::1] s2, double[::1] n,
                          double[::1] nk) noexcept nogil:
    cdef Py_ssize_t nf = sample.shape[0], npx = sample.shape[1], t, p
    cdef double g, d, m
    cdef bint k, inside
    for t in range(nf):
        g = 1.0 / gains[t]
        for p in range(npx):
            d = sample[t, p] * g - centre[p]
            k = keep[t, p] != 0
            inside = k & (fabs(d) <= half[p])
            s1[p] += d if inside else 0.0
            s2[p] += d * d if inside else 0.0
            n[p] += 1.0 if inside else 0.0
            nk[p] += 1.0 if k else 0.0
    for p in range(npx):
        m = s1[p] / n[p] if n[p] > 0 else 0.0
        mean[p] = centre[p] + m
        msq[p] = s2[p] / n[p] - m * m if n[p] > 1 else NAN
        frac[p] = n[p] / nk[p] if nk[p] > 0 else 0.0


def _clipped_pass_fused(const pix_t[:, ::1] sample, const unsigned char[:, ::1] keep, const double[:] gains,
                        const double[:] centre, const double[:] half, double[:] mean, double[:] msq,
                        double[:] frac):
    cdef Py_ssize_t npx = sample.shape[1]
    s1_a, s2_a, n_a, nk_a = np.zeros(npx), np.zeros(npx), np.zeros(npx), np.zeros(npx)
    cdef double[::1] s1 = s1_a, s2 = s2_a, n = n_a, nk = nk_a
    with nogil:
        _clipped_pass_k(sample, keep, gains, centre, half, mean, msq, frac, s1, s2, n, nk)


def _clipped_pass(sample, keep, gains, centre, half, mean, msq, frac):
    """Per pixel (column of ``sample``, (T, P)) of ``sample / gain``: the mean, the mean
    square deviation about it and the fraction of the kept samples (``keep`` nonzero:
    no object near the pixel in that frame) within ``half`` of ``centre``; written into
    ``mean``, ``msq``, ``frac`` (float64, in place).  Frames outer, pixels inner.
    ``sample``: 8/16-bit integers, float32 or float64; ``keep`` uint8."""
    _clipped_pass_fused(np.ascontiguousarray(sample), np.ascontiguousarray(keep).view(np.uint8), gains, centre, half,
                        mean, msq, frac)
