"""Gaps in tracks filled from detections the linker left out and from weak spots.

A track the linker continued over one to ``memory`` missed frames (its ``memory``) has
no position in them, though the tracer was there: at the limit of detection it fell
under the threshold (:mod:`ptv.detect._weak`), or the linker gave its detection to
nobody (a short track it started, dropped by ``min_track_length``).  Each missed frame
has the position the track predicts, interpolated between its positions on either side;
the nearest spare spot within ``FILL_RADIUS`` px of it (plus a share of the track's
step there, for the interpolation's error on a curved path) fills it.  A spare spot fills one
gap at most (the nearest prediction), and a gap takes one spot.

Hysteresis, as in Canny's edges: a weak spot is accepted only where a track of
detections passes, so the frame-wide false-alarm rate of the threshold is kept while
the tracks keep the frames their tracer was dim in.
"""

import numpy as np
from scipy.spatial import cKDTree

# (px) the spot must lie this close to the interpolated position, plus _STEP_SHARE of
# the track's step per frame there (the interpolation's error on a curved path).  In-focus
# tracers at the detection limit are fitted to 0.2-0.5 px (bench_foreign's few-photons:
# the filled positions 0.22 px from the truth, median, 0.47 px at the 90th percentile); a
# defocused tracer's weak spot, fitted as an in-focus one, lies 0.5-1.4 px off (its
# fluorescence: 12 % of them over 1 px).  1.0 + 0.25 step -> 0.6 + 0.1 step, 540 frames:
# few-photons recall 0.922 -> 0.920, link precision 0.976 -> 0.977; fluorescence link
# precision 0.975 -> 0.977 (0.978 without filling)
FILL_RADIUS = 0.6
_STEP_SHARE = 0.1
# ... or three times the spot's own fitted error (ep) when that is larger, up to this (px):
# dim spots of a wider PSF (sigma 1 px at significance ~5: ep 0.25-0.3 px) are fitted that
# far off (tests/test_track_fill.py: 0.926 of the positions kept with 0.6 alone)
_EP_GATE, _MAX_GATE = 3.0, 1.0
# a track whose positions span less than this (px, the diagonal of their box) stands still:
# static structure (a wall's edge: ptv.synth's d = 6 um cluster pair, a spot 0.3 um from
# the wall whose 10 detections became 17 with fills, long enough to be taken for a trapped
# tracer, and its 9.5 ms "orbit" outvoted the pair's true one of 33 ms), not a tracer whose
# frames were missed: it gets no fills
_MIN_SPAN = 2.0


def fill_gaps(frame, x, y, particle, spare_frame, spare_x, spare_y, *, max_gap, radius=None, spare_ep=None):
    """Spare spots that fill the gaps of tracks.

    Parameters
    ----------
    frame, x, y, particle : (n,) ndarray
        The tracks' positions (any order).
    spare_frame, spare_x, spare_y : (m,) ndarray
        Spots in no track.
    max_gap : int
        Longest run of missed frames filled (the linker's memory).
    radius : float, optional
        Distance (px) from the interpolated position within which a spot is taken,
        widened by a tenth of the track's step per frame across the gap (default
        ``FILL_RADIUS``).
    spare_ep : (m,) ndarray, optional
        The spare spots' fitted errors (px): a spot is taken up to three of them from the
        position (at most ``_MAX_GATE`` px) when that is farther than ``radius``.

    A track whose positions span under ``_MIN_SPAN`` px stands still (static structure)
    and gets no fills.

    Returns
    -------
    take, ids : (k,) ndarray
        Indices into the spare spots and the particle each fills.
    """
    radius = FILL_RADIUS if radius is None else float(radius)
    none = (np.zeros(0, np.int64), np.zeros(0, np.asarray(particle).dtype))
    if len(frame) < 2 or len(spare_frame) == 0 or max_gap < 1:
        return none
    frame = np.asarray(frame, np.int64)
    order = np.lexsort((frame, particle))
    f, px, py, pid = frame[order], np.asarray(x, float)[order], np.asarray(y, float)[order], np.asarray(particle)[order]
    gap = np.diff(f)
    first = np.r_[True, pid[1:] != pid[:-1]]
    seg = np.flatnonzero(first)
    span = np.hypot(np.maximum.reduceat(px, seg) - np.minimum.reduceat(px, seg),
                    np.maximum.reduceat(py, seg) - np.minimum.reduceat(py, seg))
    moving = np.repeat(span >= _MIN_SPAN, np.diff(np.r_[seg, len(pid)]))
    at = np.flatnonzero((pid[1:] == pid[:-1]) & (gap > 1) & (gap <= max_gap + 1) & moving[:-1])
    if not len(at):
        return none
    span = gap[at]
    # every missed frame of every gap: its track's positions on either side
    reps = span - 1
    g = np.repeat(at, reps)
    k = np.arange(int(reps.sum())) - np.repeat(np.cumsum(reps) - reps, reps) + 1  # 1 .. span - 1
    u = k / np.repeat(span, reps)
    qf = f[g] + k
    qx = px[g] + u * (px[g + 1] - px[g])
    qy = py[g] + u * (py[g + 1] - py[g])
    step = np.hypot(px[g + 1] - px[g], py[g + 1] - py[g]) / np.repeat(span, reps)
    gate = np.full(len(spare_frame), radius)
    if spare_ep is not None:
        with np.errstate(invalid="ignore"):
            gate = np.clip(_EP_GATE * np.nan_to_num(np.asarray(spare_ep, float), nan=0.0), radius,
                           max(radius, _MAX_GATE))
    reach = float(gate.max()) + _STEP_SHARE * float(step.max())
    # the frames far apart in a third coordinate: a query never reaches another frame
    sep = 10.0 * (reach + 1.0)
    spare = np.c_[np.asarray(spare_x, float), np.asarray(spare_y, float), sep * np.asarray(spare_frame, float)]
    d, j = cKDTree(spare).query(np.c_[qx, qy, sep * qf], distance_upper_bound=reach)
    hit = np.isfinite(d)
    hit[hit] = d[hit] <= gate[j[hit]] + _STEP_SHARE * step[hit]
    q = np.flatnonzero(hit)
    if not len(q):
        return none
    # a spot to the nearest of the predictions that want it
    q = q[np.lexsort((d[q], j[q]))]
    q = q[np.r_[True, j[q][1:] != j[q][:-1]]]
    return j[q].astype(np.int64), pid[g[q]]
