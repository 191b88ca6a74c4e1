"""Sub-pixel refinement of many spot candidates at once: the windows and their neighbours.

Every candidate is a square window of ``(2 r + 1)**2`` pixels around an integer pixel.
All windows are stacked into one ``(n, w, w)`` array and refined together in one
compiled call: a candidate costs a few microseconds per iteration, whereas
the same loop written as numpy array operations spent most of its time in call
overhead (about 0.5 ms per iteration for 30 spots, more than trackpy's whole frame).

This module cuts the windows and their starts (:func:`windows_and_start`) and finds
each candidate's neighbours (:func:`close_pairs`, :func:`segment_close_pairs`); the
refinements are in :mod:`ptv.detect._mle` (the maximum-likelihood fit of
pixel-integrated Gaussians and the score test for a hidden second spot) and
:mod:`ptv.detect._centroid` (weighted centroids, shape moments, the radial-symmetry
centre), and are importable from here as before.  The windows of candidates of
several frames (a block) may be refined in one call: ``windows_and_start(...,
frame=)`` and :func:`segment_close_pairs` keep every candidate's neighbours within
its own frame.
"""

import numpy as np

from ._centroid import fit_centroid, radial_symmetry_centre, shape_moments
from ._mle import _erf_parts, fit_mle, split_scan
# the windows' and pairs' kernels, compiled at install time (Cython, _refine_cy.pyx; issue
# 14: numba compiled them on the first run, 0.8 + 0.5 s of CPU by ptv._compile's table)
from ._refine_cy import _segment_close_kernel, _start_kernel

__all__ = ["windows_and_start", "close_pairs", "segment_close_pairs", "fit_mle", "split_scan", "fit_centroid",
           "shape_moments", "radial_symmetry_centre", "_erf_parts"]


def windows_and_start(image, f, cy, cx, r, saturation=None, sign=1.0, *, frame=None):
    """Windows of half-width ``r`` around integer pixels ``(cy, cx)`` and the fits' start.

    One compiled pass (the numpy version, a dozen small array operations per frame,
    cost more than the fits of a frame's spots). Returns ``win (n, w, w)`` float64 and
    ``wt (n, w, w)`` weights: 0 outside the image (border) and at saturated pixels
    (``>= saturation``), else 1; ``x0, y0`` (n,), the vertex of the
    parabola through ``f`` (the filtered image) at each candidate and its two
    neighbours per axis, clipped to +-0.5 px; ``A0, b0`` (n,), the background as the
    mean of the window's valid outer ring and the amplitude as the rest (with the sign
    ``sign``, else a small amplitude of that sign).

    ``image`` and ``f`` may also be blocks of frames (T, M, N), with ``frame`` (n,) the
    frame of each candidate: the windows of a whole block in one call.
    """
    n = len(cy)
    w = 2 * r + 1
    win = np.empty((n, w, w))
    wt = np.empty((n, w, w))
    x0, y0, A0, b0 = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    if n:
        image, f = np.asarray(image), np.asarray(f)
        if image.ndim == 2:
            image, f, frame = image[None], f[None], np.zeros(n, np.int64)
        # contiguous ids (a column slice is not): one compiled specialisation, not two
        _start_kernel(image, f, np.ascontiguousarray(frame, np.int64), np.ascontiguousarray(cy, np.int64),
                      np.ascontiguousarray(cx, np.int64),
                      int(r), np.inf if saturation is None else float(saturation), float(sign),
                      win, wt, x0, y0, A0, b0)
    return win, wt, x0, y0, A0, b0


def close_pairs(x, y, dist, *, both=False):
    """Pairs ``(i, j)`` of points at most ``dist`` apart, ``i < j`` (``both``: each order).

    Rows sorted by ``i`` then ``j``. Brute force, compiled: for the few dozen
    candidates of a frame it beats building a k-d tree by an order of magnitude.
    """
    x, y = np.ascontiguousarray(x, np.float64), np.ascontiguousarray(y, np.float64)
    n = len(x)
    out = np.empty((n * (n - 1), 2), dtype=np.int64)
    if n < 2:
        return out
    # all points one segment: segment_close_pairs' set-up without its segment keys (the
    # small numpy calls cost more than the sweep itself)
    if y.max() - y.min() > x.max() - x.min():  # sweep the longer extent (NaN: along x)
        x, y = y, x
    m = _segment_close_kernel(x, y, np.array([0, n], np.int64), np.zeros(1, np.bool_), np.argsort(x),
                              float(dist), bool(both), out)
    return _by_rows(out[:m], n)


def _by_rows(out, n):
    """Pairs sorted by ``i``, then ``j`` (the order the brute-force scan gave)."""
    if len(out) < 2:
        return out
    return out[np.argsort(out[:, 0] * n + out[:, 1])]


def segment_close_pairs(x, y, seg, dist, *, both=False, skip=None):
    """:func:`close_pairs` within each segment ``seg[g]:seg[g + 1]`` of the points (the
    candidates of one frame each), in one call; indices are global, rows in the order
    :func:`close_pairs` gives segment by segment. Segments with ``skip[g]`` are left out.
    """
    seg = np.asarray(seg, np.int64)
    sizes = np.diff(seg)
    skip = np.zeros(len(sizes), np.bool_) if skip is None else np.asarray(skip, np.bool_)
    out = np.empty((int(np.sum(np.where(skip, 0, sizes * (sizes - 1)))), 2), dtype=np.int64)
    x, y = np.ascontiguousarray(x, np.float64), np.ascontiguousarray(y, np.float64)
    if len(out) == 0:
        return out
    if np.max(y) - np.min(y) > np.max(x) - np.min(x):  # sweep the longer extent (NaN: x)
        x, y = y, x
    # each segment's points by increasing x (NaN last: never within reach, as before);
    # points outside the segments sorted before and after them
    key = np.empty(len(x), np.int64)
    key[:seg[0]] = -1
    key[seg[0]:seg[-1]] = np.repeat(np.arange(len(sizes)), sizes)
    key[seg[-1]:] = len(sizes)
    order = np.lexsort((x, key)).astype(np.int64)
    m = _segment_close_kernel(x, y, seg, skip, order, float(dist), bool(both), out)
    return _by_rows(out[:m], len(x))
