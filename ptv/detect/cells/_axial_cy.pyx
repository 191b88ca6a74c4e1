# cython: language_level=3
"""The axial measurement of a cell, compiled at install time (issue 14: the first run
must not compile it): its contrast profile along the channel axis, its outer edges, rim
shifts and strong rim lines.  See :mod:`ptv.detect.cells.axial` for what each step is;
these are the former numba kernels, line for line, in double precision (IEEE: no
fast-math, no contraction into FMA).

Python's min and max are spelled out (``_pymax``, ``_pymin``: they keep the first
argument on ties, -0.0 included, as numba's and Python's do).
"""

from libc.math cimport NAN, INFINITY, floor, log, fabs

import numpy as np

ctypedef fused image_t:
    float
    double


cdef inline double _pymax(double a, double b) noexcept nogil:
    return b if b > a else a


cdef inline double _pymin(double a, double b) noexcept nogil:
    return b if b < a else a


cdef inline Py_ssize_t _imax(Py_ssize_t a, Py_ssize_t b) noexcept nogil:
    return b if b > a else a


cdef inline Py_ssize_t _imin(Py_ssize_t a, Py_ssize_t b) noexcept nogil:
    return b if b < a else a


cdef Py_ssize_t _peaks_into(const double[:] x, double hmin, double pmin, Py_ssize_t distance,
                            Py_ssize_t[::1] cand, Py_ssize_t[::1] order, unsigned char[::1] keep) noexcept nogil:
    """The peaks of ``x`` (scipy's find_peaks, see :func:`_find_peaks`) into ``cand[:c]``;
    returns c.  ``cand``, ``order``, ``keep``: work arrays of ``x.size`` (at least 1)."""
    cdef Py_ssize_t n = x.shape[0], m = 0, i = 1, ahead, k, j, q, r, a, p, c
    cdef double h, left, right
    while i < n - 1:
        if x[i - 1] < x[i]:
            ahead = i + 1
            while ahead < n - 1 and x[ahead] == x[i]:
                ahead += 1
            if x[ahead] < x[i]:
                cand[m] = (i + ahead - 1) // 2
                m += 1
                i = ahead
        i += 1
    # the height: in place (k <= j)
    k = 0
    for j in range(m):
        if x[cand[j]] >= hmin:
            cand[k] = cand[j]
            k += 1
    for j in range(k):
        keep[j] = 1
    # the peaks by height, stable (insertion sort of a few dozen peaks)
    for q in range(k):
        order[q] = q
    for q in range(1, k):
        j = order[q]
        h = x[cand[j]]
        r = q - 1
        while r >= 0 and x[cand[order[r]]] > h:
            order[r + 1] = order[r]
            r -= 1
        order[r + 1] = j
    for q in range(k - 1, -1, -1):
        j = order[q]
        if not keep[j]:
            continue
        a = j - 1
        while a >= 0 and cand[j] - cand[a] < distance:
            keep[a] = 0
            a -= 1
        a = j + 1
        while a < k and cand[a] - cand[j] < distance:
            keep[a] = 0
            a += 1
    c = 0
    for j in range(k):
        if not keep[j]:
            continue
        p = cand[j]
        left = x[p]
        i = p
        while i >= 0 and x[i] <= x[p]:
            if x[i] < left:
                left = x[i]
            i -= 1
        right = x[p]
        i = p
        while i < n and x[i] <= x[p]:
            if x[i] < right:
                right = x[i]
            i += 1
        if x[p] - _pymax(left, right) >= pmin:
            cand[c] = p  # c <= j: cand[j'] for j' > j is still unread
            c += 1
    return c


def _find_peaks(x, double hmin, double pmin, Py_ssize_t distance):
    """``scipy.signal.find_peaks(x, height=hmin, prominence=pmin, distance=distance)[0]``.

    The same steps as scipy (local maxima, flat tops at their middle; then the height,
    the distance by priority of height, and the prominence over the whole signal):
    scipy's call costs ~0.4 ms, a third of a cell's measurement time.  (Only two peaks
    of exactly equal height closer than ``distance`` may be resolved the other way:
    scipy's sort of more than 16 peaks is not stable.)  Returns int64 indices.
    """
    cdef const double[:] xv = np.asarray(x, dtype=np.float64)
    cdef Py_ssize_t n = xv.shape[0], c
    cand = np.empty(max(n, 1), np.intp)
    order = np.empty(max(n, 1), np.intp)
    keep = np.empty(max(n, 1), np.uint8)
    cdef Py_ssize_t[::1] cv = cand, ov = order
    cdef unsigned char[::1] kv = keep
    with nogil:
        c = _peaks_into(xv, hmin, pmin, distance, cv, ov, kv)
    return cand[:c].astype(np.int64)


cdef void _band_into(const image_t[:, :] image, const double[:] line, const double[:] xs, Py_ssize_t half,
                     double[::1] out) noexcept nogil:
    cdef Py_ssize_t rows = image.shape[0], cols = image.shape[1], j, o, c0, c1, r0, r1
    cdef double c, fc, acc, r, fr, v
    cdef image_t cast
    for j in range(xs.shape[0]):
        c = _pymin(_pymax(xs[j], 0.0), cols - 1.0)
        c0 = _imin(<Py_ssize_t>c, cols - 1)
        c1 = _imin(c0 + 1, cols - 1)
        fc = c - c0
        acc = 0.0
        for o in range(-half, half + 1):
            r = _pymin(_pymax(line[j] + o, 0.0), rows - 1.0)
            r0 = _imin(<Py_ssize_t>r, rows - 1)
            r1 = _imin(r0 + 1, rows - 1)
            fr = r - r0
            v = ((1.0 - fr) * ((1.0 - fc) * image[r0, c0] + fc * image[r0, c1])
                 + fr * ((1.0 - fc) * image[r1, c0] + fc * image[r1, c1]))
            cast = <image_t>v  # rounded to the image's dtype, as map_coordinates returns it
            acc += cast
        out[j] = acc / (2 * half + 1)


def _band_profile(const image_t[:, :] image, const double[:] line, const double[:] xs, Py_ssize_t half):
    """Mean over the rows ``line + o`` (o = -half..half) of ``image`` along ``xs``.

    Bilinear, clamped at the image's edges: the mean of
    ``map_coordinates(image, [line + o, xs], order=1, mode="nearest")`` over o, each
    value rounded to the image's dtype (float32 or float64) as map_coordinates returns it.
    """
    out = np.zeros(xs.shape[0])
    cdef double[::1] ov = out
    with nogil:
        _band_into(image, line, xs, half, ov)
    return out


cdef inline double _gauss_vertex(const double[::1] p, Py_ssize_t i) noexcept nogil:
    """measure._gauss_vertex."""
    cdef double a, b, c, den
    if i <= 0 or i >= p.shape[0] - 1:
        return <double>i
    a, b, c = p[i - 1], p[i], p[i + 1]
    if a > 0 and b > 0 and c > 0:
        a, b, c = log(a), log(b), log(c)
    den = a - 2 * b + c
    if den >= 0:
        return <double>i
    return i + _pymin(_pymax(0.5 * (a - c) / den, -0.5), 0.5)


cdef double _rim_shift(const double[::1] prof, Py_ssize_t i, Py_ssize_t direction) noexcept nogil:
    """measure._rim_shift (for a finite profile)."""
    cdef Py_ssize_t k = prof.shape[0], m = 0, s, j, q, h, n, it
    cdef double inner[3]
    cdef double t, med, body, rim, level, half, w
    for s in range(3, 6):
        j = i - s * direction
        if 0 <= j < k:
            inner[m] = prof[j]
            m += 1
    if m == 0:
        return 0.0
    for it in range(m - 1):  # sorted(): a stable bubble sort of at most 3 values
        for q in range(m - 1):
            if inner[q] > inner[q + 1]:
                t = inner[q]
                inner[q] = inner[q + 1]
                inner[q + 1] = t
    h = m // 2
    med = inner[h] if m % 2 else 0.5 * (inner[h - 1] + inner[h])
    body = _pymax(med, 0.0)
    rim = prof[i] - 0.5 * body
    if rim <= 0:
        return 0.0
    level = 0.5 * prof[i]
    j = i
    while 0 <= j + direction < k and prof[j + direction] > level:
        j += direction
    n = j + direction
    if not 0 <= n < k or prof[j] == prof[n]:
        return 0.0
    half = (j - i if j >= i else i - j) + (prof[j] - level) / (prof[j] - prof[n])
    w = half / 1.1774
    return body * w * w / rim


cdef void _outer_edge(const double[::1] prof, Py_ssize_t lo, Py_ssize_t hi, Py_ssize_t direction, double noise,
                      double* edge, double* shift) noexcept nogil:
    """measure._outer_edge (for a finite profile): the edge into ``edge``, the rim shift into ``shift``."""
    cdef Py_ssize_t k = prof.shape[0], edge_i, a, b, i, q, n_i, j, n
    cdef double top, inner, level, out_min, y0, y1, frac
    edge_i = hi if direction > 0 else lo
    if direction > 0:
        a, b = _imax(edge_i - 10, lo), _imin(edge_i + 2, k - 1)
    else:
        a, b = _imax(edge_i - 2, 0), _imin(edge_i + 10, hi)
    edge[0] = NAN
    shift[0] = 0.0
    if b < a:
        return
    top = prof[a]
    for i in range(a + 1, b + 1):
        top = _pymax(top, prof[i])
    n_i = b - a + 1
    for q in range(n_i):
        i = b - q if direction > 0 else a + q
        if not (0 < i < k - 1 and prof[i] > prof[i - 1] and prof[i] >= prof[i + 1] and prof[i] >= 0.6 * top):
            continue
        if not (lo < i < hi or a < i < b):
            continue
        inner = prof[i - 4 * direction] if 0 <= i - 4 * direction < k else prof[i]
        if prof[i] - inner > 2.0 * noise:
            edge[0] = _gauss_vertex(prof, i)
            shift[0] = direction * _rim_shift(prof, i, direction)
            return
        break
    if direction > 0:
        a = _imax(edge_i - 5, lo)
    else:
        b = _imin(edge_i + 5, hi)
    i = a
    for j in range(a + 1, b + 1):  # np.argmax: the first of equal maxima
        if prof[j] > prof[i]:
            i = j
    level = 0.5 * prof[i]
    # a bright halo outside (a phase-like look): the edge is halfway from the body to it
    out_min = 0.0
    for q in range(1, 5):
        if 0 <= edge_i + direction * q < k:
            out_min = _pymin(out_min, prof[edge_i + direction * q])
    if out_min < -0.25 * prof[i]:
        level = 0.5 * (prof[i] + out_min)
    j = i
    while 0 <= j + direction < k and prof[j + direction] > level:
        j += direction
    n = j + direction
    if not 0 <= n < k:
        return
    y0, y1 = prof[j], prof[n]
    frac = (y0 - level) / (y0 - y1) if y0 != y1 else 0.5
    edge[0] = j + direction * frac


def _axis_edges(prof, image, own, Py_ssize_t c0, line, xs, Py_ssize_t half, double noise, double mean_c,
                double clip0, double clip1):
    """The axial profile of a cell and its edges (:func:`_measure`'s middle part).

    ``own``: the cell's mask over all rows and the columns from ``c0``; ``line``: the
    axis row at the columns ``xs``.  Returns ``(prof, wide, lo, hi, e_hi, s_hi, e_lo,
    s_lo, rims)``: the profiles over ``2 half + 1`` and ``6 half + 1`` rows (zeroed
    beyond 3 px outside the mask on the line and outside ``clip0..clip1``), the first
    and last index of the mask on the line (-1, -1 when the cell does not cross it:
    then the rest is NaN, zero and empty), the outer edges with their rim shifts
    (indices into the profile; :func:`_outer_edge`) and the strong rim lines (columns).
    ``prof``: ``_band_profile(image, line, xs, half)`` (``image``: the signed contrast), finite (float64, contiguous:
    zeroed here in place).
    """
    cdef double[::1] pv = prof
    cdef const unsigned char[:, :] ov = np.asarray(own, dtype=np.bool_).view(np.uint8)
    cdef const double[:] lv = line
    cdef const double[:] xv = xs
    cdef Py_ssize_t k = xv.shape[0], rows = ov.shape[0], w = ov.shape[1], lo = -1, hi = -1, j, m, off, nseg, npk, q
    cdef double pmax = -INFINITY, r, c, e_hi, s_hi, e_lo, s_lo, top
    with nogil:
        # the mask's extent on the line itself: own at the nearest pixel (map_coordinates,
        # order 0, mode "constant": 0 outside [0, n - 1])
        for j in range(k):
            r = lv[j]
            c = xv[j] - c0
            if 0.0 <= r <= rows - 1.0 and 0.0 <= c <= w - 1.0:
                if ov[<Py_ssize_t>floor(r + 0.5), <Py_ssize_t>floor(c + 0.5)]:
                    if lo < 0:
                        lo = j
                        pmax = pv[j]
                    else:
                        pmax = _pymax(pmax, pv[j])
                    hi = j
        if lo >= 0 and pmax < _pymax(5.0 * noise, 0.5 * mean_c):
            # only the blurred halo of the outline reaches the axis: the cell does not cross it
            lo = -1
            hi = -1
    if lo < 0:
        return prof, np.zeros(k), -1, -1, float("nan"), 0.0, float("nan"), 0.0, np.empty(0)
    wide = np.zeros(k)
    cdef double[::1] wv = wide
    cdef Py_ssize_t n_work = max(k, 1)
    cand = np.empty(n_work, np.intp)
    order = np.empty(n_work, np.intp)
    keep = np.empty(n_work, np.uint8)
    rims = np.empty(n_work)
    cdef Py_ssize_t[::1] cv = cand, odv = order
    cdef unsigned char[::1] kv = keep
    cdef double[::1] rv = rims
    cdef const float[:, :] sf
    cdef const double[:, :] sd
    cdef bint is_float = np.asarray(image).dtype == np.float32
    if is_float:
        sf = image
    else:
        sd = image
    with nogil:
        # a bright halo around the cell is in the mask (polarity "both"), not in the cell:
        # the cell ends inside the innermost halo sample among the outer 8 of the mask
        # (beyond the halo, the smoothing may carry the mask over background samples)
        m = -1
        for j in range(hi, _imax(hi - 8, lo) - 1, -1):
            if pv[j] < -2.0 * noise:
                m = j
        if m > lo:
            hi = m - 1
        m = -1
        for j in range(lo, _imin(lo + 8, hi) + 1):
            if pv[j] < -2.0 * noise:
                m = j
        if 0 <= m < hi:
            lo = m + 1
        while hi > lo and pv[hi] < -2.0 * noise:
            hi -= 1
        while lo < hi and pv[lo] < -2.0 * noise:
            lo += 1
        for j in range(k):
            if not (_imax(lo - 3, 0) <= j < hi + 4 and xv[j] >= clip0 and xv[j] <= clip1):
                pv[j] = 0.0
        _outer_edge(pv, lo, hi, 1, noise, &e_hi, &s_hi)
        _outer_edge(pv, lo, hi, -1, noise, &e_lo, &s_lo)
        # the strong rim lines (measure._rim_peaks)
        npk = 0
        off = _imax(lo - 1, 0)
        nseg = _imin(hi + 2, k) - off
        if nseg >= 3:
            top = pv[off]
            for j in range(off + 1, off + nseg):
                top = _pymax(top, pv[j])
            if not top <= 3 * noise:  # (a NaN noise goes on, as the numba kernel did)
                npk = _peaks_into(pv[off:off + nseg], 0.6 * top, _pymax(0.25 * top, 4 * noise), 3, cv, odv, kv)
                for q in range(npk):
                    rv[q] = _gauss_vertex(pv, off + cv[q]) + xv[0]
        if is_float:
            _band_into(sf, lv, xv, 3 * half, wv)
        else:
            _band_into(sd, lv, xv, 3 * half, wv)
        for j in range(k):
            if not (_imax(lo - 3, 0) <= j < hi + 4 and xv[j] >= clip0 and xv[j] <= clip1):
                wv[j] = 0.0
    return prof, wide, lo, hi, e_hi, s_hi, e_lo, s_lo, rims[:npk].copy()
