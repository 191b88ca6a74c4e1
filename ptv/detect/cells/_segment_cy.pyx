# cython: language_level=3
"""The per-pixel steps of the cell segmentation, compiled at install time (issue 14: the
first run must not compile them): the clipped-pixel count and ratios of the frame's
gain, the flat field, the threshold and the connected components by runs.  See
:mod:`ptv.detect.cells.segment` for what each computes; these are the former numba
kernels, line for line, with numpy's dtypes and roundings (float32 where numpy computed
in float32; IEEE: no fast-math, no contraction into FMA).

Pixel dtypes: 8- and 16-bit unsigned, float32 and float64 as they are; other integer
frames are converted to float64 first (exact: the same float32 values and comparisons).
"""

from libc.math cimport fabs, fabsf
from libc.stdint cimport int64_t, uint64_t

import numpy as np

ctypedef fused raw_t:
    unsigned char
    unsigned short
    float
    double

ctypedef fused bg_t:
    float
    double

ctypedef fused sig_t:
    float
    double

ctypedef fused int_raw_t:
    unsigned char
    unsigned short
    double

_RAW = (np.dtype(np.uint8), np.dtype(np.uint16), np.dtype(np.float32), np.dtype(np.float64))
_INT_RAW = (np.dtype(np.uint8), np.dtype(np.uint16))


def _pixels(raw):
    """``raw`` contiguous, in a dtype the kernels take (another one converted to float64)."""
    raw = np.ascontiguousarray(raw)
    return raw if raw.dtype in _RAW else raw.astype(np.float64)


def _int_pixels(raw):
    raw = np.ascontiguousarray(raw)
    return raw if raw.dtype in _INT_RAW else raw.astype(np.float64)


def _mask_u8(m):
    return np.ascontiguousarray(m).view(np.uint8)


cdef int64_t _clip_count_k(const int_raw_t[:, ::1] raw, const unsigned char[:, ::1] ins, int64_t sat) noexcept nogil:
    cdef Py_ssize_t i, j
    cdef int64_t n = 0
    for i in range(raw.shape[0]):
        for j in range(raw.shape[1]):
            if int_raw_t is double:
                n += ins[i, j] & ((raw[i, j] >= <double>sat) | (raw[i, j] <= 0))
            else:
                n += ins[i, j] & ((<int64_t>raw[i, j] >= sat) | (raw[i, j] <= 0))
    return n


def _clip_count(raw, ins, int64_t sat):
    """Channel pixels (``ins``) of an integer frame at ``sat`` or above, or at 0 or below."""
    cdef const unsigned char[:, ::1] iv = _mask_u8(ins)
    raw = _int_pixels(raw)
    cdef const unsigned char[:, ::1] r8
    cdef const unsigned short[:, ::1] r16
    cdef const double[:, ::1] rd
    cdef int64_t n
    if raw.dtype == np.uint8:
        r8 = raw
        with nogil:
            n = _clip_count_k(r8, iv, sat)
    elif raw.dtype == np.uint16:
        r16 = raw
        with nogil:
            n = _clip_count_k(r16, iv, sat)
    else:
        rd = raw
        with nogil:
            n = _clip_count_k(rd, iv, sat)
    return n


cdef void _ratio_at_k(const raw_t[::1] raw, const int64_t[:] idx, const bg_t[::1] bg_at, bg_t[::1] out) noexcept nogil:
    cdef Py_ssize_t q
    for q in range(idx.shape[0]):
        out[q] = (<float>raw[idx[q]]) / bg_at[q]


def _ratio_at(raw, idx, bg_at):
    """``raw[idx].astype(float32) / bg_at`` (flat ``raw``), in bg_at's dtype."""
    raw = _pixels(raw)
    bg_at = np.ascontiguousarray(bg_at)
    out = np.empty(np.shape(idx)[0], bg_at.dtype)
    _ratio_at_fused(raw, np.asarray(idx, np.int64), bg_at, out)
    return out


def _ratio_at_fused(const raw_t[::1] raw, const int64_t[:] idx, const bg_t[::1] bg_at, bg_t[::1] out):
    with nogil:
        _ratio_at_k(raw, idx, bg_at, out)


cdef Py_ssize_t _clipped_ratio_k(const int_raw_t[:, ::1] raw, const bg_t[:, ::1] bg, const unsigned char[:, ::1] ins,
                                 double sat, bg_t[::1] ratio, Py_ssize_t* m_out) noexcept nogil:
    cdef Py_ssize_t h = raw.shape[0], w = raw.shape[1], i, j, n_clip = 0, m = 0, u = 0
    cdef int_raw_t v
    for i in range(h):
        for j in range(w):
            if not ins[i, j]:
                continue
            v = raw[i, j]
            if v >= sat or v <= 0:
                n_clip += 1
                continue
            if u % 5 == 0:
                ratio[m] = (<float>v) / bg[i, j]
                m += 1
            u += 1
    m_out[0] = m
    return n_clip


def _clipped_ratio(raw, bg, ins, double sat):
    """Clipped channel pixels (``>= sat`` or ``<= 0``) of an integer frame, and
    ``float32(I) / B`` at every 5th usable one (channel, not clipped; raster order)."""
    raw = _int_pixels(raw)
    bg = np.ascontiguousarray(bg)
    h, w = raw.shape
    ratio = np.empty((h * w + 4) // 5, bg.dtype)
    n_clip, m = _clipped_ratio_fused(raw, bg, _mask_u8(ins), sat, ratio)
    return n_clip, ratio[:m]


def _clipped_ratio_fused(const int_raw_t[:, ::1] raw, const bg_t[:, ::1] bg, const unsigned char[:, ::1] ins,
                         double sat, bg_t[::1] ratio):
    cdef Py_ssize_t n_clip, m
    with nogil:
        n_clip = _clipped_ratio_k(raw, bg, ins, sat, ratio, &m)
    return n_clip, m


cdef void _flatfield_k(const raw_t[:, ::1] raw, const bg_t[:, ::1] bg, const sig_t[:, ::1] sig_z, float gain,
                       Py_ssize_t p0, Py_ssize_t p1, int mode, float[:, ::1] contrast, sig_t[:, ::1] z,
                       float[::1] d) noexcept nogil:
    cdef Py_ssize_t rows = raw.shape[0], cols = raw.shape[1], i, j, q
    for i in range(rows):
        for j in range(cols):
            d[j] = bg[i, j] - (<float>raw[i, j]) / gain
        for j in range(cols):
            contrast[i, j] = d[j] / bg[i, j]
        if p0 <= i < p1:
            q = i - p0
            if mode == 0:
                for j in range(cols):
                    z[q, j] = d[j] / sig_z[i, j]
            elif mode == 1:
                for j in range(cols):
                    z[q, j] = -(d[j] / sig_z[i, j])
            else:
                for j in range(cols):
                    if sig_t is float:
                        z[q, j] = fabsf(d[j] / sig_z[i, j])
                    else:
                        z[q, j] = fabs(d[j] / sig_z[i, j])


def _flatfield_fused(const raw_t[:, ::1] raw, const bg_t[:, ::1] bg, const sig_t[:, ::1] sig_z, float gain,
                     Py_ssize_t p0, Py_ssize_t p1, int mode, float[:, ::1] contrast, sig_t[:, ::1] z):
    d = np.empty(raw.shape[1], np.float32)
    cdef float[::1] dv = d
    with nogil:
        _flatfield_k(raw, bg, sig_z, gain, p0, p1, mode, contrast, z, dv)


def _flatfield(raw, bg, sig_z, float gain, Py_ssize_t p0, Py_ssize_t p1, int mode, contrast, z):
    """``contrast = (B - I / g) / B`` over the frame, ``z = (B - I / g) / sigma`` over
    rows p0:p1 (negated for mode 1, "bright"; absolute for mode 2, "both").

    numpy's steps fused: ``f = I.astype(float32); f /= g; d = B - f`` (stored as
    float32), then ``d / B`` (stored as float32) and ``d / sigma`` (in the promotion
    of float32 and sigma's dtype, as ``z``).  ``gain``: a float32 (np.float32);
    ``contrast`` (float32) and ``z`` (sigma's float dtype): contiguous, written in place.
    """
    _flatfield_fused(_pixels(raw), np.ascontiguousarray(bg), np.ascontiguousarray(sig_z), gain, p0, p1, mode,
                     contrast, z)


cdef void _threshold_k(const sig_t[:, ::1] zs, double thr, const unsigned char[:, ::1] inside,
                       unsigned char[:, ::1] out) noexcept nogil:
    cdef Py_ssize_t i, j
    for i in range(zs.shape[0]):
        for j in range(zs.shape[1]):
            out[i, j] = 1 if (zs[i, j] > thr and inside[i, j]) else 0


def _threshold_fused(const sig_t[:, ::1] zs, double thr, const unsigned char[:, ::1] inside, unsigned char[:, ::1] out):
    with nogil:
        _threshold_k(zs, thr, inside, out)


def _threshold(zs, thr, inside, out):
    """``out = (zs > thr) & inside`` as 0/1 (the comparison in the promotion of the two:
    ``thr`` a float32 or a float64, compared in double precision, exactly).  ``out``:
    uint8, contiguous, written in place."""
    _threshold_fused(np.ascontiguousarray(zs), float(thr), _mask_u8(inside), out)


# the connected components by runs

cdef inline int64_t _find(int64_t[::1] parent, int64_t a) noexcept nogil:
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


cdef Py_ssize_t _runs(const unsigned char[:, ::1] mask, const uint64_t[:, :] words, int64_t[::1] row, int64_t[::1] c0,
                      int64_t[::1] c1, bint count_only) noexcept nogil:
    """The horizontal runs of nonzero pixels of an image, in raster order: their rows,
    first and last columns (not written with ``count_only``); returns their number.
    ``words``: the image's rows as uint64 words (8 pixels), to skip empty stretches
    quickly; an empty (0, 0) array when the width is not a multiple of 8."""
    cdef Py_ssize_t h = mask.shape[0], w = mask.shape[1], nw, i, q, j, r = 0
    cdef unsigned char v, prev
    nw = words.shape[1] if words.shape[0] == h else 0
    for i in range(h):
        prev = 0
        if nw:
            for q in range(nw):
                if words[i, q] == 0:
                    if prev and not count_only:
                        c1[r - 1] = 8 * q - 1
                    prev = 0
                    continue
                for j in range(8 * q, 8 * q + 8):
                    v = mask[i, j]
                    if v and not prev:
                        if not count_only:
                            row[r] = i
                            c0[r] = j
                        r += 1
                    elif prev and not v and not count_only:
                        c1[r - 1] = j - 1
                    prev = v
        else:
            for j in range(w):
                v = mask[i, j]
                if v and not prev:
                    if not count_only:
                        row[r] = i
                        c0[r] = j
                    r += 1
                elif prev and not v and not count_only:
                    c1[r - 1] = j - 1
                prev = v
        if prev and not count_only:
            c1[r - 1] = w - 1
    return r


cdef void _join_runs(const int64_t[::1] row, const int64_t[::1] c0, const int64_t[::1] c1, Py_ssize_t n_runs,
                     int64_t[::1] parent) noexcept nogil:
    """Union-find of runs (raster order) into 4-connected components: a run joins each
    run of the row above that shares a column.  Writes each run's root, the first run
    of its component in raster order, into ``parent``."""
    cdef Py_ssize_t k, a = 0, b = 0, e, p, t
    cdef int64_t i, ra, rb
    for k in range(n_runs):
        parent[k] = k
    while b < n_runs:
        i = row[b]
        e = b
        while e < n_runs and row[e] == i:
            e += 1
        while a < b and row[a] < i - 1:
            a += 1
        p = a
        for k in range(b, e):
            while p < b and c1[p] < c0[k]:
                p += 1
            t = p
            while t < b and c0[t] <= c1[k]:
                ra = _find(parent, t)
                rb = _find(parent, k)
                if ra != rb:  # the smaller index is the root: roots are first runs
                    if ra < rb:
                        parent[rb] = ra
                    else:
                        parent[ra] = rb
                t += 1
            if t > p:
                p = t - 1  # the last overlapping run may overlap the next run too
        a = b
        b = e
    for k in range(n_runs):
        parent[k] = _find(parent, k)


def _i64(n):
    return np.empty(max(n, 0), np.int64)


def _big_components(mask, words, double min_area, bint fill):
    """The 4-connected components of a 0/1 image with at least ``min_area`` pixels,
    after filling its holes when ``fill``.

    Returns ``(yy, xx, offsets)``: the pixels of component q are ``yy[offsets[q]:
    offsets[q + 1]]`` (rows) and ``xx[...]`` (columns), in raster order, and the
    components are in raster order of their first pixel: the order and the pixels of
    ``np.nonzero(labels == k)`` over cv2.connectedComponents' labels (connectivity 4)
    sorted by first pixel, which this replaces with no label image.  By runs: the
    horizontal runs of each row, joined (union-find) to the runs of the row above that
    share a column.  The holes (``ndimage.binary_fill_holes``: the background not
    4-connected to the image's border) are the gaps between runs whose background
    component, joined the same way, touches no border; each fills the gap between
    two runs of its row, which then make one run.  ``words``: see :func:`_runs`
    (uint64, the mask's own memory, or an empty (0, 0) array).
    """
    cdef const unsigned char[:, ::1] mv = np.ascontiguousarray(mask).view(np.uint8)
    cdef const uint64_t[:, :] wv = words
    cdef Py_ssize_t h = mv.shape[0], w = mv.shape[1], n, m, q, k, k0, k1, nf, i, n_big, s
    cdef int64_t total, f, j
    cdef int64_t[::1] none = _i64(0)
    with nogil:
        n = _runs(mv, wv, none, none, none, True)
    row_a, c0_a, c1_a = _i64(n), _i64(n), _i64(n)
    cdef int64_t[::1] row = row_a, c0 = c0_a, c1 = c1_a
    cdef int64_t[::1] starts, brow, b0, b1, after, broot, frow, f0, f1
    cdef unsigned char[::1] border
    with nogil:
        _runs(mv, wv, row, c0, c1, False)
    if fill and n:
        starts_a = np.zeros(h + 1, np.int64)  # runs of row i: starts[i]..starts[i + 1]
        starts = starts_a
        with nogil:
            for k in range(n):
                starts[row[k] + 1] += 1
            for i in range(h):
                starts[i + 1] += starts[i]
            m = 0
            for i in range(h):
                k0, k1 = starts[i], starts[i + 1]
                m += 1 if k1 == k0 else (k1 - k0 - 1) + (c0[k0] > 0) + (c1[k1 - 1] < w - 1)
        brow_a, b0_a, b1_a, after_a, broot_a = _i64(m), _i64(m), _i64(m), _i64(n), _i64(m)
        border_a = np.zeros(m, np.uint8)
        frow_a, f0_a, f1_a = _i64(n), _i64(n), _i64(n)
        brow, b0, b1, after, broot, border = brow_a, b0_a, b1_a, after_a, broot_a, border_a
        frow, f0, f1 = frow_a, f0_a, f1_a
        with nogil:
            # the background runs: the gaps of each row (before, between, after its runs)
            for k in range(n):
                after[k] = -1  # the background run right of each run (-1: none)
            q = 0
            for i in range(h):
                k0, k1 = starts[i], starts[i + 1]
                if k1 == k0:
                    brow[q], b0[q], b1[q] = i, 0, w - 1
                    q += 1
                    continue
                if c0[k0] > 0:
                    brow[q], b0[q], b1[q] = i, 0, c0[k0] - 1
                    q += 1
                for k in range(k0, k1):
                    if k + 1 < k1 or c1[k] < w - 1:
                        brow[q], b0[q], b1[q] = i, c1[k] + 1, (c0[k + 1] - 1 if k + 1 < k1 else w - 1)
                        after[k] = q
                        q += 1
            _join_runs(brow, b0, b1, m, broot)
            for q in range(m):
                if brow[q] == 0 or brow[q] == h - 1 or b0[q] == 0 or b1[q] == w - 1:
                    border[broot[q]] = 1
            # the filled runs: a run and the next ones of its row across hole gaps
            nf = 0
            k = 0
            while k < n:
                f = c0[k]
                while after[k] >= 0 and not border[broot[after[k]]]:
                    k += 1  # a hole lies between run k - 1 and run k (the same row)
                frow[nf], f0[nf], f1[nf] = row[k], f, c1[k]
                nf += 1
                k += 1
        row, c0, c1 = frow, f0, f1
        n = nf
    parent_a, area_a, slot_a = _i64(n), np.zeros(n, np.int64), _i64(n)
    cdef int64_t[::1] parent = parent_a, area = area_a, slot = slot_a
    with nogil:
        _join_runs(row, c0, c1, n, parent)
        for k in range(n):
            area[parent[k]] += c1[k] - c0[k] + 1
        for k in range(n):
            slot[k] = -1
        n_big = 0
        total = 0
        for k in range(n):
            if parent[k] == k and area[k] >= min_area:
                slot[k] = n_big
                n_big += 1
                total += area[k]
    offsets_a = np.zeros(n_big + 1, np.int64)
    fill_a, yy_a, xx_a = _i64(n_big), _i64(total), _i64(total)
    cdef int64_t[::1] offsets = offsets_a, fill_at = fill_a, yy = yy_a, xx = xx_a
    with nogil:
        for k in range(n):
            if slot[k] >= 0:
                offsets[slot[k] + 1] = area[k]
        for q in range(n_big):
            offsets[q + 1] += offsets[q]
        for q in range(n_big):
            fill_at[q] = offsets[q]
        for k in range(n):
            s = slot[parent[k]]
            if s < 0:
                continue
            f = fill_at[s]
            for j in range(c0[k], c1[k] + 1):
                yy[f] = row[k]
                xx[f] = j
                f += 1
            fill_at[s] = f
    return yy_a, xx_a, offsets_a
